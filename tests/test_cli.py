"""Bad input to the command lines ends in one line naming what is wrong, never a traceback; and the
files they read back (run and sweep directories) are checked as they are read."""

from __future__ import annotations

import json

import pytest

from experiments import evaluate, lanes, replay, report, sweep
from marl_cluster import evaluation, metrics, runs, summaries


def one_line_error(capsys, call, *args) -> str:
    """Run `call(argv)`, expecting exit status 2 (returned or raised); its stderr, checked to be one line."""
    try:
        status = call(list(args))
    except SystemExit as e:
        status = e.code
    err = capsys.readouterr().err.strip()
    assert status == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("main", [evaluate.main, replay.main])
def test_a_map_without_a_reference_strategy(capsys, main, tmp_path):
    err = one_line_error(capsys, main, "skirmish", "--policy", "reference", *(
        ["--out", str(tmp_path / "x.gif")] if main is replay.main else []))
    from marl_cluster.sim.scripted import REFERENCE

    assert f"map 'skirmish' has no reference strategy; maps with one: {sorted(REFERENCE)}" in err
    assert not (tmp_path / "x.gif").exists()


def test_the_evaluation_names_a_missing_reference_before_compiling():
    with pytest.raises(ValueError, match="no reference strategy"):
        evaluation.evaluate_scripted("skirmish", "reference", 4)
    with pytest.raises(ValueError, match="unknown; allowed: blob, reference, hold"):
        evaluation.evaluate_scripted("hill", "rush", 4)
    with pytest.raises(ValueError, match="map 'nowhere' is unknown"):
        evaluation.evaluate_scripted("nowhere", "blob", 4)


@pytest.mark.parametrize("args, message", [
    (["nowhere"], "map 'nowhere' is unknown and not a run directory; known maps:"),
    (["hill", "--policy", "rush"],
     "--policy 'rush' is unknown; allowed: blob, reference, hold, groups, stay, k1_centroid, all_centroid"),
    (["hill", "--episodes", "0"], "--episodes must be >= 1, got 0"),
    (["hill", "--frame-skip", "0"], "--frame-skip must be >= 1"),
    (["skirmish", "--policy", "groups"], "map 'skirmish' has no group-level policy; maps with one: ["),
    (["flat", "--policy", "stay", "--k", "4"], "--policy stay plays with k = 1; got k = 4"),
    (["hill", "--policy", "groups", "--k", "99"], "k must be an integer in [1, 45], got 99"),
    (["hill", "--policy", "groups", "--stance", "hold"], "stance must be one of"),
    (["flat", "--set", "lr=0.1"], "--set lr: for a map, --set takes a battle field, env.sim.FIELD"),
    (["flat", "--set", "env.sim.n_battles=3"], "--set env.sim.n_battles: set by the evaluation itself"),
    (["flat", "--set", "env.sim.frame_skip=4"], "the ticks a decision --frame-skip"),
    (["flat", "--set", "env.sim.n_allies"], "--set expects FIELD=VALUE, got 'env.sim.n_allies'"),
    (["flat", "--set", "env.sim.n_allies=0"], "SimConfig.n_allies must be an integer >= 1, got 0"),
    (["hill", "--set", "env.sim.n_enemies=400"], "map 'hill' cannot place 400 units for enemy squad 0"),
    (["flat", "--policy", "groups", "--k", "20", "--set", "env.sim.n_allies=15"],
     "EnvConfig.k must be an integer in [1, 15], got 20"),
    # a map scaled through --set is refused where its name would be: the policies walk to fixed waypoints
    (["flat", "--policy", "reference", "--set", "env.sim.map_scale=2"], "map 'flat_x2' has no reference strategy"),
    (["hill", "--policy", "groups", "--set", "env.sim.map_scale=2"], "hill's group-level policy walks to fixed"),
    (["flat_x2", "--policy", "groups", "--set", "env.sim.map_scale=2"],
     "map 'flat_x2' is already scaled; for another scale set map_scale on its map ('flat')"),
])
def test_evaluate_bad_arguments(capsys, args, message):
    assert message in one_line_error(capsys, evaluate.main, *args)


