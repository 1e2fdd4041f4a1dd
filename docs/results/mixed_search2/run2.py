"""Two holding squads far apart (marines top, marauders bottom): blob, trivials and plans."""
import os, sys, json, time
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
import policies as P

def cfg2(nr, nm, x=40.0, yr=41.0, ym=7.0, rcols=5, mcols=5, time_s=60.0, zshare=0.4, ms="hold", rs="hold"):
    return {"zshare": zshare, "time": time_s, "squads": [
        {"form": {"kind": "block", "center": [x, yr], "cols": rcols}, "stance": rs, "n": nr, "unit": "marine", "goal": [12, 24] if rs != "hold" else None},
        {"form": {"kind": "block", "center": [x, ym], "cols": mcols}, "stance": ms, "n": nm, "unit": "marauder", "goal": [12, 24] if ms != "hold" else None}]}

PLANS = {  # z_first, s_first, trail, back, engage, minz, marine_left
    "all_mar_first": [1, 1, 0, 0, 0, 0, 0],
    "all_mar_first_trail": [1, 1, 1, 7, 2, 3, 0],
    "all_marine_first": [0, 0, 0, 0, 0, 0, 0],
    "all_marine_first_trail": [0, 0, 1, 7, 2, 3, 0],
    "split_z_mar": [1, 0, 0, 0, 0, 0, 0],
    "split_z_marine": [0, 1, 0, 0, 0, 0, 0],
    "snipe_then_trail": [2, 0, 1, 7, 2, 3, 0],
    "snipe_then_all": [2, 0, 0, 0, 0, 0, 0],
}

def main(cfg, n=64, triv=True):
    t0 = time.time()
    print(json.dumps(cfg), flush=True)
    print("  blob", fmt(blob(cfg, n)), flush=True)
    if triv:
        for k, v in trivials(cfg, n).items():
            print("  ", k, fmt(v), flush=True)
    env = make_env("kmeans_features", 2)
    p = make_player(env, P.plan, n)
    for name, th in PLANS.items():
        print("  ", name, fmt(p(th)), flush=True)
    print(f"  {time.time()-t0:.0f}s", flush=True)

if __name__ == "__main__":
    for a in sys.argv[1:]:
        main(cfg2(**json.loads(a)))
