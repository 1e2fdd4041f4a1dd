"""A group's move drawn from a few values per axis: the `discrete` head's action distribution.

Each of the D components of a group's action (D = `ClusterEnv.action_shape[-1]`, 2 for a move) is
drawn from its own categorical over `n_bins` evenly spaced values of [-1, 1] (5 bins: -1, -0.5, 0,
0.5, 1; an odd count includes 0, "stay"). The components are independent given the observation,
so the network emits D x n_bins logits per group and the joint log-probability and entropy are
sums over the components. The env still receives a point of [-1, 1]^D, so nothing outside the
learner changes.

Why: a tanh-Gaussian's mode and its samples can behave very differently (docs/training.md: on
defense the mode won 79-84 % where the samples won 88-95 %), and its entropy bonus keeps the
Gaussian broad. A categorical can sharpen as far as the returns push it, and its entropy is exact.
(Measured on defense, a still-broad categorical's mode lagged its samples too; its `mean` did not:
docs/training.md.) Discretising each axis of a continuous action, rather than enumerating the joint
grid, is the scheme of Tang and Agrawal (2020), "Discretizing continuous action space for
on-policy optimization", who found it learns faster than the Gaussian under PPO.

The interface is the part of brax's `ParametricDistribution` that the trainer uses
(`sample_no_postprocessing`, `log_prob`, `postprocess`, `entropy`, `mode`, `sample`,
`param_size`), and `mean`, the deterministic action of `TrainConfig.deterministic_action="mean"`;
the "raw" action the rollout stores is the bin index, int32 [..., D].

`binned_normal_logits` makes the same categoricals unimodal (the `binned_normal` head): each
component's logits are a normal log-density at the bins, so its mode is the bin nearest the
normal's centre, where a free categorical's mode is whichever bin a broad policy favours most,
however slightly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# binned_normal: the std's floor and the offset that starts it near 1 (half the range of [-1, 1])
# from a zero pre-activation, broad enough that the first rollouts explore every bin
BINNED_MIN_STD = 0.05
BINNED_STD_OFFSET = 0.5


class FactorizedCategorical:
    """D independent categoricals over `n_bins` values of [-1, 1]; logits [..., D * n_bins]."""

    def __init__(self, event_size: int, n_bins: int):
        if n_bins < 2:
            raise ValueError(f"FactorizedCategorical: n_bins must be at least 2, got {n_bins}")
        self.event_size = event_size
        self.n_bins = n_bins
        self.param_size = event_size * n_bins

    @property
    def values(self) -> jnp.ndarray:
        """[n_bins] the action value of each bin, evenly spaced from -1 to 1."""
        return jnp.linspace(-1.0, 1.0, self.n_bins)

    def _per_component(self, logits):  # [..., D * n_bins] -> [..., D, n_bins]
        return logits.reshape(logits.shape[:-1] + (self.event_size, self.n_bins))

    def _log_probs(self, logits):  # [..., D, n_bins], normalised per component
        return jax.nn.log_softmax(self._per_component(logits), axis=-1)

    def sample_no_postprocessing(self, logits, key):
        """[..., D] int32: one bin per component."""
        return jax.random.categorical(key, self._per_component(logits), axis=-1).astype(jnp.int32)

    def postprocess(self, raw):
        """Bin indices [..., D] -> action values [..., D] in [-1, 1]."""
        return self.values[raw]

    def log_prob(self, logits, raw):
        """[...]: the joint log-probability, the sum over the D components."""
        lp = jnp.take_along_axis(self._log_probs(logits), raw[..., None].astype(jnp.int32), axis=-1)
        return lp[..., 0].sum(-1)

    def entropy(self, logits, key=None):
        """[...]: exact, the sum over the components (`key` unused; brax's estimator needs one)."""
        lp = self._log_probs(logits)
        return -(jnp.exp(lp) * lp).sum((-2, -1))

    def mean(self, logits):
        """[..., D] the expected value of each component: the move the samples drift by on average.
        For a broad policy this, not the mode, is the deterministic action that behaves like the
        samples (the mode sends a group the full bin value where the samples lean only slightly)."""
        return (jnp.exp(self._log_probs(logits)) * self.values).sum(-1)

    def mode(self, logits):
        """[..., D] the most probable value of each component."""
        return self.values[jnp.argmax(self._log_probs(logits), axis=-1)]

    def sample(self, logits, key):
        return self.postprocess(self.sample_no_postprocessing(logits, key))


def binned_normal_logits(out, n_bins: int):
    """[..., 2 D] network outputs (loc ++ scale pre-activation) -> [..., D * n_bins] logits.

    Each component's logits are log N(v_i; loc, std) up to a constant, for the `n_bins` values v_i of
    [-1, 1], with std = softplus(s + BINNED_STD_OFFSET) + BINNED_MIN_STD. So the categorical is
    unimodal with its mode at the bin nearest loc (clipped to [-1, 1]), and a policy that leans
    towards +x by a little has its mode a little towards +x, not at the full bin.

    Why: with free logits (`discrete`) the mode of a still-broad policy sent every group the full
    value of its favourite bin, where the samples only drifted that way (docs/training.md, defense);
    here the mode and the samples' mean move both follow loc."""
    d = out.shape[-1] // 2
    loc, s = out[..., :d], out[..., d:]
    std = jax.nn.softplus(s + BINNED_STD_OFFSET) + BINNED_MIN_STD
    values = jnp.linspace(-1.0, 1.0, n_bins)
    z = (values - loc[..., None]) / std[..., None]  # [..., D, n_bins]
    return (-0.5 * z * z).reshape(out.shape[:-1] + (d * n_bins,))


class WithChoice:
    """The groups' move distribution `base` plus one categorical of the whole army over
    `n_choices` values (`kmeans_learned`'s type weight), drawn independently given the observation.

    logits: a pair (group logits [..., G, P], choice logits [..., C]); the raw action a pair (the
    base's raw [..., G, D], the choice [...] int32); the action the env takes, a pair (moves
    [..., G, D], the choice). `log_prob` and `entropy` are [..., G + 1]: the groups' columns, then the
    choice's, so PPO treats the army's chooser as one more agent sharing the team's advantage, with
    its own clipped ratio (`train.policy_mask` gives its column a True mask, except on a decision
    that ended its episode, whose pick is never applied).
    """

    def __init__(self, base, n_choices: int):
        if n_choices < 2:
            raise ValueError(f"WithChoice: n_choices must be at least 2, got {n_choices}")
        self.base = base
        self.n_choices = n_choices

    def sample_no_postprocessing(self, logits, key):
        k_base, k_choice = jax.random.split(key)
        group_logits, choice_logits = logits
        choice = jax.random.categorical(k_choice, choice_logits, axis=-1).astype(jnp.int32)
        return self.base.sample_no_postprocessing(group_logits, k_base), choice

    def postprocess(self, raw):
        return self.base.postprocess(raw[0]), raw[1]

    def log_prob(self, logits, raw):
        lp = jnp.take_along_axis(jax.nn.log_softmax(logits[1], axis=-1), raw[1][..., None].astype(jnp.int32), -1)
        return jnp.concatenate([self.base.log_prob(logits[0], raw[0]), lp], axis=-1)

    def entropy(self, logits, key):
        lp = jax.nn.log_softmax(logits[1], axis=-1)
        ent = -(jnp.exp(lp) * lp).sum(-1, keepdims=True)
        return jnp.concatenate([self.base.entropy(logits[0], key), ent], axis=-1)

    def mode(self, logits):
        return self.base.mode(logits[0]), jnp.argmax(logits[1], axis=-1).astype(jnp.int32)

    def mean(self, logits):  # the moves' mean; a choice has no mean, so its mode
        return self.base.mean(logits[0]), jnp.argmax(logits[1], axis=-1).astype(jnp.int32)

    def sample(self, logits, key):
        return self.postprocess(self.sample_no_postprocessing(logits, key))
