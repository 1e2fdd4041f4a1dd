"""PPO training in the PureJaxRL shape: pure functions of named state, jitted over a device mesh.

One update, stage by stage, each a function of this module:
  * `rollout(parts, state) -> Rollout`: `n_steps` decisions in every battle (cluster -> observe ->
    network -> execute -> frame_skip ticks), scanned with a `RolloutCarry`;
  * `advantages(parts, rollout) -> Batch`: GAE (`ppo.compute_gae`) and the value targets;
  * `loss(parts, params, batch_stats, minibatch, key) -> (total, LossAux)`: the clipped PPO loss;
  * `optimiser_step(parts, learner, minibatch) -> (LearnerState, MinibatchStats)`: one gradient
    step on one minibatch;
  * `epoch(parts, learner, batch)`: the batch shuffled into minibatches (`minibatches`), one
    optimiser step each;
  * `update(parts, state) -> (TrainState, UpdateMetrics)`: all of the above, `n_epochs` epochs.

`make_train(config)` binds them to one configuration and returns a `Trainer` of pure functions
(`init`, `update`, `policy`). `compile_trainer` vmaps them over seeds and jits them over a device
mesh; its `chunk` runs `updates_per_chunk` jitted updates in turn between host logs.

What the rollout keeps of each observation is a `Buffer` (`TrainConfig.buffer`): `ImageBuffer`
keeps the images as float16, `UnitBuffer` keeps the units and re-rasterises the images in the
update (see each class for when it pays).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Protocol

import jax
import jax.numpy as jnp
import optax
from flax import struct

from marl_cluster import parallel
from marl_cluster.agents import networks, ppo
from marl_cluster.config import TrainConfig
from marl_cluster.control.decompose import Groups
from marl_cluster.control.observe import Observation
from marl_cluster.env import ClusterEnv, EnvInfo, EnvParams, EnvState

# ---------------------------------------------------------------------------------------- state


@struct.dataclass
class TrainState:
    """Everything a run carries from one update to the next."""

    params: dict
    batch_stats: dict  # empty unless the preset uses BatchNorm
    opt_state: optax.OptState
    env_state: EnvState  # [B] battles
    key: jax.Array
    update: jnp.ndarray  # [] int32 updates done


@struct.dataclass
class RolloutCarry:
    """The carry of the rollout's scan over decisions."""

    env_state: EnvState  # [B] battles
    key: jax.Array


@struct.dataclass
class Transition:
    """One decision in every battle (leading [B]; the rollout stacks them to [T, B])."""

    source: object  # what the `Buffer` keeps of the observation
    # [B, G, D] pre-tanh sample, or int32 bin indices (D = ClusterEnv.action_shape[-1]); with
    # kmeans_learned a pair (that, the type-weight choice [B] int32)
    raw_action: jnp.ndarray
    log_prob: jnp.ndarray  # [B, G] ([B, G + 1] with kmeans_learned: `policy_mask`)
    value: jnp.ndarray  # [B]
    reward: jnp.ndarray  # [B]
    done: jnp.ndarray  # [B] bool
    info: EnvInfo  # [B]


@struct.dataclass
class Rollout:
    """What `rollout` returns: the trajectory and where the battles stand after it."""

    traj: Transition  # leaves [T, B, ...]
    last_value: jnp.ndarray  # [B] value of the state after the last decision
    carry: RolloutCarry  # the battles and key after the last decision


@struct.dataclass
class Batch:
    """PPO's training data: leaves [T, B, ...] after `advantages`, [N, ...] in a minibatch
    (N = B * T / n_minibatches samples; G groups per battle)."""

    source: object  # what the `Buffer` kept of each observation
    raw_action: jnp.ndarray  # [..., G, D] the pre-tanh sample the rollout acted on
    log_prob: jnp.ndarray  # [..., G] its log-probability under the rollout's policy
    value: jnp.ndarray  # [...] the rollout's value estimate
    advantage: jnp.ndarray  # [...] GAE (normalised per minibatch in `optimiser_step`)
    target: jnp.ndarray  # [...] value target: advantage + value
    # [...] bool: the decision ended its episode (kmeans_learned: that decision's type-weight pick
    # is never applied, so `policy_mask` leaves it out of the loss); None: no decision did
    done: jnp.ndarray | None = None


