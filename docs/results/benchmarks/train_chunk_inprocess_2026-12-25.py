"""The trainer's rollout whole against in cache chunks (train.step_battles), both compiled in one
process and timed in alternating rounds, so drift falls on both alike. "whole" sets
`parallel.PAIR_BUDGET` so high that every device steps all its battles at once (the code before);
"chunked" is the default budget. Prints one JSON line per configuration.

    python docs/results/benchmarks/train_chunk_inprocess_2026-12-25.py MAP BATTLES [ROUNDS]
"""

import json
import statistics
import sys
import time

from marl_cluster import parallel

parallel.use_host_devices()
import jax  # noqa: E402

from benchmarks.train_throughput import build  # noqa: E402

map_name, battles = sys.argv[1], int(sys.argv[2])
rounds = int(sys.argv[3]) if len(sys.argv) > 3 else 5
default = parallel.PAIR_BUDGET
built = {}
for name, budget in (("whole", 10**12), ("chunked", default)):
    parallel.PAIR_BUDGET = budget  # read when the update is traced, inside build
    cfg, _, update, state, compile_s, trainer = build(map_name, "fast", 4, battles, len(jax.devices()), "images")
    sc = trainer.env.scenario
    chunk = parallel.chunk_size(battles // len(jax.devices()), parallel.cache_battles(sc.n_allies + sc.n_enemies))
    state, _ = update(state)  # warm-up
    jax.block_until_ready(state)
    built[name] = (update, state, chunk, compile_s)
parallel.PAIR_BUDGET = default
times = {n: [] for n in built}
for r in range(rounds):
    for name in (list(built) if r % 2 == 0 else list(built)[::-1]):
        update, state, chunk, _ = built[name]
        t0 = time.perf_counter()
        s, m = update(state)
        jax.block_until_ready(s)
        times[name].append(time.perf_counter() - t0)
        built[name] = (update, s, chunk, built[name][3])
dec = battles * cfg.n_steps
med = {n: statistics.median(t) for n, t in times.items()}
for n in built:
    print(json.dumps({"map": map_name, "battles": battles, "devices": len(jax.devices()), "rollout": n,
                      "battles_per_chunk": built[n][2], "compile_s": built[n][3],
                      "decisions_per_s_rounds": [dec / t for t in times[n]], "decisions_per_s": dec / med[n],
                      "speed_vs_whole": med["whole"] / med[n]}))
