"""metrics.WinWindow: the win rate that "best" and "solved" are judged on."""

from __future__ import annotations

import numpy as np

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