@struct.dataclass
class LearnerState:
    """The carry of the epoch and minibatch scans: what an optimiser step changes."""

    params: dict
    batch_stats: dict  # empty unless the preset uses BatchNorm
    opt_state: optax.OptState
    key: jax.Array


@struct.dataclass
class LossAux:
    """`loss`'s auxiliary output."""

    policy_loss: jnp.ndarray  # []
    value_loss: jnp.ndarray  # []
    entropy: jnp.ndarray  # [] mean over living groups
    clip_frac: jnp.ndarray  # [] fraction of living group-samples whose ratio was clipped
    batch_stats: dict  # BatchNorm statistics after this minibatch (empty without BatchNorm)


@struct.dataclass
class MinibatchStats:
    """Per optimiser step (`epoch` stacks them to [M], `update` to [E, M] and averages)."""

    policy_loss: jnp.ndarray
    value_loss: jnp.ndarray
    entropy: jnp.ndarray
    clip_frac: jnp.ndarray
    grad_norm: jnp.ndarray  # global norm of the gradient before clipping


@struct.dataclass
class UpdateMetrics:
    """Per update. Episode counts are over the episodes that ended during its rollout."""

    episodes: jnp.ndarray
    wins: jnp.ndarray
    losses: jnp.ndarray
    timeouts: jnp.ndarray
    return_sum: jnp.ndarray  # sum of finished episodes' returns
    length_sum: jnp.ndarray
    mean_reward: jnp.ndarray
    policy_loss: jnp.ndarray
    value_loss: jnp.ndarray
    entropy: jnp.ndarray
    clip_frac: jnp.ndarray
    grad_norm: jnp.ndarray
    params_finite: jnp.ndarray  # [] bool: no NaN/inf in the parameters after the update
    # [C] int32: the rollout's decisions that picked each of `EnvConfig.learned_type_weights`
    # (kmeans_learned; C = 0 for every other decomposition)
    choices: jnp.ndarray


# ---------------------------------------------------------------------------------------- buffer


class Buffer(Protocol):
    """What the rollout keeps of one battle's observation, and how the update gets it back.

    The rollout's policy acts on `load(store(state))`, the same observation the update sees, so
    old and new log-probabilities agree exactly before the first optimiser step.
    """

    def store(self, state: EnvState) -> object: ...

    def load(self, stored) -> Observation: ...

    def mask(self, stored) -> jnp.ndarray: ...  # [..., G] the groups that act, without loading


@struct.dataclass
class UnitSource:
    """What `UnitBuffer` keeps of one battle: enough to re-rasterise its observation."""

    pos: jnp.ndarray  # [U, 2]
    health: jnp.ndarray  # [U]
    shield: jnp.ndarray  # [U]
    groups: Groups
    tick: jnp.ndarray | None = None  # [] the battle's tick, kept only with EnvConfig.time_in_obs


@dataclasses.dataclass(frozen=True)
class ImageBuffer:
    """Keeps the observation images as float16. The default: rasterising once, in the rollout,
    is cheaper than once per epoch, and float16 halves what the images hold. What it holds grows
    with battles x steps x groups x resolution^2."""

    env: ClusterEnv
    params: EnvParams

    def store(self, state: EnvState) -> Observation:
        obs = self.env.observe(state.battle, state.groups, self.params)
        return obs.replace(local=obs.local.astype(jnp.float16), world=obs.world.astype(jnp.float16))

    def load(self, stored: Observation) -> Observation:
        return stored.replace(local=stored.local.astype(jnp.float32), world=stored.world.astype(jnp.float32))

    def mask(self, stored: Observation) -> jnp.ndarray:
        return stored.mask


@dataclasses.dataclass(frozen=True)
class UnitBuffer:
    """Keeps unit positions, health, shields and groups; `load` re-rasterises the images, once
    per epoch. What it holds does not grow with groups x resolution^2, so with many groups (the
    independent decomposition, large armies) it keeps the peak memory down."""

    env: ClusterEnv
    params: EnvParams

    def store(self, state: EnvState) -> UnitSource:
        b = state.battle
        tick = b.tick if self.env.config.time_in_obs else None
        return UnitSource(pos=b.pos, health=b.health, shield=b.shield, groups=state.groups, tick=tick)

    def load(self, stored: UnitSource) -> Observation:
        return self.env.observe_arrays(stored.pos, stored.health, stored.shield, stored.groups, self.params,
                                       stored.tick)

    def mask(self, stored: UnitSource) -> jnp.ndarray:
        return stored.groups.alive  # what `observe` puts in Observation.mask


