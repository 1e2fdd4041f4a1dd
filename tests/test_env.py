"""The decision-level environment: reset / step, auto-reset, rewards, and brax's wrappers."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marl_cluster.config import EnvConfig, SimConfig
from marl_cluster.control import decompose
from marl_cluster.env import ClusterEnv
from marl_cluster.sim import maps
from marl_cluster.sim.types import TIMEOUT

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


def test_reset_observes_the_whole_army_at_full_health(env, episode):
    """Reset: every group is alive and seen, and the images hold each side's health mass: 45 allies
    and 48 enemies at full health sum to 45 and 48 in the world channels, and each group's local
    image to its member count."""
    e, _ = env
    (obs, state), *_ = episode
    g, r = e.n_groups, CFG.resolution
    assert obs.local.shape == (4, g, r, r, 1) and obs.world.shape == (4, r, r, 2)
    assert np.asarray(obs.mask).all()
    world = np.asarray(obs.world).sum(axis=(1, 2))
    np.testing.assert_allclose(world, np.broadcast_to([45.0, 48.0], world.shape), rtol=1e-5)
    labels = np.asarray(state.groups.labels)
    members = np.stack([(labels == j).sum(1) for j in range(g)], 1)
    assert (members > 0).all()
    np.testing.assert_allclose(np.asarray(obs.local).sum(axis=(2, 3, 4)), members, rtol=1e-5)
    assert (np.asarray(state.battle.tick) == 0).all() and (np.asarray(state.episode_length) == 0).all()


def test_every_episode_ends_by_the_time_limit_and_auto_resets(episode):
    _, rewards, dones, infos, (_, state) = episode
    assert dones.any(axis=0).all()
    t_end = dones.argmax(axis=0)
    for b, t in enumerate(t_end):
        info = infos[t]
        assert info.win[b] or info.loss[b] or info.timeout[b]
        assert info.episode_length[b] == t + 1
        np.testing.assert_allclose(info.episode_return[b], rewards[: t + 1, b].sum(), rtol=1e-4, atol=1e-4)
    # counters restarted at each done: each battle's count is the decisions since its last one
    last_done = dones.shape[0] - 1 - dones[::-1].argmax(axis=0)
    np.testing.assert_array_equal(np.asarray(state.episode_length), dones.shape[0] - 1 - last_done)


def test_reward_is_normalised_damage_plus_bonus(env, episode):
    e, params = env
    _, rewards, dones, infos, _ = episode
    scale = float(params.enemy_health)
    for t, info in enumerate(infos):
        expect = (info.damage_dealt - info.damage_taken) / scale
        expect = expect + CFG.win_bonus * info.win - CFG.loss_penalty * info.loss - CFG.timeout_penalty * info.timeout
        np.testing.assert_allclose(rewards[t], expect, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("gamma", [None, 0.97])
def test_approach_shaping_is_potential_based(env, episode, gamma):
    """Same battles, same actions, shaping on: per decision the rewards differ by
    c * (g phi(s') - phi(s)) with phi = 0 at the end, so over a whole episode, discounted by g, by
    -c * phi(start). g = 1 is the default (EnvConfig.shaping_gamma None)."""
    e0, params = env
    (_, first_state), rewards, dones, _, _ = episode
    c = 2.0
    e = ClusterEnv(dataclasses.replace(CFG, approach_shaping=c, shaping_gamma=gamma))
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
        disc = (1.0 if gamma is None else gamma) ** np.arange(t_end + 1)
        extra = (disc * (shaped[: t_end + 1, b] - rewards[: t_end + 1, b])).sum()
        np.testing.assert_allclose(extra, -c * phi0[b], rtol=1e-4, atol=1e-4)


def test_final_terminal_potential_keeps_what_a_time_out_did_not_close(env, episode):
    """EnvConfig.terminal_potential: the same battles and actions (played without auto-reset) give
    the same rewards under "zero" and "final" at every decision but the last, where "final" adds
    c * phi(s_end), the end state's own potential. Here the episodes time out apart from the enemy,
    so phi(s_end) < 0: "zero" paid them back that distance, "final" does not."""
    (_, first_state), *_ = episode
    e0, params = env
    c = 2.0
    envs = [ClusterEnv(dataclasses.replace(CFG, approach_shaping=c, terminal_potential=t)) for t in ("zero", "final")]
    actions = jnp.tile(jnp.array([[1.0, 0.0]]), (4, e0.n_groups, 1))
    runs = []
    for e in envs:
        step = jax.jit(jax.vmap(e.step_env, in_axes=(0, 0, 0, None)))
        state, rewards, dones = first_state, [], []
        for t in range(e.n_decisions):
            _, state, r, d, _ = step(jax.random.split(jax.random.PRNGKey(t + 1), 4), state, actions, params)
            rewards.append(np.asarray(r))
            dones.append(np.asarray(d))
        runs.append((np.stack(rewards), np.stack(dones), state))
    (r0, d0, end0), (r1, d1, end1) = runs
    np.testing.assert_array_equal(d0, d1)
    phi_end = np.asarray(jax.vmap(envs[1].potential)(end1.battle))
    assert np.all(np.asarray(end1.battle.outcome) == TIMEOUT) and np.all(phi_end < 0)
    for b in range(4):
        t_end = int(np.argmax(d0[:, b]))
        np.testing.assert_allclose(r1[:t_end, b], r0[:t_end, b], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(r1[t_end, b] - r0[t_end, b], c * phi_end[b], rtol=1e-4, atol=1e-6)


def test_discounted_shaping_sums_to_minus_the_first_potential_by_hand():
    """Three decisions s0 -> s1 -> s2 -> s3 (the end) with potentials -0.5, -0.3, -0.2 (and phi(s3),
    whatever the state shows, taken as 0): the terms are g(-0.3) + 0.5, g(-0.2) + 0.3, 0 + 0.2, and
    discounted by g they sum to 0.5 = -phi(s0). Undiscounted terms (today's) sum to 0.5 only
    without the discount."""
    from marl_cluster.env import shaping_term

    phi = jnp.array([-0.5, -0.3, -0.2, -0.7])  # the last is the end state's, which counts as 0
    done = jnp.array([False, False, True])
    g = 0.9
    terms = np.asarray(shaping_term(phi[:3], phi[1:], done, g))
    np.testing.assert_allclose(terms, [g * -0.3 + 0.5, g * -0.2 + 0.3, 0.2], rtol=1e-6)
    np.testing.assert_allclose((g ** np.arange(3) * terms).sum(), 0.5, rtol=1e-6)
    plain = np.asarray(shaping_term(phi[:3], phi[1:], done, None))
    np.testing.assert_allclose(plain, [0.2, 0.1, 0.2], rtol=1e-6)
    np.testing.assert_allclose(plain.sum(), 0.5, rtol=1e-6)
    assert abs((g ** np.arange(3) * plain).sum() - 0.5) > 1e-3  # not invariant under the discount


def test_time_left_is_observed_only_when_asked():
    """EnvConfig.time_in_obs: the observation carries 1 - tick / time_limit (1 at reset, one
    decision's share less each step, a fresh 1 after the auto-reset), and brax sees it; off, the
    field is None and brax's observation is today's."""
    from marl_cluster.env import make_brax_env, obs_dict

    cfg = EnvConfig(sim=SimConfig(map="skirmish", n_battles=2), k=2, resolution=8, time_in_obs=True)
    e = ClusterEnv(cfg)
    p = e.default_params()
    limit = e.scenario.params.time_limit
    hold = jnp.zeros(e.action_shape)
    obs, s = e.reset(jax.random.PRNGKey(0), p)
    assert obs.time_left.shape == () and float(obs.time_left) == 1.0
    step = jax.jit(e.step)
    for t in range(1, 4):
        obs, s, _, done, _ = step(jax.random.PRNGKey(t), s, hold, p)
        assert not bool(done)
        np.testing.assert_allclose(float(obs.time_left), 1.0 - t * cfg.sim.frame_skip / limit, rtol=1e-6)
    # the auto-reset starts the clock again
    late = s.replace(battle=s.battle.replace(tick=jnp.int32(limit - 1)))
    obs, s, _, done, info = step(jax.random.PRNGKey(9), late, hold, p)
    assert bool(done) and float(obs.time_left) == 1.0
    assert "time_left" in obs_dict(obs) and make_brax_env(cfg).observation_size["time_left"] == ()
    off = ClusterEnv(dataclasses.replace(cfg, time_in_obs=False))
    obs_off, _ = off.reset(jax.random.PRNGKey(0), off.default_params())
    assert obs_off.time_left is None and "time_left" not in obs_dict(obs_off)
    assert "time_left" not in make_brax_env(off.config).observation_size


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


@pytest.mark.parametrize("decomposition", ["independent", "grid", "army_grid"])
def test_other_decompositions_step(decomposition):
    """independent: one group per ally, so every local image holds exactly one full-health unit;
    grid: the groups are the map's sectors, and each image holds the allies in its sector;
    army_grid: the sectors of the army's box, each holding allies at the spawn."""
    cfg = EnvConfig(sim=SimConfig(map="flat"), decomposition=decomposition, k=6, resolution=8, approach_shaping=0.0)
    e = ClusterEnv(cfg)
    p = e.default_params()
    obs, s = e.reset(jax.random.PRNGKey(0), p)
    local = np.asarray(obs.local).sum(axis=(1, 2, 3))
    labels = np.asarray(s.groups.labels)
    if decomposition == "independent":
        assert local.shape == (45,)
        np.testing.assert_allclose(local, 1.0, rtol=1e-5)
        assert labels.tolist() == list(range(45))
    elif decomposition == "army_grid":
        want = decompose.army_grid(s.battle.pos[:45], s.battle.alive[:45], 6)
        np.testing.assert_array_equal(labels, np.asarray(want.labels))
        assert np.all(local > 0)  # every sector of the box holds allies
        np.testing.assert_allclose(local, np.bincount(labels, minlength=6), rtol=1e-5)
    else:
        pos = np.asarray(s.battle.pos[:45])
        gx, gy = decompose.grid_shape(6, (64.0, 64.0))
        col = np.minimum((pos[:, 0] // (64 / gx)).astype(int), gx - 1)
        sector = col + gx * np.minimum((pos[:, 1] // (64 / gy)).astype(int), gy - 1)
        np.testing.assert_array_equal(labels, sector)
        np.testing.assert_allclose(local, np.bincount(sector, minlength=6), rtol=1e-5)
    obs, s, r, d, info = jax.jit(e.step)(jax.random.PRNGKey(1), s, jnp.zeros(e.action_shape), p)
    assert np.isfinite(float(r)) and not bool(d)
    assert int(s.battle.tick) == cfg.sim.frame_skip


def test_brax_training_wrappers_drive_the_env():
    """brax's vmap + episode + auto-reset wrappers (`training.wrap`, a 35-step cap) around the
    adapter, against `ClusterEnv` stepped by hand with the adapter's keys: battle 0 walks east and
    wins, battle 1 walks away west and is capped at 35 steps, battle 2 starts 5 decisions before its time
    limit and times out, then fights. Every step the rewards, dones, win/loss/time-out metrics and battle
    states are the env's own (with brax's cap added, marked as `truncation`); after every done
    the battle is back at its first reset state; and brax's per-episode sum of rewards and length
    (`episode_metrics`) are the env's return and length. The counts of env-ended and capped
    episodes are checked against the env's, and each kind must occur."""
    from brax.envs.wrappers import training

    from marl_cluster.env import make_brax_env

    cfg = EnvConfig(sim=SimConfig(map="skirmish"), k=2, resolution=8, approach_shaping=0.0)
    base = make_brax_env(cfg)
    cap, n, n_steps = 35, 3, 75
    env = training.wrap(base, episode_length=cap)
    assert base.action_size == 4 and base.observation_size["world"] == (8, 8, 2)
    ref_env, params = ClusterEnv(cfg), base.params
    limit, fs = ref_env.scenario.params.time_limit, cfg.sim.frame_skip
    assert limit // fs > cap  # an army that keeps away is capped before it times out

    rngs = jax.random.split(jax.random.PRNGKey(0), n)
    state = jax.jit(env.reset)(rngs)
    # battle 2 (and what brax holds as its current battle) starts near the time limit
    late = state.pipeline_state.battle.tick.at[2].set(limit - 5 * fs)
    state = state.replace(pipeline_state=state.pipeline_state.replace(
        battle=state.pipeline_state.battle.replace(tick=late)))
    step = jax.jit(env.step)

    # the reference: the adapter's key handling (rng, key = split(rng) on reset and on every step)
    split = jax.vmap(jax.random.split)
    keys = split(rngs)
    ref_rng = keys[:, 0]
    _, first = jax.vmap(ref_env.reset, in_axes=(0, None))(keys[:, 1], params)
    ref = first.replace(battle=first.battle.replace(tick=late))
    ref_step = jax.jit(jax.vmap(ref_env.step_env, in_axes=(0, 0, 0, None)))

    actions = np.zeros((n, ref_env.n_groups, 2), np.float32)
    actions[0, :, 0] = 1.0  # east, at the holding enemies
    actions[1, :, 0] = -1.0  # west, out of their reach
    since = np.zeros(n, int)
    env_ended = np.zeros(n, int)
    capped = np.zeros(n, int)
    timeouts = np.zeros(n, int)
    for t in range(n_steps):
        state = step(state, jnp.asarray(actions.reshape(n, -1)))
        keys = split(ref_rng)
        ref_rng = keys[:, 0]
        _, ref, r, d, info = ref_step(keys[:, 1], ref, jnp.asarray(actions), params)
        d = np.asarray(d)
        since += 1
        cut = (since == cap) & ~d
        done = d | cut
        np.testing.assert_array_equal(np.asarray(state.done) > 0, done, err_msg=f"step {t}")
        np.testing.assert_array_equal(np.asarray(state.info["truncation"]) > 0, cut, err_msg=f"step {t}")
        np.testing.assert_allclose(np.asarray(state.reward), np.asarray(r), rtol=1e-5, atol=1e-6)
        for m in ("win", "loss", "timeout"):
            np.testing.assert_array_equal(np.asarray(state.metrics[m]) > 0, np.asarray(getattr(info, m)))
        ep = state.info["episode_metrics"]
        np.testing.assert_allclose(np.asarray(ep["sum_reward"])[done], np.asarray(info.episode_return)[done],
                                   rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(ep["length"])[done], np.asarray(info.episode_length)[done])
        # the env's own auto-reset, done by hand: back to the first state where brax says done
        ref = jax.tree_util.tree_map(lambda a, b, m=done: jnp.where(m.reshape((n,) + (1,) * (a.ndim - 1)), a, b),
                                     first, ref)
        for a, b in zip(jax.tree_util.tree_leaves(state.pipeline_state), jax.tree_util.tree_leaves(ref)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5, err_msg=f"step {t}")
        for leaf in jax.tree_util.tree_leaves(state.obs):
            assert np.isfinite(np.asarray(leaf)).all()
        env_ended += d
        capped += cut
        timeouts += np.asarray(info.timeout)
        since[done] = 0
    assert env_ended[0] >= 2 and capped[0] == 0  # battle 0 wins again and again, inside the cap
    assert env_ended[1] == 0 and capped[1] == n_steps // cap  # battle 1 is only ever capped
    assert timeouts[2] == 1 and timeouts[:2].sum() == 0  # battle 2 timed out once, then fought from its first state
    assert state.obs["local"].shape == (n, 2, 8, 8, 1)


def test_terrain_channel_adds_the_ridge_and_changes_nothing_else(env):
    """terrain_channel: a third world channel with hill's ridge as the fraction of each pixel it
    covers (two 4 x 14.6 walls on 4 x 3-cell pixels: 116.8 / 12 = 9.73 in all, in pixel columns 7
    and 8 only, the x = 28-36 band), constant over the episode; the other channels, the local images,
    the state and the reward are those of the same env without it."""
    import dataclasses

    e0, p0 = env
    e1 = ClusterEnv(dataclasses.replace(CFG, terrain_channel=True))
    p1 = e1.default_params()
    assert (e0.n_world_channels, e1.n_world_channels) == (2, 3)
    key = jax.random.PRNGKey(11)
    actions = jnp.tile(jnp.array([[1.0, 0.3]]), (e0.n_groups, 1))

    def two_steps(e, p):
        obs, s = e.reset(key, p)
        out = [obs]
        for t in range(2):
            obs, s, r, d, _ = e.step(jax.random.PRNGKey(t), s, actions, p)
            out.append((obs, s, r, d))
        return out

    plain = jax.jit(lambda: two_steps(e0, p0))()
    with_t = jax.jit(lambda: two_steps(e1, p1))()
    ridge = np.asarray(with_t[0].world[..., 2])
    assert ridge.shape == (16, 16)
    assert ridge.sum() == pytest.approx(2 * 4 * 14.6 / 12, rel=0.03)
    cols = np.flatnonzero(ridge.sum(0) > 0)
    assert cols.tolist() == [7, 8]
    assert ridge.max() <= 1.0 and ridge.min() >= 0.0
    for a, b in zip(jax.tree_util.tree_leaves(plain[0]), jax.tree_util.tree_leaves(with_t[0])):
        if a.shape != b.shape:  # the world images: two channels shared, one added
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[..., :2])
        else:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for (o0, s0, r0, d0), (o1, s1, r1, d1) in zip(plain[1:], with_t[1:]):
        np.testing.assert_array_equal(np.asarray(o1.world[..., 2]), ridge)
        np.testing.assert_array_equal(np.asarray(o0.world), np.asarray(o1.world[..., :2]))
        np.testing.assert_array_equal(np.asarray(o0.local), np.asarray(o1.local))
        for a, b in zip(jax.tree_util.tree_leaves(s0), jax.tree_util.tree_leaves(s1)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert float(r0) == float(r1) and bool(d0) == bool(d1)


@pytest.mark.slow  # ~50-85 s: eager mode compiles every primitive it meets once
def test_step_under_jit_equals_eager():
    """ClusterEnv.step jitted and with jax.disable_jit() on skirmish: the same obs, state, reward,
    done and info, both mid-battle and on the decision that times out and auto-resets."""
    cfg = EnvConfig(sim=SimConfig(map="skirmish", n_battles=1), k=2, resolution=8)
    e = ClusterEnv(cfg)
    p = e.default_params()
    step = jax.jit(e.step)
    _, s = jax.jit(e.reset)(jax.random.PRNGKey(2), p)
    at_enemy = jnp.array([[1.0, 0.0], [1.0, 0.2]])
    for t in range(6):  # into contact
        _, s, *_ = step(jax.random.PRNGKey(100 + t), s, at_enemy, p)
    assert float(jnp.sum(s.battle.health + s.battle.shield)) < 9 * 160.0  # fighting has started
    last = s.replace(battle=s.battle.replace(tick=jnp.int32(p.scenario.params.time_limit - 3)))
    for name, state in (("mid-battle", s), ("time-out", last)):
        key = jax.random.PRNGKey(7)
        jitted = step(key, state, at_enemy, p)
        with jax.disable_jit():
            eager = e.step(key, state, at_enemy, p)
        assert bool(jitted[3]) == (name == "time-out")
        la, lb = jax.tree_util.tree_leaves(jitted), jax.tree_util.tree_leaves(eager)
        assert len(la) == len(lb)
        for a, b in zip(la, lb):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5, err_msg=name)


def test_a_hand_written_group_policy_wins_hill_through_the_env():
    """The env's group interface can express hill's winning strategy: three K-means groups, two
    sent round the ridge's ends, members attack-moving, win (control.group_scripted)."""
    from marl_cluster.evaluation import evaluate_groups

    out = evaluate_groups("hill", 16, k=3, stance="attack_move", seed=1)
    assert out["win_rate"] >= 0.8, out
    with pytest.raises(ValueError, match="no group-level policy"):
        evaluate_groups("skirmish", 4, k=3, stance="move")


def test_cold_start_with_several_seedings():
    e = ClusterEnv(EnvConfig(sim=SimConfig(map="hill", n_battles=2), k=4, resolution=16, kmeans_inits=3))
    _, s = jax.jit(e.reset)(jax.random.PRNGKey(0), e.default_params())
    labels = np.asarray(s.groups.labels)
    assert labels.min() == 0 and labels.max() == 3 and bool(np.asarray(s.groups.alive).all())
