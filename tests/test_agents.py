"""GAE and PPO pieces against hand-computed values; network shapes and masking; a trainer smoke run."""

from __future__ import annotations

import dataclasses

import flax.linen
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marl_cluster.agents import networks, ppo
from marl_cluster.control.observe import Observation


def test_gae_hand_computed():
    # T=3, one battle; the episode ends at t=1, so t=0..1 do not bootstrap past it
    r = jnp.array([[1.0], [2.0], [3.0]])
    v = jnp.array([[0.5], [1.0], [1.5]])
    d = jnp.array([[False], [True], [False]])
    last = jnp.array([2.0])
    g, lam = 0.9, 0.8
    adv, target = ppo.compute_gae(r, v, d, last, g, lam)
    d2 = 3.0 + g * 2.0 - 1.5  # t=2 bootstraps from last_value
    d1 = 2.0 - 1.0  # terminal
    d0 = 1.0 + g * 1.0 - 0.5
    a2, a1 = d2, d1
    a0 = d0 + g * lam * a1
    np.testing.assert_allclose(adv[:, 0], [a0, a1, a2], rtol=1e-6)
    np.testing.assert_allclose(target[:, 0], np.array([a0, a1, a2]) + np.array([0.5, 1.0, 1.5]), rtol=1e-6)


def test_policy_loss_clips_and_masks():
    old = jnp.zeros((2, 2))
    new = jnp.log(jnp.array([[1.5, 1.0], [0.5, 2.0]]))
    adv = jnp.array([1.0, -1.0])
    mask = jnp.array([[True, True], [True, False]])
    loss, frac = ppo.policy_loss(new, old, adv, mask, 0.2)
    # sample 0: min(1.5, 1.2)*1 = 1.2 and 1.0; sample 1 group 0: min(-0.5, -0.8) = -0.8; group 1 masked
    np.testing.assert_allclose(loss, -(1.2 + 1.0 - 0.8) / 3, rtol=1e-6)
    np.testing.assert_allclose(frac, 2 / 3, rtol=1e-6)


def test_value_loss_takes_the_larger_clipped_error():
    v, old, tgt = jnp.array([2.0, 0.0]), jnp.array([1.0, 0.0]), jnp.array([3.0, 0.5])
    # unit 0: unclipped (2-3)^2 = 1, clipped old+0.2 = 1.2 -> (1.2-3)^2 = 3.24; unit 1: 0.25 both
    np.testing.assert_allclose(ppo.value_loss(v, old, tgt, 0.2), 0.5 * (3.24 + 0.25) / 2, rtol=1e-6)


def fake_obs(key, g=4, r=16, u=12, mask=None):
    k1, k2, k3 = jax.random.split(key, 3)
    return Observation(
        local=jax.random.uniform(k1, (g, r, r, 1)),
        world=jax.random.uniform(k2, (r, r, 2)),
        mask=jnp.ones(g, bool) if mask is None else mask,
        centers=jax.random.uniform(k3, (g, 2)),
        units=jnp.ones((u, 4)),
    )


@pytest.mark.parametrize("preset", ["smoke", "fast"])
def test_network_output_shapes(preset):
    cfg = networks.PRESETS[preset]
    net = networks.ActorCritic(cfg)
    obs = fake_obs(jax.random.PRNGKey(0), r=cfg.resolution)
    variables = net.init(jax.random.PRNGKey(1), obs)
    logits, value = net.apply(variables, obs)
    assert logits.shape == (4, 4) and value.shape == ()
    assert np.all(np.abs(np.asarray(logits)) <= 1.0)


def test_paper_preset_is_table_1_with_batch_norm():
    cfg = networks.PRESETS["paper"]
    assert cfg.resolution == 84 and cfg.norm == "batch"
    assert [c[0] for c in cfg.conv] == [16, 16, 16] and cfg.pre == (600, 300) and cfg.lstm == 300
    assert cfg.post == (300, 150, 150)
    net = networks.ActorCritic(cfg)
    obs = fake_obs(jax.random.PRNGKey(0), g=2, r=84)
    variables = net.init(jax.random.PRNGKey(1), obs)
    assert "batch_stats" in variables
    (logits, value), updates = net.apply(variables, obs, train=True, mutable=["batch_stats"])
    assert logits.shape == (2, 4) and "batch_stats" in updates


