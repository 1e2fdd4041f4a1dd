"""The decision-level environment as a JaxMARL `MultiAgentEnv`, so JaxMARL's baselines (IPPO,
MAPPO, ...) and wrappers (`jaxmarl.wrappers.baselines.LogWrapper`) can train on our maps.

    from marl_cluster.compat.jaxmarl import JaxMARLClusterEnv, JaxMARLConfig
    env = JaxMARLClusterEnv(JaxMARLConfig(EnvConfig(sim=SimConfig(map="hill"), k=4, resolution=16)))
    obs, state = env.reset(key)                      # obs[agent]: [obs_size], obs["world_state"]: [state_size]
    obs, state, rewards, dones, infos = env.step(key, state, {a: 0 for a in env.agents})

Agents. One per group: `group_0 .. group_{k-1}` for the `kmeans` and `grid` decompositions, and
`unit_0 .. unit_{A-1}` (one per ally) for `independent`. Agent i commands group i of
`ClusterEnv` (K-means keeps a group's identity between decisions by warm-starting).

Actions (`JaxMARLConfig.actions`). `discrete` (the default, what JaxMARL's baselines are written
for): `Discrete(9)`, 0 = stay (the group gathers on its centre), 1..8 = a unit-length move
towards N (+y), NE, E, SE, S, SW, W, NW, i.e. the group's 2-D action (cos a, sin a) in [-1, 1]^2
(`COMPASS`). `continuous`: `Box(-1, 1, (2,))`, the group's action itself. Either way the members
walk to `centre + EnvConfig.action_scale * action`.

Observation of each agent, a flat float32 vector of `obs_size` in this order:
  - its group's local image, R' x R' (its members' health mass);
  - the world image, R' x R' x C, channels allies, enemies (and terrain with
    `EnvConfig.terrain_channel`), pixel-interleaved as `Observation.world` is;
  - its group's centre (x, y) as fractions of the map size, and 1.0 if the group has living
    members, else 0.0;
  - with `EnvConfig.time_in_obs`, the fraction of the time limit left.
R' = `EnvConfig.image_resolution` / `JaxMARLConfig.pool`: the images are sum-pooled by `pool`, so a
pooled image still sums to the health mass it shows. `obs["world_state"]` (and `world_state`), for
a centralised critic, is every unit's (x, y, health fraction, alive) ([U, 4], allies first), every
group's centre and alive flag ([G, 2], [G]), and the time left with `time_in_obs`, flattened.

Rewards: the environment's team reward, the same for every agent. Dones: the episode's end for
every agent and `"__all__"`, and an agent whose group has no living member is done too (as in
SMAX). Infos: the decision's `EnvInfo` fields (win, loss, timeout, damage, the finished
episode's return without shaping and length, allies alive), each repeated to [num_agents] as
the baselines reshape them. `step` auto-resets as every JaxMARL environment does
(`MultiAgentEnv.step`): it splits the key exactly as `ClusterEnv.step` does, so for the same keys
and actions the two play the same battles.
"""

from __future__ import annotations

import dataclasses
import io
import sys

import jax
import jax.numpy as jnp
import numpy as np

from marl_cluster.config import EnvConfig, check_choice, check_int
from marl_cluster.control.observe import Observation
from marl_cluster.env import ClusterEnv, EnvParams, EnvState


def _import_jaxmarl():
    """jaxmarl's `MultiAgentEnv`, `Box` and `Discrete`, without the lines its import prints.

    Importing jaxmarl prints two lines about optional environments, and its MABrax module, which
    imports brax, sets `sys.stdout`/`sys.stderr` back to `sys.__stdout__`/`sys.__stderr__` when
    done (dropping any redirect or capture, pytest's included): both are pointed at a sink for the
    import and everything is put back after it.
    """
    saved = sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__
    sink = io.StringIO()
    sys.stdout = sys.__stdout__ = sink
    try:
        from jaxmarl.environments.multi_agent_env import MultiAgentEnv
        from jaxmarl.environments.spaces import Box, Discrete
    except ImportError as e:
        if not (e.name or "").startswith("jaxmarl"):
            raise
        raise ImportError("marl_cluster.compat.jaxmarl needs JaxMARL, the optional extra: "
                          "pip install -e '.[jaxmarl]' (Python >= 3.11)") from e
    finally:
        sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__ = saved
    return MultiAgentEnv, Box, Discrete


