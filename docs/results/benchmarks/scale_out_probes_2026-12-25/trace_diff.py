"""Probe: per-op time of process 0 and process 1 in a saved 2-process trace, the largest differences."""
import collections
import glob
import gzip
import json
import sys


def load(d):
    path = glob.glob(f"{d}/**/*perfetto_trace.json.gz", recursive=True)[0]
    t = json.load(gzip.open(path))
    tot = collections.Counter()
    for e in (t["traceEvents"] if isinstance(t, dict) else t):
        if e.get("ph") == "X" and not e["name"].startswith(("$", "Thunk", "while", "Pjit", "Common")):
            tot[e["name"]] += e["dur"] / 1e6
    return tot
for root in sys.argv[1:]:
    a, b = load(f"{root}/process_0"), load(f"{root}/process_1")
    print(f"== {root}: ops total p0 {sum(a.values()):.2f} s, p1 {sum(b.values()):.2f} s")
    for k in sorted(set(a) | set(b), key=lambda k: -abs(b[k] - a[k]))[:8]:
        print(f"  {k[:40]:40s} p0 {a[k]:6.3f}  p1 {b[k]:6.3f}  p1-p0 {b[k]-a[k]:+.3f}")
