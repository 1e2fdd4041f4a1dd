"""benchmarks.tick_ab: an older physics.py loaded beside today's, and the alternated timing."""

from __future__ import annotations

import os
import subprocess

import pytest

from benchmarks import tick_ab
from marl_cluster.sim import physics

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _is_git_checkout() -> bool:
    return subprocess.run(["git", "-C", REPO, "rev-parse", "HEAD"], capture_output=True).returncode == 0


def test_a_revision_git_cannot_show_is_refused_by_name():
    with pytest.raises(SystemExit) as e:
        tick_ab.main(["--against", "no-such-revision-xyz", "--maps", "skirmish"])
    assert e.value.code == 2
    with pytest.raises(SystemExit):
        tick_ab.main(["--against", "HEAD", "--maps", "nowhere"])  # refused before any git or compile


@pytest.mark.skipif(not _is_git_checkout(), reason="needs the repository's git history")
def test_the_committed_tick_plays_the_same_battles_as_todays():
    # against HEAD the loaded file is today's physics.py unless the work tree changed it; either
    # way it is a separate module whose tick must run in the same harness
    old = tick_ab.load_physics_at("HEAD", REPO)
    assert old is not physics and callable(old.tick)
    row = tick_ab.measure("skirmish", {"HEAD": old.tick, "today": physics.tick}, battles=2, chunk=2, rounds=2,
                          n_ticks=32)
    assert set(row["world_steps_per_s"]) == {"HEAD", "today"}
    assert all(v > 0 for v in row["world_steps_per_s"].values())
    assert row["speed_vs_HEAD"]["HEAD"] == 1.0 and len(row["round_ratios"]["today"]) == 2
    committed = subprocess.run(["git", "-C", REPO, "diff", "--quiet", "HEAD", "--", tick_ab.PHYSICS]).returncode == 0
    if committed:  # the same file: the same arithmetic, so the same battles to the bit
        assert row["max_position_gap"]["today"] == 0.0


def test_the_same_tick_twice_gives_identical_battles_and_a_ratio_near_one():
    row = tick_ab.measure("skirmish", {"a": physics.tick, "b": physics.tick}, battles=2, chunk=2, rounds=3,
                          n_ticks=32)
    assert row["max_position_gap"] == {"a": 0.0, "b": 0.0}
    assert row["units"] > 0 and row["rounds"] == 3
    assert 0.2 < row["speed_vs_a"]["b"] < 5.0  # the same program: no order-of-magnitude gap


def test_the_profile_names_the_tick_s_xla_operations_with_their_shares():
    rows = tick_ab.profile("skirmish", battles=2, chunk=2, top=5, n_ticks=16)
    assert 1 <= len(rows) <= 5
    assert all(r["ms_per_tick"] > 0 and r["calls"] >= 1 for r in rows)
    assert sum(r["share"] for r in rows) <= 1.0 + 1e-9
    assert [r["ms_per_tick"] for r in rows] == sorted((r["ms_per_tick"] for r in rows), reverse=True)
    assert not any(r["op"].startswith(("$", "while")) for r in rows)  # XLA's ops, not host frames or loops


def test_the_profile_or_a_revision_must_be_asked_for():
    with pytest.raises(SystemExit):
        tick_ab.main(["--maps", "skirmish"])
    with pytest.raises(SystemExit):
        tick_ab.main(["--against", "HEAD", "--profile", "3"])
