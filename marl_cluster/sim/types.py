"""State, parameters and per-tick outputs of one battle.

Shapes are for a single battle; the batched simulator vmaps every function over a leading battle
axis. `U = n_allies + n_enemies`, allies first; `R` is the number of terrain rectangles.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp
from flax import struct

from marl_cluster.sim.units import UnitArrays

if TYPE_CHECKING:
    from marl_cluster.sim.physics import PairTables

# Stances: how a unit follows its order point.
MOVE = 0  # walk to the target while the weapon cools down; fire when ready and in range
ATTACK_MOVE = 1  # walk to the target, but stop when an enemy is in range and chase what is near
HOLD = 2  # never move; fire at whatever comes into range

# Outcomes.
RUNNING = 0
WIN = 1
LOSS = 2
TIMEOUT = 3


@struct.dataclass
class SimParams:
    """Everything the physics needs that is not state. Arrays may be traced and vmapped."""

    units: UnitArrays  # per-unit stats, [U] each
    pairs: PairTables  # per (ally, enemy) constants, [A, E] each (see physics.pair_tables)
    terrain: jnp.ndarray  # [R, 4] impassable rectangles (x0, y0, x1, y1)
    size: jnp.ndarray  # [2] map width, height
    objective: jnp.ndarray  # [3] (x, y, radius) of the point enemies try to take; radius 0: none
    dt: float = 1.0 / 16.0
    capture_ticks: int = 32  # ticks an objective must be held by enemies alone to count as taken
    time_limit: int = 960  # ticks before a time-out
    n_allies: int = struct.field(pytree_node=False, default=45)
    ally_targeting: str = struct.field(pytree_node=False, default="closest")
    enemy_targeting: str = struct.field(pytree_node=False, default="closest")


@struct.dataclass
class Orders:
    """Per-unit orders a controller gives; held until the controller changes them."""

    target: jnp.ndarray  # [U, 2] float32 point to walk to
    stance: jnp.ndarray  # [U] int32, MOVE | ATTACK_MOVE | HOLD


@struct.dataclass
class BattleState:
    """One battle at the start of a tick."""

    pos: jnp.ndarray  # [U, 2] float32 unit centres
    health: jnp.ndarray  # [U] float32, 0 for dead units
    shield: jnp.ndarray  # [U] float32
    cooldown: jnp.ndarray  # [U] float32 seconds until the weapon is ready
    orders: Orders
    tick: jnp.ndarray  # [] int32 ticks elapsed
    capture: jnp.ndarray  # [] int32 consecutive ticks the objective has been held by enemies only
    outcome: jnp.ndarray  # [] int32 RUNNING | WIN | LOSS | TIMEOUT

    @property
    def alive(self) -> jnp.ndarray:
        """[U] bool."""
        return self.health > 0.0


@struct.dataclass
class TickInfo:
    """What happened during one tick (all from the battle's point of view, allies = "us")."""

    damage_dealt: jnp.ndarray  # [] health + shield removed from enemies
    damage_taken: jnp.ndarray  # [] health + shield removed from allies
    fired: jnp.ndarray  # [U] bool, the unit shot this tick
    shot_target: jnp.ndarray  # [U] int32 index of the unit it shot (into all units), -1 if none
