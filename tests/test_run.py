"""The training CLI end to end on a tiny budget: artefacts, resume equality, bad input."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

from experiments import run

TINY = ["hill", "--preset", "smoke", "--battles", "8", "--total-steps", "128", "--updates-per-chunk", "2",
        "--set", "n_steps=4", "--set", "n_minibatches=2", "--eval-episodes", "6", "--target-win-rate", "2"]


def rows_of(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in ("wall_s", "steps_per_s")} for r in csv.DictReader(f)]


def latest_params(run_dir):
    import jax

    from marl_cluster.agents.train import make_train
    from marl_cluster.checkpoint import RunCheckpoints
    from marl_cluster.config import train_config_from_dict

    with open(os.path.join(run_dir, "config.json")) as f:
        cfg = train_config_from_dict(json.load(f))
    tr = make_train(cfg)
    like = jax.eval_shape(jax.vmap(tr.init), jax.random.split(jax.random.PRNGKey(0), cfg.n_seeds))
    ck = RunCheckpoints(run_dir)
    step, state = ck.restore_latest(like)
    ck.close()
    return step, state


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("runs") / "full")
    assert run.main(TINY + ["--out", out]) == 0
    return out


def test_cli_writes_every_artefact(full_run):
    for name in ("config.json", "metrics.csv", "curves.png", "eval.json", "eval.gif"):
        assert os.path.exists(os.path.join(full_run, name)), name
    assert any(f.startswith("events") for f in os.listdir(os.path.join(full_run, "tb")))
    assert os.listdir(os.path.join(full_run, "checkpoints", "latest"))
    rows = rows_of(os.path.join(full_run, "metrics.csv"))
    assert [int(r["update"]) for r in rows] == [2, 4]
    ev = json.load(open(os.path.join(full_run, "eval.json")))
    assert ev["episodes"] == 6 and 0.0 <= ev["win_rate"] <= 1.0 and len(ev["win_rate_ci95"]) == 2
    assert ev["actions"] == "mode" and ev["update"] == 4 and 0.0 <= ev["sampled"]["win_rate"] <= 1.0
    if "best" in ev:  # only when the best chunk was not the last
        assert ev["best"]["update"] == 2 and set(ev["best"]) == {"update", "mode", "sampled"}


def test_resume_reaches_the_same_parameters(full_run, tmp_path):
    import jax

    out = str(tmp_path / "split")
    assert run.main(TINY + ["--out", out, "--max-chunks", "1", "--no-gif"]) == 0
    assert [int(r["update"]) for r in rows_of(os.path.join(out, "metrics.csv"))] == [2]
    assert run.main(TINY + ["--out", out, "--resume", "--no-gif"]) == 0
    assert rows_of(os.path.join(out, "metrics.csv")) == rows_of(os.path.join(full_run, "metrics.csv"))
    from marl_cluster.checkpoint import RunCheckpoints

    # the best checkpoint too: a resumed run replays its metrics instead of forgetting the best so far
    bests = []
    for d in (full_run, out):
        ck = RunCheckpoints(d)
        bests.append(ck.best.latest_step())
        ck.close()
    assert bests[0] == bests[1]
    s1, a = latest_params(full_run)
    s2, b = latest_params(out)
    assert s1 == s2 == 4
    for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_refuses_to_mix_runs_and_bad_input(full_run, tmp_path, capsys):
    with pytest.raises(SystemExit):
        run.main(TINY + ["--out", full_run])  # same run without --resume
    assert "--resume" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run.main(TINY + ["--out", full_run, "--k", "3"])  # a different run
    err = capsys.readouterr().err
    assert "different run" in err and "env.k: 4 -> 3" in err
    with pytest.raises(SystemExit):
        run.main(TINY + ["--out", str(tmp_path / "none"), "--resume"])
    for bad, field in ((["--k", "99"], "k"), (["--preset", "huge"], "preset"), (["--set", "lr=-1"], "lr"),
                       (["--set", "n_minibatches=7"], "n_minibatches"), (["--set", "nope=1"], "nope")):
        with pytest.raises(SystemExit):
            run.main(TINY + ["--out", str(tmp_path / "bad")] + bad)
        assert field in capsys.readouterr().err


def test_resume_with_a_corrupt_checkpoint_is_an_error(tmp_path):
    out = str(tmp_path / "c")
    assert run.main(TINY + ["--out", out, "--max-chunks", "1", "--no-gif", "--eval-episodes", "2"]) == 0
    latest = os.path.join(out, "checkpoints", "latest")
    for root, _, files in os.walk(latest):
        for f in files:
            with open(os.path.join(root, f), "wb") as fh:
                fh.write(b"garbage")
    assert run.main(TINY + ["--out", out, "--resume", "--no-gif"]) == 2


def test_evaluate_a_saved_run(full_run, capsys):
    from experiments import evaluate

    assert evaluate.main([full_run, "--episodes", "4"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["policy"] == "trained" and out["episodes"] == 4 and out["update"] == 4
    assert evaluate.main([full_run, "--episodes", "4", "--checkpoint", "best"]) == 0


def test_every_seed_is_evaluated(tmp_path, capsys):
    """A multi-seed run evaluates every seed; `experiments.evaluate --all-seeds` and `--run-seed`
    reproduce those figures from the checkpoint (same battles, same policy)."""
    from experiments import evaluate

    out = str(tmp_path / "two")
    assert run.main(TINY + ["--out", out, "--seeds", "2", "--no-gif", "--eval-episodes", "4"]) == 0
    ev = json.load(open(os.path.join(out, "eval.json")))
    assert [s["seed_index"] for s in ev["seeds"]] == [0, 1]
    assert ev["seeds"][0]["mode"]["win_rate"] == ev["win_rate"]
    assert ev["seeds"][0]["sampled"] == ev["sampled"]
    capsys.readouterr()
    assert evaluate.main([out, "--episodes", "4", "--run-seed", "1"]) == 0
    one = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert one["seed_index"] == 1 and one["mean_return"] == ev["seeds"][1]["mode"]["mean_return"]
    before = ev["seeds"]
    assert evaluate.main([out, "--episodes", "4", "--all-seeds"]) == 0
    assert json.load(open(os.path.join(out, "eval.json")))["seeds"] == before
    with pytest.raises(SystemExit):
        evaluate.main([out, "--run-seed", "2"])
    assert "--run-seed 2 is out of range: the run has 2 seed(s)" in capsys.readouterr().err
