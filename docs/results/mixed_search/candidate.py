"""Best candidate found (meets criteria 1-3, NOT 4): ready-to-paste MapSpec and group policy.

In maps.py:  MIXED = MapSpec(...) below, and add MIXED to MAPS.
In group_scripted.py: mixed_groups below, GROUP_POLICIES["mixed"] = mixed_groups.
Play with EnvConfig(decomposition="kmeans_features", k=2, kmeans_health_weight=0.0) (stance attack_move).
"""
import jax.numpy as jnp
from marl_cluster.config import Stance
from marl_cluster.sim.formations import Block
from marl_cluster.sim.maps import MapSpec, Squad

MIXED = MapSpec(
    name="mixed",
    size=(64.0, 64.0),
    allies=Block(center=(32.0, 32.0), cols=5),
    ally_units=(("stalker", 0.6), ("zealot", 0.4)),
    squads=(
        # 40 marines hold a two-deep line at the top, 28 marauders a block at the bottom; the living
        # enemies' centroid lies ~20 cells from either, so an army that walks at it never engages
        Squad(Block(center=(32.0, 58.0), cols=20), Stance.HOLD, None, share=40 / 68, unit="marine"),
        Squad(Block(center=(32.0, 6.0), cols=8), Stance.HOLD, None, share=28 / 68, unit="marauder"),
    ),
    n_enemies=68,
    time_limit_s=90.0,
    description="mixed army between a holding marine line (top) and a holding marauder block (bottom)",
)


def mixed_groups(groups, battle, scenario, action_scale: float) -> jnp.ndarray:
    """[G, 2]: groups that are mostly zealots (melee: range < 1) attack-move at the living marauders
    (enemies with a bonus), the others at the living marines; a type whose squad is dead goes for
    the other squad. With kmeans_features k = 2 the groups are the two types."""
    na = scenario.n_allies
    k = groups.centers.shape[0]
    u = scenario.params.units
    alive = battle.alive[:na]
    melee = u.range[:na] < 1.0
    member = (groups.labels[None, :] == jnp.arange(k)[:, None]) & alive[None, :]
    zealot_group = (member & melee[None, :]).sum(1) > 0.5 * member.sum(1)
    epos, ealive = battle.pos[na:], battle.alive[na:]
    is_marauder = u.bonus[na:] > 0
    marines, marauders = ealive & ~is_marauder, ealive & is_marauder

    def centroid(m):
        everyone = (epos * ealive[:, None]).sum(0) / jnp.maximum(ealive.sum(), 1)
        return jnp.where(m.any(), (epos * m[:, None]).sum(0) / jnp.maximum(m.sum(), 1), everyone)

    to_marauders = jnp.where(marauders.any(), centroid(marauders), centroid(marines))
    to_marines = jnp.where(marines.any(), centroid(marines), centroid(marauders))
    goal = jnp.where(zealot_group[:, None], to_marauders[None, :], to_marines[None, :])
    return jnp.clip((goal - groups.centers) / action_scale, -1.0, 1.0)
