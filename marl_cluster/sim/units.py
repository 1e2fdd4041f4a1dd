"""Unit-type table: one row per unit type, StarCraft II "Faster" speed, distances in cells, time in s.

A new unit type is one more `UnitType` in `UNIT_TYPES`; the physics only ever sees the per-unit
arrays that `unit_arrays` builds from a composition, so it never branches on the type.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
from flax import struct

# Attribute bits: a weapon's bonus applies when the target carries the bonus attribute.
ARMORED = 1
LIGHT = 2


@dataclasses.dataclass(frozen=True)
class UnitType:
    """Static stats of one unit type."""

    name: str
    health: float
    shield: float
    armor: float
    attributes: int  # bitmask of ARMORED / LIGHT
    damage: float  # per hit, before bonus and armor
    bonus: float  # extra damage per hit against targets with `bonus_attributes`
    bonus_attributes: int
    range: float  # weapon range, edge to edge
    cooldown: float  # seconds between shots
    speed: float  # cells per second
    radius: float


STALKER = UnitType(
    name="stalker",
    health=80.0,
    shield=80.0,
    armor=1.0,
    attributes=ARMORED,
    damage=13.0,
    bonus=5.0,
    bonus_attributes=ARMORED,
    range=6.0,
    cooldown=1.34,
    speed=4.13,
    radius=0.625,
)

UNIT_TYPES: dict[str, UnitType] = {STALKER.name: STALKER}


@struct.dataclass
class UnitArrays:
    """Per-unit stats of one battle's composition, allies first. Every field is `[U]`."""

    max_health: jnp.ndarray
    max_shield: jnp.ndarray
    armor: jnp.ndarray
    attributes: jnp.ndarray  # int32
    damage: jnp.ndarray
    bonus: jnp.ndarray
    bonus_attributes: jnp.ndarray  # int32
    range: jnp.ndarray
    cooldown: jnp.ndarray
    speed: jnp.ndarray
    radius: jnp.ndarray


def unit_type(name: str) -> UnitType:
    """Look a unit type up by name, with a clear error for an unknown one."""
    if name not in UNIT_TYPES:
        raise ValueError(f"unit type {name!r} is unknown; known types: {sorted(UNIT_TYPES)}")
    return UNIT_TYPES[name]


def unit_arrays(composition: tuple[str, ...]) -> UnitArrays:
    """Build the per-unit stat arrays for a composition (one type name per unit, allies first)."""
    types = [unit_type(n) for n in composition]

    def col(field: str, dtype=jnp.float32) -> jnp.ndarray:
        return jnp.asarray([getattr(t, field) for t in types], dtype=dtype)

    return UnitArrays(
        max_health=col("health"),
        max_shield=col("shield"),
        armor=col("armor"),
        attributes=col("attributes", jnp.int32),
        damage=col("damage"),
        bonus=col("bonus"),
        bonus_attributes=col("bonus_attributes", jnp.int32),
        range=col("range"),
        cooldown=col("cooldown"),
        speed=col("speed"),
        radius=col("radius"),
    )
