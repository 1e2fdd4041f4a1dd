"""Group actions to unit orders: the paper's execution step.

A group's action is a 2-D vector in [-1, 1]^2; its target is `center + c * action`, clipped to the
map, held for the decision's `frame_skip` ticks. Every member walks to its group's target and uses
the simulator's low-level micro (fire at an enemy in range, chosen by the map's `Targeting`, when
the weapon is ready).
Dead allies and empty groups have no members, so their actions change nothing.
"""

from __future__ import annotations

import jax.numpy as jnp

from marl_cluster.config import Stance
from marl_cluster.control.decompose import Groups
from marl_cluster.sim.types import Orders


def group_targets(groups: Groups, actions: jnp.ndarray, scale: float, size: jnp.ndarray) -> jnp.ndarray:
    """[G, 2] target of each group: centre + scale * clip(action, -1, 1), kept on the map."""
    t = groups.centers + scale * jnp.clip(actions, -1.0, 1.0)
    return jnp.clip(t, 0.0, size[None, :])


def execute(
    groups: Groups, actions: jnp.ndarray, ally_pos: jnp.ndarray, scale: float, size: jnp.ndarray, stance: Stance
) -> Orders:
    """Orders for the allies ([A] leaves): members go to their group's target with `stance`
    (`EnvConfig.group_stance`); the dead stay."""
    targets = group_targets(groups, actions, scale, size)
    label = jnp.maximum(groups.labels, 0)
    member_target = jnp.where((groups.labels >= 0)[:, None], targets[label], ally_pos)
    return Orders(target=member_target, stance=jnp.full(ally_pos.shape[0], stance, jnp.int32))
