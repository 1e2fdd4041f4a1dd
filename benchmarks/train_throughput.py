"""End-to-end training throughput: environment decisions per second including the PPO update.

    python -m benchmarks.train_throughput                         # fast + paper, k=4 + independent, hill
    python -m benchmarks.train_throughput --presets fast --ks 4 --devices 1 2 --json
    python -m benchmarks.train_throughput --presets fast --ks 4 --buffers images units
    python -m benchmarks.train_throughput --presets fast --ks 45 --buffers images units --interleave
    python -m benchmarks.train_throughput --presets fast --ks 4 --variants - n_epochs=2 n_minibatches=2 --interleave

A decision is one battle advancing one decision step (frame_skip ticks). One update is a rollout
of n_steps decisions in every battle (cluster -> observe -> network -> execute -> ticks) and the
PPO epochs over it, so decisions per second = battles x n_steps / seconds per update. Each
configuration runs in a fresh subprocess, so its compile time and peak RSS are its own. `k` 45
means the independent decomposition (every allied unit its own group), and so does `k` 0 on any
map, e.g. a scaled one (`--map flat_x2`: flat scaled by 2, 180 v 180; issue 18). Every row says
what the rollout buffer keeps per decision (`buffer_bytes_per_decision`: the trajectory's bytes
over battles x n_steps, from its shapes).

`--interleave` compiles every configuration in one process instead and times their updates in
turn, round after round (the order reversed every other round), so load from other work on a
shared machine falls on all of them alike; it prints each one's median and its ratio to the
first. Peak RSS is then the process's, not a configuration's.

`--variants` compares changes of the training config itself, each a comma-separated list of
FIELD=VALUE (as `experiments.run --set` takes them, e.g. `n_epochs=2,n_minibatches=2`), `-` the
config unchanged: what a change that alters what is learned would buy in speed, before its
ablation decides whether it is worth it.
"""

from __future__ import annotations

import argparse
import json
import sys

from benchmarks.common import emit, run_grid
from marl_cluster import parallel

COLUMNS = [
    ("map", ""), ("preset", ""), ("decomposition", ""), ("groups", "d"), ("battles", "d"), ("devices", "d"),
    ("buffer", ""), ("variant", ""), ("decisions_per_s", ",.0f"), ("update_s", ".2f"), ("compile_s", ".1f"),
    ("peak_rss_mb", ".0f"),
]


def variant_overrides(variant: str) -> list[str]:
    """The FIELD=VALUE items of one `--variants` entry ('-': none)."""
    return [] if variant == "-" else [v.strip() for v in variant.split(",") if v.strip()]


def config(map_name: str, preset: str, k: int, battles: int, buffer: str, variant: str = "-"):
    """The training config of one configuration; a ValueError naming a bad field of `variant`."""
    import dataclasses

    from marl_cluster import runs
    from marl_cluster.env import default_train_config

    decomposition = _decomposition(k)
    cfg = default_train_config(map_name, preset, n_battles=battles, decomposition=decomposition,
                               k=4 if decomposition == "independent" else k)
    return runs.apply_overrides(dataclasses.replace(cfg, buffer=buffer), variant_overrides(variant))


def build(map_name: str, preset: str, k: int, battles: int, devices: int, buffer: str, variant: str = "-"):
    """(config, groups per battle, compiled update, initial state, compile seconds) of one
    configuration."""
    import time

    from marl_cluster import parallel
    from marl_cluster.agents.train import compile_trainer, make_train

    cfg = config(map_name, preset, k, battles, buffer, variant)
    trainer = make_train(cfg)
    compiled = compile_trainer(trainer, parallel.resolve_devices(devices))
    state = compiled.init()
    t0 = time.perf_counter()
    update = compiled.update.lower(state).compile()
    return cfg, trainer.env.n_groups, update, state, time.perf_counter() - t0, trainer


def _decomposition(k: int) -> str:
    return "independent" if k in (0, 45) else "kmeans"