MultiAgentEnv, Box, Discrete = _import_jaxmarl()

ACTION_MODES = ("discrete", "continuous")

# [9, 2] the discrete actions as group actions: stay, then N, NE, E, SE, S, SW, W, NW (N = +y),
# all moves of unit length so a diagonal goes no further than a straight move
_ANGLES = np.deg2rad([90.0, 45.0, 0.0, -45.0, -90.0, -135.0, 180.0, 135.0])
COMPASS = np.concatenate([np.zeros((1, 2)), np.stack([np.cos(_ANGLES), np.sin(_ANGLES)], 1)]).astype(np.float32)
COMPASS[np.abs(COMPASS) < 1e-7] = 0.0
STAY = 0


@dataclasses.dataclass(frozen=True)
class JaxMARLConfig:
    """The JaxMARL view of one `EnvConfig`: which action space, how coarse the flat images are."""

    env: EnvConfig = EnvConfig()
    actions: str = "discrete"  # ACTION_MODES
    # sum-pool the R x R images by this factor before flattening (must divide R): a 32 x 32
    # world image is 2,048 floats per agent, 8 x 8 is 128, which an MLP baseline handles better
    pool: int = 1

    def __post_init__(self):
        c = "JaxMARLConfig"
        if not isinstance(self.env, EnvConfig):
            raise ValueError(f"{c}.env must be an EnvConfig, got {type(self.env).__name__}")
        check_choice(c, "actions", self.actions, ACTION_MODES)
        r = self.env.image_resolution
        check_int(c, "pool", self.pool, 1, r)
        if r % self.pool:
            divisors = [d for d in range(1, r + 1) if r % d == 0]
            raise ValueError(f"{c}.pool must divide the image resolution {r} (EnvConfig.resolution), "
                             f"got {self.pool}; allowed: {divisors}")

    @property
    def obs_resolution(self) -> int:
        """R' of the pooled R' x R' images in the flat observation."""
        return self.env.image_resolution // self.pool


def sum_pool(images: jnp.ndarray, pool: int) -> jnp.ndarray:
    """[..., R, R, C] -> [..., R/pool, R/pool, C], each pixel the sum of its pool x pool block."""
    if pool == 1:
        return images
    *lead, r, _, c = images.shape
    q = r // pool
    return images.reshape(*lead, q, pool, q, pool, c).sum(axis=(-4, -2))


