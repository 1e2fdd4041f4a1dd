"""What the policy sees: per-group local images, a global image, and a centralised unit vector.

Units are splatted bilinearly onto an R x R grid covering the whole map, each weighted by its
health fraction ((health + shield) / max), so an image sums exactly to the health mass it shows.
Splatting is separable: with per-unit hat weights wy [U, R] and wx [U, R] an image is
(wy * w)^T @ wx, one small matrix product, no scatter.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from marl_cluster.control.decompose import Groups


@struct.dataclass
class Observation:
    """One battle's observation. G groups, U units, R resolution, C global channels (2 or 3)."""

    local: jnp.ndarray  # [G, R, R, 1] each group's own members
    world: jnp.ndarray  # [R, R, C] allies, enemies (, terrain)
    mask: jnp.ndarray  # [G] bool, the group is alive (has members) and acts
    centers: jnp.ndarray  # [G, 2] group centres as fractions of the map size
    units: jnp.ndarray  # [U, 4] every unit's (x, y) as map fractions, health fraction, alive
    # [] float32 fraction of the episode's time limit still left (1 at the start, 0 at the limit),
    # only with EnvConfig.time_in_obs; None otherwise, so the pytree and the network are today's
    time_left: jnp.ndarray | None = None


def hat_weights(coord: jnp.ndarray, extent, resolution: int) -> jnp.ndarray:
    """[N, R] bilinear weights of each coordinate over R pixel centres; each row sums to 1
    (coordinates beyond the outermost pixel centres go to the edge pixel)."""
    u = jnp.clip(coord / extent * resolution - 0.5, 0.0, resolution - 1.0)
    return jnp.maximum(0.0, 1.0 - jnp.abs(u[:, None] - jnp.arange(resolution)[None, :]))


def splat(wy: jnp.ndarray, wx: jnp.ndarray, weight: jnp.ndarray) -> jnp.ndarray:
    """Images [M, R, R] from hat weights wy, wx [N, R] and per-image unit weights [N, M]."""
    n, r = wx.shape
    m = weight.shape[1]
    wyg = (weight[:, :, None] * wy[:, None, :]).reshape(n, m * r)  # [N, M*R]
    return (wyg.T @ wx).reshape(m, r, r)


def terrain_image(rects: np.ndarray, size, resolution: int, supersample: int = 4) -> np.ndarray:
    """[R, R] fraction of each pixel covered by terrain rectangles (host-side, computed once)."""
    w, h = float(size[0]), float(size[1])
    n = resolution * supersample
    xs = (np.arange(n) + 0.5) / n * w
    ys = (np.arange(n) + 0.5) / n * h
    gx, gy = np.meshgrid(xs, ys)
    cover = np.zeros_like(gx, dtype=bool)
    for x0, y0, x1, y1 in np.asarray(rects).reshape(-1, 4):
        cover |= (gx >= x0) & (gx <= x1) & (gy >= y0) & (gy <= y1)
    return cover.reshape(resolution, supersample, resolution, supersample).mean((1, 3)).astype(np.float32)


def time_left(tick: jnp.ndarray, time_limit: int) -> jnp.ndarray:
    """[] float32 fraction of `time_limit` ticks left after `tick` ticks, clipped to [0, 1]."""
    return jnp.clip(1.0 - jnp.asarray(tick, jnp.float32) / time_limit, 0.0, 1.0)


def health_fraction(health, shield, max_health, max_shield) -> jnp.ndarray:
    """[U] (health + shield) / (max health + max shield), 0 for the dead."""
    return (health + shield) / (max_health + max_shield)


def observe(
    pos: jnp.ndarray,
    frac: jnp.ndarray,
    groups: Groups,
    n_allies: int,
    size: jnp.ndarray,
    resolution: int,
    terrain: jnp.ndarray | None = None,
) -> Observation:
    """Rasterise one battle.

    pos: [U, 2] unit positions; frac: [U] health fractions (0 = dead); groups: the allies' groups;
    size: [2] map size; terrain: optional [R, R] image appended as a third global channel.
    """
    wx = hat_weights(pos[:, 0], size[0], resolution)
    wy = hat_weights(pos[:, 1], size[1], resolution)
    na = n_allies
    n_groups = groups.centers.shape[0]
    # allies splat into their group's image and the allies channel, enemies only into theirs:
    # two small products instead of one of all units into G + 2 images, which does half the work
    member = groups.labels[:, None] == jnp.arange(n_groups)[None, :]
    w_allies = jnp.concatenate([member.astype(jnp.float32), jnp.ones((na, 1), jnp.float32)], axis=1)
    allies = splat(wy[:na], wx[:na], w_allies * frac[:na, None])  # [G + 1, R, R]
    enemies = splat(wy[na:], wx[na:], frac[na:, None])[0]  # [R, R]
    local = allies[:n_groups, :, :, None]
    world = jnp.stack([allies[n_groups], enemies], axis=-1)
    if terrain is not None:
        world = jnp.concatenate([world, terrain[:, :, None]], axis=-1)
    units = jnp.concatenate([pos / size, frac[:, None], (frac > 0)[:, None].astype(jnp.float32)], axis=1)
    return Observation(local=local, world=world, mask=groups.alive, centers=groups.centers / size, units=units)
