"""Probe: a jax.profiler trace of chunk 3 of each process of a 2-process run (hill, fast, k = 4,
128 battles a process, pinned, one XLA thread), and the time each spends in its all-reduces.
With SWAP=1 process i is pinned to core 1 - i. `python trace_two.py [two_processes | two_independent | one]`
(two_independent: two unrelated runs pinned to cores 0 and 1, traced alike, for the comparison)."""
import collections
import glob
import gzip
import json
import os
import shutil
import sys
import tempfile

sys.path.insert(0, "/work/main")
from benchmarks import scale_out as so

tmp = tempfile.mkdtemp(prefix="trace_two_")
base = ["hill", "--preset", "fast", "--k", "4", "--updates-per-chunk", "2", "--max-chunks", "4", "--no-gif",
        "--stop-check-episodes", "0", "--target-win-rate", "2", "--eval-episodes", "1", "--profile-chunk", "3"]
mode = sys.argv[1] if len(sys.argv) > 1 else "two_processes"
if mode == "two_processes":
    coord = f"127.0.0.1:{so._free_port()}"
    out = os.path.join(tmp, "procs")
    swap = bool(os.environ.get("SWAP"))
    procs = [so._start(out, [*base, "--battles", "256", "--devices", "1", "--coordinator", coord,
                             "--num-processes", "2", "--process-id", str(i)],
                       core=(1 - i if swap else i), log_path=f"{out}_{i}.log") for i in range(2)]
    so._wait(procs, [out, out], 900)
    dirs = [os.path.join(out, "profile", f"process_{i}") for i in range(2)]
elif mode == "two_independent":  # two unrelated runs at once, pinned to cores 0 and 1
    outs = [os.path.join(tmp, f"ind{i}") for i in range(2)]
    procs = [so._start(o, [*base, "--battles", "128", "--devices", "1"], core=i) for i, o in enumerate(outs)]
    so._wait(procs, outs, 900)
    out = outs[0]
    dirs = [os.path.join(o, "profile") for o in outs]
else:
    out = os.path.join(tmp, "one")
    procs = [so._start(out, [*base, "--battles", "128", "--devices", "1"], core=0)]
    so._wait(procs, [out], 900)
    dirs = [os.path.join(out, "profile")]
print(mode, "chunk rate", so.chunk_rate(out))
for d in dirs:
    path = glob.glob(os.path.join(d, "**", "*perfetto_trace.json.gz"), recursive=True)[0]
    with gzip.open(path) as f:
        t = json.load(f)
    ev = [e for e in (t["traceEvents"] if isinstance(t, dict) else t) if e.get("ph") == "X"]
    tot, n = collections.Counter(), collections.Counter()
    for e in ev:
        tot[e["name"]] += e["dur"]
        n[e["name"]] += 1
    span = (max(e["ts"] + e["dur"] for e in ev) - min(e["ts"] for e in ev)) / 1e6
    print(f"== {d}: trace span {span:.2f} s")
    for name, us in tot.most_common(12):
        print(f"  {us / 1e6:7.3f} s  {n[name]:6d} calls  {name[:90]}")
    ar = {k: v for k, v in tot.items() if any(w in k.lower() for w in ("all-reduce", "allreduce", "psum"))}
    print("  all-reduce-like:", {k[:60]: (round(v / 1e6, 3), n[k]) for k, v in ar.items()})
keep = f"/work/runs/i15/trace_{mode}" + ("_swapped" if os.environ.get("SWAP") else "")
for i, d in enumerate(dirs):
    shutil.copytree(d, os.path.join(keep, f"process_{i}"), dirs_exist_ok=True)
shutil.rmtree(tmp, ignore_errors=True)
