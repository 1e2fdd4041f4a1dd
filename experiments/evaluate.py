"""Evaluate an army on a map and print one JSON object (or a short table).

    python -m experiments.evaluate hill --policy blob --episodes 1000 --json
    python -m experiments.evaluate hill --policy groups --k 3 --stance attack_move   # through the env

`--policy groups` plays a hand-written group-level policy (`control.group_scripted`) through the
decision-level environment, i.e. with exactly the interface a learner has.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from marl_cluster.sim.maps import MAPS
from marl_cluster.sim.scripted import POLICIES


def wilson_interval(wins: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval for a win rate of `wins` out of `n`."""
    if n == 0:
        return 0.0, 1.0
    p = wins / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def evaluate_scripted(
    map_name: str, policy: str, episodes: int, seed: int = 0, frame_skip: int = 8, chunk: int = 1000
) -> dict:
    """Play `episodes` seeded battles of a scripted army; returns the summary dict."""
    import jax

    from marl_cluster import parallel
    from marl_cluster.sim import maps, rollout, scripted

    scenario = maps.make_scenario(map_name)
    controller = scripted.get_controller(policy, map_name)
    devices = parallel.resolve_devices(None)
    # whole chunks of battles, a multiple of the device count; surplus episodes are dropped
    chunk = -(-min(chunk, episodes) // len(devices)) * len(devices)
    play = rollout.make_play(scenario, controller, chunk, frame_skip, devices=devices)
    t0 = time.perf_counter()
    totals: dict[str, float] = {}
    done = 0
    key = jax.random.PRNGKey(seed)
    while done < episodes:
        key, sub = jax.random.split(key)
        take = min(chunk, episodes - done)
        final = jax.tree_util.tree_map(lambda a, take=take: a[:take], play(sub))
        s = rollout.summarize(final, scenario.n_allies)
        n = s.pop("episodes")
        for k, v in s.items():
            totals[k] = totals.get(k, 0.0) + v * n
        done += n
    out = {"map": map_name, "policy": policy, "episodes": episodes, "seed": seed}
    out.update({k: v / episodes for k, v in totals.items()})
    lo, hi = wilson_interval(round(out["win_rate"] * episodes), episodes)
    out["win_rate_ci95"] = [lo, hi]
    out["wall_s"] = time.perf_counter() - t0
    return out


def evaluate_groups(map_name: str, episodes: int, k: int, stance: str, seed: int = 0, chunk: int = 500) -> dict:
    """Play `control.group_scripted`'s policy for `map_name` through `ClusterEnv` (k K-means
    groups, members following with `stance`); returns the summary dict."""
    import jax
    import numpy as np

    from marl_cluster.config import EnvConfig, SimConfig
    from marl_cluster.control.group_scripted import GROUP_POLICIES
    from marl_cluster.env import ClusterEnv
    from marl_cluster.sim.types import LOSS, TIMEOUT, WIN

    if map_name not in GROUP_POLICIES:
        raise ValueError(f"map {map_name!r} has no group-level policy; maps with one: {sorted(GROUP_POLICIES)}")
    cfg = EnvConfig(sim=SimConfig(map=map_name, n_battles=1), k=k, stance=stance, resolution=8)
    env = ClusterEnv(cfg)
    params = env.evaluation_params()
    policy = GROUP_POLICIES[map_name]
    n_dec = -(-params.scenario.params.time_limit // cfg.sim.frame_skip)
    na = env.scenario.n_allies

    n = min(chunk, episodes)

    @jax.jit
    def play(key):
        k_reset, key = jax.random.split(key)
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, n), params)

        def body(state, k_step):
            acts = jax.vmap(lambda s: policy(s.groups, s.battle, env.scenario, cfg.action_scale))(state)
            _, new, _, _, _ = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))(
                jax.random.split(k_step, n), state, acts, params)
            return new, None

        state, _ = jax.lax.scan(body, state, jax.random.split(key, n_dec))
        # episode_return is the task's return (without the approach shaping); a finished battle adds nothing
        return state.battle.outcome, state.battle.alive[:, :na].sum(1), state.episode_return

    t0 = time.perf_counter()
    outs, alive, rets = [], [], []
    key = jax.random.PRNGKey(seed)
    while sum(len(o) for o in outs) < episodes:
        key, sub = jax.random.split(key)
        o, a, r = (np.asarray(x) for x in play(sub))
        take = episodes - sum(len(x) for x in outs)
        outs.append(o[:take])
        alive.append(a[:take])
        rets.append(r[:take])
    o, a, r = np.concatenate(outs), np.concatenate(alive), np.concatenate(rets)
    wins = int((o == WIN).sum())
    lo, hi = wilson_interval(wins, episodes)
    return {"map": map_name, "policy": "groups", "k": k, "stance": stance, "episodes": episodes, "seed": seed,
            "win_rate": wins / episodes, "loss_rate": float((o == LOSS).mean()),
            "timeout_rate": float((o == TIMEOUT).mean()), "mean_allies_alive": float(a.mean()),
            "mean_return": float(r.mean()), "win_rate_ci95": [lo, hi], "wall_s": time.perf_counter() - t0}


