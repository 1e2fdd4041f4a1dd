"""benchmarks.train_throughput --interleave: every configuration in one process, on the devices asked
for (the map registry imports JAX, so the devices must be set before it); --variants: changes of the
training config timed side by side, a bad one refused before anything compiles."""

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
                        "--battles", "4", "--devices", "2", "--interleave", "--repeats", "2", "--json",
                        "--variants", "-", "n_epochs=1,n_minibatches=1"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    rows = [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]
    assert [(r["decomposition"], r["variant"], r["devices"]) for r in rows] == [
        ("kmeans", "-", 2), ("kmeans", "n_epochs=1,n_minibatches=1", 2),
        ("independent", "-", 2), ("independent", "n_epochs=1,n_minibatches=1", 2)]
    assert rows[0]["vs_first"] == 1.0 and all(r["decisions_per_s"] > 0 and len(r["update_times_s"]) == 2 for r in rows)


@pytest.mark.parametrize("variant, message", [
    ("n_epochs=0", "--variants 'n_epochs=0': TrainConfig.n_epochs must be"),
    ("n_minibatches=3", "n_minibatches=3 must divide n_steps"),
    ("no_such_field=1", "TrainConfig has no field 'no_such_field'"),
])
def test_a_bad_variant_is_refused_before_anything_compiles(capsys, variant, message):
    from benchmarks import train_throughput

    with pytest.raises(SystemExit) as e:
        train_throughput.main(["--presets", "fast", "--ks", "4", "--variants", "-", variant])
    assert e.value.code == 2
    assert message in capsys.readouterr().err


def test_a_variant_is_the_config_with_its_fields_set():
    from benchmarks import train_throughput

    base = train_throughput.config("hill", "fast", 4, 8, "images")
    two = train_throughput.config("hill", "fast", 4, 8, "images", "n_epochs=2, n_minibatches=2")
    assert (base.n_epochs, base.n_minibatches) == (4, 4) and (two.n_epochs, two.n_minibatches) == (2, 2)
    assert train_throughput.variant_overrides("-") == []