BUFFERS = {"images": ImageBuffer, "units": UnitBuffer}

# ---------------------------------------------------------------------------------------- stages


@dataclasses.dataclass(frozen=True)
class Parts:
    """The static pieces every stage of an update uses, built once by `make_train`."""

    config: TrainConfig
    env: ClusterEnv
    env_params: EnvParams
    net: networks.ActorCritic
    # brax's NormalTanhDistribution over the network's 2 D outputs per group (D: action size), or
    # with the "discrete" head a FactorizedCategorical over its D x action_bins logits
    dist: object
    tx: optax.GradientTransformation
    buffer: Buffer
    batch_norm: bool
    # Whether the epoch and minibatch loops are unrolled. XLA's CPU backend runs the gradients of
    # real (overlapping) convolutions several times slower inside a while loop than at top level;
    # patch convolutions (kernel = stride) are matrix products and do not suffer, and rolled loops
    # compile faster and hold less memory. So only nets with real convolutions (`paper`) unroll.
    unroll: bool
    # The device mesh the battles are sharded over, set by `compile_trainer` for 2 or more devices
    # (and no BatchNorm): each device then takes the gradient of its own shard of a minibatch and
    # one all-reduce sums them (`sharded_gradient`). None: the compiler partitions the gradient,
    # which all-reduces the Bi-LSTM's weight gradients inside its scan, once per group and
    # direction; across processes each all-reduce costs milliseconds (docs/performance.md).
    mesh: object = None
    # The mesh the battle axis is sharded over (2 or more devices, with or without BatchNorm), set
    # by `compile_trainer`, so that the rollout can step each device's own battles in cache-sized
    # chunks (`step_battles`). None: one device.
    battle_mesh: object = None

    @property
    def n_battles(self) -> int:
        return self.config.env.sim.n_battles


def forward(parts: Parts, variables: dict, obs: Observation, train: bool):
    """The network over a batch of observations [N]: (logits [N, G, P], values [N], batch_stats)."""

    def one(o):
        if parts.batch_norm and train:
            return parts.net.apply(variables, o, train=True, mutable=["batch_stats"])
        return parts.net.apply(variables, o, train=False), {}

    (logits, values), updates = jax.vmap(one, axis_name="batch")(obs)
    stats = jax.tree_util.tree_map(lambda a: a[0], updates.get("batch_stats", {})) if updates else {}
    return logits, values, stats


def policy_mask(parts: Parts, obs: Observation | None = None, group_mask=None, done=None) -> jnp.ndarray:
    """[N, G] which columns of the policy's log-probabilities are acting agents: the living groups
    (`obs.mask`, or `group_mask` [N, G]), and with `kmeans_learned` a last column [N, G + 1] for
    the army's type-weight choice (`distributions.WithChoice`), acting on every decision but one
    that ended its episode (`done` [N]; None: none did), whose pick the reset throws away."""
    mask = obs.mask if group_mask is None else group_mask
    if not parts.env.n_cluster_choices:
        return mask
    chooses = jnp.ones(mask.shape[:-1], bool) if done is None else ~done
    return jnp.concatenate([mask, chooses[..., None]], axis=-1)


def variables_of(parts: Parts, params: dict, batch_stats: dict) -> dict:
    return {"params": params, **({"batch_stats": batch_stats} if parts.batch_norm else {})}


def init(parts: Parts, key: jax.Array) -> TrainState:
    """Fresh parameters, optimiser state and battles."""
    k_net, k_env, key = jax.random.split(key, 3)
    _, env_state = jax.vmap(parts.env.reset, in_axes=(0, None))(jax.random.split(k_env, parts.n_battles),
                                                                parts.env_params)
    one_state = jax.tree_util.tree_map(lambda a: a[0], env_state)
    variables = parts.net.init(k_net, parts.buffer.load(parts.buffer.store(one_state)), train=False)
    params = variables["params"]
    return TrainState(
        params=params,
        batch_stats=variables.get("batch_stats", {}),
        opt_state=parts.tx.init(params),
        env_state=env_state,
        key=key,
        update=jnp.zeros((), jnp.int32),
    )


