"""The decision-level environment: one step = execute the groups' moves -> `frame_skip` world ticks
-> cluster the survivors -> observe.

Gymnax-style pure functions on explicit params (`reset(key, params)`, `step(key, state, actions,
params)`) for one battle, to be vmapped over battles, plus `BraxClusterEnv`, an adapter to brax's
`Env` interface so brax's training wrappers (vmap, episode, auto-reset) can drive it.

Observation: `control.observe.Observation` (G groups, R x R images). Action: [G, 2] in [-1, 1]^2,
one move per group (ignored for empty groups); with `decomposition='kmeans_learned'` it may be a
pair (moves [G, 2], choice [] int32), the choice an index into `EnvConfig.learned_type_weights`: the
type weight the groups of the next decision are clustered with (a bare [G, 2] keeps
`kmeans_type_weight`). Reward per decision: (damage dealt - damage taken)
/ the enemy army's total health, + `win_bonus` on a win, - `loss_penalty` on a loss,
- `timeout_penalty` on a time-out.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from marl_cluster.config import TRAIN_BATTLES, EnvConfig, SimConfig, TrainConfig, check_int
from marl_cluster.control import decompose, execute, observe
from marl_cluster.control.decompose import Groups
from marl_cluster.control.observe import Observation
from marl_cluster.sim import maps, rollout
from marl_cluster.sim.maps import Scenario
from marl_cluster.sim.types import LOSS, RUNNING, TIMEOUT, WIN, BattleState


def check_config(config: EnvConfig) -> Scenario:
    """Validate what in `config` depends on its map, and return the map's scenario.

    The checks a config cannot make on its own (it builds nothing): the map is known and can place
    the armies, `k` is at most the army's size, and a spawn curriculum has a map `spawn_region`.
    Raises a ValueError naming the field, the value and what is allowed, before anything compiles.
    """
    scenario = maps.scenario_for(config.sim)
    c = "EnvConfig"
    if config.decomposition != "independent":
        check_int(c, "k", config.k, 1, scenario.n_allies)
    if config.decomposition == "kmeans_learned" and len(set(scenario.composition[:scenario.n_allies])) < 2:
        raise ValueError(f"{c}.decomposition='kmeans_learned' picks a unit-type weight, so it needs a map with "
                         f"several allied unit types; map {config.sim.map!r} has one")
    if config.spawn_spread > 0 and maps.get_map(config.sim.map).spawn_region is None:
        with_region = sorted(m for m, spec in maps.MAPS.items() if spec.spawn_region is not None)
        raise ValueError(
            f"{c}.spawn_spread={config.spawn_spread} needs a map with a spawn_region; "
            f"map {config.sim.map!r} has none (maps with one: {with_region})"
        )
    return scenario


# The actor's head where a map's default command does not use TrainConfig.head's default. Defense's
# mode lagged its samples under the free categoricals ("discrete"): seed 0 stopped as solved at
# 983,040 decisions, and at 614,400 with "binned_normal", whose mode is the bin nearest the samples'
# centre (docs/training.md, "A unimodal head on defense"). Hill and flat keep "discrete", the head
# their acceptance runs were measured with.
TRAIN_HEADS = {"defense": "binned_normal"}


def default_train_config(map_name: str = "hill", preset: str = "fast", **env_kwargs) -> TrainConfig:
    """A `TrainConfig` for `map_name` with `preset`'s network and the map's own training defaults
    (its spawn curriculum, `MapSpec.train_spawn_spread`; its head, `TRAIN_HEADS`). Keyword arguments
    set `SimConfig` or `EnvConfig` fields; `n_battles` defaults to `config.TRAIN_BATTLES`. Validated
    like `ClusterEnv`."""
    env_kwargs.setdefault("spawn_spread", maps.sim_map(map_name).train_spawn_spread)
    sim_kwargs = {k: env_kwargs.pop(k) for k in list(env_kwargs) if k in SimConfig.__dataclass_fields__}
    sim_kwargs.setdefault("n_battles", TRAIN_BATTLES)
    cfg = TrainConfig(env=EnvConfig(sim=SimConfig(map=map_name, **sim_kwargs), **env_kwargs), preset=preset,
                      head=TRAIN_HEADS.get(map_name, TrainConfig.head))
    check_config(cfg.env)
    return cfg


def shaping_term(phi0, phi1, done, gamma: float | None = None):
    """The potential-based shaping of one decision from s (potential phi0) to s' (phi1):
    gamma * phi(s') - phi(s), with phi(s') = 0 when the decision ended the episode; gamma None is
    today's undiscounted phi(s') - phi(s) (EnvConfig.shaping_gamma). Over an episode s0 .. sT the
    terms discounted by gamma sum to -phi(s0)."""
    phi1 = jnp.where(done, 0.0, phi1)
    if gamma is not None:
        phi1 = gamma * phi1
    return phi1 - phi0


@struct.dataclass
class EnvParams:
    """Traced parameters: the scenario and what is derived from it once."""

    scenario: Scenario
    terrain: jnp.ndarray  # [R, R] terrain coverage image (used only with terrain_channel)
    enemy_health: jnp.ndarray  # [] the enemy army's total health + shields, the reward's scale
    # [] chance that reset starts the allies anywhere in the map's spawn region (EnvConfig.spawn_spread);
    # `evaluation_params` sets it to 0
    spawn_spread: jnp.ndarray


@struct.dataclass
class EnvState:
    """One battle between decisions."""

    battle: BattleState
    groups: Groups  # the groups the next actions are for
    episode_return: jnp.ndarray  # [] float32 so far
    episode_length: jnp.ndarray  # [] int32 decisions so far
    # kmeans_learned only: [] int32 index of the type weight that made `groups` (-1: the config's
    # `kmeans_type_weight`, as at an episode's start); None for every other decomposition, so their
    # state, and their checkpoints, are as before
    choice: jnp.ndarray | None = None


@struct.dataclass
class EnvInfo:
    """Per-decision diagnostics. The episode_* fields are the finished episode's when done."""

    done: jnp.ndarray  # [] bool
    win: jnp.ndarray  # [] bool, only ever true on the decision that ends the episode
    loss: jnp.ndarray
    timeout: jnp.ndarray
    damage_dealt: jnp.ndarray  # [] this decision
    damage_taken: jnp.ndarray
    episode_return: jnp.ndarray
    episode_length: jnp.ndarray
    allies_alive: jnp.ndarray  # [] int32 at the end of the decision


