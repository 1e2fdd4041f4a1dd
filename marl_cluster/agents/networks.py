"""The actor-critic of the paper's Table 1 as a Flax module, with three presets.

Per group: local image (that group's members) ++ global image -> a conv encoder shared by all
groups -> dense layers -> a bidirectional LSTM across the G groups (the groups' "communication")
-> dense layers -> Dense(2 D) + tanh per group, D the environment's action size per group
(`ClusterEnv.action_shape[-1]`, 2 for a move). We read the 2 D outputs as the location and scale of
a D-dimensional tanh-Gaussian (brax's `NormalTanhDistribution`): the action is tanh(N(loc,
softplus(scale) + min_std)), a point in [-1, 1]^D. The critic is centralised: a masked mean of the
Bi-LSTM outputs plus an MLP over every unit's position and health.

`head` (`TrainConfig.head`): "tanh" is the above; "linear" drops the tanh on loc, so the mode
tanh(loc) can reach any point of (-1, 1)^D, and bounds the scale softly by 3 tanh(scale / 3)
(pre-tanh std in (0.05, 3.05)); "discrete" emits D x `action_bins` logits per group, read as one
categorical per action component over evenly spaced values of [-1, 1]; "binned_normal" emits the
same categoricals from 2 D outputs, each a normal density (loc, std) at the bins
(`distributions.binned_normal_logits`), so its mode is the bin nearest loc. With
`Observation.time_left` present (EnvConfig.time_in_obs) the time left joins every group's features
next to its centre, and the critic's input.

Masking: the Bi-LSTM skips dead or empty groups (their step leaves the carry unchanged), and
pooled and output values ignore them, so a dead group's input changes nothing else.

The widths come from a `config.NetConfig`; the presets (`config.PRESETS`, re-exported here) are
`paper` (Table 1: 84 x 84 images, BatchNorm where the table has it), `fast` (CPU-sized: 32 x 32,
smaller widths, LayerNorm) and `smoke` (tiny, for tests). `fast` uses convolutions whose kernel
equals their stride, which `PatchConv` runs as a reshape and one matrix product, because XLA's CPU
convolutions, and above all their gradients, are slow for images this small
(docs/performance.md).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from marl_cluster.agents.distributions import FactorizedCategorical, WithChoice, binned_normal_logits
from marl_cluster.config import CATEGORICAL_HEADS, PRESETS, NetConfig
from marl_cluster.control.observe import Observation

__all__ = ["PRESETS", "NetConfig", "PatchConv", "ActorCritic", "action_distribution", "LINEAR_SCALE_BOUND"]

# the "linear" head's soft bound on the scale pre-activation s: 3 tanh(s / 3), so brax's pre-tanh
# std softplus(s) + 0.001 stays within (0.05, 3.05)
LINEAR_SCALE_BOUND = 3.0



class _Norm(nn.Module):
    kind: str

    @nn.compact
    def __call__(self, x, train: bool):
        if self.kind == "batch":
            return nn.BatchNorm(use_running_average=not train, momentum=0.99)(x)
        if self.kind == "layer":
            return nn.LayerNorm()(x)
        return x


class PatchConv(nn.Module):
    """A convolution whose kernel equals its stride (no overlap, no padding), computed as a
    reshape into p x p patches and one matrix product. Same parameters and result as
    `nn.Conv(features, (p, p), strides=(p, p), padding="VALID")`, which the tests check.

    `shared` ([H, W, Cs], optional) is a channel block common to every image of `x`
    ([..., H, W, C]): the result is that of the convolution over `concat([x, broadcast(shared)],
    -1)` (kernel [p, p, C + Cs, features]), but the shared channels' product runs once instead of
    once per image. The actor-critic feeds the global image this way: it is the same for all G
    groups of a battle, and its channels are most of the first layer's input (docs/performance.md).
    """

    features: int
    patch: int

    @nn.compact
    def __call__(self, x, shared=None):  # [..., H, W, C] (+ [H, W, Cs]) -> [..., H / p, W / p, features]
        p = self.patch
        *lead, h, w, c = x.shape
        if h % p or w % p:
            raise ValueError(f"PatchConv: image {h}x{w} does not divide into {p}x{p} patches")
        cs = 0 if shared is None else shared.shape[-1]
        if shared is not None and shared.shape[:-1] != (h, w):
            raise ValueError(f"PatchConv: shared channels of shape {shared.shape} do not match images {h}x{w}")
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (p, p, c + cs, self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))

        def patches(img):  # [..., H, W, C'] -> [..., H / p, W / p, p * p * C'], patch layout (py, px, c)
            *lead_, _, _, ch = img.shape
            img = img.reshape(*lead_, h // p, p, w // p, p, ch)
            return jnp.swapaxes(img, -4, -3).reshape(*lead_, h // p, w // p, p * p * ch)

        out = patches(x) @ kernel[:, :, :c].reshape(p * p * c, self.features)
        if shared is None:
            return out + bias
        return out + (patches(shared) @ kernel[:, :, c:].reshape(p * p * cs, self.features) + bias)


class _MaskedLSTM(nn.Module):
    """One direction of an LSTM over the group axis that skips masked steps."""

    hidden: int
    reverse: bool = False

    @nn.compact
    def __call__(self, x, mask):  # x [G, F], mask [G]
        cell = nn.OptimizedLSTMCell(self.hidden)
        carry = cell.initialize_carry(jax.random.PRNGKey(0), x[0].shape)

        def body(cell, carry, inp):
            xt, mt = inp
            new, y = cell(carry, xt)
            carry = jax.tree_util.tree_map(lambda a, b: jnp.where(mt, a, b), new, carry)
            return carry, jnp.where(mt, y, 0.0)

        scan = nn.scan(body, variable_broadcast="params", split_rngs={"params": False}, reverse=self.reverse)
        _, ys = scan(cell, carry, (x, mask))
        return ys


class ActorCritic(nn.Module):
    """obs (one battle) -> (logits [G, P], value []): P = 2 action_dim for a NormalTanhDistribution
    ("tanh", "linear"), action_dim x action_bins for a FactorizedCategorical ("discrete",
    "binned_normal"). With `n_choices` the logits are a pair (logits [G, P], choice logits [C])."""

    cfg: NetConfig
    action_dim: int = 2  # the environment's action size per group
    head: str = "tanh"  # TrainConfig.head: "tanh", "linear", "discrete" or "binned_normal"
    action_bins: int = 5  # TrainConfig.action_bins: values per action component (categorical heads)
    critic_units: str = "flat"  # TrainConfig.critic_units: "flat" or "pooled"
    n_allies: int | None = None  # the first n_allies rows of obs.units are allies ("pooled" needs it)
    # kmeans_learned (ClusterEnv.n_cluster_choices): logits over the type weights from the groups'
    # pooled Bi-LSTM output, returned as (group logits, choice logits); 0: no such head
    n_choices: int = 0

    @nn.compact
    def __call__(self, obs: Observation, train: bool = False):
        c = self.cfg
        g = obs.local.shape[0]
        # each group sees [its own members (1) ++ the global image (C)], [G, R, R, 1 + C]; a first
        # patch convolution takes the global image apart (`PatchConv(shared=)`, same parameters)
        # so its product runs once per battle instead of once per group
        x, world = obs.local, obs.world
        for (feat, kern, stride), pool, norm in zip(c.conv, c.pool, c.conv_norm):
            if kern == stride and x.shape[-2] % kern == 0:
                x = PatchConv(feat, kern)(x, shared=world)
            else:
                if world is not None:
                    x = jnp.concatenate([x, jnp.broadcast_to(world[None], (g,) + world.shape)], axis=-1)
                x = nn.Conv(feat, (kern, kern), strides=(stride, stride), padding="SAME")(x)
            world = None  # joined into x by the first layer
            if norm:
                x = _Norm(c.norm)(x, train)
            x = nn.relu(x)
            if pool:
                x = nn.avg_pool(x, (2, 2), strides=(2, 2))
        x = x.reshape(g, -1)
        x = jnp.concatenate([x, obs.centers], axis=-1)  # where the group is, for its move
        if obs.time_left is not None:  # EnvConfig.time_in_obs: how long the episode has left
            x = jnp.concatenate([x, jnp.broadcast_to(obs.time_left, (g, 1)).astype(x.dtype)], axis=-1)
        for width, norm in zip(c.pre, c.pre_norm):
            x = nn.Dense(width)(x)
            if norm:
                x = _Norm(c.norm)(x, train)
            x = nn.relu(x)
        mask = obs.mask
        fwd = _MaskedLSTM(c.lstm)(x, mask)
        bwd = _MaskedLSTM(c.lstm, reverse=True)(x, mask)
        h = jnp.concatenate([fwd, bwd], axis=-1)  # [G, 2 * lstm]
        y = h
        for width, norm in zip(c.post, c.post_norm):
            y = nn.Dense(width)(y)
            if norm:
                y = _Norm(c.norm)(y, train)
            y = nn.relu(y)
        n_out = self.action_dim * self.action_bins if self.head == "discrete" else 2 * self.action_dim
        out = nn.Dense(n_out, kernel_init=nn.initializers.orthogonal(0.01))(y)
        if self.head == "discrete":  # D x bins categorical logits (agents.distributions)
            logits = out
        elif self.head == "binned_normal":  # the same categoricals, each a normal over the bins
            logits = binned_normal_logits(out, self.action_bins)
        elif self.head == "tanh":
            logits = jnp.tanh(out)
        elif self.head == "linear":
            loc, scale = jnp.split(out, 2, axis=-1)
            b = LINEAR_SCALE_BOUND
            logits = jnp.concatenate([loc, b * jnp.tanh(scale / b)], axis=-1)
        else:
            raise ValueError(f"ActorCritic.head must be 'tanh', 'linear', 'discrete' or 'binned_normal', "
                             f"got {self.head!r}")
        logits = jnp.where(mask[:, None], logits, 0.0)

        # centralised critic: masked mean of the groups' Bi-LSTM outputs + every unit's state
        n = jnp.maximum(mask.sum(), 1)
        pooled = jnp.where(mask[:, None], h, 0.0).sum(0) / n
        if self.critic_units == "pooled":
            v = jnp.concatenate([pooled, pool_units(obs.units, self.n_allies, c.critic[0])])
        else:
            v = jnp.concatenate([pooled, obs.units.reshape(-1)])
        if obs.time_left is not None:
            v = jnp.concatenate([v, jnp.reshape(obs.time_left, (1,)).astype(v.dtype)])
        for width in c.critic:
            v = nn.relu(nn.Dense(width)(v))
        value = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))(v)[0]
        if self.n_choices:  # the army's own action: which type weight the next grouping uses
            choice = nn.Dense(self.n_choices, kernel_init=nn.initializers.orthogonal(0.01), name="choice")(pooled)
            return (logits, choice), value
        return logits, value


def pool_units(units: jnp.ndarray, n_allies: int | None, width: int) -> jnp.ndarray:
    """[U, F] unit states -> [2 width + 2]: one Dense + relu shared by every unit (one set of
    weights per side), the masked mean of it over the living allies and over the living enemies,
    then each side's living count / 50. Column 3 of a unit's state is its alive flag. Nothing here
    depends on U, so the critic reads any army size."""
    if n_allies is None:
        raise ValueError("ActorCritic(critic_units='pooled') needs n_allies (the allies' rows of obs.units)")
    out = []
    for side, rows in (("allies", units[:n_allies]), ("enemies", units[n_allies:])):
        alive = rows[:, 3] > 0
        e = nn.relu(nn.Dense(width, name=f"units_{side}")(rows))
        n = alive.sum()
        out.append(jnp.where(alive[:, None], e, 0.0).sum(0) / jnp.maximum(n, 1))
        out.append(jnp.reshape(n / 50.0, (1,)).astype(e.dtype))
    return jnp.concatenate(out)


def action_distribution(action_dim: int = 2, head: str = "tanh", action_bins: int = 5, n_choices: int = 0):
    """The per-group action distribution over the network's outputs: brax's tanh-Gaussian over
    2 `action_dim` outputs, or with the "discrete" head `action_dim` categoricals of `action_bins`
    values each (`agents.distributions.FactorizedCategorical`, also the "binned_normal" head's).
    With `n_choices` it is wrapped in `distributions.WithChoice` (the army's type-weight pick)."""
    from marl_cluster.brax_import import import_brax

    if head in CATEGORICAL_HEADS:
        base = FactorizedCategorical(action_dim, action_bins)
    else:
        base = import_brax("brax.training.distribution").NormalTanhDistribution(event_size=action_dim)
    return WithChoice(base, n_choices) if n_choices else base
