"""Type-aware plan for a walled marine nest + open enemies. theta = [sdx, sdy, zx, zy, z_mode, s_mode, zgo_left]
- walled enemies: marines (max_health 45 & range 5 -> identified by max_health < 50 and range > 1)
- stalker groups (majority ranged): s_mode 0: attack-move at the walled marines' centroid + (sdx, sdy) while
  more than 0 live, then the open enemies; s_mode 1: open first, then marines.
- zealot groups: z_mode 0: go to (zx, zy) and wait while > zgo_left marines live, then open enemies;
  z_mode 1: open enemies at once; z_mode 2: marines first (like stalkers).
"""
import jax.numpy as jnp


def _centroid(p, m, fb):
    n = m.sum()
    return jnp.where(n > 0, (p * m[:, None]).sum(0) / jnp.maximum(n, 1), fb)


def wplan(groups, battle, scenario, scale, theta):
    sdx, sdy, zx, zy, zmode, smode, zleft = [theta[i] for i in range(7)]
    na = scenario.n_allies
    k = groups.centers.shape[0]
    u = scenario.params.units
    melee = u.range[:na] < 1.0
    alive = battle.alive[:na]
    member = (groups.labels[None, :] == jnp.arange(k)[:, None]) & alive[None, :]
    zg = (member & melee[None, :]).sum(1) > 0.5 * member.sum(1)
    epos, ealive = battle.pos[na:], battle.alive[na:]
    is_marine = (u.bonus[na:] == 0) & (u.range[na:] > 1.0)  # walled: marines or hydralisks
    mar, opn = ealive & is_marine, ealive & ~is_marine
    fb = battle.pos[:na].mean(0)
    call = _centroid(epos, ealive, fb)
    cm = _centroid(epos, mar, call)
    co = _centroid(epos, opn, call)
    m_any, o_any = mar.any(), opn.any()
    # stalkers
    s_mar_first = jnp.where(m_any, cm + jnp.stack([sdx, sdy]), co)
    s_opn_first = jnp.where(o_any, co, cm)
    sg = jnp.where(smode == 0, s_mar_first, s_opn_first)
    # zealots
    wait = (zmode == 0) & (mar.sum() > zleft)
    zg_goal = jnp.where(zmode == 2, s_mar_first, jnp.where(o_any, co, cm))
    zg_goal = jnp.where(wait, jnp.stack([zx, zy]), zg_goal)
    goal = jnp.where(zg[:, None], zg_goal[None], sg[None])
    return jnp.clip((goal - groups.centers) / scale, -1.0, 1.0)


def posplan(groups, battle, scenario, scale, theta):
    """Type-agnostic baselines for position groups: theta[0] 0 = all marines first then open, 1 = all open first."""
    na = scenario.n_allies
    epos, ealive = battle.pos[na:], battle.alive[na:]
    u = scenario.params.units
    is_marine = (u.bonus[na:] == 0) & (u.range[na:] > 1.0)  # walled: marines or hydralisks
    mar, opn = ealive & is_marine, ealive & ~is_marine
    fb = battle.pos[:na].mean(0)
    call = _centroid(epos, ealive, fb)
    cm, co = _centroid(epos, mar, call), _centroid(epos, opn, call)
    g = jnp.where(theta[0] == 0, jnp.where(mar.any(), cm, co), jnp.where(opn.any(), co, cm))
    return jnp.clip((g[None] - groups.centers) / scale, -1.0, 1.0)


def wplan2(groups, battle, scenario, scale, theta):
    """Type-aware plan, v2. theta = [zx, zy, rx, ry, wy, zmode]:
    phase 1 (marines alive): stalker groups attack-move at the marines' centroid; zealot groups wait at (zx, zy)
      (zmode 1: zealot groups too go at the marines -- the mis-assignment).
    phase 2 (marines dead): stalker groups walk round the wall's end via (rx, ry) while the stalkers' centroid is
      above y = wy, then everyone attack-moves at the open enemies' centroid (zealots start once the stalkers are round).
    A group is a zealot group when most of its living members are melee."""
    zx, zy, rx, ry, wy, zmode = [theta[i] for i in range(6)]
    na = scenario.n_allies
    k = groups.centers.shape[0]
    u = scenario.params.units
    melee = u.range[:na] < 1.0
    alive = battle.alive[:na]
    apos = battle.pos[:na]
    member = (groups.labels[None, :] == jnp.arange(k)[:, None]) & alive[None, :]
    zg = (member & melee[None, :]).sum(1) > 0.5 * member.sum(1)
    epos, ealive = battle.pos[na:], battle.alive[na:]
    is_marine = (u.bonus[na:] == 0) & (u.range[na:] > 1.0)  # walled: marines or hydralisks
    mar, opn = ealive & is_marine, ealive & ~is_marine
    fb = apos.mean(0)
    call = _centroid(epos, ealive, fb)
    cm, co = _centroid(epos, mar, call), _centroid(epos, opn, call)
    sc = _centroid(apos, alive & ~melee, fb)
    m_any = mar.any()
    rounded = sc[1] < wy
    s_goal = jnp.where(m_any, cm, jnp.where(rounded, co, jnp.stack([rx, ry])))
    z_goal = jnp.where(m_any | ~(rounded | ~(alive & ~melee).any()), jnp.stack([zx, zy]), co)
    z_goal = jnp.where(zmode == 1, s_goal, z_goal)
    z_goal = jnp.where(opn.any() | m_any, z_goal, cm)
    goal = jnp.where(zg[:, None], z_goal[None], s_goal[None])
    return jnp.clip((goal - groups.centers) / scale, -1.0, 1.0)
