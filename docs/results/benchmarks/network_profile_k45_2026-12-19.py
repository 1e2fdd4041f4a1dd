"""Where the actor-critic's gradient spends (`fast`, discrete head, G groups, N battles): a
jax.profiler trace of 3 gradients, the top 25 XLA ops with their HLO lines (docs/performance.md):

    PYTHONPATH=. python docs/results/benchmarks/network_profile_k45_2026-12-19.py 45 256
"""
import importlib
import os
import re
import sys

import jax

from benchmarks.tick_ab import xla_op_times

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
bench = importlib.import_module("lstm_input_product_2026-12-19")  # its network and batch builder

g, n = int(sys.argv[1]), int(sys.argv[2])
params, fwd, grad = bench.build(g, n, bench.TODAY)
hlo = jax.jit(grad).lower(params).compile().as_text()
with open(f"grad_g{g}.hlo", "w") as f:  # the compiled HLO, to look the ops up in
    f.write(hlo)
jax.block_until_ready(grad(params))
total, calls = xla_op_times(lambda: grad(params), reps=3)
all_us = sum(total.values())
print(f"all ops {all_us / 3e3:.0f} ms per gradient")
for name, us in total.most_common(25):
    pattern = rf"\s*(ROOT )?%?{re.escape(name)} = "
    line = next((row.strip() for row in hlo.splitlines() if re.match(pattern, row)), "")
    print(f"{us / 3e3:7.1f} ms {us / all_us:6.1%} calls {calls[name] // 3:5d} {name}: {line[:160]}")
