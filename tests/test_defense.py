"""Defense's random enemy total (issue 13): the total varies per episode over the map's range, the
slots beyond it spawn dead and stay out of the battle, a key fixes the battle, and one group
standing at the point loses."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marl_cluster.sim import maps, physics
from marl_cluster.sim.types import ATTACK_MOVE, HOLD, LOSS, RUNNING, WIN


@pytest.fixture(scope="module")
def defense():
    return maps.make_scenario("defense")


@pytest.fixture(scope="module")
def spawned(defense):
    keys = jax.random.split(jax.random.PRNGKey(0), 2048)
    return jax.jit(jax.vmap(lambda k: maps.reset(k, defense)))(keys)


def test_total_is_drawn_per_episode_over_the_whole_range(defense, spawned):
    lo, hi = maps.DEFENSE.enemy_range
    assert hi > 45 and defense.n_enemies == hi == maps.DEFENSE.n_enemies
    na = defense.n_allies
    total = np.asarray(spawned.alive[:, na:].sum(1))
    assert total.min() == lo and total.max() == hi
    counts = np.bincount(total - lo, minlength=hi - lo + 1)
    assert (counts > 0).all()  # every total in the range occurs
    # uniform: 2048 draws over 21 values, about 98 each
    assert counts.min() > 55 and counts.max() < 150
    # the living enemies are the first `total` slots, split between the lanes
    alive = np.asarray(spawned.alive[:, na:])
    np.testing.assert_array_equal(alive, np.arange(defense.n_enemies)[None] < total[:, None])
    left = ((np.asarray(spawned.pos[:, na:, 0]) < 32) & alive).sum(1) / total
    assert left.min() < 0.25 and left.max() > 0.75
    assert np.asarray(spawned.alive[:, :na]).all()


def test_a_key_fixes_the_battle(defense):
    reset = jax.jit(lambda k: maps.reset(k, defense))
    a, b, c = reset(jax.random.PRNGKey(7)), reset(jax.random.PRNGKey(7)), reset(jax.random.PRNGKey(8))
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not np.array_equal(np.asarray(a.pos), np.asarray(c.pos))


def _ticks(state, params, n):
    def body(s, _):
        s, info = physics.tick(s, params)
        return s, (s, info)

    return jax.lax.scan(body, state, None, length=n)


def test_dead_spawned_enemies_never_act_and_are_never_targeted(defense):
    """A few battles played 40 s with every ally attack-moving at the living enemies: the slots
    beyond the total keep zero health and their spawn position, never fire and are never shot."""
    na = defense.n_allies
    keys = jax.random.split(jax.random.PRNGKey(3), 4)

    def play(key):
        s = maps.reset(key, defense)
        ealive = s.alive[na:]
        c = (s.pos[na:] * ealive[:, None]).sum(0) / ealive.sum()
        orders = s.orders.replace(target=s.orders.target.at[:na].set(c),
                                  stance=s.orders.stance.at[:na].set(ATTACK_MOVE))
        s = s.replace(orders=orders)
        return s, _ticks(s, defense.params, 640)[1]

    s0, (seen, info) = jax.jit(jax.vmap(play))(keys)
    dead0 = ~np.asarray(s0.alive[:, na:])  # [B, E]
    assert dead0.any(1).all()
    hp = np.asarray(seen.health[:, :, na:] + seen.shield[:, :, na:])  # [B, T, E]
    assert (hp[dead0[:, None, :].repeat(hp.shape[1], 1)] == 0).all()
    pos = np.asarray(seen.pos[:, :, na:])
    moved = np.abs(pos - np.asarray(s0.pos[:, None, na:])).max(axis=(1, 3))  # [B, E]
    assert (moved[dead0] == 0).all()
    assert (moved[~dead0] > 1).any()  # the living enemies did advance
    fired = np.asarray(info.fired[:, :, na:])
    assert not fired[dead0[:, None, :].repeat(fired.shape[1], 1)].any()
    shot = np.asarray(info.shot_target)  # [B, T, U]
    for b in range(len(keys)):
        dead_idx = na + np.flatnonzero(dead0[b])
        assert not np.isin(shot[b], dead_idx).any()
    assert np.asarray(info.fired[:, :, :na]).any()  # the allies did fight


def test_a_dead_spawned_enemy_does_not_hold_the_point(defense):
    na = defense.n_allies
    s = maps.reset(jax.random.PRNGKey(1), defense)
    dead = int(np.flatnonzero(~np.asarray(s.alive[na:]))[0]) + na
    live = 0 + na
    ox, oy = float(defense.params.objective[0]), float(defense.params.objective[1])
    # every ally holds well off the point; every enemy holds where it is
    pos = s.pos.at[:na, 0].add(-20.0).at[dead].set(jnp.asarray([ox, oy]))
    s = s.replace(pos=pos, orders=s.orders.replace(target=pos, stance=jnp.full_like(s.orders.stance, HOLD)))
    n = defense.params.capture_ticks + 5
    final, _ = jax.jit(lambda st: _ticks(st, defense.params, n))(s)
    assert int(final.capture) == 0 and int(final.outcome) == RUNNING
    # control: a living enemy in the same place takes the point
    pos = s.pos.at[live].set(jnp.asarray([ox, oy + 1.5]))
    final, _ = jax.jit(lambda st: _ticks(st, defense.params, n))(s.replace(pos=pos))
    assert int(final.outcome) == LOSS


def test_one_group_standing_at_the_point_loses():
    """k = 1, action 0 through the environment: the army waits at the point and is caught
    between the lanes (issue 13: a trivial policy wins <= 30 %)."""
    from marl_cluster import evaluation as ev

    env = ev.group_policy_env("defense", 1, "attack_move")
    play = ev.make_env_play(env, ev.group_actor(env, lambda g, b, sc, c: jnp.zeros_like(g.centers)), 64)
    out = np.asarray(play(None, jax.random.PRNGKey(0))["outcome"])
    assert (out == WIN).mean() <= 0.3


# a wall across a 40 x 40 map at y = 12-14 with a gap at x = 4-8, one ally holding below it and
# one attack-moving enemy above it, 8.5 cells from the ally: within acquire range, out of weapon range
def _walled(gates):
    from marl_cluster.sim.formations import Block
    from marl_cluster.sim.maps import MapSpec, Squad

    spec = MapSpec(name="walled", size=(40.0, 40.0), allies=Block(center=(20.0, 9.0), cols=1),
                   squads=(Squad(Block(center=(20.0, 17.5), cols=1), ATTACK_MOVE, (20.0, 2.0)),),
                   n_allies=1, n_enemies=1, terrain=((0.0, 12.0, 4.0, 14.0), (8.0, 12.0, 40.0, 14.0)),
                   gates=gates, time_limit_s=60.0, army_jitter=0.0, unit_jitter=0.0)
    s = maps.make_scenario(spec, 1, 1)
    state = maps.reset(jax.random.PRNGKey(0), s)
    stance = jnp.asarray([HOLD, ATTACK_MOVE], jnp.int32)
    return s, state.replace(orders=state.orders.replace(stance=stance))


def _play(scenario, state, ticks):
    tick = jax.jit(physics.tick)
    path = []
    for _ in range(ticks):
        state, _ = tick(state, scenario.params)
        path.append(np.asarray(state.pos[1]))
    return np.stack(path)


def test_without_a_gate_an_enemy_chases_through_the_wall_and_sticks():
    path = _play(*_walled(()), 60)
    np.testing.assert_allclose(path[-1, 0], 20.0, atol=1e-4)  # straight at the ally...
    assert path[-1, 1] > 14.0 and abs(path[-1, 1] - path[-20, 1]) < 1e-4  # ...pressed on the wall's top


def test_a_gate_leads_the_enemy_through_the_gap_and_then_it_chases():
    path = _play(*_walled(((0.0, 12.0, 40.0, 40.0, 6.0, 10.0),)), 120)
    below = np.nonzero(path[:, 1] < 12.0)[0]
    assert below.size, "the enemy never came through the gap"
    assert np.all(np.abs(path[below[0] - 1:below[0] + 1, 0] - 6.0) < 2.0)  # through the gap's middle
    assert path[-1, 0] > 8.0  # then it turned for the ally (acquire range), not on to the waypoint