class ClusterEnv:
    """The hierarchical environment for one `EnvConfig` (static: shapes, names, constants)."""

    def __init__(self, config: EnvConfig):
        self.config = config
        self.scenario = check_config(config)
        # groups per battle: k, or one per ally for the independent decomposition
        self.n_groups = self.scenario.n_allies if config.decomposition == "independent" else config.k
        # decisions any episode needs to end (by the time limit at the latest): scan lengths
        self.n_decisions = self.scenario.params.n_decisions(config.sim.frame_skip)
        size = tuple(float(v) for v in self.scenario.params.size)
        self._decompose = decompose.make_decompose(config.decomposition, config.k, config.kmeans_iters, size,
                                                   config.kmeans_inits)
        self._stance = config.group_stance
        # [U] each unit's type among the map's types (static), None on a one-type map: the
        # observation's type channels and kmeans_features' type coordinates come from it
        sc = self.scenario
        self.unit_type = sc.type_index() if len(sc.unit_types) > 1 else None
        na = sc.n_allies
        types = np.zeros(na + sc.n_enemies, np.int32) if self.unit_type is None else self.unit_type
        self.n_ally_types = len(np.unique(types[:na]))
        self.n_enemy_types = len(np.unique(types[na:]))
        # [A, Ta] each ally's type one-hot, for kmeans_features' type coordinates
        self._ally_type_hot = (types[:na, None] == np.unique(types[:na])[None, :]).astype(np.float32)

    # ------------------------------------------------------------------ params and spaces
    def default_params(self) -> EnvParams:
        sc = self.scenario
        u = sc.params.units
        na = sc.n_allies
        img = observe.terrain_image(sc.params.terrain, sc.params.size, self.config.image_resolution)
        return EnvParams(
            scenario=sc,
            terrain=jnp.asarray(img),
            enemy_health=(u.max_health[na:] + u.max_shield[na:]).sum(),
            spawn_spread=jnp.float32(self.config.spawn_spread),
        )

    def evaluation_params(self) -> EnvParams:
        """`default_params` with every episode starting from the map's usual spawn."""
        return self.default_params().replace(spawn_spread=jnp.float32(0.0))

    @property
    def action_shape(self) -> tuple[int, int]:
        return (self.n_groups, 2)

    @property
    def n_world_channels(self) -> int:
        """Global image channels: allies by type, enemies by type (, terrain); 2 (3) on one type."""
        return self.n_ally_types + self.n_enemy_types + (1 if self.config.terrain_channel else 0)

    @property
    def n_local_channels(self) -> int:
        """A group image's channels: one per ally type."""
        return self.n_ally_types

    @property
    def n_unit_features(self) -> int:
        """Features per unit in `Observation.units`: 4, plus a type one-hot on a mixed map."""
        return 4 if self.unit_type is None else 4 + len(self.scenario.unit_types)

    @property
    def n_cluster_choices(self) -> int:
        """Type weights the policy picks from each decision (`kmeans_learned`), else 0."""
        return len(self.config.learned_type_weights) if self.config.decomposition == "kmeans_learned" else 0

    # ------------------------------------------------------------------ pieces
    def cluster(self, key, battle: BattleState, prev: Groups | None, choice=None) -> Groups:
        """Group the living allies (warm-started from `prev` where the method uses it). `choice`
        ([] int32, `kmeans_learned` only): the index of the type weight in
        `EnvConfig.learned_type_weights`; None uses `kmeans_type_weight`."""
        na = self.scenario.n_allies
        features = None
        if self.config.decomposition in ("kmeans_features", "kmeans_learned"):
            weight = None
            if choice is not None and self.n_cluster_choices:
                weight = jnp.asarray(self.config.learned_type_weights, jnp.float32)[choice]
            features = self.cluster_features(battle, weight)
        return self._decompose(key, battle.pos[:na], battle.alive[:na], prev, features)

    def cluster_features(self, battle: BattleState, type_weight=None) -> jnp.ndarray:
        """[A, F] what `kmeans_features` clusters on beside positions, in cells: each ally's type
        one-hot times `kmeans_type_weight` (only on a map with several ally types) and its health
        fraction times `kmeans_health_weight` (only when that weight is not 0). `type_weight` ([]
        traced, `kmeans_learned`'s pick) replaces `kmeans_type_weight`; a 0 then puts every ally at
        the same type coordinates, which is position and health K-means."""
        cfg, na = self.config, self.scenario.n_allies
        u = self.scenario.params.units
        cols = []
        if self.n_ally_types > 1 and type_weight is not None:
            cols.append(jnp.asarray(self._ally_type_hot) * type_weight)
        elif self.n_ally_types > 1 and cfg.kmeans_type_weight > 0:
            cols.append(jnp.asarray(self._ally_type_hot * cfg.kmeans_type_weight))
        if cfg.kmeans_health_weight > 0:
            frac = observe.health_fraction(battle.health[:na], battle.shield[:na], u.max_health[:na],
                                           u.max_shield[:na])
            cols.append(frac[:, None] * cfg.kmeans_health_weight)
        return jnp.concatenate(cols, axis=1) if cols else jnp.zeros((na, 0), jnp.float32)

    def observe(self, battle: BattleState, groups: Groups, params: EnvParams) -> Observation:
        """The observation of a battle and its groups."""
        return self.observe_arrays(battle.pos, battle.health, battle.shield, groups, params, battle.tick)

    def observe_arrays(self, pos, health, shield, groups: Groups, params: EnvParams, tick=None) -> Observation:
        """`observe` from the few arrays it needs ([U, 2], [U], [U], and with `time_in_obs` the
        battle's [] tick), so a rollout buffer can keep just those and re-rasterise in the update."""
        u = params.scenario.params.units
        frac = observe.health_fraction(health, shield, u.max_health, u.max_shield)
        terrain = params.terrain if self.config.terrain_channel else None
        obs = observe.observe(
            pos, frac, groups, self.scenario.n_allies, params.scenario.params.size, self.config.image_resolution,
            terrain, self.unit_type,
        )
        if self.config.time_in_obs:
            if tick is None:
                raise ValueError("EnvConfig.time_in_obs: observe_arrays needs the battle's tick")
            obs = obs.replace(time_left=observe.time_left(tick, self.scenario.params.time_limit))
        return obs

    def potential(self, battle: BattleState) -> jnp.ndarray:
        """[] minus the mean distance from each living ally to its nearest living enemy, as a
        fraction of the map's diagonal (0 when either side is wiped out)."""
        na = self.scenario.n_allies
        alive = battle.alive
        a_pos, e_pos = battle.pos[:na], battle.pos[na:]
        d2 = jnp.sum((a_pos[:, None, :] - e_pos[None, :, :]) ** 2, axis=-1)
        d2 = jnp.where(alive[na:][None, :], d2, jnp.inf)
        nearest = jnp.sqrt(jnp.min(d2, axis=1))
        a_alive = alive[:na]
        any_both = a_alive.any() & alive[na:].any()
        mean = jnp.where(a_alive & any_both, nearest, 0.0).sum() / jnp.maximum(a_alive.sum(), 1)
        diag = jnp.sqrt(jnp.sum(jnp.asarray(self.scenario.params.size) ** 2))
        return jnp.where(any_both, -mean / diag, 0.0)

    # ------------------------------------------------------------------ gymnax-style API
    def reset(self, key: jax.Array, params: EnvParams) -> tuple[Observation, EnvState]:
        """A fresh battle, clustered (cold start) and observed."""
        state = self._fresh(key, params)
        return self.observe(state.battle, state.groups, params), state

    def step_env(self, key, state: EnvState, actions, params: EnvParams):
        """One decision without auto-reset: (obs, state, reward, done, info)."""
        new, reward, done, info = self._advance(key, state, actions, params)
        return self.observe(new.battle, new.groups, params), new, reward, done, info

    def _fresh(self, key, params: EnvParams) -> EnvState:
        k_battle, k_cluster = jax.random.split(key)
        battle = maps.reset(k_battle, params.scenario, params.spawn_spread)
        return EnvState(
            battle=battle,
            groups=self.cluster(k_cluster, battle, None),
            episode_return=jnp.zeros((), jnp.float32),
            episode_length=jnp.zeros((), jnp.int32),
            choice=jnp.int32(-1) if self.n_cluster_choices else None,
        )

    def _advance(self, key, state: EnvState, actions, params: EnvParams):
        """execute -> frame_skip ticks -> cluster: (state, reward, done, info), nothing observed."""
        return self.advance_ticks(key, state, actions, params)[:4]

    def advance_ticks(self, key, state: EnvState, actions, params: EnvParams):
        """One decision without auto-reset or observation, keeping its ticks: (state, reward, done,
        info, (battle states [frame_skip], `TickInfo`s [frame_skip])). What `step_env` advances by;
        a viewer replays a policy's episode tick by tick from it (`evaluation.record_policy_episode`)
        with exactly the environment's dynamics. Unused, the per-tick outputs cost nothing under jit."""
        sc = params.scenario
        na = self.scenario.n_allies
        battle = state.battle
        choice = None
        if isinstance(actions, tuple):  # kmeans_learned: (moves [G, 2], type-weight choice [])
            actions, choice = actions
        orders = execute.execute(
            state.groups, actions, battle.pos[:na], self.config.action_scale, sc.params.size, self._stance
        )
        battle = rollout.set_ally_orders(battle, orders, na)
        battle, ticks, (tick_states, tick_infos) = rollout.run_ticks_kept(battle, sc, self.config.sim.frame_skip)
        groups = self.cluster(key, battle, state.groups, choice)
        new_choice = state.choice
        if choice is not None and state.choice is not None:
            # a pick that differs from the last one clusters from a cold start: warm-started from
            # groups made at another weight, K-means can stay in their optimum (tests/test_mixed.py),
            # and a pick's groups should depend on where the units are, not on the picks before it
            cold = self.cluster(key, battle, None, choice)
            changed = jnp.asarray(choice) != state.choice
            groups = jax.tree_util.tree_map(lambda c, w: jnp.where(changed, c, w), cold, groups)
            new_choice = jnp.asarray(choice, jnp.int32)
        out = battle.outcome
        was_running = state.battle.outcome == RUNNING
        win = was_running & (out == WIN)
        loss = was_running & (out == LOSS)
        timeout = was_running & (out == TIMEOUT)
        c = self.config
        reward = (ticks.damage_dealt - ticks.damage_taken) / params.enemy_health
        reward = reward + c.win_bonus * win - c.loss_penalty * loss - c.timeout_penalty * timeout
        done = out != RUNNING
        ep_ret = state.episode_return + reward  # the task's return, without the shaping below
        if c.approach_shaping > 0:
            # potential-based shaping (Ng, Harada & Russell 1999): F = g phi(s') - phi(s), phi(end) = 0,
            # so every episode's shaping sums to -phi(start) in the return discounted by g and the best
            # policy does not change; it only tells the learner early that closing in on the enemy is
            # how damage happens. g = 1 (EnvConfig.shaping_gamma None) is today's undiscounted term.
            # terminal_potential "final": phi(end) is the final state's, so an episode that times out
            # far from the enemy is not paid back what it did not close (a wipe-out has phi = 0 anyway)
            end = done if c.terminal_potential == "zero" else jnp.zeros_like(done)
            shaping = shaping_term(self.potential(state.battle), self.potential(battle), end, c.shaping_gamma)
            reward = reward + c.approach_shaping * shaping
        ep_len = state.episode_length + 1
        new = EnvState(battle=battle, groups=groups, episode_return=ep_ret, episode_length=ep_len, choice=new_choice)
        info = EnvInfo(
            done=done,
            win=win,
            loss=loss,
            timeout=timeout,
            damage_dealt=ticks.damage_dealt,
            damage_taken=ticks.damage_taken,
            episode_return=ep_ret,
            episode_length=ep_len,
            allies_alive=battle.alive[:na].sum(),
        )
        return new, reward.astype(jnp.float32), done, info, (tick_states, tick_infos)

    def step(self, key, state: EnvState, actions, params: EnvParams):
        """One decision with auto-reset: when the episode ends, the returned obs and state are a
        fresh episode's, and `info` carries the finished one's outcome, return and length."""
        k_step, k_reset = jax.random.split(key)
        new, reward, done, info = self._advance(k_step, state, actions, params)
        fresh = self._fresh(k_reset, params)
        # under vmap both sides are computed anyway; pick the state first and rasterise only once
        new = jax.tree_util.tree_map(lambda x, y: jnp.where(done, x, y), fresh, new)
        return self.observe(new.battle, new.groups, params), new, reward, done, info


