"""PPO training fused into jitted scans, in the PureJaxRL shape.

`make_train(config)` returns a `Trainer` with pure functions:
  * `init(key) -> TrainState`                    (fresh parameters and battles)
  * `update(state) -> (state, UpdateMetrics)`     one rollout of `n_steps` decisions across all
    battles (cluster -> observe -> network -> execute -> frame_skip ticks) and the PPO epochs
  * `chunk(state) -> (state, UpdateMetrics[M])`   M updates in one `lax.scan`, so the host can log
    and checkpoint between chunks without breaking the fused program
  * `train(key) -> (state, metrics)`              the whole run as one function, jit/vmap-able
Many seeds train at once with `jax.vmap` over `init` and `chunk`.

The rollout buffer stores what is cheap (unit positions, health, group labels and centres) and the
update re-rasterises the images, instead of keeping [T, B, G, R, R, C] floats.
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

    source: ObsSource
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


def _source(s: EnvState) -> ObsSource:
    return ObsSource(pos=s.battle.pos, health=s.battle.health, shield=s.battle.shield, groups=s.groups)


def make_train(config: TrainConfig) -> Trainer:
    """Build the trainer for `config` (validated when the config was built)."""
    env = ClusterEnv(config.env)
    env_params = env.default_params()
    net_cfg = networks.PRESETS[config.preset]
    net = networks.ActorCritic(net_cfg)
    dist = networks.action_distribution()
    n_battles = config.env.sim.n_battles
    batch_norm = net_cfg.norm == "batch"

    schedule = (
        optax.linear_schedule(config.lr, 0.0, config.n_updates * config.n_epochs * config.n_minibatches)
        if config.anneal_lr
        else config.lr
    )
    tx = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(schedule, eps=1e-5))

    def observe(src: ObsSource):
        return env.observe_arrays(src.pos, src.health, src.shield, src.groups, env_params)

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
            obs = jax.vmap(observe)(src)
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
        obs = jax.vmap(observe)(mb["source"])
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
        flat = lambda a: a.reshape((-1,) + a.shape[2:])
        data = {
            "source": jax.tree_util.tree_map(flat, traj.source),
            "raw_action": flat(traj.raw_action),
            "log_prob": flat(traj.log_prob),
            "value": flat(traj.value),
            "advantage": flat(adv),
            "target": flat(target),
        }
        n = config.steps_per_update
        mb_size = n // config.n_minibatches

        def epoch(carry, _):
            params, stats, opt_state, key = carry
            key, k_perm = jax.random.split(key)
            perm = jax.random.permutation(k_perm, n)
            shuffled = jax.tree_util.tree_map(lambda a: a[perm].reshape((config.n_minibatches, mb_size) + a.shape[1:]),
                                              data)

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

            carry, out = jax.lax.scan(minibatch, (params, stats, opt_state, key), shuffled, unroll=True)
            return carry, out

        # Unrolled on purpose: XLA's CPU backend runs convolution gradients inside a while loop
        # about 5x slower than the same ops at top level (measured: 4 minibatch gradients of the
        # `fast` net, 1.02 s in a scan, 0.12 s unrolled). So `update` should be jitted on its own
        # and called from the host; `chunk` and `train` fuse updates into a scan and pay that price.
        (params, stats, opt_state, key), out = jax.lax.scan(
            epoch, (ts.params, ts.batch_stats, ts.opt_state, key), None, length=config.n_epochs, unroll=True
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
                   policy=policy)
