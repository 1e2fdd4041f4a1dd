"""Play whole episodes without learning and count their outcomes.

One loop serves every kind of player: `play_in_batches` calls a jitted `key -> arrays` player on
fresh keys until enough episodes are played, and `summarize` turns the outcomes into rates with a
Wilson interval. The players are

  * a scripted army at the unit level (`sim.scripted`, played by `sim.rollout.make_play`):
    `evaluate_scripted`;
  * any decision-level actor through `ClusterEnv` (`make_env_play`): a group-level scripted
    policy (`control.group_scripted`, `evaluate_groups`) or a trained policy (`evaluate_policy`,
    `evaluate_seeds`, `evaluate_saved_run`).

Every evaluation starts its battles from the map's usual spawn (`ClusterEnv.evaluation_params`).
`record_policy_episode` replays one trained episode tick by tick for the viewer, through the env's
own step (`ClusterEnv.advance_ticks`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from marl_cluster.sim.types import LOSS, RUNNING, TIMEOUT, WIN

# what eval.json keeps of each evaluation beside the main one (sampled, best, per seed)
EVAL_KEYS = ("win_rate", "win_rate_ci95", "loss_rate", "timeout_rate", "mean_return")
# kept beside them where the policy picks its own clustering (`kmeans_learned`)
CHOICE_KEY = "type_weight_choices"


def _kept(summary: dict) -> dict:
    """The `EVAL_KEYS` of an evaluation, and its clustering picks where it has them."""
    return {k: summary[k] for k in EVAL_KEYS + (CHOICE_KEY,) if k in summary}


def choice_shares(counts: np.ndarray, weights) -> dict:
    """{weight: share of the live decisions} from [B, C] counts of each battle's picks among the
    `weights` (`EnvConfig.learned_type_weights`); every weight listed, the shares summing to 1
    (all 0 when no battle made a decision)."""
    total = counts.sum(0)
    n = max(int(total.sum()), 1)
    return {f"{w:g}": float(c) / n for w, c in zip(weights, total)}


def wilson_interval(wins: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval (95 % for z = 1.96) of a win rate of `wins` out of `n`; (0, 1)
    for n = 0."""
    if n == 0:
        return 0.0, 1.0
    p = wins / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def summarize(outcome: np.ndarray, allies_alive: np.ndarray, episode_return: np.ndarray | None = None) -> dict:
    """Rates of finished battles ([B] outcome codes, surviving allies, optionally returns): win rate
    with its Wilson interval, loss, time-out and unfinished rates, mean allies alive (and return)."""
    n = int(outcome.shape[0])
    wins = int((outcome == WIN).sum())
    out = {
        "episodes": n,
        "win_rate": wins / n,
        "win_rate_ci95": list(wilson_interval(wins, n)),
        "loss_rate": float((outcome == LOSS).mean()),
        "timeout_rate": float((outcome == TIMEOUT).mean()),
        "unfinished_rate": float((outcome == RUNNING).mean()),
        "mean_allies_alive": float(allies_alive.mean()),
    }
    if episode_return is not None:
        out["mean_return"] = float(episode_return.mean())
    return out


def play_in_batches(play: Callable[[jax.Array], dict], episodes: int, batch: int, key: jax.Array,
                    enough: Callable[[dict], bool] | None = None) -> dict:
    """Call `play(key) -> {name: [batch] array}` on successive keys split from `key` until
    `episodes` episodes are played; each array concatenated over the calls and cut to `episodes`.
    `enough(arrays so far)`, if given, is asked after each call and ends the loop early when True."""
    parts: list[dict] = []
    done = 0
    while done < episodes:
        key, sub = jax.random.split(key)
        take = min(batch, episodes - done)
        parts.append({k: np.asarray(v)[:take] for k, v in jax.device_get(play(sub)).items()})
        done += take
        if enough is not None and done < episodes and enough(_joined(parts)):
            break
    return _joined(parts)


def _joined(parts: list[dict]) -> dict:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


# ---------------------------------------------------------------------- through the environment
# An actor maps (variables, obs [B], state [B], key) to actions [B, G, 2]; `variables` is a jit
# argument (a trained policy's parameters) so that one compiled player serves every checkpoint.
Actor = Callable[..., jnp.ndarray]