class JaxMARLClusterEnv(MultiAgentEnv):
    """`ClusterEnv` for one `JaxMARLConfig` behind JaxMARL's interface (see the module docstring).

    `params` defaults to the environment's `default_params()` (its training spawn curriculum);
    pass `ClusterEnv.evaluation_params()` to play from the usual spawn only. The config is
    validated here, before anything compiles.
    """

    def __init__(self, config: JaxMARLConfig, params: EnvParams | None = None):
        if not isinstance(config, JaxMARLConfig):
            raise ValueError(f"JaxMARLClusterEnv needs a JaxMARLConfig, got {type(config).__name__}")
        self.config = config
        self.base = ClusterEnv(config.env)
        super().__init__(num_agents=self.base.n_groups)
        prefix = "unit" if config.env.decomposition == "independent" else "group"
        self.agents = [f"{prefix}_{i}" for i in range(self.num_agents)]
        self.params = self.base.default_params() if params is None else params
        sc = self.base.scenario
        r, c = config.obs_resolution, self.base.n_world_channels
        extra = 1 if config.env.time_in_obs else 0
        self.obs_size = r * r * (self.base.n_local_channels + c) + 3 + extra
        self.state_size = (sc.n_allies + sc.n_enemies) * self.base.n_unit_features + self.num_agents * 3 + extra
        # no pixel of a unit channel exceeds its side's unit count (each unit's weights sum to 1),
        # no pooled terrain pixel exceeds pool^2, and the rest are fractions or flags
        high = float(max(sc.n_allies, sc.n_enemies, config.pool**2, 1))
        obs_space = Box(0.0, high, (self.obs_size,))
        act_space = Discrete(len(COMPASS)) if config.actions == "discrete" else Box(-1.0, 1.0, (2,))
        self.observation_spaces = {a: obs_space for a in self.agents}
        self.action_spaces = {a: act_space for a in self.agents}
        self._compass = jnp.asarray(COMPASS)

    # ------------------------------------------------------------------ JaxMARL API
    def reset(self, key: jax.Array) -> tuple[dict[str, jnp.ndarray], EnvState]:
        """A fresh battle: (obs dict, state); the state is `ClusterEnv`'s `EnvState`."""
        obs, state = self.base.reset(key, self.params)
        return self._obs_dict(obs), state

    def step_env(self, key: jax.Array, state: EnvState, actions: dict):
        """One decision without auto-reset (`MultiAgentEnv.step` adds it): (obs, state, rewards,
        dones, infos). `actions[agent]`: an int in [0, 9) (discrete) or a [2] array (continuous)."""
        obs, new, reward, done, info = self.base.step_env(key, state, self.group_actions(actions), self.params)
        rewards = {a: reward for a in self.agents}
        dones = {a: done | ~obs.mask[i] for i, a in enumerate(self.agents)}
        dones["__all__"] = done
        n = self.num_agents
        infos = {f.name: jnp.broadcast_to(getattr(info, f.name), (n,)) for f in dataclasses.fields(info)}
        return self._obs_dict(obs), new, rewards, dones, infos

    def get_obs(self, state: EnvState) -> dict[str, jnp.ndarray]:
        """The obs dict of a state (what `reset` and `step` return for it)."""
        return self._obs_dict(self.base.observe(state.battle, state.groups, self.params))

    def get_avail_actions(self, state: EnvState) -> dict[str, jnp.ndarray]:
        """{agent: [9] bool}: every move for a group with living members, only stay (0) for an
        empty one (its action changes nothing). Discrete actions only."""
        if self.config.actions != "discrete":
            raise ValueError("JaxMARLClusterEnv.get_avail_actions needs JaxMARLConfig.actions='discrete', "
                             f"got {self.config.actions!r} (a continuous action has no list of choices)")
        alive = state.groups.alive
        stay_only = jnp.arange(len(COMPASS)) == STAY
        return {a: alive[i] | stay_only for i, a in enumerate(self.agents)}

    @property
    def agent_classes(self) -> dict[str, list[str]]:
        return {self.agents[0].split("_")[0]: list(self.agents)}

    # ------------------------------------------------------------------ conversions
    def group_actions(self, actions: dict) -> jnp.ndarray:
        """[G, 2] group actions in [-1, 1]^2 from the agents' actions."""
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions has no entry for agents {missing[:3]}{'...' if len(missing) > 3 else ''}; "
                             f"expected one for each of {self.agents[0]} .. {self.agents[-1]}")
        if self.config.actions == "discrete":
            idx = jnp.stack([jnp.asarray(actions[a]).reshape(()) for a in self.agents]).astype(jnp.int32)
            return self._compass[jnp.clip(idx, 0, len(COMPASS) - 1)]
        return jnp.stack([jnp.asarray(actions[a], jnp.float32).reshape(2) for a in self.agents])

    def flat_obs(self, obs: Observation) -> jnp.ndarray:
        """[G, obs_size] the agents' flat observations (the order is in the module docstring)."""
        p, g = self.config.pool, self.num_agents
        local = sum_pool(obs.local, p).reshape(g, -1)
        world = sum_pool(obs.world, p).reshape(1, -1)
        world = jnp.broadcast_to(world, (g, world.shape[1]))
        parts = [local, world, obs.centers, obs.mask.astype(jnp.float32)[:, None]]
        if obs.time_left is not None:
            parts.append(jnp.broadcast_to(obs.time_left, (g, 1)))
        return jnp.concatenate(parts, axis=1).astype(jnp.float32)

    def world_state_of(self, obs: Observation) -> jnp.ndarray:
        """[state_size] the centralised state of an observation (module docstring)."""
        parts = [obs.units.reshape(-1), obs.centers.reshape(-1), obs.mask.astype(jnp.float32)]
        if obs.time_left is not None:
            parts.append(jnp.reshape(obs.time_left, (1,)))
        return jnp.concatenate(parts).astype(jnp.float32)

    def world_state(self, state: EnvState) -> jnp.ndarray:
        """[state_size] the centralised state of a battle, for a MAPPO critic."""
        return self.world_state_of(self.base.observe(state.battle, state.groups, self.params))

    def _obs_dict(self, obs: Observation) -> dict[str, jnp.ndarray]:
        flat = self.flat_obs(obs)
        d = {a: flat[i] for i, a in enumerate(self.agents)}
        d["world_state"] = self.world_state_of(obs)
        return d

