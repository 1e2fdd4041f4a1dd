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


def test_the_window_drops_chunks_it_no_longer_needs():
    w = WinWindow(n_seeds=1, min_episodes=100)
    w.add(rows((0, 60)))
    w.add(rows((30, 60)))  # the last chunk alone holds 60 < 100 episodes, so both are kept
    np.testing.assert_allclose(w.rates(), [30 / 120])
    w.add(rows((50, 50)))  # the last two chunks hold 110 >= 100, so the first is dropped
    np.testing.assert_allclose(w.rates(), [80 / 110])
    w.add(rows((200, 256)))  # one big chunk is a window by itself, as in a 256-battle run
    np.testing.assert_allclose(w.rates(), [200 / 256])
