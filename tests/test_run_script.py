"""docs/results/i14/run.sh, issue 14's chain of runs, on a tiny budget: each seed by the map's
default command at the grid's pick, its result files kept as it ends (no checkpoints), the
independent agent's episode budget from the clustered seeds, the comparison page, and a second
call (also on a "new machine", the run directories gone) that trains nothing."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join("docs", "results", "i14", "run.sh")
TINY = ("--preset smoke --battles 8 --total-steps 128 --updates-per-chunk 2 --set n_steps=4 --set n_minibatches=2 "
        "--set env.sim.frame_skip=64 --eval-episodes 4 --stop-check-episodes 0")


def chain(tmp_path, *args, check=True, **env_over):
    env = dict(os.environ, RUNS=str(tmp_path / "runs"), KEEP=str(tmp_path / "keep"), SEEDS="0 1", IND_SEEDS="0",
               EXTRA=TINY, PATH=os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
    env.update(env_over)
    p = subprocess.run(["sh", SCRIPT, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=1500)
    if check:
        assert p.returncode == 0, (p.stdout + p.stderr)[-3000:]
        return p.stdout + p.stderr
    return p


def write_grid(keep, picks=None):
    """A finished one-trial tuning grid (tune.json) with the given picks."""
    picks = picks or {"kmeans": {"lr": 0.001, "ent_coef": 0.003}, "independent": {"lr": 0.0003, "ent_coef": 0.01}}
    (keep / "tune_hill").mkdir(parents=True)
    rows = [{"trial": "a", "decomposition": d} for d in ("kmeans", "independent")]
    (keep / "tune_hill" / "tune.json").write_text(json.dumps({"trials_finished": 1, "trials_asked": 1, "rows": rows,
                                                             "picks": picks}))


@pytest.mark.slow  # three tiny runs in subprocesses, and the comparison twice (about 3 minutes)
def test_the_issue14_chain_on_a_tiny_budget(tmp_path):
    keep = tmp_path / "keep"
    write_grid(keep)
    out = chain(tmp_path, "compare", "skirmish", "kmeans_k2")
    runs = ["kmeans_k2_s0", "kmeans_k2_s1", "independent_s0"]
    for name in runs:
        for f in ("config.json", "eval.json", "metrics.csv"):
            assert (keep / "skirmish" / name / f).exists(), (name, f)
    assert not any("checkpoints" in d or "tb" in os.path.basename(d) for d, _, _ in os.walk(keep))
    km = json.loads((keep / "skirmish" / "kmeans_k2_s1" / "config.json").read_text())
    ind = json.loads((keep / "skirmish" / "independent_s0" / "config.json").read_text())
    assert (km["seed"], km["lr"], km["ent_coef"], km["env"]["k"]) == (1, 0.001, 0.003, 2)  # each at its pick
    assert (ind["env"]["decomposition"], ind["lr"], ind["ent_coef"]) == ("independent", 0.0003, 0.01)
    with open(keep / "skirmish" / "compare" / "seeds.csv") as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["run"] for r in rows) == sorted(runs)
    text = (keep / "skirmish" / "compare" / "compare.md").read_text()
    assert "kmeans_k2" in text and "independent" in text
    assert "finished earlier" not in out and len(re.findall(r"\d\d:\d\d training", out)) == 3
    again = chain(tmp_path, "compare", "skirmish", "kmeans_k2")
    assert again.count("finished earlier") == 3 and not re.search(r"\d\d:\d\d training", again)
    subprocess.run(["rm", "-rf", str(tmp_path / "runs")], check=True)  # a new machine: only the kept files
    again = chain(tmp_path, "compare", "skirmish", "kmeans_k2")
    assert again.count("finished earlier") == 3 and not re.search(r"\d\d:\d\d training", again)


def test_an_unfinished_grid_gives_no_pick(tmp_path):
    """Picks from half a grid are not the grid's picks: the chain refuses before it trains anything.
    (A trial whose K-means half finished counts for K-means only.)"""
    keep = tmp_path / "keep"
    (keep / "tune_hill").mkdir(parents=True)
    rows = [{"trial": t, "decomposition": "kmeans"} for t in "abc"] + [{"trial": "a", "decomposition": "independent"}]
    picks = {"kmeans": {"lr": 0.0003, "ent_coef": 0.001}, "independent": {"lr": 0.0003, "ent_coef": 0.001}}
    (keep / "tune_hill" / "tune.json").write_text(json.dumps({"trials_finished": 6, "trials_asked": 6, "rows": rows,
                                                             "picks": picks}))
    env = dict(os.environ, RUNS=str(tmp_path / "runs"), KEEP=str(keep), SEEDS="0", IND_SEEDS="0",
               PATH=os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
    p = subprocess.run(["sh", SCRIPT, "compare", "skirmish", "kmeans_k2"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode != 0
    assert "3 of 6 trials finished for kmeans" in p.stderr and "finish step 1" in p.stderr
    assert not (tmp_path / "runs" / "skirmish").exists()


@pytest.mark.slow  # two tiny runs in subprocesses and the comparison (a few minutes; with the test above 8.7 min here)
def test_one_budget_for_every_configuration(tmp_path):
    """`budget MAP DECISIONS CONFIG...` (issue 17's experiment): each configuration at its pick and
    at the same decisions, the independent agent included, with no episode cap, then the page."""
    keep = tmp_path / "keep"
    write_grid(keep)
    out = chain(tmp_path, "budget", "skirmish", "192", "kmeans_k2", "independent", SEEDS="0",
                EXTRA=TINY.replace("--total-steps 128 ", ""))
    km = json.loads((keep / "skirmish" / "kmeans_k2_s0" / "config.json").read_text())
    ind = json.loads((keep / "skirmish" / "independent_s0" / "config.json").read_text())
    assert (km["total_steps"], km["lr"], km["env"]["decomposition"], km["env"]["k"]) == (192, 0.001, "kmeans", 2)
    assert (ind["total_steps"], ind["lr"], ind["env"]["decomposition"]) == (192, 0.0003, "independent")
    assert len(re.findall(r"\d\d:\d\d training", out)) == 2 and "--max-episodes" not in out
    with open(keep / "skirmish" / "compare" / "seeds.csv") as f:
        assert sorted(r["run"] for r in csv.DictReader(f)) == ["independent_s0", "kmeans_k2_s0"]


def test_a_configuration_that_names_no_decomposition_is_refused_before_training(tmp_path):
    keep = tmp_path / "keep"
    write_grid(keep)
    p = chain(tmp_path, "budget", "skirmish", "192", "kmeans_k2", "kmeans4", check=False)
    assert p.returncode != 0
    assert "configuration 'kmeans4' is neither DECOMPOSITION_kK nor independent" in p.stderr
    assert not (tmp_path / "runs" / "skirmish").exists()


def fake_run(run_dir, latest=(20, 30), best=30):
    """A stopped run's directory as the trainer leaves it: two latest checkpoints (and one of orbax's
    unfinished writes), one best."""
    (run_dir / "checkpoints" / "latest").mkdir(parents=True)
    for step in latest:
        (run_dir / "checkpoints" / "latest" / str(step)).mkdir()
        (run_dir / "checkpoints" / "latest" / str(step) / "commit_success.txt").write_text(str(step))
    (run_dir / "checkpoints" / "latest" / "40.orbax-checkpoint-tmp-7").mkdir()
    (run_dir / "checkpoints" / "best" / str(best)).mkdir(parents=True)
    (run_dir / "config.json").write_text("{}")
    (run_dir / "metrics.csv").write_text("update\n10\n20\n30\n35\n")


def test_a_run_carried_to_another_machine_comes_back_with_its_newest_checkpoints(tmp_path):
    runs, carry = tmp_path / "runs", tmp_path / "keep" / "carry"
    fake_run(runs / "hill" / "independent_s1")
    out = chain(tmp_path, "carry", "hill", "independent_s1")
    assert "from update 30; commit it" in out
    assert sorted(os.listdir(carry / "hill")) == ["independent_s1.tar.gz"]  # (no .part left)
    subprocess.run(["rm", "-rf", str(runs)], check=True)  # a new machine
    out = chain(tmp_path, "uncarry", "hill", "independent_s1")
    back = runs / "hill" / "independent_s1"
    assert "unpacked" in out and (back / "metrics.csv").read_text().endswith("35\n")
    assert os.listdir(back / "checkpoints" / "latest") == ["30"]  # the newest only, no unfinished write
    assert os.listdir(back / "checkpoints" / "best") == ["30"]
    p = chain(tmp_path, "uncarry", "hill", "independent_s1", check=False)  # never over a directory there
    assert p.returncode == 2 and "exists; remove it first" in p.stderr


def test_carry_refuses_a_run_with_nothing_to_resume_from(tmp_path):
    p = chain(tmp_path, "carry", "hill", "independent_s1", check=False)
    assert p.returncode == 2 and "no run directory at" in p.stderr
    fake_run(tmp_path / "runs" / "hill" / "independent_s1", latest=())
    p = chain(tmp_path, "carry", "hill", "independent_s1", check=False)
    assert p.returncode == 2 and "no complete checkpoint" in p.stderr
    assert not (tmp_path / "keep" / "carry" / "hill" / "independent_s1.tar.gz").exists()


def test_carry_refuses_a_run_still_training(tmp_path):
    run_dir = tmp_path / "runs" / "hill" / "independent_s1"
    fake_run(run_dir)
    trainer = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", "--out", str(run_dir)])
    try:
        p = chain(tmp_path, "carry", "hill", "independent_s1", check=False)
    finally:
        trainer.kill()
        trainer.wait()
    assert p.returncode == 2 and "still training; stop it first" in p.stderr


def test_lanes_names_the_seeds_without_checkpoints_and_refuses_when_none_has_one(tmp_path):
    """`run.sh lanes` plays every defense seed, grouped or independent, that still has its
    checkpoints; one whose directory lost them (a new machine keeps only the result files) is named
    and left out, and with none left it stops with a clear error before anything plays."""
    for name in ("kmeans_k2_s0", "independent_s1"):
        (tmp_path / "runs" / "defense" / name).mkdir(parents=True)
    (tmp_path / "runs" / "defense" / "kmeans_k2_s0.log").write_text("a run's log, not a run\n")
    p = chain(tmp_path, "lanes", check=False)
    assert p.returncode == 2
    for name in ("kmeans_k2_s0", "independent_s1"):
        assert "lanes: " + str(tmp_path / "runs" / "defense" / name) + " has no checkpoint, left out" in p.stdout
    assert ".log" not in p.stdout + p.stderr
    assert "no defense run with a checkpoint" in p.stderr


def test_ksweep_refuses_a_map_it_does_not_sweep_before_anything_runs(tmp_path):
    p = chain(tmp_path, "ksweep", "flat", "moon", check=False)  # (no grid either: the map is checked first)
    assert p.returncode == 2
    assert "run.sh ksweep: map 'moon' is not one of hill, flat, defense" in p.stderr
    assert not (tmp_path / "runs").exists()
