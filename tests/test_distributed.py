"""Scale-out for real: 1 device vs 2 devices vs 2 processes (CPU collectives over 127.0.0.1)
train the same tiny run to the same parameters; bad multi-process settings fail clearly."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from marl_cluster import distributed

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WORKER = os.path.join(ROOT, "tests", "dist_worker.py")


def _env():
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)  # the worker asks for its own device count
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _load(path):
    with np.load(path) as z:
        params = [z[f"arr_{i}"] for i in range(len([k for k in z.files if k.startswith("arr_")]))]
        return params, int(z["episodes"]), int(z["n_devices"]), int(z["local"])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same run three ways, the three started together (each is its own JAX process)."""
    tmp = tmp_path_factory.mktemp("dist")
    port = _free_port()
    coord = f"127.0.0.1:{port}"
    jobs = {
        "one_device": [str(tmp / "one.npz"), "1"],
        "two_devices": [str(tmp / "two.npz"), "2"],
        "proc0": [str(tmp / "p0.npz"), "1", coord, "2", "0"],
        "proc1": [str(tmp / "p1.npz"), "1", coord, "2", "1"],
    }
    procs = {k: subprocess.Popen([sys.executable, WORKER, *a], env=_env(), cwd=ROOT, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True) for k, a in jobs.items()}
    out = {}
    for k, p in procs.items():
        try:
            log, _ = p.communicate(timeout=600)
        except subprocess.TimeoutExpired:
            for q in procs.values():
                q.kill()
            pytest.fail(f"{k} did not finish in 600 s")
        assert p.returncode == 0, f"{k} failed:\n{log[-3000:]}"
        out[k] = _load(jobs[k][0])
    return out


@pytest.mark.slow  # the `runs` fixture: four JAX processes train at once, ~1.5-3 min on 2 cores
def test_two_processes_hold_identical_parameters(runs):
    p0, e0, n0, l0 = runs["proc0"]
    p1, e1, n1, l1 = runs["proc1"]
    assert (n0, l0) == (2, 1) and (n1, l1) == (2, 1)  # one global mesh of 2 devices, 1 per process
    assert e0 == e1
    for a, b in zip(p0, p1):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
@pytest.mark.parametrize("other", ["two_devices", "proc0"])
def test_sharded_runs_equal_the_one_device_run(runs, other):
    ref, e_ref, n_ref, _ = runs["one_device"]
    got, e_got, n_got, _ = runs[other]
    assert n_ref == 1 and n_got == 2
    assert e_ref == e_got  # the same battles were played
    for a, b in zip(ref, got):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)  # only the reduction order differs


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"num_processes": 2, "process_id": 0}, "coordinator"),
        ({"num_processes": 2, "process_id": 2, "coordinator": "127.0.0.1:1234"}, "process_id"),
        ({"num_processes": 0}, "num_processes"),
        ({"num_processes": 2, "process_id": 0, "coordinator": "localhost"}, "host:port"),
    ],
)
def test_bad_multi_process_settings_fail_clearly(kwargs, field):
    with pytest.raises(ValueError, match=field):
        distributed.DistConfig(**kwargs)


def test_settings_come_from_flags_then_environment(monkeypatch):
    monkeypatch.setenv(distributed.ENV_NUM_PROCESSES, "4")
    monkeypatch.setenv(distributed.ENV_PROCESS_ID, "3")
    monkeypatch.setenv(distributed.ENV_COORDINATOR, "10.0.0.1:7777")
    d = distributed.resolve()
    assert (d.coordinator, d.num_processes, d.process_id) == ("10.0.0.1:7777", 4, 3)
    assert distributed.resolve(process_id=1).process_id == 1
    monkeypatch.delenv(distributed.ENV_PROCESS_ID)
    with pytest.raises(ValueError, match="process id is missing"):
        distributed.resolve()
    monkeypatch.setenv(distributed.ENV_NUM_PROCESSES, "two")
    with pytest.raises(ValueError, match="JAX_NUM_PROCESSES"):
        distributed.resolve()