def local_battles(parts: Parts) -> int:
    """The battles each device holds."""
    return parts.n_battles // (1 if parts.battle_mesh is None else parts.battle_mesh.size)


def battles_per_chunk(parts: Parts) -> int:
    """How many of its battles each device steps at a time in the rollout (`step_battles`)."""
    sc = parts.env.scenario
    return parallel.chunk_size(local_battles(parts), parallel.cache_battles(sc.n_allies + sc.n_enemies))


def step_battles(parts: Parts, keys: jax.Array, env_state, actions):
    """`env.step` over the [B] battles, each device's battles a cache-sized chunk at a time.

    The collision pass's [U, U] pair arrays are materialised for every battle it is handed, so
    past about 110 units 128 battles no longer fit the caches (`parallel.cache_battles`). Below
    that every device steps its battles at once, the program the trainer always ran; above it,
    `jax.shard_map` gives each device its own battles and `parallel.in_chunks` walks them, since
    a `lax.map` over the sharded battle axis itself would gather it onto one device.
    """
    step = jax.vmap(parts.env.step, in_axes=(0, 0, 0, None))
    mesh = parts.battle_mesh
    chunk = battles_per_chunk(parts)
    if chunk == local_battles(parts):
        return step(keys, env_state, actions, parts.env_params)

    def in_chunks(args):
        return parallel.in_chunks(lambda a: step(*a, parts.env_params), args, chunk)

    if mesh is None:
        return in_chunks((keys, env_state, actions))
    from jax.sharding import PartitionSpec

    by_battle = PartitionSpec(parallel.BATTLE_AXIS)
    return jax.shard_map(in_chunks, mesh=mesh, in_specs=(by_battle,), out_specs=by_battle,
                         check_vma=False)((keys, env_state, actions))


def rollout(parts: Parts, state: TrainState) -> Rollout:
    """`n_steps` decisions in every battle under the current policy (sampled actions)."""
    variables = variables_of(parts, state.params, state.batch_stats)
    buffer = parts.buffer

    def step(carry: RolloutCarry, _):
        key, k_act, k_env = jax.random.split(carry.key, 3)
        source = jax.vmap(buffer.store)(carry.env_state)
        logits, value, _ = forward(parts, variables, jax.vmap(buffer.load)(source), train=False)
        raw = parts.dist.sample_no_postprocessing(logits, k_act)  # [B, G, D]
        log_prob = parts.dist.log_prob(logits, raw)  # [B, G]
        _, env_state, reward, done, info = step_battles(
            parts, jax.random.split(k_env, parts.n_battles), carry.env_state, parts.dist.postprocess(raw))
        t = Transition(source=source, raw_action=raw, log_prob=log_prob, value=value, reward=reward, done=done,
                       info=info)
        return RolloutCarry(env_state=env_state, key=key), t

    carry, traj = jax.lax.scan(step, RolloutCarry(env_state=state.env_state, key=state.key), None,
                               length=parts.config.n_steps)
    last_obs = jax.vmap(lambda s: buffer.load(buffer.store(s)))(carry.env_state)
    _, last_value, _ = forward(parts, variables, last_obs, train=False)
    return Rollout(traj=traj, last_value=last_value, carry=carry)


def advantages(parts: Parts, ro: Rollout) -> Batch:
    """The rollout as PPO's batch, with GAE advantages and value targets."""
    t = ro.traj
    adv, target = ppo.compute_gae(t.reward, t.value, t.done, ro.last_value, parts.config.gamma,
                                  parts.config.gae_lambda)
    return Batch(source=t.source, raw_action=t.raw_action, log_prob=t.log_prob, value=t.value, advantage=adv,
                 target=target, done=t.done)


def entropy_coefficient(config: TrainConfig, update) -> jnp.ndarray:
    """The entropy bonus at update `update` (0-based): `ent_coef`, or with `ent_coef_final` the
    linear schedule from `ent_coef` to it over `ent_anneal_steps` decisions, then held."""
    if config.ent_coef_final is None:
        return jnp.float32(config.ent_coef)
    frac = jnp.minimum(jnp.asarray(update, jnp.float32) * config.steps_per_update / config.ent_anneal_steps, 1.0)
    return jnp.float32(config.ent_coef) + frac * jnp.float32(config.ent_coef_final - config.ent_coef)


