"""run3 geometry; reference candidates with kmeans_features and with position kmeans."""
import os, sys, json, time
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
import policies as P
from run3 import cfg3
from run2 import PLANS

SEL = ["all_mar_first", "all_marine_first", "split_z_mar", "snipe_then_all", "snipe_then_trail"]
if __name__ == "__main__":
    for a in sys.argv[1:]:
        cfg = cfg3(**json.loads(a))
        register(cfg)
        print(a, flush=True)
        for dec in ("kmeans_features", "kmeans"):
            p = make_player(make_env(dec, 2), P.plan, 64)
            for n in SEL:
                print("   ", dec, n, fmt(p(PLANS[n])), flush=True)