def test_a_missing_process_is_an_error_not_a_hang(tmp_path):
    """Process 0 of 2 alone: initialisation gives up after its timeout and the run exits non-zero."""
    args = [str(tmp_path / "p0.npz"), "1", f"127.0.0.1:{_free_port()}", "2", "0", "5"]
    p = subprocess.run([sys.executable, WORKER, *args], env=_env(), cwd=ROOT, capture_output=True, text=True,
                       timeout=180)
    assert p.returncode != 0
    assert not (tmp_path / "p0.npz").exists()


def test_a_run_resumes_only_on_its_process_count(tmp_path):
    from marl_cluster.runs import check_launch, write_launch

    write_launch(str(tmp_path), 2)
    check_launch(str(tmp_path), 2, resume=True)
    with pytest.raises(ValueError, match="started on 2 processes"):
        check_launch(str(tmp_path), 1, resume=True)


KILL_WORKER = os.path.join(ROOT, "tests", "kill_worker.py")


@pytest.mark.slow  # two 2-process runs of the CLI, ~2-3 min on 2 cores
def test_a_peer_killed_mid_run_stops_the_other_with_one_line_and_both_resume(tmp_path):
    """Process 1 of a 2-process run SIGKILLs itself after its third checkpoint (tests/kill_worker.py):
    process 0 exits 2 at once, not after a hang or a C++ abort, with one line naming the lost
    process and the checkpoint to resume from; then --resume on both finishes the run."""
    import time

    out = str(tmp_path / "run")

    def launch(resume, kill_peer):
        port = _free_port()
        args = ["skirmish", "--preset", "smoke", "--battles", "8", "--total-steps", "256", "--updates-per-chunk",
                "1", "--set", "n_steps=4", "--set", "n_minibatches=2", "--eval-episodes", "4", "--target-win-rate",
                "2", "--no-gif", "--out", out, "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                "--dist-timeout", "10"] + (["--resume"] if resume else [])
        procs = []
        for pid in (0, 1):
            env = _env()
            env.pop("KILL_AT", None)
            if kill_peer and pid == 1:
                env["KILL_AT"] = "3:saved"
            procs.append(subprocess.Popen([sys.executable, KILL_WORKER, *args, "--process-id", str(pid)], env=env,
                                          cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
        return procs

    p0, p1 = launch(resume=False, kill_peer=True)
    _, err1 = p1.communicate(timeout=600)
    died = time.monotonic()
    assert p1.returncode == -9, err1[-2000:]
    _, err0 = p0.communicate(timeout=120)
    assert p0.returncode == 2 and time.monotonic() - died < 60, err0[-3000:]
    last = err0.strip().splitlines()[-1]
    assert last.startswith("error: process 0 of 2 lost process 1") and "the last checkpoint is update 3" in last
    assert "relaunch every process with --resume" in last and "Check failure" not in err0
    for p in launch(resume=True, kill_peer=False):
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-3000:]
    with open(os.path.join(out, "metrics.csv")) as f:
        updates = [int(float(line.split(",")[1])) for line in f.readlines()[1:]]
    assert updates == list(range(1, 9))


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs CPU affinity and at least 2 usable cores")
def test_a_process_pinned_to_one_core_gets_one_device():
    """`parallel.use_host_devices` counts the cores the process may run on, not the machine's: a
    process pinned to one core (taskset) gets one XLA device, not one per core of the machine
    all sharing that core."""
    probe = ("from marl_cluster import parallel; parallel.use_host_devices(); import jax; "
             "print(jax.local_device_count())")
    env = _env()
    core = min(os.sched_getaffinity(0))
    pinned = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, env=env, capture_output=True, text=True,
                            timeout=120, preexec_fn=lambda: os.sched_setaffinity(0, {core}))
    assert pinned.returncode == 0, pinned.stderr[-2000:]
    assert pinned.stdout.split()[-1] == "1"
    free = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=120)
    assert free.stdout.split()[-1] == str(len(os.sched_getaffinity(0)))


