"""Latency of one all-reduce between 2 processes over gloo (each pinned to a core, one XLA thread).

    PORT=12345
    taskset -c 0 python docs/results/benchmarks/gloo_all_reduce_latency.py 0 $PORT &
    taskset -c 1 python docs/results/benchmarks/gloo_all_reduce_latency.py 1 $PORT > /dev/null

Process 0 prints one JSON line per size: a jitted chain of 200 dependent all-reduces of a [2, n]
array sharded over the two processes' devices, minus the same program with no iteration, over 200.
"""

import json
import os
import sys
import time

os.environ["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false"

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from jax.sharding import Mesh, NamedSharding  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

pid, port = int(sys.argv[1]), sys.argv[2]
jax.config.update("jax_cpu_collectives_implementation", "gloo")
jax.distributed.initialize(f"127.0.0.1:{port}", num_processes=2, process_id=pid)
mesh = Mesh(jax.devices(), ("b",))


def chain(x, reps):
    def body(i, c):
        s = jnp.sum(x * c[None, :1], axis=0)  # [2, n] sharded over rows -> an all-reduce of n floats
        return c + 1e-9 * s
    return jax.lax.fori_loop(0, reps, body, jnp.ones((x.shape[1],)))


for n in (1, 1024, 50_000, 200_000):
    times = {}
    for reps in (0, 200):
        g = jax.jit(lambda x, reps=reps: chain(x, reps), in_shardings=NamedSharding(mesh, P("b")),
                    out_shardings=NamedSharding(mesh, P()))
        x = jax.make_array_from_callback((2, n), NamedSharding(mesh, P("b")), lambda idx, n=n: jnp.ones((1, n)))
        g(x).block_until_ready()
        ts = []
        for _ in range(5):
            t = time.perf_counter()
            g(x).block_until_ready()
            ts.append(time.perf_counter() - t)
        times[reps] = sorted(ts)[2]
    if pid == 0:
        per = (times[200] - times[0]) / 200
        print(json.dumps({"floats": n, "bytes": 4 * n, "us_per_all_reduce": round(per * 1e6, 1)}), flush=True)