def loss(parts: Parts, params: dict, batch_stats: dict, mb: Batch, key: jax.Array, ent_coef=None, norms=None):
    """The PPO loss on one minibatch (its advantages already normalised): (total, LossAux).
    `ent_coef`: this update's entropy bonus (`entropy_coefficient`); None: `TrainConfig.ent_coef`.
    `norms`: (acting group-samples, samples) of the whole minibatch when `mb` is one device's shard
    of it (`sharded_gradient`), so that the shards' losses sum to the minibatch's; None: `mb`'s own."""
    cfg = parts.config
    ent_coef = cfg.ent_coef if ent_coef is None else ent_coef
    n_acting, n_samples = (None, None) if norms is None else norms
    obs = jax.vmap(parts.buffer.load)(mb.source)
    logits, value, new_stats = forward(parts, variables_of(parts, params, batch_stats), obs, train=True)
    log_prob = parts.dist.log_prob(logits, mb.raw_action)
    mask = policy_mask(parts, obs, done=mb.done)
    pl, clip_frac = ppo.policy_loss(log_prob, mb.log_prob, mb.advantage, mask, cfg.clip_eps, n_acting)
    vl = ppo.value_loss(value, mb.value, mb.target, cfg.clip_eps, n_samples)
    ent = ppo.masked_mean(parts.dist.entropy(logits, key), mask, n_acting)
    total = pl + cfg.vf_coef * vl - ent_coef * ent
    return total, LossAux(policy_loss=pl, value_loss=vl, entropy=ent, clip_frac=clip_frac, batch_stats=new_stats)


def optimiser_step(parts: Parts, learner: LearnerState, mb: Batch,
                   ent_coef=None) -> tuple[LearnerState, MinibatchStats]:
    """One clipped-gradient Adam step on one minibatch (`ent_coef` as in `loss`)."""
    key, k_ent = jax.random.split(learner.key)
    if parts.mesh is not None:
        grads, aux = sharded_gradient(parts, learner.params, mb, k_ent, ent_coef)
    else:
        mb = mb.replace(advantage=(mb.advantage - mb.advantage.mean()) / (mb.advantage.std() + 1e-8))
        grad_fn = jax.value_and_grad(functools.partial(loss, parts), has_aux=True)
        (_, aux), grads = grad_fn(learner.params, learner.batch_stats, mb, k_ent, ent_coef)
    updates, opt_state = parts.tx.update(grads, learner.opt_state, learner.params)
    new = LearnerState(
        params=optax.apply_updates(learner.params, updates),
        batch_stats=aux.batch_stats if parts.batch_norm else learner.batch_stats,
        opt_state=opt_state,
        key=key,
    )
    return new, MinibatchStats(policy_loss=aux.policy_loss, value_loss=aux.value_loss, entropy=aux.entropy,
                               clip_frac=aux.clip_frac, grad_norm=optax.tree.norm(grads))


