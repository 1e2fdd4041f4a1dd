"""World-step throughput of the battle simulator under scripted armies.

    python -m benchmarks.env_throughput                  # every map, batches 256 1024 4096
    python -m benchmarks.env_throughput --maps flat --batches 1024 --devices 1 2 --json

A world step is one battle advanced one tick. Each configuration runs in a fresh subprocess, so
its compile time and peak RSS are its own. On a CPU each core is exposed as an XLA device and the
battles are sharded over `--devices` (XLA runs one device's program on one thread).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from benchmarks.common import emit

COLUMNS = [
    ("map", ""),
    ("batch", "d"),
    ("allies", "d"),
    ("enemies", "d"),
    ("devices", "d"),
    ("chunk", "d"),
    ("world_steps_per_s", ",.0f"),
    ("compile_s", ".2f"),
    ("state_mb", ".1f"),
    ("peak_rss_mb", ".0f"),
]


def measure(map_name: str, batch: int, devices: int, chunk: int, ticks: int, frame_skip: int,
            repeats: int) -> dict:
    """Time `ticks` world ticks of `batch` 45-vs-45 battles (run in a fresh process)."""
    from marl_cluster import parallel

    parallel.use_host_devices(max(devices, os.cpu_count() or 1))
    import time

    import jax

    from benchmarks.common import peak_rss_mb, time_compiled, tree_mb
    from marl_cluster.sim import maps, rollout, scripted

    try:
        scenario = maps.make_scenario(map_name, 45, 45)
    except ValueError:  # a map too small for 45 enemies runs at its own enemy count
        scenario = maps.make_scenario(map_name, 45)
    devs = parallel.resolve_devices(devices)
    parallel.check_divisible("batch", batch, len(devs))
    controller = scripted.get_controller("blob", map_name)
    n_dec = max(1, ticks // frame_skip)

    def run(state):
        def body(s, _):
            return rollout.batched_decision_step(s, scenario, controller, frame_skip, chunk)[0], None

        return jax.lax.scan(body, state, None, length=n_dec)[0]

    state = rollout.reset_batch(jax.random.PRNGKey(0), scenario, batch)
    fn = jax.jit(parallel.over_devices(run, devs))
    t0 = time.perf_counter()
    compiled = fn.lower(state).compile()
    compile_s = time.perf_counter() - t0
    median, _ = time_compiled(lambda: compiled(state), repeats)
    return {
        "map": map_name,
        "batch": batch,
        "allies": scenario.n_allies,
        "enemies": scenario.n_enemies,
        "devices": len(devs),
        "chunk": chunk,
        "ticks": n_dec * frame_skip,
        "world_steps_per_s": batch * n_dec * frame_skip / median,
        "compile_s": compile_s,
        "state_mb": tree_mb(state),
        "peak_rss_mb": peak_rss_mb(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.env_throughput", description=__doc__.splitlines()[0])
    ap.add_argument("--maps", nargs="+", default=["flat", "hill", "defense"])
    ap.add_argument("--batches", nargs="+", type=int, default=[256, 1024, 4096])
    ap.add_argument("--devices", nargs="+", type=int, default=[os.cpu_count() or 1],
                    help="device counts to compare (default: one per core)")
    ap.add_argument("--chunk", type=int, default=128, help="battles per cache chunk")
    ap.add_argument("--ticks", type=int, default=320, help="world ticks timed per run")
    ap.add_argument("--frame-skip", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true", help="one JSON object per configuration")
    ap.add_argument("--one", help=argparse.SUPPRESS)  # internal: run one configuration, print JSON
    args = ap.parse_args(argv)
    if args.one:
        m, b, d = args.one.split(",")
        print(json.dumps(measure(m, int(b), int(d), args.chunk, args.ticks, args.frame_skip, args.repeats)))
        return 0
    from marl_cluster.sim.maps import MAPS

    for m in args.maps:
        if m not in MAPS:
            ap.error(f"map {m!r} is unknown; known maps: {', '.join(sorted(MAPS))}")
    for b in args.batches:
        if b < 1:
            ap.error(f"--batches must be positive, got {b}")
    rows = []
    for m in args.maps:
        for b in args.batches:
            for d in args.devices:
                cmd = [sys.executable, "-m", "benchmarks.env_throughput", "--one", f"{m},{b},{d}",
                       "--chunk", str(args.chunk), "--ticks", str(args.ticks),
                       "--frame-skip", str(args.frame_skip), "--repeats", str(args.repeats)]
                out = subprocess.run(cmd, capture_output=True, text=True)
                if out.returncode != 0:
                    print(out.stderr, file=sys.stderr)
                    return out.returncode
                row = json.loads(out.stdout.strip().splitlines()[-1])
                rows.append(row)
                if args.json:
                    emit([row], COLUMNS, True)
                else:
                    print(f"  {m} batch {b} devices {d}: {row['world_steps_per_s']:,.0f} steps/s", file=sys.stderr)
    if not args.json:
        emit(rows, COLUMNS, False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
