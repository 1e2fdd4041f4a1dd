import os, sys
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
import candidate
maps.MAPS["mixed"] = candidate.MIXED
env = make_env("kmeans_features", 2)
p = make_player(env, lambda g, b, s, a, th: candidate.mixed_groups(g, b, s, a), 64)
print("mixed_groups kmeans_features k=2, 64 eps:", fmt(p(np.zeros(1))))