def psum_flat(tree, axis_name: str | None = None):
    """`lax.psum` of a pytree as one flat float32 vector, unpacked into the tree's shapes and dtypes.

    Why: XLA's CPU collectives across processes (gloo) run a tuple all-reduce as one gloo call per
    array, each a few milliseconds whatever its size. The gradient of the `fast` network is 46
    arrays, so a psum of the tree cost about 0.2 s per minibatch step over two processes, half of
    each update (docs/performance.md); one vector is one call."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    flat = jax.lax.psum(jnp.concatenate([jnp.ravel(x).astype(jnp.float32) for x in leaves]),
                        axis_name or parallel.BATTLE_AXIS)
    out, at = [], 0
    for x in leaves:
        out.append(flat[at:at + x.size].reshape(x.shape).astype(x.dtype))
        at += x.size
    return jax.tree_util.tree_unflatten(treedef, out)


def sharded_gradient(parts: Parts, params: dict, mb: Batch, key: jax.Array, ent_coef=None):
    """`optimiser_step`'s gradient and `LossAux` over a minibatch whose samples are sharded over
    `parts.mesh` (the battle axis), as `jax.shard_map`: each device normalises its advantages by
    the whole minibatch's mean and std, takes the gradient of its shard's part of the loss
    (`loss(norms=)`, the whole minibatch's counts as divisors), and one all-reduce sums the parts.

    The same loss and gradient as the unsharded step, to float rounding. Why: left to the
    compiler's partitioner, the gradient of the Bi-LSTM's weights is all-reduced inside the
    LSTM's scan, once per group and direction (8 of the 9 gradient all-reduces of a minibatch step
    with k = 4, 90 of 91 with 45 groups), and across processes each costs milliseconds. With
    tanh-Gaussian heads the entropy's sample draws its own bits on each device."""
    from jax.sharding import PartitionSpec

    ax = parallel.BATTLE_AXIS
    psum = functools.partial(jax.lax.psum, axis_name=ax)
    ent_coef = jnp.float32(parts.config.ent_coef if ent_coef is None else ent_coef)

    def local(params, mb, key, ent_coef):
        adv = mb.advantage
        acting = policy_mask(parts, group_mask=jax.vmap(parts.buffer.mask)(mb.source), done=mb.done)
        n, total, n_acting = psum(jnp.stack([jnp.float32(adv.size), adv.sum(), acting.sum().astype(jnp.float32)]))
        mean = total / n
        std = jnp.sqrt(psum(((adv - mean) ** 2).sum()) / n)
        mb = mb.replace(advantage=(adv - mean) / (std + 1e-8))
        key = jax.random.fold_in(key, jax.lax.axis_index(ax))
        grad_fn = jax.value_and_grad(functools.partial(loss, parts), has_aux=True)
        (_, aux), grads = grad_fn(params, {}, mb, key, ent_coef, (n_acting, n))
        return psum_flat((grads, aux))  # one all-reduce: every shard's part of the gradient and the losses

    by_sample = jax.tree_util.tree_map(lambda _: PartitionSpec(ax), mb)
    rep_ = PartitionSpec()
    # check_vma off: the network's scans start from constant carries that become device-varying,
    # which the check refuses; every output here is a psum, so it is the same on every device
    return jax.shard_map(local, mesh=parts.mesh, in_specs=(rep_, by_sample, rep_, rep_), out_specs=(rep_, rep_),
                         check_vma=False)(params, mb, key, ent_coef)


def minibatches(parts: Parts, batch: Batch, key: jax.Array) -> Batch:
    """The batch [T, B, ...] shuffled into minibatches [M, B * T / M, ...].

    Minibatch j holds every battle at T / M of its rollout steps, drawn by a per-battle shuffle
    of time. So no battle's data ever leaves the device that holds it (the battle axis is what is
    sharded), and 1 or N devices form the same minibatches.
    """
    n_t, n_b, n_mb = parts.config.n_steps, parts.n_battles, parts.config.n_minibatches
    t_mb = n_t // n_mb
    order = jax.vmap(lambda k: jax.random.permutation(k, n_t))(jax.random.split(key, n_b))
    idx = order.reshape(n_b, n_mb, t_mb)  # [B, M, t]

    def gather(a):  # [T, B, ...] -> [M, B * t, ...]
        a = jnp.swapaxes(a, 0, 1)  # [B, T, ...]
        g = jax.vmap(lambda row, i: row[i])(a, idx)  # [B, M, t, ...]
        g = jnp.swapaxes(g, 0, 1)  # [M, B, t, ...]
        return g.reshape((n_mb, n_b * t_mb) + a.shape[2:])

    return jax.tree_util.tree_map(gather, batch)


def epoch(parts: Parts, learner: LearnerState, batch: Batch,
          ent_coef=None) -> tuple[LearnerState, MinibatchStats]:
    """One pass over the batch: shuffle into minibatches, one optimiser step each."""
    key, k_perm = jax.random.split(learner.key)
    shuffled = minibatches(parts, batch, k_perm)
    return jax.lax.scan(lambda ls, mb: optimiser_step(parts, ls, mb, ent_coef), learner.replace(key=key), shuffled,
                        unroll=parts.unroll)


