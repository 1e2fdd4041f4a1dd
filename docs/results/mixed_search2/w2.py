import os, sys, json, time
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
import wp, w1
def main(cfg, th, n=64, triv=True, extra=True):
    t0 = time.time(); print(json.dumps(cfg), th, flush=True)
    print("  blob", fmt(blob(cfg, n)), flush=True)
    if triv:
        for k, v in trivials(cfg, n).items(): print("  ", k, fmt(v), flush=True)
    for dec in ("kmeans_features", "kmeans"):
        p = make_player(make_env(dec, 2), wp.wplan2, n)
        print("  ", dec, "type_plan2", fmt(p(th)), flush=True)
    if extra:
        p = make_player(make_env("kmeans", 2), wp.posplan, n)
        print("   kmeans all_open_first", fmt(p([1.0])), flush=True)
    print(f"  {time.time()-t0:.0f}s", flush=True)
if __name__ == "__main__":
    a = json.loads(sys.argv[1]); th = json.loads(sys.argv[2])
    main(w1.cfgw(**a), th, triv=len(sys.argv) < 4 or sys.argv[3] != "notriv", extra=len(sys.argv) < 4)
