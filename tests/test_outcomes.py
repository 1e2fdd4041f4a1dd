"""How a battle ends besides a wipe-out: the enemy capturing the defense map's objective, and the
time limit (through the environment, with its time-out penalty)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marl_cluster.config import EnvConfig, SimConfig
from marl_cluster.env import ClusterEnv
from marl_cluster.sim import maps
from marl_cluster.sim.types import HOLD, LOSS, RUNNING, TIMEOUT
from tests.conftest import place, tick

POINT = maps.DEFENSE.objective  # (32, 10, radius 4)


@pytest.fixture(scope="module")
def defense():
    return maps.make_scenario("defense", 1, 1)


def ticks(state, params, n):
    out = []
    for _ in range(n):
        state, _ = tick(state, params)
        out.append((int(state.capture), int(state.outcome)))
    return state, out


def test_enemy_alone_on_the_point_takes_it_after_capture_ticks(defense):
    """capture_s = 2 s = 32 ticks: an enemy standing alone on the point (the ally far off in the
    left lane, out of range) counts 1, 2, ... 31 with the battle running; tick 32 is a LOSS."""
    n = defense.params.capture_ticks
    assert n == round(maps.DEFENSE.capture_s * 16) == 32
    s = place(defense, [[5.0, 60.0], [POINT[0], POINT[1]]], stance=[HOLD, HOLD])
    final, seen = ticks(s, defense.params, n + 3)
    assert seen[: n - 1] == [(t, RUNNING) for t in range(1, n)]
    assert seen[n - 1] == (n, LOSS)
    assert int(final.tick) == n  # frozen from the capture on
    assert float(final.health[0]) == 80.0  # lost without a shot fired


def test_an_ally_on_the_point_contests_it(defense):
    """An ally inside the radius (2.2 cells from the centre) stops the count; the two fight but
    neither dies in 40 ticks, so the battle runs on."""
    s = place(defense, [[33.0, 12.0], [POINT[0], POINT[1]]], stance=[HOLD, HOLD])
    final, seen = ticks(s, defense.params, 40)
    assert all(c == 0 and o == RUNNING for c, o in seen)
    assert float(final.health[0] + final.shield[0]) < 160.0  # they did fight


def test_leaving_the_point_resets_the_count(defense):
    """20 ticks held, one tick with the enemy 5 cells from the centre (outside the radius 4): the
    count is back to 0, and starts again from 1 when it returns."""
    s = place(defense, [[5.0, 60.0], [POINT[0], POINT[1]]], stance=[HOLD, HOLD])
    s, seen = ticks(s, defense.params, 20)
    assert seen[-1] == (20, RUNNING)
    off = s.replace(pos=s.pos.at[1].set(jnp.array([POINT[0], POINT[1] + 5.0])))
    s, seen = ticks(off, defense.params, 1)
    assert seen == [(0, RUNNING)]
    back = s.replace(pos=s.pos.at[1].set(jnp.array([POINT[0], POINT[1]])))
    _, seen = ticks(back, defense.params, 2)
    assert seen == [(1, RUNNING), (2, RUNNING)]


def test_a_map_without_objective_never_counts_a_capture(duel):
    """The arena has no objective (radius 0): an enemy standing anywhere never captures."""
    s = place(duel, [[5.0, 5.0], [20.0, 20.0]])
    final, seen = ticks(s, duel.params, 40)
    assert all(c == 0 and o == RUNNING for c, o in seen)


def test_time_limit_is_a_timeout_with_the_penalty_in_the_reward():
    """Skirmish (20 s = 320 ticks = 40 decisions of 8 ticks) with both sides standing off: the
    allies MOVE to their own group centres and the enemies hold 10+ cells away, so no shot is fired.
    Decisions 1-39 are running with reward 0; decision 40 ends at tick 320 as a TIMEOUT with reward
    exactly -timeout_penalty."""
    penalty = 0.375
    cfg = EnvConfig(sim=SimConfig(map="skirmish", n_battles=1), k=2, resolution=8, stance="move",
                    approach_shaping=0.0, timeout_penalty=penalty)
    env = ClusterEnv(cfg)
    params = env.default_params()
    n_dec = 40
    assert params.scenario.params.time_limit == n_dec * cfg.sim.frame_skip == 320

    @jax.jit
    def play(key):
        _, state = env.reset(key, params)

        def body(s, k):
            _, s, r, d, info = env.step_env(k, s, jnp.zeros(env.action_shape), params)
            return s, (r, d, info.timeout, info.damage_dealt + info.damage_taken, s.battle.outcome, s.battle.tick)

        return jax.lax.scan(body, state, jax.random.split(key, n_dec))

    final, (reward, done, timeout, damage, outcome, t) = play(jax.random.PRNGKey(0))
    reward, done, timeout, outcome, t = map(np.asarray, (reward, done, timeout, outcome, t))
    assert np.asarray(damage).sum() == 0.0  # the stand-off the case needs
    np.testing.assert_array_equal(t, 8 * np.arange(1, n_dec + 1))
    assert not done[:-1].any() and (outcome[:-1] == RUNNING).all() and not timeout[:-1].any()
    np.testing.assert_array_equal(reward[:-1], 0.0)
    assert done[-1] and timeout[-1] and outcome[-1] == TIMEOUT
    assert reward[-1] == pytest.approx(-penalty, abs=1e-7)
    assert float(final.episode_return) == pytest.approx(-penalty, abs=1e-7)
