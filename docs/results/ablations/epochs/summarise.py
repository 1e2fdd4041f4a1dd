"""The two-epoch ablation's table (issue 15): per seed of each kept run, the decisions and episodes
to its first 80 % training window (the latest >= 100 episodes, as every summary here counts it),
the decisions to the first mode check of 80 %, and the final evaluation of 1,000 battles by the
mode and sampled; per run its stop, wall-clock and median decisions/s a chunk.

    python docs/results/ablations/epochs/summarise.py MAP    # reads docs/results/ablations/epochs/MAP_epochs{4,2}
"""

from __future__ import annotations

import json
import os
import statistics
import sys

from marl_cluster import metrics, summaries

HERE = os.path.dirname(os.path.abspath(__file__))
TARGET = summaries.TARGET


def run_rows(run: str) -> tuple[list[str], str]:
    rows = metrics.read_csv(os.path.join(run, "metrics.csv"))
    windows = metrics.over_last_episodes(rows)
    checks = metrics.read_csv(os.path.join(run, "mode_checks.csv"), metrics.MODE_CHECK_COLUMNS)
    ev = json.load(open(os.path.join(run, "eval.json")))
    cfg = json.load(open(os.path.join(run, "config.json")))
    epochs = cfg["n_epochs"]
    lines = []
    for s in sorted({int(r["seed"]) for r in rows}):
        _, hit, episodes = summaries.first_crossing([r for r in windows if int(r["seed"]) == s])
        mode = next((c for c in checks if int(c["seed"]) == s and c["win_rate"] >= TARGET), None)
        e = ev["seeds"][s]
        to_mode = f"{int(mode['env_steps']):,}" if mode else "never"
        to_hit, to_episodes = (f"{int(hit['env_steps']):,}", f"{episodes:,.0f}") if hit else ("never", "never")
        lines.append(
            f"| {epochs} | {s} | {to_hit} | {to_episodes} "
            f"| {to_mode} "
            f"| {e['mode']['win_rate']:.3f} ({e['mode']['win_rate_ci95'][0]:.3f}–{e['mode']['win_rate_ci95'][1]:.3f}) "
            f"| {e['sampled']['win_rate']:.3f} |")
    speed = statistics.median(float(r["steps_per_s"]) for r in rows if int(r["seed"]) == 0)
    note = (f"{os.path.basename(run)}: {ev['stopped']} at update {ev['update']}, "
            f"{ev['train_wall_s'] / 60:.1f} min of training, median {speed:,.0f} decisions/s a chunk, "
            f"peak RSS {ev['peak_rss_mib_train'] / 1024:.1f} GiB")
    return lines, note


def main(map_name: str) -> None:
    print("| epochs | seed | decisions to 80 % (training) | episodes to 80 % | decisions to 80 % by the mode "
          "(its checks) | evaluation by the mode, of 1,000 (Wilson 95 %) | sampled |")
    print("|---|---|---|---|---|---|---|")
    notes = []
    for epochs in (4, 2):
        run = os.path.join(HERE, f"{map_name}_epochs{epochs}")
        if not os.path.exists(os.path.join(run, "eval.json")):
            continue
        lines, note = run_rows(run)
        print("\n".join(lines))
        notes.append(note)
    print()
    print("\n".join(f"- {n}" for n in notes))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "hill")
