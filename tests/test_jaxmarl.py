"""The JaxMARL adapter (`marl_cluster.compat.jaxmarl`): its config's errors, the flat observation
by hand, and rollouts under JaxMARL's own `LogWrapper`, jitted and vmapped, against `ClusterEnv`'s
for the same keys and actions, through episode ends and auto-resets."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("jaxmarl", reason="needs the optional JaxMARL extra: pip install -e '.[jaxmarl]' (Python >= 3.11)")

from jaxmarl.wrappers.baselines import LogWrapper  # noqa: E402

from marl_cluster.compat.jaxmarl import COMPASS, JaxMARLClusterEnv, JaxMARLConfig, sum_pool  # noqa: E402
from marl_cluster.config import EnvConfig, SimConfig  # noqa: E402
from marl_cluster.env import ClusterEnv  # noqa: E402

# skirmish (6 v 3) at 16 ticks a decision: a held-back army times out after 20 decisions, one that
# walks east wins sooner, so a 26-step rollout ends an episode in every battle
SKIRMISH = EnvConfig(sim=SimConfig(map="skirmish", n_battles=4, frame_skip=16), k=2, resolution=8)
N_BATTLES, N_STEPS = 4, 26


def test_config_errors_name_the_field_and_what_is_allowed():
    allowed = r"\['continuous', 'discrete'\]"
    with pytest.raises(ValueError, match=rf"JaxMARLConfig.actions must be one of {allowed}, got 'box'"):
        JaxMARLConfig(SKIRMISH, actions="box")
    with pytest.raises(ValueError, match=r"JaxMARLConfig.pool must divide the image resolution 8 .*got 3; "
                                         r"allowed: \[1, 2, 4, 8\]"):
        JaxMARLConfig(SKIRMISH, pool=3)
    with pytest.raises(ValueError, match=r"JaxMARLConfig.pool must be an integer in \[1, 8\], got 0"):
        JaxMARLConfig(SKIRMISH, pool=0)
    with pytest.raises(ValueError, match="JaxMARLConfig.env must be an EnvConfig"):
        JaxMARLConfig(SimConfig())
    with pytest.raises(ValueError, match=r"EnvConfig.k must be an integer in \[1, 6\], got 7"):
        JaxMARLClusterEnv(JaxMARLConfig(dataclasses.replace(SKIRMISH, k=7)))
    env = JaxMARLClusterEnv(JaxMARLConfig(SKIRMISH, actions="continuous"))
    with pytest.raises(ValueError, match="get_avail_actions needs JaxMARLConfig.actions='discrete'"):
        env.get_avail_actions(None)  # refused before it looks at a state
    with pytest.raises(ValueError, match=r"actions has no entry for agents \['group_1'\]"):
        env.group_actions({"group_0": jnp.zeros(2)})


def test_agents_spaces_and_the_flat_observation_by_hand():
    """k = 2 at R = 8 pooled by 2: each agent sees its group's 4 x 4 image (summing to its member
    count), the 4 x 4 x 2 world (6 allies, 3 enemies at full health), its centre and 1.0; the world
    state is every unit's (x, y, health, alive), the centres and the alive flags."""
    env = JaxMARLClusterEnv(JaxMARLConfig(SKIRMISH, pool=2))
    assert env.agents == ["group_0", "group_1"] and env.num_agents == 2
    assert env.obs_size == 4 * 4 * 3 + 3 and env.observation_space("group_0").shape == (env.obs_size,)
    assert env.action_space("group_1").n == 9 and env.state_size == 9 * 4 + 2 * 3
    key = jax.random.PRNGKey(5)
    obs, state = jax.jit(env.reset)(key)
    ref, _ = env.base.reset(key, env.base.default_params())
    labels = np.asarray(state.groups.labels)
    for i, a in enumerate(env.agents):
        o = np.asarray(obs[a])
        assert o.shape == (env.obs_size,) and o.dtype == np.float32
        local, world, rest = o[:16].reshape(4, 4), o[16:48].reshape(4, 4, 2), o[48:]
        assert local.sum() == pytest.approx((labels == i).sum(), rel=1e-5)
        np.testing.assert_allclose(world.sum((0, 1)), [6.0, 3.0], rtol=1e-5)
        np.testing.assert_allclose(local, sum_pool(ref.local, 2)[i, ..., 0], rtol=1e-6)
        np.testing.assert_allclose(rest, [*np.asarray(ref.centers[i]), 1.0], rtol=1e-6)
        assert env.observation_space(a).contains(obs[a])
    ws = np.asarray(obs["world_state"])
    assert ws.shape == (env.state_size,)
    np.testing.assert_allclose(ws[:36].reshape(9, 4), ref.units, rtol=1e-6)
    np.testing.assert_allclose(ws[36:], [*np.asarray(ref.centers).ravel(), 1.0, 1.0], rtol=1e-6)
    np.testing.assert_array_equal(env.world_state(state), ws)
    # an empty group may only stay
    empty = state.replace(groups=state.groups.replace(alive=jnp.array([True, False])))
    avail = env.get_avail_actions(empty)
    assert np.asarray(avail["group_0"]).all() and np.asarray(avail["group_1"]).tolist() == [True] + [False] * 8


