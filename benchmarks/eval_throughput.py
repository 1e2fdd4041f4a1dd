"""What an evaluation of a trained run costs: one device against every local device, one batch
against the stop rule's batches of 100.

    python -m benchmarks.eval_throughput RUN_DIR                 # 500 battles by the mode, 2 rounds
    python -m benchmarks.eval_throughput RUN_DIR --episodes 1000 --rounds 3 --json

Each player is compiled first (compile + first call reported apart), then the players are timed in
turn, round after round (order reversed every other round), on the same battles of each round.
It also checks that the sharded players give exactly the outcomes of one device.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from benchmarks.common import emit

COLUMNS = [("player", ""), ("devices", "d"), ("batch", "d"), ("episodes", "d"), ("seconds", ".1f"),
           ("first_call_s", ".1f"), ("vs_first", ".2f"), ("win_rate", ".3f")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.eval_throughput", description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a run directory of experiments.run")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.episodes < 100 or args.episodes % 100 or args.rounds < 1:
        ap.error(f"--episodes must be a multiple of 100 (got {args.episodes}) and --rounds >= 1 (got {args.rounds})")
    from marl_cluster import parallel

    parallel.use_host_devices()
    import jax
    import numpy as np

    from marl_cluster import evaluation, runs

    try:
        cfg, trainer, state, _ = runs.load_run(args.run)
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    variables = evaluation.seed_variables(state, 0)
    everyone = evaluation.eval_devices(args.episodes)
    setups = [("one device", jax.local_devices()[:1], args.episodes), ("all devices", everyone, args.episodes),
              ("all devices, batches of 100", evaluation.eval_devices(100), 100)]
    players, first, outcomes = [], [], []
    for _, devices, batch in setups:
        t0 = time.perf_counter()
        play = evaluation.make_evaluate(trainer, batch, True, devices=devices)
        r = evaluation.play_in_batches(lambda k, play=play: play(variables, k), args.episodes, batch,
                                       jax.random.PRNGKey(0))
        first.append(time.perf_counter() - t0)
        players.append(play)
        outcomes.append(r["outcome"])
    if not np.array_equal(outcomes[0], outcomes[1]):
        print("error: the sharded evaluation's outcomes differ from one device's", file=sys.stderr)
        return 1
    times = [[] for _ in setups]
    for r in range(args.rounds):
        order = range(len(setups)) if r % 2 == 0 else reversed(range(len(setups)))
        for i in order:
            batch = setups[i][2]
            t0 = time.perf_counter()
            evaluation.play_in_batches(lambda k, play=players[i]: play(variables, k), args.episodes, batch,
                                       jax.random.PRNGKey(1 + r))
            times[i].append(time.perf_counter() - t0)
    med = [statistics.median(t) for t in times]
    rows = [{"player": name, "devices": len(devices), "batch": batch, "episodes": args.episodes, "seconds": m,
             "first_call_s": f, "vs_first": m / med[0], "win_rate": float((o == evaluation.WIN).mean()),
             "all_s": t, "map": cfg.env.sim.map}
            for (name, devices, batch), m, f, o, t in zip(setups, med, first, outcomes, times)]
    emit(rows, COLUMNS, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