# ---------------------------------------------------------------------- brax adapter
def obs_dict(obs: Observation) -> dict[str, jnp.ndarray]:
    """An `Observation` as the dict of float arrays brax expects."""
    d = {
        "local": obs.local,
        "world": obs.world,
        "mask": obs.mask.astype(jnp.float32),
        "centers": obs.centers,
        "units": obs.units,
    }
    if obs.time_left is not None:
        d["time_left"] = obs.time_left
    return d


def make_brax_env(config: EnvConfig):
    """A brax `Env` for `config`: `reset(rng) -> State`, `step(state, action[G*2]) -> State`.

    brax is imported here only (importing it pulls in mujoco, which is slow). The rng lives in
    `state.info['rng']`; `pipeline_state` is the `EnvState`. There is no auto-reset inside: brax's
    `AutoResetWrapper` does it. Metrics: win, loss, timeout, damage_dealt, damage_taken.
    """
    from marl_cluster.brax_import import import_brax

    base = import_brax("brax.envs.base")
    Env, State = base.Env, base.State

    class BraxClusterEnv(Env):
        def __init__(self):
            self.env = ClusterEnv(config)
            self.params = self.env.default_params()

        def reset(self, rng: jax.Array) -> State:
            rng, key = jax.random.split(rng)
            obs, s = self.env.reset(key, self.params)
            zero = jnp.zeros(())
            metrics = {m: zero for m in ("win", "loss", "timeout", "damage_dealt", "damage_taken")}
            return State(pipeline_state=s, obs=obs_dict(obs), reward=zero, done=zero, metrics=metrics,
                         info={"rng": rng})

        def step(self, state: State, action: jax.Array) -> State:
            rng, key = jax.random.split(state.info["rng"])
            actions = action.reshape(self.env.action_shape)
            obs, s, reward, done, info = self.env.step_env(key, state.pipeline_state, actions, self.params)
            metrics = {
                "win": info.win.astype(jnp.float32),
                "loss": info.loss.astype(jnp.float32),
                "timeout": info.timeout.astype(jnp.float32),
                "damage_dealt": info.damage_dealt,
                "damage_taken": info.damage_taken,
            }
            state.info.update(rng=rng)
            return state.replace(pipeline_state=s, obs=obs_dict(obs), reward=reward,
                                 done=done.astype(jnp.float32), metrics=metrics)

        @property
        def observation_size(self):
            r, g, c = self.env.config.image_resolution, self.env.n_groups, self.env.n_world_channels
            u = self.env.scenario.n_allies + self.env.scenario.n_enemies
            size = {"local": (g, r, r, self.env.n_local_channels), "world": (r, r, c), "mask": (g,),
                    "centers": (g, 2), "units": (u, self.env.n_unit_features)}
            if self.env.config.time_in_obs:
                size["time_left"] = ()
            return size

        @property
        def action_size(self) -> int:
            return math.prod(self.env.action_shape)

        @property
        def backend(self) -> str:
            return "marl_cluster"

    return BraxClusterEnv()
