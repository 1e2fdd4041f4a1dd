"""The decision-level environment: reset / step, auto-reset, rewards, and brax's wrappers."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marl_cluster.config import EnvConfig, SimConfig
from marl_cluster.env import ClusterEnv
from marl_cluster.sim import maps

CFG = EnvConfig(sim=SimConfig(map="hill", n_battles=4), k=4, resolution=16, approach_shaping=0.0)


@pytest.fixture(scope="module")
def env():
    e = ClusterEnv(CFG)
    return e, e.default_params()


@pytest.fixture(scope="module")
def episode(env):
    """Four battles played with a fixed action until at least one episode ends."""
    e, params = env
    reset = jax.jit(jax.vmap(e.reset, in_axes=(0, None)))
    step = jax.jit(jax.vmap(e.step, in_axes=(0, 0, 0, None)))
    obs, state = reset(jax.random.split(jax.random.PRNGKey(0), 4), params)
    first = (obs, state)
    actions = jnp.tile(jnp.array([[1.0, 0.0]]), (4, e.n_groups, 1))
    rewards, dones, infos = [], [], []
    for t in range(int(np.ceil(params.scenario.params.time_limit / CFG.sim.frame_skip)) + 1):
        obs, state, r, d, info = step(jax.random.split(jax.random.PRNGKey(t + 1), 4), state, actions, params)
        rewards.append(np.asarray(r))
        dones.append(np.asarray(d))
        infos.append(jax.tree_util.tree_map(np.asarray, info))
    return first, np.stack(rewards), np.stack(dones), infos, (obs, state)


def test_reset_shapes(env, episode):
    e, _ = env
    (obs, state), *_ = episode
    g, r = e.n_groups, CFG.resolution
    assert obs.local.shape == (4, g, r, r, 1) and obs.world.shape == (4, r, r, 2)
    assert obs.mask.shape == (4, g) and obs.mask.all()
    assert state.groups.labels.shape == (4, 45)


def test_every_episode_ends_by_the_time_limit_and_auto_resets(episode):
    _, rewards, dones, infos, (_, state) = episode
    assert dones.any(axis=0).all()
    t_end = dones.argmax(axis=0)
    for b, t in enumerate(t_end):
        info = infos[t]
        assert info.win[b] or info.loss[b] or info.timeout[b]
        assert info.episode_length[b] == t + 1
        np.testing.assert_allclose(info.episode_return[b], rewards[: t + 1, b].sum(), rtol=1e-4, atol=1e-4)
    assert np.all(np.asarray(state.episode_length) < dones.shape[0])  # counters restarted


def test_reward_is_normalised_damage_plus_bonus(env, episode):
    e, params = env
    _, rewards, dones, infos, _ = episode
    scale = float(params.enemy_health)
    for t, info in enumerate(infos):
        expect = (info.damage_dealt - info.damage_taken) / scale
        expect = expect + CFG.win_bonus * info.win - CFG.loss_penalty * info.loss - CFG.timeout_penalty * info.timeout
        np.testing.assert_allclose(rewards[t], expect, rtol=1e-5, atol=1e-6)


def test_approach_shaping_is_potential_based(env, episode):
    """Same battles, same actions, shaping on: per decision the rewards differ by
    c * (phi(s') - phi(s)) with phi = 0 at the end, so over a whole episode by -c * phi(start)."""
    import dataclasses

    e0, params = env
    (_, first_state), rewards, dones, _, _ = episode
    c = 2.0
    e = ClusterEnv(dataclasses.replace(CFG, approach_shaping=c))
    step = jax.jit(jax.vmap(e.step, in_axes=(0, 0, 0, None)))
    state = first_state
    actions = jnp.tile(jnp.array([[1.0, 0.0]]), (4, e.n_groups, 1))
    phi0 = np.asarray(jax.vmap(e.potential)(first_state.battle))
    assert np.all(phi0 < 0) and np.all(phi0 >= -1)
    shaped = []
    for t in range(rewards.shape[0]):
        _, state, r, _, _ = step(jax.random.split(jax.random.PRNGKey(t + 1), 4), state, actions, params)
        shaped.append(np.asarray(r))
    shaped = np.stack(shaped)
    for b in range(4):
        t_end = int(np.argmax(dones[:, b]))
        assert dones[t_end, b]
        extra = shaped[: t_end + 1, b].sum() - rewards[: t_end + 1, b].sum()
        np.testing.assert_allclose(extra, -c * phi0[b], rtol=1e-4, atol=1e-4)


def test_group_identity_is_kept_between_decisions(env):
    e, params = env
    obs, state = jax.jit(e.reset)(jax.random.PRNGKey(3), params)
    still = jnp.zeros((e.n_groups, 2))
    _, s1, *_ = jax.jit(e.step)(jax.random.PRNGKey(4), state, still, params)
    # with a zero move every group gathers on its own centre: warm-started K-means keeps the troops
    same = np.asarray(s1.groups.labels) == np.asarray(state.groups.labels)
    assert same.mean() >= 0.9
    moved = np.linalg.norm(np.asarray(s1.groups.centers) - np.asarray(state.groups.centers), axis=1)
    assert moved.max() < 2.0


def test_evaluation_params_start_from_the_usual_spawn():
    e = ClusterEnv(EnvConfig(sim=SimConfig(map="hill", n_battles=4), spawn_spread=1.0))
    keys = jax.random.split(jax.random.PRNGKey(0), 64)
    usual = jax.vmap(lambda k: maps.reset(jax.random.split(k)[0], e.scenario))(keys)
    _, train = jax.vmap(e.reset, in_axes=(0, None))(keys, e.default_params())
    _, ev = jax.vmap(e.reset, in_axes=(0, None))(keys, e.evaluation_params())
    np.testing.assert_array_equal(np.asarray(ev.battle.pos), np.asarray(usual.pos))
    assert np.abs(np.asarray(train.battle.pos - usual.pos)).max() > 1.0


@pytest.mark.parametrize("decomposition", ["independent", "grid"])
def test_other_decompositions_step(decomposition):
    cfg = EnvConfig(sim=SimConfig(map="flat"), decomposition=decomposition, k=6, resolution=8)
    e = ClusterEnv(cfg)
    p = e.default_params()
    obs, s = e.reset(jax.random.PRNGKey(0), p)
    assert obs.local.shape[0] == (45 if decomposition == "independent" else 6)
    obs, s, r, d, info = jax.jit(e.step)(jax.random.PRNGKey(1), s, jnp.zeros(e.action_shape), p)
    assert np.isfinite(float(r))


def test_brax_training_wrappers_drive_the_env():
    from brax.envs.wrappers import training

    from marl_cluster.env import make_brax_env

    cfg = EnvConfig(sim=SimConfig(map="defense"), k=3, resolution=8)
    env = training.wrap(make_brax_env(cfg), episode_length=40)
    n = 3
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), n))
    step = jax.jit(env.step)

    def policy(t):
        return jnp.sin(jnp.arange(n * env.action_size, dtype=jnp.float32).reshape(n, -1) + t)

    dones = 0
    for t in range(300):
        state = step(state, policy(t))
        dones += int(np.asarray(state.done).sum())
        for leaf in jax.tree_util.tree_leaves(state.obs):
            assert np.isfinite(np.asarray(leaf)).all()
    assert dones >= n  # every battle ended (win, loss, time-out or the 40-step cap) and reset
    assert state.obs["local"].shape == (n, 3, 8, 8, 1)
    assert set(state.metrics) >= {"win", "loss", "timeout"}


def test_a_hand_written_group_policy_wins_hill_through_the_env():
    """The env's group interface can express hill's winning strategy: three K-means groups, two
    sent round the ridge's ends, members attack-moving, win (control.group_scripted)."""
    from marl_cluster.evaluation import evaluate_groups

    out = evaluate_groups("hill", 16, k=3, stance="attack_move", seed=1)
    assert out["win_rate"] >= 0.8, out
    with pytest.raises(ValueError, match="no group-level policy"):
        evaluate_groups("flat", 4, k=3, stance="move")


def test_cold_start_with_several_seedings():
    e = ClusterEnv(EnvConfig(sim=SimConfig(map="hill", n_battles=2), k=4, resolution=16, kmeans_inits=3))
    _, s = jax.jit(e.reset)(jax.random.PRNGKey(0), e.default_params())
    labels = np.asarray(s.groups.labels)
    assert labels.min() == 0 and labels.max() == 3 and bool(np.asarray(s.groups.alive).all())
