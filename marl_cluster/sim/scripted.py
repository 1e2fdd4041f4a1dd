"""Scripted controllers: the enemy AI's orders and the allied baselines.

The enemy AI is a standing order per unit set at spawn (`maps.reset`): attack-move to a point
(walk there, stop to fight anything in weapon range, chase what comes within acquire range) or
hold position (never move, fire at what comes in range). Targeting is the simulator's low-level
rule (closest in range by default).

Allied controllers map a battle state to allied orders and are re-run every decision. `blob` is
the naive army; `reference` picks the map's hand-written strategy. They are the baselines a
learned policy is compared with. Group membership in the references is by spawn index (the block
is laid out top row first), which a scripted player may know.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp

from marl_cluster.sim.maps import DEFENSE_EXITS, DEFENSE_WAIT_S, DEFENSE_WALL_Y, Scenario
from marl_cluster.sim.types import ATTACK_MOVE, HOLD, MOVE, BattleState, Orders

Controller = Callable[[BattleState, Scenario], Orders]  # returns orders for the allies only, [A]


def _centroid(pos: jnp.ndarray, mask: jnp.ndarray, fallback: jnp.ndarray) -> jnp.ndarray:
    """Mean of `pos[mask]` ([N, 2], [N]); `fallback` ([2]) when the mask is empty."""
    n = mask.sum()
    c = (pos * mask[:, None]).sum(0) / jnp.maximum(n, 1)
    return jnp.where(n > 0, c, fallback)


def _enemy(state: BattleState, scenario: Scenario) -> tuple[jnp.ndarray, jnp.ndarray]:
    na = scenario.n_allies
    return state.pos[na:], state.alive[na:]


def _attack(targets: jnp.ndarray) -> Orders:
    return Orders(target=targets, stance=jnp.full(targets.shape[0], ATTACK_MOVE, jnp.int32))


def blob(state: BattleState, scenario: Scenario) -> Orders:
    """Every ally attack-moves to the centroid of the living enemies."""
    epos, ealive = _enemy(state, scenario)
    na = scenario.n_allies
    c = _centroid(epos, ealive, state.pos[:na].mean(0))
    return _attack(jnp.broadcast_to(c, (na, 2)))


FLAT_STAGE_S = 8.0  # seconds the flat reference spends stepping aside before it fights


def flat_reference(state: BattleState, scenario: Scenario) -> Orders:
    """Step aside, then hit one wing of the arc with the whole army, then the other.

    For the first `FLAT_STAGE_S` seconds the army walks (without stopping to fight) to a point by
    the map's lower edge, just behind its start: the lower wing bends round to follow it, while the
    upper wing walks on to the empty spawn, out of acquire range, and waits there. Then the army
    attack-moves at the centroid of the lower wing (the arc is spawned in order of angle, so its
    first half) while more than two of it live, then at the centroid of whatever is left.
    """
    epos, ealive = _enemy(state, scenario)
    na, ne = scenario.n_allies, scenario.n_enemies
    apos = state.pos[:na]
    stage = jnp.stack([scenario.spawn.ally_slots[:, 0].mean() - 4.0, jnp.float32(4.0)])
    wing = ealive & (jnp.arange(ne) < ne // 2)
    wing_c = _centroid(epos, wing, apos.mean(0))
    rest = _centroid(epos, ealive, apos.mean(0))
    early = state.tick * scenario.params.dt < FLAT_STAGE_S
    target = jnp.where(early, stage, jnp.where(wing.sum() > 2, wing_c, rest))
    stance = jnp.where(early, MOVE, ATTACK_MOVE).astype(jnp.int32)
    return Orders(target=jnp.broadcast_to(target, (na, 2)), stance=jnp.full(na, stance, jnp.int32))


def hill_lanes(params) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """(x0, x1, lane_y) of hill's ridge from its terrain (`ScenarioParams`): the ridge's near and
    far faces, and the y of the three ways past it ([3]: over the top end, through the passage,
    under the bottom end), each midway between the ridge and the map's edge or the other piece.
    The unit-level reference and the group-level policy (`control.group_scripted`) both steer by it."""
    x0, x1 = params.terrain[:, 0].min(), params.terrain[:, 2].max()
    top_end, bottom_end = params.terrain[:, 3].max(), params.terrain[:, 1].min()
    lane_y = jnp.stack([0.5 * (top_end + params.size[1]), 0.5 * (top_end + bottom_end), 0.5 * bottom_end])
    return x0, x1, lane_y


def hill_reference(state: BattleState, scenario: Scenario) -> Orders:
    """Three groups: two walk round the ridge's ends, the third waits, then all strike together.

    The top and bottom thirds of the block each walk (without stopping to fight) to a point off
    their end of the ridge on the near side, then to one on the far side; the middle third waits
    out of range in front of the passage. Once both flanks are round, everyone attack-moves to the
    centroid of the living enemies, the middle third through the passage.
    """
    p = scenario.params
    na = scenario.n_allies
    apos, aalive = state.pos[:na], state.alive[:na]
    epos, ealive = _enemy(state, scenario)
    target = _centroid(epos, ealive, apos.mean(0))
    third = jnp.arange(na) * 3 // na  # 0 top rows, 1 middle, 2 bottom
    x0, x1, lane_y = hill_lanes(p)
    near = jnp.stack([jnp.full(3, x0 - 2.0), lane_y], axis=1)  # [3, 2] off each end, near side
    far = jnp.stack([jnp.full(3, x1 + 4.0), lane_y], axis=1)  # ... far side
    wait = jnp.stack([x0 - 6.0, lane_y[1]])
    # a flank is round once its living members are, on average, level with the far face
    flank_x = jnp.stack([_centroid(apos, aalive & (third == g), apos.mean(0))[0] for g in (0, 2)])
    go = jnp.all(flank_x > x1 - 1.0)
    leg = jnp.where((apos[:, 0] < x0 - 2.5)[:, None], near[third], far[third])
    waypoint = jnp.where((third == 1)[:, None], wait[None, :], leg)
    goal = jnp.where(go, target[None, :], waypoint)
    stance = jnp.where(go, ATTACK_MOVE, MOVE).astype(jnp.int32)
    return Orders(target=goal, stance=jnp.broadcast_to(stance, (na,)))


def defense_reference(state: BattleState, scenario: Scenario) -> Orders:
    """Two groups sized to what comes down each lane, each holding its lane's gap exit while the
    lane's enemies are beyond the wall (for `DEFENSE_WAIT_S` at most), then attacking them (the unit-level twin of
    `control.group_scripted.defense_groups`)."""
    p = scenario.params
    na = scenario.n_allies
    apos, aalive = state.pos[:na], state.alive[:na]
    epos, ealive = _enemy(state, scenario)
    half = 0.5 * p.size[0]
    left = ealive & (epos[:, 0] < half)
    right = ealive & (epos[:, 0] >= half)
    n_alive = jnp.maximum(ealive.sum(), 1)
    # the allies with the smallest x form the left group, sized by the left lane's share
    n_left = jnp.round(aalive.sum() * left.sum() / n_alive)
    rank = jnp.argsort(jnp.argsort(jnp.where(aalive, apos[:, 0], jnp.inf)))
    go_left = rank < n_left
    everyone = _centroid(epos, ealive, apos.mean(0))
    beyond = (epos[:, 1] > DEFENSE_WALL_Y) & (state.tick * p.dt < DEFENSE_WAIT_S)
    goals = [jnp.where(jnp.any(lane & beyond), jnp.asarray(exit_, jnp.float32), _centroid(epos, lane, everyone))
             for lane, exit_ in zip((left, right), DEFENSE_EXITS)]
    return _attack(jnp.where(go_left[:, None], goals[0][None, :], goals[1][None, :]))


def hold(state: BattleState, scenario: Scenario) -> Orders:
    """Every ally holds its position (a do-nothing baseline)."""
    na = scenario.n_allies
    return Orders(target=state.pos[:na], stance=jnp.full(na, HOLD, jnp.int32))


REFERENCE: dict[str, Controller] = {
    "flat": flat_reference,
    "hill": hill_reference,
    "defense": defense_reference,
}
POLICIES = ("blob", "reference", "hold")


def get_controller(policy: str, map_name: str) -> Controller:
    """The scripted allied controller `policy` ('blob' | 'reference' | 'hold') for a map."""
    if policy == "blob":
        return blob
    if policy == "hold":
        return hold
    if policy == "reference":
        if map_name not in REFERENCE:
            raise ValueError(
                f"map {map_name!r} has no reference strategy; maps with one: {sorted(REFERENCE)}"
            )
        return REFERENCE[map_name]
    raise ValueError(f"policy {policy!r} is unknown; allowed: {', '.join(POLICIES)}")
