"""State, parameters and per-tick outputs of one battle.

Shapes are for a single battle; the batched simulator vmaps every function over a leading battle
axis. `U = n_allies + n_enemies`, allies first; `R` is the number of terrain rectangles.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from marl_cluster.config import DT, Stance, Targeting
from marl_cluster.sim.units import UnitArrays

# Stances (how a unit follows its order point) are `config.Stance`; these names are its members,
# kept for the array code that compares against them.
MOVE = Stance.MOVE
ATTACK_MOVE = Stance.ATTACK_MOVE
HOLD = Stance.HOLD

# Outcomes.
RUNNING = 0
WIN = 1
LOSS = 2
TIMEOUT = 3


@struct.dataclass
class PairTables:
    """Per (ally, enemy) pair constants, precomputed once per scenario (`physics.pair_tables`)."""

    reach2_a: jnp.ndarray  # [A, E] squared centre distance at which the ally reaches the enemy
    reach2_e: jnp.ndarray  # [A, E] ... at which the enemy reaches the ally
    dmg_a: jnp.ndarray  # [A, E] one hit, ally on enemy (base + bonus), before shields and armor
    dmg_e: jnp.ndarray  # [A, E] enemy on ally
    # [U] how far past reach (in squared distance minus squared reach) an attack-moving unit
    # still chases, taken against a target of its own radius (exact for one unit type)
    acquire_margin: jnp.ndarray


@struct.dataclass
class SimParams:
    """Everything the physics needs that is not state. Arrays may be traced and vmapped; the
    static fields (not pytree leaves) fix shapes and code paths, so changing one recompiles."""

    units: UnitArrays  # per-unit stats, [U] each
    pairs: PairTables  # per (ally, enemy) constants, [A, E] each
    terrain: jnp.ndarray  # [R, 4] impassable rectangles (x0, y0, x1, y1)
    size: jnp.ndarray  # [2] map width, height
    objective: jnp.ndarray  # [3] (x, y, radius) of the point enemies try to take; radius 0: none
    # [Q, 6] (x0, y0, x1, y1, wx, wy): an enemy inside a gate's rectangle walks to its waypoint
    # (wx, wy) instead of its goal or the ally it would chase; None: the map has no gates
    gates: jnp.ndarray | None = None
    dt: float = DT  # seconds per tick
    capture_ticks: int = 32  # ticks an objective must be held by enemies alone to count as taken
    # ticks before a time-out; static because episode lengths (scan lengths) are computed from it
    time_limit: int = struct.field(pytree_node=False, default=960)
    n_allies: int = struct.field(pytree_node=False, default=45)
    ally_targeting: Targeting = struct.field(pytree_node=False, default=Targeting.CLOSEST)
    enemy_targeting: Targeting = struct.field(pytree_node=False, default=Targeting.CLOSEST)

    def n_decisions(self, frame_skip: int) -> int:
        """Decisions of `frame_skip` ticks that any episode needs to end (by the time limit at the latest)."""
        return -(-self.time_limit // frame_skip)


@struct.dataclass
class Orders:
    """Per-unit orders a controller gives; held until the controller changes them."""

    target: jnp.ndarray  # [U, 2] float32 point to walk to
    stance: jnp.ndarray  # [U] int32, a config.Stance value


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
