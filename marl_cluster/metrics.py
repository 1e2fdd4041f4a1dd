"""Training metrics on the host: chunk rows, the CSV (resume-safe), TensorBoard and Figure 3."""

from __future__ import annotations

import csv
import os
import warnings

import numpy as np

COLUMNS = [
    "seed", "update", "env_steps", "wall_s", "steps_per_s", "episodes", "win_rate", "loss_rate",
    "timeout_rate", "mean_return", "mean_length", "mean_reward", "policy_loss", "value_loss", "entropy",
    "clip_frac", "grad_norm",
]


def chunk_rows(metrics, update: int, env_steps: int, wall_s: float, steps_per_s: float) -> list[dict]:
    """One row per seed from a chunk's `UpdateMetrics` with leaves [S, M] (seeds, updates).

    Rates and means are over the episodes that ended during the chunk (with thousands of battles
    that is well over the paper's window of 100 episodes)."""
    m = {k: np.asarray(v) for k, v in metrics.__dict__.items()}
    rows = []
    for s in range(m["episodes"].shape[0]):
        eps = float(m["episodes"][s].sum())
        n = max(eps, 1.0)
        rows.append({
            "seed": s,
            "update": update,
            "env_steps": env_steps,
            "wall_s": round(wall_s, 3),
            "steps_per_s": round(steps_per_s, 1),
            "episodes": int(eps),
            "win_rate": float(m["wins"][s].sum()) / n if eps else float("nan"),
            "loss_rate": float(m["losses"][s].sum()) / n if eps else float("nan"),
            "timeout_rate": float(m["timeouts"][s].sum()) / n if eps else float("nan"),
            "mean_return": float(m["return_sum"][s].sum()) / n if eps else float("nan"),
            "mean_length": float(m["length_sum"][s].sum()) / n if eps else float("nan"),
            **{k: float(m[k][s].mean()) for k in
               ("mean_reward", "policy_loss", "value_loss", "entropy", "clip_frac", "grad_norm")},
        })
    return rows


class MetricsCSV:
    """`metrics.csv` in a run directory. On resume, rows past the checkpoint's update are dropped
    so that no row is duplicated or lost."""

    def __init__(self, path: str, resume_update: int | None = None):
        self.path = path
        if resume_update is None or not os.path.exists(path):
            with open(path, "w", newline="") as f:
                csv.DictWriter(f, COLUMNS).writeheader()
            return
        with open(path, newline="") as f:
            kept = [r for r in csv.DictReader(f) if int(r["update"]) <= resume_update]
        tmp = path + ".tmp"
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, COLUMNS)
            w.writeheader()
            w.writerows(kept)
        os.replace(tmp, path)

    def write(self, rows: list[dict]) -> None:
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, COLUMNS).writerows(rows)
            f.flush()
            os.fsync(f.fileno())


def read_csv(path: str) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


class TensorBoard:
    """Scalars under namespaced keys (`train/win_rate`, ...) for seed 0; a no-op if tensorboardX
    is missing."""

    def __init__(self, log_dir: str):
        try:
            from tensorboardX import SummaryWriter
        except ImportError:  # pragma: no cover - tensorboardX is a dependency
            self.writer = None
            return
        self.writer = SummaryWriter(log_dir)

    def write(self, rows: list[dict]) -> None:
        if self.writer is None:
            return
        for r in rows:
            if r["seed"] != 0:
                continue
            for k in COLUMNS[4:]:
                if np.isfinite(r[k]):
                    self.writer.add_scalar(f"train/{k}", r[k], int(r["env_steps"]))
        self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def plot_curves(rows: list[dict], path: str, title: str = "") -> None:
    """The paper's Figure 3 for one run: episode return and win rate against environment steps,
    the mean over seeds with the min-max spread shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = sorted({int(r["seed"]) for r in rows})
    steps = sorted({int(r["env_steps"]) for r in rows})
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, key, label in ((axes[0], "mean_return", "episode return"), (axes[1], "win_rate", "win rate")):
        grid = np.full((len(seeds), len(steps)), np.nan)
        for r in rows:
            grid[seeds.index(int(r["seed"])), steps.index(int(r["env_steps"]))] = r[key]
        with warnings.catch_warnings():  # chunks in which no episode ended are NaN gaps
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(grid, 0)
            lo, hi = np.nanmin(grid, 0), np.nanmax(grid, 0)
        ok = np.isfinite(mean)  # chunks in which no episode ended have no rate to plot
        x = np.asarray(steps)[ok]
        ax.plot(x, mean[ok], "o-", ms=3, color="#1f77b4")
        if len(seeds) > 1:
            ax.fill_between(x, lo[ok], hi[ok], color="#1f77b4", alpha=0.25)
        ax.set_xlabel("environment steps (decisions)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[1].set_ylim(-0.02, 1.02)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