@pytest.mark.slow  # two tiny JAX processes that stop before compiling (~30 s on 2 cores)
def test_processes_given_different_run_directories_fail_clearly_instead_of_hanging(tmp_path):
    """Orbax's checkpoints wait for every process's part in one shared directory, so two processes
    given different --out used to wait for each other for good at the first checkpoint. Now both
    exit 2 at the start with one line that says so."""
    port = _free_port()
    procs = []
    for pid in (0, 1):
        args = ["skirmish", "--preset", "smoke", "--battles", "8", "--total-steps", "64", "--updates-per-chunk", "1",
                "--set", "n_steps=4", "--set", "n_minibatches=2", "--eval-episodes", "2", "--no-gif",
                "--out", str(tmp_path / f"run{pid}"), "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                "--process-id", str(pid), "--dist-timeout", "30"]
        procs.append(subprocess.Popen([sys.executable, "-m", "experiments.run", *args], env=_env(), cwd=ROOT,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 2, err[-2000:]
        assert "do not share one run directory" in err.strip().splitlines()[-1]
    assert not os.path.exists(tmp_path / "run0" / "checkpoints" / "latest")


SHARDED_PROBE = """
import dataclasses, json, sys
from marl_cluster import parallel
parallel.use_host_devices(2)
import jax, numpy as np
from marl_cluster.agents import train
from marl_cluster.env import default_train_config
BUDGET = parallel.PAIR_BUDGET
out = {}
for name, m, kw, extra in (("units_buffer", "skirmish", {}, {"buffer": "units"}),
                           ("kmeans_learned", "crossfire", {"decomposition": "kmeans_learned", "k": 2}, {}),
                           ("two_seeds", "skirmish", {}, {"n_seeds": 2}),
                           ("cache_chunks", "skirmish", {}, {"n_seeds": 2})):
    cfg = default_train_config(m, "smoke", n_battles=8, **kw)
    cfg = dataclasses.replace(cfg, n_steps=4, n_minibatches=2, n_epochs=2, total_steps=96, seed=3, **extra)
    params = {}
    # a pair budget small enough that each device steps its battles 2 at a time (train.step_battles
    # under shard_map on 2 devices), as armies past ~110 units do by themselves
    sc = train.make_parts(cfg).env.scenario
    parallel.PAIR_BUDGET = 2 * (sc.n_allies + sc.n_enemies) ** 2 if name == "cache_chunks" else BUDGET
    for nd in (1, 2):
        c = train.compile_trainer(train.make_train(cfg), jax.devices()[:nd])
        s = c.init()
        for _ in range(2):
            s, _ = c.update(s)
        params[nd] = [np.asarray(a) for a in jax.tree_util.tree_leaves(s.params)]
    out[name] = max(float(np.abs(a - b).max()) for a, b in zip(params[1], params[2]))
print(json.dumps(out))
"""


@pytest.mark.slow  # four small trainers compiled twice each, in a 2-device process: ~3 min on 2 cores
def test_the_sharded_gradient_equals_one_device_for_each_path():
    """`train.sharded_gradient` (2 devices) against the plain gradient (1 device), two updates each:
    the unit buffer (its mask read without re-rasterising), the learned clustering's extra agent
    column, two vmapped seeds, and two seeds whose rollout steps each device's battles in chunks.
    The categorical heads make the loss exact, so only the reduction order differs."""
    import json

    r = subprocess.run([sys.executable, "-c", SHARDED_PROBE], env=_env(), cwd=ROOT, capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    diffs = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(diffs) == {"units_buffer", "kmeans_learned", "two_seeds", "cache_chunks"}
    assert all(d < 1e-5 for d in diffs.values()), diffs
