"""The training CLI end to end on a tiny budget: artefacts, eval.json, resume equality, bad input."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import shutil

import numpy as np
import pytest

from experiments import evaluate, replay, run
from marl_cluster import evaluation
from tests.kill_worker import PHASES

# 8 battles x 2 updates of 4 decisions per chunk, 2 chunks. 8 battles cannot finish the 100
# episodes a seed needs before its win rate may judge a checkpoint (metrics.WinWindow) in 16
# decisions, so the best checkpoint is always the first one (update 2) and differs from the last (4).
TINY = ["hill", "--preset", "smoke", "--battles", "8", "--total-steps", "128", "--updates-per-chunk", "2",
        "--set", "n_steps=4", "--set", "n_minibatches=2", "--eval-episodes", "6", "--target-win-rate", "2"]


def rows_of(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in ("wall_s", "steps_per_s")} for r in csv.DictReader(f)]


def read_eval(run_dir):
    with open(os.path.join(run_dir, "eval.json")) as f:
        return json.load(f)


def corrupt(directory):
    for root, _, files in os.walk(directory):
        for f in files:
            with open(os.path.join(root, f), "wb") as fh:
                fh.write(b"garbage")


def last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("runs") / "full")
    assert run.main(TINY + ["--out", out, "--profile-chunk", "2"]) == 0
    return out


@pytest.fixture(scope="module")
def split_run(tmp_path_factory):
    """The same run in two invocations (--max-chunks 1, then --resume), its best checkpoint
    (update 2) made unreadable in between: (run directory, the second invocation's stderr)."""
    out = str(tmp_path_factory.mktemp("runs") / "split")
    assert run.main(TINY + ["--out", out, "--max-chunks", "1", "--no-gif"]) == 0
    assert [int(r["update"]) for r in rows_of(os.path.join(out, "metrics.csv"))] == [2]
    corrupt(os.path.join(out, "checkpoints", "best"))
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert run.main(TINY + ["--out", out, "--resume", "--no-gif"]) == 0
    return out, err.getvalue()


def test_cli_writes_every_artefact(full_run):
    for name in ("config.json", "metrics.csv", "curves.png", "eval.json", "eval.gif", "launch.json"):
        assert os.path.getsize(os.path.join(full_run, name)) > 0, name
    assert any(f.startswith("events") for f in os.listdir(os.path.join(full_run, "tb")))
    assert os.listdir(os.path.join(full_run, "checkpoints", "latest"))
    rows = rows_of(os.path.join(full_run, "metrics.csv"))
    assert [int(r["update"]) for r in rows] == [2, 4]
    assert [int(r["env_steps"]) for r in rows] == [64, 128]
    # launch to the end of training: the compiles and both chunks, so more than the chunks' own time
    ev = read_eval(full_run)
    with open(os.path.join(full_run, "metrics.csv"), newline="") as f:
        chunks_s = float(list(csv.DictReader(f))[-1]["wall_s"])
    assert chunks_s < ev["launch_to_train_end_s"] < 600
    assert 100 < ev["peak_rss_mib_train"] < 24 * 1024  # JAX alone holds more than 100 MiB
    # the machine it ran on, so that wall-clocks from two machines are never compared
    from marl_cluster import runs

    with open(os.path.join(full_run, "launch.json")) as f:
        launch = json.load(f)
    assert launch["processes"] == 1 and launch["machine"] == runs.machine() and launch["machine"].endswith(" CPUs)")
    (only,) = launch["launches"]  # launched once, from update 0, its chunks' clock started after the launch
    assert only["from_update"] == 0 and only["machine"] == runs.machine()
    assert 0 < only["chunks_start"] - only["launched_at"] < ev["launch_to_train_end_s"]
    assert runs.run_machine(full_run) == runs.machine()


def test_eval_json_counts_agree_with_its_episodes(full_run):
    """Every evaluated battle ends (the evaluation plays to the time limit), each rate is a count
    out of the 6 episodes, and the interval is the Wilson interval of the wins."""
    ev = read_eval(full_run)
    assert ev["episodes"] == 6 and ev["actions"] == "mode" and ev["update"] == 4 and ev["stopped"] == "budget spent"
    for e in (ev, ev["sampled"], ev["best"]["mode"], ev["best"]["sampled"]):
        assert set(evaluation.EVAL_KEYS) <= set(e)
        counts = [e[k] * 6 for k in ("win_rate", "loss_rate", "timeout_rate")]
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
        assert sum(round(c) for c in counts) == 6
        assert e["win_rate_ci95"] == pytest.approx(list(evaluation.wilson_interval(round(counts[0]), 6)))


def test_the_best_checkpoint_is_evaluated_when_it_is_not_the_last(full_run, capsys):
    """eval.json's "best" is update 2's checkpoint: `experiments.evaluate --checkpoint best` plays
    the same battles with it and gets the same figures, and the latest checkpoint is a different
    policy from it (otherwise "best" would say nothing about update 2)."""
    ev = read_eval(full_run)
    assert ev["best"]["update"] == 2 and set(ev["best"]) == {"update", "mode", "sampled"}
    assert evaluate.main([full_run, "--episodes", "6", "--checkpoint", "best"]) == 0
    best = last_json(capsys)
    assert best["update"] == 2 and best["checkpoint"] == "best"
    assert {k: best[k] for k in evaluation.EVAL_KEYS} == ev["best"]["mode"]
    from marl_cluster import runs

    _, _, latest, s4 = runs.load_run(full_run, "latest")
    _, _, first, s2 = runs.load_run(full_run, "best")
    import jax

    assert (s4, s2) == (4, 2)
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(latest.params),
                                                        jax.tree_util.tree_leaves(first.params)))


def test_wilson_interval_by_hand():
    """p = 0: the upper end is z^2 / (n + z^2); 5 of 10: 0.5 -+ z sqrt(0.025 + z^2/400) / (1 + z^2/10)."""
    z2 = 1.96**2
    assert evaluation.wilson_interval(0, 10) == pytest.approx((0.0, z2 / (10 + z2)))
    assert evaluation.wilson_interval(0, 10)[1] == pytest.approx(0.27754, abs=1e-5)
    assert evaluation.wilson_interval(5, 10) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert evaluation.wilson_interval(10, 10) == pytest.approx((10 / (10 + z2), 1.0))
    assert evaluation.wilson_interval(0, 0) == (0.0, 1.0)


