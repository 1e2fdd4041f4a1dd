"""Walled marine nest + holding marauders: blob, trivials, type plan (kmeans_features / kmeans), type-agnostic plans."""
import os, sys, json, time
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
import wp

def cfgw(nr=30, nm=36, wx=42.0, wy=24.0, mx=None, my=44.0, mcols=2, ox=54.0, oy=10.0, ocols=6, ounit="marauder",
         ostance="hold", ogoal=None, ally=(12.0, 40.0), time_s=90.0, zshare=0.4, cap=True, extra=()):
    mx = wx + 1.0 + 2.05 + 0.8 * (mcols - 1) if mx is None else mx
    terrain = [[wx, wy, wx + 1.0, 64.0]] + ([[wx, wy, 64.0, wy + 1.0]] if cap else []) + [list(e) for e in extra]
    return {"zshare": zshare, "time": time_s, "size": [64.0, 64.0], "ally": list(ally), "terrain": terrain,
            "squads": [{"form": {"kind": "block", "center": [mx, my], "cols": mcols}, "stance": "hold", "n": nr, "unit": "marine"},
                       {"form": {"kind": "block", "center": [ox, oy], "cols": ocols}, "stance": ostance, "n": nm, "unit": ounit,
                        "goal": ogoal}]}

# theta: sdx, sdy, zx, zy, z_mode, s_mode, zgo_left
TYPE_PLAN = [0.0, 0.0, 12.0, 40.0, 0, 0, 0]

def main(cfg, n=64, triv=True, plans=None):
    t0 = time.time()
    print(json.dumps(cfg), flush=True)
    print("  blob", fmt(blob(cfg, n)), flush=True)
    if triv:
        for k, v in trivials(cfg, n).items():
            print("  ", k, fmt(v), flush=True)
    plans = plans or {"type_plan": TYPE_PLAN}
    for dec in ("kmeans_features", "kmeans"):
        p = make_player(make_env(dec, 2), wp.wplan, n)
        for name, th in plans.items():
            print("  ", dec, name, fmt(p(th)), flush=True)
    p = make_player(make_env("kmeans", 2), wp.posplan, n)
    print("   kmeans all_open_first", fmt(p([1.0])), flush=True)
    print(f"  {time.time()-t0:.0f}s", flush=True)

if __name__ == "__main__":
    for a in sys.argv[1:]:
        main(cfgw(**json.loads(a)))
