"""Latency of one all-reduce between 2 processes over gloo (each pinned to a core, one XLA thread)."""
import os, sys, time, json
os.environ["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false"
import jax, jax.numpy as jnp
pid, port = int(sys.argv[1]), sys.argv[2]
jax.config.update("jax_cpu_collectives_implementation", "gloo")
jax.distributed.initialize(f"127.0.0.1:{port}", num_processes=2, process_id=pid)
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
mesh = Mesh(jax.devices(), ("b",))
out = {}
for n in (1, 1024, 50_000, 200_000):
    for reps in (0, 200):
        def f(x):
            def body(i, c):
                s = jnp.sum(x * c[None, :1], axis=0)  # [2, n] sharded over rows -> all-reduce of n floats
                return c + 1e-9 * s
            return jax.lax.fori_loop(0, reps, body, jnp.ones((n,)))
        g = jax.jit(f, in_shardings=NamedSharding(mesh, P("b")), out_shardings=NamedSharding(mesh, P()))
        x = jax.make_array_from_callback((2, n), NamedSharding(mesh, P("b")), lambda idx: jnp.ones((1, n)))
        r = g(x); r.block_until_ready()
        ts = []
        for _ in range(5):
            t = time.perf_counter(); g(x).block_until_ready(); ts.append(time.perf_counter() - t)
        out[(n, reps)] = sorted(ts)[2]
    per = (out[(n, 200)] - out[(n, 0)]) / 200
    if pid == 0:
        print(json.dumps({"floats": n, "bytes": 4 * n, "us_per_all_reduce": round(per * 1e6, 1)}), flush=True)
