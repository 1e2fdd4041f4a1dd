import os, sys, json
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
import wp, w1
import h1
cfg = (h1.cfgh if sys.argv[1].startswith("H") else w1.cfgw)(**json.loads(sys.argv[1].lstrip("H"))); register(cfg)
dec = sys.argv[2]; th = json.loads(sys.argv[3]); pol = getattr(wp, sys.argv[4]) if len(sys.argv) > 4 else wp.wplan
env = make_env(dec, 2)
pos, hp, lab, out = record(env, pol, th, n=2)
print(out); print(timeline(env, pos, hp, 0, every=int(sys.argv[5]) if len(sys.argv) > 5 else 10))
u = env.scenario.params.units; na = env.scenario.n_allies
print("melee", np.asarray(u.range[:na] < 1).sum(), "labels t0", lab[0, 0][:15], np.asarray(u.range[:na])[:15])
