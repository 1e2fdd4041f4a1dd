"""Evaluate an army on a map and print one JSON object (or a short table).

    python -m experiments.evaluate hill --policy blob --episodes 1000 --json
    python -m experiments.evaluate hill --policy groups --k 3 --stance attack_move   # through the env
    python -m experiments.evaluate flat --policy all_centroid --episodes 1000 --json
    python -m experiments.evaluate flat_x2 --policy groups --k 4   # flat scaled by 2: 180 v 180
    python -m experiments.evaluate flat --policy reference --set env.sim.n_allies=15 --set env.sim.n_enemies=15
    python -m experiments.evaluate runs/RUN --deterministic-action mean   # a discrete-head run

`--policy groups` plays the map's hand-written group-level policy (`control.group_scripted`)
through the decision-level environment, i.e. with exactly the interface a learner has; `stay`
(k = 1, action 0), `k1_centroid` (k = 1 at the living enemies' centroid) and `all_centroid`
(k = 4, every group at it) are the trivial group-level policies a map must not be won by.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys

from marl_cluster import cli, evaluation, runs
from marl_cluster.config import DECOMPOSITIONS, STANCE_NAMES, EnvConfig, SimConfig, override
from marl_cluster.sim.maps import MAPS, split_scaled_name
from marl_cluster.sim.scripted import POLICIES, REFERENCE

ALL_POLICIES = POLICIES + evaluation.GROUP_POLICY_NAMES


def main(argv: list[str] | None = None) -> int:
    from marl_cluster import parallel

    parallel.use_host_devices()  # one XLA device per core: battles are sharded over them
    ap = cli.ArgumentParser(prog="python -m experiments.evaluate", description=__doc__.splitlines()[0])
    ap.add_argument("map", help=f"map name ({', '.join(sorted(MAPS))}) or a run directory of experiments.run")
    ap.add_argument("--checkpoint", default="latest", choices=["latest", "best"], help="for a run directory")
    ap.add_argument("--sample", action="store_true",
                    help="for a run directory: sample actions as in training instead of taking the mode")
    ap.add_argument("--deterministic-action", choices=["mode", "mean"], default=None,
                    help="for a run directory: the deterministic action to play instead of the run's own "
                         "(TrainConfig.deterministic_action; 'mean' needs the discrete head)")
    ap.add_argument("--run-seed", type=int, default=0, help="for a run directory: which of its seeds to evaluate")
    ap.add_argument("--all-seeds", action="store_true",
                    help="for a run directory: evaluate every seed (mode and sampled) and record them in its "
                         "eval.json under 'seeds'")
    ap.add_argument("--with-scripted", action="store_true",
                    help="for a run directory: also evaluate blob and reference on its map, for comparison")
    ap.add_argument("--policy", default="blob",
                    help=f"scripted army ({', '.join(POLICIES)}), or a group-level policy through the env: "
                         f"{', '.join(evaluation.GROUP_POLICY_NAMES)}")
    ap.add_argument("--k", type=int, default=None,
                    help=f"groups, for --policy groups (default {EnvConfig.k}); the trivial ones have their own")
    ap.add_argument("--stance", default=EnvConfig.stance,
                    help=f"how group members follow, for --policy groups ({' | '.join(STANCE_NAMES)}; "
                         "default the environment's)")
    ap.add_argument("--decomposition", default=None, choices=DECOMPOSITIONS,
                    help="how the groups are made, for a group-level policy (default: the map's own for "
                         "--policy groups, kmeans for the trivial ones)")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frame-skip", type=int, default=8)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE",
                    help="for a run directory: play it under a changed config, e.g. env.sim.live_enemies=40 "
                         "(fewer enemies alive at the start) or env.sim.live_allies=40; for a map: a battle "
                         "field (env.sim.FIELD), e.g. --set env.sim.n_allies=15 --set env.sim.n_enemies=15")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    if os.path.isdir(args.map):
        return evaluate_run_dir(ap, args)
    if split_scaled_name(args.map) is None:
        ap.error(f"map {args.map!r} is unknown and not a run directory; known maps: {', '.join(sorted(MAPS))} "
                 "(or MAP_xS, the map scaled by S, e.g. flat_x2)")
    if args.frame_skip < 1:
        ap.error(f"--frame-skip must be >= 1, got {args.frame_skip}")
    try:
        # the scripted armies act every --frame-skip ticks, the group policies through the env too
        sim = dataclasses.replace(map_sim(args.map, args.set or ()), frame_skip=args.frame_skip)
    except ValueError as e:
        ap.error(str(e))
    if args.policy not in ALL_POLICIES:
        ap.error(f"--policy {args.policy!r} is unknown; allowed: {', '.join(ALL_POLICIES)}")
    if args.policy in evaluation.GROUP_POLICY_NAMES:
        try:
            out = evaluation.evaluate_groups(args.map, args.episodes, args.k, args.stance, args.seed,
                                             policy=args.policy, decomposition=args.decomposition, sim=sim)
        except ValueError as e:
            ap.error(str(e))
        print(json.dumps(out) if args.json else
              f"{args.map} {args.policy} k={out['k']} {out['decomposition']} {args.stance}: win {out['win_rate']:.3f} "
              f"loss {out['loss_rate']:.3f} time-out {out['timeout_rate']:.3f} "
              f"allies alive {out['mean_allies_alive']:.1f} ({out['wall_s']:.1f}s)")
        return 0
    try:
        out = evaluation.evaluate_scripted(args.map, args.policy, args.episodes, args.seed, args.frame_skip, sim=sim)
    except ValueError as e:
        ap.error(str(e))
    if args.json:
        print(json.dumps(out))
    else:
        lo, hi = out["win_rate_ci95"]
        print(
            f"{out['map']:8s} {out['policy']:10s} episodes {out['episodes']}  win {out['win_rate']:.3f} "
            f"[{lo:.3f}, {hi:.3f}]  loss {out['loss_rate']:.3f}  time-out {out['timeout_rate']:.3f}  "
            f"allies alive {out['mean_allies_alive']:.1f}  ({out['wall_s']:.1f}s)"
        )
    return 0


def map_sim(map_name: str, overrides) -> SimConfig:
    """The `SimConfig` a map is evaluated under: its defaults with each 'env.sim.FIELD=VALUE' of
    `overrides` applied (`config.override`); a ValueError naming what is allowed for any other field,
    for the three the evaluation sets itself (the map is the positional argument, the battle count
    is the evaluation's batch, the frame skip `--frame-skip`) and for a value the field refuses.
    Whether the map can place the armies is checked by the evaluators, before anything compiles."""
    sim = SimConfig(map=map_name)
    for item in overrides:
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq:
            raise ValueError(f"--set expects FIELD=VALUE, got {item!r}")
        if not key.startswith("env.sim."):
            raise ValueError(f"--set {key}: for a map, --set takes a battle field, env.sim.FIELD (e.g. "
                             "env.sim.n_allies=15); the other fields are for a run directory")
        field = key[len("env.sim."):]
        if field in ("map", "n_battles", "frame_skip"):
            raise ValueError(f"--set {key}: set by the evaluation itself (the map is the positional argument, "
                             "the battles are --episodes, the ticks a decision --frame-skip)")
        sim = override(sim, field, value.strip(), "env.sim.")
    return sim


def evaluate_run_dir(ap, args) -> int:
    """A run directory: one seed of one checkpoint, or every seed into its eval.json."""
    if args.all_seeds and (args.sample or args.checkpoint != "latest" or args.run_seed != 0):
        ap.error("--all-seeds evaluates every seed of the latest checkpoint, by the mode and sampled; "
                 "it takes no --sample, --checkpoint best or --run-seed")
    if args.all_seeds and args.set:
        ap.error("--all-seeds records the run's own evaluation in its eval.json; it takes no --set")
    try:
        # a bad config.json, --set or --run-seed stops here, before any compile
        cfg = runs.apply_overrides(runs.load_config(args.map), args.set)
        if args.deterministic_action is not None:
            cfg = dataclasses.replace(cfg, deterministic_action=args.deterministic_action)
        runs.check_run_seed(cfg, args.run_seed)
    except ValueError as e:
        ap.error(str(e))
    try:
        if args.all_seeds:
            for one in evaluation.record_all_seeds(args.map, args.episodes):
                print(json.dumps({"run": args.map, "episodes": args.episodes, **one}))
            return 0
        res = [evaluation.evaluate_saved_run(args.map, args.episodes, args.checkpoint, not args.sample,
                                             args.run_seed, args.deterministic_action, args.set or ())]
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        return cli.fail(e)
    if args.with_scripted:
        # the scripted armies the map has, in the run's own battle (its army sizes, scale, --set):
        # blob, and the map's reference where it has one (an unscaled one: its waypoints are fixed)
        sim = cfg.env.sim
        has_ref = sim.map in REFERENCE and sim.map_scale == 1
        try:
            res += [evaluation.evaluate_scripted(sim.map, p, args.episodes, args.seed, sim.frame_skip, sim=sim)
                    for p in ("blob", "reference") if p != "reference" or has_ref]
        except ValueError as e:
            return cli.fail(e)
    for r in res:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
