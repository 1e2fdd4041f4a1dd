"""Spawn formations: static NumPy slot layouts, computed once when a scenario is built."""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class Block:
    """A rectangular block `cols` units deep (along x), filled row by row from the top (high y)."""

    center: tuple[float, float]
    cols: int = 5
    spacing: float = 1.6

    def slots(self, n: int) -> np.ndarray:
        """[n, 2] unit centres; index order is top row first, so index ranges are y bands."""
        rows = math.ceil(n / self.cols)
        i = np.arange(n)
        col, row = i % self.cols, i // self.cols
        x = self.center[0] + (col - (self.cols - 1) / 2) * self.spacing
        y = self.center[1] + ((rows - 1) / 2 - row) * self.spacing
        return np.stack([x, y], axis=1).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class Arc:
    """A concave arc of `rows` ranks around `center` between two angles (degrees, 0 = +x)."""

    center: tuple[float, float]
    radius: float
    start_deg: float
    end_deg: float
    rows: int = 2
    row_gap: float = 1.6

    def slots(self, n: int) -> np.ndarray:
        """[n, 2] unit centres, ordered by angle (start to end), ranks interleaved."""
        per_row = math.ceil(n / self.rows)
        i = np.arange(n)
        k, row = i // self.rows, i % self.rows
        frac = (k + 0.5 * (row % 2)) / max(per_row - 0.5, 1)
        ang = np.deg2rad(self.start_deg + (self.end_deg - self.start_deg) * np.clip(frac, 0, 1))
        r = self.radius + row * self.row_gap
        x = self.center[0] + r * np.cos(ang)
        y = self.center[1] + r * np.sin(ang)
        return np.stack([x, y], axis=1).astype(np.float32)


Formation = Block | Arc


def min_gap(slots: np.ndarray) -> float:
    """Smallest centre-to-centre distance between two slots (inf for fewer than two)."""
    if len(slots) < 2:
        return math.inf
    d = np.linalg.norm(slots[:, None, :] - slots[None, :, :], axis=-1)
    d[np.diag_indices(len(slots))] = np.inf
    return float(d.min())
