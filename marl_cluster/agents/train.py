"""PPO training fused into jitted scans, in the PureJaxRL shape.

`make_train(config)` returns a `Trainer` with pure functions:
  * `init(key) -> TrainState`                    (fresh parameters and battles)
  * `update(state) -> (state, UpdateMetrics)`     one rollout of `n_steps` decisions across all
    battles (cluster -> observe -> network -> execute -> frame_skip ticks) and the PPO epochs
  * `chunk(state) -> (state, UpdateMetrics[M])`   M updates in one `lax.scan`, so the host can log
    and checkpoint between chunks without breaking the fused program
  * `train(key) -> (state, metrics)`              the whole run as one function, jit/vmap-able
Many seeds train at once: `compile_trainer` vmaps `update` and `chunk` over them (and maps `init`).

What the rollout buffer keeps is `TrainConfig.buffer`:
  * "images" (default): the observation images as float16 (the rollout's policy sees the same
    rounded images, so old and new log-probabilities agree exactly before the first step);
  * "units": only unit positions, health and the groups; the update re-rasterises the images.
    Smaller (for many groups or big batches), but it pays the rasterisation once per epoch.
`benchmarks/train_throughput.py --buffer images units` measures both.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax
from flax import struct

from marl_cluster.agents import networks, ppo
from marl_cluster.config import TrainConfig
from marl_cluster.control.decompose import Groups
from marl_cluster.control.observe import Observation
from marl_cluster.env import ClusterEnv, EnvInfo, EnvState


@struct.dataclass
class ObsSource:
    """What re-rasterising one battle's observation needs."""

    pos: jnp.ndarray  # [U, 2]
    health: jnp.ndarray  # [U]
    shield: jnp.ndarray  # [U]
    groups: Groups