def test_a_dead_groups_input_changes_nothing():
    cfg = networks.PRESETS["smoke"]
    net = networks.ActorCritic(cfg)
    mask = jnp.array([True, False, True, True])
    obs = fake_obs(jax.random.PRNGKey(0), mask=mask)
    variables = net.init(jax.random.PRNGKey(1), obs)
    l1, v1 = net.apply(variables, obs)
    noisy = obs.replace(
        local=obs.local.at[1].set(jax.random.uniform(jax.random.PRNGKey(9), obs.local[1].shape) * 5),
        centers=obs.centers.at[1].set(jnp.array([0.9, 0.1])),
    )
    l2, v2 = net.apply(variables, noisy)
    np.testing.assert_allclose(l1, l2, atol=1e-6)
    np.testing.assert_allclose(v1, v2, atol=1e-6)
    assert np.all(np.asarray(l1[1]) == 0.0)


def test_trainer_smoke_run_updates_parameters():
    from marl_cluster.agents.train import make_train
    from marl_cluster.env import default_train_config

    cfg = default_train_config("hill", "smoke", n_battles=8, k=3)
    cfg = dataclasses.replace(cfg, n_steps=4, total_steps=8 * 4 * 2, updates_per_chunk=2, n_minibatches=2)
    tr = make_train(cfg)
    ts0 = jax.jit(tr.init)(jax.random.PRNGKey(0))
    ts1, m = jax.jit(tr.chunk)(ts0)
    assert int(ts1.update) == 2 and bool(m.params_finite.all())
    for x in (m.policy_loss, m.value_loss, m.entropy):
        assert np.isfinite(np.asarray(x)).all()
    moved = jax.tree_util.tree_map(lambda a, b: float(jnp.abs(a - b).max()), ts0.params, ts1.params)
    assert max(jax.tree_util.tree_leaves(moved)) > 0


@pytest.mark.parametrize(
    "kwargs, field",
    [({"preset": "huge"}, "preset"), ({"lr": -1e-3}, "lr"), ({"n_minibatches": 7}, "n_minibatches"),
     ({"total_steps": 10}, "total_steps")],
)
def test_bad_train_config_names_the_field(kwargs, field):
    from marl_cluster.env import default_train_config

    base = default_train_config("hill", "smoke", n_battles=8)
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(base, **kwargs)


def test_smoke_training_learns_the_skirmish():
    """On the trivial skirmish map (6 allies walk to 3 holding enemies) the win rate rises clearly
    above the untrained policy's within a few updates."""
    from marl_cluster.agents.train import make_train
    from marl_cluster.env import default_train_config

    # stance "move": with attack_move the members fight on their own and an untrained policy
    # already wins 93 % here, leaving nothing for PPO to learn
    cfg = default_train_config("skirmish", "smoke", n_battles=64, k=2, stance="move")
    cfg = dataclasses.replace(cfg, n_steps=16, total_steps=64 * 16 * 20, updates_per_chunk=5, n_minibatches=4,
                              lr=1e-3)
    tr = make_train(cfg)
    ts = jax.jit(tr.init)(jax.random.PRNGKey(0))
    chunk = jax.jit(tr.chunk)
    rates = []
    for _ in range(4):
        ts, m = chunk(ts)
        rates.append(float(m.wins.sum()) / max(float(m.episodes.sum()), 1.0))
    assert rates[-1] >= 0.6 and rates[-1] >= rates[0] + 0.3, rates


def test_patch_conv_equals_a_valid_strided_conv():
    x = jax.random.normal(jax.random.PRNGKey(0), (3, 16, 16, 3))
    patch = networks.PatchConv(5, 4)
    variables = patch.init(jax.random.PRNGKey(1), x)
    conv = flax.linen.Conv(5, (4, 4), strides=(4, 4), padding="VALID")
    want = conv.apply(variables, x)  # nn.Conv's kernel is [p, p, C, F] as well
    np.testing.assert_allclose(patch.apply(variables, x), want, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="does not divide"):
        patch.init(jax.random.PRNGKey(1), x[:, :15, :15])


def test_policy_trajectories_match_the_evaluation():
    """evaluation.make_trajectories plays the same battles as make_evaluate (same key)."""
    from marl_cluster.agents.train import make_train
    from marl_cluster.env import default_train_config
    from marl_cluster.evaluation import make_evaluate, make_trajectories

    cfg = default_train_config("skirmish", "smoke", n_battles=8, k=2)
    tr = make_train(cfg)
    ts = jax.jit(tr.init)(jax.random.PRNGKey(0))
    variables = {"params": ts.params}
    key = jax.random.PRNGKey(3)
    ev = make_evaluate(tr, 16, deterministic=True)(variables, key)
    traj = make_trajectories(tr, 16, deterministic=True)(variables, key)
    np.testing.assert_array_equal(np.asarray(traj.outcome), np.asarray(ev["outcome"]))
    alive_end = (np.asarray(traj.hp[-1])[:, : tr.env.scenario.n_allies] > 0).sum(1)
    np.testing.assert_array_equal(alive_end, np.asarray(ev["allies_alive"]))
