"""One world tick of one battle: targeting, firing, damage, movement, collisions, terrain, outcome.

Every choice (who fires, at whom, where to walk) is made from the start-of-tick state and all
damage lands at once, so the result does not depend on the order units are listed in and two units
can kill each other in the same tick. The functions here are written for a single battle and
vmapped by `sim.batch`.

Only cross-team distances are needed for targeting: the `[A, E]` matrix serves allies choosing
enemies (reduce over E) and enemies choosing allies (reduce over A).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from marl_cluster.sim import terrain
from marl_cluster.sim.types import (
    ATTACK_MOVE,
    HOLD,
    LOSS,
    RUNNING,
    TIMEOUT,
    WIN,
    BattleState,
    SimParams,
    TickInfo,
)

_READY_EPS = 1e-6
_MIN_HIT = 0.5  # armor never reduces a hit on health below this


def _choose(score: jnp.ndarray, allowed: jnp.ndarray, axis: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """One-hot of the lowest `score` among `allowed` along `axis`, and whether any was allowed."""
    masked = jnp.where(allowed, score, jnp.inf)
    idx = jnp.argmin(masked, axis=axis)
    n = score.shape[axis]
    iota = jnp.arange(n)
    onehot = (iota[None, :] == idx[:, None]) if axis == 1 else (iota[:, None] == idx[None, :])
    any_allowed = allowed.any(axis=axis)
    return onehot & (allowed.any(axis=axis, keepdims=True)), any_allowed


def _target_score(rule: str, d2: jnp.ndarray, hp: jnp.ndarray, axis: int) -> jnp.ndarray:
    """Lower is preferred. `hp` is the targets' health + shield, broadcast along `axis`."""
    if rule == "closest":
        return d2
    if rule == "weakest":  # lowest health + shield, ties broken by distance
        hp_b = hp[None, :] if axis == 1 else hp[:, None]
        return hp_b * 1e4 + d2
    raise ValueError(f"targeting rule {rule!r} is unknown; allowed: 'closest', 'weakest'")


