"""Train the hierarchical policy with PPO.

    python -m experiments.run hill                      # fast preset, K-means k=4, until solved
    python -m experiments.run flat --decomposition independent --battles 256 --total-steps 2e6
    python -m experiments.run hill --out runs/h1 --resume
    python -m experiments.run hill --set lr=1e-4 --set env.kmeans_iters=5

Writes into the run directory: config.json, metrics.csv (one row per chunk of updates and seed),
a TensorBoard event file under tb/, orbax checkpoints (checkpoints/latest, checkpoints/best),
curves.png (the paper's Figure 3 for this run), eval.json (win rate over --eval-episodes battles
with a 95% interval) and eval.gif (one evaluation battle).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def build_config(args):
    """The validated TrainConfig from the command line (raises ValueError naming the field)."""
    from marl_cluster.config import override
    from marl_cluster.env import default_train_config

    kw = {}
    if args.battles is not None:
        kw["n_battles"] = args.battles
    cfg = default_train_config(args.map, args.preset, decomposition=args.decomposition, k=args.k, **kw)
    import dataclasses

    top = {"seed": args.seed, "n_seeds": args.seeds}
    if args.total_steps is not None:
        top["total_steps"] = int(float(args.total_steps))
    if args.updates_per_chunk is not None:
        top["updates_per_chunk"] = args.updates_per_chunk
    # --set first: a tiny --total-steps is only valid once --set n_steps=... has shortened the rollout
    for item in args.set or []:
        if "=" not in item:
            raise ValueError(f"--set expects FIELD=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        cfg = override(cfg, key.strip(), value.strip())
    return dataclasses.replace(cfg, **top)


def json_load(path: str):
    with open(path) as f:
        return json.load(f)


def default_out(cfg) -> str:
    e = cfg.env
    k = "all" if e.decomposition == "independent" else e.k
    return os.path.join("runs", f"{e.sim.map}_{e.decomposition}_k{k}_{cfg.preset}_seed{cfg.seed}")


def differences(old, new, prefix: str = "") -> list[str]:
    """'field: old -> new' for every leaf in which two nested dicts differ (dotted names)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new)):
            name = f"{prefix}{key}"
            if key not in old or key not in new:
                out.append(f"{name}: {old.get(key, '(absent)')!r} -> {new.get(key, '(absent)')!r}")
            else:
                out += differences(old[key], new[key], name + ".")
        return out
    return [] if old == new else [f"{prefix[:-1] if prefix.endswith('.') else prefix}: {old!r} -> {new!r}"]


