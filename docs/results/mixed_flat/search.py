"""The two flat_mixed candidates (docs/mixed.md, "Flat, mixed"): flat's geometry, the allies 60/40
Stalkers/Zealots, the arc in two wings of one type each; blob, the trivial group policies and
flat's plan through kmeans and kmeans_features (k = 4), N episodes each (output: search_100.log):

    cd docs/results/mixed_flat && PYTHONPATH=../../.. python search.py 100 \\
        '[{"lower": "stalker", "upper": "zealot", "nl": 27, "nu": 18, "split_deg": 15}]'
"""
import json
import os
import sys
import time

import numpy as np

# the third mixed search's harness (make_spec, blob, trivials, make_player, make_env), kept as it ran
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "mixed_search3"))
import harness  # noqa: E402

from marl_cluster.control.group_scripted import flat_groups  # noqa: E402


def cfg(lower, upper, nl, nu, split_deg=0.0, radius=28.0, zshare=0.4):
    """The harness's map dict: flat's block at (12, 32), the arc (centre (14, 32), ±75°) cut at
    `split_deg` into a lower wing of `nl` `lower` units and an upper wing of `nu` `upper` units."""
    def wing(start, end, n, unit):
        arc = {"kind": "arc", "center": (14.0, 32.0), "radius": radius, "start_deg": start, "end_deg": end, "rows": 2}
        return {"form": arc, "stance": "attack_move", "goal": (12.0, 32.0), "n": n, "unit": unit}

    return {"size": (64.0, 64.0), "ally": (12.0, 32.0), "zshare": zshare, "time": 90.0,
            "squads": [wing(-75, split_deg, nl, lower), wing(split_deg, 75, nu, upper)]}


def evaluate(c, n, label):
    t0 = time.time()
    out = {"blob": harness.blob(c, n)}
    out.update(harness.trivials(c, n))
    for dec in ("kmeans", "kmeans_features"):
        play = harness.make_player(harness.make_env(dec, 4), lambda g, b, s, a, th: flat_groups(g, b, s, a), n)
        out[f"ref_{dec}_k4"] = play(np.zeros(1))
    wins = ", ".join(f"{k} {v['win']:.2f}" for k, v in out.items())
    print(f"{label}: {wins} ({n} episodes each, {time.time() - t0:.0f} s)", flush=True)
    return out


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    for cd in json.loads(sys.argv[2]):
        evaluate(cfg(**cd), n, json.dumps(cd))
