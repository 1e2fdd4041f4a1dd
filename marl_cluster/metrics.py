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


def choice_columns(type_weights) -> list[str]:
    """The metrics.csv columns of a run whose policy picks its clustering's type weight
    (`kmeans_learned`, `EnvConfig.learned_type_weights`): one per weight, e.g. `type_weight_2.5`;
    none for `()`. Named as eval.json's `type_weight_choices` keys are."""
    return [f"type_weight_{w:g}" for w in type_weights]


def chunk_rows(metrics, update: int, env_steps: int, wall_s: float, steps_per_s: float,
               type_weights=()) -> list[dict]:
    """One row per seed from a chunk's `UpdateMetrics` with leaves [S, M] (seeds, updates).

    Rates and means are over the episodes that ended during the chunk (with thousands of battles
    that is well over the paper's window of 100 episodes). With `type_weights` (the run's
    `learned_type_weights`, kmeans_learned) each row also holds the share of the chunk's decisions
    that picked each weight (`choice_columns`)."""
    m = {k: np.asarray(v) for k, v in metrics.__dict__.items()}
    picks = choice_columns(type_weights)
    if picks and m["choices"].shape[-1] != len(picks):
        raise ValueError(f"{len(picks)} type weights given for metrics that count {m['choices'].shape[-1]} choices")
    rows = []
    for s in range(m["episodes"].shape[0]):
        eps = float(m["episodes"][s].sum())
        n = max(eps, 1.0)
        counts = m["choices"][s].sum(0) if picks else np.zeros(0)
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
            **{c: float(v) / max(float(counts.sum()), 1.0) for c, v in zip(picks, counts)},
        })
    return rows


EPISODE_KEYS = ("win_rate", "loss_rate", "timeout_rate", "mean_return", "mean_length")
WINDOW = 100  # episodes: the paper reports win rate and return over each run's last 100 episodes


class WinWindow:
    """Each seed's episode statistics (win rate, return, ...) over its most recent episodes.

    A chunk of a small run can end one or two episodes per seed (64 battles whose episodes all time
    out together), so a single chunk's win rate can read 1.00 off one lucky episode. The window
    keeps the fewest latest chunks that together hold at least `min_episodes` episodes per seed
    (the paper's window: the last 100 episodes) and pools them. A run with hundreds of battles per
    chunk is judged on its last chunk alone.
    """

    def __init__(self, n_seeds: int, min_episodes: int = WINDOW):
        self.min_episodes = min_episodes
        # per seed, per kept chunk: (episodes, {key: sum over the chunk's episodes})
        self.chunks: list[list[tuple[float, dict]]] = [[] for _ in range(n_seeds)]

    def add(self, rows: list[dict]) -> None:
        """One chunk's `chunk_rows` (one row per seed)."""
        for r in rows:
            eps = float(r["episodes"])
            if eps <= 0:
                continue
            kept = self.chunks[int(r["seed"])]
            kept.append((eps, {k: float(r[k]) * eps for k in EPISODE_KEYS if k in r}))
            while len(kept) > 1 and sum(e for e, _ in kept[1:]) >= self.min_episodes:
                kept.pop(0)

    def rates(self, key: str = "win_rate") -> np.ndarray:
        """[S] `key` per seed over its window (nan for a seed with no finished episode yet)."""
        out = []
        for kept in self.chunks:
            eps = sum(e for e, _ in kept)
            out.append(sum(sums[key] for _, sums in kept) / eps if eps else float("nan"))
        return np.array(out)

    def full(self) -> np.ndarray:
        """[S] bool: whether each seed's window holds `min_episodes` episodes. Before that the rates
        are over every episode so far (three lucky episodes read 1.00), which is fine to plot but
        not to call a run solved or a checkpoint the best on."""
        return np.array([sum(e for e, _ in kept) >= self.min_episodes for kept in self.chunks])

    def mean(self, key: str = "win_rate") -> float:
        """The seeds' mean of `key`; nan until every seed has finished an episode."""
        r = self.rates(key)
        return float(r.mean()) if np.isfinite(r).all() else float("nan")


