"""PPO pieces as pure functions: GAE and the clipped policy / value losses.

Parameter-shared multi-agent PPO: every group is an agent acting with the same network; all share
the team reward, hence one advantage per battle and decision, broadcast over the groups. Each
living group contributes its own clipped ratio; the policy loss is their mean.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def compute_gae(
    rewards: jnp.ndarray,
    values: jnp.ndarray,
    dones: jnp.ndarray,
    last_value: jnp.ndarray,
    gamma: float,
    lam: float,
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Generalised advantage estimates.

    rewards, values, dones: [T, B] (dones[t] is True when the step t ended its episode, so
    nothing after it bootstraps into it); last_value: [B] value of the state after the last step.
    Returns (advantages [T, B], value targets [T, B]).
    """

    def body(carry, xs):
        gae, next_value = carry
        r, v, d = xs
        not_done = 1.0 - d.astype(jnp.float32)
        delta = r + gamma * next_value * not_done - v
        gae = delta + gamma * lam * not_done * gae
        return (gae, v), gae

    _, adv = jax.lax.scan(body, (jnp.zeros_like(last_value), last_value), (rewards, values, dones), reverse=True)
    return adv, adv + values


def policy_loss(
    log_prob: jnp.ndarray, old_log_prob: jnp.ndarray, advantage: jnp.ndarray, mask: jnp.ndarray, clip: float,
    n=None,
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Clipped surrogate, averaged over living groups.

    log_prob, old_log_prob, mask: [N, G]; advantage: [N] (the team's, broadcast over groups).
    `n`: what to divide the sums by; None: the living group-samples here (a shard of a batch passes
    the whole batch's count, so the shards' losses add up to the batch's). Returns (loss, fraction
    of group-samples whose ratio was clipped).
    """
    ratio = jnp.exp(log_prob - old_log_prob)
    adv = advantage[:, None]
    surrogate = jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * adv)
    m = mask.astype(jnp.float32)
    n = jnp.maximum(m.sum() if n is None else n, 1.0)
    clipped = (jnp.abs(ratio - 1.0) > clip).astype(jnp.float32)
    return -(surrogate * m).sum() / n, (clipped * m).sum() / n


def value_loss(value: jnp.ndarray, old_value: jnp.ndarray, target: jnp.ndarray, clip: float, n=None) -> jnp.ndarray:
    """Clipped value loss (PPO2 style), 0.5 * mean of the larger squared error. All [N]; `n`: the
    divisor, None: N (as in `policy_loss`)."""
    clipped = old_value + jnp.clip(value - old_value, -clip, clip)
    err = jnp.maximum((value - target) ** 2, (clipped - target) ** 2)
    return 0.5 * (err.mean() if n is None else err.sum() / n)


def masked_mean(x: jnp.ndarray, mask: jnp.ndarray, n=None) -> jnp.ndarray:
    """Mean of x over entries where mask is true (0 if none); `n`: the divisor, None: the count."""
    m = mask.astype(jnp.float32)
    return (x * m).sum() / jnp.maximum(m.sum() if n is None else n, 1.0)