def eval_devices(n_battles: int) -> list:
    """The local devices an evaluation of `n_battles` battles is spread over: as many as divide the
    battles evenly. XLA's CPU backend runs one device's program on one thread, so on one device an
    evaluation leaves every other core idle (local only: process 0 evaluates alone)."""
    devices = jax.local_devices()
    n = len(devices)
    while n_battles % n:
        n -= 1
    return devices[:n]


def make_env_play(env, act: Actor, n_battles: int, record: bool = False, devices: list | None = None):
    """A jitted `(variables, key) -> dict of arrays` playing `n_battles` battles of `env` from the
    usual spawn to their end (the time limit at the latest) under `act`: `outcome` [B], `allies_alive`
    [B] and `return` [B] (the task's return, `EnvState.episode_return`, without the approach shaping),
    and with `record` the battles once per decision: `pos` [T+1, B, U, 2] and `hp` [T+1, B, U].
    Where the actor picks the clustering too (`kmeans_learned`: actions (moves, choice)), also
    `choice_counts` [B, C]: how often each battle picked each type weight while it was running.

    With several `devices` (their count must divide `n_battles`) the battle axis is sharded over
    them and the compiler partitions the program, as the trainer's is; the random bits do not depend
    on the sharding (JAX's partitionable threefry), so the results are those of one device."""
    params = env.evaluation_params()
    n_dec = env.n_decisions
    na = env.scenario.n_allies
    reset = jax.vmap(env.reset, in_axes=(0, None))
    step = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))
    shard = lambda tree: tree  # noqa: E731
    if devices is not None and len(devices) > 1:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        from marl_cluster import parallel

        parallel.check_divisible("n_battles", n_battles, len(devices))
        by_battle = NamedSharding(Mesh(list(devices), (parallel.BATTLE_AXIS,)), PartitionSpec(parallel.BATTLE_AXIS))
        shard = lambda tree: jax.lax.with_sharding_constraint(tree, by_battle)  # noqa: E731

    n_choices = env.n_cluster_choices

    def run(variables, key):
        k_reset, key = jax.random.split(key)
        obs, state = shard(reset(jax.random.split(k_reset, n_battles), params))

        def body(carry, k):
            obs, state, counts = carry
            k_act, k_env = jax.random.split(k)
            actions = act(variables, obs, state, k_act)
            if n_choices and isinstance(actions, tuple):  # count the picks of battles still running
                live = (state.battle.outcome == RUNNING).astype(jnp.int32)
                counts = counts + jax.nn.one_hot(actions[1], n_choices, dtype=jnp.int32) * live[:, None]
            obs, state, _, _, _ = step(jax.random.split(k_env, n_battles), state, actions, params)
            obs, state = shard((obs, state))
            b = state.battle
            return (obs, state, counts), ((b.pos, b.health + b.shield) if record else None)

        counts0 = jnp.zeros((n_battles, max(n_choices, 1)), jnp.int32)
        (_, final, counts), seen = jax.lax.scan(body, (obs, state, counts0), jax.random.split(key, n_dec))
        b = final.battle
        out = {"outcome": b.outcome, "allies_alive": b.alive[:, :na].sum(1), "return": final.episode_return}
        if n_choices:
            out["choice_counts"] = counts
        if record:
            b0 = state.battle
            out["pos"] = jnp.concatenate([b0.pos[None], seen[0]])
            out["hp"] = jnp.concatenate([(b0.health + b0.shield)[None], seen[1]])
        return out

    return jax.jit(run)


def policy_actor(trainer, deterministic: bool) -> Actor:
    """A trained policy (`agents.train.Trainer.policy`) as an actor: the mode of its action
    distribution (`deterministic`) or samples from it, as in training."""

    def act(variables, obs, state, key):
        return trainer.policy(variables, obs, key, deterministic)

    return act


def group_actor(env, policy) -> Actor:
    """A group-level scripted policy (`control.group_scripted`: one battle's groups and state ->
    [G, 2] actions) as an actor over a batch of battles."""

    def act(variables, obs, state, key):
        return jax.vmap(lambda s: policy(s.groups, s.battle, env.scenario, env.config.action_scale))(state)

    return act


