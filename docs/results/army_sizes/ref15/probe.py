"""Probe: flat's group reference at 15 v 15 under other staging times and points (issue 18)."""
import itertools
import json
import sys

from marl_cluster import evaluation
from marl_cluster.control import group_scripted as gs

m = "flat_x0.57735"
scale = 0.57735
times = [float(a) for a in sys.argv[1].split(",")]  # e.g. 0,3,6.9,12,20
points = [tuple(map(float, p.split(":"))) for p in sys.argv[2].split(",")]  # e.g. 2:2
for stage_s, stage in itertools.product(times, points):
    gs.FLAT_STAGE_S = stage_s / scale  # the policy multiplies by the map's scale
    gs.FLAT_STAGE = stage
    out = evaluation.evaluate_groups(m, 100, 4, "attack_move", 0, policy="groups")
    print(json.dumps({"stage_s": stage_s, "stage": stage, "win": out["win_rate"], "loss": out["loss_rate"],
                      "timeout": out["timeout_rate"], "allies_alive": out["mean_allies_alive"]}), flush=True)
