"""The run loop's NaN stop, through `experiments.run.main`: a chunk whose updates leave NaN in the
parameters stops the run with a one-line error, keeps the last good checkpoint and metrics, and the
run still evaluates that checkpoint and exits 1.

The NaN is planted in the parameters the second chunk starts from (a wrapper round the real
compiled trainer); the trainer's own finiteness check and the loop's handling are what is tested.
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import run
from marl_cluster.agents import train as train_mod

# 8 battles x 4 decisions = 32 steps an update, 2 updates a chunk: 192 steps are 3 chunks
TINY = ["skirmish", "--preset", "smoke", "--battles", "8", "--total-steps", "192", "--updates-per-chunk", "2",
        "--set", "n_steps=4", "--set", "n_minibatches=2", "--eval-episodes", "4", "--target-win-rate", "2",
        "--no-gif"]


@pytest.mark.slow  # ~1-2.5 min: a trainer and its evaluation compile
def test_nan_in_the_parameters_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch, capsys):
    real = train_mod.compile_trainer
    seen = []

    def compile_with_a_nan(trainer, devices):
        compiled = real(trainer, devices)

        def chunk(state):
            seen.append(int(np.max(np.asarray(state.update))))
            if len(seen) == 2:  # poison what chunk 2 (updates 3-4) starts from
                state = state.replace(params=jax.tree_util.tree_map(lambda x: x * jnp.nan, state.params))
            return compiled.chunk(state)

        return dataclasses.replace(compiled, chunk=chunk)

    monkeypatch.setattr(train_mod, "compile_trainer", compile_with_a_nan)
    out = str(tmp_path / "nan")
    assert run.main(TINY + ["--out", out]) == 1
    err = capsys.readouterr().err
    assert seen == [0, 2]  # chunk 3 never ran
    line = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(line) == 1 and "NaN or inf in the parameters of seed 0 during updates 3-4" in line[0], err
    assert "last good checkpoint is kept (update 2)" in line[0]
    assert "Traceback" not in err

    from marl_cluster import metrics
    from marl_cluster.checkpoint import RunCheckpoints

    assert [r["update"] for r in metrics.read_csv(os.path.join(out, "metrics.csv"))] == [2]
    ck = RunCheckpoints(out)
    try:
        assert ck.latest_step() == 2
        trainer = train_mod.make_train(_config(out))
        like = jax.eval_shape(jax.vmap(trainer.init), jax.random.split(jax.random.PRNGKey(0), 1))
        step, state = ck.restore_latest(like)
    finally:
        ck.close()
    assert step == 2
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(state.params))
    with open(os.path.join(out, "eval.json")) as f:
        ev = json.load(f)
    assert ev["stopped"] == "nan" and ev["update"] == 2
    assert np.isfinite(ev["mean_return"])  # the good parameters were evaluated, not the NaN ones


def _config(run_dir):
    from marl_cluster.config import train_config_from_dict

    with open(os.path.join(run_dir, "config.json")) as f:
        return train_config_from_dict(json.load(f))
