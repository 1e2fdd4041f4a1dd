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
import os
import sys
import time

from marl_cluster import cli, config, run_loop, runs


def main(argv: list[str] | None = None) -> int:
    launched = time.time()  # before jax is imported: eval.json's launch_to_train_end_s counts from here
    from marl_cluster import parallel

    parallel.use_host_devices()
    ap = cli.ArgumentParser(prog="python -m experiments.run", description=__doc__.splitlines()[0],
                            formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("map", nargs="?", default="hill")
    ap.add_argument("--decomposition", default="kmeans", help=" | ".join(config.DECOMPOSITIONS))
    ap.add_argument("--k", type=int, default=4, help="groups (every decomposition but independent)")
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
    # why on by default: a chunk's training win rate (half its battles in the spawn curriculum,
    # sampled actions) overstates the deterministic policy's from the usual spawn (issue 13)
    ap.add_argument("--stop-check-episodes", type=int, default=500,
                    help="before stopping early, every seed's deterministic policy (TrainConfig."
                         "deterministic_action) must reach --target-win-rate too over this many evaluation "
                         "battles from the usual spawn (default 500, played 100 at a time; a check ends as soon as "
                         "it cannot pass; 0: judge by the training win rate alone)")
    ap.add_argument("--eval-episodes", type=int, default=1000)
    ap.add_argument("--no-gif", action="store_true")
    ap.add_argument("--max-chunks", type=int, default=None,
                    help="stop after this many chunks in this invocation (continue later with --resume)")
    ap.add_argument("--max-episodes", type=int, default=None,
                    help="stop once every seed has finished this many training episodes since the run began "
                         "(resumes included; eval.json says 'episode budget')")
    ap.add_argument("--mode-check-every", type=int, default=None, metavar="CHUNKS",
                    help="every this many chunks, play each seed's policy by the mode over --mode-check-episodes "
                         "fresh battles and record its win rate in mode_checks.csv (default: never)")
    ap.add_argument("--mode-check-episodes", type=int, default=200)
    ap.add_argument("--profile-chunk", type=int, default=None, metavar="N",
                    help="trace the N-th chunk of this invocation (1: the one that compiles) with jax.profiler "
                         "into OUT/profile (a multi-process run's process i into OUT/profile/process_i); "
                         "TensorBoard's profile plugin or ui.perfetto.dev reads it")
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
        if args.stop_check_episodes < 0:
            raise ValueError(f"--stop-check-episodes must be >= 0, got {args.stop_check_episodes}")
        if args.max_episodes is not None and args.max_episodes < 1:
            raise ValueError(f"--max-episodes must be >= 1, got {args.max_episodes}")
        if args.mode_check_every is not None and args.mode_check_every < 1:
            raise ValueError(f"--mode-check-every must be >= 1 (chunks), got {args.mode_check_every}")
        if args.mode_check_episodes < 1:
            raise ValueError(f"--mode-check-episodes must be >= 1, got {args.mode_check_episodes}")
        if args.profile_chunk is not None and args.profile_chunk < 1:
            raise ValueError(f"--profile-chunk must be >= 1 (the chunks of this invocation, from 1), "
                             f"got {args.profile_chunk}")
        out = args.out or runs.default_out(cfg)
        # a run that never completed a checkpoint starts fresh (runs.prepare_run_dir); every
        # process decides alike, before the primary clears what that run left behind
        resume = args.resume and runs.has_checkpoint(out)
        runs.check_launch(out, dist.num_processes, resume)
    except ValueError as e:
        ap.error(str(e))
    try:
        devices = run_loop.mesh_devices(args.devices)
        parallel.check_divisible("--battles (n_battles)", cfg.env.sim.n_battles, len(devices))
        if distributed.is_primary():
            runs.check_writable(out)
            resume = runs.prepare_run_dir(out, config.config_to_dict(cfg), args.resume)
            runs.write_launch(out, dist.num_processes, devices)
        distributed.check_shared_dir(out)  # a hang otherwise, at the first checkpoint
        if resume and os.path.exists(os.path.join(out, "metrics.csv")):
            runs.read_metrics(out)  # garbled rows stop the run here, before anything compiles
    except ValueError as e:
        ap.error(str(e))
    opts = run_loop.RunOptions(resume=resume, target_win_rate=args.target_win_rate,
                               eval_episodes=args.eval_episodes, gif=not args.no_gif, max_chunks=args.max_chunks,
                               stop_check_episodes=args.stop_check_episodes, max_episodes=args.max_episodes,
                               mode_check_every=args.mode_check_every,
                               mode_check_episodes=args.mode_check_episodes, profile_chunk=args.profile_chunk,
                               launched_at=launched)
    return run_loop.train_run(cfg, out, devices, opts)


if __name__ == "__main__":
    sys.exit(main())