def make_evaluate(trainer, n_episodes: int, deterministic: bool = True, devices: list | None = None):
    """`make_env_play` for the trainer's policy: a jitted `(variables, key) -> {outcome,
    allies_alive, return}` of `n_episodes` battles side by side (over `devices`)."""
    return make_env_play(trainer.env, policy_actor(trainer, deterministic), n_episodes, devices=devices)


def make_trajectories(trainer, n_episodes: int, deterministic: bool = False):
    """A jitted `(variables, key) -> sim.rollout.Trajectory` of `n_episodes` battles played to their
    end under the trainer's policy (sampled by default: the behaviour it was trained with), from the
    map's usual spawn. The same battles as `make_evaluate` for the same key."""
    from marl_cluster.sim.rollout import Trajectory

    play = make_env_play(trainer.env, policy_actor(trainer, deterministic), n_episodes, record=True)

    def run(variables, key):
        r = play(variables, key)
        return Trajectory(pos=r["pos"], hp=r["hp"], outcome=r["outcome"])

    return run


def record_policy_episode(trainer, variables, key, params, deterministic: bool = True):
    """One battle from the usual spawn, tick by tick under the trained policy (its deterministic
    action, or sampled), for the viewer: `record_env_episode` with the trainer's env."""

    def act(state, k):
        obs = trainer.env.observe(state.battle, state.groups, params)
        batch = jax.tree_util.tree_map(lambda a: a[None], obs)
        return jax.tree_util.tree_map(lambda a: a[0], trainer.policy(variables, batch, k, deterministic))

    return record_env_episode(trainer.env, act, key, params)


def record_group_policy_episode(env, policy, key, params):
    """`record_env_episode` of a group-level scripted policy (`control.group_scripted`)."""
    return record_env_episode(env, lambda s, k: policy(s.groups, s.battle, env.scenario, env.config.action_scale),
                              key, params)


def record_env_episode(env, act, key, params):
    """One battle from the usual spawn, tick by tick, for the viewer: `act(EnvState, key) ->
    actions` each decision; battle states [T+1] (the start included), `TickInfo`s [T] and the
    `sim.render.GroupPlan` [T] (groups and their targets), T = decisions x frame_skip. Each
    decision is the env's own (`ClusterEnv.advance_ticks`), so the film is exactly its dynamics.
    `params` (`ClusterEnv.evaluation_params()`) is built on the host: it rasterises the terrain."""
    from marl_cluster.control.execute import group_targets
    from marl_cluster.sim.render import GroupPlan

    fs = env.config.sim.frame_skip

    def decision(state, k):
        k_act, k_env = jax.random.split(k)
        actions = act(state, k_act)
        moves = actions[0] if isinstance(actions, tuple) else actions  # kmeans_learned: (moves, choice)
        g = state.groups
        targets = group_targets(g, moves, env.config.action_scale, params.scenario.params.size)
        plan = GroupPlan(labels=g.labels, centers=g.centers, targets=targets, alive=g.alive)
        state, _, _, _, ticks = env.advance_ticks(k_env, state, actions, params)
        return state, (ticks, jax.tree_util.tree_map(lambda a: jnp.repeat(a[None], fs, axis=0), plan))

    k_reset, key = jax.random.split(key)
    _, state0 = env.reset(k_reset, params)
    _, ((bs, infos), plan) = jax.lax.scan(decision, state0, jax.random.split(key, env.n_decisions))
    flat = lambda a: a.reshape((-1,) + a.shape[2:])  # [decisions, ticks, ...] -> [T, ...]
    bs, infos, plan = (jax.tree_util.tree_map(flat, t) for t in (bs, infos, plan))
    states = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), state0.battle, bs)
    return states, infos, plan


