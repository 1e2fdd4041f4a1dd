"""How a unit follows its order point (MOVE, ATTACK_MOVE, HOLD) and whom it shoots (closest,
weakest): a few units on an empty map, each case computed by hand from the Stalker's stats.

Stalker: range 6 edge to edge, radius 0.625, so weapon reach is 7.25 between centres; attack-move
acquires targets 9 cells edge to edge away (10.25 between centres); speed 4.13 cells/s at 16 ticks
a second is 0.258125 cells a tick; a shot every ceil(1.34 * 16) = 22 ticks.
"""

from __future__ import annotations

import numpy as np
import pytest

from marl_cluster.sim import maps
from marl_cluster.sim.types import ATTACK_MOVE, HOLD, MOVE
from marl_cluster.sim.units import STALKER
from tests.conftest import ARENA, arena, place, tick

STEP = STALKER.speed / 16  # cells a tick
REACH = STALKER.range + 2 * STALKER.radius  # 7.25 between centres
ACQUIRE = maps.ACQUIRE_RANGE + 2 * STALKER.radius  # 10.25 between centres


def run(state, params, n):
    """`n` ticks; the positions after each ([n, U, 2]) and the shots each unit fired ([U])."""
    pos, shots = [], np.zeros(state.pos.shape[0], int)
    for _ in range(n):
        state, info = tick(state, params)
        pos.append(np.asarray(state.pos))
        shots += np.asarray(info.fired)
    return state, np.stack(pos), shots


@pytest.mark.parametrize("stance", [MOVE, ATTACK_MOVE, HOLD])
def test_each_stance_with_an_enemy_in_range(duel, stance):
    """An ally ordered to (30, 20) with a holding enemy 5 cells away, in range. Tick 1 both fire
    and stand. MOVE then walks on towards its target while the weapon cools (into the enemy: 7
    ticks later it is 7 steps on); ATTACK_MOVE stops because an enemy is in range; HOLD never
    moves. Every stance fires again when the weapon is ready (tick 23)."""
    s = place(duel, [[10.0, 20.0], [15.0, 20.0]], stance=[stance, HOLD], targets=[[30.0, 20.0], [15.0, 20.0]])
    _, pos, shots = run(s, duel.params, 23)
    np.testing.assert_allclose(pos[0, 0], [10.0, 20.0])  # tick 1: fired, so did not move
    if stance == MOVE:
        np.testing.assert_allclose(pos[7, 0], [10.0 + 7 * STEP, 20.0], atol=1e-4)
        gap = np.linalg.norm(pos[21, 0] - pos[21, 1]) - 2 * STALKER.radius
        assert gap < 2 * STEP  # it walked right up to the enemy between shots (and no further)
        assert gap > -0.05
    else:
        np.testing.assert_allclose(pos[:, 0], np.broadcast_to([10.0, 20.0], pos[:, 0].shape))
    np.testing.assert_allclose(pos[:, 1], np.broadcast_to([15.0, 20.0], pos[:, 1].shape), atol=1e-4)
    assert shots.tolist() == [2, 2]


def test_attack_move_chases_an_enemy_within_acquire_range_then_stops_in_range(duel):
    """Ordered north to (10, 35), an attack-moving ally with a holding enemy 9 cells east (inside
    the 10.25 acquire distance, outside the 7.25 reach) walks east instead: 7 steps bring it from 9
    to 9 - 7 * 0.258125 = 7.193 cells, in range, where it stops and fires on tick 8."""
    s = place(duel, [[10.0, 20.0], [19.0, 20.0]], stance=[ATTACK_MOVE, HOLD], targets=[[10.0, 35.0], [19.0, 20.0]])
    _, pos, shots = run(s, duel.params, 40)
    for t in range(7):
        np.testing.assert_allclose(pos[t, 0], [10.0 + (t + 1) * STEP, 20.0], atol=1e-4)
    assert 9.0 - 6 * STEP > REACH >= 9.0 - 7 * STEP  # the hand count above
    np.testing.assert_allclose(pos[7:, 0], np.broadcast_to([10.0 + 7 * STEP, 20.0], pos[7:, 0].shape), atol=1e-4)
    assert shots.tolist() == [2, 2]  # ticks 8 and 30, both sides (the enemy's reach is the same)


def test_attack_move_ignores_an_enemy_beyond_acquire_range(duel):
    """The same order with the enemy 11 cells away (> 10.25): the ally walks north to its target."""
    s = place(duel, [[10.0, 20.0], [21.0, 20.0]], stance=[ATTACK_MOVE, HOLD], targets=[[10.0, 35.0], [21.0, 20.0]])
    _, pos, shots = run(s, duel.params, 10)
    assert 11.0 > ACQUIRE
    np.testing.assert_allclose(pos[:, 0, 0], 10.0, atol=1e-5)
    np.testing.assert_allclose(pos[:, 0, 1], 20.0 + STEP * np.arange(1, 11), atol=1e-4)
    assert shots.sum() == 0


