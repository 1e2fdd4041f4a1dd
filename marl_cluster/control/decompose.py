"""Ways to split the living allies into groups, behind one interface so the trainer swaps them by
name: `kmeans` (the paper's method), `independent` (every ally its own group, the paper's
baseline) and `grid` (fixed rectangular sectors of the map, as in Stanescu & Buro).

Every decomposition maps (key, ally positions [A, 2], ally alive [A], previous groups) to `Groups`
with a fixed number G of groups, so shapes stay static under jit.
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


def kmeans(key, pos, alive, k: int, iters: int, prev: Groups | None, n_init: int = 1) -> Groups:
    """K-means groups; warm-started from the previous decision's centres so that group i stays
    the same troop, or cold-started (best of `n_init` k-means++ seedings, groups ordered by angle)
    when `prev` is None."""
    c = km.kmeans(key, pos, alive, k, iters, None if prev is None else prev.centers, n_init)
    return Groups(labels=c.labels, centers=c.centers, alive=c.alive)


def make_decompose(name: str, k: int, iters: int, size: tuple[float, float], n_init: int = 1):
    """A function `(key, pos [A,2], alive [A], prev: Groups | None) -> Groups` for `name`
    (`n_init`: k-means++ seedings of a cold start, kmeans only)."""
    if name == "kmeans":
        return lambda key, pos, alive, prev: kmeans(key, pos, alive, k, iters, prev, n_init)
    if name == "independent":
        return lambda key, pos, alive, prev: independent(pos, alive)
    if name == "grid":
        shape = grid_shape(k, size)
        size_arr = jnp.asarray(size, jnp.float32)
        return lambda key, pos, alive, prev: grid(pos, alive, k, size_arr, shape)
    raise ValueError(f"decomposition {name!r} is unknown; allowed: 'kmeans', 'independent', 'grid'")


