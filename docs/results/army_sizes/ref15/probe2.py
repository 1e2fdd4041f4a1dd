"""Probe: other group references for flat at 15 v 15 (issue 18): roll up the arc from its lower end."""
import json
import sys

import jax.numpy as jnp

from marl_cluster import evaluation
from marl_cluster.control import group_scripted as gs


def make(n_end, stage_s, stage):
    def pol(groups, battle, scenario, action_scale):
        na, _ne = scenario.n_allies, scenario.n_enemies
        epos, ealive = battle.pos[na:], battle.alive[na:]
        # the n_end living enemies lowest in arc order (the arc is spawned in order of angle)
        rank = jnp.cumsum(ealive) * ealive
        end = ealive & (rank <= n_end)
        fight = (epos * end[:, None]).sum(0) / jnp.maximum(end.sum(), 1)
        early = battle.tick * scenario.params.dt < stage_s
        goal = jnp.where(early, jnp.asarray(stage, jnp.float32), fight)
        return jnp.clip((goal[None, :] - groups.centers) / action_scale, -1.0, 1.0)
    return pol

m = sys.argv[1] if len(sys.argv) > 1 else "flat_x0.57735"
for n_end in (1, 3, 7):
    for stage_s, stage in ((0.0, (2.0, 2.0)), (3.0, (2.0, 2.0)), (6.0, (2.0, 2.0))):
        gs.GROUP_POLICIES["flat"] = make(n_end, stage_s, stage)
        out = evaluation.evaluate_groups(m, 100, 4, "attack_move", 0, policy="groups")
        print(json.dumps({"map": m, "n_end": n_end, "stage_s": stage_s, "win": out["win_rate"],
                          "loss": out["loss_rate"], "timeout": out["timeout_rate"],
                          "allies_alive": out["mean_allies_alive"]}), flush=True)
