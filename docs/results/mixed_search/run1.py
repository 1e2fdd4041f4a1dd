"""Charging marauders (and marines): blob vs tank at several counts."""
import os, sys, json, time
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
import policies as P

def cfg_charge(nm, nr, x=50.0):
    sq = [{"form": {"kind": "block", "center": [x, 24.0], "cols": 5}, "stance": "attack_move", "goal": [12.0, 24.0], "n": nm, "unit": "marauder"}]
    if nr:
        sq.append({"form": {"kind": "block", "center": [x + 8, 24.0], "cols": 4}, "stance": "attack_move", "goal": [12.0, 24.0], "n": nr, "unit": "marine"})
    return {"zshare": 0.4, "squads": sq}

if __name__ == "__main__":
    thetas = [[8, 2, 3, 60], [6, 2, 3, 60], [10, 3, 3, 60], [4, 1.5, 3, 60]]
    for a in sys.argv[1:]:
        nm, nr = json.loads(a)
        cfg = cfg_charge(nm, nr)
        t0 = time.time()
        print(nm, nr, "blob", fmt(blob(cfg)), f"{time.time()-t0:.0f}s", flush=True)
        env = make_env("kmeans_features", 2)
        p = make_player(env, P.tank, 64)
        for th in thetas:
            t0 = time.time()
            print(nm, nr, "tank", th, fmt(p(th)), f"{time.time()-t0:.0f}s", flush=True)
