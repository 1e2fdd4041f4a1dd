"""Hand-written *group-level* policies: each map's reference strategy expressed through the
environment's interface (k groups, each moved by a 2-D action to `centre + c * action`), and the
trivial ones a map must not be won by (`TRIVIAL_GROUP_POLICIES`).

It answers a question the unit-level scripted armies cannot: can the decision-level environment,
as a learner sees it, express a winning strategy at all? The groups are ranked by the y of their
centres each decision: the top one walks round the ridge's upper end, the bottom one round the
lower end, the others wait in front of the passage; once both flanks are past the ridge every group
heads for the centroid of the living enemies. The actions point at each group's waypoint and
saturate at +-1 beyond `action_scale` cells.

    python -m experiments.evaluate hill --policy groups --k 3 --stance attack_move
    python -m experiments.evaluate flat --policy groups --k 4
    python -m experiments.evaluate flat --policy all_centroid     # a trivial one

`marl_cluster.evaluation.evaluate_groups` plays it through the env.
"""

from __future__ import annotations

import jax.numpy as jnp

from marl_cluster.sim.maps import DEFENSE_EXITS, DEFENSE_WAIT_S, DEFENSE_WALL_Y, FLAT, Scenario
from marl_cluster.sim.scripted import hill_lanes


def hill_groups(groups, battle, scenario: Scenario, action_scale: float) -> jnp.ndarray:
    """[G, 2] actions for one battle's groups (`control.decompose.Groups`, `sim.types.BattleState`)."""
    na = scenario.n_allies
    k = groups.centers.shape[0]
    cen = groups.centers
    epos, ealive = battle.pos[na:], battle.alive[na:]
    target = (epos * ealive[:, None]).sum(0) / jnp.maximum(ealive.sum(), 1)
    x0, x1, lane_y = hill_lanes(scenario.params)
    # rank by height among living groups: 0 = highest
    rank = jnp.argsort(jnp.argsort(jnp.where(groups.alive, -cen[:, 1], jnp.inf)))
    n_alive = groups.alive.sum()
    lane = jnp.where(rank == 0, 0, jnp.where(rank == n_alive - 1, 2, 1))
    if k == 1:
        lane = jnp.zeros(1, jnp.int32)
    y = lane_y[lane]
    near = jnp.stack([jnp.full(k, x0 - 1.0), y], axis=1)  # off the ridge's end, near side
    far = jnp.stack([jnp.full(k, x1 + 4.0), y], axis=1)
    # a crowd walking to one point settles a little short of it, so switch legs early
    leg = jnp.where((cen[:, 0] < x0 - 5.0)[:, None], near, far)
    wait = jnp.stack([x0 - 8.0, lane_y[1]])
    waypoint = jnp.where((lane == 1)[:, None], wait[None, :], leg)
    flank = groups.alive & (lane != 1)
    go = jnp.all(jnp.where(flank, cen[:, 0] > x1 - 1.0, True))
    goal = jnp.where(go, target[None, :], waypoint)
    return jnp.clip((goal - cen) / action_scale, -1.0, 1.0)


FLAT_STAGE = (2.0, 2.0)  # flat's staging point: the lower-left corner, 2 cells in from each edge
FLAT_STAGE_S = 12.0  # seconds flat's group policy spends walking there before it fights


