"""Tried and dropped (docs/performance.md, "The LSTM's input product out of its loop"): the
actor-critic (`fast`, hill's channels, discrete head) with today's `_MaskedLSTM` (flax's
OptimizedLSTMCell in an nn.scan) against a variant that takes the input's product x @ W_i out of
the loop (one [G, F] @ [F, 4H] product before a lax.scan of h @ W_h), the same parameters and
outputs. Forward and gradient of a loss over logits and values, alternating rounds in one process:

    PYTHONPATH=. python docs/results/benchmarks/lstm_input_product_2026-12-19.py [ROUNDS]
"""
import statistics
import sys
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax.linen.recurrent import DenseParams

from marl_cluster.agents import networks
from marl_cluster.config import PRESETS
from marl_cluster.control.observe import Observation

TODAY = networks._MaskedLSTM


class _LSTMWeights(nn.Module):  # OptimizedLSTMCell's parameters under its names and initialisers
    features: int

    @nn.compact
    def __call__(self, x_row, h_row):
        wi, wh, bh = [], [], []
        for gate in "ifgo":
            wi.append(DenseParams(self.features, use_bias=False, name=f"i{gate}")(x_row)[0])
            k, b = DenseParams(self.features, use_bias=True, kernel_init=nn.initializers.orthogonal(),
                               name=f"h{gate}")(h_row)
            wh.append(k)
            bh.append(b)
        return jnp.concatenate(wi, -1), jnp.concatenate(wh, -1), jnp.concatenate(bh, -1)


class _MaskedLSTM(nn.Module):  # the variant, under today's class name (flax names modules by class)
    hidden: int
    reverse: bool = False

    @nn.compact
    def __call__(self, x, mask):
        h0 = jnp.zeros((self.hidden,), x.dtype)
        wi, wh, bh = _LSTMWeights(self.hidden, name="OptimizedLSTMCell_0")(x[0], h0)
        xi = x @ wi

        def step(carry, inp):
            c, h = carry
            xt, mt = inp
            i, f, g, o = jnp.split((h @ wh + bh) + xt, 4, axis=-1)
            new_c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
            new_h = jax.nn.sigmoid(o) * jnp.tanh(new_c)
            return (jnp.where(mt, new_c, c), jnp.where(mt, new_h, h)), jnp.where(mt, new_h, 0.0)

        return jax.lax.scan(step, (h0, h0), (xi, mask), reverse=self.reverse)[1]


def obs_batch(n, g, r=32, u=93):
    k = jax.random.split(jax.random.PRNGKey(0), 5)
    return Observation(local=jax.random.uniform(k[0], (n, g, r, r, 1)), world=jax.random.uniform(k[1], (n, r, r, 3)),
                       mask=jax.random.uniform(k[2], (n, g)) < 0.9, centers=jax.random.uniform(k[3], (n, g, 2)),
                       units=jax.random.uniform(k[4], (n, u, 4)))


def build(g, n, lstm):
    networks._MaskedLSTM = lstm
    net = networks.ActorCritic(PRESETS["fast"], head="discrete")
    obs = obs_batch(n, g)
    params = net.init(jax.random.PRNGKey(1), jax.tree.map(lambda a: a[0], obs))

    def loss(p):
        lo, v = jax.vmap(lambda o: net.apply(p, o))(obs)
        return (lo ** 2).mean() + (v ** 2).mean()

    fwd = jax.jit(lambda p: jax.vmap(lambda o: net.apply(p, o))(obs))
    grad = jax.jit(jax.grad(loss))
    jax.block_until_ready(fwd(params))
    jax.block_until_ready(grad(params))
    return params, fwd, grad


def timed(f, p, reps=3):
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(f(p))
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


if __name__ == "__main__":
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    for g, n in ((45, 256), (4, 1024)):
        built = {"today": build(g, n, TODAY), "variant": build(g, n, _MaskedLSTM)}
        p0 = built["today"][0]
        diff = float(jnp.abs(built["today"][1](p0)[0] - built["variant"][1](p0)[0]).max())
        print(f"G={g} battles={n}: same parameter tree, max |logits today - variant| {diff:.1e}", flush=True)
        res = {v: {"fwd": [], "grad": []} for v in built}
        for r in range(rounds):
            for v in (("today", "variant") if r % 2 == 0 else ("variant", "today")):
                p, fwd, grad = built[v]
                res[v]["fwd"].append(timed(fwd, p))
                res[v]["grad"].append(timed(grad, p))
        for kind in ("fwd", "grad"):
            a, b = res["today"][kind], res["variant"][kind]
            print(f"G={g} battles={n} {kind}: today {[round(x * 1e3) for x in a]} ms, variant "
                  f"{[round(x * 1e3) for x in b]} ms, speed of the variant "
                  f"{statistics.median([x / y for x, y in zip(a, b)]):.2f}x", flush=True)
