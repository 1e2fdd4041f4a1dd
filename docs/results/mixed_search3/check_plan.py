"""Play the standalone crossfire_plan through the env (kmeans_features k=2), 200 episodes, exact counts."""
import numpy as np
from harness import *
import t2, crossfire_plan
register(t2.cfg2(ax=24, ay=40, mx=24, my=60, mcols=9, nm=18, rx=56, ry=40, rcols=7, nr=42, ox=30, oy=18))
sc = maps.make_scenario("mixed"); print("composition", {t: sc.composition.count(t) for t in set(sc.composition)})
p = make_player(make_env("kmeans_features", 2), lambda g, b, s, a, th: crossfire_plan.crossfire_groups(g, b, s, a), 200)
print(p(np.zeros(1)))