def flat_groups(groups, battle, scenario: Scenario, action_scale: float) -> jnp.ndarray:
    """[G, 2] actions for flat: step back into the lower-left corner, then beat the arc wing by wing.

    The unit-level reference (`sim.scripted.flat_reference`) steps aside under `move`; through the
    env the groups attack-move, so they stop at the first enemy in range. For the first
    `FLAT_STAGE_S` seconds every group walks to `FLAT_STAGE`, behind and below its start: the arc's
    lower wing, nearest, follows and meets the army first while the upper wing walks on towards the
    empty spawn. Then every group heads for the centroid of the lower wing (the arc is spawned in
    order of angle, so its first half) while more than two of it live, then for the centroid of
    whatever is left. k >= 3 wins; with k = 1 it loses (the one group's target is at most
    `action_scale` from its centre, which the members that stop to fight hold back).

    On flat scaled by s (`flat_xS`, issue 18) the walk to the corner is s times as long, and so is
    the time spent on it; the corner stays 2 cells in from the edges.
    """
    na, ne = scenario.n_allies, scenario.n_enemies
    scale = scenario.params.size[0] / FLAT.size[0]
    cen = groups.centers
    epos, ealive = battle.pos[na:], battle.alive[na:]

    def centroid(mask):
        return (epos * mask[:, None]).sum(0) / jnp.maximum(mask.sum(), 1)

    wing = ealive & (jnp.arange(ne) < ne // 2)
    fight = jnp.where(wing.sum() > 2, centroid(wing), centroid(ealive))
    early = battle.tick * scenario.params.dt < FLAT_STAGE_S * scale
    goal = jnp.where(early, jnp.asarray(FLAT_STAGE, jnp.float32), fight)
    return jnp.clip((goal[None, :] - cen) / action_scale, -1.0, 1.0)


def _defense_lanes(battle, scenario: Scenario):
    """The living enemies split by lane (left or right of the map's middle): ([2, E] masks,
    [2] counts, [2, 2] centroids, a lane without enemies taking everyone's centroid)."""
    na = scenario.n_allies
    epos, ealive = battle.pos[na:], battle.alive[na:]
    left = ealive & (epos[:, 0] < 0.5 * scenario.params.size[0])
    lanes = jnp.stack([left, ealive & ~left])  # [2, E]
    everyone = (epos * ealive[:, None]).sum(0) / jnp.maximum(ealive.sum(), 1)
    n = lanes.sum(1)
    centroid = jnp.where((n > 0)[:, None], (lanes[:, :, None] * epos).sum(1) / jnp.maximum(n, 1)[:, None],
                         everyone)
    return lanes, n, centroid


def _left_by_share(groups, share) -> jnp.ndarray:
    """[G] bool: the leftmost living groups, taken whole until they hold `share` of the living
    allies (a group goes left when the allies before it plus half its own are short of it)."""
    k = groups.centers.shape[0]
    size = jnp.sum(groups.labels[None, :] == jnp.arange(k)[:, None], axis=1) * groups.alive  # [G]
    order = jnp.argsort(jnp.where(groups.alive, groups.centers[:, 0], jnp.inf))
    before = jnp.cumsum(size[order]) - size[order]  # allies in the groups further left, by rank
    return jnp.zeros(k, bool).at[order].set(before + 0.5 * size[order] < share * size.sum())


def defense_groups(groups, battle, scenario: Scenario, action_scale: float) -> jnp.ndarray:
    """[G, 2] actions for defense: hold each lane's gap with groups sized to the enemy coming down it.

    Each decision the living groups are split between the lanes in proportion to the living
    enemies in each (`_left_by_share`: whole groups, leftmost first). A lane's groups wait
    at its gap's exit (`sim.maps.DEFENSE_EXITS`) while any of its enemies is still
    beyond the wall (for the first `DEFENSE_WAIT_S` seconds at most), so the enemy comes through the
    gap a few at a time into all of their fire; then they attack-move at the lane's enemies; a lane
    without living enemies sends its groups to the other. K-means on one block makes near-equal
    groups, so k sets how finely the army splits (k >= 8 comes within a group of the share).
    """
    na = scenario.n_allies
    lanes, n, centroid = _defense_lanes(battle, scenario)
    exits = jnp.asarray(DEFENSE_EXITS, jnp.float32)
    beyond = (lanes & (battle.pos[na:, 1] > DEFENSE_WALL_Y)[None, :]).sum(1)  # [2] not yet through
    wait = (beyond > 0) & (battle.tick * scenario.params.dt < DEFENSE_WAIT_S)
    goal = jnp.where(wait[:, None], exits, centroid)
    goal = jnp.where((n > 0)[:, None], goal, goal[::-1])
    go_left = _left_by_share(groups, n[0] / jnp.maximum(n.sum(), 1))
    goal = jnp.where(go_left[:, None], goal[0][None, :], goal[1][None, :])
    return jnp.clip((goal - groups.centers) / action_scale, -1.0, 1.0)


def _centroid(pos, mask, fallback):
    n = mask.sum()
    return jnp.where(n > 0, (pos * mask[:, None]).sum(0) / jnp.maximum(n, 1), fallback)


def crossfire_groups(groups, battle, scenario: Scenario, action_scale: float) -> jnp.ndarray:
    """[G, 2] actions on crossfire, played through `kmeans_features` (groups by type): a group whose
    living members are mostly melee (the Zealots) attack-moves at the living Marauders (the
    enemies with a bonus), then at the Marines; every other group (the Stalkers) holds the point
    while a Marine lives, then goes for the Marauders. The plan is the third map search's
    (docs/mixed.md)."""
    na = scenario.n_allies
    k = groups.centers.shape[0]
    u = scenario.params.units
    alive = battle.alive[:na]
    member = (groups.labels[None, :] == jnp.arange(k)[:, None]) & alive[None, :]  # [G, A]
    melee_group = (member & (u.range[:na] < 1.0)[None, :]).sum(1) > 0.5 * member.sum(1)
    epos, ealive = battle.pos[na:], battle.alive[na:]
    marauders = ealive & (u.bonus[na:] > 0)
    marines = ealive & ~(u.bonus[na:] > 0)
    everyone = _centroid(epos, ealive, battle.pos[:na].mean(0))
    at_marauders, at_marines = _centroid(epos, marauders, everyone), _centroid(epos, marines, everyone)
    point = jnp.asarray(scenario.params.objective[:2], jnp.float32)
    stalker_goal = jnp.where(marines.any(), point, at_marauders)
    melee_goal = jnp.where(marauders.any(), at_marauders, at_marines)
    goal = jnp.where(melee_group[:, None], melee_goal[None], stalker_goal[None])
    return jnp.clip((goal - groups.centers) / action_scale, -1.0, 1.0)


GROUP_POLICIES = {
    "flat": flat_groups,
    "hill": hill_groups,
    "defense": defense_groups,
    "crossfire": crossfire_groups,
    "flat_mixed": flat_groups,  # flat's plan, through position K-means, wins its mixed variant too
}
# the maps whose own group policy also plays their scaled versions (`MAP_xS`): the others walk to
# fixed waypoints, which a scaled map moves
SCALABLE_GROUP_POLICIES = frozenset({"flat"})
# the decomposition a map's own group policy plays through where it is not position K-means
GROUP_DECOMPOSITIONS: dict[str, str] = {"crossfire": "kmeans_features"}


def stay_groups(groups, battle, scenario: Scenario, action_scale: float) -> jnp.ndarray:
    """[G, 2] zeros: every group's target is its own centre, so the army stands where it starts and
    its members engage as the env's stance lets them (a trivial baseline, played with k = 1)."""
    return jnp.zeros_like(groups.centers)


def centroid_groups(groups, battle, scenario: Scenario, action_scale: float) -> jnp.ndarray:
    """[G, 2] actions walking every group at the centroid of the living enemies (a trivial
    baseline: with k = 1 the army as one, with k = 4 every group on its own)."""
    na = scenario.n_allies
    epos, ealive = battle.pos[na:], battle.alive[na:]
    target = (epos * ealive[:, None]).sum(0) / jnp.maximum(ealive.sum(), 1)
    return jnp.clip((target[None, :] - groups.centers) / action_scale, -1.0, 1.0)


# the trivial group-level policies every map must not be won by (issue 13 item 2):
# name -> (k, policy), each played through the env like `GROUP_POLICIES`
TRIVIAL_GROUP_POLICIES = {
    "stay": (1, stay_groups),
    "k1_centroid": (1, centroid_groups),
    "all_centroid": (4, centroid_groups),
}