def over_last_episodes(rows: list[dict], min_episodes: int = WINDOW) -> list[dict]:
    """Metric rows (any seeds, any order) with their `EPISODE_KEYS` replaced by each seed's
    statistics over its latest >= `min_episodes` episodes at that point (`WinWindow`), and
    `window_full` (`WinWindow.full`), sorted by seed and steps. What the sweep summaries and the
    learning curves report."""
    out = []
    for seed in sorted({int(r["seed"]) for r in rows}):
        window = WinWindow(1, min_episodes)
        for r in sorted((r for r in rows if int(r["seed"]) == seed), key=lambda r: r["env_steps"]):
            window.add([{**r, "seed": 0}])
            out.append({**r, **{k: float(window.rates(k)[0]) for k in EPISODE_KEYS if k in r},
                        "window_full": bool(window.full()[0])})
    return out


# mode_checks.csv (experiments.run --mode-check-every): each seed's policy by the mode of its
# actions over a fixed set of fresh battles every few chunks, with the training episodes it had had
MODE_CHECK_COLUMNS = ["seed", "update", "env_steps", "train_episodes", "battles", "win_rate"]


class MetricsCSV:
    """`metrics.csv` (or another per-update CSV with `columns`) in a run directory. On resume, rows
    past the checkpoint's update are dropped so that no row is duplicated or lost."""

    def __init__(self, path: str, resume_update: int | None = None, columns=COLUMNS):
        self.path, self.columns = path, list(columns)
        if resume_update is None or not os.path.exists(path):
            with open(path, "w", newline="") as f:
                csv.DictWriter(f, self.columns).writeheader()
            return
        # a ValueError naming the file and line if it is garbled; a file from before the choice
        # columns existed goes on with its own header (the new columns are not in its old rows)
        is_metrics = self.columns[:len(COLUMNS)] == COLUMNS  # metrics.csv, with or without choice columns
        read_csv(path, COLUMNS if is_metrics else self.columns)
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            # the rows as written, so that a resumed run's file is the uninterrupted one's
            kept = [r for r in reader if float(r["update"]) <= resume_update]
            if set(reader.fieldnames or ()) < set(self.columns) and is_metrics:
                self.columns = list(reader.fieldnames)
        tmp = path + ".tmp"
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, self.columns)
            w.writeheader()
            w.writerows(kept)
        os.replace(tmp, path)

    def write(self, rows: list[dict]) -> None:
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, self.columns, extrasaction="ignore").writerows(rows)
            f.flush()
            os.fsync(f.fileno())


def read_csv(path: str, columns=COLUMNS) -> list[dict]:
    """The rows of a metrics.csv (`columns`, every value a float; `MODE_CHECK_COLUMNS` for a
    mode_checks.csv); a ValueError naming the file, the line and the column if it is not such a file."""
    required = ("seed", "update", "env_steps", "episodes", "win_rate") if columns is COLUMNS else tuple(columns)
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            header = reader.fieldnames or []
            missing = [c for c in required if c not in header]
            if missing:
                raise ValueError(f"{path} is not a metrics file: its header lacks {', '.join(missing)} "
                                 f"(expected the columns {', '.join(columns)})")
            rows = []
            for r in reader:
                row = {}
                for k, v in r.items():
                    if k is None or v is None:
                        raise ValueError(f"{path}, line {reader.line_num}: {len(header)} columns expected")
                    try:
                        row[k] = float(v)
                    except ValueError:
                        raise ValueError(f"{path}, line {reader.line_num}: {k} is {v!r}, not a number") from None
                rows.append(row)
            return rows
    except (UnicodeDecodeError, csv.Error) as e:
        raise ValueError(f"{path} is not a metrics file: {e}") from None


