"""Fixed-iteration, masked, warm-startable K-means on unit positions (the paper's grouping step), or
on positions with more features after them (`control.decompose.kmeans_features`).

One battle's army: `points` [N, D] float32, D >= 2, the first two columns the positions (D = 2 for
the paper's K-means), `mask` [N] bool (False for dead units). The
function is pure and shape-static (`k`, `iters` are Python ints), so it jits, vmaps over battles and
runs inside `lax.scan`; a decision clusters every battle's alive allies in one compiled program.

Algorithm: `iters` Lloyd iterations (assign every alive point to its nearest center, then move each
center to the mean of its points), then one last assignment so `labels` and `inertia` belong to the
returned centers.

Empty clusters. After each assignment, if some cluster got no point and there are more alive points
than non-empty clusters, the lowest-index empty cluster is re-seeded at the alive point farthest from
its assigned center (first on ties; the point leaves its old cluster). That is deterministic, and one
per assignment, so up to `iters + 1` clusters can come back in one call; one per assignment costs a
max-reduction where several at once would need a top-k on every step, paid by every battle under
vmap. A cluster still empty at the end is reported with `alive` False and its center set to the
centroid of the alive points (the origin when no point is alive): a finite point inside the points'
convex hull, which takes no point from the singleton clusters that remain when points are few.

Group order. On a cold start (`init_centers` None, k-means++ from `key`) the clusters are put in a
canonical order: alive clusters by the angle `atan2` of their center's first two coordinates (the
position) around the alive centroid's,
ascending from -pi (counter-clockwise starting west), then the empty ones; labels follow. On a warm
start the order of `init_centers` is kept, so group g stays the same troop from one decision to the
next.

Masked points may hold anything (NaN, inf): they are replaced with `jnp.where` before any arithmetic,
so nothing of theirs reaches the result. `check_points` validates concrete inputs outside jit.
"""

from __future__ import annotations

import functools
import operator

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class Clusters:
    """K-means result for one battle (add a leading [B] axis when vmapped)."""

    labels: jnp.ndarray  # [N] int32 cluster of each point, -1 for masked-out points
    centers: jnp.ndarray  # [k, D] float32
    alive: jnp.ndarray  # [k] bool, the cluster has at least one point
    inertia: jnp.ndarray  # [] float32, sum of squared distances of unmasked points to their center


@struct.dataclass
class _Assignment:
    """One assignment step (after the re-seed) of one battle."""

    labels: jnp.ndarray  # [N] int32 nearest center (garbage where masked)
    counts: jnp.ndarray  # [k] int32 points per cluster
    sums: tuple  # D x [k] float32 sum of the members' coordinate d
    centers: tuple  # D x [k] float32 centers, a re-seeded one moved onto its point
    inertia: jnp.ndarray  # [] float32 sum of squared distances of alive points to centers[labels]


def _check_static(**values: int) -> None:
    """Raise ValueError unless every named static argument is a Python int >= 1."""
    for name, v in values.items():
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be a Python int >= 1 (a static shape), got {v!r}")


def _check_shapes(points, mask) -> None:
    """Raise ValueError unless points is [N, D >= 2] and mask is [N] (works on tracers: shapes are
    static)."""
    if points.ndim != 2 or points.shape[1] < 2:
        raise ValueError(f"points must have shape [N, D] with D >= 2 (positions first), got {tuple(points.shape)}")
    if mask.shape != (points.shape[0],):
        raise ValueError(f"mask must have shape [N] = ({points.shape[0]},), got {tuple(mask.shape)}")


def check_points(points, mask) -> None:
    """Host-side validation of concrete inputs (call outside jit): shapes, and every unmasked point
    finite. Masked-out points are not checked: they may hold anything."""
    points, mask = np.asarray(points), np.asarray(mask)
    _check_shapes(points, mask)
    bad = mask.astype(bool) & ~np.isfinite(points).all(axis=1)
    if bad.any():
        idx = np.flatnonzero(bad)
        raise ValueError(
            f"points has {idx.size} non-finite unmasked point(s), first at index {idx[0]}: "
            f"{points[idx[0]].tolist()}; mask such points out or fix them"
        )


def _prepare(points, mask):
    """Split into D coordinate planes ([N] each, masked points zeroed) and the [N] bool mask.

    The coordinates are kept apart because [N] planes vectorise along N on a CPU; a trailing axis
    of size 2 does not.
    """
    m = jnp.asarray(mask).astype(bool)
    p = jnp.asarray(points, jnp.float32)
    return tuple(jnp.where(m, p[:, d], 0.0) for d in range(p.shape[1])), m


def _sq_dist(planes, centers) -> jnp.ndarray:
    """Squared distance of every point to one center: sum over d of (planes[d] - centers[d])**2,
    added in coordinate order (a plain sum would add a zero first, which XLA keeps)."""
    return functools.reduce(operator.add, [(p - c) ** 2 for p, c in zip(planes, centers)])


