"""Group-level plans for two-enemy-squad maps. Enemy kind A = units whose weapon has a bonus (marauders),
B = the rest (marines / hydralisks / zerglings). Policy signature (groups, battle, scenario, scale, theta) -> [G, 2]."""
import jax.numpy as jnp


def _centroid(p, m, fb):
    n = m.sum()
    return jnp.where(n > 0, (p * m[:, None]).sum(0) / jnp.maximum(n, 1), fb)


def _parts(groups, battle, scenario):
    na = scenario.n_allies
    k = groups.centers.shape[0]
    u = scenario.params.units
    melee = u.range[:na] < 1.0
    alive = battle.alive[:na]
    member = (groups.labels[None, :] == jnp.arange(k)[:, None]) & alive[None, :]
    zg = (member & melee[None, :]).sum(1) > 0.5 * member.sum(1)  # zealot-majority groups
    epos, ealive = battle.pos[na:], battle.alive[na:]
    is_a = u.bonus[na:] > 0
    a, b = ealive & is_a, ealive & ~is_a
    fb = battle.pos[:na].mean(0)
    call = _centroid(epos, ealive, fb)
    ca, cb = _centroid(epos, a, call), _centroid(epos, b, call)
    return zg, a, b, ca, cb, call


def typeplan(groups, battle, scenario, scale, theta):
    """Zealot groups -> A (marauders), stalker groups -> B; each turns to the other squad when its own is dead.
    theta[0] = 1 swaps the assignment (zealots -> B, stalkers -> A)."""
    zg, a, b, ca, cb, call = _parts(groups, battle, scenario)
    to_a = jnp.where(a.any(), ca, cb)
    to_b = jnp.where(b.any(), cb, ca)
    zgoal = jnp.where(theta[0] > 0.5, to_b, to_a)
    sgoal = jnp.where(theta[0] > 0.5, to_a, to_b)
    goal = jnp.where(zg[:, None], zgoal[None], sgoal[None])
    return jnp.clip((goal - groups.centers) / scale, -1.0, 1.0)


def bandplan(groups, battle, scenario, scale, theta):
    """Type-agnostic split: groups above the allies' mean y go to the enemy squad whose centroid is higher in y
    (theta[0] = 1: the lower one), the others to the other squad; a group whose squad is dead joins the other."""
    zg, a, b, ca, cb, call = _parts(groups, battle, scenario)
    top_is_a = ca[1] > cb[1]
    ctop = jnp.where(top_is_a, ca, cb)
    cbot = jnp.where(top_is_a, cb, ca)
    top_alive = jnp.where(top_is_a, a.any(), b.any())
    bot_alive = jnp.where(top_is_a, b.any(), a.any())
    gtop = jnp.where(top_alive, ctop, cbot)
    gbot = jnp.where(bot_alive, cbot, ctop)
    ym = groups.centers[:, 1].mean()
    upper = groups.centers[:, 1] >= ym
    upper = jnp.where(theta[0] > 0.5, ~upper, upper)
    goal = jnp.where(upper[:, None], gtop[None], gbot[None])
    return jnp.clip((goal - groups.centers) / scale, -1.0, 1.0)


def seqplan(groups, battle, scenario, scale, theta):
    """Everyone at A then B (theta[0] = 0) or B then A (1)."""
    zg, a, b, ca, cb, call = _parts(groups, battle, scenario)
    g = jnp.where(theta[0] > 0.5, jnp.where(b.any(), cb, ca), jnp.where(a.any(), ca, cb))
    return jnp.clip((g[None] - groups.centers) / scale, -1.0, 1.0)


def holdplan(groups, battle, scenario, scale, theta):
    """Everyone stays put (action 0) -- attack-move units still fight what comes into range."""
    return jnp.zeros_like(groups.centers)


def pointplan(groups, battle, scenario, scale, theta):
    """Everyone walks (attack-move) to the point (theta[0], theta[1]) while enemies of both kinds live, then at the rest."""
    zg, a, b, ca, cb, call = _parts(groups, battle, scenario)
    g = jnp.where(a.any() & b.any(), jnp.stack([theta[0], theta[1]]), call)
    return jnp.clip((g[None] - groups.centers) / scale, -1.0, 1.0)


def typepoint(groups, battle, scenario, scale, theta):
    """Stalker groups go to the point (theta[0], theta[1]) while B (marines) live, then at A; zealot groups
    attack-move at A (marauders), then B. theta[2] = 1 swaps the types' roles."""
    zg, a, b, ca, cb, call = _parts(groups, battle, scenario)
    p = jnp.stack([theta[0], theta[1]])
    s_goal = jnp.where(b.any(), jnp.where(jnp.linalg.norm(cb - p) < jnp.where(theta.shape[0] > 3, theta[-1], 10.0), cb, p), ca)
    z_goal = jnp.where(a.any(), ca, cb)
    is_s = jnp.where(theta[2] > 0.5, zg, ~zg)
    goal = jnp.where(is_s[:, None], s_goal[None], z_goal[None])
    return jnp.clip((goal - groups.centers) / scale, -1.0, 1.0)


def bandpoint(groups, battle, scenario, scale, theta):
    """Type-agnostic twin of typepoint: the groups below the groups' mean y (theta[2] = 1: above) do the stalkers'
    job (go to the point (theta[0], theta[1]) while B live, then A); the others the zealots' (A, then B)."""
    zg, a, b, ca, cb, call = _parts(groups, battle, scenario)
    p = jnp.stack([theta[0], theta[1]])
    s_goal = jnp.where(b.any(), jnp.where(jnp.linalg.norm(cb - p) < jnp.where(theta.shape[0] > 3, theta[-1], 10.0), cb, p), ca)
    z_goal = jnp.where(a.any(), ca, cb)
    low = groups.centers[:, 1] < groups.centers[:, 1].mean()
    is_s = jnp.where(theta[2] > 0.5, ~low, low)
    goal = jnp.where(is_s[:, None], s_goal[None], z_goal[None])
    return jnp.clip((goal - groups.centers) / scale, -1.0, 1.0)
