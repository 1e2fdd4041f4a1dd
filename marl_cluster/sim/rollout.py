"""Many battles at once: batched reset, `frame_skip` ticks per decision, whole scripted episodes.

The per-battle functions of `physics` and `maps` are vmapped over a leading battle axis and
scanned over time here; nothing loops over units or battles in Python.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from flax import struct

from marl_cluster import parallel
from marl_cluster.sim import maps, physics
from marl_cluster.sim.maps import Scenario
from marl_cluster.sim.scripted import Controller
from marl_cluster.sim.types import LOSS, RUNNING, TIMEOUT, WIN, BattleState, Orders, TickInfo


@struct.dataclass
class StepInfo:
    """Totals over the ticks of one decision, per battle."""

    damage_dealt: jnp.ndarray  # []
    damage_taken: jnp.ndarray  # []


@struct.dataclass
class Trajectory:
    """Battles sampled once per decision, for behaviour analysis: T decisions, B battles, U units."""

    pos: jnp.ndarray  # [T+1, B, U, 2] positions at the start and after every decision
    hp: jnp.ndarray  # [T+1, B, U] health + shields (0: dead)
    outcome: jnp.ndarray  # [B] int32 at the end


def reset_batch(key: jax.Array, scenario: Scenario, n_battles: int) -> BattleState:
    """`n_battles` fresh battles; every leaf gets a leading [B] axis."""
    return jax.vmap(maps.reset, in_axes=(0, None))(jax.random.split(key, n_battles), scenario)


def set_ally_orders(state: BattleState, orders: Orders, n_allies: int) -> BattleState:
    """Replace the allies' orders ([A] leaves) and keep the enemies' standing orders."""
    o = state.orders
    return state.replace(
        orders=Orders(
            target=o.target.at[:n_allies].set(orders.target),
            stance=o.stance.at[:n_allies].set(orders.stance),
        )
    )


def run_ticks_kept(state: BattleState, scenario: Scenario, n_ticks: int):
    """Advance one battle `n_ticks` ticks: (final state, summed `StepInfo`, (the state after each
    tick [n_ticks], each tick's `TickInfo` [n_ticks])). Unused, the per-tick outputs cost nothing
    under jit (the scan's unused outputs are dropped)."""

    def body(s, _):
        s, info = physics.tick(s, scenario.params)
        return s, (s, info)

    state, (states, infos) = jax.lax.scan(body, state, None, length=n_ticks)
    summed = StepInfo(damage_dealt=infos.damage_dealt.sum(), damage_taken=infos.damage_taken.sum())
    return state, summed, (states, infos)


def run_ticks(state: BattleState, scenario: Scenario, n_ticks: int) -> tuple[BattleState, StepInfo]:
    """Advance one battle `n_ticks` ticks, summing the damage of each tick."""
    return run_ticks_kept(state, scenario, n_ticks)[:2]


def decision_step(
    state: BattleState, scenario: Scenario, controller: Controller, frame_skip: int
) -> tuple[BattleState, StepInfo]:
    """One battle: the controller orders the allies, then `frame_skip` ticks pass."""
    state = set_ally_orders(state, controller(state, scenario), scenario.n_allies)
    return run_ticks(state, scenario, frame_skip)


def n_decisions(scenario: Scenario, frame_skip: int) -> int:
    """Decisions needed for any episode to finish (by the time limit at the latest)."""
    return scenario.params.n_decisions(frame_skip)


def batched_decision_step(
    state: BattleState, scenario: Scenario, controller: Controller, frame_skip: int, chunk: int | None = None
) -> tuple[BattleState, StepInfo]:
    """`decision_step` for a [B] batch of battles, `chunk` battles at a time (see `in_chunks`;
    None: `parallel.cache_battles` of the battle's units)."""
    step = jax.vmap(lambda s: decision_step(s, scenario, controller, frame_skip))
    return parallel.in_chunks(step, state, chunk or parallel.cache_battles(state.pos.shape[1]))


def make_play(
    scenario: Scenario,
    controller: Controller,
    n_battles: int,
    frame_skip: int = 8,
    chunk: int | None = None,
    devices: list | None = None,
) -> Callable[[jax.Array], BattleState]:
    """A jitted `key -> final states [B]` that plays `n_battles` episodes to their end, the battles
    sharded over `devices` (default: the first local device)."""
    devices = devices or jax.local_devices()[:1]
    parallel.check_divisible("n_battles", n_battles, len(devices))
    n_dec = n_decisions(scenario, frame_skip)

    def run(state):
        def body(s, _):
            return batched_decision_step(s, scenario, controller, frame_skip, chunk)[0], None

        return jax.lax.scan(body, state, None, length=n_dec)[0]

    run = parallel.over_devices(run, devices)
    return jax.jit(lambda key: run(reset_batch(key, scenario, n_battles)))


def make_trajectories(
    scenario: Scenario, controller: Controller, n_battles: int, frame_skip: int = 8
) -> Callable[[jax.Array], Trajectory]:
    """A jitted `key -> Trajectory` of `n_battles` scripted episodes played to their end."""
    n_dec = n_decisions(scenario, frame_skip)
    step = jax.vmap(lambda s: decision_step(s, scenario, controller, frame_skip)[0])

    def run(key):
        state = reset_batch(key, scenario, n_battles)

        def body(s, _):
            s = step(s)
            return s, (s.pos, s.health + s.shield)

        final, (pos, hp) = jax.lax.scan(body, state, None, length=n_dec)
        return Trajectory(
            pos=jnp.concatenate([state.pos[None], pos]),
            hp=jnp.concatenate([(state.health + state.shield)[None], hp]),
            outcome=final.outcome,
        )

    return jax.jit(run)


def record_episode(
    key: jax.Array, scenario: Scenario, controller: Controller, frame_skip: int = 8
) -> tuple[BattleState, TickInfo]:
    """One episode tick by tick, for the viewer: states [T+1] (incl. the start) and infos [T]."""
    state0 = maps.reset(key, scenario)

    def body(s, t):
        s = jax.lax.cond(
            t % frame_skip == 0,
            lambda s: set_ally_orders(s, controller(s, scenario), scenario.n_allies),
            lambda s: s,
            s,
        )
        s2, info = physics.tick(s, scenario.params)
        return s2, (s2, info)

    _, (states, infos) = jax.lax.scan(body, state0, jnp.arange(scenario.params.time_limit))
    states = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), state0, states)
    return states, infos


def summarize(final: BattleState, n_allies: int) -> dict[str, float]:
    """Win / loss / time-out rates and surviving allies of finished battles ([B] leaves)."""
    out = final.outcome
    n = out.shape[0]
    alive = (final.health[:, :n_allies] > 0).sum(1)
    return {
        "episodes": int(n),
        "win_rate": float((out == WIN).mean()),
        "loss_rate": float((out == LOSS).mean()),
        "timeout_rate": float((out == TIMEOUT).mean()),
        "unfinished_rate": float((out == RUNNING).mean()),
        "mean_allies_alive": float(alive.mean()),
        "mean_enemies_alive": float((final.health[:, n_allies:] > 0).sum(1).mean()),
    }
