"""The simulator's tick against an older version of it, timed alternately in one process.

    python -m benchmarks.tick_ab --against HEAD~1                 # flat, hill, defense; 128 battles
    python -m benchmarks.tick_ab --against 4bcaeca --maps flat --battles 256 --rounds 7 --json
    python -m benchmarks.tick_ab --profile 20 --maps defense    # where today's tick spends, per XLA op

Both ticks play the same battles (each map's scripted blob, 320 ticks from spawn, in chunks of
`--chunk` battles) on one XLA device. `marl_cluster/sim/physics.py` is taken from the git revision
`--against` and loaded beside today's as a module of its own; everything it imports (units,
terrain, the state types) is today's, so the comparison is of the tick alone and the older file
must still import against today's modules. Rounds alternate the order of the two, and the
figure to read is the median ratio: this machine's speed drifts within a sitting, and a ratio
from one process is what survives the drift (docs/performance.md). Each row also says how far
the two versions' final positions are apart: 0 for a change that keeps the arithmetic, and
larger (battles diverge chaotically) for one that changes the float rounding.

`--profile N` instead traces today's tick with `jax.profiler` and prints the N XLA operations
(fusions, products) that took the most time, per tick: the view that found the collision pass's
recomputed producers (docs/performance.md).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

from marl_cluster import cli

PHYSICS = "marl_cluster/sim/physics.py"


def load_physics_at(rev: str, repo: str):
    """`marl_cluster/sim/physics.py` as it was at git revision `rev` of `repo`, as a module."""
    p = subprocess.run(["git", "-C", repo, "show", f"{rev}:{PHYSICS}"], capture_output=True, text=True)
    if p.returncode != 0:
        raise ValueError(f"--against {rev!r}: git cannot show {PHYSICS} at that revision "
                         f"({(p.stderr.strip().splitlines() or ['no message'])[-1]})")
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "physics.py")
        with open(path, "w") as f:
            f.write(p.stdout)
        spec = importlib.util.spec_from_file_location(f"physics_at_{rev.replace('~', '_')}", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    return mod


FRAME_SKIP = 8  # ticks per scripted decision


def blob_battles(map_name: str, battles: int, chunk: int, n_ticks: int):
    """The battles both entry points play: `battles` fresh battles of `map_name` under its scripted
    blob, and `make(tick)`, a jitted function of them that plays `n_ticks` ticks with `tick` in
    place of `physics.tick`."""
    import jax

    from marl_cluster.sim import maps, rollout, scripted

    scenario = maps.make_scenario(map_name)
    controller = scripted.get_controller("blob", map_name)
    saved = rollout.physics.tick

    def make(tick):
        def run(state):
            rollout.physics.tick = tick  # read at trace time by rollout.run_ticks_kept
            try:
                def body(s, _):
                    return rollout.batched_decision_step(s, scenario, controller, FRAME_SKIP, chunk)[0], None

                return jax.lax.scan(body, state, None, length=n_ticks // FRAME_SKIP)[0]
            finally:
                rollout.physics.tick = saved

        return jax.jit(run)

    return rollout.reset_batch(jax.random.PRNGKey(0), scenario, battles), make


def measure(map_name: str, ticks: dict, battles: int, chunk: int, rounds: int, n_ticks: int = 320) -> dict:
    """Time every tick function of `ticks` ({name: physics.tick}) on `battles` battles of
    `map_name`, `rounds` alternating rounds; world steps/s per name (medians) and the ratios."""
    import jax
    import jax.numpy as jnp

    state, make = blob_battles(map_name, battles, chunk, n_ticks)
    fns = {name: make(t) for name, t in ticks.items()}
    finals = {name: jax.block_until_ready(f(state)) for name, f in fns.items()}  # compile + warm-up
    first = next(iter(finals.values()))
    times = {name: [] for name in fns}
    order = list(fns)
    for r in range(rounds):
        for name in order if r % 2 == 0 else order[::-1]:
            t0 = time.perf_counter()
            jax.block_until_ready(fns[name](state))
            times[name].append(time.perf_counter() - t0)
    med = {name: statistics.median(t) for name, t in times.items()}
    base = order[0]
    return {
        "map": map_name,
        "battles": battles,
        "units": int(state.pos.shape[1]),
        "chunk": chunk,
        "rounds": rounds,
        "world_steps_per_s": {n: battles * n_ticks / m for n, m in med.items()},
        "speed_vs_" + base: {n: med[base] / m for n, m in med.items()},
        # per round, so the spread of the ratio shows
        "round_ratios": {n: [a / b for a, b in zip(times[base], times[n])] for n in order[1:]},
        "max_position_gap": {n: float(jnp.abs(f.pos - first.pos).max()) for n, f in finals.items()},
    }


def xla_op_times(run, reps: int = 1):
    """Trace `reps` calls of `run()` (already compiled and warm) with `jax.profiler`: (microseconds,
    calls) per XLA operation, as two Counters; the host's Python frames, the executor and the loops
    around the operations are left out."""
    import collections
    import glob
    import gzip

    import jax

    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            for _ in range(reps):
                jax.block_until_ready(run())
        path = glob.glob(os.path.join(d, "**", "*perfetto_trace.json.gz"), recursive=True)
        if not path:
            raise RuntimeError("jax.profiler wrote no perfetto trace; is this JAX built with the profiler?")
        with gzip.open(path[0]) as f:
            trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    total, calls = collections.Counter(), collections.Counter()
    for e in events:
        name = e.get("name", "")
        if e.get("ph") != "X" or name.startswith(("$", "Thunk", "while", "Pjit", "Common")):
            continue
        total[name] += e["dur"]
        calls[name] += 1
    return total, calls


def profile(map_name: str, battles: int, chunk: int, top: int, n_ticks: int = 40) -> list[dict]:
    """Trace `n_ticks` of today's tick on `map_name` and return the `top` XLA operations by time:
    [{"op", "ms_per_tick", "share", "calls"}], the share of all the operations' time."""
    import jax

    from marl_cluster.sim import physics

    state, make = blob_battles(map_name, battles, chunk, n_ticks)
    run = make(physics.tick)
    jax.block_until_ready(run(state))
    total, calls = xla_op_times(lambda: run(state))
    all_us = sum(total.values()) or 1
    return [{"op": n, "ms_per_tick": us / 1e3 / n_ticks, "share": us / all_us, "calls": calls[n]}
            for n, us in total.most_common(top)]


