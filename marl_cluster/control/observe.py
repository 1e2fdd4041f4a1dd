"""What the policy sees: per-group local images, a global image, and a centralised unit vector.

Units are splatted bilinearly onto an R x R grid covering the whole map, each weighted by its
health fraction ((health + shield) / max), so an image sums exactly to the health mass it shows.

Unit types (mixed armies, issue 17) get a channel each: with `Ta` ally types and `Te` enemy types
on the map, a group's image has `Ta` channels (its members' health mass per type) and the global
image `Ta + Te` (+ terrain). Per-type health mass rather than one channel per type class (melee,
armored, ...) because it is what the policy needs to tell a group of Zealots from one of Stalkers
with no hand-made classing, and it is the same pixels as today's when every unit is one type
(`Ta = Te = 1`), so the Stalker maps' networks and parameter trees are unchanged. The per-unit
vector gets a one-hot of the unit's type when the map has more than one.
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
    """One battle's observation. G groups, U units, R resolution, Ta / Te / T ally / enemy / all
    unit types on the map (1 / 1 / 1 on the Stalker maps), C = Ta + Te (+ 1 terrain) global channels."""

    local: jnp.ndarray  # [G, R, R, Ta] each group's own members, a channel per ally type
    world: jnp.ndarray  # [R, R, C] allies by type, enemies by type (, terrain)
    mask: jnp.ndarray  # [G] bool, the group is alive (has members) and acts
    centers: jnp.ndarray  # [G, 2] group centres as fractions of the map size
    # [U, 4] every unit's (x, y) as map fractions, health fraction, alive; [U, 4 + T] with a type
    # one-hot after them when the map has T > 1 types
    units: jnp.ndarray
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
    unit_type: np.ndarray | None = None,
) -> Observation:
    """Rasterise one battle.

    pos: [U, 2] unit positions; frac: [U] health fractions (0 = dead); groups: the allies' groups;
    size: [2] map size; terrain: optional [R, R] image appended as the last global channel;
    unit_type: optional static [U] int index of each unit's type among the map's T types (None:
    one type), which gives the images a channel per type on each side and `units` a type one-hot.
    """
    wx = hat_weights(pos[:, 0], size[0], resolution)
    wy = hat_weights(pos[:, 1], size[1], resolution)
    na = n_allies
    n_groups = groups.centers.shape[0]
    types = np.zeros(pos.shape[0], np.int32) if unit_type is None else np.asarray(unit_type)
    # each side's channels are its own types, in order of first appearance
    a_types, e_types = np.unique(types[:na]), np.unique(types[na:])
    ta = len(a_types)
    a_hot = jnp.asarray(types[:na, None] == a_types[None, :], jnp.float32)  # [A, Ta]
    e_hot = jnp.asarray(types[na:, None] == e_types[None, :], jnp.float32)  # [E, Te]
    # allies splat into their group's image and the allies channels, enemies only into theirs:
    # two small products instead of one of all units into G + 2 images, which does half the work
    member = (groups.labels[:, None] == jnp.arange(n_groups)[None, :]).astype(jnp.float32)  # [A, G]
    by_type = member if ta == 1 else (member[:, :, None] * a_hot[:, None, :]).reshape(na, n_groups * ta)
    w_allies = jnp.concatenate([by_type, a_hot], axis=1)  # [A, G * Ta + Ta], group-major
    allies = splat(wy[:na], wx[:na], w_allies * frac[:na, None])  # [G * Ta + Ta, R, R]
    enemies = splat(wy[na:], wx[na:], e_hot * frac[na:, None])  # [Te, R, R]
    r = resolution
    local = allies[: n_groups * ta].reshape(n_groups, ta, r, r).transpose(0, 2, 3, 1)
    world = jnp.concatenate([allies[n_groups * ta:], enemies], axis=0).transpose(1, 2, 0)
    if terrain is not None:
        world = jnp.concatenate([world, terrain[:, :, None]], axis=-1)
    units = jnp.concatenate([pos / size, frac[:, None], (frac > 0)[:, None].astype(jnp.float32)], axis=1)
    n_types = int(types.max()) + 1
    if n_types > 1:
        units = jnp.concatenate([units, jnp.asarray(np.eye(n_types, dtype=np.float32)[types])], axis=1)
    return Observation(local=local, world=world, mask=groups.alive, centers=groups.centers / size, units=units)
