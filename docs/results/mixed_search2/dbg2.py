import os, sys, json
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
import wp, w1, h1
cfg = (h1.cfgh if sys.argv[1].startswith("H") else w1.cfgw)(**json.loads(sys.argv[1].lstrip("H"))); register(cfg)
env = make_env(sys.argv[2], 2); th = json.loads(sys.argv[3]); pol = getattr(wp, sys.argv[4])
pos, hp, lab, out = record(env, pol, th, n=2)
t = int(sys.argv[5]); comp = np.asarray(env.scenario.composition)
for ty in sorted(set(comp)):
    m = (comp == ty) & (hp[t, 0] > 0)
    print(ty, np.round(pos[t, 0][m], 1).tolist()[:30], "labels", lab[t, 0][m[:env.scenario.n_allies]] if ty in ("stalker","zealot") else "")
