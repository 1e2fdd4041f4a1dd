"""A hand-written *group-level* policy for hill: the reference strategy expressed through the
environment's interface (k groups, each moved by a 2-D action to `centre + c * action`).

It answers a question the unit-level scripted armies cannot: can the decision-level environment,
as a learner sees it, express a winning strategy at all? The groups are ranked by the y of their
centres each decision: the top one walks round the ridge's upper end, the bottom one round the
lower end, the others wait in front of the passage; once both flanks are past the ridge every group
heads for the centroid of the living enemies. The actions point at each group's waypoint and
saturate at +-1 beyond `action_scale` cells.

    python -m experiments.evaluate hill --policy groups --k 3 --stance attack_move

`marl_cluster.evaluation.evaluate_groups` plays it through the env.
"""

from __future__ import annotations

import jax.numpy as jnp

from marl_cluster.sim.maps import Scenario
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


GROUP_POLICIES = {"hill": hill_groups}
