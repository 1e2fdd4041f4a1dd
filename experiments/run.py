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

from marl_cluster import cli, runs


def main(argv: list[str] | None = None) -> int:
    from marl_cluster import parallel

    parallel.use_host_devices()
    ap = cli.ArgumentParser(prog="python -m experiments.run", description=__doc__.splitlines()[0],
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
        cfg = runs.build_config(args.map, args.preset, args.decomposition, args.k, args.battles, args.seed,
                                args.seeds, args.total_steps, args.updates_per_chunk, args.set)
        if args.eval_episodes < 1:
            raise ValueError(f"--eval-episodes must be >= 1, got {args.eval_episodes}")
        out = args.out or runs.default_out(cfg)
        runs.check_launch(out, dist.num_processes, args.resume)
    except ValueError as e:
        ap.error(str(e))
    try:
        from marl_cluster.config import config_to_dict

        devices = mesh_devices(args.devices)
        parallel.check_divisible("--battles (n_battles)", cfg.env.sim.n_battles, len(devices))
        if distributed.is_primary():
            runs.prepare_run_dir(out, config_to_dict(cfg), args.resume)
            runs.write_launch(out, dist.num_processes)
        if args.resume and os.path.exists(os.path.join(out, "metrics.csv")):
            runs.read_metrics(out)  # garbled rows stop the run here, before anything compiles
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


def train(cfg, out: str, args, devices) -> int:
    import jax
    import numpy as np
    from tqdm import tqdm

    from marl_cluster import distributed, evaluation, metrics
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
            return cli.fail(e)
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
    summary = evaluation.evaluate_run(trainer, state, cfg, out, args.eval_episodes)
    if not args.no_gif:
        evaluation.save_policy_gif(trainer, state, cfg, os.path.join(out, "eval.gif"))
    summary["stopped"] = status
    summary["train_wall_s"] = time.perf_counter() - t0
    runs.write_json(os.path.join(out, "eval.json"), summary)
    print(json.dumps(summary))
    return 1 if status == "nan" else 0


if __name__ == "__main__":
    sys.exit(main())
