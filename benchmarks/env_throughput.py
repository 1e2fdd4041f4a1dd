"""World-step throughput of the battle simulator under scripted armies.

    python -m benchmarks.env_throughput                  # every map, batches 256 1024 4096
    python -m benchmarks.env_throughput --maps flat --batches 1024 --devices 1 2 --json
    python -m benchmarks.env_throughput --maps hill --jaxmarl   # the JaxMARL adapter's step against ours
    python -m benchmarks.env_throughput --vs-smax --batches 256 1024   # JaxMARL's SMAX beside ours, same run
    python -m benchmarks.env_throughput --maps flat_x0.57735 flat flat_x1.41421 flat_x2 --batches 64
                                                        # scaled maps (MAP_xS): 15, 45, 90, 180 v as many

A world step is one battle advanced one tick. Each configuration runs in a fresh subprocess, so
its compile time and peak RSS are its own. On a CPU each core is exposed as an XLA device and the
battles are sharded over `--devices` (XLA runs one device's program on one thread).
"""

from __future__ import annotations

import argparse
import json
import sys

from benchmarks.common import run_grid
from marl_cluster import parallel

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

    parallel.use_host_devices(max(devices, parallel.usable_cores()))
    import time

    import jax

    from benchmarks.common import peak_rss_mb, time_compiled, tree_mb
    from marl_cluster.sim import maps, rollout, scripted

    scenario = None
    # 45 v 45 where the map can place it, else 45 against the map's enemies, else its own armies;
    # a scaled map (MAP_xS, issue 18's scaling study) always plays its own
    scaled = map_name not in maps.MAPS
    for armies in ((None, None),) if scaled else ((45, 45), (45, None), (None, None)):
        try:
            scenario = maps.make_scenario(map_name, *armies)
            break
        except ValueError:
            continue
    devs = parallel.resolve_devices(devices)
    parallel.check_divisible("batch", batch, len(devs))
    controller = scripted.blob if scaled else scripted.get_controller("blob", map_name)
    n_dec = max(1, ticks // frame_skip)
    chunk = chunk or parallel.cache_battles(scenario.n_allies + scenario.n_enemies)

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
        "chunk": parallel.chunk_size(batch // len(devs), chunk),  # battles a device steps at a time
        "ticks": n_dec * frame_skip,
        "world_steps_per_s": batch * n_dec * frame_skip / median,
        "compile_s": compile_s,
        "state_mb": tree_mb(state),
        "peak_rss_mb": peak_rss_mb(),
    }


def measure_decision(map_name: str, batch: int, devices: int, resolution: int, k: int, frame_skip: int,
                     repeats: int, chunk: int) -> dict:
    """Time the decision-level step (execute -> frame_skip ticks -> cluster -> observe) for `batch`
    battles, and separately its physics and its clustering + rasterising."""
    from marl_cluster import parallel

    parallel.use_host_devices(max(devices, parallel.usable_cores()))
    import time

    import jax
    import jax.numpy as jnp

    from benchmarks.common import peak_rss_mb, time_compiled
    from marl_cluster.config import EnvConfig, SimConfig
    from marl_cluster.env import ClusterEnv
    from marl_cluster.sim import rollout

    try:
        sim = SimConfig(map=map_name, n_battles=batch, n_enemies=45, frame_skip=frame_skip)
        env = ClusterEnv(EnvConfig(sim=sim, k=k, resolution=resolution))
    except ValueError:  # a map too small for 45 enemies runs at its own enemy count
        sim = SimConfig(map=map_name, n_battles=batch, frame_skip=frame_skip)
        env = ClusterEnv(EnvConfig(sim=sim, k=k, resolution=resolution))
    params = env.default_params()
    chunk = chunk or parallel.cache_battles(env.scenario.n_allies + env.scenario.n_enemies)
    devs = parallel.resolve_devices(devices)
    parallel.check_divisible("batch", batch, len(devs))
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    _, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    actions = jnp.zeros((batch,) + env.action_shape)

    def full(state, keys, actions):
        step = jax.vmap(lambda a: env.step(a[0], a[1], a[2], params))
        out = parallel.in_chunks(step, (keys, state, actions), chunk)
        return out[1], out[0]

    def physics(state, keys, actions):
        ticks = jax.vmap(lambda b: rollout.run_ticks(b, params.scenario, frame_skip)[0])
        return parallel.in_chunks(ticks, state.battle, chunk)

    def cluster_observe(state, keys, actions):
        def one(k, s):
            g = env.cluster(k, s.battle, s.groups)
            return env.observe(s.battle, g, params)

        return jax.vmap(one)(keys, state)

    row = {"map": map_name, "batch": batch, "allies": env.scenario.n_allies, "enemies": env.scenario.n_enemies,
           "devices": len(devs), "k": k, "resolution": resolution, "frame_skip": frame_skip}
    times = {}
    for name, fn in (("step", full), ("physics", physics), ("cluster_observe", cluster_observe)):
        f = jax.jit(parallel.over_devices(fn, devs, n_args=3))
        t0 = time.perf_counter()
        c = f.lower(state, keys, actions).compile()
        row[f"compile_{name}_s"] = time.perf_counter() - t0
        times[name], _ = time_compiled(lambda c=c: c(state, keys, actions), repeats)
    row["decisions_per_s"] = batch / times["step"]
    row["world_steps_per_s"] = batch * frame_skip / times["step"]
    row["physics_s"] = times["physics"]
    row["cluster_observe_s"] = times["cluster_observe"]
    row["cluster_observe_over_physics"] = times["cluster_observe"] / times["physics"]
    row["compile_s"] = row["compile_step_s"]
    row["peak_rss_mb"] = peak_rss_mb()
    return row


def measure_jaxmarl(map_name: str, batch: int, devices: int, resolution: int, k: int, frame_skip: int,
                    repeats: int, chunk: int) -> dict:
    """Time the JaxMARL adapter's step (`compat.jaxmarl`, discrete actions, its own auto-reset and
    flat observations) against `ClusterEnv.step` given the same group actions, on `batch` battles."""
    from marl_cluster import parallel

    parallel.use_host_devices(max(devices, parallel.usable_cores()))
    import time

    import jax
    import jax.numpy as jnp

    from benchmarks.common import peak_rss_mb, time_compiled
    from marl_cluster.compat.jaxmarl import COMPASS, JaxMARLClusterEnv, JaxMARLConfig
    from marl_cluster.config import EnvConfig, SimConfig

    try:
        sim = SimConfig(map=map_name, n_battles=batch, n_enemies=45, frame_skip=frame_skip)
        adapter = JaxMARLClusterEnv(JaxMARLConfig(EnvConfig(sim=sim, k=k, resolution=resolution)))
    except ValueError:  # a map too small for 45 enemies runs at its own enemy count
        sim = SimConfig(map=map_name, n_battles=batch, frame_skip=frame_skip)
        adapter = JaxMARLClusterEnv(JaxMARLConfig(EnvConfig(sim=sim, k=k, resolution=resolution)))
    env, params = adapter.base, adapter.params
    chunk = chunk or parallel.cache_battles(env.scenario.n_allies + env.scenario.n_enemies)
    devs = parallel.resolve_devices(devices)
    parallel.check_divisible("batch", batch, len(devs))
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    _, state = jax.jit(jax.vmap(adapter.reset))(keys)
    # [B, G] compass moves that change with the battle and the group, and the same as group actions
    moves = (jnp.arange(batch)[:, None] + jnp.arange(env.n_groups)[None, :]) % len(COMPASS)
    compass = jnp.asarray(COMPASS)

    def ours(state, keys, moves):
        step = jax.vmap(lambda a: env.step(a[0], a[1], compass[a[2]], params))
        out = parallel.in_chunks(step, (keys, state, moves), chunk)
        return out[1], out[0]

    def theirs(state, keys, moves):
        def one(a):
            key, s, m = a
            return adapter.step(key, s, {ag: m[i] for i, ag in enumerate(adapter.agents)})

        out = parallel.in_chunks(jax.vmap(one), (keys, state, moves), chunk)
        return out[1], out[0]

    row = {"map": map_name, "batch": batch, "allies": env.scenario.n_allies, "enemies": env.scenario.n_enemies,
           "devices": len(devs), "k": k, "resolution": resolution, "frame_skip": frame_skip}
    times = {}
    for name, fn in (("ours", ours), ("jaxmarl", theirs)):
        f = jax.jit(parallel.over_devices(fn, devs, n_args=3))
        t0 = time.perf_counter()
        c = f.lower(state, keys, moves).compile()
        row[f"compile_{name}_s"] = time.perf_counter() - t0
        times[name], _ = time_compiled(lambda c=c: c(state, keys, moves), repeats)
        row[f"{name}_decisions_per_s"] = batch / times[name]
    row["jaxmarl_over_ours"] = times["jaxmarl"] / times["ours"]
    row["peak_rss_mb"] = peak_rss_mb()
    return row


def measure_vs_smax(batch: int, devices: int, ticks: int, repeats: int, chunk: int) -> dict:
    """Flat 45 v 45 Stalkers here and in JaxMARL's SMAX, `batch` battles each, timed in turn.

    Ours: the scripted blob against the map's enemies, `frame_skip` 8 (`measure`). SMAX:
    `HeuristicEnemySMAX` with a `Scenario` of 45 + 45 Stalkers (unit type 2) on a 64 x 64 map, each
    ally's action drawn uniformly from its `get_avail_actions`, each env step 8 world steps of 1/16
    s. Both are vmapped over the same battles, scanned, jitted and sharded over the same devices, and
    timed in alternating rounds. Reported in world ticks per second and in game seconds simulated
    per second, so that a change of either simulator's tick length cannot flatter the ratio (today
    both ticks are 1/16 s). SMAX's step resets finished battles; ours keeps a finished battle
    frozen, which costs the same arithmetic under vmap. SMAX runs at a few thousand world steps/s
    here, so 4,096 battles take it minutes per timed call.
    """
    from marl_cluster import parallel

    parallel.use_host_devices(max(devices, parallel.usable_cores()))
    import statistics
    import time

    import jax
    import jax.numpy as jnp
    import jaxmarl
    from jaxmarl.environments.smax import Scenario

    from benchmarks.common import peak_rss_mb
    from marl_cluster.sim import maps, rollout, scripted

    devs = parallel.resolve_devices(devices)
    parallel.check_divisible("batch", batch, len(devs))
    frame_skip = 8
    n_dec = max(1, ticks // frame_skip)

    scenario = maps.make_scenario("flat", 45, 45)
    controller = scripted.get_controller("blob", "flat")
    chunk = chunk or parallel.cache_battles(90)

    def ours(state):
        def body(s, _):
            return rollout.batched_decision_step(s, scenario, controller, frame_skip, chunk)[0], None

        return jax.lax.scan(body, state, None, length=n_dec)[0]

    stalkers = Scenario(unit_types=jnp.full((90,), 2, jnp.uint8), num_allies=45, num_enemies=45,
                        smacv2_position_generation=False, smacv2_unit_type_generation=False)
    smax = jaxmarl.make("HeuristicEnemySMAX", scenario=stalkers, map_width=64, map_height=64)
    smax_ticks = smax.world_steps_per_env_step
    n_smax = max(1, ticks // smax_ticks)

    def smax_one(key, state):
        def body(c, _):
            key, st = c
            key, k_act, k_step = jax.random.split(key, 3)
            avail = smax.get_avail_actions(st)
            ks = jax.random.split(k_act, smax.num_allies)
            acts = {a: jax.random.categorical(ks[i], jnp.log(avail[a].astype(jnp.float32)))
                    for i, a in enumerate(smax.agents)}
            _, st, _, _, _ = smax.step(k_step, st, acts)
            return (key, st), None

        return jax.lax.scan(body, (key, state), None, length=n_smax)[0][1]

    def theirs(keys, states):
        return parallel.in_chunks(jax.vmap(lambda a: smax_one(*a)), (keys, states), chunk)

    our_state = rollout.reset_batch(jax.random.PRNGKey(0), scenario, batch)
    keys = jax.random.split(jax.random.PRNGKey(1), batch)
    _, smax_state = jax.jit(jax.vmap(smax.reset))(keys)
    f_ours = jax.jit(parallel.over_devices(ours, devs)).lower(our_state).compile()
    f_smax = jax.jit(parallel.over_devices(theirs, devs, n_args=2)).lower(keys, smax_state).compile()
    runs = {"ours": lambda: f_ours(our_state), "smax": lambda: f_smax(keys, smax_state)}
    for f in runs.values():
        jax.block_until_ready(f())
    times = {name: [] for name in runs}
    for r in range(repeats):
        for name in (("ours", "smax") if r % 2 == 0 else ("smax", "ours")):
            t0 = time.perf_counter()
            jax.block_until_ready(runs[name]())
            times[name].append(time.perf_counter() - t0)
    t_ours, t_smax = statistics.median(times["ours"]), statistics.median(times["smax"])
    ours_ticks = batch * n_dec * frame_skip / t_ours
    smax_ticks_s = batch * n_smax * smax_ticks / t_smax
    ours_game = ours_ticks * scenario.params.dt
    smax_game = smax_ticks_s * smax.time_per_step
    return {
        "batch": batch, "devices": len(devs), "units": "45 v 45 Stalkers",
        "ours_world_steps_per_s": ours_ticks, "smax_world_steps_per_s": smax_ticks_s,
        "ratio_world_steps": ours_ticks / smax_ticks_s,
        "ours_game_s_per_s": ours_game, "smax_game_s_per_s": smax_game, "ratio_game_s": ours_game / smax_game,
        "ours_tick_s": scenario.params.dt, "smax_tick_s": smax.time_per_step,
        "ours_times_s": times["ours"], "smax_times_s": times["smax"], "peak_rss_mb": peak_rss_mb(),
    }


SMAX_COLUMNS = [
    ("batch", "d"), ("devices", "d"), ("ours_world_steps_per_s", ",.0f"), ("smax_world_steps_per_s", ",.0f"),
    ("ratio_world_steps", ".1f"), ("ours_game_s_per_s", ",.0f"), ("smax_game_s_per_s", ",.0f"),
    ("ratio_game_s", ".1f"),
]

DECISION_COLUMNS = [
    ("map", ""), ("batch", "d"), ("devices", "d"), ("k", "d"), ("resolution", "d"),
    ("decisions_per_s", ",.0f"), ("world_steps_per_s", ",.0f"), ("cluster_observe_over_physics", ".2f"),
    ("compile_s", ".1f"), ("peak_rss_mb", ".0f"),
]
# the decision step's obs is returned, so it is timed with both rasterisations (step and auto-reset)
JAXMARL_COLUMNS = [
    ("map", ""), ("batch", "d"), ("devices", "d"), ("k", "d"), ("resolution", "d"),
    ("ours_decisions_per_s", ",.0f"), ("jaxmarl_decisions_per_s", ",.0f"), ("jaxmarl_over_ours", ".2f"),
    ("compile_jaxmarl_s", ".1f"), ("peak_rss_mb", ".0f"),
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.env_throughput", description=__doc__.splitlines()[0])
    ap.add_argument("--maps", nargs="+", default=["flat", "hill", "defense"])
    ap.add_argument("--batches", nargs="+", type=int, default=[256, 1024, 4096])
    ap.add_argument("--devices", nargs="+", type=int, default=[parallel.usable_cores()],
                    help="device counts to compare (default: one per core)")
    ap.add_argument("--chunk", type=int, default=0,
                    help="battles a device steps at a time (0, the default: by army size, about 1.5M "
                         "unit pairs a chunk, parallel.cache_battles)")
    ap.add_argument("--ticks", type=int, default=320, help="world ticks timed per run")
    ap.add_argument("--frame-skip", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true", help="one JSON object per configuration")
    ap.add_argument("--decision", action="store_true",
                    help="time the decision-level env step (cluster + observe + physics) instead")
    ap.add_argument("--jaxmarl", action="store_true",
                    help="time the JaxMARL adapter's step (compat.jaxmarl, discrete actions) against the "
                         "decision-level env's own; needs the jaxmarl extra")
    ap.add_argument("--vs-smax", action="store_true",
                    help="time JaxMARL's SMAX (HeuristicEnemySMAX, 45 v 45 Stalkers, random available "
                         "actions) beside flat 45 v 45 in the same process; needs the jaxmarl extra")
    ap.add_argument("--resolutions", nargs="+", type=int, default=[32, 84],
                    help="image sizes (--decision, --jaxmarl)")
    ap.add_argument("--k", type=int, default=4, help="groups (--decision, --jaxmarl)")
    ap.add_argument("--one", help=argparse.SUPPRESS)  # internal: run one configuration, print JSON
    args = ap.parse_args(argv)
    if args.one:
        parts = args.one.split(",")
        m, b, d = parts[0], int(parts[1]), int(parts[2])
        if parts[0] == "smax":  # smax,b,d
            row = measure_vs_smax(b, d, args.ticks, args.repeats, args.chunk)
        elif len(parts) == 5:  # m,b,d,r,jaxmarl
            row = measure_jaxmarl(m, b, d, int(parts[3]), args.k, args.frame_skip, args.repeats, args.chunk)
        elif len(parts) == 4:
            row = measure_decision(m, b, d, int(parts[3]), args.k, args.frame_skip, args.repeats, args.chunk)
        else:
            row = measure(m, b, d, args.chunk, args.ticks, args.frame_skip, args.repeats)
        print(json.dumps(row))
        return 0
    from marl_cluster.sim.maps import get_map

    for m in args.maps:
        try:
            get_map(m)
        except ValueError as e:
            ap.error(str(e))
    if args.chunk < 0:
        ap.error(f"--chunk must be 0 (by army size) or a positive number of battles, got {args.chunk}")
    for b in args.batches:
        if b < 1:
            ap.error(f"--batches must be positive, got {b}")
    modes = [f for f, on in (("--decision", args.decision), ("--jaxmarl", args.jaxmarl),
                             ("--vs-smax", args.vs_smax)) if on]
    if len(modes) > 1:
        ap.error(f"{' and '.join(modes)} time different things; give one of them")
    if args.jaxmarl or args.vs_smax:
        import importlib.util

        if importlib.util.find_spec("jaxmarl") is None:
            ap.error(f"{modes[0]} needs JaxMARL, the optional extra: pip install -e '.[jaxmarl]' (Python >= 3.11)")
    if args.vs_smax:
        configs = [f"smax,{b},{d}" for b in args.batches for d in args.devices]
        flags = ["--chunk", str(args.chunk), "--ticks", str(args.ticks), "--repeats", str(args.repeats)]
        rows = run_grid("benchmarks.env_throughput", configs, flags, SMAX_COLUMNS, args.json,
                        "ours_world_steps_per_s")
        if rows is None:
            return 1
        if not args.json:
            best = max(rows, key=lambda r: r["ours_world_steps_per_s"])
            print(f"at our best batch ({best['batch']}): ours {best['ours_world_steps_per_s']:,.0f} world steps/s, "
                  f"SMAX {best['smax_world_steps_per_s']:,.0f} in the same run: {best['ratio_world_steps']:.1f}x "
                  f"({best['ratio_game_s']:.1f}x in game seconds; ticks of {best['ours_tick_s']:.4f} s and "
                  f"{best['smax_tick_s']:.4f} s)")
        return 0
    extra = args.resolutions if (args.decision or args.jaxmarl) else [None]
    columns = JAXMARL_COLUMNS if args.jaxmarl else DECISION_COLUMNS if args.decision else COLUMNS
    tail = ",jaxmarl" if args.jaxmarl else ""
    configs = [f"{m},{b},{d}" + (f",{r}{tail}" if r else "")
               for m in args.maps for b in args.batches for d in args.devices for r in extra]
    flags = ["--k", str(args.k), "--chunk", str(args.chunk), "--ticks", str(args.ticks),
             "--frame-skip", str(args.frame_skip), "--repeats", str(args.repeats)]
    headline = "jaxmarl_decisions_per_s" if args.jaxmarl else "world_steps_per_s"
    if run_grid("benchmarks.env_throughput", configs, flags, columns, args.json, headline) is None:
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
