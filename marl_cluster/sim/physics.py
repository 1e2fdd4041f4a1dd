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

from marl_cluster.config import Stance, Targeting
from marl_cluster.sim import terrain
from marl_cluster.sim.types import LOSS, RUNNING, TIMEOUT, WIN, BattleState, PairTables, SimParams, TickInfo
from marl_cluster.sim.units import UnitArrays

_READY_EPS = 1e-6
_MIN_HIT = 0.5  # armor never reduces a hit on health below this


def _choose(score: jnp.ndarray, allowed: jnp.ndarray, axis: int):
    """The lowest `score` among `allowed` along `axis` (ties: lowest index).

    Returns (one-hot [same shape], index [reduced] (== n where nothing is allowed), best score
    [reduced] (inf where nothing is allowed)). Two plain min-reductions instead of an argmin: XLA's
    CPU backend vectorises a min over floats or ints, but not the (value, index) pair reduction an
    argmin needs.
    """
    masked = jnp.where(allowed, score, jnp.inf)
    best = masked.min(axis=axis, keepdims=True)
    n = score.shape[axis]
    iota = jnp.arange(n, dtype=jnp.int32)
    iota = iota[None, :] if axis == 1 else iota[:, None]
    first = jnp.where(allowed & (masked == best), iota, n).min(axis=axis, keepdims=True)
    onehot = iota == first  # never true where nothing is allowed, since then first == n
    return onehot, jnp.squeeze(first, axis), jnp.squeeze(best, axis)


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


def pair_tables(u: UnitArrays, n_allies: int, acquire_range: float) -> PairTables:
    """The `PairTables` of a composition (allies first)."""
    a, e = slice(0, n_allies), slice(n_allies, None)
    r_a, r_e = u.radius[a][:, None], u.radius[e][None, :]

    def dmg(att, tgt, transpose):
        bonus = (u.attributes[tgt][None, :] & u.bonus_attributes[att][:, None]) != 0
        d = u.damage[att][:, None] + jnp.where(bonus, u.bonus[att][:, None], 0.0)
        return d.T if transpose else d

    return PairTables(
        reach2_a=(u.range[a][:, None] + r_a + r_e) ** 2,
        reach2_e=(u.range[e][None, :] + r_a + r_e) ** 2,
        dmg_a=dmg(a, e, False),
        dmg_e=dmg(e, a, True),
        acquire_margin=(acquire_range + 2 * u.radius) ** 2 - (u.range + 2 * u.radius) ** 2,
    )


def _collide(x, y, mx, my, r, step, chased):
    """Moves with soft collisions, from the start-of-tick positions, in one pass over all pairs.

    x, y: [U] positions; mx, my: [U] intended moves; r: [U] radii (negative: touches nothing);
    step: [U] the most each unit moves in a tick; chased: [U] int, the unit each one is chasing
    (-1: none). Returns the new x, y ([U] each).
      * A unit does not walk into a unit it nearly touches (gap below both units' steps): that
        part of its move is projected away, so crowds and chokes cannot be squeezed together.
        The one exception is the enemy it chases: a melee weapon (range 0.1) has to close a gap
        smaller than a step. A ranged unit chases only targets beyond its range, far outside the
        blocking distance, so for it the exception never applies.
      * Every overlapping pair is pushed apart by half its overlap each.

    The [U, U] pair arrays are laid out [j, i]: column i holds what unit i sees of every other
    unit j. Sums over neighbours are then products of a [3, U] row block with them,
    sum_j w_ji (p_j - p_i) = (P @ w)_i - p_i (1 @ w)_i with P = [x; y; 1], which XLA's CPU
    backend runs as one wide matrix product per weight matrix; the [U, U] @ [U, 2] form it
    replaces (a matrix-vector shape) was slower (docs/performance.md).
    """
    iu = jnp.arange(x.shape[0])
    off_diag = iu[:, None] != iu[None, :]
    jx = x + iu.astype(jnp.float32) * 1e-5  # coincident units still get a direction
    cx, cy = jx[:, None] - jx[None, :], y[:, None] - y[None, :]  # [j, i]: p_j - p_i
    d2 = jnp.maximum(cx * cx + cy * cy, 1e-12)
    d = jnp.sqrt(d2)
    rr = r[:, None] + r[None, :]
    push = jnp.where(off_diag, jnp.maximum(rr - d, 0.0) / d, 0.0)  # overlap / distance
    toward = mx[None, :] * cx + my[None, :] * cy  # m_i . (p_j - p_i)
    reach = rr + step[:, None] + step[None, :]
    blocks = off_diag & (iu[:, None] != chased[None, :])
    block = jnp.where(blocks & (d < reach) & (toward > 0.0), toward / d2, 0.0)
    p = jnp.stack([jx, y, jnp.ones_like(y)])  # [3, U]
    pw, pb = p @ push, p @ block  # [3, U] each: sum_j w_ji x_j, sum_j w_ji y_j, sum_j w_ji
    away_x, away_y = jx * pw[2] - pw[0], y * pw[2] - pw[1]  # sum_j push_ji (p_i - p_j)
    along_x, along_y = pb[0] - jx * pb[2], pb[1] - y * pb[2]  # sum_j block_ji (p_j - p_i)
    nmx, nmy = mx - along_x, my - along_y
    keep = nmx * mx + nmy * my > 0.0  # several blockers can over-correct: never walk backwards
    return (x + jnp.where(keep, nmx, 0.0) + 0.5 * away_x,
            y + jnp.where(keep, nmy, 0.0) + 0.5 * away_y)


