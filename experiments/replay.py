"""Render one battle to a GIF: terrain, units by team and health, shots, time and outcome.

    python -m experiments.replay hill --policy blob --out hill.gif      # a scripted army
    python -m experiments.replay flat --policy groups --k 4             # a group-level policy
    python -m experiments.replay runs/hill --out hill_trained.gif       # a trained run's policy

A group-level policy (`--policy groups`, the map's reference, or a trivial one) and a run
directory's policy (its mode unless `--sample`) play through the environment, and the battle is
drawn with their groups: each ally in its group's colour, each group's order as a dotted line from
its centre to an x at its target.
"""

from __future__ import annotations

import os
import sys

from marl_cluster import cli, evaluation
from marl_cluster.config import EnvConfig
from marl_cluster.sim import scripted
from marl_cluster.sim.maps import MAPS, split_scaled_name
from marl_cluster.sim.scripted import POLICIES

ALL_POLICIES = POLICIES + evaluation.GROUP_POLICY_NAMES


def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(prog="python -m experiments.replay", description=__doc__.splitlines()[0])
    ap.add_argument("map", help=f"map name ({', '.join(sorted(MAPS))}) or a run directory of experiments.run")
    ap.add_argument("--policy", default="blob",
                    help=f"for a map: a scripted army ({', '.join(POLICIES)}) or a group-level policy through the "
                         f"env ({', '.join(evaluation.GROUP_POLICY_NAMES)})")
    ap.add_argument("--k", type=int, default=None,
                    help=f"groups, for --policy groups (default {EnvConfig.k}); the trivial ones have their own")
    ap.add_argument("--out", default=None, help="GIF path (default: MAP_POLICY.gif, or RUN/replay_sS.gif)")
    ap.add_argument("--seed", type=int, default=0, help="the battle's random seed")
    ap.add_argument("--frame-skip", type=int, default=8, help="world ticks per order, for a scripted army")
    ap.add_argument("--every", type=int, default=4, help="world ticks per GIF frame")
    ap.add_argument("--checkpoint", default="latest", choices=["latest", "best"], help="for a run directory")
    ap.add_argument("--run-seed", type=int, default=0, help="for a run directory: which of its seeds plays")
    ap.add_argument("--sample", action="store_true",
                    help="for a run directory: sample actions as in training instead of taking the mode")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE",
                    help="for a run directory: play it under a changed config, e.g. env.sim.live_enemies=40")
    args = ap.parse_args(argv)
    if args.frame_skip < 1 or args.every < 1:
        ap.error(f"--frame-skip and --every must be >= 1, got {args.frame_skip} and {args.every}")
    is_run = os.path.isdir(args.map)
    if not is_run and split_scaled_name(args.map) is None:
        ap.error(f"map {args.map!r} is unknown and not a run directory; known maps: {', '.join(sorted(MAPS))} "
                 "(or MAP_xS, the map scaled by S, e.g. flat_x2)")
    run_only = [f for f, on in (("--checkpoint best", args.checkpoint != "latest"), ("--run-seed", args.run_seed != 0),
                                ("--sample", args.sample), ("--set", bool(args.set))) if on]
    if not is_run and run_only:
        ap.error(f"{', '.join(run_only)}: for a run directory, and {args.map!r} is a map")
    if is_run and (args.policy != "blob" or args.k is not None):
        ap.error("--policy and --k are for a map: a run directory is played by its own policy")
    if args.policy not in ALL_POLICIES:
        ap.error(f"--policy {args.policy!r} is unknown; allowed: {', '.join(ALL_POLICIES)}")
    if args.k is not None and args.policy not in evaluation.GROUP_POLICY_NAMES:
        ap.error(f"--k is for a group-level policy ({', '.join(evaluation.GROUP_POLICY_NAMES)}), not {args.policy!r}")
    out = args.out or (os.path.join(args.map, f"replay_s{args.run_seed}.gif") if is_run
                       else f"{args.map}_{args.policy}.gif")
    if os.path.dirname(out) and not os.path.isdir(os.path.dirname(out)):
        ap.error(f"--out {out}: the directory {os.path.dirname(out)} does not exist")
    if is_run:
        return replay_run(ap, args, out)
    if args.policy in evaluation.GROUP_POLICY_NAMES:
        return replay_group_policy(ap, args, out)

    try:
        controller = scripted.get_controller(args.policy, args.map)  # names the policies the map has
    except ValueError as e:
        ap.error(str(e))

    import jax

    from marl_cluster.sim import maps, render, rollout
    from marl_cluster.sim.render import OUTCOME_NAMES

    scenario = maps.make_scenario(args.map)
    record = jax.jit(lambda k: rollout.record_episode(k, scenario, controller, args.frame_skip))
    states, infos = record(jax.random.PRNGKey(args.seed))
    n = render.save_gif(out, scenario, states, infos, every=args.every, title=f"{args.map} / {args.policy}")
    final = int(states.outcome[-1])
    print(f"wrote {out}: {n} frames, outcome {OUTCOME_NAMES[final]}")
    return 0


def replay_group_policy(ap, args, out: str) -> int:
    """One battle of a group-level scripted policy through the env, with its groups drawn."""
    try:
        k, policy = evaluation.resolve_group_policy(args.map, args.policy, args.k)
        env = evaluation.group_policy_env(args.map, k, EnvConfig.stance)
    except ValueError as e:
        ap.error(str(e))

    import jax

    from marl_cluster.sim import render
    from marl_cluster.sim.render import OUTCOME_NAMES

    params = env.evaluation_params()
    record = jax.jit(lambda key: evaluation.record_group_policy_episode(env, policy, key, params))
    states, infos, plan = record(jax.random.PRNGKey(args.seed))
    n = render.save_gif(out, env.scenario, states, infos, every=args.every, plan=plan,
                        title=f"{args.map} / {args.policy} k={k}")
    print(f"wrote {out}: {n} frames, outcome {OUTCOME_NAMES[int(states.outcome[-1])]}")
    return 0


def replay_run(ap, args, out: str) -> int:
    """One battle of a run directory's policy, with its groups drawn."""
    from marl_cluster import runs

    try:
        # a bad config.json, --set or --run-seed stops here, before any compile
        cfg = runs.apply_overrides(runs.load_config(args.map), args.set)
        runs.check_run_seed(cfg, args.run_seed)
    except ValueError as e:
        ap.error(str(e))

    import jax

    from marl_cluster.sim.render import OUTCOME_NAMES

    try:
        cfg, trainer, state, step = runs.load_run(args.map, args.checkpoint, None, args.set or ())
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        return cli.fail(e)
    env = cfg.env
    how = "sampled" if args.sample else "mode"
    title = f"{env.sim.map} / {env.decomposition} k={trainer.env.n_groups} / update {step}, {how}"
    n, final = evaluation.save_policy_gif(trainer, state, cfg, out, args.run_seed, jax.random.PRNGKey(args.seed),
                                          not args.sample, args.every, title)
    print(f"wrote {out}: {n} frames, outcome {OUTCOME_NAMES[final]} (seed {args.run_seed} of {args.map}, "
          f"{args.checkpoint} checkpoint at update {step})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