def update(parts: Parts, state: TrainState) -> tuple[TrainState, UpdateMetrics]:
    """One rollout and `n_epochs` PPO epochs over it."""
    ro = rollout(parts, state)
    batch = advantages(parts, ro)
    learner = LearnerState(params=state.params, batch_stats=state.batch_stats, opt_state=state.opt_state,
                           key=ro.carry.key)
    ent_coef = entropy_coefficient(parts.config, state.update)
    learner, stats = jax.lax.scan(lambda ls, _: epoch(parts, ls, batch, ent_coef), learner, None,
                                  length=parts.config.n_epochs, unroll=parts.unroll)
    stats = jax.tree_util.tree_map(jnp.mean, stats)
    info, done = ro.traj.info, ro.traj.done
    finite = jnp.all(jnp.stack([jnp.isfinite(x).all() for x in jax.tree_util.tree_leaves(learner.params)]))
    n_choices = parts.env.n_cluster_choices
    if n_choices:  # every decision of the rollout is a running battle's (finished ones reset at once)
        choices = jax.nn.one_hot(ro.traj.raw_action[1], n_choices, dtype=jnp.int32).sum((0, 1))
    else:
        choices = jnp.zeros((0,), jnp.int32)
    metrics = UpdateMetrics(
        episodes=done.sum(),
        wins=info.win.sum(),
        losses=info.loss.sum(),
        timeouts=info.timeout.sum(),
        return_sum=jnp.where(done, info.episode_return, 0.0).sum(),
        length_sum=jnp.where(done, info.episode_length, 0).sum(),
        mean_reward=ro.traj.reward.mean(),
        policy_loss=stats.policy_loss,
        value_loss=stats.value_loss,
        entropy=stats.entropy,
        clip_frac=stats.clip_frac,
        grad_norm=stats.grad_norm,
        params_finite=finite,
        choices=choices,
    )
    new = TrainState(params=learner.params, batch_stats=learner.batch_stats, opt_state=learner.opt_state,
                     env_state=ro.carry.env_state, key=learner.key, update=state.update + 1)
    return new, metrics


def policy(parts: Parts, variables: dict, obs: Observation, key: jax.Array, deterministic: bool = False):
    """Actions [B, G, D] for observations [B]: the deterministic action (the distribution's mode,
    or its mean with `TrainConfig.deterministic_action="mean"`), or a sample. With
    `kmeans_learned` a pair (moves [B, G, D], type-weight choices [B]), which `ClusterEnv.step` takes."""
    logits, _, _ = forward(parts, variables, obs, train=False)
    if not deterministic:
        return parts.dist.sample(logits, key)
    return parts.dist.mean(logits) if parts.config.deterministic_action == "mean" else parts.dist.mode(logits)


