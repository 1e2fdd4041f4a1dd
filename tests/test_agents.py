"""GAE and the PPO losses against hand-computed values and a reference loop; the network's masking
and gradients; the trainer's stages (minibatches, one optimiser step, determinism); and tiny runs
that must learn."""

from __future__ import annotations

import dataclasses
import functools

import flax.linen
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marl_cluster.agents import networks, ppo, train
from marl_cluster.control.observe import Observation
from marl_cluster.env import default_train_config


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


def gae_reference(r, v, d, last, gamma, lam):
    """GAE by its definition, one battle and one step at a time."""
    t_len, n_b = r.shape
    adv = np.zeros_like(r)
    for b in range(n_b):
        running = 0.0
        for t in reversed(range(t_len)):
            next_v = last[b] if t == t_len - 1 else v[t + 1, b]
            live = 0.0 if d[t, b] else 1.0
            delta = r[t, b] + gamma * next_v * live - v[t, b]
            running = delta + gamma * lam * live * running
            adv[t, b] = running
    return adv


def test_gae_matches_the_reference_loop():
    rng = np.random.default_rng(0)
    r = rng.normal(size=(9, 5)).astype(np.float32)
    v = rng.normal(size=(9, 5)).astype(np.float32)
    d = rng.random((9, 5)) < 0.25
    last = rng.normal(size=5).astype(np.float32)
    adv, target = ppo.compute_gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(d), jnp.asarray(last), 0.97, 0.9)
    want = gae_reference(r, v, d, last, 0.97, 0.9)
    np.testing.assert_allclose(adv, want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(target, want + v, rtol=1e-5, atol=1e-5)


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


def fake_obs(key, g=4, r=16, u=12, mask=None, time_left=None):
    k1, k2, k3 = jax.random.split(key, 3)
    return Observation(
        local=jax.random.uniform(k1, (g, r, r, 1)),
        world=jax.random.uniform(k2, (r, r, 2)),
        mask=jnp.ones(g, bool) if mask is None else mask,
        centers=jax.random.uniform(k3, (g, 2)),
        units=jnp.ones((u, 4)),
        time_left=None if time_left is None else jnp.float32(time_left),
    )


@functools.cache
def net_and_variables(preset: str):
    """The preset's network and its parameters for `fake_obs` shapes (initialising compiles the
    orthogonal initialisers' QR, so the tests share one)."""
    cfg = networks.PRESETS[preset]
    net = networks.ActorCritic(cfg)
    obs = fake_obs(jax.random.PRNGKey(0), r=cfg.resolution)
    return net, jax.jit(net.init)(jax.random.PRNGKey(1), obs)


@pytest.mark.parametrize("preset", ["smoke", "fast"])
def test_every_parameter_shapes_the_output(preset):
    """Every weight gets a gradient from the policy's and the critic's outputs, and a group's
    move depends on its own image: no layer is cut off from the output."""
    net, variables = net_and_variables(preset)
    obs = fake_obs(jax.random.PRNGKey(0), r=networks.PRESETS[preset].resolution)
    w = jax.random.normal(jax.random.PRNGKey(2), (4, 4))

    @jax.jit
    def run(params, obs):
        def out(params):
            lg, v = net.apply({"params": params}, obs)
            return (lg * w).sum() + v, (lg, v)

        grads, (logits, value) = jax.grad(out, has_aux=True)(params)
        moved = obs.replace(local=obs.local.at[2].set(jnp.flip(obs.local[2], axis=0)))
        return grads, logits, value, net.apply({"params": params}, moved)[0]

    grads, logits, value, moved_logits = run(variables["params"], obs)
    assert logits.shape == (4, 4) and value.shape == ()
    dead = [jax.tree_util.keystr(p) for p, g in jax.tree_util.tree_leaves_with_path(grads)
            if not np.any(np.asarray(g) != 0)]
    assert not dead, dead
    assert float(jnp.abs(moved_logits[2] - logits[2]).max()) > 1e-4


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
    net, variables = net_and_variables("smoke")
    mask = jnp.array([True, False, True, True])
    obs = fake_obs(jax.random.PRNGKey(0), mask=mask)
    l1, v1 = net.apply(variables, obs)
    noisy = obs.replace(
        local=obs.local.at[1].set(jax.random.uniform(jax.random.PRNGKey(9), obs.local[1].shape) * 5),
        centers=obs.centers.at[1].set(jnp.array([0.9, 0.1])),
    )
    l2, v2 = net.apply(variables, noisy)
    np.testing.assert_allclose(l1, l2, atol=1e-6)
    np.testing.assert_allclose(v1, v2, atol=1e-6)
    assert np.all(np.asarray(l1[1]) == 0.0)


def test_patch_conv_equals_a_valid_strided_conv():
    x = jax.random.normal(jax.random.PRNGKey(0), (3, 16, 16, 3))
    patch = networks.PatchConv(5, 4)
    variables = patch.init(jax.random.PRNGKey(1), x)
    conv = flax.linen.Conv(5, (4, 4), strides=(4, 4), padding="VALID")
    want = conv.apply(variables, x)  # nn.Conv's kernel is [p, p, C, F] as well
    np.testing.assert_allclose(patch.apply(variables, x), want, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="does not divide"):
        patch.init(jax.random.PRNGKey(1), x[:, :15, :15])


def test_patch_conv_with_shared_channels_equals_it_on_the_concatenation():
    """The actor-critic's first layer passes the global image as `shared`: same kernel, same result
    as the convolution of [own image ++ global image] for every group."""
    own = jax.random.normal(jax.random.PRNGKey(0), (3, 16, 16, 1))
    world = jax.random.normal(jax.random.PRNGKey(1), (16, 16, 2))
    joined = jnp.concatenate([own, jnp.broadcast_to(world, (3, 16, 16, 2))], axis=-1)
    patch = networks.PatchConv(5, 4)
    variables = patch.init(jax.random.PRNGKey(2), joined)
    assert patch.init(jax.random.PRNGKey(2), own, shared=world)["params"]["kernel"].shape == (4, 4, 3, 5)
    np.testing.assert_allclose(patch.apply(variables, own, shared=world), patch.apply(variables, joined),
                               rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="do not match"):
        patch.apply(variables, own, shared=world[:8])


# ------------------------------------------------------------------------------- learner options (issue 13)

# the smoke net's dense layers for `fake_obs` (G = 4, U = 12) as the code before the learner options
# made them, so a checkpoint written then still loads: Dense_0 before the Bi-LSTM, Dense_1 after
# it, Dense_2 the head, Dense_3..4 the critic; with the conv and the two LSTMs, 36 leaves
SMOKE_DENSE_BEFORE = {
    "Dense_0": ((130, 32), (32,)), "Dense_1": ((32, 16), (16,)), "Dense_2": ((16, 4), (4,)),
    "Dense_3": ((80, 32), (32,)), "Dense_4": ((32, 1), (1,)),
}


def _shapes(params) -> dict:
    return {jax.tree_util.keystr(p): tuple(a.shape) for p, a in jax.tree_util.tree_leaves_with_path(params)}


def test_time_left_reaches_actor_and_critic_and_off_keeps_the_tree():
    """Without time_left the smoke net's tree is the old one; with it, the same tree with one more
    input row in the pre-LSTM dense and in the critic's first dense, and it moves every output."""
    net, variables = net_and_variables("smoke")
    off = _shapes(variables["params"])
    assert len(off) == 36
    for name, (kernel, bias) in SMOKE_DENSE_BEFORE.items():
        assert (off[f"['{name}']['kernel']"], off[f"['{name}']['bias']"]) == (kernel, bias), name
    obs = fake_obs(jax.random.PRNGKey(0), time_left=1.0)
    params = jax.jit(net.init)(jax.random.PRNGKey(1), obs)["params"]
    on = _shapes(params)
    assert on.keys() == off.keys()
    grown = {k: on[k] for k in on if on[k] != off[k]}
    assert grown == {"['Dense_0']['kernel']": (131, 32), "['Dense_3']['kernel']": (81, 32)}, grown
    # a head weight large enough that the time's effect on the logits shows
    params["Dense_2"] = {**params["Dense_2"], "kernel": params["Dense_2"]["kernel"] * 100.0}
    l1, v1 = net.apply({"params": params}, obs)
    l0, v0 = net.apply({"params": params}, obs.replace(time_left=jnp.float32(0.0)))
    assert float(jnp.abs(l1 - l0).min()) > 0 and float(jnp.abs(v1 - v0)) > 0


def _head_params(net, obs, bias_loc, bias_scale):
    """`net`'s parameters with the head's kernel zeroed and its bias set, so loc and the scale
    pre-activation are the given constants in every group."""
    params = jax.jit(net.init)(jax.random.PRNGKey(1), obs)["params"]
    d = net.action_dim
    head = [k for k, v in params.items() if "bias" in v and v["bias"].shape == (2 * d,)]
    assert len(head) == 1, head
    params[head[0]] = {"kernel": jnp.zeros_like(params[head[0]]["kernel"]),
                       "bias": jnp.concatenate([jnp.full(d, bias_loc), jnp.full(d, bias_scale)])}
    return params


@pytest.mark.parametrize("action_dim", [2, 3])
def test_a_linear_head_reaches_every_target_and_tanh_does_not(action_dim):
    """TrainConfig.head: 'tanh' bounds the mode by tanh(1) and the pre-tanh std within [0.31, 1.31]
    however large the head's outputs; 'linear' lets a large loc drive the mode past 0.99 and keeps
    the std within (0.05, 3.05). The head's size follows the action size (D outputs of loc and scale)."""
    cfg = networks.PRESETS["smoke"]
    obs = fake_obs(jax.random.PRNGKey(0), r=cfg.resolution)
    dist = networks.action_distribution(action_dim)
    tanh_net = networks.ActorCritic(cfg, action_dim=action_dim, head="tanh")
    lin_net = networks.ActorCritic(cfg, action_dim=action_dim, head="linear")
    for loc, scale in ((50.0, 50.0), (-50.0, -50.0)):
        lg, _ = tanh_net.apply({"params": _head_params(tanh_net, obs, loc, scale)}, obs)
        assert lg.shape == (4, 2 * action_dim)
        mode = np.asarray(dist.mode(lg))
        assert mode.shape == (4, action_dim) and np.abs(mode).max() <= np.tanh(1.0) + 1e-6
        std = np.asarray(dist.create_dist(lg).scale)
        assert 0.31 <= std.min() and std.max() <= 1.32
        lg, _ = lin_net.apply({"params": _head_params(lin_net, obs, loc, scale)}, obs)
        mode = np.asarray(dist.mode(lg))
        np.testing.assert_array_less(0.99, np.sign(loc) * mode)
        std = np.asarray(dist.create_dist(lg).scale)
        assert 0.049 <= std.min() and std.max() <= 3.06
    lg, _ = lin_net.apply({"params": _head_params(lin_net, obs, 3.0, -50.0)}, obs)
    np.testing.assert_allclose(np.asarray(dist.mode(lg)), np.tanh(3.0), rtol=1e-5)  # loc itself
    np.testing.assert_allclose(np.asarray(dist.create_dist(lg).scale), jax.nn.softplus(-3.0) + 0.001, rtol=1e-4)


@pytest.mark.parametrize("action_dim, bins", [(2, 5), (3, 4)])
def test_the_discrete_head_is_one_categorical_per_component(action_dim, bins):
    """FactorizedCategorical against a hand computation: uniform logits give D ln(bins) entropy
    and bins^-D per joint action; its mode is each component's most probable value; the joint
    probabilities sum to 1; samples follow the softmax; bins are evenly spaced over [-1, 1]."""
    from marl_cluster.agents.distributions import FactorizedCategorical

    dist = FactorizedCategorical(action_dim, bins)
    assert dist.param_size == action_dim * bins
    np.testing.assert_allclose(dist.values, np.linspace(-1, 1, bins), atol=1e-6)
    uniform = jnp.zeros((3, action_dim * bins))
    np.testing.assert_allclose(dist.entropy(uniform), action_dim * np.log(bins), rtol=1e-6)
    raw = jnp.zeros((3, action_dim), jnp.int32)
    np.testing.assert_allclose(dist.log_prob(uniform, raw), -action_dim * np.log(bins), rtol=1e-6)

    rng = np.random.default_rng(0)
    logits = jnp.asarray(rng.normal(size=(action_dim * bins,)) * 2, jnp.float32)
    p = np.asarray(jax.nn.softmax(logits.reshape(action_dim, bins), axis=-1))
    np.testing.assert_allclose(dist.mode(logits), np.linspace(-1, 1, bins)[p.argmax(-1)], atol=1e-6)
    joint = np.stack(np.meshgrid(*[np.arange(bins)] * action_dim, indexing="ij"), -1).reshape(-1, action_dim)
    lp = np.asarray(jax.vmap(lambda r: dist.log_prob(logits, r))(jnp.asarray(joint, jnp.int32)))
    np.testing.assert_allclose(np.exp(lp).sum(), 1.0, rtol=1e-5)
    np.testing.assert_allclose(lp, np.log(p[np.arange(action_dim), joint]).sum(-1), rtol=1e-5)
    np.testing.assert_allclose(dist.entropy(logits), -(p * np.log(p)).sum(), rtol=1e-5)
    np.testing.assert_allclose(dist.mean(logits), (p * np.linspace(-1, 1, bins)).sum(-1), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(dist.mean(uniform), 0.0, atol=1e-6)  # symmetric bins: a uniform policy stays

    samples = np.asarray(jax.vmap(lambda k: dist.sample_no_postprocessing(logits, k))(
        jax.random.split(jax.random.PRNGKey(0), 20_000)))
    assert samples.dtype == np.int32 and samples.shape == (20_000, action_dim)
    freq = np.stack([np.bincount(samples[:, d], minlength=bins) for d in range(action_dim)]) / 20_000
    np.testing.assert_allclose(freq, p, atol=0.015)
    values = np.linspace(-1, 1, bins)[samples[:4]]
    np.testing.assert_allclose(dist.postprocess(jnp.asarray(samples[:4])), values, atol=1e-6)


@pytest.mark.parametrize("bins", [5, 9])
def test_the_binned_normal_head_is_unimodal_with_its_mode_nearest_loc(bins):
    """binned_normal logits: a normal log-density at the bins, so every component's categorical
    falls off on both sides of one peak, that peak is the bin nearest loc (clipped to [-1, 1]),
    and zero pre-activations start close to uniform (std about 1)."""
    from marl_cluster.agents.distributions import FactorizedCategorical, binned_normal_logits

    values = np.linspace(-1, 1, bins)
    dist = FactorizedCategorical(2, bins)
    rng = np.random.default_rng(1)
    loc = rng.uniform(-1.6, 1.6, size=(200, 2))
    s = rng.uniform(-4.0, 2.0, size=(200, 2))
    logits = binned_normal_logits(jnp.asarray(np.concatenate([loc, s], -1), jnp.float32), bins)
    assert logits.shape == (200, 2 * bins)
    p = np.asarray(jax.nn.softmax(logits.reshape(200, 2, bins), axis=-1))
    peak = p.argmax(-1)
    nearest = np.abs(values - np.clip(loc, -1, 1)[..., None]).argmin(-1)
    np.testing.assert_array_equal(peak, nearest)
    np.testing.assert_allclose(dist.mode(logits), values[nearest], atol=1e-6)
    step = np.diff(p, axis=-1)  # p[i + 1] - p[i]: rising up to the peak, falling after it
    before = np.arange(bins - 1) < peak[..., None]
    assert np.all(np.where(before, step >= -1e-7, step <= 1e-7))
    # by hand: loc 0.3, s such that std = 0.5 exactly; logits -0.5 ((v - 0.3) / 0.5)^2
    from marl_cluster.agents.distributions import BINNED_MIN_STD, BINNED_STD_OFFSET

    pre = np.log(np.expm1(0.5 - BINNED_MIN_STD)) - BINNED_STD_OFFSET
    one = binned_normal_logits(jnp.asarray([0.3, 0.3, pre, pre], jnp.float32), bins)
    np.testing.assert_allclose(one[:bins], -0.5 * ((values - 0.3) / 0.5) ** 2, rtol=1e-5, atol=1e-6)
    start = binned_normal_logits(jnp.zeros((4,)), bins)
    assert float(dist.entropy(start)) > 0.97 * 2 * np.log(bins)  # the first rollouts explore every bin


def test_the_deterministic_action_is_the_mode_or_the_mean():
    """Trainer.policy(deterministic=True) plays the distribution's mode by default and, with
    deterministic_action='mean' (discrete head only), each component's expected value; a mean
    asked of a tanh-Gaussian head is refused before anything is built."""
    obs_cfg = tiny_config(head="discrete")
    for action, expect in (("mode", "mode"), ("mean", "mean")):
        tr = train.make_train(dataclasses.replace(obs_cfg, deterministic_action=action))
        state = tr.init(jax.random.PRNGKey(0))
        leaves, tree = jax.tree_util.tree_flatten(state.params)
        keys = jax.random.split(jax.random.PRNGKey(2), len(leaves))  # a head far from uniform
        params = tree.unflatten([x + 0.5 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)])
        buf = tr.parts.buffer
        obs = jax.vmap(buf.load)(jax.vmap(buf.store)(state.env_state))
        logits, _, _ = train.forward(tr.parts, {"params": params}, obs, train=False)
        got = tr.policy({"params": params}, obs, jax.random.PRNGKey(1), True)
        np.testing.assert_allclose(got, getattr(tr.parts.dist, expect)(logits), atol=1e-6)
        assert np.abs(np.asarray(tr.parts.dist.mode(logits) - tr.parts.dist.mean(logits))).max() > 0.05
    with pytest.raises(ValueError, match="deterministic_action='mean' needs a categorical head"):
        tiny_config(head="tanh", deterministic_action="mean")


def test_the_trainers_head_follows_the_envs_action_size(monkeypatch):
    """make_parts sizes the network's head and brax's distribution from ClusterEnv.action_shape."""
    from marl_cluster.env import ClusterEnv

    assert train.make_parts(tiny_config()).dist.param_size == 10  # the default discrete head: 2 x 5 bins
    assert train.make_parts(tiny_config(head="tanh")).dist.param_size == 4  # brax's loc and scale, 2 each
    monkeypatch.setattr(ClusterEnv, "action_shape", property(lambda self: (self.n_groups, 3)))
    parts = train.make_parts(tiny_config(head="linear"))
    assert parts.net.action_dim == 3 and parts.net.head == "linear" and parts.dist.param_size == 6
    parts = train.make_parts(tiny_config(head="discrete", action_bins=7))
    assert parts.net.action_bins == 7 and parts.dist.param_size == 21 and parts.dist.event_size == 3
    parts = train.make_parts(tiny_config(head="binned_normal", action_bins=9))  # 2 D outputs -> D x 9 logits
    assert parts.dist.param_size == 27 and parts.dist.event_size == 3


def _lr_at(config, updates):
    """The learning rate the optimiser uses at the start of each given update."""
    lr = train.learning_rate(config)
    per = config.n_epochs * config.n_minibatches
    return np.array([float(lr(u * per)) if callable(lr) else float(lr) for u in updates])


def test_lr_schedules_that_do_not_depend_on_the_budget():
    """Two configs that differ only in total_steps have the same learning rate at every update
    under 'constant' and 'anneal_fixed', and under 'anneal_total' (today's) they do not."""
    per_update = N_BATTLES * N_STEPS
    short = dataclasses.replace(tiny_config(), total_steps=per_update * 10)
    long = dataclasses.replace(tiny_config(), total_steps=per_update * 40)
    updates = np.arange(0, 10)
    import optax

    per = short.n_epochs * short.n_minibatches  # today's: from lr to 0 at the run's end
    today = optax.linear_schedule(short.lr, 0.0, short.n_updates * per)
    np.testing.assert_array_equal(_lr_at(short, range(11)), [float(today(u * per)) for u in range(11)])
    np.testing.assert_allclose(_lr_at(short, [0, 10]), [short.lr, 0.0], rtol=1e-6, atol=1e-12)
    assert not np.allclose(_lr_at(short, updates[1:]), _lr_at(long, updates[1:]))
    for schedule in ("constant", "anneal_fixed"):
        a = dataclasses.replace(short, lr_schedule=schedule, lr_anneal_steps=per_update * 20)
        b = dataclasses.replace(long, lr_schedule=schedule, lr_anneal_steps=per_update * 20)
        np.testing.assert_array_equal(_lr_at(a, updates), _lr_at(b, updates))
    fixed = dataclasses.replace(long, lr_schedule="anneal_fixed", lr_anneal_steps=per_update * 20)
    np.testing.assert_allclose(_lr_at(fixed, [0, 10, 20, 30]), [fixed.lr, fixed.lr / 2, 0.0, 0.0], rtol=1e-6,
                               atol=1e-12)
    assert train.learning_rate(dataclasses.replace(short, anneal_lr=False)) == short.lr
    # and the optimiser is driven by it: Adam's first step on a unit gradient is the learning rate
    parts = train.make_parts(dataclasses.replace(short, lr_schedule="constant", max_grad_norm=1e9))
    w = {"w": jnp.zeros(3)}
    step, _ = parts.tx.update({"w": jnp.ones(3)}, parts.tx.init(w), w)
    np.testing.assert_allclose(np.asarray(step["w"]), -short.lr, rtol=1e-3)


# ------------------------------------------------------------------------------- the trainer's stages

N_BATTLES, N_STEPS, N_MB = 8, 4, 2


def tiny_config(buffer="images", **kw):
    cfg = default_train_config("hill", "smoke", n_battles=N_BATTLES, k=3)
    return dataclasses.replace(cfg, n_steps=N_STEPS, total_steps=N_BATTLES * N_STEPS * 2, updates_per_chunk=2,
                               n_minibatches=N_MB, buffer=buffer, **kw)


@pytest.fixture(scope="module")
def tiny():
    """A smoke-sized trainer, its initial state and its jitted stages, shared by the tests below."""
    tr = train.make_train(tiny_config())
    parts = tr.parts
    state = jax.jit(tr.init)(jax.random.PRNGKey(0))
    batch = jax.jit(lambda s: train.advantages(parts, train.rollout(parts, s)))(state)
    return tr, state, batch, jax.jit(tr.update)


def test_minibatches_hold_every_battle_and_step_once_per_epoch(tiny):
    tr, _, _, _ = tiny
    t, b = np.meshgrid(np.arange(N_STEPS), np.arange(N_BATTLES), indexing="ij")  # [T, B]
    tag = jnp.asarray(t * 1000 + b, jnp.float32)
    batch = train.Batch(source={"t": jnp.asarray(t), "b": jnp.asarray(b)}, raw_action=tag[..., None, None],
                        log_prob=tag[..., None], value=tag, advantage=tag, target=tag)
    mbs = train.minibatches(tr.parts, batch, jax.random.PRNGKey(5))
    assert mbs.value.shape == (N_MB, N_BATTLES * N_STEPS // N_MB)
    seen = np.asarray(mbs.source["t"]) * 1000 + np.asarray(mbs.source["b"])
    # every field of a sample comes from the same (step, battle)
    for field in (mbs.value, mbs.advantage, mbs.target, mbs.log_prob[..., 0], mbs.raw_action[..., 0, 0]):
        np.testing.assert_array_equal(np.asarray(field), seen)
    assert sorted(seen.ravel().tolist()) == sorted(np.asarray(tag).ravel().astype(int).tolist())
    for j in range(N_MB):  # each minibatch holds every battle, N_STEPS / N_MB steps of each
        counts = np.bincount(np.asarray(mbs.source["b"][j]), minlength=N_BATTLES)
        assert np.all(counts == N_STEPS // N_MB), counts
    other = train.minibatches(tr.parts, batch, jax.random.PRNGKey(6))
    assert not np.array_equal(np.asarray(other.value), np.asarray(mbs.value))  # the key shuffles


# every learner option on at once (issue 13): time in the observation, discounted shaping, the
# linear head, a budget-free learning rate
OPTIONS_ON = {"head": "linear", "discount_shaping": True, "lr_schedule": "anneal_fixed",
              "lr_anneal_steps": N_BATTLES * N_STEPS * 4}


@pytest.mark.parametrize("buffer, options, head", [("images", False, "tanh"), ("units", False, "tanh"),
                                                   ("units", True, "tanh"), ("images", False, "discrete")])
def test_the_update_sees_the_rollouts_policy(buffer, options, head):
    """Before the first optimiser step the loss's log-probabilities are the rollout's: what the
    buffer hands back is what the rollout's policy acted on (with the learner options on too:
    the unit buffer keeps the tick that time_left needs; and with the discrete head, whose raw
    actions are bin indices)."""
    cfg = tiny_config(buffer, head=head)
    if options:
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, time_in_obs=True), **OPTIONS_ON)
        assert cfg.resolved_env.shaping_gamma == cfg.gamma
    tr = train.make_train(cfg)
    parts = tr.parts

    def new_and_old(key):
        state = tr.init(key)
        batch = train.advantages(parts, train.rollout(parts, state))
        flat = jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), batch)
        obs = jax.vmap(parts.buffer.load)(flat.source)
        logits, value, _ = train.forward(parts, {"params": state.params}, obs, train=False)
        assert (obs.time_left is not None) == options
        return parts.dist.log_prob(logits, flat.raw_action), flat.log_prob, value, flat.value

    new, old, value, old_value = jax.jit(new_and_old)(jax.random.PRNGKey(1))
    np.testing.assert_allclose(new, old, atol=1e-4)
    np.testing.assert_allclose(value, old_value, atol=1e-4)