def test_move_ignores_an_enemy_within_acquire_range(duel):
    """MOVE does not chase: with the enemy 9 cells east it walks north to its target."""
    s = place(duel, [[10.0, 20.0], [19.0, 20.0]], stance=[MOVE, HOLD], targets=[[10.0, 35.0], [19.0, 20.0]])
    _, pos, _ = run(s, duel.params, 10)
    np.testing.assert_allclose(pos[:, 0, 0], 10.0, atol=1e-5)
    np.testing.assert_allclose(pos[:, 0, 1], 20.0 + STEP * np.arange(1, 11), atol=1e-4)


def test_a_walk_stops_on_the_target(duel):
    """A MOVE order 1 cell away: 3 full steps, then the last 0.225 cells, then it stays."""
    s = place(duel, [[10.0, 20.0], [35.0, 20.0]], stance=[MOVE, HOLD], targets=[[11.0, 20.0], [35.0, 20.0]])
    _, pos, _ = run(s, duel.params, 8)
    np.testing.assert_allclose(pos[:3, 0, 0], 10.0 + STEP * np.arange(1, 4), atol=1e-5)
    np.testing.assert_allclose(pos[3:, 0], np.broadcast_to([11.0, 20.0], pos[3:, 0].shape), atol=1e-5)


def test_hold_never_moves_even_with_a_far_target_and_an_enemy_near():
    """Holding units given far-off targets, one enemy in acquire range, another walking up to
    them: over 60 ticks neither holding unit moves."""
    sc = arena(2, 1)
    s = place(sc, [[10.0, 15.0], [10.0, 25.0], [19.0, 20.0]], stance=[HOLD, HOLD, MOVE],
              targets=[[35.0, 35.0], [1.0, 1.0], [10.0, 20.0]])
    _, pos, shots = run(s, sc.params, 60)
    np.testing.assert_allclose(pos[:, :2], np.broadcast_to(s.pos[:2], pos[:, :2].shape))
    assert pos[-1, 2, 0] < 15.0  # the enemy did come up to them
    assert shots[:2].sum() > 0  # and the holding units fired at it


# ------------------------------------------------------------------------------- targeting
# one shooter at (10, 20) and four targets: the nearest at full health, two wounded ones in range
# (equal health, the nearer of them at (16, 20)) and a nearly dead one out of range
SHOOTER = [10.0, 20.0]
TARGETS = [[14.0, 20.0], [16.5, 22.0], [16.0, 20.0], [25.0, 20.0]]
TARGET_HP = [(80.0, 80.0), (50.0, 0.0), (50.0, 0.0), (1.0, 0.0)]  # (health, shield)


def _targeting_case(side: str, rule: str):
    """The shooter on `side` ('ally' or 'enemy'), the four targets on the other."""
    if side == "ally":
        sc = maps.make_scenario(ARENA, 1, 4, ally_targeting=rule)
        positions, shooter, first = [SHOOTER] + TARGETS, 0, 1
    else:
        sc = maps.make_scenario(ARENA, 4, 1, enemy_targeting=rule)
        positions, shooter, first = TARGETS + [SHOOTER], 4, 0
    s = place(sc, positions)
    hp = np.asarray(s.health).copy()
    sh = np.asarray(s.shield).copy()
    for i, (h, shield) in enumerate(TARGET_HP):
        hp[first + i], sh[first + i] = h, shield
    return sc, s.replace(health=hp, shield=sh), shooter, first


@pytest.mark.parametrize("side", ["ally", "enemy"])
@pytest.mark.parametrize("rule, chosen", [("closest", 0), ("weakest", 2)])
def test_targeting_rule_picks_the_enemy_it_names(side, rule, chosen):
    """`closest` shoots the nearest enemy (full health, 4 cells); `weakest` the lowest health +
    shield in range: of the two at 50 the nearer (6 cells, not 6.8), never the one at 1 out of
    range (15 cells). The hit lands there: 18 on a full shield, or 18 - 1 armor on bare health."""
    sc, s, shooter, first = _targeting_case(side, rule)
    s1, info = tick(s, sc.params)
    assert bool(info.fired[shooter])
    assert int(info.shot_target[shooter]) == first + chosen
    lost = (np.asarray(s.health) + np.asarray(s.shield)) - (np.asarray(s1.health) + np.asarray(s1.shield))
    expect = np.zeros(4)
    expect[chosen] = 18.0 if rule == "closest" else 17.0
    np.testing.assert_allclose(lost[first:first + 4], expect, atol=1e-5)


def test_weakest_with_nothing_in_range_fires_at_nothing():
    sc = maps.make_scenario(ARENA, 1, 1, ally_targeting="weakest")
    s = place(sc, [[10.0, 20.0], [10.0 + REACH + 0.01, 20.0]])
    _, info = tick(s, sc.params)
    assert not np.asarray(info.fired).any()
    assert np.asarray(info.shot_target).tolist() == [-1, -1]
