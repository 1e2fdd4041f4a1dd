"""benchmarks.scale_out: the chunk rate it reads from a run's metrics.csv, its refusals, and (slow)
one real round of its single-process and two-process configurations on a tiny map."""

from __future__ import annotations

import csv
import os

import pytest

from benchmarks import scale_out


def _metrics(run_dir, rates):
    os.makedirs(run_dir)
    with open(os.path.join(run_dir, "metrics.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["seed", "update", "steps_per_s"])
        w.writeheader()
        # written out of order: the first chunk is the one with the lowest update, not the first row
        for u, r in sorted(enumerate(rates), key=lambda t: -t[0]):
            w.writerow({"seed": 0, "update": 2 * (u + 1), "steps_per_s": r})


def test_the_chunk_rate_is_the_median_after_the_compile_chunk(tmp_path):
    run = str(tmp_path / "run")
    _metrics(run, [10.0, 400.0, 100.0, 300.0, 200.0])  # 10: the compile chunk, left out
    assert scale_out.chunk_rate(run) == 250.0
    one = str(tmp_path / "one")
    _metrics(one, [10.0])
    with pytest.raises(RuntimeError, match="fewer than 2 chunks"):
        scale_out.chunk_rate(one)


def test_bad_settings_are_refused_before_anything_runs(capsys):
    with pytest.raises(SystemExit):
        scale_out.main(["--chunks", "1"])
    assert "--chunks >= 2" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        scale_out.main(["--modes", "three_processes"])
    assert "invalid choice" in capsys.readouterr().err
    with pytest.raises(ValueError, match="mode must be one of"):
        scale_out.measure("three", "/nonexistent", "t", "skirmish", 2, 1, 2, 60.0)
    with pytest.raises(SystemExit):
        scale_out.main(["--paired", "--modes", "two_processes", "two_devices"])
    assert "--modes needs one and another" in capsys.readouterr().err


def test_the_paired_schedule_puts_one_beside_each_mode():
    """--paired: per round each other mode right beside its own `one`, `one` first in even rounds
    and second in odd ones; unpaired, every mode once, the order reversed every other round."""
    modes = ["one", "two_processes", "two_devices"]
    assert scale_out.schedule(modes, 2, paired=False) == [
        [("one", None), ("two_processes", None), ("two_devices", None)],
        [("two_devices", None), ("two_processes", None), ("one", None)]]
    assert scale_out.schedule(modes, 2, paired=True) == [
        [("one", "two_processes"), ("two_processes", "two_processes"), ("one", "two_devices"),
         ("two_devices", "two_devices")],
        [("two_processes", "two_processes"), ("one", "two_processes"), ("two_devices", "two_devices"),
         ("one", "two_devices")]]



@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="the two-core modes are refused on one core")
def test_paired_ratios_are_taken_within_each_pair(monkeypatch, capsys):
    """With --paired, vs_one is the median of each run's ratio to the `one` beside it, not the ratio
    of medians: here `one` slows down 2x from round to round and the mode is always 1.5x its pair."""
    import json

    calls = []

    def fake(mode, tmp, tag, *a):
        r = int(tag[1])
        calls.append((r, mode))
        return 1000.0 / 2**r * (1.5 if mode == "two_processes" else 1.0)

    monkeypatch.setattr(scale_out, "measure", fake)
    assert scale_out.main(["--paired", "--rounds", "3", "--modes", "one", "two_processes", "--json"]) == 0
    rows = {r["mode"]: r for r in map(json.loads, capsys.readouterr().out.strip().splitlines())}
    assert rows["two_processes"]["pair_ratios"] == [1.5, 1.5, 1.5] and rows["two_processes"]["vs_one"] == 1.5
    assert rows["one"]["all"] == [1000.0, 500.0, 250.0] and rows["two_processes"]["paired"]
    assert calls == [(0, "one"), (0, "two_processes"), (1, "two_processes"), (1, "one"), (2, "one"),
                     (2, "two_processes")]


@pytest.mark.bench
@pytest.mark.slow  # three tiny training runs, each its own JAX process (~1-2 min on 2 cores)
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="the two-process mode pins one process per core")
def test_one_round_of_one_and_two_processes(capsys):
    assert scale_out.main(["--map", "skirmish", "--battles", "4", "--chunks", "3", "--updates-per-chunk", "1",
                           "--rounds", "1", "--modes", "one", "two_processes", "--json"]) == 0
    import json

    rows = {r["mode"]: r for r in map(json.loads, capsys.readouterr().out.strip().splitlines())}
    assert set(rows) == {"one", "two_processes"}
    assert rows["one"]["decisions_per_s"] > 0 and rows["two_processes"]["decisions_per_s"] > 0
    assert rows["one"]["vs_one"] == 1.0 and rows["two_processes"]["battles"] == 8