def _centroid(planes, m):
    """Mean of the alive points (D x []); the origin when none is alive."""
    n = jnp.maximum(m.sum(), 1).astype(jnp.float32)
    return tuple(p.sum() / n for p in planes)  # masked points are already zero


def _sample(w, u):
    """Inverse-CDF draws from weights w [N] >= 0 (not all zero) for uniforms u [T]: [T] indices, each
    of positive weight.

    Two levels, blocks of about sqrt(N): a cumulative sum over all N is the slow part of k-means++ on
    XLA CPU, and two short ones are much cheaper (docs/performance.md).
    """
    n = w.shape[0]
    bs = int(np.ceil(np.sqrt(n)))
    nb = -(-n // bs)
    blocks = jnp.pad(w, (0, nb * bs - n)).reshape(nb, bs)
    bcs = jnp.cumsum(blocks.sum(axis=1))  # [nb] inclusive
    # Keep every draw strictly below the total, so the chosen block has positive weight.
    t = jnp.minimum(u * bcs[-1], jnp.nextafter(bcs[-1], 0.0))  # [T]
    b = jnp.minimum(jnp.sum(bcs[None, :] <= t[:, None], axis=1), nb - 1)
    before = jnp.where(b > 0, bcs[jnp.maximum(b - 1, 0)], 0.0)  # <= t by the choice of b
    rows = blocks[b]  # [T, bs]
    rcs = before[:, None] + jnp.cumsum(rows, axis=1)
    # Rounding may leave the row's last sum at or below t: fall back to the row's last positive weight.
    ids = jnp.arange(bs)
    last = jnp.max(jnp.where(rows > 0, ids[None, :], 0), axis=1)
    within = jnp.minimum(jnp.sum(rcs <= t[:, None], axis=1), last)
    return jnp.minimum(b * bs + within, n - 1)


def kmeans_pp_init(key, points, mask, k: int, n_trials: int | None = None) -> jnp.ndarray:
    """Greedy k-means++ seeding: [k, D] centers chosen among the alive points.

    Each step draws `n_trials` candidates (default 2 + ln k, as scikit-learn does), each with
    probability proportional to its squared distance to the nearest center so far, and keeps the one
    that lowers the total squared distance most; `n_trials=1` is plain k-means++. Draws are uniform
    for the first center, and again once every alive point coincides with a center (fewer alive
    points than k, which leaves duplicate centers). With no alive point every center is the origin.
    """
    _check_static(k=k)
    trials = 2 + int(np.log(k)) if n_trials is None else n_trials
    _check_static(n_trials=trials)
    _check_shapes(points, mask)
    planes, m = _prepare(points, mask)
    u = jax.random.uniform(key, (k, trials))
    uniform = m.astype(jnp.float32)

    def body(j, carry):
        cs, d2 = carry
        total = d2.sum()
        w = jnp.where(jnp.isfinite(total) & (total > 0), d2, uniform)
        cand = _sample(w, u[j])  # [trials] point indices
        qs = tuple(p[cand] for p in planes)
        dq = _sq_dist([p[None, :] for p in planes], [q[:, None] for q in qs])  # [trials, N]
        new = jnp.where(m[None, :], jnp.minimum(d2[None, :], dq), 0.0)
        best = jnp.argmin(new.sum(axis=1))  # over a handful of trials: argmin is fine here
        return tuple(c.at[j].set(q[best]) for c, q in zip(cs, qs)), new[best]

    zeros = tuple(jnp.zeros(k, jnp.float32) for _ in planes)
    # An infinite distance before the first center makes the first draw uniform and its score finite.
    d2 = jnp.where(m, jnp.inf, 0.0)
    cs, _ = jax.lax.fori_loop(0, k, body, (zeros, d2))
    return jnp.stack(cs, axis=1)


def _assign(planes, m, cs):
    """Nearest center of every alive point, then re-seed at most one empty cluster.

    Returns an `_Assignment`; its labels are garbage where masked. The re-seed: when some cluster
    got no point and there are more alive points than non-empty clusters, the lowest-index empty
    cluster takes the alive point farthest from its center (first such point on ties).
    """
    k, n, dims = cs[0].shape[0], planes[0].shape[0], len(planes)
    # A running minimum over the k centers (unrolled, k is static) never builds the [k, N] distance
    # plane, and XLA CPU vectorises it where it does not an argmin over [k, N] or a min + equality
    # reduction over it (docs/performance.md). Strict `<` keeps the first index among equal minima.
    dmin = _sq_dist(planes, [c[0] for c in cs])
    labels = jnp.zeros(n, jnp.int32)
    for j in range(1, k):
        d = _sq_dist(planes, [c[j] for c in cs])
        closer = d < dmin
        dmin, labels = jnp.where(closer, d, dmin), jnp.where(closer, j, labels)
    # Per-cluster sums as one scatter-add of N rows: far cheaper on XLA CPU than masked [k, N]
    # reductions along N or a one-hot matrix product.
    rows = jnp.stack([jnp.ones_like(planes[0]), *planes], axis=1)  # [N, 1 + D]
    sums = jnp.zeros((k, 1 + dims), jnp.float32).at[jnp.where(m, labels, k)].add(rows, mode="drop")
    counts, ss = sums[:, 0].astype(jnp.int32), tuple(sums[:, 1 + d] for d in range(dims))

    empty = counts == 0
    take = empty.any() & (m.sum() > k - empty.sum())
    ids = jnp.arange(k)
    dst = jnp.where(empty, ids, k).min()  # lowest-index empty cluster
    # Farthest alive point via max + equality (argmax's (value, index) reduction along N is slower).
    score = jnp.where(m, dmin, -1.0)
    src = jnp.where(score == score.max(), jnp.arange(n), n).min()
    src = jnp.minimum(src, n - 1)
    qs, donor = tuple(p[src] for p in planes), labels[src]
    to, frm = take & (ids == dst), take & (ids == donor)
    counts = counts + to - frm
    ss = tuple(jnp.where(to, q, jnp.where(frm, s_ - q, s_)) for s_, q in zip(ss, qs))
    labels = jnp.where(take & (jnp.arange(n) == src), dst, labels)
    # The taken point sits on its new center, so its squared distance drops to zero.
    inertia = jnp.where(m, dmin, 0.0).sum() - jnp.where(take, dmin[src], 0.0)
    return _Assignment(labels=labels, counts=counts, sums=ss,
                       centers=tuple(jnp.where(to, q, c) for c, q in zip(cs, qs)), inertia=inertia)


def kmeans(key, points, mask, k: int, iters: int, init_centers=None, n_init: int = 1) -> Clusters:
    """Cluster the alive points of one battle into k groups with `iters` Lloyd iterations.

    Args:
      key: PRNG key for k-means++ seeding (unused on a warm start).
      points: [N, D] positions (D = 2), or positions then features; masked-out rows may hold
        anything.
      mask: [N] bool, True for points that take part (alive units).
      k, iters: static Python ints >= 1.
      init_centers: optional [k, D] warm start (e.g. the previous decision's centers); its order is
        kept. Non-finite rows are replaced by the alive centroid.
      n_init: static int >= 1, cold starts only: run that many k-means++ seedings side by side
        and keep the lowest inertia (what "best of n" standard K-means does).
    Returns:
      Clusters with labels [N], centers [k, D], alive [k], inertia [].
    """
    _check_static(k=k, iters=iters, n_init=n_init)
    _check_shapes(points, mask)
    planes, m = _prepare(points, mask)
    g = _centroid(planes, m)
    dims = len(planes)
    if init_centers is None:
        if n_init == 1:  # `key` itself, so one seeding draws what it always drew
            c0 = kmeans_pp_init(key, points, mask, k)[None]
        else:
            c0 = jax.vmap(lambda kk: kmeans_pp_init(kk, points, mask, k))(jax.random.split(key, n_init))
    else:
        c0 = jnp.asarray(init_centers, jnp.float32)
        if c0.shape != (k, dims):
            raise ValueError(f"init_centers must have shape [k, D] = ({k}, {dims}), got {tuple(c0.shape)}")
        c0 = jnp.where(jnp.isfinite(c0).all(axis=1, keepdims=True), c0, jnp.stack(g))[None]

    def lloyd(_, cs):
        a = _assign(planes, m, cs)
        # A cluster left empty (nothing to re-seed it with) keeps its center until the end.
        nz = jnp.maximum(a.counts, 1).astype(jnp.float32)
        return tuple(jnp.where(a.counts > 0, s_ / nz, c) for s_, c in zip(a.sums, a.centers))

    def run(c):
        cs = jax.lax.fori_loop(0, iters, lloyd, tuple(c[:, d] for d in range(dims)))
        return _assign(planes, m, cs)

    if c0.shape[0] == 1:
        a = run(c0[0])
    else:
        runs = jax.vmap(run)(c0)
        a = jax.tree_util.tree_map(lambda x: x[jnp.argmin(runs.inertia)], runs)
    alive = a.counts > 0
    cs = [jnp.where(alive, c, gc) for c, gc in zip(a.centers, g)]
    labels = jnp.where(m, a.labels, -1)

    if init_centers is None:
        angle = jnp.where(alive, jnp.arctan2(cs[1] - g[1], cs[0] - g[0]), jnp.inf)
        order = jnp.argsort(angle, stable=True)  # new group i is old group order[i]
        rank = jnp.argsort(order)  # old group g becomes new group rank[g]
        cs, alive = [c[order] for c in cs], alive[order]
        labels = jnp.where(labels >= 0, rank[jnp.maximum(labels, 0)], -1)

    return Clusters(labels=labels.astype(jnp.int32), centers=jnp.stack(cs, axis=1), alive=alive,
                    inertia=jnp.maximum(a.inertia, 0.0))