def test_compass_moves_are_unit_steps_and_stay():
    np.testing.assert_allclose(COMPASS[0], [0.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(COMPASS[1:], axis=1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(COMPASS[[1, 3, 5, 7]], [[0, 1], [1, 0], [0, -1], [-1, 0]], atol=1e-7)
    assert len({tuple(np.round(c, 5)) for c in COMPASS}) == 9


def _policy(env: JaxMARLClusterEnv, t: int):
    """Per-battle actions at step t: battle b's groups move east on steps where t % (b + 2) != 0, else
    stay, so the battles end (by win or time-out) at different steps. Returns (agent dict [B], [B, G, 2])."""
    b = np.arange(N_BATTLES)
    east = (t % (b + 2)) != 0
    if env.config.actions == "discrete":
        idx = np.where(east, 3, 0)
        acts = {a: jnp.asarray(idx + (i % 2) * east, jnp.int32) for i, a in enumerate(env.agents)}  # E or SE
        group = np.stack([COMPASS[idx + (i % 2) * east] for i in range(env.num_agents)], 1)
    else:
        group = np.zeros((N_BATTLES, env.num_agents, 2), np.float32)
        group[:, :, 0] = np.where(east, 1.0, -0.3)[:, None]
        group[:, :, 1] = np.sin(np.arange(env.num_agents) + t)[None, :] * 0.5
        acts = {a: jnp.asarray(group[:, i]) for i, a in enumerate(env.agents)}
    return acts, jnp.asarray(group)


def _close(x, y, msg):
    """Equal for ints and bools; for floats equal up to what two separately compiled XLA programs
    may round differently (fused sums in another order)."""
    x, y = np.asarray(x), np.asarray(y)
    if np.issubdtype(y.dtype, np.floating):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6, err_msg=msg)
    else:
        np.testing.assert_array_equal(x, y, err_msg=msg)


def _rollout_against_cluster_env(config: JaxMARLConfig):
    env = JaxMARLClusterEnv(config)
    wrapped = LogWrapper(env)
    base, params = ClusterEnv(config.env), env.params
    keys = jax.random.split(jax.random.PRNGKey(1), N_BATTLES)
    obs, lstate = jax.jit(jax.vmap(wrapped.reset))(keys)
    ref_obs, ref_state = jax.vmap(base.reset, in_axes=(0, None))(keys, params)
    step = jax.jit(jax.vmap(wrapped.step))
    ref_step = jax.jit(jax.vmap(base.step, in_axes=(0, 0, 0, None)))
    flat = jax.jit(jax.vmap(env.flat_obs))
    ret = np.zeros(N_BATTLES)
    episodes = np.zeros(N_BATTLES, int)
    for t in range(N_STEPS):
        assert set(obs) == set(env.agents) | {"world_state"}
        ref_flat = np.asarray(flat(ref_obs))
        for i, a in enumerate(env.agents):
            _close(obs[a], ref_flat[:, i], f"obs {a} step {t}")
        for x, y in zip(jax.tree.leaves(lstate.env_state), jax.tree.leaves(ref_state)):
            _close(x, y, f"state step {t}")
        acts, group = _policy(env, t)
        skeys = jax.random.split(jax.random.PRNGKey(100 + t), N_BATTLES)
        obs, lstate, rew, done, info = step(skeys, lstate, acts)
        ref_obs, ref_state, ref_r, ref_d, ref_info = ref_step(skeys, ref_state, group, params)
        r, d = np.asarray(ref_r), np.asarray(ref_d)
        for a in env.agents:
            _close(rew[a], r, f"reward {a} step {t}")
            assert np.asarray(done[a])[d].all()  # every agent is done when the episode is
        np.testing.assert_array_equal(np.asarray(done["__all__"]), d, err_msg=f"done step {t}")
        for f in dataclasses.fields(ref_info):
            want = np.asarray(getattr(ref_info, f.name))
            _close(info[f.name], np.repeat(want[:, None], env.num_agents, 1), f"info {f.name} step {t}")
        # LogWrapper's episode bookkeeping agrees with the env's own
        ret += r
        np.testing.assert_array_equal(np.asarray(info["returned_episode"]), np.repeat(d[:, None], env.num_agents, 1))
        got_len = np.asarray(info["returned_episode_lengths"])[:, 0]
        np.testing.assert_array_equal(got_len[d], np.asarray(ref_info.episode_length)[d])
        np.testing.assert_allclose(np.asarray(info["returned_episode_returns"])[d, 0], ret[d], rtol=1e-5)
        ret[d] = 0.0
        episodes += d
        # the auto-reset: a finished battle starts again at tick 0 with a fresh army
        tick = np.asarray(lstate.env_state.battle.tick)
        assert (tick[d] == 0).all() and (tick[~d] > 0).all()
    return env, episodes


@pytest.mark.parametrize(
    "config",
    [
        JaxMARLConfig(SKIRMISH, pool=2),
        JaxMARLConfig(dataclasses.replace(SKIRMISH, decomposition="independent"), actions="continuous"),
    ],
    ids=["kmeans_discrete", "independent_continuous"],
)
def test_log_wrapped_rollout_matches_cluster_env(config):
    """Under `LogWrapper`, jitted and vmapped over 4 keys, 26 decisions: the adapter's observations
    are the flattened `ClusterEnv` observations, its states, rewards, dones and infos are
    `ClusterEnv.step`'s for the same keys and actions, LogWrapper's returned episode returns and
    lengths are the env's, and every battle ends at least one episode and auto-resets."""
    env, episodes = _rollout_against_cluster_env(config)
    assert (episodes >= 1).all(), episodes
    if config.env.decomposition == "independent":
        assert env.agents == [f"unit_{i}" for i in range(6)] and env.action_space("unit_0").shape == (2,)


def test_grid_groups_step_with_discrete_actions():
    """grid decomposition: the adapter's step is `ClusterEnv.step_env` with the compass moves."""
    cfg = JaxMARLConfig(dataclasses.replace(SKIRMISH, decomposition="grid", k=2), pool=4)
    env = JaxMARLClusterEnv(cfg)
    obs, s = env.reset(jax.random.PRNGKey(2))
    acts = {"group_0": jnp.int32(3), "group_1": jnp.int32(8)}
    _, s1, rew, done, _ = jax.jit(env.step_env)(jax.random.PRNGKey(3), s, acts)
    _, r1, rr, _, _ = env.base.step_env(jax.random.PRNGKey(3), s, jnp.asarray(COMPASS[[3, 8]]), env.params)
    np.testing.assert_array_equal(np.asarray(s1.battle.pos), np.asarray(r1.battle.pos))
    assert float(rew["group_0"]) == pytest.approx(float(rr), rel=1e-5) and not bool(done["__all__"])
    assert obs["group_0"].shape == (2 * 2 * 3 + 3,)


@pytest.mark.slow
def test_vs_smax_benchmark_times_both_simulators_in_one_run():
    """`benchmarks.env_throughput --vs-smax` on a tiny batch: both figures, their ratio, and the
    game-seconds ratio equal to the tick ratio's since both ticks are 1/16 s."""
    from benchmarks.env_throughput import measure_vs_smax

    row = measure_vs_smax(batch=2, devices=1, ticks=16, repeats=1, chunk=128)
    assert row["ours_world_steps_per_s"] > 0 and row["smax_world_steps_per_s"] > 0
    assert row["ratio_world_steps"] == pytest.approx(row["ours_world_steps_per_s"] / row["smax_world_steps_per_s"])
    assert row["ratio_game_s"] == pytest.approx(
        row["ratio_world_steps"] * row["ours_tick_s"] / row["smax_tick_s"])
