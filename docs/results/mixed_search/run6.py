"""Marine nest behind a full-height wall (only stalkers can reach it), marauders hold in the open."""
import os, sys, json, time
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
import policies as P
from run2 import PLANS

def cfg6(nr=24, nm=30, mx=24.0, my=8.0, mcols=6, time_s=60.0, ay=30.0):
    return {"zshare": 0.4, "time": time_s, "size": [64.0, 48.0], "ally": [12.0, ay], "terrain": [[44.0, 0.0, 46.0, 48.0]],
            "squads": [
                {"form": {"kind": "block", "center": [48.5, 24.0], "cols": 1}, "stance": "hold", "n": nr, "unit": "marine"},
                {"form": {"kind": "block", "center": [mx, my], "cols": mcols}, "stance": "hold", "n": nm, "unit": "marauder"}]}

SEL = ["all_mar_first", "all_marine_first", "split_z_mar", "snipe_then_all"]
if __name__ == "__main__":
    for a in sys.argv[1:]:
        cfg = cfg6(**json.loads(a))
        print(a, "blob", fmt(blob(cfg)), flush=True)
        for k, v in trivials(cfg).items():
            print("   ", k, fmt(v), flush=True)
        for dec in ("kmeans_features", "kmeans"):
            p = make_player(make_env(dec, 2), P.plan, 64)
            for n in SEL:
                print("   ", dec, n, fmt(p(PLANS[n])), flush=True)
