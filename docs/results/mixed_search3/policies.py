"""Parametrised group-level reference candidates: (groups, battle, scenario, scale, theta) -> [G, 2]."""
import jax.numpy as jnp


def _types(groups, battle, scenario):
    na = scenario.n_allies
    k = groups.centers.shape[0]
    melee = scenario.params.units.range[:na] < 1.0
    alive = battle.alive[:na]
    member = (groups.labels[None, :] == jnp.arange(k)[:, None]) & alive[None, :]  # [G, A]
    n = member.sum(1)
    mf = (member & melee[None, :]).sum(1) / jnp.maximum(n, 1)
    return melee, alive, mf


def _centroid(p, m, fb):
    n = m.sum()
    return jnp.where(n > 0, (p * m[:, None]).sum(0) / jnp.maximum(n, 1), fb)


def tank(groups, battle, scenario, scale, theta):
    """Zealot groups attack-move at the enemy; stalker groups trail `back` cells behind the zealots'
    centroid until a zealot is within `engage` of an enemy (or fewer than `minz` zealots live, or
    t > tmax), then attack-move at the enemy centroid.  theta = [back, engage, minz, tmax]."""
    back, engage, minz, tmax = theta[0], theta[1], theta[2], theta[3]
    na = scenario.n_allies
    melee, alive, mf = _types(groups, battle, scenario)
    apos = battle.pos[:na]
    epos, ealive = battle.pos[na:], battle.alive[na:]
    ec = _centroid(epos, ealive, apos.mean(0))
    zm = alive & melee
    zc = _centroid(apos, zm, apos.mean(0))
    d2 = jnp.sum((apos[:, None, :] - epos[None, :, :]) ** 2, -1)
    d2 = jnp.where(zm[:, None] & ealive[None, :], d2, 1e9)
    dz = jnp.sqrt(d2.min())
    t = battle.tick * scenario.params.dt
    go = (dz < engage) | (zm.sum() < minz) | (t > tmax)
    dirv = (ec - zc) / jnp.maximum(jnp.linalg.norm(ec - zc), 1e-3)
    trail = zc - back * dirv
    sgoal = jnp.where(go, ec, trail)
    is_z = mf > 0.5
    goal = jnp.where(is_z[:, None], ec[None, :], sgoal[None, :])
    return jnp.clip((goal - groups.centers) / scale, -1.0, 1.0)


def blobg(groups, battle, scenario, scale, theta):
    na = scenario.n_allies
    epos, ealive = battle.pos[na:], battle.alive[na:]
    ec = _centroid(epos, ealive, battle.pos[:na].mean(0))
    return jnp.clip((ec[None, :] - groups.centers) / scale, -1.0, 1.0)


def plan(groups, battle, scenario, scale, theta):
    """Two enemy kinds (marines: no bonus; marauders: bonus).  theta =
    [z_first, s_first, trail, back, engage, minz, marine_left]: each type's first target
    (0 marines, 1 marauders, 2 stay until the other type's first target is down to marine_left);
    after its first target is dead (<= marine_left marines / no marauders) a type goes for the other squad.
    trail=1: a stalker group heading for the marauders trails `back` cells behind the zealots until a
    zealot is within `engage` of a marauder (or fewer than minz zealots live)."""
    import numpy as np
    zf, sf, trail, back, engage, minz, mleft = [theta[i] for i in range(7)]
    na = scenario.n_allies
    melee, alive, mf = _types(groups, battle, scenario)
    apos = battle.pos[:na]
    epos, ealive = battle.pos[na:], battle.alive[na:]
    is_mar = scenario.params.units.bonus[na:] > 0  # marauders
    marines, marauders = ealive & ~is_mar, ealive & is_mar
    fb = apos.mean(0)
    call = _centroid(epos, ealive, fb)
    cm = _centroid(epos, marines, call)
    ca = _centroid(epos, marauders, call)
    m_done = marines.sum() <= mleft
    a_done = marauders.sum() == 0
    cen = groups.centers

    def goal_of(first, other_first):
        # target of a type whose first target code is `first`
        first_done = jnp.where(first == 0, m_done, jnp.where(first == 1, a_done, False))
        # a waiting type goes when the other's first target is done
        other_done = jnp.where(other_first == 0, m_done, jnp.where(other_first == 1, a_done, True))
        to_m = jnp.where(first == 0, ~m_done, jnp.where(first == 1, a_done, False))
        # after the first target: the other squad (or what is left)
        tgt = jnp.where(to_m, cm, ca)
        tgt = jnp.where(a_done, cm, tgt)
        tgt = jnp.where(m_done & ~a_done & (first != 0) , ca, tgt)
        wait = (first == 2) & ~other_done
        goes_mar = (~wait) & jnp.all(tgt == ca)
        return tgt, wait, goes_mar

    zt, zwait, _ = goal_of(zf, sf)
    st, swait, s_mar = goal_of(sf, zf)
    zm = alive & melee
    zc = _centroid(apos, zm, fb)
    d2 = jnp.sum((apos[:, None, :] - epos[None, :, :]) ** 2, -1)
    dz = jnp.sqrt(jnp.where(zm[:, None] & marauders[None, :], d2, 1e9).min())
    hang = (trail > 0) & s_mar & (dz > engage) & (zm.sum() >= minz)
    dirv = (ca - zc) / jnp.maximum(jnp.linalg.norm(ca - zc), 1e-3)
    st = jnp.where(hang, zc - back * dirv, st)
    is_z = (mf > 0.5)[:, None]
    goal = jnp.where(is_z, zt[None], st[None])
    wait = jnp.where(is_z[:, 0], zwait, swait)
    act = jnp.clip((goal - cen) / scale, -1.0, 1.0)
    return jnp.where(wait[:, None], 0.0, act)