def claim_dir(out: str, name: str, ident: dict, resume: bool, what: str) -> None:
    """Create `out` holding `ident` as `out/name`, refusing to mix two different {what}s in one
    directory, to restart one without --resume, or to resume one that is not there."""
    path = os.path.join(out, name)
    if os.path.exists(path):
        held = json_load(path)
        if held != ident:
            diff = differences(held, ident)
            shown = "; ".join(diff[:5]) + (f"; and {len(diff) - 5} more" if len(diff) > 5 else "")
            raise ValueError(f"{out} holds a different {what} (its {name} differs: {shown}); "
                             "pass the same settings again or choose another --out")
        if not resume:
            raise ValueError(f"{out} already holds this {what}; pass --resume to continue it or choose another --out")
    elif resume:
        raise ValueError(f"--resume: {out} holds no {what} (no {name})")
    os.makedirs(out, exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(ident, f, indent=2)
    os.replace(path + ".tmp", path)


def prepare_run_dir(out: str, cfg_dict: dict, resume: bool) -> None:
    """Create the run directory, refusing to mix two different runs in one."""
    claim_dir(out, "config.json", cfg_dict, resume, "run")


def main(argv: list[str] | None = None) -> int:
    from marl_cluster import parallel

    parallel.use_host_devices()
    ap = argparse.ArgumentParser(prog="python -m experiments.run", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("map", nargs="?", default="hill")
    ap.add_argument("--decomposition", default="kmeans", help="kmeans | independent | grid")
    ap.add_argument("--k", type=int, default=4, help="groups (kmeans, grid)")
    ap.add_argument("--preset", default="fast", help="paper | fast | smoke")
    ap.add_argument("--battles", type=int, default=None, help="battles side by side (default 256)")
    ap.add_argument("--total-steps", default=None, help="environment decisions to train for")
    ap.add_argument("--seeds", type=int, default=1, help="seeds trained at once (vmapped)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--updates-per-chunk", type=int, default=None)
    ap.add_argument("--devices", type=int, default=None,
                    help="devices per process to shard the battles over (default: all; on a CPU, one per core)")
    ap.add_argument("--coordinator", default=None,
                    help="host:port of process 0 in a multi-process run (or JAX_COORDINATOR_ADDRESS)")
    ap.add_argument("--num-processes", type=int, default=None, help="processes in the run (or JAX_NUM_PROCESSES)")
    ap.add_argument("--process-id", type=int, default=None, help="this process, 0-based (or JAX_PROCESS_ID)")
    ap.add_argument("--dist-timeout", type=int, default=120,
                    help="seconds to wait for the other processes at start, or for a silent one to count as dead")
    ap.add_argument("--out", default=None, help="run directory (default runs/MAP_DECOMP_kK_PRESET_seedS)")
    ap.add_argument("--resume", action="store_true", help="continue from the latest checkpoint")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override any config field")
    ap.add_argument("--target-win-rate", type=float, default=0.9,
                    help="stop early once every seed's win rate over a chunk reaches this (>1: never)")
    ap.add_argument("--eval-episodes", type=int, default=1000)
    ap.add_argument("--no-gif", action="store_true")
    ap.add_argument("--max-chunks", type=int, default=None,
                    help="stop after this many chunks in this invocation (continue later with --resume)")
    args = ap.parse_args(argv)
    from marl_cluster import distributed

    try:
        dist = distributed.resolve(args.coordinator, args.num_processes, args.process_id, args.dist_timeout)
    except ValueError as e:
        ap.error(str(e))
    distributed.initialize(dist)  # before anything touches a device (building a map does)
    try:
        cfg = build_config(args)
        if args.eval_episodes < 1:
            raise ValueError(f"--eval-episodes must be >= 1, got {args.eval_episodes}")
        out = args.out or default_out(cfg)
        check_launch(out, dist.num_processes, args.resume)
    except ValueError as e:
        ap.error(str(e))
    try:
        from marl_cluster.config import config_to_dict

        devices = mesh_devices(args.devices)
        parallel.check_divisible("--battles (n_battles)", cfg.env.sim.n_battles, len(devices))
        if distributed.is_primary():
            prepare_run_dir(out, config_to_dict(cfg), args.resume)
            write_launch(out, dist.num_processes)
    except ValueError as e:
        ap.error(str(e))
    return train(cfg, out, args, devices)


def mesh_devices(per_process: int | None) -> list:
    """The first `per_process` local devices of every process (all if None), in process order."""
    import jax

    from marl_cluster import parallel

    mine = parallel.resolve_devices(per_process)
    n = len(mine)
    by_process = {}
    for d in jax.devices():
        by_process.setdefault(d.process_index, []).append(d)
    return [d for p in sorted(by_process) for d in by_process[p][:n]]


def check_launch(out: str, processes: int, resume: bool) -> None:
    """A run resumes on the process count it started with (its battles are split that way)."""
    path = os.path.join(out, "launch.json")
    if resume and os.path.exists(path):
        was = json_load(path)["processes"]
        if was != processes:
            raise ValueError(f"--resume: {out} was started on {was} processes; resume it on {was}, not {processes}")


def write_launch(out: str, processes: int) -> None:
    path = os.path.join(out, "launch.json")
    if not os.path.exists(path):
        with open(path + ".tmp", "w") as f:
            json.dump({"processes": processes}, f)
        os.replace(path + ".tmp", path)


def train(cfg, out: str, args, devices) -> int:
    import jax
    import numpy as np
    from tqdm import tqdm

    from marl_cluster import distributed, metrics
    from marl_cluster.agents.train import compile_trainer, make_train
    from marl_cluster.checkpoint import RunCheckpoints

    primary = distributed.is_primary()
    trainer = make_train(cfg)
    compiled = compile_trainer(trainer, devices)
    state = compiled.init()
    ckpt = RunCheckpoints(out)
    start_update = 0
    if args.resume:
        try:
            start_update, state = ckpt.restore_latest(state)
        except (FileNotFoundError, RuntimeError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    if primary:
        csv = metrics.MetricsCSV(os.path.join(out, "metrics.csv"), start_update if args.resume else None)
        tb = metrics.TensorBoard(os.path.join(out, "tb"))
    per_chunk = cfg.updates_per_chunk
    n_chunks = cfg.n_chunks
    done_chunks = start_update // per_chunk
    # judge "best" and "solved" on each seed's latest >= 100 episodes, not on one sparse chunk; a
    # resumed run replays its metrics so that both carry on exactly where they stopped
    window = metrics.WinWindow(cfg.n_seeds)
    best = -1.0
    if args.resume and os.path.exists(os.path.join(out, "metrics.csv")):
        past = [r for r in metrics.read_csv(os.path.join(out, "metrics.csv")) if r["update"] <= start_update]
        for u in sorted({r["update"] for r in past}):
            window.add([r for r in past if r["update"] == u])
            if window.full().all():
                best = max(best, window.mean())
    bar = tqdm(total=n_chunks * per_chunk * cfg.steps_per_update, initial=done_chunks * per_chunk *
               cfg.steps_per_update, unit="step", unit_scale=True, dynamic_ncols=True, desc=cfg.env.sim.map,
               disable=not primary)
    t0 = time.perf_counter()
    status = "budget spent" if args.max_chunks is None else "paused"
    last = n_chunks if args.max_chunks is None else min(n_chunks, done_chunks + args.max_chunks)
    for c in range(done_chunks, last):
        tc = time.perf_counter()
        new_state, m = compiled.chunk(state)
        jax.block_until_ready(new_state)
        m = distributed.host_copy(m)
        if not bool(np.all(np.asarray(m.params_finite))):
            bad = int(np.argmin(np.asarray(m.params_finite).all(axis=1)))
            print(f"\nerror: NaN or inf in the parameters of seed {bad} during updates "
                  f"{c * per_chunk + 1}-{(c + 1) * per_chunk}; stopped, the last good checkpoint is kept "
                  f"(update {c * per_chunk})", file=sys.stderr)
            status = "nan"
            break
        state = new_state
        update = (c + 1) * per_chunk
        dt = time.perf_counter() - tc
        sps = per_chunk * cfg.steps_per_update * cfg.n_seeds / dt
        rows = metrics.chunk_rows(m, update, update * cfg.steps_per_update, time.perf_counter() - t0, sps)
        if primary:
            csv.write(rows)
            tb.write(rows)
        window.add(rows)
        win = window.rates()
        mean_win = window.mean()
        # the first checkpoint is also the first "best", until every seed has 100 episodes to be
        # judged on (before that a seed's rate can be 1.00 off its first three episodes)
        measured = bool(window.full().all())
        is_best = (measured and mean_win > best) or ckpt.best.latest_step() is None
        best = max(best, mean_win) if measured else best
        ckpt.save(update, state, best=bool(is_best))
        bar.update(per_chunk * cfg.steps_per_update)
        rets = [r["mean_return"] for r in rows if np.isfinite(r["mean_return"])]
        bar.set_postfix(sps=f"{sps:,.0f}", win=f"{mean_win:.2f}", ret=f"{np.mean(rets):.2f}" if rets else "-")
        if measured and win.min() >= args.target_win_rate:
            status = "solved"
            break
    bar.close()
    ckpt.close()
    if not primary:
        return 1 if status == "nan" else 0
    tb.close()
    rows = metrics.read_csv(os.path.join(out, "metrics.csv"))
    if rows:
        metrics.plot_curves({cfg.env.decomposition: metrics.over_last_episodes(rows)},
                            os.path.join(out, "curves.png"),
                            title=f"{cfg.env.sim.map} ({cfg.env.decomposition}): last 100 episodes, mean over "
                                  "seeds, min-max shaded")
    summary = evaluate_run(trainer, state, cfg, out, args.eval_episodes, gif=not args.no_gif)
    summary["update"] = int(np.max(state.update))
    # the mode of a briefly trained policy can behave very differently from its samples (hill:
    # 0.07 against 0.46), so the sampled policy is evaluated too
    sampled = evaluate_run(trainer, state, cfg, out, args.eval_episodes, gif=False, deterministic=False)
    summary["sampled"] = {k: sampled[k] for k in EVAL_KEYS}
    if jax.process_count() == 1:  # a restore outside the other processes would wait for them
        # PPO can lose a strategy it had found: evaluate the best checkpoint (by training win rate) too
        from marl_cluster.checkpoint import RunCheckpoints

        reader = RunCheckpoints(out)
        try:
            best_step = reader.best.latest_step()
            if best_step is not None and best_step != summary["update"]:
                _, best_state = reader.restore_best(state)
                summary["best"] = {"update": int(best_step)}
                for mode, det in (("mode", True), ("sampled", False)):
                    b = evaluate_run(trainer, best_state, cfg, out, args.eval_episodes, gif=False, deterministic=det)
                    summary["best"][mode] = {k: b[k] for k in EVAL_KEYS}
        finally:
            reader.close()
    if cfg.n_seeds > 1:  # one seed is not a result: every seed's final policy, from the usual spawn
        seed0 = {"seed_index": 0, "mode": {k: summary[k] for k in EVAL_KEYS}, "sampled": summary["sampled"]}
        summary["seeds"] = [seed0] + evaluate_seeds(trainer, state, cfg, out, args.eval_episodes,
                                                    range(1, cfg.n_seeds))
    summary["stopped"] = status
    summary["train_wall_s"] = time.perf_counter() - t0
    with open(os.path.join(out, "eval.json"), "w") as f:
        json.dump(summary, f, indent=2)
    print(json.dumps(summary))
    return 1 if status == "nan" else 0


EVAL_KEYS = ("win_rate", "win_rate_ci95", "loss_rate", "timeout_rate", "mean_return")


def evaluate_seeds(trainer, state, cfg, out: str, episodes: int, seeds=None) -> list[dict]:
    """The run's seeds (`seeds`, default all) evaluated over `episodes` battles, by the mode and by
    sampled actions: [{"seed_index": s, "mode": {...}, "sampled": {...}}, ...] (the `EVAL_KEYS` of
    each)."""
    res = []
    for s in range(cfg.n_seeds) if seeds is None else seeds:
        one = {"seed_index": s}
        for mode, det in (("mode", True), ("sampled", False)):
            e = evaluate_run(trainer, state, cfg, out, episodes, gif=False, deterministic=det, seed_index=s)
            one[mode] = {k: e[k] for k in EVAL_KEYS}
        res.append(one)
    return res


_EVALUATORS: dict = {}  # (trainer id, batch, deterministic) -> jitted player: one compile per mode


def evaluate_run(trainer, state, cfg, out: str, episodes: int, gif: bool = True, deterministic: bool = True,
                 seed_index: int = 0) -> dict:
    """Evaluate one seed's policy (`seed_index` of the run's vmapped seeds) over `episodes` battles,
    acting on the mode of its action distribution (`deterministic`) or sampling as in training;
    optionally render one to eval.gif."""
    import jax
    import numpy as np

    from experiments.evaluate import wilson_interval
    from marl_cluster.agents.evaluate import make_evaluate, record_policy_episode
    from marl_cluster.distributed import host_copy

    # a host copy: process 0 evaluates alone, on its own device
    variables = jax.tree_util.tree_map(lambda a: a[seed_index], host_copy({"params": state.params,
                                                                           "batch_stats": state.batch_stats}))
    if not variables["batch_stats"]:
        variables = {"params": variables["params"]}
    batch = min(episodes, 500)
    ident = (id(trainer), batch, deterministic)
    if ident not in _EVALUATORS or _EVALUATORS[ident][0] is not trainer:
        _EVALUATORS[ident] = (trainer, make_evaluate(trainer, batch, deterministic))
    play = _EVALUATORS[ident][1]
    res = {"win": [], "loss": [], "timeout": [], "return": [], "allies_alive": []}
    key = jax.random.PRNGKey(10_000 + cfg.seed)
    done = 0
    while done < episodes:
        key, sub = jax.random.split(key)
        r = play(variables, sub)
        take = min(batch, episodes - done)
        for k in res:
            res[k].append(np.asarray(r[k])[:take])
        done += take
    res = {k: np.concatenate(v) for k, v in res.items()}
    wins = int(res["win"].sum())
    lo, hi = wilson_interval(wins, episodes)
    summary = {
        "map": cfg.env.sim.map, "decomposition": cfg.env.decomposition, "k": trainer.env.n_groups,
        "seed_index": seed_index, "episodes": episodes, "actions": "mode" if deterministic else "sampled",
        "win_rate": wins / episodes, "win_rate_ci95": [lo, hi],
        "loss_rate": float(res["loss"].mean()), "timeout_rate": float(res["timeout"].mean()),
        "mean_return": float(res["return"].mean()), "mean_allies_alive": float(res["allies_alive"].mean()),
    }
    if gif:
        from marl_cluster.sim import render

        states, infos = record_policy_episode(trainer, variables, jax.random.PRNGKey(cfg.seed))
        render.save_gif(os.path.join(out, "eval.gif"), trainer.env.scenario, states, infos, every=8,
                        title=f"{cfg.env.sim.map} / trained")
    return summary


if __name__ == "__main__":
    sys.exit(main())
