"""Impassable terrain as axis-aligned rectangles, and the push-out that keeps units out of it.

A unit (a disc of radius r) may not overlap a rectangle, so each rectangle is inflated by the
unit's radius and the unit's centre is kept outside the inflated box. A unit that ends a tick
inside is put back on the side it came from (so it slides along walls and can never tunnel
through), which needs the per-tick displacement to stay below the wall's thickness: `maps.py`
checks that every rectangle is at least `MIN_THICKNESS` thick.
"""

from __future__ import annotations

import jax.numpy as jnp

MIN_THICKNESS = 1.0  # cells; a unit moves at most ~0.26 per tick plus collision pushes


def inside(pos: jnp.ndarray, radius: jnp.ndarray, rects: jnp.ndarray) -> jnp.ndarray:
    """[U] bool: the unit's disc overlaps some rectangle (strictly, so touching an edge is fine).

    pos: [U, 2], radius: [U], rects: [R, 4] as (x0, y0, x1, y1).
    """
    if rects.shape[0] == 0:
        return jnp.zeros(pos.shape[0], bool)
    x, y, r = pos[:, 0:1], pos[:, 1:2], radius[:, None]
    x0, y0, x1, y1 = (rects[None, :, i] for i in range(4))
    hit = (x > x0 - r) & (x < x1 + r) & (y > y0 - r) & (y < y1 + r)
    return hit.any(axis=1)


def push_out(
    old: jnp.ndarray, new: jnp.ndarray, radius: jnp.ndarray, rects: jnp.ndarray
) -> jnp.ndarray:
    """Move every centre in `new` out of every inflated rectangle, towards the side of `old`.

    old, new: [U, 2] centres at the start and end of the tick; radius: [U]; rects: [R, 4].
    Returns [U, 2]. See `push_out_xy`.
    """
    x, y = push_out_xy(old[:, 0], old[:, 1], new[:, 0], new[:, 1], radius, rects)
    return jnp.stack([x, y], axis=1)


def push_out_xy(ox, oy, x, y, radius, rects):
    """`push_out` on separate coordinate arrays (all [U]); returns the new (x, y).

    `old` is assumed outside (an invariant of the simulator); if it is not, the unit leaves by
    the nearest side.
    """
    for i in range(rects.shape[0]):  # R is a small static number
        x0, y0 = rects[i, 0] - radius, rects[i, 1] - radius
        x1, y1 = rects[i, 2] + radius, rects[i, 3] + radius
        is_in = (x > x0) & (x < x1) & (y > y0) & (y < y1)
        # distance to push to each side, and whether the unit came from that side
        pens = jnp.stack([x - x0, x1 - x, y - y0, y1 - y])  # [4, U]
        came = jnp.stack([ox <= x0, ox >= x1, oy <= y0, oy >= y1])
        came = jnp.where(came.any(axis=0, keepdims=True), came, True)
        side = jnp.argmin(jnp.where(came, pens, jnp.inf), axis=0)
        x = jnp.where(is_in & (side == 0), x0, jnp.where(is_in & (side == 1), x1, x))
        y = jnp.where(is_in & (side == 2), y0, jnp.where(is_in & (side == 3), y1, y))
    return x, y
