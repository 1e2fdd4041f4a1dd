"""benchmarks.train_throughput --interleave: every configuration in one process, on the devices asked
for (the map registry imports JAX, so the devices must be set before it)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.slow  # two tiny trainers compiled in a subprocess (about a minute)
def test_interleave_runs_on_the_devices_asked_for():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # as a user's shell has it
    p = subprocess.run([sys.executable, "-m", "benchmarks.train_throughput", "--presets", "smoke", "--ks", "2", "45",
                        "--battles", "4", "--devices", "2", "--interleave", "--repeats", "2", "--json"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    rows = [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]
    assert [(r["decomposition"], r["devices"]) for r in rows] == [("kmeans", 2), ("independent", 2)]
    assert rows[0]["vs_first"] == 1.0 and all(r["decisions_per_s"] > 0 and len(r["update_times_s"]) == 2 for r in rows)