def tick(state: BattleState, params: SimParams) -> tuple[BattleState, TickInfo]:
    """Advance one battle by one tick. A finished battle (outcome != RUNNING) is returned as is."""
    u, pt = params.units, params.pairs
    na = params.n_allies
    ne = state.pos.shape[0] - na
    pos, alive = state.pos, state.alive
    x, y = pos[:, 0], pos[:, 1]

    # ---- targeting from the start-of-tick state: cross-team squared distances [A, E]
    dx = x[na:][None, :] - x[:na][:, None]
    dy = y[na:][None, :] - y[:na][:, None]
    d2 = dx * dx + dy * dy
    both = alive[:na, None] & alive[None, na:]
    # the closest living enemy relative to reach (plain closest for one unit type) is both the
    # "closest in range" target and the one an attack-moving unit chases
    near_a, idx_a, best_a = _choose(d2 - pt.reach2_a, both, 1)
    near_e, idx_e, best_e = _choose(d2 - pt.reach2_e, both, 0)
    best = jnp.concatenate([best_a, best_e])
    in_range = best <= 0.0
    chase_ok = best <= pt.acquire_margin
    pick_a, pick_e, tgt_a, tgt_e = near_a, near_e, idx_a, idx_e
    hp = state.health + state.shield
    if params.ally_targeting == Targeting.WEAKEST:  # lowest health + shield in range, ties by distance
        pick_a, tgt_a, _ = _choose(hp[None, na:] * 1e4 + d2, both & (d2 <= pt.reach2_a), 1)
    if params.enemy_targeting == Targeting.WEAKEST:
        pick_e, tgt_e, _ = _choose(hp[:na, None] * 1e4 + d2, both & (d2 <= pt.reach2_e), 0)

    ready = (state.cooldown <= _READY_EPS) & alive
    fire = ready & in_range
    hit_a = pick_a & fire[:na, None]  # [A, E] ally a hits enemy e
    hit_e = pick_e & fire[None, na:]  # [A, E] enemy e hits ally a

    # ---- damage, all at once; allies receive from enemies' attacks (reduce over E), enemies from
    # allies' (reduce over A). An attack lands `hits` equal hits (a Zealot's two blades), so both
    # the damage and the hit count are weighted by the attacker's hits; with one hit per attack
    # the weights are exactly 1 and change nothing.
    hits_a, hits_e = u.hits[:na][:, None], u.hits[na:][None, :]  # [A, 1], [1, E] int32
    raw = jnp.concatenate([(hit_e * pt.dmg_e * hits_e).sum(1), (hit_a * pt.dmg_a * hits_a).sum(0)])
    n_hits = jnp.concatenate([(hit_e * hits_e).sum(1), (hit_a * hits_a).sum(0)]).astype(jnp.float32)
    shield, health = _apply_hits(state.shield, state.health, u.armor, raw, n_hits)
    lost = hp - (health + shield)
    cooldown = jnp.where(fire, u.cooldown - params.dt, jnp.maximum(state.cooldown - params.dt, 0.0))

    # ---- movement, for units still alive that did not fire
    stance = state.orders.stance
    goal = state.orders.target
    attack = stance == Stance.ATTACK_MOVE
    # attack-move: an enemy in weapon range stops the unit, one within acquire range is chased
    chase = attack & chase_ok
    near = jnp.concatenate([jnp.minimum(idx_a, ne - 1) + na, jnp.minimum(idx_e, na - 1)])
    near_x, near_y = x[near], y[near]
    gx = jnp.where(chase, near_x, goal[:, 0])
    gy = jnp.where(chase, near_y, goal[:, 1])
    if params.gates is not None:
        # the simulator has no path-finding: an enemy that chases an ally it acquired through a wall
        # presses against the wall for good, so inside a gate's rectangle it walks to the gate's
        # waypoint (beyond the wall's gap) instead, firing at what comes into range on the way
        g = params.gates
        # over all units with the allies masked out, not `.at[na:].set` on the enemies' part: an
        # update-slice that XLA fuses into the collision pass's U x U loop stops it vectorising
        is_enemy = jnp.arange(x.shape[0]) >= na
        inside = (x[:, None] >= g[:, 0]) & (x[:, None] <= g[:, 2]) & (y[:, None] >= g[:, 1]) & (y[:, None] <= g[:, 3])
        which = jnp.argmax(inside, axis=1)  # [U]; the first gate the unit is in
        gated = inside.any(axis=1) & is_enemy
        gx = jnp.where(gated, g[which, 4], gx)
        gy = jnp.where(gated, g[which, 5], gy)
        chase = chase & ~gated
    moves = (health > 0.0) & ~fire & (stance != Stance.HOLD) & ~(attack & in_range)
    mx, my = gx - x, gy - y
    dist = jnp.sqrt(mx * mx + my * my)
    max_step = u.speed * params.dt
    scale = jnp.where(moves & (dist > 1e-6), jnp.minimum(max_step, dist) / jnp.maximum(dist, 1e-6), 0.0)
    still_alive = health > 0.0
    # units dead after this tick's damage touch nothing. sqrt(h) > 0 is h > 0 for the non-negative
    # health, but a square root is an op XLA's CPU fuser will not copy into each of its U x U
    # consumers: with the plain test it recomputed the whole damage arithmetic above for every
    # pair, and the tick ran about 1.5x slower (docs/performance.md)
    r = jnp.where(jnp.sqrt(health) > 0.0, u.radius, -1e3)
    # slide the intended move along walls first, so neighbours block the move it really makes
    sx, sy = terrain.push_out_xy(x, y, x + mx * scale, y + my * scale, u.radius, params.terrain)
    nx, ny = _collide(x, y, sx - x, sy - y, r, max_step, jnp.where(chase, near, -1))

    # ---- terrain (again: collision pushes may press into it) and map bounds
    nx, ny = terrain.push_out_xy(x, y, nx, ny, u.radius, params.terrain)
    nx = jnp.clip(nx, u.radius, params.size[0] - u.radius)
    ny = jnp.clip(ny, u.radius, params.size[1] - u.radius)
    new_pos = jnp.where(still_alive[:, None], jnp.stack([nx, ny], axis=1), pos)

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
    shot = jnp.concatenate([tgt_a + na, tgt_e])
    info = TickInfo(
        damage_dealt=lost[na:].sum(),
        damage_taken=lost[:na].sum(),
        fired=fire,
        shot_target=jnp.where(fire, shot, -1).astype(jnp.int32),
    )
    # a finished battle stays frozen until its owner resets it
    done = state.outcome != RUNNING
    new = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), state, new)
    info = TickInfo(
        damage_dealt=jnp.where(done, 0.0, info.damage_dealt),
        damage_taken=jnp.where(done, 0.0, info.damage_taken),
        fired=info.fired & ~done,
        shot_target=jnp.where(done, -1, info.shot_target),
    )
    return new, info
