"""Probe: the collectives in the 2-device update's optimised HLO (hill, fast, k = 4, 256 battles),
the same partitioning a 2-process run compiles: op, shape, and how many times each is in a loop."""
import collections
import os
import re
import sys

os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
import jax

from benchmarks.train_throughput import _decomposition  # noqa
from marl_cluster.agents.train import compile_trainer, make_train
from marl_cluster.env import default_train_config

cfg = default_train_config("hill", "fast", n_battles=256, decomposition="kmeans", k=4)
if len(sys.argv) > 1:
    import dataclasses
    cfg = dataclasses.replace(cfg, updates_per_chunk=1)
trainer = make_train(cfg)
compiled = compile_trainer(trainer, jax.devices()[:2])
state = jax.eval_shape(compiled.init)
hlo = compiled.update.lower(state).compile().as_text()
open("/work/runs/i15/update_2dev.hlo", "w").write(hlo)
ops = collections.Counter()
for line in hlo.splitlines():
    m = re.search(r"= (\S+) (all-reduce|all-gather|all-to-all|collective-permute|reduce-scatter)(-start)?\(", line)
    if m:
        ops[(m.group(2), m.group(1)[:80])] += 1
for (op, shape), n in sorted(ops.items()):
    print(f"{n:4d}  {op:20s} {shape}")
