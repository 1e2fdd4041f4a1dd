"""Probe: flat's unit-level reference at 15 v 15 on flat's own geometry (issue 18), 200 battles."""
import dataclasses
import json

from marl_cluster import evaluation
from marl_cluster.sim import maps, scripted

maps.MAPS["flat15"] = dataclasses.replace(maps.FLAT, name="flat15", n_allies=15, n_enemies=15)
scripted.REFERENCE["flat15"] = scripted.flat_reference
for p in ("reference", "blob"):
    out = evaluation.evaluate_scripted("flat15", p, 200)
    print(json.dumps({"map": "flat15", "policy": p, "episodes": 200, "win": out["win_rate"],
                      "loss": out["loss_rate"], "timeout": out["timeout_rate"],
                      "allies_alive": out["mean_allies_alive"]}), flush=True)
