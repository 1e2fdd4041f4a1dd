"""Allies in the middle; marines hold at the top, marauders at the bottom (hold or charge)."""
import os, sys, json, time
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
import policies as P
from run2 import PLANS

def cfg3(nr, nm, yr=58.0, ym=6.0, rcols=15, mcols=8, time_s=60.0, zshare=0.4, ms="hold", H=64.0, ay=32.0):
    return {"zshare": zshare, "time": time_s, "size": [64.0, H], "ally": [32.0, ay], "squads": [
        {"form": {"kind": "block", "center": [32.0, yr], "cols": rcols}, "stance": "hold", "n": nr, "unit": "marine"},
        {"form": {"kind": "block", "center": [32.0, ym], "cols": mcols}, "stance": ms, "n": nm, "unit": "marauder",
         "goal": [32.0, ay] if ms != "hold" else None}]}

def main(cfg, n=64, triv=True, plans=PLANS):
    t0 = time.time()
    print(json.dumps(cfg), flush=True)
    print("  blob", fmt(blob(cfg, n)), flush=True)
    if triv:
        for k, v in trivials(cfg, n).items():
            print("  ", k, fmt(v), flush=True)
    env = make_env("kmeans_features", 2)
    p = make_player(env, P.plan, n)
    for name, th in plans.items():
        print("  ", name, fmt(p(th)), flush=True)
    print(f"  {time.time()-t0:.0f}s", flush=True)

if __name__ == "__main__":
    for a in sys.argv[1:]:
        main(cfg3(**json.loads(a)))