def test_one_optimiser_step_lowers_the_loss(tiny):
    tr, state, batch, _ = tiny
    # Adam's first step moves every weight by about lr whatever its gradient's size, so a default-
    # sized step overshoots on this 8-battle minibatch (the loss rose from -0.003 to 0.108 at 1e-3
    # and to 0.007 at 3e-4); the gradient's direction is checked with a small step instead
    parts = train.make_parts(dataclasses.replace(tr.parts.config, lr=1e-5))
    mb = jax.tree_util.tree_map(lambda a: a[0], train.minibatches(parts, batch, jax.random.PRNGKey(2)))
    learner = train.LearnerState(params=state.params, batch_stats=state.batch_stats, opt_state=state.opt_state,
                                 key=jax.random.PRNGKey(3))

    @jax.jit
    def before_after(learner, mb):
        new, stats = train.optimiser_step(parts, learner, mb)
        k_ent = jax.random.split(learner.key)[1]  # the entropy key optimiser_step used
        norm = mb.replace(advantage=(mb.advantage - mb.advantage.mean()) / (mb.advantage.std() + 1e-8))
        before, aux = train.loss(parts, learner.params, learner.batch_stats, norm, k_ent)
        after, _ = train.loss(parts, new.params, new.batch_stats, norm, k_ent)
        return before, after, aux, stats

    before, after, aux, stats = before_after(learner, mb)
    assert float(after) < float(before), (float(before), float(after))
    np.testing.assert_allclose(stats.policy_loss, aux.policy_loss, rtol=1e-5)
    assert float(aux.clip_frac) == 0.0 and float(stats.grad_norm) > 0.0


