"""Statistics over seeds for comparing decompositions (issue 14): episodes to a win rate with
censoring, bootstrap intervals for a ratio of two groups of seeds, sample SDs.

A seed that never reaches the target within its budget has no episodes-to-target; it enters at
the episodes it had (a lower bound on the true value), flagged as censored, so that a slow
decomposition is not made to look fast by dropping the seeds it never solved. Every result says
how many of its seeds are censored.

Pure NumPy: nothing here compiles, so the tests are hand-computed cases.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def sample_sd(values) -> float:
    """The sample standard deviation (ddof = 1) of the finite values; NaN with fewer than two."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    return float(v.std(ddof=1)) if v.size >= 2 else float("nan")


@dataclass(frozen=True)
class Censored:
    """One seed's episodes to the target: `value` episodes; `censored` if the seed never got there
    and `value` is the episodes it had when it stopped (a lower bound)."""

    value: float
    censored: bool


def censored_episodes(reached_at: float | None, episodes_total: float) -> Censored:
    """`reached_at`: the episodes at the first crossing (None or NaN if never); `episodes_total`:
    the seed's episodes at the end of its run."""
    if reached_at is None or not math.isfinite(reached_at):
        if not math.isfinite(episodes_total) or episodes_total <= 0:
            raise ValueError(f"censored_episodes: a seed that never reached the target needs its episodes so far, "
                             f"got {episodes_total!r}")
        return Censored(float(episodes_total), True)
    return Censored(float(reached_at), False)


@dataclass(frozen=True)
class Ratio:
    """mean(numerator) / mean(denominator) over seeds with a percentile bootstrap interval.

    Censored seeds enter at their lower bound, so: `lower_bound` when only numerator seeds are
    censored (the true ratio is at least this), `upper_bound` when only denominator seeds are, and
    `undetermined` when both sides have censored seeds (the bias has no known sign)."""

    point: float
    lo: float
    hi: float
    n_num: int
    n_den: int
    censored_num: int
    censored_den: int

    @property
    def lower_bound(self) -> bool:
        return self.censored_num > 0 and self.censored_den == 0

    @property
    def upper_bound(self) -> bool:
        return self.censored_den > 0 and self.censored_num == 0

    @property
    def undetermined(self) -> bool:
        return self.censored_num > 0 and self.censored_den > 0

    def text(self, digits: int = 2) -> str:
        """e.g. '2.10 (95 % interval 1.45-3.02; 1 of 5 numerator seeds censored: a lower bound)'."""
        f = f"{{:.{digits}f}}"
        if self.n_num == 1 and self.n_den == 1:  # nothing to resample: a zero-width interval would read as certainty
            s = f"{f.format(self.point)} (one seed on each side: no interval"
        else:
            s = f"{f.format(self.point)} (95 % interval {f.format(self.lo)}–{f.format(self.hi)}"
            for side, n in (("numerator", self.n_num), ("denominator", self.n_den)):
                if n == 1:
                    s += f", over the other side's seeds only (one {side} seed)"
        notes = []
        if self.censored_num:
            notes.append(f"{self.censored_num} of {self.n_num} numerator seeds censored")
        if self.censored_den:
            notes.append(f"{self.censored_den} of {self.n_den} denominator seeds censored")
        if notes:
            kind = ("a lower bound" if self.lower_bound else "an upper bound" if self.upper_bound
                    else "bias of unknown sign")
            s += "; " + ", ".join(notes) + ": " + kind
        return s + ")"


def bootstrap_ratio(num: list[Censored], den: list[Censored], n_boot: int = 10_000, seed: int = 0,
                    level: float = 0.95) -> Ratio:
    """The ratio of mean episodes, numerator seeds over denominator seeds (e.g. independent over
    K-means), with a percentile bootstrap interval that resamples the seeds of each side with
    replacement, independently. Censored seeds enter at their lower bound."""
    if not num or not den:
        raise ValueError(f"bootstrap_ratio needs at least one seed on each side, got {len(num)} and {len(den)}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"bootstrap_ratio: level must lie in (0, 1), got {level}")
    a = np.asarray([c.value for c in num], float)
    b = np.asarray([c.value for c in den], float)
    if (b <= 0).any():
        raise ValueError(f"bootstrap_ratio: denominator episodes must be positive, got {b.tolist()}")
    rng = np.random.default_rng(seed)
    ia = rng.integers(0, a.size, (n_boot, a.size))
    ib = rng.integers(0, b.size, (n_boot, b.size))
    boots = a[ia].mean(1) / b[ib].mean(1)
    tail = (1.0 - level) / 2.0
    lo, hi = np.quantile(boots, [tail, 1.0 - tail])
    return Ratio(point=float(a.mean() / b.mean()), lo=float(lo), hi=float(hi), n_num=a.size, n_den=b.size,
                 censored_num=sum(c.censored for c in num), censored_den=sum(c.censored for c in den))


def on_common_grid(xs: list[np.ndarray], ys: list[np.ndarray], points: int = 50):
    """Seeds' curves (x increasing) interpolated onto one grid of x over the range every seed
    covers: (grid [P], values [S, P]). Used to draw the mean over seeds against episodes, where
    each seed's chunks end at different episode counts."""
    if not xs:
        raise ValueError("on_common_grid needs at least one curve")
    lo = max(float(x[0]) for x in xs)
    hi = min(float(x[-1]) for x in xs)
    if hi < lo:
        return np.empty(0), np.empty((len(xs), 0))
    grid = np.linspace(lo, hi, points) if hi > lo else np.asarray([lo])
    return grid, np.stack([np.interp(grid, x, y) for x, y in zip(xs, ys)])