class TensorBoard:
    """Scalars under namespaced keys (`train/win_rate`, ...) for seed 0: every column of `columns`
    after the first four (seed, update, env_steps, wall_s), as metrics.csv has them; a no-op if
    tensorboardX is missing."""

    def __init__(self, log_dir: str, columns=COLUMNS):
        self.keys = list(columns)[4:]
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
            for k in self.keys:
                if np.isfinite(r[k]):
                    self.writer.add_scalar(f"train/{k}", r[k], int(r["env_steps"]))
        self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def seed_band(rows: list[dict], key: str):
    """(steps, mean) of `key` over seeds per chunk, keeping only chunks where some seed has a
    finite value (chunks in which no episode ended have no rate)."""
    seeds = sorted({int(r["seed"]) for r in rows})
    steps = sorted({int(r["env_steps"]) for r in rows})
    grid = np.full((len(seeds), len(steps)), np.nan)
    for r in rows:
        grid[seeds.index(int(r["seed"])), steps.index(int(r["env_steps"]))] = r[key]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(grid, 0)
    ok = np.isfinite(mean)
    return np.asarray(steps)[ok], mean[ok]


def seed_curves(rows: list[dict], key: str, x: str = "env_steps") -> list[tuple[np.ndarray, np.ndarray]]:
    """Each seed's (x, `key`) over its chunks with a finite `key`, in order; `x` is "env_steps"
    (decisions) or "episodes" (the seed's episodes finished so far, counted from every chunk, the
    paper's axis)."""
    if x not in ("env_steps", "episodes"):
        raise ValueError(f"seed_curves: x must be 'env_steps' or 'episodes', got {x!r}")
    out = []
    for seed in sorted({int(r["seed"]) for r in rows}):
        mine = sorted((r for r in rows if int(r["seed"]) == seed), key=lambda r: r["env_steps"])
        xs = np.cumsum([float(r["episodes"]) for r in mine]) if x == "episodes" else \
            np.asarray([float(r["env_steps"]) for r in mine])
        ys = np.asarray([float(r[key]) for r in mine])
        ok = np.isfinite(ys)
        out.append((xs[ok], ys[ok]))
    return out


def plot_curves(curves: dict[str, list[dict]], path: str, title: str = "",
                win_lines: dict[str, float] | None = None, x: str = "env_steps") -> None:
    """The paper's Figure 3: episode return and win rate for each labelled run (`curves`: label ->
    metric rows), one thin line per seed under the mean over seeds, against decisions
    (`x="env_steps"`) or episodes (`x="episodes"`). Against episodes the seeds' chunks end at
    different counts, so the mean is taken on a common grid over the range all seeds cover
    (`stats.on_common_grid`). `win_lines` adds labelled horizontal win rates (e.g. the scripted
    armies). A band from the seeds' min to max would follow no actual seed, hence the lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from marl_cluster.stats import on_common_grid

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for i, (label, rows) in enumerate(curves.items()):
        color = plt.cm.tab10(i % 10)
        for ax, key in ((axes[0], "mean_return"), (axes[1], "win_rate")):
            per_seed = [(a, b) for a, b in seed_curves(rows, key, x) if a.size]
            if not per_seed:
                continue
            if len(per_seed) == 1:
                ax.plot(*per_seed[0], "o-", ms=3, color=color, label=label)
                continue
            for a, b in per_seed:
                ax.plot(a, b, "-", lw=0.7, alpha=0.45, color=color)
            if x == "env_steps":
                steps, mean = seed_band(rows, key)
            else:
                steps, values = on_common_grid([a for a, _ in per_seed], [b for _, b in per_seed])
                mean = values.mean(0)
            ax.plot(steps, mean, "-", lw=2, color=color, label=f"{label} (mean of {len(per_seed)} seeds)")
    for (name, rate), style in zip((win_lines or {}).items(), (":", "--", "-.")):
        axes[1].axhline(rate, color="k", ls=style, lw=1, label=name)
    axes[0].set_ylabel("episode return")
    axes[1].set_ylabel("win rate")
    axes[1].set_ylim(-0.02, 1.02)
    for ax in axes:
        ax.set_xlabel("episodes" if x == "episodes" else "environment steps (decisions)")
        ax.grid(alpha=0.3)
    if len(curves) > 1 or win_lines or any(len({int(r["seed"]) for r in rows}) > 1 for rows in curves.values()):
        axes[1].legend(fontsize=7, loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
