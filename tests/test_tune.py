"""The tuning protocol (experiments.tune): the pick by hand, the table from hand-written trial
summaries, bad input refused before anything runs, and one tiny trial end to end."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys

import pytest

from experiments import tune

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
nan = float("nan")


def row(trial, dec, win, eps, lr=1e-3, ent=0.001):
    return {"trial": trial, "lr": lr, "ent_coef": ent, "decomposition": dec, "k": 4, "seeds": 2,
            "eval_win_mode": win, "eval_win_sampled": win, "final_win_mean": win, "final_win_std": 0.0,
            "seeds_reaching_80": 0 if math.isnan(eps) else 2, "episodes_to_80_median": eps, "train_wall_s": 1.0}


def test_pick_takes_the_best_evaluation_then_fewer_episodes():
    rows = [row("a", "kmeans", 0.90, 2000.0), row("b", "kmeans", 0.95, 3000.0), row("c", "kmeans", 0.95, 2500.0),
            row("a", "independent", 0.20, nan), row("b", "independent", 0.20, 4000.0),
            row("c", "independent", nan, nan)]
    picks = tune.pick(rows)
    assert picks["kmeans"]["trial"] == "c"  # ties on 0.95, fewer episodes
    assert picks["independent"]["trial"] == "b"  # reached 80 % beats never; no evaluation loses


def _write_summary(path, rows):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    cols = ["config", "decomposition", "k", "seeds", "eval_win_mode", "eval_win_sampled", "final_win_mean",
            "final_win_std", "seeds_reaching_80", "episodes_to_80_median", "train_wall_s"]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, cols)
        w.writeheader()
        w.writerows(rows)


def _grid(out: str) -> None:
    """Two finished trials of a 2 x 1 grid, hand-written, and the grid's report."""
    for lr, ent, wk, wi in ((3e-4, 0.001, 0.5, 0.1), (1e-3, 0.001, 0.9, 0.05)):
        _write_summary(os.path.join(out, tune.trial_name(lr, ent), "summary.csv"), [
            {"config": "kmeans_k4", "decomposition": "kmeans", "k": 4, "seeds": 2, "eval_win_mode": wk,
             "eval_win_sampled": wk, "final_win_mean": wk, "final_win_std": 0.1, "seeds_reaching_80": 1,
             "episodes_to_80_median": 1500, "train_wall_s": 100},
            {"config": "independent", "decomposition": "independent", "k": 45, "seeds": 2, "eval_win_mode": wi,
             "eval_win_sampled": wi, "final_win_mean": wi, "final_win_std": nan, "seeds_reaching_80": 0,
             "episodes_to_80_median": nan, "train_wall_s": 900},
        ])
    assert tune.main(["hill", "--out", out, "--lrs", "3e-4", "1e-3", "--ent-coefs", "0.001", "--report-only"]) == 0


def test_report_reads_the_trials_and_marks_the_picks(tmp_path, capsys):
    out = str(tmp_path / "grid")
    _grid(out)
    text = capsys.readouterr().out
    result = json.load(open(os.path.join(out, "tune.json")))
    assert result["picks"] == {"kmeans": {"lr": 1e-3, "ent_coef": 0.001},
                               "independent": {"lr": 3e-4, "ent_coef": 0.001}}
    assert result["trials_finished"] == 2 and result["trials_asked"] == 2
    assert text.count("**yes**") == 2 and "| independent (k = 45) | 0.0003 | 0.001 |" in text
    assert open(os.path.join(out, "tune.md")).read() == text.rstrip("\n") + "\n"


