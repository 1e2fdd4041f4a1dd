"""Probe: 15 v 15 on flat's own geometry (no length scaling), the armies thinned instead (issue 18).

Registers, for this process only, flat with N allies and N enemies (map size, arc radius 28 unchanged)
as `flatN` (`flatNr1` with the arc in one row instead of two) and plays 100 battles of each row:

    python docs/results/army_sizes/ref15/probe3.py STAGES [N] [--groups-only]
        flat's group reference with k = 2, 3, 4, 5 and the walk to the corner lasting each of
        STAGES seconds (e.g. 0,3,6,9,12,15,18,22,26; flat's own is 12), on both arcs; then, unless
        --groups-only, the trivial group policies and blob on the two-row arc.
"""
import dataclasses
import json
import sys

from marl_cluster import evaluation
from marl_cluster.control import group_scripted as gs
from marl_cluster.sim import maps

stages = [float(a) for a in sys.argv[1].split(",")]
n = int(sys.argv[2]) if len(sys.argv) > 2 and sys.argv[2].isdigit() else 15
groups_only = "--groups-only" in sys.argv
arc = maps.FLAT.squads[0]
names = {}
for rows in (2, 1):
    name = f"flat{n}" + ("" if rows == 2 else "r1")
    squad = dataclasses.replace(arc, formation=dataclasses.replace(arc.formation, rows=rows))
    maps.MAPS[name] = dataclasses.replace(maps.FLAT, name=name, n_allies=n, n_enemies=n, squads=(squad,))
    gs.GROUP_POLICIES[name] = gs.flat_groups
    names[rows] = name


def row(name, policy, out, **kw):
    print(json.dumps({"map": name, "policy": policy, **kw, "win": out["win_rate"], "loss": out["loss_rate"],
                      "timeout": out["timeout_rate"], "allies_alive": out["mean_allies_alive"]}), flush=True)


for name in names.values():
    for k in (2, 3, 4, 5):
        for stage_s in stages:
            gs.FLAT_STAGE_S = stage_s
            row(name, "groups", evaluation.evaluate_groups(name, 100, k, "attack_move", 0, policy="groups"),
                k=k, stage_s=stage_s)
if not groups_only:
    for p in ("all_centroid", "k1_centroid", "stay"):
        row(names[2], p, evaluation.evaluate_groups(names[2], 100, None, "attack_move", 0, policy=p))
    row(names[2], "blob", evaluation.evaluate_scripted(names[2], "blob", 100))
