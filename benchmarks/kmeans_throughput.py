"""K-means throughput: clusterings per second of a batch of battles' armies.

    python -m benchmarks.kmeans_throughput                      # N 45 90 450, k 2 4 8 16, iters 5 10 20
    python -m benchmarks.kmeans_throughput --n 45 --k 4 --iters 10 --json
    python -m benchmarks.kmeans_throughput --devices 2          # shard the battles over 2 CPU devices

One clustering is one battle's army (N points, about 10% of them dead and masked out, in a few
squads) grouped into k clusters. Each configuration is timed cold (greedy k-means++ seeding from a
key, then `iters` Lloyd iterations, then the canonical reordering) and warm (from the previous
decision's centers, as the environment calls it every decision). Compile time is measured apart from
the run; the run time is the median of `--repeats`. All configurations run in this one process, so
peak_rss_mb is the process's peak so far.
"""

from __future__ import annotations

import argparse
import time

from benchmarks.common import emit

COLUMNS = [
    ("n_points", "d"),
    ("k", "d"),
    ("iters", "d"),
    ("batch", "d"),
    ("devices", "d"),
    ("start", ""),
    ("clusterings_per_s", ",.0f"),
    ("us_per_clustering", ".2f"),
    ("compile_s", ".2f"),
    ("peak_rss_mb", ".0f"),
]


def armies(seed: int, batch: int, n: int):
    """[B, N, 2] float32 positions in 3-5 squads on a 64x64 map, and a [B, N] mask (~10% dead)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    squads = rng.integers(3, 6, batch)
    centers = rng.uniform(8, 56, (batch, 5, 2))
    which = rng.integers(0, 5, (batch, n)) % squads[:, None]
    pos = np.take_along_axis(centers, which[..., None], axis=1) + rng.normal(0, 2.0, (batch, n, 2))
    return pos.astype(np.float32), rng.random((batch, n)) > 0.1


def measure(n: int, k: int, iters: int, batch: int, devices: list, repeats: int) -> list[dict]:
    """Time one (N, k, iters) configuration, cold and warm; returns one row per start."""
    import jax
    import numpy as np

    from benchmarks.common import peak_rss_mb, time_compiled
    from marl_cluster import parallel
    from marl_cluster.control.kmeans import kmeans

    pos, mask = armies(n * 1000 + k, batch, n)
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    # Warm start from a nearby earlier state, as from the previous decision.
    prev = jax.jit(jax.vmap(lambda kk, p, m: kmeans(kk, p, m, k, iters).centers))(keys, pos, mask)
    prev = np.asarray(prev) + np.float32(0.5)

    cold = jax.vmap(lambda kk, p, m: kmeans(kk, p, m, k, iters))
    warm = jax.vmap(lambda p, m, c: kmeans(None, p, m, k, iters, c))
    rows = []
    for start, fn, args in (("cold", cold, (keys, pos, mask)), ("warm", warm, (pos, mask, prev))):
        jitted = jax.jit(parallel.over_devices(fn, devices, n_args=3))
        t0 = time.perf_counter()
        compiled = jitted.lower(*args).compile()
        compile_s = time.perf_counter() - t0
        median, _ = time_compiled(lambda c=compiled, a=args: c(*a), repeats)
        rows.append({
            "n_points": n, "k": k, "iters": iters, "batch": batch, "devices": len(devices), "start": start,
            "clusterings_per_s": batch / median, "us_per_clustering": median / batch * 1e6,
            "run_s": median, "compile_s": compile_s, "peak_rss_mb": peak_rss_mb(),
        })
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.kmeans_throughput",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--n", nargs="+", type=int, default=[45, 90, 450], help="points (units) per battle")
    ap.add_argument("--k", nargs="+", type=int, default=[2, 4, 8, 16], help="clusters")
    ap.add_argument("--iters", nargs="+", type=int, default=[5, 10, 20], help="Lloyd iterations")
    ap.add_argument("--batch", type=int, default=1024, help="battles clustered per call")
    ap.add_argument("--devices", type=int, default=1, help="CPU devices to shard the battles over")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true", help="one JSON object per configuration")
    args = ap.parse_args(argv)
    for name in ("n", "k", "iters"):
        for v in getattr(args, name):
            if v < 1:
                ap.error(f"--{name} values must be >= 1, got {v}")
    for name in ("batch", "devices", "repeats"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be >= 1, got {getattr(args, name)}")

    from marl_cluster import parallel

    parallel.use_host_devices(args.devices)  # before JAX is imported
    devices = parallel.resolve_devices(args.devices)
    parallel.check_divisible("batch", args.batch, len(devices))
    rows = []
    for n in args.n:
        for k in args.k:
            for iters in args.iters:
                new = measure(n, k, iters, args.batch, devices, args.repeats)
                if args.json:
                    emit(new, COLUMNS, True)
                rows += new
    if not args.json:
        emit(rows, COLUMNS, False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
