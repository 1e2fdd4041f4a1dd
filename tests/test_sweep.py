"""The sweep tool on a tiny budget: two configurations, one seed, every artefact, resume, bad input."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import pytest

from marl_cluster import runs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = ["skirmish", "--k", "2", "--independent", "--seeds", "1", "--preset", "smoke", "--battles", "8",
        "--total-steps", "64", "--updates-per-chunk", "1", "--set", "n_steps=4", "--set", "n_minibatches=2",
        "--eval-episodes", "4", "--scripted-episodes", "8"]


def sweep(*args, check=True):
    p = subprocess.run([sys.executable, "-m", "experiments.sweep", *args], cwd=ROOT, capture_output=True, text=True,
                       timeout=900)
    if check:
        assert p.returncode == 0, p.stderr[-3000:]
    return p


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("sweep") / "skirmish")
    p = sweep(*TINY, "--out", out)
    return out, p


@pytest.mark.slow  # the `tiny` sweep trains three configurations in subprocesses (about 80 s)
def test_sweep_writes_every_artefact(tiny):
    out, p = tiny
    for name in ("sweep.json", "scripted.json", "curves.csv", "summary.csv", "summary.md", "curves.png",
                 "curves_episodes.png", "vs_k.png"):
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    with open(os.path.join(out, "summary.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [r["config"] for r in rows] == ["kmeans_k2", "independent"]
    assert [int(r["k"]) for r in rows] == [2, 6]  # skirmish has 6 allies
    for r in rows:
        assert int(r["env_steps"]) == 64 and float(r["peak_rss_mb"]) > 100 and float(r["train_wall_s"]) > 0
        with open(os.path.join(out, r["config"], "eval.json")) as f:
            ev = json.load(f)  # the evaluation columns are the run's own eval.json, seed 0 alone
        assert int(r["eval_seeds"]) == 1 and float(r["eval_win_mode"]) == ev["win_rate"]
        assert float(r["eval_win_sampled"]) == ev["sampled"]["win_rate"]
    with open(os.path.join(out, "curves.csv")) as f:
        curves = list(csv.DictReader(f))
    assert {r["config"] for r in curves} == {"kmeans_k2", "independent"}
    with open(os.path.join(out, "scripted.json")) as f:
        assert set(json.load(f)) == {"blob"}  # skirmish has no reference strategy
    assert "kmeans_k2" in p.stdout and "independent" in p.stdout  # the table is printed


@pytest.mark.slow  # the `tiny` sweep trains three configurations in subprocesses (about 80 s)
def test_resume_skips_finished_configurations(tiny):
    out, _ = tiny
    again = sweep(*TINY, "--out", out, check=False)
    assert again.returncode != 0 and "--resume" in again.stderr
    p = sweep(*TINY, "--out", out, "--resume")
    assert p.stderr.count("finished earlier, skipped") == 2


@pytest.mark.slow  # the `tiny` sweep trains three configurations in subprocesses (about 80 s)
def test_a_sweep_restored_from_its_result_files_skips_what_finished(tiny, tmp_path):
    """What `experiments.archive` keeps is enough to go on with a sweep on a new machine: restored
    into a fresh directory, the same command with --resume trains nothing and rewrites the same
    summary."""
    out, _ = tiny
    kept, restored = str(tmp_path / "kept"), str(tmp_path / "restored")
    for src, dst, extra in ((out, kept, []), (kept, restored, ["--keep-existing"])):
        p = subprocess.run([sys.executable, "-m", "experiments.archive", src, dst, *extra], cwd=ROOT,
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
    assert not any("checkpoints" in d for d, _, _ in os.walk(restored))
    p = sweep(*TINY, "--out", restored, "--resume")
    assert p.stderr.count("finished earlier, skipped") == 2
    with open(os.path.join(out, "summary.csv")) as a, open(os.path.join(restored, "summary.csv")) as b:
        assert a.read() == b.read()


@pytest.mark.parametrize(
    "args, message",
    [
        (["nowhere", "--k", "2"], "unknown"),
        (["skirmish", "--k"], "at least one"),
        (["skirmish", "--k", "7"], "out of range"),
        (["skirmish"], "nothing to sweep"),
        (["skirmish", "--k", "2", "--preset", "huge"], "preset"),
    ],
)
def test_bad_input_fails_before_training(tmp_path, args, message):
    p = sweep(*args, "--out", str(tmp_path / "s"), check=False)
    assert p.returncode == 2 and message in p.stderr
    assert not os.path.exists(tmp_path / "s" / "sweep.json")


@pytest.mark.slow  # the `tiny` sweep trains three configurations in subprocesses (about 80 s)
def test_a_different_sweep_in_the_same_directory_is_refused(tiny):
    out, _ = tiny
    p = sweep(*[a if a != "2" else "3" for a in TINY], "--out", out, "--resume", check=False)
    assert p.returncode == 2 and "different sweep" in p.stderr


@pytest.mark.slow  # the `tiny` sweep trains three configurations in subprocesses (about 80 s)
def test_report_collects_a_sweep_into_results_md(tiny, tmp_path):
    out, _ = tiny
    claims = tmp_path / "claims.md"
    claims.write_text("Hand-written discussion.")
    lanes_dir = tmp_path / "defense_am_lanes"
    lanes_dir.mkdir()
    policy = {"win_rate": 0.5, "allocation_corr": None, "allocation_error": 0.25, "in_centre_at_contact": 0.75,
              "reserve_share": 0.5, "reserve_to_weaker": 0.125, "reserve_to_other": 0.0}
    (lanes_dir / "lanes.json").write_text(json.dumps({"map": "defense", "episodes": 8, "lookahead": 20, "seed": 0,
                                                      "runs": ["r1"], "policies": {"blob": policy}}))
    p = subprocess.run([sys.executable, "-m", "experiments.report", out, "--out", str(tmp_path / "docs"),
                        "--claims", str(claims), "--lanes", str(lanes_dir)], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    text = (tmp_path / "docs" / "results.md").read_text()
    assert "python -m experiments.sweep skirmish --k 2 --independent --seeds 1" in text
    assert "| kmeans_k2 | 2 | 1 | 64 |" in text and "| independent | 6 | 1 | 64 |" in text
    assert "Hand-written discussion." in text
    assert f"Ran on {runs.machine()}." in text and "In the sweep tables the final win rate" in text
    assert "| blob | 0.50 | – | 0.25 | 0.75 | 0.50 | 0.12 | 0.00 |" in text
    assert (tmp_path / "docs" / "results" / "defense_am_lanes.json").exists()
    assert "### Behaviour on defense (defense_am_lanes)" in text
    for name in ("summary.csv", "curves.csv", "scripted.json", "curves.png"):
        assert (tmp_path / "docs" / "results" / f"skirmish_{name}").exists(), name
    bad = subprocess.run([sys.executable, "-m", "experiments.report", str(tmp_path)], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    assert bad.returncode == 2 and "no finished sweep" in bad.stderr


def test_summary_figures_by_hand():
    """Seed 0 crosses 80 % at step 200 (wall 20 s); seed 1 never does; a chunk without finished
    episodes (NaN) is skipped when reading the final rate."""
    from marl_cluster.summaries import summarise

    nan = float("nan")
    cols = ("seed", "env_steps", "wall_s", "episodes", "win_rate", "mean_return", "steps_per_s")
    rows = [dict(zip(cols, v)) for v in [
        (0, 100, 10, 100, 0.5, -1.0, 10),
        (0, 200, 20, 100, 0.8, 0.5, 10),
        (0, 300, 30, 0, nan, nan, 10),
        (1, 100, 10, 100, 0.1, -2.0, 30),
        (1, 200, 20, 100, 0.4, -1.0, 30),
        (1, 300, 30, 100, 0.6, -0.5, 30),
    ]]
    s = summarise({"name": "kmeans_k2", "decomposition": "kmeans"}, rows,
                  {"groups": 2, "wall_s": 40.0, "peak_rss_mb": 500.0}, None)
    # the sample SD of (0.8, 0.6), ddof = 1: sqrt(0.02), not the population's 0.1
    assert s["final_win_mean"] == pytest.approx(0.7) and s["final_win_std"] == pytest.approx(0.02 ** 0.5)
    assert (s["final_win_min"], s["final_win_max"]) == (0.6, 0.8)
    assert s["seeds_reaching_80"] == 1 and s["steps_to_80_median"] == 200 and s["wall_to_80_median_s"] == 20
    assert s["episodes_to_80_median"] == 200  # seed 0's 100 + 100 episodes by step 200
    assert s["final_return_mean"] == pytest.approx(0.0) and s["env_steps"] == 300 and s["steps_per_s"] == 20
    # sparse chunks are pooled up to 100 episodes: seed 1's last chunk of 1 lucky win no longer reads 1.0
    sparse = [dict(r, episodes=50) for r in rows if r["seed"] == 1] + [
        {"seed": 1, "env_steps": 400, "wall_s": 40, "episodes": 1, "win_rate": 1.0, "mean_return": 2.0,
         "steps_per_s": 30}]
    s = summarise({"name": "kmeans_k2", "decomposition": "kmeans"}, sparse,
                  {"groups": 2, "wall_s": 40.0, "peak_rss_mb": 500.0}, None)
    assert s["final_win_mean"] == pytest.approx((0.6 * 50 + 0.4 * 50 + 1.0) / 101)
    assert s["seeds_reaching_80"] == 0


def test_reaching_80_needs_100_episodes():
    """Seed 0 reads 1.00 off its first 3 episodes; that is not a full window, so it reaches 80 %
    only at step 300, when its latest 100 episodes win 90 %."""
    from marl_cluster.summaries import summarise

    cols = ("seed", "env_steps", "wall_s", "episodes", "win_rate", "mean_return", "steps_per_s")
    rows = [dict(zip(cols, v)) for v in [
        (0, 100, 10, 3, 1.0, 1.0, 10),
        (0, 200, 20, 100, 0.5, 0.0, 10),
        (0, 300, 30, 100, 0.9, 1.0, 10),
    ]]
    s = summarise({"name": "kmeans_k1", "decomposition": "kmeans"}, rows,
                  {"groups": 1, "wall_s": 40.0, "peak_rss_mb": 500.0}, None)
    assert s["seeds_reaching_80"] == 1 and s["steps_to_80_median"] == 300 and s["episodes_to_80_median"] == 203