@struct.dataclass
class Transition:
    """One battle, one decision."""

    source: ObsSource | Observation  # what `TrainConfig.buffer` keeps of the observation
    raw_action: jnp.ndarray  # [G, 2] pre-tanh sample
    log_prob: jnp.ndarray  # [G]
    value: jnp.ndarray  # []
    reward: jnp.ndarray  # []
    done: jnp.ndarray  # [] bool
    info: EnvInfo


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


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The compiled-to-be pieces of one training configuration (see module docstring)."""

    config: TrainConfig
    env: ClusterEnv
    net: networks.ActorCritic
    init: callable
    update: callable
    chunk: callable
    train: callable
    policy: callable  # (variables, obs [B], key, deterministic) -> actions [B, G, 2]
    fuse_chunk: bool  # whether `chunk`'s scan of updates runs at full speed (no XLA convolutions)


def _source(s: EnvState) -> ObsSource:
    return ObsSource(pos=s.battle.pos, health=s.battle.health, shield=s.battle.shield, groups=s.groups)


def make_train(config: TrainConfig) -> Trainer:
    """Build the trainer for `config` (validated when the config was built)."""
    env = ClusterEnv(config.resolved_env)  # the preset's image resolution unless env sets one
    env_params = env.default_params()
    net_cfg = networks.PRESETS[config.preset]
    net = networks.ActorCritic(net_cfg)
    dist = networks.action_distribution()
    n_battles = config.env.sim.n_battles
    batch_norm = net_cfg.norm == "batch"
    # XLA's CPU backend runs convolution gradients inside a while loop about 5x slower than the
    # same ops at top level (measured, `paper`-like convs: 4 minibatch gradients 1.02 s in a scan,
    # 0.12 s unrolled), so nets with real convolutions unroll the epoch and minibatch loops. Patch
    # convolutions are matrix products and do not suffer: for `fast` the rolled loops were faster
    # (2.31 s vs 2.80 s per update at 256 battles), compiled 4x faster and peaked at half the RSS.
    unroll = any(kern != stride for _, kern, stride in net_cfg.conv)

    schedule = (
        optax.linear_schedule(config.lr, 0.0, config.n_updates * config.n_epochs * config.n_minibatches)
        if config.anneal_lr
        else config.lr
    )
    tx = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(schedule, eps=1e-5))

    def observe(src: ObsSource):
        return env.observe_arrays(src.pos, src.health, src.shield, src.groups, env_params)

    keep_images = config.buffer == "images"

    def store(obs: Observation) -> Observation:
        """The images as the "images" buffer keeps them (see the module docstring)."""
        return obs.replace(local=obs.local.astype(jnp.float16), world=obs.world.astype(jnp.float16))

    def load(stored) -> Observation:
        """The observation the network sees, from what `store` kept (or from the units)."""
        if keep_images:
            return stored.replace(local=stored.local.astype(jnp.float32), world=stored.world.astype(jnp.float32))
        return observe(stored)

    def apply(variables, obs, train: bool):
        """Network over a batch of battles: (logits [N, G, 4], values [N], new batch_stats)."""

        def one(o):
            if batch_norm and train:
                return net.apply(variables, o, train=True, mutable=["batch_stats"])
            return net.apply(variables, o, train=False), {}

        (logits, values), updates = jax.vmap(one, axis_name="batch")(obs)
        stats = jax.tree_util.tree_map(lambda a: a[0], updates.get("batch_stats", {})) if updates else {}
        return logits, values, stats

    def variables_of(ts: TrainState):
        return {"params": ts.params, **({"batch_stats": ts.batch_stats} if batch_norm else {})}

    def init(key) -> TrainState:
        k_net, k_env, key = jax.random.split(key, 3)
        keys = jax.random.split(k_env, n_battles)
        _, env_state = jax.vmap(env.reset, in_axes=(0, None))(keys, env_params)
        obs0 = jax.tree_util.tree_map(lambda a: a[0], jax.vmap(observe)(jax.vmap(_source)(env_state)))
        variables = net.init(k_net, obs0, train=False)
        params = variables["params"]
        stats = variables.get("batch_stats", {})
        return TrainState(
            params=params,
            batch_stats=stats,
            opt_state=tx.init(params),
            env_state=env_state,
            key=key,
            update=jnp.zeros((), jnp.int32),
        )

    def rollout(ts: TrainState):
        variables = variables_of(ts)

        def step(carry, _):
            env_state, key = carry
            key, k_act, k_env = jax.random.split(key, 3)
            src = jax.vmap(_source)(env_state)
            if keep_images:
                src = jax.vmap(store)(jax.vmap(observe)(src))
            obs = jax.vmap(load)(src)
            logits, value, _ = apply(variables, obs, train=False)
            raw = dist.sample_no_postprocessing(logits, k_act)  # [B, G, 2]
            log_prob = dist.log_prob(logits, raw)  # [B, G]
            actions = dist.postprocess(raw)
            _, env_state, reward, done, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k_env, n_battles), env_state, actions, env_params
            )
            t = Transition(source=src, raw_action=raw, log_prob=log_prob, value=value, reward=reward,
                           done=done, info=info)
            return (env_state, key), t

        (env_state, key), traj = jax.lax.scan(step, (ts.env_state, ts.key), None, length=config.n_steps)
        obs = jax.vmap(observe)(jax.vmap(_source)(env_state))
        _, last_value, _ = apply(variables, obs, train=False)
        return env_state, key, traj, last_value

    def loss_fn(params, batch_stats, mb, key):
        variables = {"params": params, **({"batch_stats": batch_stats} if batch_norm else {})}
        obs = jax.vmap(load)(mb["source"])
        logits, value, new_stats = apply(variables, obs, train=True)
        log_prob = dist.log_prob(logits, mb["raw_action"])
        mask = obs.mask
        pl, clip_frac = ppo.policy_loss(log_prob, mb["log_prob"], mb["advantage"], mask, config.clip_eps)
        vl = ppo.value_loss(value, mb["value"], mb["target"], config.clip_eps)
        ent = ppo.masked_mean(dist.entropy(logits, key), mask)
        total = pl + config.vf_coef * vl - config.ent_coef * ent
        return total, (pl, vl, ent, clip_frac, new_stats)

    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    def update(ts: TrainState):
        env_state, key, traj, last_value = rollout(ts)
        adv, target = ppo.compute_gae(traj.reward, traj.value, traj.done, last_value, config.gamma,
                                      config.gae_lambda)
        data = {
            "source": traj.source,
            "raw_action": traj.raw_action,
            "log_prob": traj.log_prob,
            "value": traj.value,
            "advantage": adv,
            "target": target,
        }  # leaves [T, B, ...]
        n_mb = config.n_minibatches
        t_mb = config.n_steps // n_mb

        def epoch(carry, _):
            params, stats, opt_state, key = carry
            key, k_perm = jax.random.split(key)
            # Minibatch j holds every battle at t_mb of its rollout steps, drawn by a per-battle
            # shuffle of time. So no battle's data ever leaves the device that holds it (the
            # battle axis is what is sharded), and 1 or N devices form the same minibatches.
            order = jax.vmap(lambda k: jax.random.permutation(k, config.n_steps))(jax.random.split(k_perm, n_battles))
            idx = order.reshape(n_battles, n_mb, t_mb)  # [B, M, t]

            def gather(a):  # [T, B, ...] -> [M, B * t, ...]
                a = jnp.swapaxes(a, 0, 1)  # [B, T, ...]
                g = jax.vmap(lambda row, i: row[i])(a, idx)  # [B, M, t, ...]
                g = jnp.swapaxes(g, 0, 1)  # [M, B, t, ...]
                return g.reshape((n_mb, n_battles * t_mb) + a.shape[2:])

            shuffled = jax.tree_util.tree_map(gather, data)

            def minibatch(carry, mb):
                params, stats, opt_state, key = carry
                key, k_ent = jax.random.split(key)
                adv_mb = mb["advantage"]
                mb = {**mb, "advantage": (adv_mb - adv_mb.mean()) / (adv_mb.std() + 1e-8)}
                (_, aux), grads = grad_fn(params, stats, mb, k_ent)
                pl, vl, ent, cf, new_stats = aux
                updates, opt_state = tx.update(grads, opt_state, params)
                params = optax.apply_updates(params, updates)
                stats = new_stats if batch_norm else stats
                return (params, stats, opt_state, key), (pl, vl, ent, cf, optax.tree.norm(grads))

            carry, out = jax.lax.scan(minibatch, (params, stats, opt_state, key), shuffled, unroll=unroll)
            return carry, out

        (params, stats, opt_state, key), out = jax.lax.scan(
            epoch, (ts.params, ts.batch_stats, ts.opt_state, key), None, length=config.n_epochs, unroll=unroll
        )
        pl, vl, ent, cf, gn = (a.mean() for a in out)
        info = traj.info
        done = traj.done
        finite = jnp.all(jnp.stack([jnp.isfinite(x).all() for x in jax.tree_util.tree_leaves(params)]))
        metrics = UpdateMetrics(
            episodes=done.sum(),
            wins=info.win.sum(),
            losses=info.loss.sum(),
            timeouts=info.timeout.sum(),
            return_sum=jnp.where(done, info.episode_return, 0.0).sum(),
            length_sum=jnp.where(done, info.episode_length, 0).sum(),
            mean_reward=traj.reward.mean(),
            policy_loss=pl,
            value_loss=vl,
            entropy=ent,
            clip_frac=cf,
            grad_norm=gn,
            params_finite=finite,
        )
        new = TrainState(params=params, batch_stats=stats, opt_state=opt_state, env_state=env_state, key=key,
                         update=ts.update + 1)
        return new, metrics

    def chunk(ts: TrainState):
        return jax.lax.scan(lambda s, _: update(s), ts, None, length=config.updates_per_chunk)

    def train(key):
        ts = init(key)
        return jax.lax.scan(lambda s, _: update(s), ts, None, length=config.n_updates)

    def policy(variables, obs, key, deterministic: bool = False):
        logits, _, _ = apply(variables, obs, train=False)
        if deterministic:
            return dist.mode(logits)
        return dist.sample(logits, key)

    return Trainer(config=config, env=env, net=net, init=init, update=update, chunk=chunk, train=train,
                   policy=policy, fuse_chunk=not unroll)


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

    from marl_cluster import parallel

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
    update = jax.jit(jax.vmap(trainer.update), in_shardings=(sharding,), out_shardings=(sharding, replicated))
    if trainer.fuse_chunk:
        chunk = jax.jit(jax.vmap(trainer.chunk), in_shardings=(sharding,), out_shardings=(sharding, replicated))
    else:  # nets with XLA convolutions: M updates from the host (see the note on `unroll`)

        def chunk(state):
            out = []
            for _ in range(trainer.config.updates_per_chunk):
                state, m = update(state)
                out.append(m)
            return state, jax.tree_util.tree_map(lambda *a: jnp.stack(a, axis=1), *out)

    return Compiled(mesh=mesh, state_sharding=sharding, init=init, update=update, chunk=chunk)
