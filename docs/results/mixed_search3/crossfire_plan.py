"""Reference group plan for the 'crossfire' candidate map (standalone copy of plans.typepoint, theta fixed).

Play it through ClusterEnv with decomposition='kmeans_features', k=2 (EnvConfig.kmeans_type_weight=10,
kmeans_health_weight=0, stance='attack_move'):
  - a group whose living members are mostly melee (Zealots) attack-moves at the centroid of the living
    Marauders (the enemies whose weapon has a bonus), then at the Marines;
  - every other group (Stalkers) attack-moves to the objective (30, 18) while any Marine lives, then at
    the Marauders.
Signature as group_scripted's policies: (groups, battle, scenario, action_scale) -> [G, 2] in [-1, 1].
"""
import jax.numpy as jnp

OBJECTIVE = (30.0, 18.0)


def _centroid(p, m, fb):
    n = m.sum()
    return jnp.where(n > 0, (p * m[:, None]).sum(0) / jnp.maximum(n, 1), fb)


def crossfire_groups(groups, battle, scenario, action_scale):
    na = scenario.n_allies
    k = groups.centers.shape[0]
    u = scenario.params.units
    melee = u.range[:na] < 1.0
    alive = battle.alive[:na]
    member = (groups.labels[None, :] == jnp.arange(k)[:, None]) & alive[None, :]  # [G, A]
    zealot_group = (member & melee[None, :]).sum(1) > 0.5 * member.sum(1)
    epos, ealive = battle.pos[na:], battle.alive[na:]
    is_marauder = u.bonus[na:] > 0
    mara, mari = ealive & is_marauder, ealive & ~is_marauder
    fb = battle.pos[:na].mean(0)
    call = _centroid(epos, ealive, fb)
    c_mara, c_mari = _centroid(epos, mara, call), _centroid(epos, mari, call)
    s_goal = jnp.where(mari.any(), jnp.asarray(OBJECTIVE, jnp.float32), c_mara)
    z_goal = jnp.where(mara.any(), c_mara, c_mari)
    goal = jnp.where(zealot_group[:, None], z_goal[None], s_goal[None])
    return jnp.clip((goal - groups.centers) / action_scale, -1.0, 1.0)