def test_replay_bad_arguments(capsys, tmp_path):
    assert "--every must be >= 1" in one_line_error(capsys, replay.main, "hill", "--every", "0")
    assert "does not exist" in one_line_error(capsys, replay.main, "hill", "--out", str(tmp_path / "no" / "x.gif"))
    assert "map 'nowhere' is unknown" in one_line_error(capsys, replay.main, "nowhere")


@pytest.mark.parametrize("config, message", [
    ("{not json", "config.json is not valid JSON (Expecting property name enclosed in double quotes at line 1"),
    ("[]", "config.json must hold a JSON object, got list"),
    ('{"env": 3}', "does not describe a valid run: config 'env' must be a mapping"),
    ('{"env": {"sim": {"map": "nowhere"}}}', "does not describe a valid run:"),
    ('{"n_steps": "many"}', "does not describe a valid run: TrainConfig.n_steps must be an integer"),
])
def test_a_garbled_config_json_in_a_run_directory(capsys, tmp_path, config, message):
    (tmp_path / "config.json").write_text(config)
    assert message in one_line_error(capsys, evaluate.main, str(tmp_path), "--episodes", "2")
    assert message in one_line_error(capsys, lanes.main, str(tmp_path))


def test_a_directory_without_a_run(capsys, tmp_path):
    assert "holds no run (no config.json)" in one_line_error(capsys, evaluate.main, str(tmp_path))
    with pytest.raises(ValueError, match="is not a directory"):
        runs.load_config(str(tmp_path / "none"))


@pytest.mark.parametrize("text, message", [
    ("", "its header lacks seed, update, env_steps, episodes, win_rate"),
    ("seed,update,env_steps,episodes,win_rate\n0,2,64,3,0.5\n0,4,128,x,0.5\n", "line 3: episodes is 'x', not a number"),
    ("seed,update,env_steps,episodes,win_rate\n0,2,64,3\n", "line 2: 5 columns expected"),
    ("seed,update,env_steps,episodes,win_rate\n0,2,64,3,0.5,9\n", "line 2: 5 columns expected"),
])
def test_a_garbled_metrics_csv(tmp_path, text, message):
    path = tmp_path / "metrics.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match="metrics.csv") as e:
        metrics.read_csv(str(path))
    assert message in str(e.value)
    with pytest.raises(ValueError, match="metrics.csv"):
        metrics.MetricsCSV(str(path), resume_update=2)  # a resumed run refuses it before appending
    assert path.read_text() == text


def test_a_good_metrics_csv_resumes_as_written(tmp_path):
    path = tmp_path / "metrics.csv"
    rows = [dict.fromkeys(metrics.COLUMNS, 0) | {"update": u, "win_rate": float("nan")} for u in (2, 4, 6)]
    m = metrics.MetricsCSV(str(path))
    m.write(rows)
    metrics.MetricsCSV(str(path), resume_update=4)
    got = metrics.read_csv(str(path))
    assert [r["update"] for r in got] == [2, 4] and all(r["win_rate"] != r["win_rate"] for r in got)


def test_the_type_weight_columns_resume_and_an_older_file_keeps_its_own(tmp_path):
    """A kmeans_learned run's metrics.csv has a share column per type weight; resumed, it keeps
    them. A file written before those columns existed resumes under its own header."""
    cols = metrics.COLUMNS + metrics.choice_columns((0.0, 2.5))
    assert cols[-2:] == ["type_weight_0", "type_weight_2.5"]
    row = dict.fromkeys(cols, 0) | {"type_weight_2.5": 1.0}
    path = tmp_path / "metrics.csv"
    metrics.MetricsCSV(str(path), columns=cols).write([row | {"update": u} for u in (2, 4)])
    m = metrics.MetricsCSV(str(path), resume_update=2, columns=cols)
    m.write([row | {"update": 4}])
    got = metrics.read_csv(str(path))
    assert [(r["update"], r["type_weight_2.5"]) for r in got] == [(2, 1.0), (4, 1.0)]
    old = tmp_path / "old.csv"
    metrics.MetricsCSV(str(old)).write([dict.fromkeys(metrics.COLUMNS, 0) | {"update": u} for u in (2, 4)])
    m = metrics.MetricsCSV(str(old), resume_update=2, columns=cols)
    m.write([row | {"update": 4}])
    assert old.read_text().splitlines()[0] == ",".join(metrics.COLUMNS)
    assert [r["update"] for r in metrics.read_csv(str(old))] == [2, 4]


