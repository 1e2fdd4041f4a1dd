"""Shared fixtures: small scenarios and compiled functions reused across tests (compiles are slow)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from marl_cluster.sim import maps, physics
from marl_cluster.sim.formations import Block
from marl_cluster.sim.maps import MapSpec, Squad
from marl_cluster.sim.types import HOLD, BattleState, Orders

# one battle's tick, jitted once for every test file (a jit wrapper keeps its own cache of compiles)
tick = jax.jit(physics.tick)

ARENA = MapSpec(
    name="arena",
    size=(40.0, 40.0),
    allies=Block(center=(10.0, 20.0), cols=2),
    squads=(Squad(Block(center=(30.0, 20.0), cols=2), "hold"),),
    n_allies=2,
    n_enemies=2,
    time_limit_s=120.0,
    army_jitter=0.0,
    unit_jitter=0.0,
)


def arena(n_allies: int = 1, n_enemies: int = 1) -> maps.Scenario:
    """An empty 40x40 map without jitter, for hand-computed cases."""
    return maps.make_scenario(ARENA, n_allies, n_enemies)


def place(scenario: maps.Scenario, positions, stance=None, targets=None) -> BattleState:
    """A fresh battle with units at `positions` ([U, 2]); by default everyone holds."""
    s = maps.reset(jax.random.PRNGKey(0), scenario)
    pos = jnp.asarray(positions, jnp.float32)
    u = pos.shape[0]
    stance = jnp.full(u, HOLD, jnp.int32) if stance is None else jnp.asarray(stance, jnp.int32)
    targets = pos if targets is None else jnp.asarray(targets, jnp.float32)
    return s.replace(pos=pos, orders=Orders(target=targets, stance=stance))


def run_until_done(state, params, max_ticks=2000):
    """Tick one battle until it ends; returns the final state and attacks made per unit."""
    import numpy as np

    from marl_cluster.sim.types import RUNNING

    shots = np.zeros(state.pos.shape[0], int)
    for _ in range(max_ticks):
        state, info = tick(state, params)
        shots += np.asarray(info.fired)
        if int(state.outcome) != RUNNING:
            break
    return state, shots


@pytest.fixture(scope="session")
def duel():
    return arena(1, 1)


def pytest_configure(config):
    """Share compiled programs between tests (and test runs) through JAX's persistent cache."""
    import os
    import tempfile

    cache = os.path.join(tempfile.gettempdir(), "marl_cluster_jax_cache")
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    # and the JAX processes the tests start (runs, distributed workers, run.sh's chain) inherit it:
    # a repeated program then loads in about a second instead of compiling for 30-50 s
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", cache)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
