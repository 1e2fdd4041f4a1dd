"""Probe: is one core slower than the other? A fixed single-threaded workload pinned to core 0,
then core 1, alternately, 6 rounds (seconds per run)."""
import os
import statistics
import subprocess
import sys

code = ("import os; os.environ['OPENBLAS_NUM_THREADS']='1'; import numpy as np, time; "
        "a=np.random.rand(512,512).astype(np.float32); t=time.perf_counter(); [a@a for _ in range(300)]; "
        "s=sum(float(x) for x in range(3_000_000)); print(time.perf_counter()-t)")
res = {0: [], 1: []}
for r in range(6):
    for c in ((0, 1) if r % 2 == 0 else (1, 0)):
        out = subprocess.run(["taskset", "-c", str(c), sys.executable, "-c", code], capture_output=True, text=True,
                             env={**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
        res[c].append(float(out.stdout))
for c, v in res.items():
    print(f"core {c}: median {statistics.median(v):.3f} s, runs {', '.join(f'{x:.3f}' for x in v)}")
