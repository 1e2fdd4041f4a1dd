"""The maps (flat, hill, defense) as data, a registry, and the per-episode spawn.

A map is a `MapSpec`: size, terrain rectangles, the allied block and its unit types, enemy squads
(formation, stance, goal, unit type), time limit and optional objective. `make_scenario` turns a
spec plus unit counts into a `Scenario`: the traced `SimParams` and the spawn slots, validated
before anything compiles.
Adding a map is adding one `MapSpec` to `MAPS`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from marl_cluster.config import DT, SimConfig, Stance, Targeting, parse_live_range
from marl_cluster.sim import physics, terrain
from marl_cluster.sim.formations import Arc, Block, Formation, min_gap
from marl_cluster.sim.types import RUNNING, BattleState, Orders, SimParams
from marl_cluster.sim.units import unit_arrays, unit_type

ACQUIRE_RANGE = 9.0  # attack-moving units chase enemies this close, edge to edge


@dataclasses.dataclass(frozen=True)
class Squad:
    """A group of enemies spawned together with one standing order.

    `goal` None means "stay at the spawn point"; `share` is this squad's fraction of the enemies
    when the map has no random split; `unit` its unit type (None: the map's `unit`).
    """

    formation: Formation
    stance: Stance | str = Stance.ATTACK_MOVE  # a `config.Stance` or its label ('hold')
    goal: tuple[float, float] | None = None
    share: float = 1.0
    unit: str | None = None


@dataclasses.dataclass(frozen=True)
class MapSpec:
    """A map as data. Distances in cells, times in seconds."""

    name: str
    size: tuple[float, float]
    allies: Block
    squads: tuple[Squad, ...]
    n_enemies: int
    n_allies: int = 45
    terrain: tuple[tuple[float, float, float, float], ...] = ()
    time_limit_s: float = 60.0
    unit: str = "stalker"  # every unit's type unless `ally_units` or a squad's `unit` says otherwise
    # the allied block's mix as (unit type, share) pairs, e.g. (("stalker", 0.6), ("zealot", 0.4));
    # the types are spread evenly over the block's slots (`interleave`), so that every part of the
    # block holds the mix and grouping by position alone cannot separate them. Empty: all `unit`.
    ally_units: tuple[tuple[str, float], ...] = ()
    army_jitter: float = 1.5  # whole-army shift per episode, uniform in [-j, j] per axis
    unit_jitter: float = 0.15  # per-unit shift per episode
    # random split: squad 0 gets a uniform integer fraction in [lo, hi] of the enemies, squad 1 the rest
    split: tuple[float, float] | None = None
    # random enemy total: each episode draws a uniform integer in [lo, hi] (hi <= n_enemies); the
    # enemies beyond it spawn dead in the fixed-size array (no health, never act, never count)
    enemy_range: tuple[int, int] | None = None
    objective: tuple[float, float, float] | None = None  # (x, y, radius) enemies try to hold
    capture_s: float = 2.0
    # (x0, y0, x1, y1): where a spawn curriculum (`reset(..., spread=p)`) may put the allied block's
    # centre instead of its usual place; None: the map has no such region
    spawn_region: tuple[float, float, float, float] | None = None
    # the spawn curriculum's chance (EnvConfig.spawn_spread) that `default_train_config` uses here
    train_spawn_spread: float = 0.0
    # (x0, y0, x1, y1, wx, wy) each: an enemy inside the rectangle walks to the waypoint (wx, wy)
    # instead of its goal or the ally it would chase (SimParams.gates): how a map without
    # path-finding leads its enemies through a gap in a wall
    gates: tuple[tuple[float, float, float, float, float, float], ...] = ()
    description: str = ""


# --------------------------------------------------------------------------------------- maps
FLAT = MapSpec(
    name="flat",
    size=(64.0, 64.0),
    allies=Block(center=(12.0, 32.0), cols=5),
    squads=(
        # radius 28: far enough out that an army that steps aside meets one wing well before the
        # other closes; a 45-strong arc still wraps and beats an army that charges its centre
        Squad(
            Arc(center=(14.0, 32.0), radius=28.0, start_deg=-75, end_deg=75, rows=2),
            Stance.ATTACK_MOVE,
            (12.0, 32.0),
        ),
    ),
    n_enemies=45,
    # a wing-by-wing win against an equal arc is two line fights in a row, which 60 s cuts short
    time_limit_s=90.0,
    description="open ground; the enemy advances in a concave arc that wraps round the allied block",
)

HILL = MapSpec(
    name="hill",
    size=(64.0, 48.0),
    allies=Block(center=(12.0, 24.0), cols=5),
    # the concave is centred inside the passage, so the first ally to come within range there is in
    # range of the whole front rank at once; the ridge's ends stay open for two flanking routes
    squads=(Squad(Arc(center=(32.0, 24.0), radius=7.0, start_deg=-52, end_deg=52, rows=6), Stance.HOLD),),
    n_enemies=48,
    terrain=((30.0, 8.0, 34.0, 22.6), (30.0, 25.4, 34.0, 40.0)),
    # long enough for a three-group win through the passage, which does not fit in 60 s
    time_limit_s=90.0,
    # anywhere on the allies' side of the ridge, including in front of either end of it
    spawn_region=(6.0, 9.0, 24.0, 39.0),
    # from the usual spawn alone PPO mostly learns to stay out of the concave's reach; starting
    # half the episodes elsewhere lets it find the flanking routes (docs/training.md)
    train_spawn_spread=0.5,
    description="a ridge with one narrow passage; the enemy holds a concave round the passage exit",
)

# defense's lane chokes: each lane is closed by a wall across it at y = DEFENSE_WALL_Y (3 cells
# thick) with one DEFENSE_GAP-wide gap, centred on the lane's straight line from spawn to point
DEFENSE_WALL_Y = 34.0
DEFENSE_GAP = 6.0
DEFENSE_GAP_X = (18.0, 46.0)  # the gaps' centres, left lane and right lane
DEFENSE_DIVIDER = (27.0, 27.0, 37.0, 64.0)  # the wall between the lanes (x0, y0, x1, y1)
# where the scripted defenders of a lane wait for its enemies: this many cells below the wall, so
# the enemy comes through the gap a few at a time into all of their fire, and out of the reach of
# the enemies still above the wall (which would chase them straight into it and stick there),
# for at most DEFENSE_WAIT_S seconds (after that, an enemy still above the wall is stuck on it)
DEFENSE_EXIT = 8.0
DEFENSE_EXITS = tuple((x, DEFENSE_WALL_Y - DEFENSE_EXIT) for x in DEFENSE_GAP_X)  # (left, right) (x, y)
DEFENSE_WAIT_S = 30.0
# each lane's gate (MapSpec.gates): an enemy on or above the lane's wall walks to a point 2 cells
# below the middle of the gap, so it neither chases an ally through the wall nor slides along the
# wall's top away from the gap (both left it stuck there, to the time limit)
DEFENSE_GATES = (
    (0.0, DEFENSE_WALL_Y, DEFENSE_DIVIDER[0], 64.0, DEFENSE_GAP_X[0], DEFENSE_WALL_Y - 2.0),
    (DEFENSE_DIVIDER[2], DEFENSE_WALL_Y, 64.0, 64.0, DEFENSE_GAP_X[1], DEFENSE_WALL_Y - 2.0),
)


def _defense_terrain() -> tuple[tuple[float, float, float, float], ...]:
    """The divider, and each lane's wall left and right of its gap."""
    y0, y1, half = DEFENSE_WALL_Y, DEFENSE_WALL_Y + 3.0, DEFENSE_GAP / 2
    (xl, xr), (d0, d1) = DEFENSE_GAP_X, (DEFENSE_DIVIDER[0], DEFENSE_DIVIDER[2])
    pieces = ((0.0, y0, xl - half, y1), (xl + half, y0, d0, y1), (d1, y0, xr - half, y1), (xr + half, y0, 64.0, y1))
    return (DEFENSE_DIVIDER,) + tuple(r for r in pieces if r[2] - r[0] > 0)


DEFENSE = MapSpec(
    name="defense",
    size=(64.0, 64.0),
    allies=Block(center=(32.0, 14.0), cols=5),
    # six abreast; the squads' blocks fill from the top row, so a lane's smaller share starts
    # further back and arrives later
    squads=(
        Squad(Block(center=(10.0, 50.0), cols=6), Stance.ATTACK_MOVE, (32.0, 10.0)),
        Squad(Block(center=(54.0, 50.0), cols=6), Stance.ATTACK_MOVE, (32.0, 10.0)),
    ),
    # the paper's "randomly chosen number of enemies approaching in two directions": a uniform
    # total in 38-58 each episode (the slots beyond it spawn dead; the array holds 58), of which a
    # uniform 20-80 % comes down the left lane. Above about 40 the allies win only by holding the
    # gaps' exits with groups sized to each lane (docs/training.md, "Well-posedness")
    n_enemies=58,
    enemy_range=(38, 58),
    split=(0.2, 0.8),
    terrain=_defense_terrain(),
    gates=DEFENSE_GATES,
    objective=(32.0, 10.0, 4.0),
    time_limit_s=90.0,
    description=(
        "two lanes, each through a 6-cell gap, meet at the allies' point; 38-58 enemies a battle, "
        "a random share down each lane"
    ),
)

# The mixed map (issue 17): Marauders (bonus against armored, so against Stalkers) charge the
# point down a path through the allied block while a larger Marine squad converges on it from 25+
# cells away. The two types have to act at once: the Zealots (light, so the Marauders' bonus is
# wasted on them) meet the Marauders while the Stalkers take the point before the Marines capture
# it. Standing, or sending the whole army to either squad, loses the point; a split by place sends
# two mixed halves (docs/mixed.md, "Crossfire", found by the third search).
CROSSFIRE = MapSpec(
    name="crossfire",
    size=(64.0, 64.0),
    allies=Block(center=(24.0, 40.0), cols=5),
    ally_units=(("stalker", 0.6), ("zealot", 0.4)),  # 27 Stalkers, 18 Zealots
    squads=(
        Squad(Block(center=(24.0, 60.0), cols=9), Stance.ATTACK_MOVE, (30.0, 18.0), share=0.3, unit="marauder"),
        Squad(Block(center=(56.0, 40.0), cols=7), Stance.ATTACK_MOVE, (30.0, 18.0), share=0.7, unit="marine"),
    ),
    n_enemies=60,  # 18 Marauders, 42 Marines
    objective=(30.0, 18.0, 4.0),
    time_limit_s=90.0,
    description="mixed armies: Marauders charge the point through the allies while Marines converge on it from afar",
)

# flat's mixed variant (issue 17): flat's armies and geometry, each side 60 % Stalkers and 40 %
# Zealots. The enemy arc is two wings of one type each (a squad has one type): 27 Stalkers on the
# lower wing, spread over its first 90 degrees, and 18 Zealots on the upper 60 degrees. Flat's own
# group policy still wins it wing by wing (the lower wing, now the Stalkers, meets the army first;
# the Zealots are slower and come later), and the trivial ones lose (docs/mixed.md, "Flat, mixed").
FLAT_MIXED = MapSpec(
    name="flat_mixed",
    size=(64.0, 64.0),
    allies=Block(center=(12.0, 32.0), cols=5),
    ally_units=(("stalker", 0.6), ("zealot", 0.4)),  # 27 Stalkers, 18 Zealots
    squads=(
        Squad(Arc(center=(14.0, 32.0), radius=28.0, start_deg=-75, end_deg=15, rows=2), Stance.ATTACK_MOVE,
              (12.0, 32.0), share=0.6, unit="stalker"),
        Squad(Arc(center=(14.0, 32.0), radius=28.0, start_deg=15, end_deg=75, rows=2), Stance.ATTACK_MOVE,
              (12.0, 32.0), share=0.4, unit="zealot"),
    ),
    n_enemies=45,  # 27 Stalkers, 18 Zealots
    time_limit_s=90.0,
    description="flat, mixed: 27 Stalkers and 18 Zealots a side; the arc's lower wing Stalkers, upper Zealots",
)

SKIRMISH = MapSpec(
    name="skirmish",
    size=(32.0, 32.0),
    allies=Block(center=(9.0, 16.0), cols=2),
    squads=(Squad(Block(center=(20.0, 16.0), cols=1), Stance.HOLD),),
    n_allies=6,
    n_enemies=3,
    time_limit_s=20.0,
    description="a trivial map for smoke tests: 6 allies win by walking to 3 holding enemies",
)

MAPS: dict[str, MapSpec] = {m.name: m for m in (FLAT, HILL, DEFENSE, CROSSFIRE, FLAT_MIXED, SKIRMISH)}


def scaled(spec: MapSpec, s: float) -> MapSpec:
    """`spec` with every length times `s` (map size, terrain, formations' centres and radii, goals,
    objective, gates, spawn region) and its armies times s^2 (allies, enemies, the enemy range), so
    an army of s^2 times the units meets the same map at the same density (issue 18's scaling
    study: s = sqrt(N / 45) for N allies). Formations keep their unit spacing and grow in ranks:
    a block's depth and an arc's rows are times s, rounded. The time limit is times s, as the
    distances are. Jitters and unit sizes stay. `make_scenario` checks the result as any map."""
    if not (isinstance(s, (int, float)) and s > 0 and s == s and s != float("inf")):
        raise ValueError(f"map scale must be a number > 0, got {s!r}")
    if s == 1:
        return spec

    def pt(p):
        return None if p is None else tuple(float(v) * s for v in p)

    def form(f):
        if isinstance(f, Block):
            return dataclasses.replace(f, center=pt(f.center), cols=max(1, round(f.cols * s)))
        return dataclasses.replace(f, center=pt(f.center), radius=f.radius * s, rows=max(1, round(f.rows * s)))

    def count(n):
        return max(1, round(n * s * s))

    gates = tuple(pt(g) for g in spec.gates)
    objective = None if spec.objective is None else (*pt(spec.objective[:2]), spec.objective[2] * s)
    return dataclasses.replace(
        spec,
        name=f"{spec.name}_x{s:g}",
        size=pt(spec.size),
        allies=form(spec.allies),
        squads=tuple(dataclasses.replace(q, formation=form(q.formation), goal=pt(q.goal)) for q in spec.squads),
        n_allies=count(spec.n_allies),
        n_enemies=count(spec.n_enemies),
        enemy_range=None if spec.enemy_range is None else tuple(count(v) for v in spec.enemy_range),
        terrain=tuple(pt(r) for r in spec.terrain),
        time_limit_s=spec.time_limit_s * s,
        objective=objective,
        spawn_region=pt(spec.spawn_region),
        gates=gates,
    )


def split_scaled_name(name: str) -> tuple[str, float] | None:
    """(registered map, scale) of a map name: (`name`, 1.0) for a registered map, (MAP, S) for
    `MAP_xS` (what `scaled` calls its maps, e.g. `flat_x2` -> ('flat', 2.0)), None otherwise."""
    if name in MAPS:
        return name, 1.0
    if "_x" in name:
        base, _, factor = name.rpartition("_x")
        try:
            s = float(factor)
        except ValueError:
            return None
        if base in MAPS:
            return base, s
    return None


def get_map(name: str) -> MapSpec:
    """The registered map called `name`, or a ValueError listing the known maps. A name
    `MAP_xS` (what `scaled` calls its maps, e.g. `flat_x2`) is that map scaled by S."""
    found = split_scaled_name(name)
    if found is None:
        raise ValueError(f"map {name!r} is unknown; known maps: {sorted(MAPS)} (or MAP_xS, the map scaled by S)")
    base, s = found
    return MAPS[base] if name == base else scaled(MAPS[base], s)


# --------------------------------------------------------------------------------------- scenario
@struct.dataclass
class Spawn:
    """Where and how a battle starts. Slots are before jitter."""

    ally_slots: jnp.ndarray  # [A, 2]
    squad_slots: jnp.ndarray  # [S, E, 2] every squad laid out for all E enemies
    squad_stance: jnp.ndarray  # [S] int32
    squad_goal: jnp.ndarray  # [S, 2]; NaN rows mean "hold the spawn point"
    squad_count: jnp.ndarray  # [S] int32 enemies per squad without a random split
    split: jnp.ndarray  # [2] (lo, hi) fraction of the enemies that squad 0 gets, if has_split
    enemy_range: jnp.ndarray  # [2] int32 (lo, hi) inclusive range of the episode's enemy total
    ally_range: jnp.ndarray  # [2] int32 (lo, hi) inclusive range of the episode's living allies
    army_jitter: float
    unit_jitter: float
    region: jnp.ndarray  # [4] (x0, y0, x1, y1) spawn-curriculum region for the centre of ally_slots (NaN: none)
    has_split: bool = struct.field(pytree_node=False, default=False)
    # whether some allies may spawn dead (ally_range below n_allies); when not, `reset` draws
    # nothing for it, so every other draw is what it was before the option existed
    has_ally_range: bool = struct.field(pytree_node=False, default=False)


@struct.dataclass
class Scenario:
    """A map instantiated for given unit counts: what `reset` and the physics need."""

    params: SimParams
    spawn: Spawn
    name: str = struct.field(pytree_node=False, default="")
    # every unit's type name, allies first (static: what the observation's type channels and the
    # type features of `kmeans_features` are built from)
    composition: tuple[str, ...] = struct.field(pytree_node=False, default=())

    @property
    def unit_types(self) -> tuple[str, ...]:
        """The distinct type names on the map, in order of first appearance (allies first)."""
        return tuple(dict.fromkeys(self.composition))

    def type_index(self) -> np.ndarray:
        """[U] int32 each unit's index into `unit_types`."""
        order = {t: i for i, t in enumerate(self.unit_types)}
        return np.asarray([order[t] for t in self.composition], np.int32)

    @property
    def n_allies(self) -> int:
        return self.params.n_allies

    @property
    def n_enemies(self) -> int:
        return int(self.spawn.squad_slots.shape[1])


def sim_map(name: str) -> MapSpec:
    """`get_map` for `SimConfig.map`: the ValueError names the field."""
    try:
        return get_map(name)
    except ValueError:
        raise ValueError(f"SimConfig.map must be one of {sorted(MAPS)} (or MAP_xS, the map scaled by S), "
                         f"got {name!r}") from None


def scenario_for(sim: SimConfig) -> Scenario:
    """The validated `Scenario` of a `SimConfig`: its map must be known and able to place the
    armies. Raises ValueError naming the field, the value and what is allowed."""
    base, s = split_scaled_name(sim.map) or (sim.map, 1.0)
    if sim.map_scale != 1 and s != 1:
        # scaled twice, the map would have no MAP_xS name to be known by (the policies look it up)
        raise ValueError(f"map {sim.map!r} is already scaled; for another scale set map_scale on its map "
                         f"({base!r}), not on it (got SimConfig.map_scale={sim.map_scale:g})")
    spec = scaled(sim_map(sim.map), sim.map_scale)
    return make_scenario(spec, sim.n_allies, sim.n_enemies,
                         ally_targeting=sim.ally_targeting, enemy_targeting=sim.enemy_targeting,
                         live_allies=sim.live_allies, live_enemies=sim.live_enemies)


def _check_positive_int(field: str, value) -> int:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{field} must be a positive integer, got {value!r}")
    return int(value)


def make_scenario(
    map_name: str,
    n_allies: int | None = None,
    n_enemies: int | None = None,
    *,
    ally_targeting: Targeting | str = Targeting.CLOSEST,
    enemy_targeting: Targeting | str = Targeting.CLOSEST,
    live_allies: str | None = None,
    live_enemies: str | None = None,
) -> Scenario:
    """Build and validate a scenario for a map (a name or a `MapSpec`). Raises ValueError naming
    the field on bad input; `scenario_for` does the same for a `SimConfig`. `live_allies` /
    `live_enemies` ("N" or "LO-HI", see `SimConfig`) override how many units start alive."""
    spec = get_map(map_name) if isinstance(map_name, str) else map_name
    na = _check_positive_int("n_allies", spec.n_allies if n_allies is None else n_allies)
    ne = _check_positive_int("n_enemies", spec.n_enemies if n_enemies is None else n_enemies)
    ally_targeting = Targeting.parse(ally_targeting, "ally_targeting")
    enemy_targeting = Targeting.parse(enemy_targeting, "enemy_targeting")
    for s in spec.squads:
        Stance.parse(s.stance, f"map {spec.name!r}: squad stance")
    composition = _composition(spec, na, ne)
    # the largest radius of each side's types, and of each squad's (what its slots must fit)
    radius = [max(unit_type(t).radius for t in composition[:na])] + [
        unit_type(q.unit or spec.unit).radius for q in spec.squads]
    rects = np.asarray(spec.terrain, np.float32).reshape(-1, 4)
    for r in rects:
        if min(r[2] - r[0], r[3] - r[1]) < terrain.MIN_THICKNESS:
            raise ValueError(
                f"map {spec.name!r}: terrain rectangle {tuple(r)} is thinner than {terrain.MIN_THICKNESS}"
            )

    ally_slots = spec.allies.slots(na)
    squad_slots = np.stack([s.formation.slots(ne) for s in spec.squads])
    # enemies per squad without a random split (with one, `reset` draws them)
    counts = _shares_to_counts([q.share for q in spec.squads], ne) if spec.split is None else None
    if spec.split is None:
        # a squad only ever fills its own share of the slots: lay its formation out for that many
        # (the rows after them are never used), and check only those
        for i, (q, c) in enumerate(zip(spec.squads, counts)):
            squad_slots[i, :c] = q.formation.slots(int(c))
        placed = [sl[:c] for sl, c in zip(squad_slots, counts)]
    else:  # every squad may receive all enemies, so check every squad's full layout
        placed = list(squad_slots)
    capacity = _placeable(spec, ally_slots, placed, radius)
    if capacity is None and spec.spawn_region is not None:
        x0, y0, x1, y1 = spec.spawn_region
        centre = ally_slots.mean(0)
        for corner in ((x0, y0), (x0, y1), (x1, y0), (x1, y1)):  # a box region: corners suffice
            moved = ally_slots - centre + np.asarray(corner, np.float32)
            capacity = _placeable(spec, moved, placed, radius)
            if capacity is not None:
                capacity = f"spawn_region corner {corner}: {capacity}"
                break
    if capacity is not None:
        raise ValueError(capacity)

    lo, hi = spec.enemy_range if spec.enemy_range is not None else (ne, ne)
    if not 1 <= lo <= hi:
        raise ValueError(f"map {spec.name!r}: enemy_range must satisfy 1 <= lo <= hi, got {spec.enemy_range}")
    # fewer enemies than the map's default: the range shrinks with the array, keeping its width
    lo, hi = min(lo, ne), min(hi, ne)
    if live_enemies is not None:
        lo, hi = parse_live_range(live_enemies, "SimConfig.live_enemies", ne)
    a_lo, a_hi = (na, na) if live_allies is None else parse_live_range(live_allies, "SimConfig.live_allies", na)
    if spec.split is None:
        split = np.asarray([-1.0, -1.0], np.float32)
    else:
        if len(spec.squads) != 2:
            raise ValueError(f"map {spec.name!r}: a random split needs exactly 2 squads")
        counts = np.asarray([ne, 0], np.int32)
        split = np.asarray(spec.split, np.float32)
    goals = np.asarray([s.goal if s.goal is not None else (np.nan, np.nan) for s in spec.squads], np.float32)
    objective = np.asarray(spec.objective if spec.objective else (0.0, 0.0, 0.0), np.float32)
    units = unit_arrays(composition)
    params = SimParams(
        units=units,
        pairs=physics.pair_tables(units, na, ACQUIRE_RANGE),
        terrain=jnp.asarray(rects),
        size=jnp.asarray(spec.size, jnp.float32),
        objective=jnp.asarray(objective),
        gates=jnp.asarray(spec.gates, jnp.float32) if spec.gates else None,
        dt=DT,
        capture_ticks=int(round(spec.capture_s / DT)),
        time_limit=int(round(spec.time_limit_s / DT)),
        n_allies=na,
        ally_targeting=ally_targeting,
        enemy_targeting=enemy_targeting,
    )
    spawn = Spawn(
        ally_slots=jnp.asarray(ally_slots),
        squad_slots=jnp.asarray(squad_slots),
        squad_stance=jnp.asarray([Stance.parse(s.stance) for s in spec.squads], jnp.int32),
        squad_goal=jnp.asarray(goals),
        squad_count=jnp.asarray(counts),
        split=jnp.asarray(split),
        enemy_range=jnp.asarray((lo, hi), jnp.int32),
        ally_range=jnp.asarray((a_lo, a_hi), jnp.int32),
        army_jitter=spec.army_jitter,
        unit_jitter=spec.unit_jitter,
        region=jnp.asarray(spec.spawn_region if spec.spawn_region else (np.nan,) * 4, jnp.float32),
        has_split=spec.split is not None,
        has_ally_range=a_lo < na,
    )
    return Scenario(params=params, spawn=spawn, name=spec.name, composition=composition)


def interleave(counts: list[int]) -> list[int]:
    """The type index of each of sum(counts) slots, type t on counts[t] of them, spread evenly:
    each slot takes the type furthest behind its even share so far (ties: the lower index)."""
    n = sum(counts)
    given = [0] * len(counts)
    out = []
    for i in range(n):
        t = max(range(len(counts)), key=lambda j: (counts[j] * (i + 1) / n - given[j], -j))
        given[t] += 1
        out.append(t)
    return out


def _shares_to_counts(shares, n: int) -> np.ndarray:
    """Integer counts summing to n in proportion to `shares` (floor, the remainder to the first)."""
    shares = np.asarray(shares, np.float64)
    counts = np.floor(shares / shares.sum() * n).astype(np.int32)
    counts[0] += n - counts.sum()
    return counts


def _composition(spec: MapSpec, na: int, ne: int) -> tuple[str, ...]:
    """Every unit's type name, allies first (the order of the spawn slots), validated."""
    where = f"map {spec.name!r}"
    unit_type(spec.unit)
    if spec.ally_units:
        names = [t for t, _ in spec.ally_units]
        shares = [w for _, w in spec.ally_units]
        for t in names:
            unit_type(t)
        if len(set(names)) != len(names) or any(not w > 0 for w in shares):
            raise ValueError(f"{where}: ally_units must name each unit type once with a share > 0, "
                             f"got {spec.ally_units}")
        counts = _shares_to_counts(shares, na)
        allies = [names[t] for t in interleave(counts.tolist())]
    else:
        allies = [spec.unit] * na
    squad_types = [s.unit or spec.unit for s in spec.squads]
    for t in squad_types:
        unit_type(t)
    if spec.split is not None:
        # with a random split an enemy's squad changes per episode, but a unit's stats are fixed
        # parameters of the scenario, so every squad must have the same type
        if len(set(squad_types)) > 1:
            raise ValueError(f"{where}: a map with a random split needs one unit type for all its squads, "
                             f"got {squad_types}")
        enemies = [squad_types[0]] * ne
    else:
        counts = _shares_to_counts([s.share for s in spec.squads], ne)
        enemies = [t for t, c in zip(squad_types, counts) for _ in range(c)]
    return tuple(allies + enemies)


def _placeable(spec: MapSpec, ally_slots: np.ndarray, squad_slots: list, radius: list) -> str | None:
    """None if every slot fits on the map, off terrain and without overlap; else the reason.
    `radius`: the allies' largest unit radius, then each squad's."""
    w, h = spec.size
    rects = np.asarray(spec.terrain, np.float32).reshape(-1, 4)
    groups = [("allies", ally_slots, spec.n_allies)] + [
        (f"enemy squad {i}", s, spec.n_enemies) for i, s in enumerate(squad_slots)
    ]
    for (what, slots, default), rad in zip(groups, radius):
        margin = rad + spec.army_jitter + spec.unit_jitter
        off_map = (slots[:, 0] < margin) | (slots[:, 0] > w - margin) | (slots[:, 1] < margin) | (
            slots[:, 1] > h - margin
        )
        on_terrain = np.zeros(len(slots), bool)
        for r in rects:
            on_terrain |= (slots[:, 0] > r[0] - margin) & (slots[:, 0] < r[2] + margin) & (
                slots[:, 1] > r[1] - margin
            ) & (slots[:, 1] < r[3] + margin)
        gap = min_gap(slots)
        why = []
        if off_map.any():
            why.append(f"{int(off_map.sum())} would leave the map")
        if on_terrain.any():
            why.append(f"{int(on_terrain.sum())} would touch terrain")
        if gap < 2 * (rad + spec.unit_jitter):
            why.append(f"they would overlap (closest slots {gap:.2f} apart)")
        if why:
            return (
                f"map {spec.name!r} cannot place {len(slots)} units for {what} (the map's default is "
                f"{default}): {'; '.join(why)}; use fewer units"
            )
    return None


def reset(key: jax.Array, scenario: Scenario, spread=0.0) -> BattleState:
    """A fresh battle: jittered spawn, enemy squads (randomly split on maps with a split).

    `spread` ([] float in [0, 1], may be traced): the chance that the allied block starts, instead
    of at its usual place, centred uniformly at random in the map's `spawn_region` (a curriculum of
    starting states; maps without a region ignore it). The other draws do not depend on it.
    """
    sp = scenario.spawn
    na, ne = scenario.n_allies, scenario.n_enemies
    k_army, k_unit, k_split = jax.random.split(key, 3)
    shift = jax.random.uniform(k_army, (2, 2), minval=-sp.army_jitter, maxval=sp.army_jitter)
    k_use, k_where = jax.random.split(jax.random.fold_in(key, 1))
    use = (jax.random.uniform(k_use) < spread) & ~jnp.isnan(sp.region[0])
    where = sp.region[:2] + jax.random.uniform(k_where, (2,)) * (sp.region[2:] - sp.region[:2])
    shift = shift.at[0].add(jnp.where(use, where - sp.ally_slots.mean(0), 0.0))
    wiggle = jax.random.uniform(k_unit, (na + ne, 2), minval=-sp.unit_jitter, maxval=sp.unit_jitter)

    # the episode's enemy total (its own key, so the other draws do not depend on it); enemies
    # from `total` on spawn dead
    total = jax.random.randint(jax.random.fold_in(key, 2), (), sp.enemy_range[0], sp.enemy_range[1] + 1)
    # squad membership: enemy i belongs to the first squad whose cumulative count exceeds i
    frac = jax.random.uniform(k_split, (), minval=sp.split[0], maxval=sp.split[1])
    n0_split = jnp.clip(jnp.round(frac * total), 0, total).astype(jnp.int32)
    counts = jnp.stack([n0_split, ne - n0_split]) if sp.has_split else sp.squad_count
    bounds = jnp.cumsum(counts)
    i = jnp.arange(ne)
    squad = jnp.sum(i[:, None] >= bounds[None, :], axis=1)  # [E]
    start = jnp.concatenate([jnp.zeros(1, jnp.int32), bounds[:-1]])
    slot = i - start[squad]
    enemy_pos = sp.squad_slots[squad, slot] + shift[1]
    allies_live = jnp.ones(na, bool)
    if sp.has_ally_range:  # the allies from the drawn count on (the block's last slots) spawn dead
        n_live = jax.random.randint(jax.random.fold_in(key, 3), (), sp.ally_range[0], sp.ally_range[1] + 1)
        allies_live = jnp.arange(na) < n_live
    live = jnp.concatenate([allies_live, i < total])

    pos = jnp.concatenate([sp.ally_slots + shift[0], enemy_pos]) + wiggle
    goal = sp.squad_goal[squad]
    enemy_goal = jnp.where(jnp.isnan(goal), enemy_pos, goal)
    stance = jnp.concatenate([jnp.full(na, Stance.MOVE, jnp.int32), sp.squad_stance[squad]])
    stance = jnp.where(live, stance, Stance.HOLD)
    target = jnp.concatenate([pos[:na], enemy_goal])
    target = jnp.where(live[:, None], target, pos)
    u = scenario.params.units
    return BattleState(
        pos=pos,
        health=jnp.where(live, u.max_health, 0.0),
        shield=jnp.where(live, u.max_shield, 0.0),
        cooldown=jnp.zeros(na + ne, jnp.float32),
        orders=Orders(target=target, stance=stance),
        tick=jnp.zeros((), jnp.int32),
        capture=jnp.zeros((), jnp.int32),
        outcome=jnp.full((), RUNNING, jnp.int32),
    )
