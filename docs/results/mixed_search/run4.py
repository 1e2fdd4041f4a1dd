"""Marauders (+ marines) charge from the top at the allied block at the bottom (columns are pure types)."""
import os, sys, json, time
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
import policies as P

def cfg4(nm, nr=0, ey=40.0, ecols=8, ay=10.0, time_s=60.0, zshare=0.4, W=64.0, H=48.0, stance="attack_move"):
    sq = [{"form": {"kind": "block", "center": [W / 2, ey], "cols": ecols}, "stance": stance, "n": nm, "unit": "marauder",
           "goal": [W / 2, ay] if stance != "hold" else None}]
    if nr:
        sq.append({"form": {"kind": "block", "center": [W / 2, ey + 5], "cols": 12}, "stance": stance, "n": nr, "unit": "marine",
                   "goal": [W / 2, ay] if stance != "hold" else None})
    return {"zshare": zshare, "time": time_s, "size": [W, H], "ally": [W / 2, ay], "squads": sq}

TH = {"tank_b6": [6, 2, 3, 60], "tank_b9": [9, 2, 3, 60], "tank_b4": [4, 1.5, 3, 60], "tank_b6_e4": [6, 4, 3, 60]}

if __name__ == "__main__":
    for a in sys.argv[1:]:
        cfg = cfg4(**json.loads(a))
        print(a, "blob", fmt(blob(cfg)), flush=True)
        env = make_env("kmeans_features", 2)
        p = make_player(env, P.tank, 64)
        for n, th in TH.items():
            print("   ", n, fmt(p(th)), flush=True)
        p = make_player(env, P.blobg, 64)
        print("    blobg", fmt(p([0])), flush=True)
