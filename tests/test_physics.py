"""Hand-computed cases for one world tick."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marl_cluster.sim.types import LOSS, MOVE, WIN
from marl_cluster.sim.units import STALKER
from tests.conftest import arena, place, run_until_done, tick


def ticks_per_shot() -> int:
    return int(np.ceil(STALKER.cooldown * 16 - 1e-9))


def test_duel_takes_the_shots_the_table_implies_and_both_die(duel):
    # 18 a hit off shields (13 + 5 armored bonus, shields ignore armor): 4 hits leave 8 shield;
    # the 5th breaks it and puts 18 - 8 - 1 = 9 on health (71 left); 17 a hit after: 5 more.
    state = place(duel, [[10.0, 20.0], [15.0, 20.0]])
    final, shots = run_until_done(state, duel.params)
    assert shots.tolist() == [10, 10]
    assert np.all(np.asarray(final.health) == 0)  # simultaneous: a mutual kill
    assert int(final.outcome) == LOSS  # no ally survives, so it is not a win
    assert int(final.tick) == 9 * ticks_per_shot() + 1


def test_shield_then_armor_arithmetic(duel):
    state = place(duel, [[10.0, 20.0], [15.0, 20.0]])
    s = state
    for _ in range(4 * ticks_per_shot() + 1):  # 5 shots each
        s, _ = tick(s, duel.params)
    assert float(s.shield[1]) == 0.0
    assert float(s.health[1]) == pytest.approx(71.0)
    s1, _ = tick(state, duel.params)
    assert float(s1.shield[0]) == pytest.approx(62.0) and float(s1.health[0]) == 80.0


def test_range_is_edge_to_edge(duel):
    reach = STALKER.range + 2 * STALKER.radius  # 7.25 between centres
    s_in = place(duel, [[10.0, 20.0], [10.0 + reach, 20.0]])
    s_out = place(duel, [[10.0, 20.0], [10.0 + reach + 1e-3, 20.0]])
    _, info_in = tick(s_in, duel.params)
    _, info_out = tick(s_out, duel.params)
    assert np.asarray(info_in.fired).tolist() == [True, True]
    assert np.asarray(info_out.fired).tolist() == [False, False]


def test_firing_unit_does_not_move_but_cooling_unit_does(duel):
    target = [[30.0, 20.0], [15.0, 20.0]]
    s = place(duel, [[10.0, 20.0], [15.0, 20.0]], stance=[MOVE, 2], targets=target)
    s1, info = tick(s, duel.params)
    assert bool(info.fired[0])
    assert np.allclose(s1.pos[0], [10.0, 20.0])
    s2, info2 = tick(s1, duel.params)  # weapon cooling: walks towards its target
    assert not bool(info2.fired[0])
    assert float(s2.pos[0, 0]) == pytest.approx(10.0 + STALKER.speed / 16, abs=1e-5)


def test_two_on_one_kills_in_half_the_shots():
    sc = arena(2, 1)
    state = place(sc, [[10.0, 19.0], [10.0, 21.0], [15.0, 20.0]])
    final, shots = run_until_done(state, sc.params)
    assert int(final.outcome) == WIN
    # 10 hits are needed; two shooters land them in 5 volleys, the target answers 5 times
    assert shots.tolist() == [5, 5, 5]


def test_dead_units_are_frozen_and_untargeted():
    sc = arena(1, 2)
    state = place(sc, [[10.0, 20.0], [14.0, 20.0], [16.0, 20.0]])
    state = state.replace(health=state.health.at[1].set(0.0), shield=state.shield.at[1].set(0.0))
    s1, info = tick(state, sc.params)
    assert int(info.shot_target[0]) == 2  # the closer enemy is dead, so the far one is shot
    assert not bool(info.fired[1])
    assert np.allclose(s1.pos[1], state.pos[1])


def test_all_enemies_dead_is_a_win_without_nan(duel):
    state = place(duel, [[10.0, 20.0], [15.0, 20.0]])
    state = state.replace(health=state.health.at[1].set(0.0), shield=state.shield.at[1].set(0.0))
    s1, info = tick(state, duel.params)
    assert int(s1.outcome) == WIN
    for leaf in jax.tree_util.tree_leaves((s1, info)):
        assert not np.any(np.isnan(np.asarray(leaf, float)))


def test_finished_battle_is_frozen(duel):
    state = place(duel, [[10.0, 20.0], [15.0, 20.0]]).replace(outcome=jnp.int32(WIN))
    s1, info = tick(state, duel.params)
    assert int(s1.tick) == int(state.tick)
    assert float(info.damage_dealt) == 0.0 and not np.any(np.asarray(info.fired))


def test_coincident_units_separate_without_nan():
    sc = arena(2, 1)
    state = place(sc, [[10.0, 20.0], [10.0, 20.0], [35.0, 20.0]])
    s1, _ = tick(state, sc.params)
    d = float(jnp.linalg.norm(s1.pos[0] - s1.pos[1]))
    assert np.isfinite(d) and d == pytest.approx(2 * STALKER.radius, abs=1e-4)


def _collide_reference(x, y, mx, my, r, step, chased):
    """The collision rule of `physics._collide`, pair by pair in float64, as its docstring states it."""
    n = len(x)
    jx = x + np.arange(n) * 1e-5
    out_x, out_y = np.array(x, np.float64), np.array(y, np.float64)
    for i in range(n):
        away, along = np.zeros(2), np.zeros(2)
        for j in range(n):
            if j == i:
                continue
            c = np.array([jx[j] - jx[i], y[j] - y[i]])
            d2 = max(c @ c, 1e-12)
            d = np.sqrt(d2)
            rr = r[i] + r[j]
            away -= max(rr - d, 0.0) / d * c  # pushed apart by the overlap
            toward = mx[i] * c[0] + my[i] * c[1]
            if j != chased[i] and d < rr + step[i] + step[j] and toward > 0.0:
                along += toward / d2 * c  # the part of the move into a near unit
        nm = np.array([mx[i], my[i]]) - along
        keep = nm @ np.array([mx[i], my[i]]) > 0.0
        out_x[i] += (nm[0] if keep else 0.0) + 0.5 * away[0]
        out_y[i] += (nm[1] if keep else 0.0) + 0.5 * away[1]
    return out_x, out_y


def test_the_collision_pass_matches_a_pair_by_pair_reference_on_random_crowds():
    from marl_cluster.sim.physics import _collide

    rng = np.random.default_rng(7)
    n, batch = 14, 16
    x = rng.uniform(0.0, 4.0, (batch, n)).astype(np.float32)  # a tight crowd: many overlaps
    y = rng.uniform(0.0, 4.0, (batch, n)).astype(np.float32)
    ang = rng.uniform(0.0, 2 * np.pi, (batch, n))
    mx, my = (0.26 * np.cos(ang)).astype(np.float32), (0.26 * np.sin(ang)).astype(np.float32)
    r = np.where(rng.random((batch, n)) < 0.2, -1e3, 0.625).astype(np.float32)  # a fifth dead
    step = np.full((batch, n), 0.26, np.float32)
    chased = rng.integers(-1, n, (batch, n)).astype(np.int32)
    got_x, got_y = jax.jit(jax.vmap(_collide))(x, y, mx, my, r, step, chased)
    for b in range(batch):
        ref_x, ref_y = _collide_reference(x[b], y[b], mx[b], my[b], r[b], step[b], chased[b])
        np.testing.assert_allclose(np.asarray(got_x[b]), ref_x, atol=2e-4)
        np.testing.assert_allclose(np.asarray(got_y[b]), ref_y, atol=2e-4)
    one_x, _ = jax.jit(_collide)(x[3], y[3], mx[3], my[3], r[3], step[3], chased[3])  # unbatched, same
    np.testing.assert_allclose(np.asarray(one_x), np.asarray(got_x[3]), atol=1e-5)