def load_run(run_dir: str, which: str = "latest"):
    """(config, trainer, train state with a leading seed axis) of a run directory's checkpoint
    (`latest` or `best`)."""
    import json
    import os

    import jax

    from marl_cluster.agents.train import make_train
    from marl_cluster.checkpoint import RunCheckpoints
    from marl_cluster.config import train_config_from_dict

    with open(os.path.join(run_dir, "config.json")) as f:
        cfg = train_config_from_dict(json.load(f))
    trainer = make_train(cfg)
    like = jax.eval_shape(jax.vmap(trainer.init), jax.random.split(jax.random.PRNGKey(0), cfg.n_seeds))
    # onto this process's first device, whatever device layout the run was saved from
    one = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    like = jax.tree_util.tree_map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=one), like)
    ckpt = RunCheckpoints(run_dir)
    try:
        step, state = ckpt.restore_latest(like) if which == "latest" else ckpt.restore_best(like)
    finally:
        ckpt.close()
    return cfg, trainer, state, step


def evaluate_saved_run(run_dir: str, episodes: int, which: str = "latest", deterministic: bool = True,
                       seed_index: int = 0) -> dict:
    """Evaluate one seed (`seed_index`) of a run directory's checkpoint (`latest` or `best`) over
    `episodes` battles, acting on the mode of the action distribution or (`deterministic=False`)
    sampling."""
    import os

    from experiments.run import evaluate_run, json_load

    n_seeds = json_load(os.path.join(run_dir, "config.json")).get("n_seeds", 1)
    if not 0 <= seed_index < n_seeds:  # before anything is restored or compiled
        raise ValueError(f"--run-seed {seed_index} is out of range: the run has {n_seeds} seed(s), "
                         f"so it is in [0, {n_seeds - 1}]")
    cfg, trainer, state, step = load_run(run_dir, which)
    out = evaluate_run(trainer, state, cfg, run_dir, episodes, gif=False, deterministic=deterministic,
                       seed_index=seed_index)
    out.update({"run": run_dir, "checkpoint": which, "update": step, "policy": "trained"})
    return out


def record_all_seeds(run_dir: str, episodes: int) -> list[dict]:
    """Evaluate every seed of a run's latest checkpoint (mode and sampled) and record them in the
    run's eval.json under "seeds", as a multi-seed `experiments.run` does when it finishes."""
    import os

    from experiments.run import evaluate_seeds, json_load

    cfg, trainer, state, step = load_run(run_dir, "latest")
    seeds = evaluate_seeds(trainer, state, cfg, run_dir, episodes)
    path = os.path.join(run_dir, "eval.json")
    record = json_load(path) if os.path.exists(path) else {}
    if record.get("update", step) != step:
        raise RuntimeError(f"{path} is of update {record['update']} but the latest checkpoint is update {step}")
    record["seeds"] = seeds
    with open(path + ".tmp", "w") as f:
        json.dump(record, f, indent=2)
    os.replace(path + ".tmp", path)
    return seeds


