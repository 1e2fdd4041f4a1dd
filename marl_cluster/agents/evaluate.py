"""Play whole episodes with a trained policy (no learning) and count the outcomes."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from marl_cluster.sim.types import LOSS, TIMEOUT, WIN


def _play(trainer, n_episodes: int, deterministic: bool, record: bool):
    """`(variables, key) -> (final EnvState, summed rewards [B], (pos, hp) per decision or None)`:
    `n_episodes` battles from the usual spawn played to their end under the trainer's policy."""
    env = trainer.env
    params = env.evaluation_params()
    n_dec = -(-params.scenario.params.time_limit // env.config.sim.frame_skip)

    def run(variables, key):
        k_reset, key = jax.random.split(key)
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, n_episodes), params)

        def step(carry, _):
            obs, state, ret, key = carry
            key, k_act, k_env = jax.random.split(key, 3)
            actions = trainer.policy(variables, obs, k_act, deterministic)
            running = state.battle.outcome == 0
            obs, state, reward, _, _ = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))(
                jax.random.split(k_env, n_episodes), state, actions, params
            )
            b = state.battle
            return (obs, state, ret + jnp.where(running, reward, 0.0), key), (
                (b.pos, b.health + b.shield) if record else None)

        (_, final, ret, _), seen = jax.lax.scan(step, (obs, state, jnp.zeros(n_episodes), key), None, length=n_dec)
        if record:
            b0 = state.battle
            seen = (jnp.concatenate([b0.pos[None], seen[0]]), jnp.concatenate([(b0.health + b0.shield)[None], seen[1]]))
        return final, ret, seen

    return run


def make_evaluate(trainer, n_episodes: int, deterministic: bool = True):
    """A jitted `(variables, key) -> dict of [n_episodes] arrays` (outcome, return, allies alive)
    that plays `n_episodes` battles side by side to their end under the trainer's policy."""
    play = _play(trainer, n_episodes, deterministic, record=False)

    def run(variables, key):
        state, ret, _ = play(variables, key)
        out = state.battle.outcome
        return {
            "win": out == WIN,
            "loss": out == LOSS,
            "timeout": out == TIMEOUT,
            "return": ret,
            "allies_alive": state.battle.alive[:, : trainer.env.scenario.n_allies].sum(1),
        }

    return jax.jit(run)


def make_trajectories(trainer, n_episodes: int, deterministic: bool = False):
    """A jitted `(variables, key) -> sim.rollout.Trajectory` of `n_episodes` battles played to their
    end under the trainer's policy (sampled by default: the behaviour the agent was trained with),
    from the map's usual spawn."""
    from marl_cluster.sim.rollout import Trajectory

    play = _play(trainer, n_episodes, deterministic, record=True)

    def run(variables, key):
        state, _, (pos, hp) = play(variables, key)
        return Trajectory(pos=pos, hp=hp, outcome=state.battle.outcome)

    return jax.jit(run)


def record_policy_episode(trainer, variables, key):
    """One battle tick by tick under the policy (deterministic), for the viewer: states [T+1]
    and tick infos [T], T = the map's time limit."""
    from marl_cluster.control import execute
    from marl_cluster.sim import physics, rollout

    env = trainer.env
    params = env.evaluation_params()
    sc = params.scenario
    na = env.scenario.n_allies
    fs = env.config.sim.frame_skip
    n_dec = -(-sc.params.time_limit // fs)

    def decision(carry, k):
        state = carry
        obs = env.observe(state.battle, state.groups, params)
        obs_b = jax.tree_util.tree_map(lambda a: a[None], obs)
        actions = trainer.policy(variables, obs_b, k, True)[0]
        orders = execute.execute(state.groups, actions, state.battle.pos[:na], env.config.action_scale,
                                 sc.params.size, env._stance)
        battle = rollout.set_ally_orders(state.battle, orders, na)

        def tick(b, _):
            b, info = physics.tick(b, sc.params)
            return b, (b, info)

        battle, (bs, infos) = jax.lax.scan(tick, battle, None, length=fs)
        groups = env.cluster(k, battle, state.groups)
        return state.replace(battle=battle, groups=groups), (bs, infos)

    _, state0 = env.reset(key, params)
    _, (bs, infos) = jax.lax.scan(decision, state0, jax.random.split(key, n_dec))
    flat = lambda a: a.reshape((-1,) + a.shape[2:])
    bs, infos = jax.tree_util.tree_map(flat, bs), jax.tree_util.tree_map(flat, infos)
    states = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), state0.battle, bs)
    return states, infos
