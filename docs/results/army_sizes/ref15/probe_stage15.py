"""Probe: flat's group reference at 15 v 15 on flat's own geometry, other staging points (issue 18).

100 battles a row: `python docs/results/army_sizes/ref15/probe_stage15.py`; the rows are in
`probe_stage15_rows_2026-12-25.jsonl`.
"""
import dataclasses
import json

from marl_cluster import evaluation
from marl_cluster.control import group_scripted as gs
from marl_cluster.sim import maps

maps.MAPS["flat15"] = dataclasses.replace(maps.FLAT, name="flat15", n_allies=15, n_enemies=15)
gs.GROUP_POLICIES["flat15"] = gs.flat_groups
for stage in [(8.0, 4.0), (4.0, 4.0), (8.0, 2.0), (12.0, 2.0), (2.0, 10.0)]:
    for st in (9.0, 12.0, 15.0):
        for k in (4, 5):
            gs.FLAT_STAGE, gs.FLAT_STAGE_S = stage, st
            out = evaluation.evaluate_groups("flat15", 100, k, "attack_move", 0, policy="groups")
            print(json.dumps(dict(stage=stage, stage_s=st, k=k, win=out["win_rate"],
                                  alive=out["mean_allies_alive"])), flush=True)