def test_the_update_is_a_function_of_its_state(tiny):
    """The same state gives the same update bit for bit; another key gives another update; and
    the parameters move while the metrics count the rollout's episodes."""
    tr, state, _, update = tiny
    a, ma = update(state)
    b, mb = update(state)
    for x, y in zip(jax.tree_util.tree_leaves((a, ma)), jax.tree_util.tree_leaves((b, mb))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    c, _ = update(state.replace(key=jax.random.PRNGKey(42)))
    differs = [not np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(c.params))]
    assert any(differs)
    assert int(a.update) == 1 and bool(ma.params_finite)
    moved = [float(jnp.abs(x - y).max()) for x, y in zip(jax.tree_util.tree_leaves(state.params),
                                                         jax.tree_util.tree_leaves(a.params))]
    assert min(moved) > 0  # Adam moves every weight on its first step
    assert int(ma.wins + ma.losses + ma.timeouts) == int(ma.episodes)


def test_the_rollout_in_cache_chunks_equals_it_whole(tiny, monkeypatch):
    """With a pair budget small enough for chunks of 2 battles (large armies get them by
    themselves, `parallel.cache_battles`), the rollout steps its battles in chunks and plays the
    same battles: the same rewards, ends and positions to float rounding."""
    from marl_cluster import parallel

    tr, state, _, _ = tiny
    parts = tr.parts
    whole = jax.jit(lambda s: train.rollout(parts, s))(state)
    assert train.battles_per_chunk(parts) == N_BATTLES
    sc = parts.env.scenario
    monkeypatch.setattr(parallel, "PAIR_BUDGET", 2 * (sc.n_allies + sc.n_enemies) ** 2)
    assert train.battles_per_chunk(parts) == 2
    chunked = jax.jit(lambda s: train.rollout(parts, s))(state)
    for a, b in ((whole.traj.reward, chunked.traj.reward), (whole.carry.env_state.battle.pos,
                                                            chunked.carry.env_state.battle.pos)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(whole.traj.done), np.asarray(chunked.traj.done))
    np.testing.assert_array_equal(np.asarray(whole.traj.raw_action), np.asarray(chunked.traj.raw_action))