def test_resume_reaches_the_same_run_despite_an_unreadable_best(full_run, split_run):
    """Stopped after one chunk and resumed, a run writes the same metrics and reaches the same
    parameters and best step; its best checkpoint, made unreadable meanwhile, costs one warning
    line and eval.json's "best", not the evaluation."""
    import jax

    from marl_cluster import runs
    from marl_cluster.checkpoint import RunCheckpoints

    out, stderr = split_run
    assert rows_of(os.path.join(out, "metrics.csv")) == rows_of(os.path.join(full_run, "metrics.csv"))
    bests = []
    for d in (full_run, out):
        ck = RunCheckpoints(d)
        bests.append(ck.best.latest_step())
        ck.close()
    assert bests == [2, 2]  # a resumed run replays its metrics instead of forgetting the best so far
    _, _, a, s1 = runs.load_run(full_run)
    _, _, b, s2 = runs.load_run(out)
    assert s1 == s2 == 4
    for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    warnings = [line for line in stderr.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "checkpoints/best/2 is unreadable" in warnings[0], stderr[-2000:]
    assert "Traceback" not in stderr
    ev, full = read_eval(out), read_eval(full_run)
    assert "best" not in ev and ev["update"] == 4
    assert {k: ev[k] for k in evaluation.EVAL_KEYS} == {k: full[k] for k in evaluation.EVAL_KEYS}


def test_resume_with_a_corrupt_latest_checkpoint_is_an_error(split_run, tmp_path, capsys):
    out = str(tmp_path / "c")
    shutil.copytree(split_run[0], out)
    corrupt(os.path.join(out, "checkpoints", "latest"))
    assert run.main(TINY + ["--out", out, "--resume", "--no-gif"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "is unreadable" in err[-1] and err[-1].startswith("error: ")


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
    assert "holds no run" in capsys.readouterr().err
    for bad, field in ((["--k", "99"], "k"), (["--preset", "huge"], "preset"), (["--set", "lr=-1"], "lr"),
                       (["--set", "n_minibatches=7"], "n_minibatches"), (["--set", "nope=1"], "nope"),
                       (["--total-steps", "lots"], "--total-steps"), (["--eval-episodes", "0"], "--eval-episodes")):
        with pytest.raises(SystemExit):
            run.main(TINY + ["--out", str(tmp_path / "bad")] + bad)
        err = capsys.readouterr().err
        assert field in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("name, text, message", [
    ("config.json", "{not json", "config.json is not valid JSON"),
    ("metrics.csv", "seed,update\n0,two\n", "metrics.csv is not a metrics file"),
    ("metrics.csv", "seed,update,env_steps,episodes,win_rate\n0,2,64,1,abc\n", "line 2: win_rate is 'abc'"),
    ("launch.json", "[1, 2]", "launch.json must hold a JSON object"),
])
def test_resume_over_a_garbled_run_file_is_one_line(full_run, tmp_path, capsys, name, text, message):
    """--resume stops on a garbled file of the run directory, naming it, before anything compiles
    (the directory holds a complete checkpoint: without one the run would start fresh)."""
    out = tmp_path / "g"
    shutil.copytree(full_run, out)
    (out / name).write_text(text)
    with pytest.raises(SystemExit) as e:
        run.main(TINY + ["--out", str(out), "--resume"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err


def test_a_run_killed_before_its_first_checkpoint_starts_fresh(full_run, tmp_path, capsys):
    """A directory holding this run's config.json, a metrics row and a checkpoint orbax never
    finished (as a run killed during its first compile or first save leaves it): `--resume`
    starts the run fresh, saying so in one line, and ends where an uninterrupted run does."""
    out = tmp_path / "killed"
    out.mkdir()
    shutil.copy(os.path.join(full_run, "config.json"), out / "config.json")
    with open(os.path.join(full_run, "metrics.csv")) as f:
        (out / "metrics.csv").write_text("".join(f.readlines()[:2]))
    (out / "checkpoints" / "latest" / "2.orbax-checkpoint-tmp-1").mkdir(parents=True)
    assert run.main(TINY + ["--out", str(out), "--resume", "--no-gif"]) == 0
    err = capsys.readouterr().err
    assert "no complete checkpoint" in err and "starting it fresh" in err and "Traceback" not in err
    assert rows_of(out / "metrics.csv") == rows_of(os.path.join(full_run, "metrics.csv"))
    assert sorted(os.listdir(out / "checkpoints" / "latest")) == ["2", "4"]


def test_a_full_disk_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path, capsys, monkeypatch):
    """Fault injection that works as root: the second checkpoint's write raises ENOSPC. The run
    stops with one line naming the update and the reason, exits 2 without evaluating, and the
    first checkpoint (update 2) is the complete one left."""
    import errno

    from marl_cluster.checkpoint import RunCheckpoints

    real = RunCheckpoints.save

    def save(self, step, state, best=False):
        if step > 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, step, state, best)

    monkeypatch.setattr(RunCheckpoints, "save", save)
    out = tmp_path / "full_disk"
    assert run.main(TINY + ["--out", str(out), "--no-gif"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: could not write the run's files at update 4")
    assert "No space left on device" in err[-1] and "last good checkpoint is kept (update 2)" in err[-1]
    assert sorted(os.listdir(out / "checkpoints" / "latest")) == ["2"]
    assert not (out / "eval.json").exists()


@pytest.mark.parametrize("code", ["EACCES", "ENOSPC", "EROFS"])
def test_an_unwritable_run_directory_is_refused_before_anything_compiles(tmp_path, capsys, monkeypatch, code):
    """The probe write of `runs.check_writable` fails (patched, so it works as root): one line
    naming the directory and the reason, exit 2, and nothing of the run is written."""
    import builtins
    import errno

    real_open = builtins.open
    out = tmp_path / "ro"

    def refusing_open(path, *a, **k):
        if str(path).startswith(str(out)):
            raise OSError(getattr(errno, code), os.strerror(getattr(errno, code)))
        return real_open(path, *a, **k)

    monkeypatch.setattr(builtins, "open", refusing_open)
    with pytest.raises(SystemExit) as e:
        run.main(TINY + ["--out", str(out)])
    monkeypatch.undo()
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert f"cannot write the run directory {out}" in err[-1] and os.strerror(getattr(errno, code)) in err[-1]
    assert not (out / "config.json").exists()


def test_prepare_run_dir_restarts_only_a_run_without_a_checkpoint(tmp_path, capsys):
    """`runs.prepare_run_dir`: with no complete checkpoint the same run is claimed again with or
    without resume (False: start fresh) and what it wrote is cleared; with one, a launch without
    resume is refused and resume returns True; a different run is refused either way."""
    from marl_cluster import runs
    from marl_cluster.config import TrainConfig, config_to_dict

    out = str(tmp_path / "r")
    cfg = config_to_dict(TrainConfig())
    assert runs.prepare_run_dir(out, cfg, resume=False) is False
    with open(os.path.join(out, "metrics.csv"), "w") as f:
        f.write("seed,update\n")
    os.makedirs(os.path.join(out, "tb"))
    for resume in (False, True):
        assert runs.prepare_run_dir(out, cfg, resume=resume) is False
        assert "starting it fresh" in capsys.readouterr().err
        assert sorted(os.listdir(out)) == ["config.json"]
    os.makedirs(os.path.join(out, "checkpoints", "latest", "6"))
    assert runs.has_checkpoint(out)
    with pytest.raises(ValueError, match="already holds this run"):
        runs.prepare_run_dir(out, cfg, resume=False)
    assert runs.prepare_run_dir(out, cfg, resume=True) is True
    assert os.path.isdir(os.path.join(out, "checkpoints", "latest", "6"))
    for resume in (False, True):
        with pytest.raises(ValueError, match="holds a different run"):
            runs.prepare_run_dir(out, config_to_dict(TrainConfig(lr=0.1)), resume=resume)


def test_evaluate_a_saved_run_reproduces_eval_json(full_run, capsys):
    assert evaluate.main([full_run, "--episodes", "6"]) == 0
    out = last_json(capsys)
    assert out["policy"] == "trained" and out["episodes"] == 6 and out["update"] == 4 and out["checkpoint"] == "latest"
    ev = read_eval(full_run)
    assert {k: out[k] for k in evaluation.EVAL_KEYS} == {k: ev[k] for k in evaluation.EVAL_KEYS}


def test_a_saved_run_plays_smaller_armies(full_run, capsys):
    """experiments.evaluate RUN --set env.sim.live_enemies=40: the policy trained against hill's
    48 enemies plays 40 (and 40 allies), the arrays and so the network unchanged; a size over the
    arrays, a --set outside the battle's fields for a map name and --all-seeds with --set are
    refused in one line first."""
    assert evaluate.main([full_run, "--episodes", "6", "--set", "env.sim.live_enemies=40",
                          "--set", "env.sim.live_allies=40"]) == 0
    out = last_json(capsys)
    assert out["overrides"] == ["env.sim.live_enemies=40", "env.sim.live_allies=40"] and out["episodes"] == 6
    assert out["mean_allies_alive"] <= 40
    for argv, message in (([full_run, "--set", "env.sim.live_enemies=49"], "<= 48, got '49'"),
                          (["hill", "--set", "lr=0.1"], "for a map, --set takes a battle field"),
                          ([full_run, "--all-seeds", "--set", "env.sim.live_enemies=40"], "takes no --set")):
        with pytest.raises(SystemExit):
            evaluate.main(argv)
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err


def test_a_saved_run_is_replayed_with_its_groups(full_run, tmp_path, capsys, monkeypatch):
    """experiments.replay RUN: one battle of the trained policy through the env, drawn with its
    groups; in the recording every living ally's order is its group's target in the plan, and the
    run-only options are refused for a map (and a bad --run-seed for a run) in one line."""
    from PIL import Image

    from marl_cluster import runs
    from marl_cluster.sim import render

    seen = {}
    real = render.save_gif

    def spy(path, scenario, states, infos, **kw):  # what the CLI hands the renderer
        seen.update(states=states, plan=kw["plan"])
        return real(path, scenario, states, infos, **kw)

    monkeypatch.setattr(render, "save_gif", spy)
    out = tmp_path / "r.gif"
    assert replay.main([full_run, "--out", str(out), "--every", "96"]) == 0
    assert f"wrote {out}:" in capsys.readouterr().out and out.stat().st_size > 0
    with Image.open(out) as gif:
        rgb = np.asarray(gif.convert("RGB")).reshape(-1, 3).astype(int)
    orange = np.array([int(render.GROUP_COLORS[1][i:i + 2], 16) for i in (1, 3, 5)])
    assert (np.abs(rgb - orange).sum(1) < 40).any()  # group 1's allies are drawn in its colour

    cfg = runs.load_config(full_run)
    states, plan = seen["states"], seen["plan"]
    na, fs = len(np.asarray(plan.labels)[0]), cfg.env.sim.frame_skip
    lab = np.asarray(plan.labels)
    assert lab.shape == (len(states.tick) - 1, na) and (lab[::fs] == lab[fs - 1::fs]).all()
    t, a = np.nonzero(lab >= 0)
    ordered = np.asarray(states.orders.target)[t + 1, a]  # the order held during tick t
    np.testing.assert_allclose(ordered, np.asarray(plan.targets)[t, lab[t, a]], atol=1e-5)
    for argv, message in ((["hill", "--sample"], "for a run directory"),
                          ([full_run, "--run-seed", "3"], "out of range"),
                          ([full_run, "--policy", "reference"], "played by its own policy")):
        with pytest.raises(SystemExit):
            replay.main(argv + ["--out", str(tmp_path / "x.gif")])
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err


def test_a_pooled_critic_plays_other_army_sizes(full_run, tmp_path, capsys):
    """critic_units=pooled (issue 18): no parameter depends on the army's size, so a run trained
    against hill's 45 v 48 plays 40 v 44 in arrays of that size; the flat critic's run refuses the
    same change in one line, naming the array and the option."""
    out = str(tmp_path / "pooled")
    assert run.main(TINY + ["--out", out, "--no-gif", "--set", "critic_units=pooled"]) == 0
    assert evaluate.main([out, "--episodes", "6", "--set", "env.sim.n_enemies=44",
                          "--set", "env.sim.n_allies=40"]) == 0
    res = last_json(capsys)
    assert res["episodes"] == 6 and res["mean_allies_alive"] <= 40
    assert res["overrides"] == ["env.sim.n_enemies=44", "env.sim.n_allies=40"]
    assert evaluate.main([full_run, "--episodes", "6", "--set", "env.sim.n_enemies=44"]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "changes the network" in err and "critic_units=pooled" in err, err


def test_every_seed_is_evaluated(tmp_path, capsys):
    """A multi-seed run evaluates every seed; `experiments.evaluate --all-seeds` and `--run-seed`
    reproduce those figures from the checkpoint (same battles, same policy)."""
    out = str(tmp_path / "two")
    assert run.main(TINY + ["--out", out, "--seeds", "2", "--no-gif", "--eval-episodes", "4"]) == 0
    ev = read_eval(out)
    assert [s["seed_index"] for s in ev["seeds"]] == [0, 1]
    assert ev["seeds"][0]["mode"] == {k: ev[k] for k in evaluation.EVAL_KEYS}
    assert ev["seeds"][0]["sampled"] == ev["sampled"]
    capsys.readouterr()
    assert evaluate.main([out, "--episodes", "4", "--run-seed", "1"]) == 0
    one = last_json(capsys)
    assert one["seed_index"] == 1 and {k: one[k] for k in evaluation.EVAL_KEYS} == ev["seeds"][1]["mode"]
    before = ev["seeds"]
    assert evaluate.main([out, "--episodes", "4", "--all-seeds"]) == 0
    assert read_eval(out)["seeds"] == before
    with pytest.raises(SystemExit):
        evaluate.main([out, "--run-seed", "2"])
    assert "--run-seed 2 is out of range: the run has 2 seed(s)" in capsys.readouterr().err


@pytest.mark.slow
def test_a_run_stops_as_solved_only_once_the_mode_wins_too(tmp_path, monkeypatch):
    """--stop-check-episodes: a chunk whose training win rate passes the target triggers a mode
    evaluation, and the run goes on while the mode falls short. On skirmish an untrained policy
    already wins most training episodes (attack_move), so the window passes as soon as it is full;
    the mode's checks are patched (0.0 of 4 battles, then 1.0 of 8) to drive the rule: the first check trains on,
    the second stops, and eval.json records both."""
    from marl_cluster import metrics, run_loop

    calls = []

    def mode_check(trainer, state, cfg, episodes, update, target):
        assert update == int(state.update[0]) and target == 0.5
        calls.append(update)
        return [{"win_rate": 0.0, "episodes": 4, "reached": False} if len(calls) == 1 else
                {"win_rate": 1.0, "episodes": 8, "reached": True}]

    monkeypatch.setattr(run_loop, "_mode_check", mode_check)
    out = tmp_path / "checked"
    argv = ["skirmish", "--preset", "smoke", "--battles", "64", "--total-steps", str(64 * 16 * 6),
            "--updates-per-chunk", "2", "--set", "n_steps=8", "--set", "n_minibatches=2", "--eval-episodes", "8",
            "--target-win-rate", "0.5", "--stop-check-episodes", "8", "--no-gif", "--out", str(out),
            "--mode-check-every", "100"]  # no periodic check in this run: mode_checks.csv gets the stop rule's
    assert run.main(argv) == 0
    ev = read_eval(out)
    assert ev["stopped"] == "solved" and len(calls) == 2 and calls[1] == calls[0] + 2
    assert ev["stop_checks"] == [{"update": calls[0], "mode_win_rates": [0.0], "episodes": [4]},
                                 {"update": calls[1], "mode_win_rates": [1.0], "episodes": [8]}]
    assert ev["update"] == calls[1]
    checks = metrics.read_csv(str(out / "mode_checks.csv"), metrics.MODE_CHECK_COLUMNS)
    train = rows_of(out / "metrics.csv")
    so_far = dict(zip([int(r["update"]) for r in train], np.cumsum([float(r["episodes"]) for r in train])))
    assert [(int(r["update"]), r["battles"], r["win_rate"]) for r in checks] == [(calls[0], 4, 0.0), (calls[1], 8, 1.0)]
    assert [r["train_episodes"] for r in checks] == [so_far[calls[0]], so_far[calls[1]]]


def test_the_acceptance_table_reads_a_finished_run(full_run, tmp_path, capsys):
    """experiments.acceptance: one row per run from its config, metrics and eval.json (this tiny
    run never reaches 80 %, so its to-80 % columns are empty), and a directory that holds no run
    is refused in one line."""
    from experiments import acceptance
    from marl_cluster import summaries

    row = summaries.run_row(full_run)
    ev = read_eval(full_run)
    assert (row["map"], row["seed"], row["decisions"], row["stopped"]) == ("hill", 0, 128, ev["stopped"])
    assert row["mode"] == ev["win_rate"] and row["sampled"] == ev["sampled"]["win_rate"]
    assert row["launch_to_train_end_s"] == ev["launch_to_train_end_s"]
    assert np.isnan(row["decisions_to_80"]) and np.isnan(row["wall_to_80_s"])
    with open(os.path.join(full_run, "metrics.csv"), newline="") as f:
        speeds = [float(r["steps_per_s"]) for r in csv.DictReader(f)]
    assert row["median_steps_per_s"] == pytest.approx(float(np.median(speeds)))
    out = tmp_path / "table.md"
    assert acceptance.main([full_run, "--out", str(out)]) == 0
    text = out.read_text()
    assert text == capsys.readouterr().out and "| full | hill | 0 | 128 |" in text
    assert text.splitlines()[0].endswith("| chunks' median decisions/s |")
    assert text.splitlines()[2].endswith(f"| {row['median_steps_per_s']:,.0f} |")
    assert "hill: 0 of 1 seeds win >= 90 % by the mode" in text
    assert acceptance.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds no run" in err[0]


def test_a_resumed_run_keeps_its_clock_where_its_launches_were_recorded(split_run, full_run):
    """launch.json records each launch (when it started, when its chunks' clock started, the update
    it resumed from, the machine), so the split run's clock is its first launch's time before its
    chunks, then each launch's chunks in turn: the second launch's compile is the interruption's
    cost and is not counted."""
    from marl_cluster import runs, summaries

    out, _ = split_run
    with open(os.path.join(out, "launch.json")) as f:
        first, second = json.load(f)["launches"]
    assert (first["from_update"], second["from_update"]) == (0, 2)
    assert first["machine"] == second["machine"] == runs.machine()
    assert first["launched_at"] < first["chunks_start"] < second["launched_at"] < second["chunks_start"]
    with open(os.path.join(out, "metrics.csv"), newline="") as f:  # update 2: first launch, 4: second
        walls = [float(r["wall_s"]) for r in csv.DictReader(f)]
    before = first["chunks_start"] - first["launched_at"]
    row = summaries.run_row(out)
    assert row["resumed"] and row["launches"] == 2 and row["machines"] == [runs.machine()]
    clock = summaries.run_clock(out, runs.read_metrics(out), read_eval(out)["launch_to_train_end_s"])
    got = [clock["at"](r) for r in sorted(runs.read_metrics(out), key=lambda r: r["update"])]
    assert got == pytest.approx([before + walls[0], before + walls[0] + walls[1]], abs=1e-3)
    # to the end of training: the second launch's own launch-to-end, less its time before its chunks
    tail = read_eval(out)["launch_to_train_end_s"] - (second["chunks_start"] - second["launched_at"])
    assert row["launch_to_train_end_s"] == pytest.approx(before + walls[0] + tail, abs=1e-3)
    # one launch: the clock is the launch's own, as before the records
    one = summaries.run_row(full_run)
    assert one["launches"] == 1 and not one["resumed"]
    assert one["launch_to_train_end_s"] == pytest.approx(read_eval(full_run)["launch_to_train_end_s"], abs=1e-3)


def test_the_acceptance_table_gives_a_resumed_run_no_wall_clock(full_run, tmp_path, capsys):
    """A resumed run's chunk clock restarts (wall_s falls back in metrics.csv) and eval.json's
    launch time is the last launch's, so for a run whose launches were not recorded its wall-clock
    cells say so and the map's median leaves it out; its decisions and evaluation still count."""
    from experiments import acceptance
    from marl_cluster import summaries

    run_dir = tmp_path / "resumed"
    shutil.copytree(full_run, run_dir)
    (run_dir / "launch.json").write_text('{"processes": 1}')  # a run from before the launches were recorded
    path = run_dir / "metrics.csv"
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    later = dict(rows[-1], update=str(int(rows[-1]["update"]) + 1),
                 env_steps=str(int(rows[-1]["env_steps"]) + 64), wall_s="0.5")  # the relaunch's clock
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows + [later])
    row = summaries.run_row(str(run_dir))
    assert row["resumed"] and np.isnan(row["launch_to_train_end_s"]) and row["decisions"] == 192
    assert not summaries.run_row(full_run)["resumed"]
    assert acceptance.main([full_run, str(run_dir)]) == 0
    text = capsys.readouterr().out
    assert "| resumed | hill | 0 | 192 |" in text and "– (resumed) | – (resumed)" in text
    assert "(over the 1 runs with a clock: the others resumed unrecorded)" in text


def _as_seed(full_run, run_dir, seed, chunks):
    """A copy of the finished tiny run as seed `seed` whose metrics.csv has one row per chunk
    (episodes, win rate) given by hand."""
    shutil.copytree(full_run, run_dir)
    with open(run_dir / "config.json") as f:
        cfg = json.load(f)
    cfg["seed"] = seed
    with open(run_dir / "config.json", "w") as f:
        json.dump(cfg, f)
    with open(run_dir / "metrics.csv", newline="") as f:
        template = list(csv.DictReader(f))[0]
    with open(run_dir / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(template))
        w.writeheader()
        for i, (episodes, win) in enumerate(chunks):
            w.writerow(dict(template, update=str(i + 1), env_steps=str(64 * (i + 1)), wall_s=str(i + 1.0),
                            episodes=str(episodes), win_rate=str(win)))
    # launched once, its launch not recorded (as before launch.json's `launches`): its clock comes
    # from eval.json's launch_to_train_end_s, which the tests set by hand
    with open(run_dir / "launch.json") as f:
        launch = json.load(f)
    with open(run_dir / "launch.json", "w") as f:
        json.dump({k: v for k, v in launch.items() if k != "launches"}, f)


def test_the_comparison_of_single_seed_runs_by_hand(full_run, tmp_path, capsys):
    """experiments.compare: seeds grouped by their directory's name, episodes to 80 % over a full
    100-episode window, a seed that never got there entering at its episodes as a lower bound, and
    the independent agent's ratio over each configuration with its bootstrap interval."""
    from experiments import compare
    from marl_cluster import comparison

    runs = tmp_path / "hill"
    _as_seed(full_run, runs / "kmeans_k4_s0", 0, [(60, 0.9), (60, 0.9)])  # full window at 120 episodes
    _as_seed(full_run, runs / "kmeans_k4_s1", 1, [(100, 0.85), (100, 0.2)])  # at 100
    _as_seed(full_run, runs / "independent_s0", 0, [(60, 0.0), (60, 0.1), (80, 0.95)])  # window 0.43: never
    cfg_path = runs / "independent_s0" / "config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["env"]["decomposition"] = "independent"
    cfg_path.write_text(json.dumps(cfg))
    ev_path = runs / "independent_s0" / "eval.json"  # as an independent run's: the env's 45 groups
    ev_path.write_text(json.dumps(dict(json.loads(ev_path.read_text()), k=45)))
    out = tmp_path / "cmp"
    assert compare.main([str(runs), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert text == (out / "compare.md").read_text()
    rows = comparison.group([comparison.seed_row(d) for d in comparison.expand([str(runs)])])
    assert list(rows) == ["independent", "kmeans_k4"]
    km = {r["seed"]: r["to80"] for r in rows["kmeans_k4"]}
    assert km[0] == comparison.stats.Censored(120.0, False) and km[1] == comparison.stats.Censored(100.0, False)
    assert rows["independent"][0]["to80"] == comparison.stats.Censored(200.0, True)
    s = comparison.config_summary("kmeans_k4", rows["kmeans_k4"], rows["independent"])
    assert s["ratio"].point == pytest.approx(200.0 / 110.0) and s["ratio"].lower_bound
    assert s["episodes_to_80_sd"] == pytest.approx(np.std([120.0, 100.0], ddof=1))
    # the independent agent's k is its groups (eval.json's), hill's 45 allies, not its config's unused k
    assert "| kmeans_k4 | kmeans | 4 | " in text and "| independent | independent | 45 | " in text
    assert "| kmeans_k4 | kmeans | " in text and "1.82 (95 % interval" in text and "a lower bound" in text
    assert "seeds only (one numerator seed); 1 of 1 numerator seeds censored: a lower bound)" in text
    assert "≥ 200 (never reached)" in text
    for name in ("seeds.csv", "curves_episodes.png", "curves.png"):
        assert os.path.getsize(out / name) > 0, name
    _as_seed(full_run, runs / "kmeans_k4_s9", 1, [(100, 0.9)])  # a second seed 1 of one configuration
    assert compare.main([str(runs)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has seed 1 twice" in err[0]


def test_the_comparison_counts_wall_clock_only_where_it_was_measured(full_run, tmp_path, capsys):
    """Wall-clock to 80 %: launch to the first 80 % window (the time before the first chunk is the
    launch time minus the chunks' clock), censored at launch-to-end for a seed that never got there,
    and left out for a run with a shared_machine.txt (which compare.md quotes); the independent
    agent's ratio over it is a lower bound; clocks from two machines each get their own table."""
    from experiments import compare
    from marl_cluster import comparison, stats
    from marl_cluster.runs import machine

    runs = tmp_path / "hill"
    _as_seed(full_run, runs / "kmeans_k4_s0", 0, [(60, 0.9), (60, 0.9), (60, 0.9)])  # 80 % at chunk 2
    _as_seed(full_run, runs / "kmeans_k4_s1", 1, [(60, 0.9), (60, 0.9)])
    _as_seed(full_run, runs / "independent_s0", 0, [(60, 0.0), (60, 0.1)])  # never
    for name, launch in (("kmeans_k4_s0", 603.0), ("kmeans_k4_s1", 5.0), ("independent_s0", 1800.0)):
        with open(runs / name / "eval.json") as f:
            ev = json.load(f)
        ev["launch_to_train_end_s"] = launch
        with open(runs / name / "eval.json", "w") as f:
            json.dump(ev, f)
    (runs / "kmeans_k4_s1" / "shared_machine.txt").write_text("a test run beside it, 04:01-04:10\n")
    out = tmp_path / "cmp"
    assert compare.main([str(runs), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    here = machine()
    # seed 0: 600 s before its first chunk (603 - 3 s of chunks), 80 % at the end of chunk 2: 602 s
    assert f"saying what and when), all on {here}.\n" in text
    assert "| kmeans_k4 | 1 of 2 (1 shared) | 10.0 min | 2.99 (one seed on each side: no interval" in text
    assert "1 of 1 numerator seeds censored: a lower bound" in text
    assert "| independent | 1 of 1 | 30.0 min (1 censored) | – |" in text
    assert "| 10.0 min |" in text and "| ≥ 30.0 min (never reached) |" in text and "| – (shared) |" in text
    assert "- kmeans_k4_s1: a test run beside it, 04:01-04:10" in text
    assert "Launched (UTC days)" not in text  # no launch recorded with its time (_as_seed drops them)
    with open(out / "seeds.csv") as f:
        got = {r["run"]: (r["wall_to_80_s"], r["wall_censored"], r["clock"], r["machine"]) for r in csv.DictReader(f)}
    assert got == {"kmeans_k4_s0": ("602.0", "False", "idle", here), "kmeans_k4_s1": ("", "", "shared", here),
                   "independent_s0": ("1800.0", "True", "idle", here)}

    # a seed launched elsewhere (its machine written by hand: launch.json from before it was recorded)
    # gets a table of its own; no mean or ratio mixes the two machines
    _as_seed(full_run, runs / "kmeans_k4_s2", 2, [(60, 0.9), (60, 0.9)])
    (runs / "kmeans_k4_s2" / "launch.json").write_text('{"processes": 1}')
    (runs / "kmeans_k4_s2" / "machine.txt").write_text("  Intel Xeon at 2.0 GHz\n(2 CPUs)\n")
    assert compare.main([str(runs)]) == 0
    text = capsys.readouterr().out
    assert "saying what and when), on 2 machines: a table for each" in text
    mine, other = text.split(f"\nOn {here}:\n")[1].split("\nOn Intel Xeon at 2.0 GHz (2 CPUs):\n")
    assert "| kmeans_k4 | 1 of 3 (1 shared, 1 on another machine) | 10.0 min | 2.99 (one seed on each side" in mine
    assert "| independent | 1 of 1 | 30.0 min (1 censored) | – |" in mine
    # seed 2's launch is full_run's, its chunks' clock 2 s: 80 % at the end of chunk 2
    launch = comparison.seed_row(str(runs / "kmeans_k4_s2"))["wall_to80"].value
    assert f"| kmeans_k4 | 1 of 3 (1 shared, 1 on another machine) | {launch / 60:,.1f} min | – |" in other
    assert "| independent | 0 of 1 (1 on another machine) | – | – | – |" in other

    # a seed resumed once with both launches recorded: 10 s before its first chunks, chunks of 1 s
    # (update 1) and 2 s (update 2, where it reaches 80 %), then a relaunch from update 2 whose own
    # 30 s before its chunks are not counted: 12 s to 80 %, on this machine's clock
    _as_seed(full_run, runs / "kmeans_k4_s3", 3, [(60, 0.9), (60, 0.9), (60, 0.9)])
    path = runs / "kmeans_k4_s3" / "metrics.csv"
    rows = list(csv.DictReader(open(path, newline="")))
    rows[2]["wall_s"] = "1.0"  # the relaunch's clock
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    launches = [{"launched_at": 0.0, "chunks_start": 10.0, "from_update": 0, "machine": here},
                {"launched_at": 100.0, "chunks_start": 130.0, "from_update": 2, "machine": here}]
    (runs / "kmeans_k4_s3" / "launch.json").write_text(json.dumps({"processes": 1, "launches": launches}))
    row = comparison.seed_row(str(runs / "kmeans_k4_s3"))
    assert row["clock"] == "idle" and row["launches"] == 2 and row["wall_to80"] == stats.Censored(12.0, False)
    assert compare.main([str(runs)]) == 0
    text = capsys.readouterr().out
    assert "| kmeans_k4 | 2 of 4 (1 summed over its launches, 1 shared, 1 on another machine) |" in text
    assert "| 0.2 min (2 launches) |" in text
    # the days the measured clocks were launched on: seed 3's recorded launches are dated 1970-01-01;
    # the reference's launch has no date, so there is no day to set beside it
    assert "\nLaunched (UTC days): kmeans_k4 1970-01-01.\n" in text and "come from different days" not in text
    note = comparison._days_note({"independent": [{"days": ["2026-12-22"]}],
                                  "kmeans_k4": [{"days": ["2026-12-23"]}, {"days": ["2026-12-22"]}],
                                  "army_grid_k4": [{"days": ["2026-12-23"]}]}, lambda r: True, "independent")
    assert note.startswith("\nLaunched (UTC days): independent 2026-12-22; kmeans_k4 2026-12-22, 2026-12-23; "
                           "army_grid_k4 2026-12-23.")
    assert "independent's clocks and those of army_grid_k4 come from different days" in note
    # the same launches on two machines: no clock
    launches[1]["machine"] = "another machine"
    (runs / "kmeans_k4_s3" / "launch.json").write_text(json.dumps({"processes": 1, "launches": launches}))
    row = comparison.seed_row(str(runs / "kmeans_k4_s3"))
    assert row["clock"] == "machines differ" and row["wall_to80"] is None


SHORT = ["skirmish", "--preset", "smoke", "--battles", "8", "--total-steps", "384", "--updates-per-chunk", "2",
         "--set", "n_steps=4", "--set", "n_minibatches=2", "--set", "env.sim.frame_skip=64", "--eval-episodes", "4",
         "--target-win-rate", "2", "--no-gif"]  # episodes of a few decisions: every chunk ends some


def test_the_episode_budget_stops_a_run_where_every_seed_has_had_it(tmp_path, capsys):
    """--max-episodes: the run stops after the first chunk at which every seed has finished that
    many training episodes, and says so in eval.json; a resumed run counts the episodes before
    the resume (from metrics.csv) with those after it."""
    from marl_cluster import metrics, run_loop

    out = tmp_path / "short"
    assert run.main(SHORT + ["--max-episodes", "30", "--out", str(out)]) == 0
    assert last_json(capsys)["stopped"] == "episode budget"
    rows = rows_of(out / "metrics.csv")
    done = np.cumsum([float(r["episodes"]) for r in rows])  # one seed: one row per chunk
    assert 1 < len(rows) < 6 and done[-1] >= 30 and done[-2] < 30, done
    # the count a resume starts from: every chunk up to the checkpoint, none after it
    episodes = np.zeros(1)
    run_loop._replay_window(metrics.WinWindow(1), episodes, str(out), int(rows[-2]["update"]))
    assert episodes[0] == done[-2]
    # interrupted after its last checkpoint, before its evaluation: the resume trains no more chunk
    first = read_eval(out)
    os.remove(out / "eval.json")
    before = (out / "metrics.csv").read_text()
    assert run.main(SHORT + ["--max-episodes", "30", "--out", str(out), "--resume"]) == 0
    assert last_json(capsys)["stopped"] == "episode budget"
    assert (out / "metrics.csv").read_text() == before and read_eval(out)["stopped"] == "episode budget"
    assert (read_eval(out)["win_rate"], read_eval(out)["sampled"]) == (first["win_rate"], first["sampled"])
    with pytest.raises(SystemExit):
        run.main(SHORT + ["--max-episodes", "0", "--out", str(tmp_path / "bad")])
    assert "--max-episodes must be >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


@pytest.mark.slow  # three tiny runs (about 2 minutes)
def test_periodic_mode_checks_are_recorded_and_resume_exactly(tmp_path, capsys):
    """--mode-check-every: every chunk here, each seed's policy by the mode plays the same 8 fresh
    battles for that update and mode_checks.csv records its win rate beside the training episodes
    so far; a run stopped after one chunk and resumed writes the same file."""
    from marl_cluster import metrics

    flags = ["--mode-check-every", "1", "--mode-check-episodes", "8", "--total-steps", "128"]
    whole, split = tmp_path / "whole", tmp_path / "split"
    assert run.main(SHORT + flags + ["--out", str(whole)]) == 0
    assert run.main(SHORT + flags + ["--out", str(split), "--max-chunks", "1"]) == 0
    assert run.main(SHORT + flags + ["--out", str(split), "--resume"]) == 0
    capsys.readouterr()
    checks = metrics.read_csv(str(whole / "mode_checks.csv"), metrics.MODE_CHECK_COLUMNS)
    train = rows_of(whole / "metrics.csv")
    assert [int(r["update"]) for r in checks] == [2, 4] and all(r["battles"] == 8 for r in checks)
    assert [r["train_episodes"] for r in checks] == list(np.cumsum([float(r["episodes"]) for r in train]))
    assert all(0.0 <= r["win_rate"] <= 1.0 for r in checks)
    assert (whole / "mode_checks.csv").read_text() == (split / "mode_checks.csv").read_text()
    with pytest.raises(SystemExit):
        run.main(SHORT + ["--mode-check-every", "0", "--out", str(tmp_path / "bad")])
    assert "--mode-check-every must be >= 1" in capsys.readouterr().err


def test_the_comparison_reads_the_periodic_mode_checks(full_run, tmp_path, capsys):
    """Where every seed made mode checks, compare.md adds the training episodes until the mode first
    won 80 % of one (a seed that never did enters at its episodes, a lower bound), with the
    reference's ratio; seeds.csv carries them."""
    from experiments import compare

    runs = tmp_path / "hill"
    _as_seed(full_run, runs / "kmeans_k4_s0", 0, [(60, 0.9), (60, 0.9)])
    _as_seed(full_run, runs / "independent_s0", 0, [(60, 0.0), (60, 0.1), (80, 0.95)])
    for name, checks in (("kmeans_k4_s0", [(60, 0.5), (120, 0.85)]), ("independent_s0", [(60, 0.2), (200, 0.6)])):
        with open(runs / name / "mode_checks.csv", "w") as f:
            f.write("seed,update,env_steps,train_episodes,battles,win_rate\n")
            for i, (eps, win) in enumerate(checks):
                f.write(f"0,{i + 1},{64 * (i + 1)},{eps},100,{win}\n")
    out = tmp_path / "cmp"
    assert compare.main([str(runs), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "By the mode: training episodes" in text
    # 200 (censored) / 120: a lower bound
    assert "| kmeans_k4 | 1 | 1 | 120 | 1.67 (one seed on each side: no interval" in text
    with open(out / "seeds.csv") as f:
        got = {r["run"]: (r["mode_episodes_to_80"], r["mode_censored"]) for r in csv.DictReader(f)}
    assert got == {"kmeans_k4_s0": ("120.0", "False"), "independent_s0": ("200.0", "True")}


def test_the_comparison_counts_the_stop_rules_mode_checks(full_run, tmp_path, capsys):
    """A stop-rule check is a mode check too: a seed whose periodic checks never reached 80 % but
    whose stop check (eval.json, as runs from before mode_checks.csv carried them) won 0.95 at
    update 2 reached it at its training episodes through update 2; one below 80 % changes nothing."""
    from experiments import compare

    runs = tmp_path / "hill"
    _as_seed(full_run, runs / "kmeans_k4_s0", 0, [(60, 0.9), (70, 0.9), (50, 0.9)])
    _as_seed(full_run, runs / "kmeans_k4_s1", 1, [(60, 0.9), (70, 0.9), (50, 0.9)])
    for name, stop in (("kmeans_k4_s0", 0.95), ("kmeans_k4_s1", 0.7)):
        with open(runs / name / "mode_checks.csv", "w") as f:
            f.write("seed,update,env_steps,train_episodes,battles,win_rate\n0,1,64,60,100,0.3\n")
        with open(runs / name / "eval.json") as f:
            ev = json.load(f)
        ev["stop_checks"] = [{"update": 2, "mode_win_rates": [stop], "episodes": [500]}]
        with open(runs / name / "eval.json", "w") as f:
            json.dump(ev, f)
    assert compare.main([str(runs), "--out", str(tmp_path / "cmp")]) == 0
    capsys.readouterr()
    with open(tmp_path / "cmp" / "seeds.csv") as f:
        got = {r["run"]: (r["mode_episodes_to_80"], r["mode_censored"]) for r in csv.DictReader(f)}
    assert got == {"kmeans_k4_s0": ("130.0", "False"), "kmeans_k4_s1": ("180.0", "True")}


# ---- SIGKILL at any moment (tests/kill_worker.py kills its own process at a chosen point)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
KILL_WORKER = os.path.join(ROOT, "tests", "kill_worker.py")


def _worker(args, out, kill=None, resume=False):
    """One run invocation in its own process, SIGKILLed at `kill` = (save, phase) if given; its exit
    status (-9 when killed) and output."""
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("KILL_AT", None)
    if kill is not None:
        env["KILL_AT"] = f"{kill[0]}:{kill[1]}"
    cmd = [sys.executable, KILL_WORKER, *args, "--out", out, "--no-gif"] + (["--resume"] if resume else [])
    p = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=600)
    return p.returncode, p.stdout + p.stderr


def _saved_update(out) -> int:
    """The update of the run's latest complete checkpoint (0 if none)."""
    d = os.path.join(out, "checkpoints", "latest")
    steps = [int(n) for n in os.listdir(d) if n.isdigit()] if os.path.isdir(d) else []
    return max(steps, default=0)


def _assert_same_run(got, want):
    """Bit-equal latest and best parameters, row-equal metrics (timing aside), equal evaluations (the
    machine's measurements aside: wall-clock, and the peak memory, which a resumed process's fresh
    compile and the killed one's allocator make differ)."""
    import jax

    from marl_cluster import runs

    for which in ("latest", "best"):
        _, _, a, step_a = runs.load_run(got, which)
        _, _, b, step_b = runs.load_run(want, which)
        assert step_a == step_b, which
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert rows_of(os.path.join(got, "metrics.csv")) == rows_of(os.path.join(want, "metrics.csv"))
    timing = ("train_wall_s", "launch_to_train_end_s", "peak_rss_mib_train")
    assert ({k: v for k, v in read_eval(got).items() if k not in timing}
            == {k: v for k, v in read_eval(want).items() if k not in timing})


def _kill_and_resume(args, out, n_chunks, per_chunk, kills, seed):
    """Launch the run, then SIGKILL it `kills` times at points drawn from a seeded generator, resuming
    after each, and let the last invocation finish. A kill point is this invocation's first or second
    checkpoint save and a phase of it (kill_worker.PHASES), so the run advances 0-2 chunks per kill.
    Returns the kill points, in order."""
    rng = np.random.default_rng(seed)
    points = []
    for i in range(kills):
        left = n_chunks - _saved_update(out) // per_chunk
        if left == 0:
            break
        point = (int(rng.integers(1, min(left, 2) + 1)), str(rng.choice(PHASES)))
        rc, log = _worker(args, out, kill=point, resume=i > 0)
        assert rc == -9, f"kill {i} at {point} did not happen (exit {rc}):\n{log[-2000:]}"
        points.append(point)
    rc, log = _worker(args, out, resume=True)
    assert rc == 0 and "Traceback" not in log, log[-3000:]
    return points


@pytest.mark.parametrize("field,value", [("resolution", 32), ("k", 3)])
def test_a_checkpoint_of_another_shape_is_one_sentence(full_run, tmp_path, capsys, field, value):
    """A run directory whose config.json no longer matches its checkpoints' shapes (edited, or a
    checkpoint copied from another run): evaluating and resuming it name the arrays that differ and
    their two shapes in one line, with no traceback from orbax or flax."""
    out = tmp_path / "edited"
    shutil.copytree(full_run, out)
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["env"][field] != value
    cfg["env"][field] = value
    (out / "config.json").write_text(json.dumps(cfg))
    capsys.readouterr()
    assert evaluate.main([str(out), "--episodes", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert "was saved by a run of another shape" in err and "in the checkpoint and" in err, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert run.main(TINY + ["--set", f"env.{field}={value}"] + ["--out", str(out), "--resume", "--no-gif"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "was saved by a run of another shape" in err[-1] and "Traceback" not in "\n".join(err)


def test_a_best_already_on_disk_at_its_step_is_kept(tmp_path):
    """A run killed after writing a chunk's best but before its latest redoes that chunk on resume
    and saves the same best again: RunCheckpoints keeps the complete one instead of failing."""
    from marl_cluster.checkpoint import RunCheckpoints

    state = {"w": np.arange(3.0)}
    ckpt = RunCheckpoints(str(tmp_path))
    ckpt.save(2, state, best=True)
    ckpt.latest.delete(2)  # as if killed before the latest was renamed into place
    ckpt.save(2, state, best=True)
    assert ckpt.best.all_steps() == [2] and ckpt.latest.all_steps() == [2]
    np.testing.assert_array_equal(ckpt.restore_best(state)[1]["w"], state["w"])
    ckpt.close()


def test_a_run_killed_mid_checkpoint_resumes_to_the_same_run(full_run, tmp_path):
    """One SIGKILL, at a point drawn from a seeded generator among TINY's two saves (here its second
    save, while orbax writes the latest checkpoint), then --resume from the first: the parameters,
    the best checkpoint, the metrics and the evaluation are the uninterrupted run's."""
    out = str(tmp_path / "killed")
    points = _kill_and_resume(TINY, out, n_chunks=2, per_chunk=2, kills=1, seed=0)
    assert points == [(2, "latest")]
    _assert_same_run(out, full_run)


# 8 battles, one update of 32 decisions per chunk, 32 chunks: enough for 20 kills that advance the
# run by 0-2 chunks each
LONG = ["hill", "--preset", "smoke", "--battles", "8", "--total-steps", "1024", "--updates-per-chunk", "1",
        "--set", "n_steps=4", "--set", "n_minibatches=2", "--eval-episodes", "6", "--target-win-rate", "2"]


@pytest.mark.slow  # 22 JAX processes, ~20 s each on 2 cores
def test_twenty_kills_at_random_points_resume_to_the_same_run(tmp_path):
    want = str(tmp_path / "whole")
    assert run.main(LONG + ["--out", want, "--no-gif"]) == 0
    out = str(tmp_path / "killed")
    points = _kill_and_resume(LONG, out, n_chunks=32, per_chunk=1, kills=20, seed=0)
    assert len(points) == 20, points
    assert {p for _, p in points} == set(PHASES), points
    _assert_same_run(out, want)


def test_a_chunk_is_traced_with_the_profiler(full_run, tmp_path, capsys):
    """--profile-chunk 2 (the full run's): the second chunk's jax.profiler trace lands in OUT/profile,
    one Perfetto trace holding the update's XLA operations; 0 is refused before anything compiles."""
    import glob
    import gzip

    traces = glob.glob(os.path.join(full_run, "profile", "**", "*perfetto_trace.json.gz"), recursive=True)
    assert len(traces) == 1, traces
    with gzip.open(traces[0]) as f:
        trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    assert sum(e.get("ph") == "X" for e in events) > 100  # the chunk's operations, not an empty file
    with pytest.raises(SystemExit):
        run.main(TINY + ["--profile-chunk", "0", "--out", str(tmp_path / "bad")])
    assert "--profile-chunk must be >= 1" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
