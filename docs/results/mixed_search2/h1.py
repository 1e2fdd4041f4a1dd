"""H1: a full-width wall; marines hold just behind it, the allies start just below within acquire range; marauders hold far to the side."""
import os, sys, json, time
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from harness import *
import wp, w2
def cfgh(nr=30, nm=36, wy=36.0, rcols=15, ally=(32.0, 24.0), ox=54.0, oy=8.0, ocols=6, ounit="marauder", ostance="hold",
         ogoal=None, time_s=120.0, zshare=0.4, rx=32.0, runit="marine"):
    ry = wy + 1.0 + 2.35 + 0.8 * (nr // rcols - 1 if nr > rcols else 0)
    return {"zshare": zshare, "time": time_s, "size": [64.0, 64.0], "ally": list(ally), "terrain": [[0.0, wy, 64.0, wy + 1.0]],
            "squads": [{"form": {"kind": "block", "center": [rx, ry], "cols": rcols}, "stance": "hold", "n": nr, "unit": runit},
                       {"form": {"kind": "block", "center": [ox, oy], "cols": ocols}, "stance": ostance, "n": nm, "unit": ounit, "goal": ogoal}]}
if __name__ == "__main__":
    a = json.loads(sys.argv[1]); th = json.loads(sys.argv[2])
    w2.main(cfgh(**a), th, triv=len(sys.argv) < 4 or sys.argv[3] != "notriv", extra=True)