@pytest.mark.parametrize(
    "kwargs, field",
    [({"preset": "huge"}, "preset"), ({"lr": -1e-3}, "lr"), ({"n_minibatches": 7}, "n_minibatches"),
     ({"total_steps": 10}, "total_steps"), ({"buffer": "pixels"}, "buffer"), ({"action_bins": 1}, "action_bins")],
)
def test_bad_train_config_names_the_field(kwargs, field):
    base = default_train_config("hill", "smoke", n_battles=8)
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(base, **kwargs)


# ------------------------------------------------------------------------------- runs that must learn


@pytest.mark.parametrize("head, critic_units", [("tanh", "flat"), ("discrete", "flat"), ("discrete", "pooled")])
def test_smoke_training_learns_the_skirmish(head, critic_units):
    """On the trivial skirmish map (6 allies walk to 3 holding enemies) the win rate rises clearly
    above the untrained policy's within a few updates, with either kind of action head, and with
    the critic that pools over units (issue 18) as with the one that flattens them."""
    # stance "move": with attack_move the members fight on their own and an untrained policy
    # already wins 93 % here, leaving nothing for PPO to learn
    cfg = default_train_config("skirmish", "smoke", n_battles=64, k=2, stance="move")
    cfg = dataclasses.replace(cfg, n_steps=16, total_steps=64 * 16 * 20, updates_per_chunk=5, n_minibatches=4,
                              lr=1e-3, head=head, critic_units=critic_units)
    compiled = train.compile_trainer(train.make_train(cfg), jax.local_devices()[:1])
    ts = compiled.init()
    rates = []
    for i in range(4):
        ts, m = compiled.chunk(ts)  # metrics [seeds, updates_per_chunk]
        assert m.wins.shape == (1, 5) and int(ts.update[0]) == 5 * (i + 1) and bool(m.params_finite.all())
        rates.append(float(m.wins.sum()) / max(float(m.episodes.sum()), 1.0))
    assert rates[-1] >= 0.6 and rates[-1] >= rates[0] + 0.3, rates