def test_results_md_takes_the_grid_and_a_comparison(tmp_path, capsys):
    """experiments.report --tune --compare: the grid's table with its picks and its command, the
    comparison under its map's heading; a directory inside OUT is linked in place, one outside is
    copied to OUT/results/."""
    from experiments import report

    docs = tmp_path / "docs"
    grid = str(tmp_path / "runs" / "tune_hill")  # outside OUT: copied
    _grid(grid)
    cmp_dir = docs / "results" / "i14" / "hill"  # inside OUT: linked where it is
    cmp_dir.mkdir(parents=True)
    (cmp_dir / "compare.md").write_text("# hill: episodes to an 80 % training win rate\n\n| a | b |\n|---|---|\n")
    (cmp_dir / "seeds.csv").write_text("run\n")
    outside = tmp_path / "runs" / "flat" / "compare"  # outside OUT: copied, named after its map's directory too
    outside.mkdir(parents=True)
    (outside / "compare.md").write_text("# flat: episodes to an 80 % training win rate\n")
    (outside / "seeds.csv").write_text("run\n")
    capsys.readouterr()
    assert report.main(["--tune", grid, "--compare", str(cmp_dir), "--compare", str(outside), "--out", str(docs),
                        "--claims", str(tmp_path / "none.md")]) == 0
    text = (docs / "results.md").read_text()
    assert "### Tuning on hill (tune_hill)" in text and "Trials finished: independent 2 of 2; kmeans 2 of 2;" in text
    assert "Picks: kmeans: lr 0.001, entropy coefficient 0.001; independent: lr 0.0003" in text
    assert "python -m experiments.tune hill --lrs 0.0003 0.001 --ent-coefs 0.001 --k 4 --seeds 2" in text
    assert text.count("**yes**") == 2 and "[`tune_hill_tune.json`](results/tune_hill_tune.json)" in text
    assert (docs / "results" / "tune_hill_tune.json").exists()
    assert "### hill: episodes to an 80 % training win rate (`results/i14/hill`)\n\n| a | b |" in text
    assert f"### flat: episodes to an 80 % training win rate (`{outside}`)" in text
    assert "[`flat_compare_seeds.csv`](results/flat_compare_seeds.csv)" in text
    assert "Machine:" not in text and "In the sweep tables" not in text  # (no sweep: no sweep columns)
    assert "[`seeds.csv`](results/i14/hill/seeds.csv)" in text and not (docs / "results" / "hill_seeds.csv").exists()
    assert text.index("Tuning on hill") < text.index("### hill: episodes")
    for argv, message in ((["--out", str(docs)], "nothing to report"),
                          (["--compare", str(tmp_path), "--out", str(docs)], "no compare.md")):
        with pytest.raises(SystemExit) as e:
            report.main(argv)
        assert e.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.parametrize("args, message", [
    (["nowhere"], "unknown"),
    (["hill", "--lrs", "0"], "positive"),
    (["hill", "--ent-coefs", "-0.1"], ">= 0"),
    (["hill", "--lrs", "1e-3", "1e-3"], "twice"),
    (["hill", "--seeds", "0"], "--seeds"),
    (["hill", "--set", "lr=1e-2"], "sets lr and ent_coef itself"),
])
def test_bad_input_is_refused_before_anything_runs(tmp_path, capsys, args, message):
    out = str(tmp_path / "grid")
    assert tune.main([*args, "--out", out]) == 2
    assert message in capsys.readouterr().err
    assert not os.path.exists(out)


@pytest.mark.slow  # one tiny trial: a sweep of K-means and independent in subprocesses (about 80 s)
def test_one_tiny_trial_end_to_end(tmp_path):
    out = str(tmp_path / "grid")
    cmd = [sys.executable, "-m", "experiments.tune", "skirmish", "--k", "2", "--seeds", "1", "--lrs", "1e-3",
           "--ent-coefs", "0.001", "--total-steps", "64", "--battles", "8", "--preset", "smoke",
           "--updates-per-chunk", "1", "--set", "n_steps=4", "--set", "n_minibatches=2", "--eval-episodes", "4",
           "--out", out]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    result = json.load(open(os.path.join(out, "tune.json")))
    assert {r["decomposition"] for r in result["rows"]} == {"kmeans", "independent"}
    assert set(result["picks"]) == {"kmeans", "independent"}
    cfg = json.load(open(os.path.join(out, "lr0.001_ent0.001", "kmeans_k2", "config.json")))
    assert cfg["lr"] == 1e-3 and cfg["ent_coef"] == 0.001
    # the same command again finds the trial finished and only rewrites the table
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0 and "finished earlier, skipped" in p.stderr


def test_a_trial_with_only_kmeans_half_leaves_the_independent_pick_open(tmp_path, capsys):
    """A trial's sweep trains K-means first, so its summary can hold K-means' row alone: the report
    counts the trials per decomposition and says which pick is not final."""
    out = str(tmp_path / "grid")
    _grid(out)
    path = os.path.join(out, tune.trial_name(1e-3, 0.001), "summary.csv")
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["decomposition"] == "kmeans"]
    _write_summary(path, rows)
    capsys.readouterr()
    assert tune.main(["hill", "--out", out, "--lrs", "3e-4", "1e-3", "--ent-coefs", "0.001", "--report-only"]) == 0
    text = capsys.readouterr().out
    result = json.load(open(os.path.join(out, "tune.json")))
    assert result["trials_finished_by_decomposition"] == {"independent": 1, "kmeans": 2}
    assert "Trials finished: independent 1 of 2 (its pick is not final); kmeans 2 of 2." in text
