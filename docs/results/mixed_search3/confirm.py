"""The candidate 'crossfire' map, 1,000 episodes per row (argv[1] overrides n), seed 0."""
import sys, time
from harness import *
import plans, t2
CFG = t2.cfg2(ax=24, ay=40, mx=24, my=60, mcols=8, nm=15, rx=56, ry=40, rcols=7, nr=50, ox=30, oy=18)
n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
OX, OY = 30.0, 18.0
t0 = time.time()
print("blob (unit level)", fmt(blob(CFG, n)), f"{time.time()-t0:.0f}s", flush=True)
for k, v in trivials(CFG, n).items():
    print(k, fmt(v), f"{time.time()-t0:.0f}s", flush=True)
rows = [("typepoint [Z->marauders, S->O]", "kmeans_features", plans.typepoint, [OX, OY, 0.0, 0.0]),
        ("typepoint [Z->marauders, S->O]", "kmeans", plans.typepoint, [OX, OY, 0.0, 0.0]),
        ("bandpoint lower->O upper->marauders", "kmeans", plans.bandpoint, [OX, OY, 0.0, 0.0]),
        ("bandpoint upper->O lower->marauders", "kmeans", plans.bandpoint, [OX, OY, 1.0, 0.0]),
        ("pointplan all->O", "kmeans", plans.pointplan, [OX, OY]),
        ("seqplan all->marauders then marines", "kmeans", plans.seqplan, [0.0]),
        ("seqplan all->marines then marauders", "kmeans", plans.seqplan, [1.0]),
        ("typepoint swapped [S->marauders, Z->O]", "kmeans_features", plans.typepoint, [OX, OY, 1.0, 0.0])]
for name, dec, pol, th in rows:
    p = make_player(make_env(dec, 2), pol, n)
    print(name, dec, "k=2", fmt(p(th)), f"{time.time()-t0:.0f}s", flush=True)