def _apply_hits(
    shield: jnp.ndarray, health: jnp.ndarray, armor: jnp.ndarray, raw: jnp.ndarray, n: jnp.ndarray
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Land `n` simultaneous hits totalling `raw` damage on each unit.

    Shields absorb first and ignore armor; each hit that reaches health loses `armor` (never below
    0.5). The hits are taken as equal (`raw / n` each), which is exact when all hits on a unit in a
    tick come from one unit type, as in every map here. All arrays are [U].
    """
    n_safe = jnp.maximum(n, 1.0)
    d = raw / n_safe
    d_safe = jnp.maximum(d, 1e-6)
    # hits fully absorbed by the shield, then the one that breaks it, then full hits on health
    absorbed = jnp.minimum(jnp.floor(shield / d_safe), n)
    rest = jnp.maximum(shield - absorbed * d, 0.0)  # shield left for the breaking hit
    n_health = n - absorbed
    first = jnp.maximum(d - rest - armor, _MIN_HIT)
    later = jnp.maximum(d - armor, _MIN_HIT)
    to_health = jnp.where(n_health > 0, first + (n_health - 1.0) * later, 0.0)
    new_shield = jnp.where(n_health > 0, 0.0, shield - raw)
    new_health = jnp.maximum(health - to_health, 0.0)
    return jnp.maximum(new_shield, 0.0), new_health


def tick(state: BattleState, params: SimParams) -> tuple[BattleState, TickInfo]:
    """Advance one battle by one tick. A finished battle (outcome != RUNNING) is returned as is."""
    u = params.units
    na = params.n_allies
    pos, alive = state.pos, state.alive
    x, y = pos[:, 0], pos[:, 1]
    ally_alive, enemy_alive = alive[:na], alive[na:]

    # ---- targeting from the start-of-tick state: cross-team squared distances [A, E]
    dx = x[na:][None, :] - x[:na][:, None]
    dy = y[na:][None, :] - y[:na][:, None]
    d2 = dx * dx + dy * dy
    both = ally_alive[:, None] & enemy_alive[None, :]
    reach_a = (u.range[:na] + u.radius[:na])[:, None] + u.radius[na:][None, :]  # ally shooting
    reach_e = (u.range[na:] + u.radius[na:])[None, :] + u.radius[:na][:, None]  # enemy shooting
    in_range_a = both & (d2 <= reach_a * reach_a)
    in_range_e = both & (d2 <= reach_e * reach_e)

    hp = state.health + state.shield
    ready = (state.cooldown <= _READY_EPS) & alive
    pick_a, has_a = _choose(_target_score(params.ally_targeting, d2, hp[na:], 1), in_range_a, 1)
    pick_e, has_e = _choose(_target_score(params.enemy_targeting, d2, hp[:na], 0), in_range_e, 0)
    fire = ready & jnp.concatenate([has_a, has_e])
    hit_a = pick_a & fire[:na, None]  # [A, E] ally a hits enemy e
    hit_e = pick_e & fire[None, na:]  # [A, E] enemy e hits ally a

    # ---- damage, all at once
    def per_hit(att: slice, tgt: slice) -> jnp.ndarray:
        bonus = (u.attributes[tgt][None, :] & u.bonus_attributes[att][:, None]) != 0
        return u.damage[att][:, None] + jnp.where(bonus, u.bonus[att][:, None], 0.0)

    dmg_ae = per_hit(slice(0, na), slice(na, None))  # [A, E] ally → enemy
    dmg_ea = per_hit(slice(na, None), slice(0, na)).T  # [A, E] enemy → ally
    # damage received: allies from enemies' hits (reduce over E), enemies from allies' (over A)
    raw = jnp.concatenate([(hit_e * dmg_ea).sum(1), (hit_a * dmg_ae).sum(0)])
    n_hits = jnp.concatenate([hit_e.sum(1), hit_a.sum(0)]).astype(jnp.float32)
    shield, health = _apply_hits(state.shield, state.health, u.armor, raw, n_hits)
    lost = (state.health + state.shield) - (health + shield)
    cooldown = jnp.where(fire, u.cooldown - params.dt, jnp.maximum(state.cooldown - params.dt, 0.0))

    # ---- movement, for units still alive that did not fire
    stance = state.orders.stance
    goal = state.orders.target
    # attack-move: an enemy in weapon range stops the unit, one within acquire range is chased
    engaged = jnp.concatenate([in_range_a.any(1), in_range_e.any(0)])
    reach_acq = params.acquire_range + u.radius[:na][:, None] + u.radius[na:][None, :]
    near, _ = _choose(d2, both & (d2 <= reach_acq * reach_acq), 1)
    near_e, _ = _choose(d2, both & (d2 <= reach_acq * reach_acq), 0)
    has_near = jnp.concatenate([near.any(1), near_e.any(0)])
    near_x = jnp.concatenate([(near * x[na:][None, :]).sum(1), (near_e * x[:na][:, None]).sum(0)])
    near_y = jnp.concatenate([(near * y[na:][None, :]).sum(1), (near_e * y[:na][:, None]).sum(0)])
    chase = (stance == ATTACK_MOVE) & has_near
    gx = jnp.where(chase, near_x, goal[:, 0])
    gy = jnp.where(chase, near_y, goal[:, 1])
    still_alive = health > 0.0
    moves = still_alive & ~fire & (stance != HOLD) & ~((stance == ATTACK_MOVE) & engaged)
    mx, my = gx - x, gy - y
    dist = jnp.sqrt(mx * mx + my * my)
    step = jnp.minimum(u.speed * params.dt, dist)
    scale = jnp.where(moves & (dist > 1e-6), step / jnp.maximum(dist, 1e-6), 0.0)
    nx, ny = x + mx * scale, y + my * scale

    # ---- soft collisions between units alive after the damage: each overlapping pair is pushed
    # apart by half its overlap each
    cx, cy = nx[:, None] - nx[None, :], ny[:, None] - ny[None, :]
    cd = jnp.sqrt(cx * cx + cy * cy)
    rr = u.radius[:, None] + u.radius[None, :]
    idx = jnp.arange(pos.shape[0])
    pair = still_alive[:, None] & still_alive[None, :] & (idx[:, None] != idx[None, :])
    overlap = jnp.where(pair, jnp.maximum(rr - cd, 0.0), 0.0)
    # coincident units separate along x, the lower index to the left, so no direction is NaN
    tiny = cd < 1e-6
    ux = jnp.where(tiny, jnp.sign(idx[:, None] - idx[None, :]).astype(jnp.float32), cx / jnp.maximum(cd, 1e-6))
    uy = jnp.where(tiny, 0.0, cy / jnp.maximum(cd, 1e-6))
    nx = nx + 0.5 * (overlap * ux).sum(1)
    ny = ny + 0.5 * (overlap * uy).sum(1)

    # ---- terrain and map bounds
    new_pos = terrain.push_out(pos, jnp.stack([nx, ny], axis=1), u.radius, params.terrain)
    lo = u.radius[:, None]
    new_pos = jnp.clip(new_pos, lo, params.size[None, :] - lo)
    new_pos = jnp.where(still_alive[:, None], new_pos, pos)

    # ---- outcome
    allies_left = still_alive[:na].any()
    enemies_left = still_alive[na:].any()
    ox, oy, orad = params.objective[0], params.objective[1], params.objective[2]
    od2 = (new_pos[:, 0] - ox) ** 2 + (new_pos[:, 1] - oy) ** 2
    on_point = still_alive & (od2 <= orad * orad)
    held = (orad > 0) & on_point[na:].any() & ~on_point[:na].any()
    capture = jnp.where(held, state.capture + 1, 0)
    t = state.tick + 1
    outcome = jnp.where(
        ~allies_left | (capture >= params.capture_ticks),
        LOSS,
        jnp.where(~enemies_left, WIN, jnp.where(t >= params.time_limit, TIMEOUT, RUNNING)),
    )

    new = BattleState(
        pos=new_pos,
        health=health,
        shield=shield,
        cooldown=cooldown,
        orders=state.orders,
        tick=t,
        capture=capture,
        outcome=outcome.astype(jnp.int32),
    )
    shot = jnp.concatenate([jnp.argmax(hit_a, 1) + na, jnp.argmax(hit_e, 0)])
    info = TickInfo(
        damage_dealt=lost[na:].sum(),
        damage_taken=lost[:na].sum(),
        fired=fire,
        shot_target=jnp.where(fire, shot, -1).astype(jnp.int32),
    )
    # a finished battle stays frozen until its owner resets it
    done = state.outcome != RUNNING
    new = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), state, new)
    info = jax.tree_util.tree_map(lambda a: jnp.where(done, jnp.zeros_like(a), a), info)
    info = info.replace(shot_target=jnp.where(done, -1, info.shot_target))
    return new, info
