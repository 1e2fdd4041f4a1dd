"""metrics.WinWindow: the win rate that "best" and "solved" are judged on."""

from __future__ import annotations

import os

import numpy as np
import pytest

from marl_cluster import metrics
from marl_cluster.metrics import WinWindow


def rows(*per_seed):
    return [{"seed": s, "episodes": e, "win_rate": (w / e if e else float("nan"))}
            for s, (w, e) in enumerate(per_seed)]


def test_a_lucky_sparse_chunk_does_not_read_as_solved():
    w = WinWindow(n_seeds=2, min_episodes=100)
    assert np.isnan(w.mean())  # no episode yet
    w.add(rows((0, 64), (0, 0)))
    assert np.isnan(w.mean())  # seed 1 has not finished an episode
    w.add(rows((1, 1), (2, 64)))
    # seed 0: 1 win in 65 episodes, not 1.00 off its last chunk's single episode
    np.testing.assert_allclose(w.rates(), [1 / 65, 2 / 64])
    np.testing.assert_allclose(w.mean(), (1 / 65 + 2 / 64) / 2)
    assert not w.full().any()  # 65 and 64 episodes: rates to plot, not yet to judge a run on
    w.add(rows((3, 3), (40, 40)))
    assert w.full().tolist() == [False, True]  # 68 and 104 episodes


def test_the_window_drops_chunks_it_no_longer_needs():
    w = WinWindow(n_seeds=1, min_episodes=100)
    w.add(rows((0, 60)))
    w.add(rows((30, 60)))  # the last chunk alone holds 60 < 100 episodes, so both are kept
    np.testing.assert_allclose(w.rates(), [30 / 120])
    w.add(rows((50, 50)))  # the last two chunks hold 110 >= 100, so the first is dropped
    np.testing.assert_allclose(w.rates(), [80 / 110])
    w.add(rows((200, 256)))  # one big chunk is a window by itself, as in a 256-battle run
    np.testing.assert_allclose(w.rates(), [200 / 256])


def test_the_window_pools_returns_and_serves_the_curves():
    from marl_cluster.metrics import over_last_episodes

    raw = [
        {"seed": 0, "env_steps": 10, "episodes": 0, "win_rate": float("nan"), "mean_return": float("nan")},
        {"seed": 0, "env_steps": 20, "episodes": 60, "win_rate": 0.0, "mean_return": -1.0},
        {"seed": 0, "env_steps": 30, "episodes": 60, "win_rate": 0.5, "mean_return": 1.0},
        {"seed": 1, "env_steps": 20, "episodes": 200, "win_rate": 1.0, "mean_return": 2.0},
    ]
    got = over_last_episodes(raw[::-1])  # any order in
    assert [(r["seed"], r["env_steps"]) for r in got] == [(0, 10), (0, 20), (0, 30), (1, 20)]
    assert np.isnan(got[0]["win_rate"])
    np.testing.assert_allclose([r["win_rate"] for r in got[1:]], [0.0, 0.25, 1.0])
    np.testing.assert_allclose([r["mean_return"] for r in got[1:]], [-1.0, 0.0, 2.0])
    assert [r["window_full"] for r in got] == [False, False, True, True]


def _two_seed_rows():
    nan = float("nan")
    cols = ("seed", "env_steps", "episodes", "win_rate", "mean_return")
    return [dict(zip(cols, v)) for v in [
        (0, 100, 40, 0.2, -1.0), (0, 200, 0, nan, nan), (0, 300, 60, 0.6, 0.5),
        (1, 100, 10, 0.0, -2.0), (1, 200, 30, 0.3, -1.0), (1, 300, 50, 0.9, 1.0),
    ]]


def test_seed_curves_against_steps_and_episodes():
    rows = _two_seed_rows()
    (x0, y0), (x1, y1) = metrics.seed_curves(rows, "win_rate")
    assert x0.tolist() == [100, 300] and y0.tolist() == [0.2, 0.6]  # the chunk without episodes is skipped
    assert x1.tolist() == [100, 200, 300]
    # episodes count every chunk's, the empty one's too (none): seed 0 has 40 then 100
    (e0, _), (e1, _) = metrics.seed_curves(rows, "win_rate", x="episodes")
    assert e0.tolist() == [40, 100] and e1.tolist() == [10, 40, 90]
    with pytest.raises(ValueError, match="x must be"):
        metrics.seed_curves(rows, "win_rate", x="wall_s")


@pytest.mark.parametrize("x", ["env_steps", "episodes"])
def test_plot_curves_draws_each_seed_and_the_mean(tmp_path, x):
    path = str(tmp_path / "curves.png")
    metrics.plot_curves({"kmeans": _two_seed_rows(), "one seed": [r for r in _two_seed_rows() if r["seed"] == 1]},
                        path, "t", {"scripted blob": 0.1}, x=x)
    assert os.path.getsize(path) > 10_000