# ---------------------------------------------------------------------------------------- trainer


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The stages bound to one configuration, as pure functions (see the module docstring)."""

    config: TrainConfig
    env: ClusterEnv
    net: networks.ActorCritic
    parts: Parts
    init: callable  # key -> TrainState
    update: callable  # TrainState -> (TrainState, UpdateMetrics)
    policy: callable  # (variables, obs [B], key, deterministic) -> actions [B, G, D]


def learning_rate(config: TrainConfig):
    """The learning rate as optax takes it: a float (constant) or a schedule of the optimiser-step
    count (`TrainConfig.lr_schedule`; an update takes n_epochs * n_minibatches optimiser steps)."""
    if not config.anneal_lr or config.lr_schedule == "constant":
        return config.lr
    steps_per_update = config.n_epochs * config.n_minibatches
    if config.lr_schedule == "anneal_total":  # to 0 over this run's updates (today's)
        return optax.linear_schedule(config.lr, 0.0, config.n_updates * steps_per_update)
    if config.lr_schedule == "anneal_fixed":  # to 0 over lr_anneal_steps decisions, whatever the budget
        n_updates = config.lr_anneal_steps // config.steps_per_update
        return optax.linear_schedule(config.lr, 0.0, n_updates * steps_per_update)
    raise ValueError(f"TrainConfig.lr_schedule {config.lr_schedule!r} is not known")


def make_parts(config: TrainConfig) -> Parts:
    """The network, optimiser, buffer and environment of `config`."""
    env = ClusterEnv(config.resolved_env)  # the preset's image resolution (and shaping gamma) resolved
    env_params = env.default_params()
    net_cfg = config.net
    schedule = learning_rate(config)
    action_dim = env.action_shape[-1]
    return Parts(
        config=config,
        env=env,
        env_params=env_params,
        net=networks.ActorCritic(net_cfg, action_dim=action_dim, head=config.head, action_bins=config.action_bins,
                                 critic_units=config.critic_units, n_allies=env.scenario.n_allies,
                                 n_choices=env.n_cluster_choices),
        dist=networks.action_distribution(action_dim, config.head, config.action_bins, env.n_cluster_choices),
        tx=optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(schedule, eps=1e-5)),
        buffer=BUFFERS[config.buffer](env, env_params),
        batch_norm=net_cfg.norm == "batch",
        unroll=any(kern != stride for _, kern, stride in net_cfg.conv),
    )


def make_train(config: TrainConfig) -> Trainer:
    """Build the trainer for `config` (validated when the config was built)."""
    parts = make_parts(config)
    return Trainer(
        config=config,
        env=parts.env,
        net=parts.net,
        parts=parts,
        init=functools.partial(init, parts),
        update=functools.partial(update, parts),
        policy=functools.partial(policy, parts),
    )


def seed_keys(seed: int, n_seeds: int) -> jax.Array:
    """[S] keys, one per vmapped seed of a run with base `seed`."""
    return jax.random.split(jax.random.PRNGKey(seed), n_seeds)


@dataclasses.dataclass(frozen=True)
class Compiled:
    """`Trainer.init` and `Trainer.update` vmapped over seeds and jitted over a 1-D device mesh.

    The battle axis of the env state (and with it the rollout and every minibatch) is sharded over
    the mesh; parameters, optimiser state and keys are replicated. The compiler partitions the
    program and inserts the all-reduce that averages gradients. One device is the same path.
    Nothing is donated: after a NaN the caller still holds the last good state.
    """

    mesh: jax.sharding.Mesh
    state_sharding: TrainState  # a TrainState of NamedShardings
    init: callable  # () -> TrainState with [S] leading axes, seeds config.seed .. seed + S - 1
    update: callable  # TrainState -> (TrainState, UpdateMetrics [S])
    chunk: callable  # TrainState -> (TrainState, UpdateMetrics [S, M]), M = updates_per_chunk


def compile_trainer(trainer: Trainer, devices) -> Compiled:
    """Shard `trainer` over `devices` (a list of jax devices; the battles must divide evenly)."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    n_battles = trainer.config.env.sim.n_battles
    parallel.check_divisible("n_battles", n_battles, len(devices))
    mesh = Mesh(list(devices), (parallel.BATTLE_AXIS,))
    replicated = NamedSharding(mesh, PartitionSpec())
    by_battle = NamedSharding(mesh, PartitionSpec(None, parallel.BATTLE_AXIS))  # [S, B, ...]
    cfg = trainer.config

    def init_all():
        # the keys are made inside the program, so every process builds the same global state
        # lax.map, not vmap: jaxlib 0.10.2 on CPU deadlocked running vmap(init) over seeds with the
        # `fast` net (LSTM width 64; width 16 ran), found by bisection. Seeds are initialised in turn.
        return jax.lax.map(trainer.init, seed_keys(cfg.seed, cfg.n_seeds))

    shape = jax.eval_shape(init_all)
    sharding = jax.tree_util.tree_map(lambda _: replicated, shape)
    sharding = sharding.replace(env_state=jax.tree_util.tree_map(lambda _: by_battle, shape.env_state))
    init = jax.jit(init_all, out_shardings=sharding)
    one_update = trainer.update
    if len(devices) > 1:
        parts = dataclasses.replace(trainer.parts, battle_mesh=mesh)
        if not parts.batch_norm:  # each device's gradient, then one all-reduce
            parts = dataclasses.replace(parts, mesh=mesh)
        one_update = functools.partial(update, parts)
    update_all = jax.jit(jax.vmap(one_update), in_shardings=(sharding,), out_shardings=(sharding, replicated))
    stack = jax.jit(lambda ms: jax.tree_util.tree_map(lambda *a: jnp.stack(a, axis=1), *ms), out_shardings=replicated)

    def chunk(state: TrainState):
        # A host loop, not a `lax.scan` of updates: for `fast` the two ran at the same speed
        # (docs/performance.md), the loop compiles one program instead of two, and a scan of
        # updates is slow for nets with real convolutions (see `Parts.unroll`). One path for all.
        ms = []
        for _ in range(cfg.updates_per_chunk):
            state, m = update_all(state)
            ms.append(m)
        return state, stack(ms)

    return Compiled(mesh=mesh, state_sharding=sharding, init=init, update=update_all, chunk=chunk)