def main(argv: list[str] | None = None) -> int:
    from marl_cluster import parallel

    parallel.use_host_devices()  # one XLA device per core: battles are sharded over them
    ap = argparse.ArgumentParser(prog="python -m experiments.evaluate", description=__doc__.splitlines()[0])
    ap.add_argument("map", help=f"map name ({', '.join(sorted(MAPS))}) or a run directory of experiments.run")
    ap.add_argument("--checkpoint", default="latest", choices=["latest", "best"], help="for a run directory")
    ap.add_argument("--sample", action="store_true",
                    help="for a run directory: sample actions as in training instead of taking the mode")
    ap.add_argument("--run-seed", type=int, default=0, help="for a run directory: which of its seeds to evaluate")
    ap.add_argument("--all-seeds", action="store_true",
                    help="for a run directory: evaluate every seed (mode and sampled) and record them in its "
                         "eval.json under 'seeds'")
    ap.add_argument("--with-scripted", action="store_true",
                    help="for a run directory: also evaluate blob and reference on its map, for comparison")
    ap.add_argument("--policy", default="blob",
                    help=f"scripted army ({', '.join(POLICIES)}), or 'groups': a group-level policy through the env")
    ap.add_argument("--k", type=int, default=3, help="groups, for --policy groups")
    ap.add_argument("--stance", default="move",
                    help="how group members follow, for --policy groups (move | attack_move)")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frame-skip", type=int, default=8)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    import os

    if os.path.isdir(args.map):
        if not os.path.exists(os.path.join(args.map, "config.json")):
            ap.error(f"{args.map} is a directory but holds no run (no config.json)")
        if args.episodes < 1:
            ap.error(f"--episodes must be >= 1, got {args.episodes}")
        if args.all_seeds:
            if args.sample or args.checkpoint != "latest" or args.run_seed != 0:
                ap.error("--all-seeds evaluates every seed of the latest checkpoint, by the mode and sampled; "
                         "it takes no --sample, --checkpoint best or --run-seed")
            try:
                for one in record_all_seeds(args.map, args.episodes):
                    print(json.dumps({"run": args.map, "episodes": args.episodes, **one}))
            except (FileNotFoundError, RuntimeError) as e:
                print(f"error: {e}", file=sys.stderr)
                return 2
            return 0
        try:
            res = [evaluate_saved_run(args.map, args.episodes, args.checkpoint, not args.sample, args.run_seed)]
        except ValueError as e:
            ap.error(str(e))
        except (FileNotFoundError, RuntimeError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if args.with_scripted:
            from experiments.run import json_load

            m = json_load(os.path.join(args.map, "config.json"))["env"]["sim"]["map"]
            res += [evaluate_scripted(m, p, args.episodes, args.seed) for p in ("blob", "reference")]
        for r in res:
            print(json.dumps(r))
        return 0
    if args.map not in MAPS:
        ap.error(f"map {args.map!r} is unknown and not a run directory; known maps: {', '.join(sorted(MAPS))}")
    if args.policy not in POLICIES + ("groups",):
        ap.error(f"--policy {args.policy!r} is unknown; allowed: {', '.join(POLICIES + ('groups',))}")
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.policy == "groups":
        from marl_cluster.config import EnvConfig, SimConfig

        try:
            EnvConfig(sim=SimConfig(map=args.map, n_battles=1), k=args.k, stance=args.stance, resolution=8)
            out = evaluate_groups(args.map, args.episodes, args.k, args.stance, args.seed)
        except ValueError as e:
            ap.error(str(e))
        print(json.dumps(out) if args.json else
              f"{args.map} groups k={args.k} {args.stance}: win {out['win_rate']:.3f} loss {out['loss_rate']:.3f} "
              f"time-out {out['timeout_rate']:.3f} allies alive {out['mean_allies_alive']:.1f} ({out['wall_s']:.1f}s)")
        return 0
    if args.frame_skip < 1:
        ap.error(f"--frame-skip must be >= 1, got {args.frame_skip}")
    out = evaluate_scripted(args.map, args.policy, args.episodes, args.seed, args.frame_skip)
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


if __name__ == "__main__":
    sys.exit(main())
