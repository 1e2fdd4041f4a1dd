"""Ways to split the living allies into groups, behind one interface so the trainer swaps them by
name: `kmeans` (the paper's method), `kmeans_features` (K-means on position plus weighted unit
type and health, the paper's closing conjecture for mixed armies), `kmeans_learned` (the same, with
the type weight picked by the policy each decision: `env.ClusterEnv.cluster`), `independent`
(every ally its own group, the paper's baseline), `grid` (fixed rectangular sectors of the map,
as in Stanescu & Buro) and `army_grid` (rectangular sectors of the living allies' bounding box,
recomputed every decision).

Every decomposition maps (key, ally positions [A, 2], ally alive [A], previous groups, and for
`kmeans_features` the allies' weighted features [A, F]) to `Groups` with a fixed number G of
groups, so shapes stay static under jit.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from flax import struct

from marl_cluster.control import kmeans as km


@struct.dataclass
class Groups:
    """One battle's allied groups."""

    labels: jnp.ndarray  # [A] int32 group of each ally, -1 for the dead
    centers: jnp.ndarray  # [G, 2] float32 centre of each group (finite even when empty)
    alive: jnp.ndarray  # [G] bool, the group has living members


def grid_shape(k: int, size: tuple[float, float]) -> tuple[int, int]:
    """(columns, rows) with columns * rows == k whose cells are closest to square on the map."""
    w, h = size
    best = None
    for cols in range(1, k + 1):
        if k % cols:
            continue
        rows = k // cols
        cost = abs(math.log((w / cols) / (h / rows)))
        if best is None or cost < best[0]:
            best = (cost, cols, rows)
    return best[1], best[2]


def _member_centers(pos, labels, n_groups, fallback):
    """[G, 2] mean position of each group's members, `fallback` [G, 2] for empty groups."""
    onehot = labels[:, None] == jnp.arange(n_groups)[None, :]  # [A, G]
    n = onehot.sum(0)
    mean = (onehot[:, :, None] * pos[:, None, :]).sum(0) / jnp.maximum(n, 1)[:, None]
    return jnp.where((n > 0)[:, None], mean, fallback), n > 0


def independent(pos: jnp.ndarray, alive: jnp.ndarray) -> Groups:
    """Every ally is its own group (G = A)."""
    a = pos.shape[0]
    return Groups(labels=jnp.where(alive, jnp.arange(a, dtype=jnp.int32), -1), centers=pos, alive=alive)