def test_policy_trajectories_match_the_evaluation():
    """evaluation.make_trajectories plays the same battles as make_evaluate (same key)."""
    from marl_cluster.evaluation import make_evaluate, make_trajectories

    cfg = default_train_config("skirmish", "smoke", n_battles=8, k=2)
    tr = train.make_train(cfg)
    ts = jax.jit(tr.init)(jax.random.PRNGKey(0))
    variables = {"params": ts.params}
    key = jax.random.PRNGKey(3)
    ev = make_evaluate(tr, 16, deterministic=True)(variables, key)
    traj = make_trajectories(tr, 16, deterministic=True)(variables, key)
    np.testing.assert_array_equal(np.asarray(traj.outcome), np.asarray(ev["outcome"]))
    alive_end = (np.asarray(traj.hp[-1])[:, : tr.env.scenario.n_allies] > 0).sum(1)
    np.testing.assert_array_equal(alive_end, np.asarray(ev["allies_alive"]))


def test_entropy_schedule_by_hand(tiny):
    """ent_coef_final None: ent_coef at every update; a number: linear over ent_anneal_steps
    decisions from ent_coef to it, then held, negative values included; and the loss uses the
    bonus it is given."""
    tr, state, batch, _ = tiny
    per_update = N_BATTLES * N_STEPS
    cfg = dataclasses.replace(tr.parts.config, ent_coef=0.001)
    assert [float(train.entropy_coefficient(cfg, u)) for u in (0, 7, 10_000)] == [float(np.float32(0.001))] * 3
    sched = dataclasses.replace(cfg, ent_coef_final=-0.009, ent_anneal_steps=per_update * 10)
    got = [float(train.entropy_coefficient(sched, u)) for u in (0, 5, 10, 20)]
    np.testing.assert_allclose(got, [0.001, -0.004, -0.009, -0.009], rtol=1e-5)
    # a bonus larger by 0.01 lowers the loss by 0.01 x the entropy
    parts = tr.parts
    mb = jax.tree_util.tree_map(lambda a: a[0], train.minibatches(parts, batch, jax.random.PRNGKey(2)))
    key = jax.random.PRNGKey(3)
    base, aux = train.loss(parts, state.params, state.batch_stats, mb, key)
    more, _ = train.loss(parts, state.params, state.batch_stats, mb, key, jnp.float32(parts.config.ent_coef + 0.01))
    np.testing.assert_allclose(float(base - more), 0.01 * float(aux.entropy), rtol=1e-3)