# ---------------------------------------------------------------------- scripted players
def evaluate_scripted(map_name: str, policy: str, episodes: int, seed: int = 0, frame_skip: int = 8,
                      chunk: int = 1000, sim=None) -> dict:
    """`episodes` seeded battles of the scripted army `policy` ('blob' | 'reference' | 'hold') on
    `map_name`, the battles sharded over the local devices; the summary dict. `sim`: a `SimConfig`
    of that map to play instead of its defaults (other army sizes, `map_scale`, targeting). A
    ValueError naming what is allowed, before anything compiles, for a map or policy that does not
    exist or a `sim` the map cannot place."""
    from marl_cluster import parallel
    from marl_cluster.sim import rollout, scripted

    scenario = _scenario(map_name, sim)
    # by the scenario's name, so a map scaled through `sim.map_scale` is refused as MAP_xS is
    controller = scripted.get_controller(policy, scenario.name)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    devices = parallel.resolve_devices(None)
    # whole batches of battles, a multiple of the device count; the last one is cut to size
    batch = -(-min(chunk, episodes) // len(devices)) * len(devices)
    play = rollout.make_play(scenario, controller, batch, frame_skip, devices=devices)
    na = scenario.n_allies

    def finals(key):
        b = play(key)
        return {"outcome": b.outcome, "allies_alive": b.alive[:, :na].sum(1),
                "enemies_alive": b.alive[:, na:].sum(1)}

    t0 = time.perf_counter()
    r = play_in_batches(finals, episodes, batch, jax.random.PRNGKey(seed))
    out = {"map": map_name, "policy": policy, "seed": seed, "n_allies": na, "n_enemies": scenario.n_enemies,
           **summarize(r["outcome"], r["allies_alive"]), "mean_enemies_alive": float(r["enemies_alive"].mean())}
    out["wall_s"] = time.perf_counter() - t0
    return out


def _scenario(map_name: str, sim=None):
    """The `Scenario` of `map_name` under `sim` (a `SimConfig`; None: the map's defaults), validated
    before anything compiles; a `sim` of another map is refused. Its `name` is the map's as played:
    `MAP_xS` where `sim.map_scale` scales it."""
    from marl_cluster.config import SimConfig
    from marl_cluster.sim import maps

    maps.get_map(map_name)  # a ValueError listing the maps (MAP_xS, a scaled map, is one)
    sim = SimConfig(map=map_name) if sim is None else sim
    if sim.map != map_name:
        raise ValueError(f"sim.map is {sim.map!r}, but the map evaluated is {map_name!r}")
    return maps.scenario_for(sim)


def group_policy_env(map_name: str, k: int, stance: str, decomposition: str = "kmeans", sim=None):
    """The `ClusterEnv` a group-level scripted policy plays through: `k` groups by `decomposition`
    (K-means by default) whose members follow with `stance`, one battle per env (the evaluation
    vmaps them); `sim` a `SimConfig` of the map other than its defaults (see `evaluate_scripted`)."""
    from marl_cluster.config import EnvConfig, SimConfig
    from marl_cluster.env import ClusterEnv

    sim = SimConfig(map=map_name) if sim is None else sim
    # the smallest images: a scripted policy does not look at the observation
    return ClusterEnv(EnvConfig(sim=dataclasses.replace(sim, n_battles=1), decomposition=decomposition, k=k,
                                stance=stance, resolution=8))


GROUP_POLICY_NAMES = ("groups", "stay", "k1_centroid", "all_centroid")
"""`evaluate_groups`'s policies: the map's reference group policy (`control.group_scripted.
GROUP_POLICIES`) and the trivial ones (`TRIVIAL_GROUP_POLICIES`)."""


def resolve_group_policy(map_name: str, policy: str, k: int | None):
    """(k, policy function) of the group-level policy `policy` (`GROUP_POLICY_NAMES`) on `map_name`:
    'groups' is the map's own with `k` groups (default `EnvConfig.k`); a trivial one has its own k,
    and a different `k` is refused. On a scaled map (`MAP_xS`) 'groups' is its map's own where that
    one scales (`group_scripted.SCALABLE_GROUP_POLICIES`). A ValueError naming what is allowed."""
    from marl_cluster.config import EnvConfig
    from marl_cluster.control.group_scripted import GROUP_POLICIES, SCALABLE_GROUP_POLICIES, TRIVIAL_GROUP_POLICIES
    from marl_cluster.sim.maps import split_scaled_name

    if policy == "groups":
        base, scale = split_scaled_name(map_name) or (map_name, 1.0)
        if base not in GROUP_POLICIES:
            raise ValueError(f"map {map_name!r} has no group-level policy; maps with one: {sorted(GROUP_POLICIES)}")
        if scale != 1.0 and base not in SCALABLE_GROUP_POLICIES:
            raise ValueError(f"map {map_name!r}: {base}'s group-level policy walks to fixed waypoints and does not "
                             f"scale; the scaled maps with one: {', '.join(sorted(SCALABLE_GROUP_POLICIES))}")
        return (EnvConfig.k if k is None else k), GROUP_POLICIES[base]
    if policy not in TRIVIAL_GROUP_POLICIES:
        raise ValueError(f"group policy {policy!r} is unknown; allowed: {', '.join(GROUP_POLICY_NAMES)}")
    own_k, fn = TRIVIAL_GROUP_POLICIES[policy]
    if k is not None and k != own_k:
        raise ValueError(f"--policy {policy} plays with k = {own_k}; got k = {k}")
    return own_k, fn


def evaluate_groups(map_name: str, episodes: int, k: int | None, stance: str, seed: int = 0, chunk: int = 500,
                    policy: str = "groups", decomposition: str | None = None, sim=None) -> dict:
    """Play a group-level scripted policy (`resolve_group_policy`: the map's own, 'groups', or a
    trivial one) through `ClusterEnv` (groups by `decomposition`, default the map's own for
    'groups' (`group_scripted.GROUP_DECOMPOSITIONS`, K-means unless it says otherwise) and K-means
    for a trivial one; members following with `stance`); the summary dict. `sim`: a `SimConfig`
    of the map other than its defaults (see `evaluate_scripted`). A ValueError for an unknown
    policy, a map without its own, a bad k, stance or decomposition, or a `sim` the map cannot
    place."""
    from marl_cluster.control.group_scripted import GROUP_DECOMPOSITIONS
    from marl_cluster.sim.maps import split_scaled_name

    scenario = _scenario(map_name, sim)  # a ValueError listing the maps, or naming a bad field
    played = scenario.name  # MAP_xS where sim.map_scale scales it, so its policy is resolved as such
    base = split_scaled_name(played)[0]  # flat_x2 -> flat
    k, fn = resolve_group_policy(played, policy, k)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if decomposition is None:
        decomposition = GROUP_DECOMPOSITIONS.get(base, "kmeans") if policy == "groups" else "kmeans"
    env = group_policy_env(map_name, k, stance, decomposition, sim)
    n = min(chunk, episodes)
    play = make_env_play(env, group_actor(env, fn), n, devices=eval_devices(n))
    t0 = time.perf_counter()
    r = play_in_batches(lambda key: play(None, key), episodes, n, jax.random.PRNGKey(seed))
    out = {"map": map_name, "policy": policy, "k": k, "decomposition": decomposition, "stance": stance, "seed": seed,
           "n_allies": scenario.n_allies, "n_enemies": scenario.n_enemies,
           **summarize(r["outcome"], r["allies_alive"], r["return"])}
    out["wall_s"] = time.perf_counter() - t0
    return out


# ---------------------------------------------------------------------- trained policies
_PLAYERS: dict = {}  # (trainer id, batch, deterministic) -> (trainer, jitted player): one compile per mode


def _player(trainer, batch: int, deterministic: bool):
    ident = (id(trainer), batch, deterministic)
    if ident not in _PLAYERS or _PLAYERS[ident][0] is not trainer:
        _PLAYERS[ident] = (trainer, make_evaluate(trainer, batch, deterministic, eval_devices(batch)))
    return _PLAYERS[ident][1]


def seed_variables(state, seed_index: int = 0) -> dict:
    """One seed's network variables (`params`, and `batch_stats` where the network has them) from a
    train state with a leading seed axis, copied to this host (process 0 evaluates alone)."""
    from marl_cluster.distributed import host_copy

    both = host_copy({"params": state.params, "batch_stats": state.batch_stats})
    variables = jax.tree_util.tree_map(lambda a: a[seed_index], both)
    return variables if variables["batch_stats"] else {"params": variables["params"]}


def _battles_key(cfg, battles: int | None) -> jax.Array:
    """The key of a run's evaluation battles: from `cfg.seed` only, or another set for `battles`."""
    key = jax.random.PRNGKey(10_000 + cfg.seed)
    return key if battles is None else jax.random.fold_in(key, battles + 1)


def evaluate_policy(trainer, state, cfg, episodes: int, deterministic: bool = True, seed_index: int = 0,
                    battles: int | None = None) -> dict:
    """One seed's policy (`seed_index` of the train state's seeds) over `episodes` battles from the
    usual spawn, by the mode of its action distribution (`deterministic`) or sampling as in
    training; the summary dict. The battles depend on `cfg.seed` only, so every seed, mode and
    checkpoint of a run meets the same ones; `battles` (an int) draws another set instead, as the
    stop rule's checks do so that the final evaluation is not of battles a stop was chosen on."""
    variables = seed_variables(state, seed_index)
    batch = min(episodes, 500)
    play = _player(trainer, batch, deterministic)
    r = play_in_batches(lambda key: play(variables, key), episodes, batch, _battles_key(cfg, battles))
    out = {"map": cfg.env.sim.map, "decomposition": cfg.env.decomposition, "k": trainer.env.n_groups,
           "seed_index": seed_index, "actions": trainer.config.deterministic_action if deterministic else "sampled",
           **summarize(r["outcome"], r["allies_alive"], r["return"])}
    if "choice_counts" in r:  # kmeans_learned: which type weights the policy clustered with
        out[CHOICE_KEY] = choice_shares(r["choice_counts"], trainer.env.config.learned_type_weights)
    return out


CHECK_BATCH = 100  # battles per call of the stop rule's check: fewer than the 500 of an evaluation, so a
# check that cannot pass stops early, and on 2 CPU devices 5 x 100 battles also ran faster than
# 1 x 500 (21 s against 25-29 s for defense; docs/performance.md)


def reaches_win_rate(trainer, state, cfg, episodes: int, target: float, seed_index: int = 0,
                     battles: int | None = None, batch: int = CHECK_BATCH) -> dict:
    """Whether one seed's deterministic policy wins at least `target` of `episodes` battles from
    the usual spawn (the stop rule's check): the battles are played `batch` at a time, and the
    check ends as soon as its answer is known, once the wins so far plus every battle still to play
    fall short of `target`. The answer is the one all `episodes` battles would give; only the
    battles not needed are skipped. `battles` draws the set as `evaluate_policy` does.
    Returns {"win_rate": wins / battles played, "episodes": battles played, "reached": bool}."""
    variables = seed_variables(state, seed_index)
    batch = min(episodes, batch)
    play = _player(trainer, batch, True)

    def hopeless(r):  # even winning every battle still to play would fall short
        return (int((r["outcome"] == WIN).sum()) + episodes - len(r["outcome"])) / episodes < target

    outcome = play_in_batches(lambda key: play(variables, key), episodes, batch, _battles_key(cfg, battles),
                              enough=hopeless)["outcome"]
    wins, played = int((outcome == WIN).sum()), len(outcome)
    return {"win_rate": wins / played, "episodes": played, "reached": played == episodes and wins / episodes >= target}


def mode_and_sampled(trainer, state, cfg, episodes: int, seed_index: int = 0) -> dict:
    """{"mode": {EVAL_KEYS}, "sampled": {EVAL_KEYS}} of one seed's policy."""
    out = {}
    for mode, det in (("mode", True), ("sampled", False)):
        e = evaluate_policy(trainer, state, cfg, episodes, det, seed_index)
        out[mode] = _kept(e)
    return out


def evaluate_seeds(trainer, state, cfg, episodes: int, seeds=None) -> list[dict]:
    """The run's seeds (`seeds`, default all) by the mode and by sampled actions:
    [{"seed_index": s, "mode": {...}, "sampled": {...}}, ...] (the `EVAL_KEYS` of each)."""
    return [{"seed_index": s, **mode_and_sampled(trainer, state, cfg, episodes, s)}
            for s in (range(cfg.n_seeds) if seeds is None else seeds)]


def evaluate_run(trainer, state, cfg, run_dir: str, episodes: int) -> dict:
    """The evaluation `experiments.run` writes to eval.json when a run finishes: seed 0's final
    policy by the mode of its actions (the top level: `evaluate_policy`'s summary and "update"),
    "sampled" (the same policy sampling its actions), "best" (the best checkpoint by both, where it
    is not the final one) and, for several seeds, "seeds" (`evaluate_seeds`). A best checkpoint
    that cannot be read is reported in one line on stderr and left out."""
    import sys

    from marl_cluster.checkpoint import RunCheckpoints

    summary = evaluate_policy(trainer, state, cfg, episodes, deterministic=True)
    summary["update"] = int(np.max(np.asarray(state.update)))
    # the mode of a briefly trained policy can behave very differently from its samples, so the
    # sampled policy, the behaviour it was trained with, is evaluated too
    sampled = evaluate_policy(trainer, state, cfg, episodes, deterministic=False)
    summary["sampled"] = _kept(sampled)
    if jax.process_count() == 1:  # a restore outside the other processes would wait for them
        # PPO can lose a strategy it had found: the best checkpoint (by training win rate) too
        reader = RunCheckpoints(run_dir)
        try:
            best_step = reader.best.latest_step()
            if best_step is not None and best_step != summary["update"]:
                try:
                    _, best_state = reader.restore_best(state)
                except (FileNotFoundError, RuntimeError) as e:
                    print(f"warning: {e}; eval.json holds the final policy only", file=sys.stderr)
                else:
                    summary["best"] = {"update": int(best_step),
                                       **mode_and_sampled(trainer, best_state, cfg, episodes)}
        finally:
            reader.close()
    if cfg.n_seeds > 1:  # one seed is not a result: every seed's final policy, from the usual spawn
        seed0 = {"seed_index": 0, "mode": _kept(summary), "sampled": summary["sampled"]}
        summary["seeds"] = [seed0] + evaluate_seeds(trainer, state, cfg, episodes, range(1, cfg.n_seeds))
    return summary


def save_policy_gif(trainer, state, cfg, path: str, seed_index: int = 0, key: jax.Array | None = None,
                    deterministic: bool = True, every: int = 8, title: str | None = None) -> tuple[int, int]:
    """One battle of a seed's policy (its mode, or sampled) from the usual spawn, drawn with its
    groups and their orders, rendered to `path`; the battle's key defaults to the run's seed.
    Returns (frames written, final outcome)."""
    from marl_cluster.sim import render

    variables = seed_variables(state, seed_index)
    key = jax.random.PRNGKey(cfg.seed) if key is None else key
    params = trainer.env.evaluation_params()  # on the host: it rasterises the terrain
    record = jax.jit(lambda v, k: record_policy_episode(trainer, v, k, params, deterministic))
    states, infos, plan = record(variables, key)
    title = f"{cfg.env.sim.map} / trained" if title is None else title
    n = render.save_gif(path, trainer.env.scenario, states, infos, every=every, title=title, plan=plan)
    return n, int(states.outcome[-1])


def evaluate_saved_run(run_dir: str, episodes: int, which: str = "latest", deterministic: bool = True,
                       seed_index: int = 0, deterministic_action: str | None = None, overrides=()) -> dict:
    """One seed (`seed_index`) of a run directory's checkpoint (`latest` or `best`) over `episodes`
    battles, under the run's config with `overrides` ('FIELD=VALUE', e.g. smaller live armies). A
    ValueError for a seed the run does not have, a bad override or a run directory that cannot be
    read, before anything compiles; FileNotFoundError / RuntimeError for a missing or unreadable
    checkpoint."""
    from marl_cluster import runs

    cfg = runs.apply_overrides(runs.load_config(run_dir), overrides)
    runs.check_run_seed(cfg, seed_index)
    cfg, trainer, state, step = runs.load_run(run_dir, which, deterministic_action, overrides)
    out = evaluate_policy(trainer, state, cfg, episodes, deterministic, seed_index)
    out.update({"run": run_dir, "checkpoint": which, "update": step, "policy": "trained"})
    if overrides:
        out["overrides"] = list(overrides)
    return out


def record_all_seeds(run_dir: str, episodes: int) -> list[dict]:
    """Every seed of a run's latest checkpoint by the mode and sampled, recorded in the run's
    eval.json under "seeds" (as a multi-seed `experiments.run` does when it finishes)."""
    from marl_cluster import runs

    cfg, trainer, state, step = runs.load_run(run_dir, "latest")
    seeds = evaluate_seeds(trainer, state, cfg, episodes)
    path = os.path.join(run_dir, "eval.json")
    record = runs.read_json(path) if os.path.exists(path) else {}
    if not isinstance(record, dict):
        raise ValueError(f"{path} holds no evaluation record (a JSON object)")
    if record.get("update", step) != step:
        raise ValueError(f"{path} is of update {record['update']} but the latest checkpoint is update {step}")
    record["seeds"] = seeds
    runs.write_json(path, record)
    return seeds