def _scalars(log_dir) -> dict:
    """{tag: [(step, value)]} from the TensorBoard event files in `log_dir` (TFRecord framing:
    length, its CRC, the Event proto, its CRC)."""
    import glob
    import struct

    from tensorboardX.proto import event_pb2

    out = {}
    for path in glob.glob(str(log_dir / "events.out.tfevents.*")):
        data, at = open(path, "rb").read(), 0
        while at < len(data):
            (n,) = struct.unpack("<Q", data[at:at + 8])
            event = event_pb2.Event.FromString(data[at + 12:at + 12 + n])
            at += 12 + n + 4
            for v in event.summary.value:
                out.setdefault(v.tag, []).append((event.step, round(v.simple_value, 6)))
    return out


def test_tensorboard_writes_every_metrics_column_of_seed_0(tmp_path):
    """TensorBoard logs the columns it is given after seed, update, env_steps and wall_s, the type
    weights' shares included, for seed 0 only, skipping a NaN (a chunk in which no episode ended)."""
    cols = metrics.COLUMNS + metrics.choice_columns((0.0, 2.5))
    rows = [dict.fromkeys(cols, 0.25) | {"seed": s, "update": 2, "env_steps": 64, "win_rate": float("nan"),
                                           "type_weight_2.5": 0.75 + s} for s in (0, 1)]
    tb = metrics.TensorBoard(str(tmp_path), cols)
    tb.write(rows)
    tb.close()
    got = _scalars(tmp_path)
    assert set(got) == {f"train/{c}" for c in cols[4:] if c != "win_rate"}
    assert got["train/type_weight_2.5"] == [(64, 0.75)] and got["train/loss_rate"] == [(64, 0.25)]

def fake_sweep(d, metrics_text: str, sweep_json: str | None = None):
    """A sweep directory on skirmish whose one configuration, kmeans_k2, finished (sweep_run.json)
    with `metrics_text` as its metrics.csv."""
    config = {"name": "kmeans_k2", "decomposition": "kmeans", "k": 2}
    ident = {"map": "skirmish", "configurations": [config], "seeds": 1, "seed": 0, "total_steps": 64,
             "battles": 8, "preset": "smoke", "set": [], "updates_per_chunk": 1, "eval_episodes": 4}
    (d / "sweep.json").write_text(sweep_json if sweep_json is not None else json.dumps(ident))
    (d / "summary.csv").write_text("config\n")
    run_dir = d / "kmeans_k2"
    run_dir.mkdir()
    (run_dir / "sweep_run.json").write_text(json.dumps({"wall_s": 1.0, "peak_rss_mb": 1.0, "groups": 2}))
    (run_dir / "metrics.csv").write_text(metrics_text)
    return [config]


def test_a_garbled_file_in_a_sweep_directory(capsys, tmp_path):
    d = tmp_path / "sk"
    d.mkdir()
    configs = fake_sweep(d, "seed,update\n0,two\n")
    with pytest.raises(ValueError, match="kmeans_k2/metrics.csv is not a metrics file"):
        summaries.write_outputs(str(d), configs, None, "skirmish")
    out = str(tmp_path / "docs")
    err = one_line_error(capsys, report.main, str(d), "--out", out)
    assert err.startswith("error: ") and "kmeans_k2/metrics.csv is not a metrics file" in err
    (d / "kmeans_k2" / "sweep_run.json").write_text('{"wall_s": 1.0}')
    cols = ",".join(metrics.COLUMNS)
    (d / "kmeans_k2" / "metrics.csv").write_text(cols + "\n" + ",".join(["1"] * len(metrics.COLUMNS)) + "\n")
    err = one_line_error(capsys, report.main, str(d), "--out", out)
    assert "sweep_run.json or eval.json lacks 'groups'" in err
    (d / "sweep.json").write_text("{")
    assert "sweep.json is not valid JSON" in one_line_error(capsys, report.main, str(d), "--out", out)
    (d / "sweep.json").write_text("{}")
    assert "sweep.json lacks 'map'" in one_line_error(capsys, report.main, str(d), "--out", out)