def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(prog="python -m benchmarks.tick_ab", description=__doc__.splitlines()[0],
                            formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--against", help="a git revision whose physics.py to time beside today's")
    ap.add_argument("--profile", type=int, metavar="N", help="instead: today's tick's N costliest XLA operations")
    ap.add_argument("--maps", nargs="+", default=["flat", "hill", "defense"])
    ap.add_argument("--battles", type=int, default=128)
    ap.add_argument("--chunk", type=int, default=128, help="battles per cache chunk")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", action="store_true", help="one JSON object per map")
    args = ap.parse_args(argv)
    from marl_cluster import parallel

    parallel.use_host_devices(1)  # one device (before JAX starts): the tick's own speed, not the sharding's
    from marl_cluster.sim import maps, physics

    for m in args.maps:
        if m not in maps.MAPS:
            ap.error(f"--maps: {m!r} is unknown; known maps: {', '.join(sorted(maps.MAPS))}")
    for field in ("battles", "chunk", "rounds"):
        if getattr(args, field) < 1:
            ap.error(f"--{field} must be >= 1, got {getattr(args, field)}")
    if (args.against is None) == (args.profile is None):
        ap.error("give one of --against REV (a timing against that revision) or --profile N")
    if args.profile is not None:
        if args.profile < 1:
            ap.error(f"--profile must be >= 1, got {args.profile}")
        for m in args.maps:
            rows = profile(m, args.battles, args.chunk, args.profile)
            if args.json:
                print(json.dumps({"map": m, "battles": args.battles, "ops": rows}), flush=True)
                continue
            print(f"{m}, {args.battles} battles: ms per tick, share of the ops' time, op")
            for r in rows:
                print(f"  {r['ms_per_tick']:7.3f}  {100 * r['share']:5.1f} %  {r['op']}")
        return 0
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        old = load_physics_at(args.against, repo)
    except ValueError as e:
        ap.error(str(e))
    for m in args.maps:
        row = measure(m, {args.against: old.tick, "today": physics.tick}, args.battles, args.chunk, args.rounds)
        if args.json:
            print(json.dumps(row), flush=True)
        else:
            ws, sp = row["world_steps_per_s"], row[f"speed_vs_{args.against}"]
            print(f"{m:8s} {row['battles']} battles, {row['units']} units: {args.against} {ws[args.against]:,.0f}, "
                  f"today {ws['today']:,.0f} world steps/s: x{sp['today']:.2f} "
                  f"(rounds {', '.join(f'{r:.2f}' for r in row['round_ratios']['today'])}; "
                  f"positions apart by up to {row['max_position_gap']['today']:.3g})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
