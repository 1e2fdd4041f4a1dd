"""Invariants under long random play, and jit / vmap / seeding consistency."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marl_cluster.config import SimConfig
from marl_cluster.sim import maps, physics, rollout, scripted, terrain
from marl_cluster.sim.types import Orders

N_BATTLES, N_DECISIONS, FRAME_SKIP = 6, 40, 8
OVERLAP_TOL = 0.4  # cells of the 1.25 contact distance; pushes in dense crowds leave small overlaps


def random_orders(key, state, scenario):
    """Random targets anywhere on the map with random stances, for the allies."""
    na = scenario.n_allies
    k1, k2 = jax.random.split(key)
    target = jax.random.uniform(k1, (na, 2)) * scenario.params.size
    stance = jax.random.randint(k2, (na,), 0, 3)
    return Orders(target=target, stance=stance)


def play_random(scenario, key):
    """States after every tick, [T, B, ...], under random allied orders changed every decision."""
    k0, k1 = jax.random.split(key)
    state = rollout.reset_batch(k0, scenario, N_BATTLES)

    def decision(s, k):
        orders = jax.vmap(random_orders, in_axes=(0, 0, None))(jax.random.split(k, N_BATTLES), s, scenario)
        s = jax.vmap(rollout.set_ally_orders, in_axes=(0, 0, None))(s, orders, scenario.n_allies)

        def tick(s, _):
            s, _ = jax.vmap(physics.tick, in_axes=(0, None))(s, scenario.params)
            return s, s

        return jax.lax.scan(tick, s, None, length=FRAME_SKIP)

    _, states = jax.lax.scan(decision, state, jax.random.split(k1, N_DECISIONS))
    states = jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), states)
    return state, states


@pytest.fixture(scope="module", params=["hill", "defense", "flat"])
def random_play(request):
    scenario = maps.make_scenario(request.param)
    start, states = jax.jit(lambda k: play_random(scenario, k))(jax.random.PRNGKey(7))
    to_np = lambda t: jax.tree_util.tree_map(np.asarray, t)
    return scenario, to_np(start), to_np(states)


def test_no_nan_and_health_in_bounds(random_play):
    scenario, _, st = random_play
    for leaf in jax.tree_util.tree_leaves(st):
        assert np.isfinite(leaf.astype(np.float64)).all()
    u = scenario.params.units
    assert (st.health >= 0).all() and (st.health <= np.asarray(u.max_health) + 1e-5).all()
    assert (st.shield >= 0).all() and (st.shield <= np.asarray(u.max_shield) + 1e-5).all()
    assert (np.diff(st.health, axis=0) <= 1e-6).all()  # nothing heals


def test_something_happened(random_play):
    _, start, st = random_play
    assert (st.health[-1] < start.health).any(), "random play should see some fighting"
    assert np.abs(st.pos[-1] - start.pos).max() > 5.0


def test_no_unit_inside_terrain_or_off_the_map(random_play):
    scenario, _, st = random_play
    p = scenario.params
    r = np.asarray(p.units.radius)
    pos = st.pos.reshape(-1, st.pos.shape[-2], 2)
    inside = jax.vmap(terrain.inside, in_axes=(0, None, None))(pos, jnp.asarray(r), p.terrain)
    assert not np.asarray(inside).any()
    size = np.asarray(p.size)
    assert (pos >= r[:, None] - 1e-4).all() and (pos <= size - r[:, None] + 1e-4).all()


def test_dead_units_are_frozen(random_play):
    _, _, st = random_play
    dead_before = st.health[:-1] <= 0
    moved = np.abs(st.pos[1:] - st.pos[:-1]).max(-1) > 0
    assert not (dead_before & moved).any()


def test_alive_units_do_not_overlap_beyond_tolerance(random_play):
    scenario, _, st = random_play
    r = np.asarray(scenario.params.units.radius)
    pos = st.pos.reshape(-1, st.pos.shape[-2], 2)
    alive = (st.health > 0).reshape(-1, st.pos.shape[-2])
    d = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1)
    need = r[:, None] + r[None, :]
    both = alive[:, :, None] & alive[:, None, :] & ~np.eye(len(r), dtype=bool)
    overlap = np.where(both, need - d, 0.0)
    assert overlap.max() < OVERLAP_TOL, f"max overlap {overlap.max():.3f}"


@pytest.fixture(scope="module")
def mid_battle():
    scenario = maps.make_scenario("hill")
    _, states = jax.jit(lambda k: play_random(scenario, k))(jax.random.PRNGKey(3))
    return scenario, jax.tree_util.tree_map(lambda a: a[150], states)  # [B] battles in contact


@pytest.mark.slow  # ~50 s: eager mode compiles every primitive it meets once
def test_jit_equals_no_jit(mid_battle):
    scenario, batch = mid_battle
    one = jax.tree_util.tree_map(lambda a: a[0], batch)
    jitted = jax.jit(physics.tick)(one, scenario.params)
    with jax.disable_jit():
        plain = physics.tick(one, scenario.params)
    for a, b in zip(jax.tree_util.tree_leaves(jitted), jax.tree_util.tree_leaves(plain)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5)


def test_vmapped_equals_single(mid_battle):
    scenario, batch = mid_battle
    tick = jax.jit(physics.tick)
    batched = jax.jit(jax.vmap(physics.tick, in_axes=(0, None)))(batch, scenario.params)
    for i in range(N_BATTLES):
        single = tick(jax.tree_util.tree_map(lambda a, i=i: a[i], batch), scenario.params)
        for a, b in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(single)):
            np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), rtol=1e-5, atol=1e-5)


def test_chunked_equals_unchunked(mid_battle):
    from marl_cluster.sim import scripted

    scenario, batch = mid_battle
    whole = jax.jit(lambda s: rollout.batched_decision_step(s, scenario, scripted.blob, 4, chunk=N_BATTLES))
    parts = jax.jit(lambda s: rollout.batched_decision_step(s, scenario, scripted.blob, 4, chunk=2))
    for a, b in zip(jax.tree_util.tree_leaves(whole(batch)), jax.tree_util.tree_leaves(parts(batch))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5)


def test_same_key_same_battle_and_spawns_vary():
    scenario = maps.make_scenario("defense")
    reset = jax.jit(lambda k: rollout.reset_batch(k, scenario, 64))
    a, b = reset(jax.random.PRNGKey(1)), reset(jax.random.PRNGKey(1))
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    c = reset(jax.random.PRNGKey(2))
    assert not np.allclose(np.asarray(a.pos), np.asarray(c.pos))
    # defense splits the enemy between its lanes differently from episode to episode
    na = scenario.n_allies
    left = (np.asarray(a.pos[:, na:, 0]) < 32).sum(1)
    assert len(np.unique(left)) > 5


def test_spawns_are_legal_on_every_map():
    for name in maps.MAPS:
        scenario = maps.make_scenario(name)
        s = jax.jit(lambda k, sc=scenario: rollout.reset_batch(k, sc, 128))(jax.random.PRNGKey(0))
        r = scenario.params.units.radius
        inside = jax.vmap(terrain.inside, in_axes=(0, None, None))(s.pos, r, scenario.params.terrain)
        assert not np.asarray(inside).any(), name
        d = np.linalg.norm(np.asarray(s.pos)[:, :, None] - np.asarray(s.pos)[:, None, :], axis=-1)
        d[:, np.arange(d.shape[1]), np.arange(d.shape[1])] = np.inf
        assert d.min() >= 2 * float(r[0]) - 1e-4, name


def test_spawn_curriculum_moves_only_the_allies_and_stays_legal():
    """reset(..., spread=p): about a fraction p of the allied blocks start elsewhere in the map's
    spawn_region, every start is legal, and nothing else about the battle changes."""
    scenario = maps.make_scenario("hill")
    keys = jax.random.split(jax.random.PRNGKey(3), 512)
    usual = jax.vmap(lambda k: maps.reset(k, scenario))(keys)
    spread = jax.vmap(lambda k: maps.reset(k, scenario, 0.5))(keys)
    na = scenario.n_allies
    moved = np.abs(np.asarray(usual.pos[:, :na] - spread.pos[:, :na])).max(axis=(1, 2)) > 1e-5
    assert 0.4 < moved.mean() < 0.6
    np.testing.assert_array_equal(np.asarray(usual.pos[:, na:]), np.asarray(spread.pos[:, na:]))
    # the block moves rigidly: every unit by the same shift
    shift = np.asarray(spread.pos[:, :na] - usual.pos[:, :na])
    np.testing.assert_allclose(shift, np.broadcast_to(shift[:, :1], shift.shape), atol=1e-4)
    centre = np.asarray(spread.pos[moved, :na].mean(1))
    x0, y0, x1, y1 = maps.HILL.spawn_region
    j = maps.HILL.army_jitter + 1e-3
    assert (centre[:, 0] >= x0 - j).all() and (centre[:, 0] <= x1 + j).all()
    assert (centre[:, 1] >= y0 - j).all() and (centre[:, 1] <= y1 + j).all()
    assert np.ptp(centre[:, 1]) > 0.8 * (y1 - y0)  # it does reach both ends of the ridge
    r = scenario.params.units.radius
    inside = jax.vmap(terrain.inside, in_axes=(0, None, None))(spread.pos, r, scenario.params.terrain)
    assert not np.asarray(inside).any()
    p = np.asarray(spread.pos)
    assert p.min() >= float(r[0]) and (p[..., 0].max() <= 64 - float(r[0])) and (p[..., 1].max() <= 48 - float(r[0]))
    # spread 0 is the usual start exactly, and a map without a region ignores spread
    same = jax.vmap(lambda k: maps.reset(k, scenario, 0.0))(keys)
    np.testing.assert_array_equal(np.asarray(same.pos), np.asarray(usual.pos))
    flat = maps.make_scenario("flat")
    a = maps.reset(keys[0], flat)
    b = maps.reset(keys[0], flat, 1.0)
    np.testing.assert_array_equal(np.asarray(a.pos), np.asarray(b.pos))


def test_spawn_region_that_does_not_fit_is_refused():
    import dataclasses

    bad = dataclasses.replace(maps.HILL, spawn_region=(6.0, 9.0, 29.0, 39.0))  # the block would touch the ridge
    with pytest.raises(ValueError, match="spawn_region"):
        maps.make_scenario(bad)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"map": "moon"}, "map"),
        ({"n_battles": 0}, "n_battles"),
        ({"n_battles": -4}, "n_battles"),
        ({"n_allies": 0}, "n_allies"),
        ({"n_enemies": -1}, "n_enemies"),
        ({"frame_skip": 0}, "frame_skip"),
        ({"ally_targeting": "random"}, "ally_targeting"),
    ],
)
def test_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        maps.scenario_for(SimConfig(**kwargs))


def test_too_many_units_for_the_map():
    with pytest.raises(ValueError, match="cannot place 400 units"):
        maps.scenario_for(SimConfig(map="hill", n_allies=400))
    with pytest.raises(ValueError, match="unknown"):
        maps.get_map("moon")


def test_trajectories_end_where_the_played_episodes_end():
    scenario = maps.make_scenario("skirmish")
    key = jax.random.PRNGKey(5)
    tr = rollout.make_trajectories(scenario, scripted.blob, 8)(key)
    final = rollout.make_play(scenario, scripted.blob, 8)(key)
    np.testing.assert_array_equal(np.asarray(tr.outcome), np.asarray(final.outcome))
    np.testing.assert_allclose(np.asarray(tr.pos[-1]), np.asarray(final.pos), atol=1e-5)
    u = scenario.params.units
    np.testing.assert_allclose(np.asarray(tr.hp[0]), np.broadcast_to(u.max_health + u.max_shield, tr.hp[0].shape))
    assert tr.pos.shape[0] == rollout.n_decisions(scenario, 8) + 1