def buffer_bytes_per_decision(trainer, cfg) -> float:
    """Bytes of one rollout's trajectory (what the update keeps for its epochs) per decision, from
    its shapes (`jax.eval_shape`, nothing runs)."""
    import jax

    from marl_cluster.agents import train

    state = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    traj = jax.eval_shape(lambda s: train.rollout(trainer.parts, s).traj, state)
    total = sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(traj))
    return total / (cfg.env.sim.n_battles * cfg.n_steps)


def measure(map_name: str, preset: str, k: int, battles: int, devices: int, buffer: str, repeats: int,
            variant: str = "-") -> dict:
    """Time `repeats` PPO updates of one configuration (in a fresh process)."""
    from marl_cluster import parallel

    parallel.use_host_devices(max(devices, parallel.usable_cores()))
    from benchmarks.common import peak_rss_mb, time_compiled

    cfg, groups, update, state, compile_s, trainer = build(map_name, preset, k, battles, devices, buffer, variant)
    decomposition = _decomposition(k)
    devs = parallel.resolve_devices(devices)
    box = [state]

    def run():
        box[0], m = update(box[0])
        return box[0]

    median, times = time_compiled(run, repeats)
    return {
        "map": map_name, "preset": preset, "decomposition": decomposition, "groups": groups,
        "battles": battles, "devices": len(devs), "buffer": buffer, "variant": variant, "n_steps": cfg.n_steps,
        "n_epochs": cfg.n_epochs, "n_minibatches": cfg.n_minibatches, "decisions_per_update": cfg.steps_per_update,
        "decisions_per_s": cfg.steps_per_update / median, "update_s": median, "update_times_s": times,
        "compile_s": compile_s, "peak_rss_mb": peak_rss_mb(),
        "buffer_bytes_per_decision": buffer_bytes_per_decision(trainer, cfg),
    }


