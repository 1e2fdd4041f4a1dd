"""Issue 15: the collision pass over each unordered pair once, against today's pass (tried, dropped).

The pushes are symmetric (unit i is pushed from j as j from i) and the distances are, so a pass
that visits each unordered pair once should do about 0.6x the arithmetic of today's [U, U] pass.
This variant lays the pairs out as circulant shifts: row r of a [K, U] array (K = U // 2) pairs
unit i with unit (i + r + 1) % U, which meets every unordered pair once (for an even U the last
shift meets each twice and keeps half). Unit i's sums are then column sums; unit j's are the same
arrays skewed back by r + 1 a row, a reshape of the rows laid end to end. It returns today's
positions to float rounding (checked below for U = 2, 3, 7, 90, 91).

    XLA_FLAGS=--xla_cpu_multi_thread_eigen=false python docs/results/benchmarks/collide_symmetric_2026-12-25.py

times both, jitted and vmapped over 128 battles of 90 units, 200 calls a round, 5 rounds in
alternating order. Output: collide_symmetric_2026-12-25.txt.
"""
import time

import jax
import jax.numpy as jnp


def circ(v, k):
    """[K, U]: row r is v shifted by r + 1: M[r, i] = v[(i + r + 1) % U]."""
    u = v.shape[0]
    f = jnp.tile(v, k + 2)
    return f[1:1 + k * (u + 1)].reshape(k, u + 1)[:, :u]


def skew_sum(a):
    """[U]: S[j] = sum_r a[r, (j - r - 1) % U] for a [K, U]."""
    k, u = a.shape
    f = jnp.concatenate([a, a], axis=1).reshape(-1)
    f = jnp.concatenate([f, jnp.zeros((u,), a.dtype)])
    b = f[u - 1:u - 1 + k * (2 * u - 1)].reshape(k, 2 * u - 1)[:, :u]
    return b.sum(0)


def collide_sym(x, y, mx, my, r, step, chased, barrier=True):
    n = x.shape[0]
    k = n // 2
    iu = jnp.arange(n)
    jx = x + iu.astype(jnp.float32) * 1e-5
    side = jnp.stack([jx, y, r, mx, my, step, chased.astype(jnp.float32), iu.astype(jnp.float32)])
    cj = jax.vmap(lambda v: circ(v, k))(side)  # [8, K, U]
    if barrier:
        cj = jax.lax.optimization_barrier(cj)
    xj, yj, rj, mxj, myj, stj, chj, jidx = cj
    cx, cy = xj - jx[None], yj - y[None]  # p_j - p_i
    d2 = jnp.maximum(cx * cx + cy * cy, 1e-12)
    d = jnp.sqrt(d2)
    rr = r[None] + rj
    valid = jnp.ones((k, n), bool)
    if n % 2 == 0:  # the shift n/2 meets each pair twice: keep it for i < n/2 only
        valid = valid.at[k - 1].set(iu < k)
    push = jnp.where(valid, jnp.maximum(rr - d, 0.0) / d, 0.0)
    close = valid & (d < rr + step[None] + stj)
    inv = 1.0 / d2
    ti = mx[None] * cx + my[None] * cy  # m_i . (p_j - p_i)
    tj = -(mxj * cx + myj * cy)  # m_j . (p_i - p_j)
    bi = jnp.where(close & (ti > 0.0) & (chased[None].astype(jnp.float32) != jidx), ti * inv, 0.0)
    bj = jnp.where(close & (tj > 0.0) & (chj != iu[None].astype(jnp.float32)), tj * inv, 0.0)
    pcx, pcy = push * cx, push * cy
    away_x = skew_sum(pcx) - pcx.sum(0)
    away_y = skew_sum(pcy) - pcy.sum(0)
    along_x = (bi * cx).sum(0) - skew_sum(bj * cx)
    along_y = (bi * cy).sum(0) - skew_sum(bj * cy)
    nmx, nmy = mx - along_x, my - along_y
    keep = nmx * mx + nmy * my > 0.0
    return (x + jnp.where(keep, nmx, 0.0) + 0.5 * away_x,
            y + jnp.where(keep, nmy, 0.0) + 0.5 * away_y)


def inputs(key, n, b):
    """b battles of n units crowded into an 8 x 8 square, a tenth dead, a third chasing."""
    ks = jax.random.split(key, 6)
    x = jax.random.uniform(ks[0], (b, n), minval=0, maxval=8.0)
    y = jax.random.uniform(ks[1], (b, n), minval=0, maxval=8.0)
    mx = jax.random.normal(ks[2], (b, n)) * 0.2
    my = jax.random.normal(ks[3], (b, n)) * 0.2
    r = jnp.where(jax.random.uniform(ks[4], (b, n)) < 0.9, 0.625, -1e3)
    step = jnp.full((b, n), 0.26)
    chased = jnp.where(jax.random.uniform(ks[5], (b, n)) < 0.3, jax.random.randint(ks[5], (b, n), 0, n), -1)
    return x, y, mx, my, r, step, chased


if __name__ == "__main__":
    from marl_cluster.sim.physics import _collide

    for n in (2, 3, 7, 90, 91):
        args = inputs(jax.random.PRNGKey(n), n, 16)
        a = jax.jit(jax.vmap(_collide))(*args)
        s = jax.jit(jax.vmap(collide_sym))(*args)
        print(f"U = {n}: largest difference in x, y:", [float(jnp.abs(p - q).max()) for p, q in zip(a, s)])
    args = inputs(jax.random.PRNGKey(0), 90, 128)
    fns = {"today": jax.jit(jax.vmap(_collide)), "symmetric": jax.jit(jax.vmap(collide_sym)),
           "symmetric, no barrier": jax.jit(jax.vmap(lambda *a: collide_sym(*a, barrier=False)))}
    for f in fns.values():
        jax.block_until_ready(f(*args))
    for rnd in range(5):
        us = {}
        for name in (list(fns) if rnd % 2 == 0 else list(fns)[::-1]):
            t = time.perf_counter()
            for _ in range(200):
                out = fns[name](*args)
            jax.block_until_ready(out)
            us[name] = (time.perf_counter() - t) / 200 * 1e6
        print(f"round {rnd}: us a call", {k: round(v) for k, v in us.items()},
              "speed of the symmetric pass:", round(us["today"] / us["symmetric"], 2),
              round(us["today"] / us["symmetric, no barrier"], 2))