def grid(pos: jnp.ndarray, alive: jnp.ndarray, k: int, size: jnp.ndarray, shape: tuple[int, int]) -> Groups:
    """Group by fixed map sectors: `shape` = (columns, rows), k = columns * rows, numbered row by
    row from the bottom left. A group's centre is its members' mean, or the sector's centre."""
    cols, rows = shape
    cx = jnp.clip(jnp.floor(pos[:, 0] / size[0] * cols), 0, cols - 1).astype(jnp.int32)
    cy = jnp.clip(jnp.floor(pos[:, 1] / size[1] * rows), 0, rows - 1).astype(jnp.int32)
    labels = jnp.where(alive, cy * cols + cx, -1)
    g = jnp.arange(k)
    cell_center = jnp.stack([(g % cols + 0.5) / cols * size[0], (g // cols + 0.5) / rows * size[1]], axis=1)
    centers, has = _member_centers(pos, labels, k, cell_center)
    return Groups(labels=labels, centers=centers, alive=has)


def factor_pairs(k: int) -> tuple[tuple[int, int], ...]:
    """Every (columns, rows) with columns * rows == k, fewest columns first."""
    return tuple((c, k // c) for c in range(1, k + 1) if k % c == 0)


def army_grid(pos: jnp.ndarray, alive: jnp.ndarray, k: int) -> Groups:
    """Group by sectors of the living allies' bounding box, recomputed at every decision.

    A fixed map grid leaves most of its sectors empty when the army fills a corner of the map (on
    hill 2 of 4 hold allies at the spawn). Here the box spans the living allies, so sectors are
    empty only where the army's shape leaves a hole in its box. The split (columns, rows), with
    columns * rows = k, is the one whose sectors are closest to square over the box at this
    decision; sectors are numbered row by row from the bottom left of the box. A group's centre is
    its members' mean, or its sector's centre when it has none.
    """
    big = jnp.float32(1e30)
    lo = jnp.where(alive[:, None], pos, big).min(0)
    hi = jnp.where(alive[:, None], pos, -big).max(0)
    any_alive = alive.any()
    lo = jnp.where(any_alive, lo, 0.0)
    extent = jnp.where(any_alive, jnp.maximum(hi - lo, 1e-3), 1.0)  # [2]
    shapes = factor_pairs(k)
    cost = jnp.stack([jnp.abs(jnp.log((extent[0] / c) / (extent[1] / r))) for c, r in shapes])
    pick = jnp.argmin(cost)  # ties: fewest columns
    cols = jnp.asarray([c for c, _ in shapes], jnp.float32)[pick]
    rows = jnp.asarray([r for _, r in shapes], jnp.float32)[pick]
    u = (pos - lo) / extent  # [A, 2] in [0, 1] for the living
    cx = jnp.clip(jnp.floor(u[:, 0] * cols), 0, cols - 1)
    cy = jnp.clip(jnp.floor(u[:, 1] * rows), 0, rows - 1)
    labels = jnp.where(alive, (cy * cols + cx).astype(jnp.int32), -1)
    g = jnp.arange(k, dtype=jnp.float32)
    gc, gr = jnp.mod(g, cols), jnp.floor(g / cols)
    cell_center = lo + jnp.stack([(gc + 0.5) / cols, (gr + 0.5) / rows], axis=1) * extent
    centers, has = _member_centers(pos, labels, k, cell_center)
    return Groups(labels=labels, centers=centers, alive=has)


def kmeans(key, pos, alive, k: int, iters: int, prev: Groups | None, n_init: int = 1) -> Groups:
    """K-means groups; warm-started from the previous decision's centres so that group i stays
    the same troop, or cold-started (best of `n_init` k-means++ seedings, groups ordered by angle)
    when `prev` is None."""
    c = km.kmeans(key, pos, alive, k, iters, None if prev is None else prev.centers, n_init)
    return Groups(labels=c.labels, centers=c.centers, alive=c.alive)


def kmeans_features(key, pos, alive, features, k: int, iters: int, prev: Groups | None, n_init: int = 1) -> Groups:
    """K-means on each ally's position and its `features` [A, F] (weighted already, in cells: a
    feature scaled by w puts two units that differ by 1 in it w cells apart), e.g. a unit-type
    one-hot and the health fraction (`env.ClusterEnv.cluster_features`).

    The groups' `centers` are their members' mean positions, as for `kmeans`. A warm start begins
    each group at its previous members' mean position and features as they are now (a `Groups`
    keeps positions only; a previous group whose members all died starts at the alive centroid
    and is re-seeded as an empty cluster would be), so group g stays the same troop. With F = 0 it
    is `kmeans`, except for that warm start.
    """
    points = jnp.concatenate([pos, features], axis=1)
    init = None
    if prev is not None:
        member = (prev.labels[:, None] == jnp.arange(k)[None, :]) & alive[:, None]  # [A, G]
        n = member.sum(0)
        mean = (member.T.astype(jnp.float32) @ jnp.where(alive[:, None], points, 0.0)) / jnp.maximum(n, 1)[:, None]
        init = jnp.where((n > 0)[:, None], mean, jnp.nan)
    c = km.kmeans(key, points, alive, k, iters, init, n_init)
    return Groups(labels=c.labels, centers=c.centers[:, :2], alive=c.alive)


def make_decompose(name: str, k: int, iters: int, size: tuple[float, float], n_init: int = 1):
    """A function `(key, pos [A,2], alive [A], prev: Groups | None, features=None) -> Groups` for
    `name` (`n_init`: k-means++ seedings of a cold start, kmeans and kmeans_features only;
    `features` [A, F]: what `kmeans_features` clusters on beside the positions, unused by the rest)."""
    if name == "kmeans":
        return lambda key, pos, alive, prev, features=None: kmeans(key, pos, alive, k, iters, prev, n_init)
    if name in ("kmeans_features", "kmeans_learned"):  # learned: the env weighs the features per decision
        def with_features(key, pos, alive, prev, features=None):
            if features is None:
                raise ValueError("kmeans_features needs the allies' features [A, F] (ClusterEnv.cluster_features)")
            return kmeans_features(key, pos, alive, features, k, iters, prev, n_init)
        return with_features
    if name == "independent":
        return lambda key, pos, alive, prev, features=None: independent(pos, alive)
    if name == "grid":
        shape = grid_shape(k, size)
        size_arr = jnp.asarray(size, jnp.float32)
        return lambda key, pos, alive, prev, features=None: grid(pos, alive, k, size_arr, shape)
    if name == "army_grid":
        return lambda key, pos, alive, prev, features=None: army_grid(pos, alive, k)
    raise ValueError(f"decomposition {name!r} is unknown; allowed: 'kmeans', 'kmeans_features', 'kmeans_learned', "
                     "'independent', 'grid', 'army_grid'")


