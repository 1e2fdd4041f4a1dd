"""Issue 18's learning comparison across army sizes: one table and one figure from the kept runs.

For each size N (allies a side) the K-means k = 4 and independent seeds of flat at that size, each a
kept `experiments.run` directory read with `comparison.seed_row` (the same episodes to an 80 %
training window, censored where a seed never got there, as every comparison page here):

    N = 15   docs/results/i18/thin15/flat        flat's own geometry, the armies thinned
    N = 45   docs/results/i14/flat               issue 14's comparison (K-means budget 3M, all stopped by 778k)
    N = 90   docs/results/i18/flat_x1.41421      flat scaled with the army
    N = 180  docs/results/i18/flat_x2

    python docs/results/i18/learning_vs_n.py     # writes learning_vs_n.md and learning_vs_n.png here

A size or decomposition with no kept run yet is left out of both. Censored seeds enter the means at
their lower bound (the cells say how many), as on the comparison pages, whose cells these are.
"""

from __future__ import annotations

import os
import sys

from marl_cluster import comparison, metrics, runs

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))  # docs/
SIZES = {15: "results/i18/thin15/flat", 45: "results/i14/flat", 90: "results/i18/flat_x1.41421",
         180: "results/i18/flat_x2"}
CONFIGS = {"kmeans_k4": "K-means k = 4", "independent": "independent"}


def rows_by_size() -> dict[int, dict[str, list[dict]]]:
    """{N: {config: [seed rows]}} for the configurations in CONFIGS that have kept runs."""
    out: dict[int, dict[str, list[dict]]] = {}
    for n, rel in SIZES.items():
        d = os.path.join(ROOT, rel)
        if not os.path.isdir(d):
            continue
        dirs = [os.path.join(d, r) for r in sorted(os.listdir(d))
                if comparison.config_name(r) in CONFIGS and os.path.isfile(os.path.join(d, r, "eval.json"))]
        if dirs:
            out[n] = comparison.group([{**comparison.seed_row(r), "last_window": last_window(r)} for r in dirs])
    return out


def last_window(run_dir: str) -> float:
    """The run's training win rate over its latest >= 100 episodes at its end (seed 0)."""
    rows = metrics.over_last_episodes(runs.read_metrics(run_dir))
    return float(rows[-1]["win_rate"])


def table(data: dict[int, dict[str, list[dict]]]) -> str:
    head = ("| N a side | decomposition | seeds | reached 80 % | episodes to 80 %, mean ± SD | "
            "independent ÷ K-means (bootstrap 95 %) | by the mode, of 1,000, per seed | "
            "last training window, per seed |\n"
            "|---|---|---|---|---|---|---|---|\n")
    lines = []
    for n, groups in data.items():
        for cfg, label in CONFIGS.items():
            rows = groups.get(cfg)
            if not rows:
                continue
            # the comparison pages' cells: the ratio sits on K-means' row, the independent agent's
            # mean episodes over K-means'
            ref = groups.get("independent") if cfg == "kmeans_k4" else None
            mean, ratio = comparison._mean_and_ratio([x["to80"] for x in rows],
                                                     [x["to80"] for x in ref] if ref else None,
                                                     comparison._episodes)
            modes = " / ".join(f"{x['mode']:.3f}" for x in sorted(rows, key=lambda x: x["seed"]))
            last = " / ".join(f"{x['last_window']:.2f}" for x in sorted(rows, key=lambda x: x["seed"]))
            lines.append(f"| {n} | {label} | {len(rows)} | {sum(not x['to80'].censored for x in rows)} | "
                         f"{mean} | {ratio} | {modes} | {last} |")
    return head + "\n".join(lines) + "\n"


def figure(data: dict[int, dict[str, list[dict]]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4))
    colours = {"kmeans_k4": "#1f77b4", "independent": "#d62728"}
    for cfg, label in CONFIGS.items():
        first = True
        for n, groups in data.items():
            seeds = groups.get(cfg, [])
            for i, r in enumerate(seeds):
                # seeds side by side, K-means left of independent
                x = n * (1.0 + 0.025 * (i - (len(seeds) - 1) / 2)) * (0.95 if cfg == "kmeans_k4" else 1.05)
                c = r["to80"]
                ax.scatter([x], [c.value], marker="^" if c.censored else "o", s=36,
                           facecolors="none" if c.censored else colours[cfg], edgecolors=colours[cfg],
                           label=label if first else None)
                bx.scatter([x], [r["mode"]], marker="o", s=30, color=colours[cfg], label=label if first else None)
                first = False
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("allies a side, N")
    ax.set_ylabel("training episodes to an 80 % window")
    ax.set_title("open triangles: never reached (a lower bound)", fontsize=9)
    ax.set_yticks([2000, 3000, 5000, 7000, 10000])
    ax.set_yticklabels(["2,000", "3,000", "5,000", "7,000", "10,000"])
    bx.set_xscale("log")
    bx.set_ylim(-0.03, 1.03)
    bx.axhline(0.8, ls=":", color="grey", lw=1)
    bx.set_xlabel("allies a side, N")
    bx.set_ylabel("final policy by the mode, wins of 1,000")
    for a in (ax, bx):
        a.set_xticks(list(data))
        a.set_xticklabels([str(n) for n in data])
        a.minorticks_off()  # after the log scales, so that only the ticks set here are drawn
        a.legend(fontsize=8)
    fig.suptitle("flat at each army size, 1M-decision budget (45: issue 14's runs)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> int:
    data = rows_by_size()
    if not data:
        print("no kept runs found under " + ", ".join(SIZES.values()), file=sys.stderr)
        return 1
    text = ("# Flat at each army size: episodes to 80 %, K-means k = 4 against independent\n\n"
            "Written by `python docs/results/i18/learning_vs_n.py` from the kept runs; each size's own page "
            "(`experiments.compare`) has the per-seed rows.\n\n" + table(data))
    with open(os.path.join(HERE, "learning_vs_n.md"), "w") as f:
        f.write(text)
    figure(data, os.path.join(HERE, "learning_vs_n.png"))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
