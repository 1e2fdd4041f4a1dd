"""The stop rule's check (`evaluation.reaches_win_rate`) and evaluations spread over devices.

The check plays its battles 100 at a time and ends once it cannot pass: its answer must be the one
all its battles would give, on any sequence of outcomes. An evaluation over 2 CPU devices must
give exactly the outcomes and returns of one device, sampled actions included (the random bits do
not depend on the sharding)."""

from __future__ import annotations

import os
import subprocess
import sys
import types

import numpy as np
import pytest

from marl_cluster import evaluation
from marl_cluster.sim.types import LOSS, TIMEOUT, WIN

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _scripted_check(monkeypatch, outcomes: np.ndarray):
    """Make the check's player hand out `outcomes` batch after batch; returns the calls' log."""
    calls = []

    def player(trainer, batch, deterministic):
        assert deterministic  # the check is of the deterministic policy

        def play(variables, key):
            start = sum(calls)
            calls.append(batch)
            return {"outcome": outcomes[start:start + batch]}

        return play

    monkeypatch.setattr(evaluation, "_player", player)
    monkeypatch.setattr(evaluation, "seed_variables", lambda state, s: {})
    return calls


CFG = types.SimpleNamespace(seed=0)


@pytest.mark.parametrize("wins, reached, played", [
    (500, True, 500),
    (450, True, 500),  # exactly 0.9 passes, as `rate >= target` did
    (449, False, 500),  # one short: only the last battle can tell
    (0, False, 100),  # 0 of 100: 400 left cannot make 450
])
def test_hand_made_outcomes(monkeypatch, wins, reached, played):
    out = np.full(500, LOSS)
    out[:wins] = WIN
    calls = _scripted_check(monkeypatch, out)
    got = evaluation.reaches_win_rate(None, None, CFG, 500, 0.9)
    assert got["reached"] is reached and got["episodes"] == played and sum(calls) == played
    assert got["win_rate"] == pytest.approx(min(wins, played) / played)


def test_the_early_end_never_changes_the_answer(monkeypatch):
    """Random outcome sequences around the threshold: the check's answer equals the full count's,
    and it never plays a batch after its answer is known."""
    rng = np.random.default_rng(0)
    ended_early = 0
    for trial in range(200):
        p = rng.uniform(0.8, 0.97)
        out = np.where(rng.random(500) < p, WIN, rng.choice([LOSS, TIMEOUT], 500))
        calls = _scripted_check(monkeypatch, out)
        got = evaluation.reaches_win_rate(None, None, CFG, 500, 0.9)
        assert got["reached"] == ((out == WIN).mean() >= 0.9), trial
        n = got["episodes"]
        assert sum(calls) == n and n % 100 == 0
        assert got["win_rate"] == pytest.approx((out[:n] == WIN).mean())
        if n < 500:
            ended_early += 1
            before = n - 100  # the answer was still open after the previous batch
            assert ((out[:before] == WIN).sum() + 500 - before) / 500 >= 0.9
    assert ended_early > 20  # the early end is exercised


SHARDED = """
import sys
from marl_cluster import parallel
parallel.use_host_devices(2)
import jax, numpy as np
from marl_cluster.agents import train
from marl_cluster.env import default_train_config
from marl_cluster.evaluation import eval_devices, make_evaluate
tr = train.make_train(default_train_config("skirmish", "smoke", n_battles=8, k=2))
ts = jax.jit(tr.init)(jax.random.PRNGKey(0))
variables = {"params": ts.params}
assert len(eval_devices(8)) == 2 and len(eval_devices(7)) == 1
for det in (True, False):
    one = jax.device_get(make_evaluate(tr, 8, det, devices=jax.local_devices()[:1])(variables, jax.random.PRNGKey(3)))
    two = jax.device_get(make_evaluate(tr, 8, det, devices=jax.local_devices())(variables, jax.random.PRNGKey(3)))
    for k in one:
        np.testing.assert_array_equal(one[k], two[k], err_msg=f"{k}, deterministic={det}")
# the check itself on a real policy: with the target at 0 it plays every battle, the same ones as
# the evaluation of the same draw (one batch of 8 each)
from marl_cluster import evaluation
seeded = jax.tree_util.tree_map(lambda a: a[None], ts)
check = evaluation.reaches_win_rate(tr, seeded, tr.config, 8, 0.0, battles=5)
full = evaluation.evaluate_policy(tr, seeded, tr.config, 8, True, 0, battles=5)
assert check["reached"] and check["episodes"] == 8 and check["win_rate"] == full["win_rate"], (check, full)
print("ok")
"""


def test_an_evaluation_over_two_devices_equals_one_device():
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-c", SHARDED], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]