def test_a_garbled_lanes_json(capsys, tmp_path):
    d = tmp_path / "sk"
    d.mkdir()
    fake_sweep(d, ",".join(metrics.COLUMNS) + "\n" + ",".join(["1"] * len(metrics.COLUMNS)) + "\n")
    lanes_dir = tmp_path / "l"
    lanes_dir.mkdir()
    (lanes_dir / "lanes.json").write_text('{"map": "defense"}')
    err = one_line_error(capsys, report.main, str(d), "--lanes", str(lanes_dir), "--out", str(tmp_path / "docs"))
    assert "l/lanes.json lacks 'runs'" in err
    (lanes_dir / "lanes.json").write_text("\x00\x01")
    err = one_line_error(capsys, report.main, str(d), "--lanes", str(lanes_dir), "--out", str(tmp_path / "docs"))
    assert "lanes.json is not valid JSON" in err


def test_sweep_over_a_garbled_sweep_json(capsys, tmp_path):
    d = tmp_path / "sk"
    d.mkdir()
    (d / "sweep.json").write_text("not json")
    args = ["skirmish", "--k", "2", "--preset", "smoke", "--seeds", "1", "--out", str(d)]
    assert "sweep.json is not valid JSON" in one_line_error(capsys, sweep.main, *args, "--resume")
    assert "--total-steps must be a number" in one_line_error(capsys, sweep.main, *args, "--total-steps", "x")



def test_archive_keeps_the_result_files_and_restores_them(capsys, tmp_path):
    """experiments.archive copies JSON, CSV, Markdown and PNG files and the clock's notes
    (shared_machine.txt, machine.txt) with their layout, never checkpoints, TensorBoard events, logs,
    other text or half-written files; the copy read back as a sweep is the
    same sweep with the same finished configuration."""
    from experiments import archive

    src = tmp_path / "runs" / "sk"
    src.mkdir(parents=True)
    configs = fake_sweep(src, ",".join(metrics.COLUMNS) + "\n")
    run_dir = src / "kmeans_k2"
    for name in ("eval.json", "config.json", "curves.png", "train.log", "eval.json.tmp", "shared_machine.txt",
                 "notes.txt"):
        (run_dir / name).write_text("x")
    for heavy in ("checkpoints/latest/64", "tb"):
        (run_dir / heavy).mkdir(parents=True)
        (run_dir / heavy / "data.json").write_text("{}")
    dst = tmp_path / "docs" / "sk"
    assert archive.main([str(src), str(dst)]) == 0
    assert "8 result files copied" in capsys.readouterr().err
    got = sorted(str(p.relative_to(dst)) for p in dst.rglob("*") if p.is_file())
    assert got == ["kmeans_k2/config.json", "kmeans_k2/curves.png", "kmeans_k2/eval.json", "kmeans_k2/metrics.csv",
                   "kmeans_k2/shared_machine.txt", "kmeans_k2/sweep_run.json", "summary.csv", "sweep.json"]
    assert runs.read_json(str(dst / "sweep.json"))["configurations"] == configs
    assert archive.main([str(dst), str(tmp_path / "restored")]) == 0  # and back: the same files
    capsys.readouterr()
    assert sorted(str(p.relative_to(tmp_path / "restored")) for p in (tmp_path / "restored").rglob("*")
                  if p.is_file()) == got
    # a restore leaves newer files alone: the run went on after it was kept
    (run_dir / "metrics.csv").write_text("newer")
    assert archive.main([str(dst), str(src), "--keep-existing"]) == 0
    assert "0 result files copied" in capsys.readouterr().err and (run_dir / "metrics.csv").read_text() == "newer"
    assert archive.main([str(dst), str(src)]) == 0  # without it, the kept copy wins
    capsys.readouterr()
    assert (run_dir / "metrics.csv").read_text() != "newer"
    assert "is not a directory" in one_line_error(capsys, archive.main, str(tmp_path / "nowhere"), str(dst))
    assert "lies inside the source" in one_line_error(capsys, archive.main, str(src), str(src / "copy"))