def interleave(map_name: str, grid: list[tuple], repeats: int) -> list[dict]:
    """Every configuration of `grid` in this process, their updates timed in turn (see the module
    docstring); one row per configuration with its median seconds per update. The caller asks for
    the devices before JAX loads (`main`)."""
    import statistics
    import time

    import jax

    runs = []
    for p, k, b, d, buf, var in grid:
        print(f"  compiling {map_name},{p},{k},{b},{d},{buf},{var} ...", file=sys.stderr, flush=True)
        cfg, groups, update, state, compile_s, _ = build(map_name, p, k, b, d, buf, var)
        state, _ = update(state)  # warm-up
        jax.block_until_ready(state)
        runs.append({"cfg": cfg, "update": update, "state": state, "times": [],
                     "row": {"map": map_name, "preset": p, "groups": groups, "battles": b,
                             "devices": d, "buffer": buf, "variant": var, "compile_s": compile_s}})
    for r in range(repeats):
        for run in runs if r % 2 == 0 else runs[::-1]:
            t0 = time.perf_counter()
            run["state"], _ = run["update"](run["state"])
            jax.block_until_ready(run["state"])
            run["times"].append(time.perf_counter() - t0)
    rows = []
    for run in runs:
        median = statistics.median(run["times"])
        rows.append({**run["row"], "decomposition": run["cfg"].env.decomposition,
                     "update_s": median, "update_times_s": run["times"],
                     "decisions_per_s": run["cfg"].steps_per_update / median,
                     "vs_first": median / statistics.median(runs[0]["times"])})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.train_throughput", description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="hill")
    ap.add_argument("--presets", nargs="+", default=["fast", "paper"])
    ap.add_argument("--ks", nargs="+", type=int, default=[4, 45],
                    help="groups; 0 or 45 = independent (every ally its own group)")
    ap.add_argument("--battles", nargs="+", type=int, default=[256])
    ap.add_argument("--devices", nargs="+", type=int, default=[parallel.usable_cores()],
                    help="device counts to compare (default: one per core)")
    ap.add_argument("--buffers", nargs="+", default=["images"], help="images | units")
    ap.add_argument("--variants", nargs="+", default=["-"], metavar="FIELD=V[,FIELD=V]",
                    help="training-config changes to compare ('-': none), e.g. - n_epochs=2 n_minibatches=2")
    ap.add_argument("--repeats", type=int, default=3, help="timed updates per configuration")
    ap.add_argument("--json", action="store_true", help="one JSON object per configuration")
    ap.add_argument("--interleave", action="store_true",
                    help="time all configurations in turn in one process (median and ratio to the first)")
    ap.add_argument("--one", help=argparse.SUPPRESS)  # internal: run one configuration, print JSON
    args = ap.parse_args(argv)
    if args.one:
        m, p, k, b, d, buf, var = args.one.split(",", 6)  # a variant holds commas of its own
        print(json.dumps(measure(m, p, int(k), int(b), int(d), buf, args.repeats, var)))
        return 0
    if args.interleave:
        # every configuration runs in this process: its devices must be asked for before anything
        # imports JAX (the map registry below does), or XLA starts with one CPU device
        parallel.use_host_devices(max(args.devices + [parallel.usable_cores()]))
    from marl_cluster.config import BUFFER_NAMES, PRESETS
    from marl_cluster.sim.maps import get_map

    try:
        get_map(args.map)
    except ValueError as e:
        ap.error(f"--map: {e}")
    for p in args.presets:
        if p not in PRESETS:
            ap.error(f"--presets: {p!r} is unknown; known presets: {', '.join(PRESETS)}")
    for b in args.buffers:
        if b not in BUFFER_NAMES:
            ap.error(f"--buffers: {b!r} is unknown; choose from {', '.join(BUFFER_NAMES)}")
    if any(v < 0 for v in args.ks):
        ap.error(f"--ks must all be >= 0 (0: independent), got {args.ks}")
    for name, values in (("--battles", args.battles), ("--devices", args.devices)):
        if any(v < 1 for v in values):
            ap.error(f"{name} must all be positive, got {values}")
    for b in args.battles:
        for d in args.devices:
            if b % d:
                ap.error(f"--battles {b} is not divisible by --devices {d}")
    grid = [(p, k, b, d, buf, var) for p in args.presets for k in args.ks for b in args.battles
            for buf in args.buffers for var in args.variants for d in args.devices]
    if not args.interleave:
        # the checks below build configs (a scenario's arrays): keep this parent process, which only
        # launches the timed ones, off an accelerator whose memory they need
        import jax

        jax.config.update("jax_platforms", "cpu")
    for p, k, b, _, buf, var in grid:  # a bad configuration or variant, before anything compiles
        try:
            config(args.map, p, k, b, buf)
        except ValueError as e:
            ap.error(str(e))
        try:
            config(args.map, p, k, b, buf, var)
        except ValueError as e:
            ap.error(f"--variants {var!r}: {e}")
    if args.interleave:
        rows = interleave(args.map, grid, args.repeats)
        cols = [c for c in COLUMNS if c[0] != "peak_rss_mb"] + [("vs_first", ".3f")]
        emit(rows, cols, args.json)
        return 0
    configs = [f"{args.map},{p},{k},{b},{d},{buf},{var}" for p, k, b, d, buf, var in grid]
    rows = run_grid("benchmarks.train_throughput", configs, ["--repeats", str(args.repeats)], COLUMNS, args.json,
                    "decisions_per_s")
    if rows is None:
        return 1
    if not args.json:
        base = {(r["preset"], r["groups"], r["battles"], r["buffer"], r["variant"]): r
                for r in rows if r["devices"] == 1}
        for r in rows:
            b = base.get((r["preset"], r["groups"], r["battles"], r["buffer"], r["variant"]))
            if b is not None and r["devices"] > 1:
                print(f"{r['preset']} groups={r['groups']}: {r['devices']} devices / 1 device = "
                      f"{r['decisions_per_s'] / b['decisions_per_s']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
