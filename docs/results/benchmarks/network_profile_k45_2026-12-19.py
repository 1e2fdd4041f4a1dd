"""Where the actor-critic's gradient spends (`fast`, discrete head, G groups, N battles): a
jax.profiler trace of 3 gradients, the top 25 XLA ops with their HLO lines (docs/performance.md):

    PYTHONPATH=. python docs/results/benchmarks/network_profile_k45_2026-12-19.py 45 256
"""
import collections
import glob
import gzip
import importlib
import json
import os
import re
import sys
import tempfile

import jax

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
bench = importlib.import_module("lstm_input_product_2026-12-19")  # its network and batch builder

g, n = int(sys.argv[1]), int(sys.argv[2])
params, fwd, grad = bench.build(g, n, bench.TODAY)
hlo = jax.jit(grad).lower(params).compile().as_text()
with open(f"grad_g{g}.hlo", "w") as f:  # the compiled HLO, to look the ops up in
    f.write(hlo)
jax.block_until_ready(grad(params))
with tempfile.TemporaryDirectory() as d:
    with jax.profiler.trace(d, create_perfetto_trace=True):
        for _ in range(3):
            jax.block_until_ready(grad(params))
    path = glob.glob(os.path.join(d, "**", "*perfetto_trace.json.gz"), recursive=True)
    trace = json.load(gzip.open(path[0]))
events = trace["traceEvents"] if isinstance(trace, dict) else trace
total, calls = collections.Counter(), collections.Counter()
for e in events:
    name = e.get("name", "")
    if e.get("ph") != "X" or name.startswith(("$", "Thunk", "while", "Pjit", "Common")):
        continue
    total[name] += e["dur"]
    calls[name] += 1
all_us = sum(total.values())
print(f"all ops {all_us / 3e3:.0f} ms per gradient")
for name, us in total.most_common(25):
    pattern = rf"\s*(ROOT )?%?{re.escape(name)} = "
    line = next((row.strip() for row in hlo.splitlines() if re.match(pattern, row)), "")
    print(f"{us / 3e3:7.1f} ms {us / all_us:6.1%} calls {calls[name] // 3:5d} {name}: {line[:160]}")
