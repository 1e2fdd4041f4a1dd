"""Statistics over seeds (issue 14): hand-computed cases, no compiles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from marl_cluster import stats
from marl_cluster.stats import Censored


def test_sample_sd_is_ddof_1_over_finite_values():
    assert stats.sample_sd([1.0, 2.0, 3.0, 4.0]) == pytest.approx(math.sqrt(5.0 / 3.0))  # population: sqrt(1.25)
    assert stats.sample_sd([1.0, float("nan"), 3.0]) == pytest.approx(math.sqrt(2.0))
    assert math.isnan(stats.sample_sd([2.0]))
    assert math.isnan(stats.sample_sd([]))


def test_censored_episodes():
    assert stats.censored_episodes(1200.0, 5000.0) == Censored(1200.0, False)
    assert stats.censored_episodes(None, 5000.0) == Censored(5000.0, True)
    assert stats.censored_episodes(float("nan"), 4100.0) == Censored(4100.0, True)
    with pytest.raises(ValueError, match="episodes so far"):
        stats.censored_episodes(None, float("nan"))


def test_bootstrap_ratio_of_means():
    num = [Censored(v, False) for v in (2000.0, 2400.0, 2600.0)]  # mean 2333.3
    den = [Censored(v, False) for v in (1000.0, 1200.0)]  # mean 1100
    r = stats.bootstrap_ratio(num, den, n_boot=20_000, seed=1)
    assert r.point == pytest.approx(2333.333 / 1100.0, rel=1e-4)
    # every resample's ratio lies between min(num)/max(den) and max(num)/min(den)
    assert 2000.0 / 1200.0 - 1e-9 <= r.lo < r.point < r.hi <= 2600.0 / 1000.0 + 1e-9
    assert (r.censored_num, r.censored_den, r.n_num, r.n_den) == (0, 0, 3, 2)
    assert not (r.lower_bound or r.upper_bound or r.undetermined)
    assert r.text().startswith("2.12 (95 % interval ")
    # one seed on each side: no spread to resample
    one = stats.bootstrap_ratio([Censored(300.0, False)], [Censored(100.0, False)], n_boot=100)
    assert (one.point, one.lo, one.hi) == (3.0, 3.0, 3.0)
    assert one.text() == "3.00 (one seed on each side: no interval)"
    # one seed on one side: the interval is the other side's spread alone, and says so
    half = stats.bootstrap_ratio([Censored(3000.0, False)], den, n_boot=500)
    assert half.text().startswith("2.73 (95 % interval ") and half.text().endswith(
        ", over the other side's seeds only (one numerator seed))")
    assert ", over the other side's" not in r.text()
    # the same seeds give the same interval
    assert stats.bootstrap_ratio(num, den, n_boot=2000, seed=3) == stats.bootstrap_ratio(num, den, n_boot=2000, seed=3)


def test_censoring_says_which_bound():
    done, never = Censored(1000.0, False), Censored(9000.0, True)
    low = stats.bootstrap_ratio([done, never], [done], n_boot=500)
    assert low.lower_bound and not low.upper_bound and not low.undetermined
    assert "1 of 2 numerator seeds censored: a lower bound" in low.text()
    up = stats.bootstrap_ratio([done], [done, never], n_boot=500)
    assert up.upper_bound and "an upper bound" in up.text()
    both = stats.bootstrap_ratio([never], [never], n_boot=500)
    assert both.undetermined and "unknown sign" in both.text()


@pytest.mark.parametrize("num, den, level, message", [
    ([], [Censored(1.0, False)], 0.95, "at least one seed"),
    ([Censored(1.0, False)], [Censored(0.0, False)], 0.95, "positive"),
    ([Censored(1.0, False)], [Censored(1.0, False)], 1.0, "level"),
])
def test_bootstrap_ratio_refuses_bad_input(num, den, level, message):
    with pytest.raises(ValueError, match=message):
        stats.bootstrap_ratio(num, den, level=level)


def test_on_common_grid_interpolates_over_the_shared_range():
    xs = [np.array([0.0, 10.0, 20.0]), np.array([5.0, 15.0, 30.0])]
    ys = [np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 2.5])]
    grid, values = stats.on_common_grid(xs, ys, points=4)
    np.testing.assert_allclose(grid, [5.0, 10.0, 15.0, 20.0])
    np.testing.assert_allclose(values[0], [0.5, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(values[1], [0.0, 0.5, 1.0, 1.5])
    grid, values = stats.on_common_grid([np.array([0.0, 1.0]), np.array([2.0, 3.0])], [np.zeros(2)] * 2)
    assert grid.size == 0 and values.shape == (2, 0)
