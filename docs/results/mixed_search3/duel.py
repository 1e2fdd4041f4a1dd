"""Duels: one ally type (blob, unit level) vs one charging enemy squad. argv: json list of [atype, na, etype, ne, ecols, dist]"""
import sys, json, time
from harness import *
def cfg(at, na, et, ne, ecols=8, dist=22.0, stance="attack_move"):
    return {"ally_units": [[at, 1.0]], "na": na, "size": [64.0, 64.0], "ally": [32.0, 32.0], "time": 60.0,
            "squads": [{"form": {"kind": "block", "center": [32.0, 32.0 + dist], "cols": ecols}, "stance": stance,
                        "goal": [32.0, 32.0] if stance == "attack_move" else None, "n": ne, "unit": et}]}
for row in json.loads(sys.argv[1]):
    t0 = time.time()
    print(row, fmt(blob(cfg(*row), n=int(sys.argv[2]) if len(sys.argv) > 2 else 64)), f"{time.time()-t0:.0f}s", flush=True)
