"""A sweep's runs summarised: one row per configuration, the markdown table, and the files
`experiments.sweep` and `experiments.report` write from them (curves.csv, summary.csv, summary.md,
curves.png, vs_k.png).

Win rates and returns are each seed's over its latest >= 100 episodes at each chunk
(`metrics.over_last_episodes`), as the paper reports them.
"""

from __future__ import annotations

import csv
import math
import os

TARGET = 0.8  # the win rate whose first crossing the summary times


def first_crossing(rows: list[dict]):
    """One seed's rows from `metrics.over_last_episodes`: (its last window win rate, the first row
    whose window win rate reaches TARGET over a full window or None, the episodes finished up to
    and including that row or NaN). A full window is needed: before 100 episodes a seed can read
    1.00 off three."""
    import numpy as np

    mine = sorted(rows, key=lambda r: r["env_steps"])
    # episodes finished up to and including each chunk: the paper counts convergence in episodes
    done = np.cumsum([float(r["episodes"]) for r in mine])
    rated = [(r, n) for r, n in zip(mine, done) if np.isfinite(r["win_rate"])]
    final = rated[-1][0]["win_rate"] if rated else float("nan")
    hit, n = next(((r, n) for r, n in rated if r["win_rate"] >= TARGET and r["window_full"]), (None, float("nan")))
    return final, hit, float(n)


def summarise(config: dict, rows: list[dict], run_info: dict, eval_info: dict | None) -> dict:
    """One summary row from a configuration's metric rows (all seeds), its sweep_run.json
    (`run_info`: groups, wall_s, peak_rss_mb) and its eval.json (or None)."""
    import numpy as np

    from marl_cluster.metrics import over_last_episodes
    from marl_cluster.stats import sample_sd

    rows = over_last_episodes(rows)
    seeds = sorted({int(r["seed"]) for r in rows})
    finals, reach_steps, reach_wall, reach_episodes = [], [], [], []
    for s in seeds:
        final, hit, n = first_crossing([r for r in rows if int(r["seed"]) == s])
        finals.append(final)
        reach_steps.append(hit["env_steps"] if hit else float("nan"))
        reach_wall.append(hit["wall_s"] if hit else float("nan"))
        reach_episodes.append(n)
    finals = np.array(finals, float)
    reached = np.isfinite(np.array(reach_steps))

    def median_reached(values):
        return float(np.median(np.array(values)[reached])) if reached.any() else float("nan")

    return {
        "config": config["name"], "decomposition": config["decomposition"], "k": run_info["groups"],
        "seeds": len(seeds), "env_steps": int(max(r["env_steps"] for r in rows)),
        "final_win_mean": float(np.nanmean(finals)) if np.isfinite(finals).any() else float("nan"),
        "final_win_std": sample_sd(finals),  # ddof = 1: the seeds are a sample
        "final_win_min": float(np.nanmin(finals)) if np.isfinite(finals).any() else float("nan"),
        "final_win_max": float(np.nanmax(finals)) if np.isfinite(finals).any() else float("nan"),
        "final_return_mean": float(np.nanmean([_last(rows, s, "mean_return") for s in seeds])),
        "seeds_reaching_80": int(reached.sum()),
        "steps_to_80_median": median_reached(reach_steps),
        "episodes_to_80_median": median_reached(reach_episodes),
        "wall_to_80_median_s": median_reached(reach_wall),
        "train_wall_s": run_info["wall_s"], "peak_rss_mb": run_info["peak_rss_mb"],
        "steps_per_s": float(np.median([r["steps_per_s"] for r in rows])),
        **eval_columns(eval_info),
    }


def eval_columns(eval_info: dict | None) -> dict:
    """The evaluation from the usual spawn (eval.json): mean win rate over the evaluated seeds by
    the mode and by sampled actions, and how many seeds that is (all of them where eval.json has
    "seeds", else seed 0 alone)."""
    nan = float("nan")
    if not eval_info:
        return {"eval_seeds": 0, "eval_win_mode": nan, "eval_win_sampled": nan}
    seeds = eval_info.get("seeds") or [{"mode": eval_info, "sampled": eval_info.get("sampled", {})}]
    mode = [s["mode"]["win_rate"] for s in seeds]
    sampled = [s["sampled"].get("win_rate", nan) for s in seeds]
    return {"eval_seeds": len(seeds), "eval_win_mode": sum(mode) / len(mode),
            "eval_win_sampled": sum(sampled) / len(sampled)}


def _last(rows, seed, key):
    import numpy as np

    vals = [r[key] for r in sorted(rows, key=lambda r: r["env_steps"]) if int(r["seed"]) == seed]
    vals = [v for v in vals if np.isfinite(v)]
    return vals[-1] if vals else float("nan")


SUMMARY_COLUMNS = [
    "config", "decomposition", "k", "seeds", "env_steps", "final_win_mean", "final_win_std", "final_win_min",
    "final_win_max", "final_return_mean", "seeds_reaching_80", "steps_to_80_median", "episodes_to_80_median",
    "wall_to_80_median_s",
    "train_wall_s", "peak_rss_mb", "steps_per_s", "eval_seeds", "eval_win_mode", "eval_win_sampled",
]


def write_outputs(out: str, configs: list[dict], scripted: dict | None, map_name: str) -> list[dict]:
    """curves.csv, summary.csv, summary.md and the plots from the finished configurations (those
    with a sweep_run.json) of the sweep directory `out`; the summary rows. A ValueError naming the
    file if one of a finished configuration's files is garbled."""
    from marl_cluster import metrics, runs

    all_rows, summary, by_config = [], [], {}
    for c in configs:
        run_dir = os.path.join(out, c["name"])
        info_path = os.path.join(run_dir, "sweep_run.json")
        if not os.path.exists(info_path):
            continue
        info = runs.read_json(info_path)
        rows = runs.read_metrics(run_dir)
        if not rows:
            raise ValueError(f"{run_dir}/metrics.csv holds no rows, but {info_path} says the run finished")
        eval_path = os.path.join(run_dir, "eval.json")
        eval_info = runs.read_json(eval_path) if os.path.exists(eval_path) else None
        try:
            for r in rows:
                all_rows.append({"config": c["name"], "decomposition": c["decomposition"], "k": info["groups"], **r})
            by_config[c["name"]] = metrics.over_last_episodes(rows)
            summary.append(summarise(c, rows, info, eval_info))
        except (KeyError, TypeError) as e:
            raise ValueError(f"{run_dir}: sweep_run.json or eval.json lacks {e} "
                             "(they are written by experiments.sweep and experiments.run)") from None
    if not summary:
        return []
    with open(os.path.join(out, "curves.csv"), "w", newline="") as f:
        # (a kmeans_learned run's type-weight columns stay in its own metrics.csv)
        w = csv.DictWriter(f, ["config", "decomposition", "k", *metrics.COLUMNS], extrasaction="ignore")
        w.writeheader()
        w.writerows(all_rows)
    with open(os.path.join(out, "summary.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, SUMMARY_COLUMNS)
        w.writeheader()
        w.writerows(summary)
    with open(os.path.join(out, "summary.md"), "w") as f:
        f.write(markdown_table(summary, scripted))
    lines = {f"scripted {p}": v["win_rate"] for p, v in (scripted or {}).items()}
    metrics.plot_curves(by_config, os.path.join(out, "curves.png"), f"{map_name}: each seed, and their mean", lines)
    metrics.plot_curves(by_config, os.path.join(out, "curves_episodes.png"),
                        f"{map_name}: each seed, and their mean, against episodes", lines, x="episodes")
    plot_vs_k(summary, scripted, os.path.join(out, "vs_k.png"), map_name)
    return summary


def _fmt(v, spec):
    import math

    if isinstance(v, float) and math.isnan(v):
        return "–"
    return format(v, spec)


def markdown_table(summary: list[dict], scripted: dict | None) -> str:
    """The summary rows as a markdown table, with the scripted armies' win rates under it."""
    head = ("| configuration | groups | seeds | steps | final win rate (mean ± sample sd, min–max) | final return | "
            "seeds ≥ 80 % | steps to 80 % | episodes to 80 % | wall to 80 % | train wall | decisions/s | peak RSS | "
            "evaluation, mode / sampled (seeds) |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for s in summary:
        lines.append(
            f"| {s['config']} | {s['k']} | {s['seeds']} | {s['env_steps']:,} | "
            f"{_fmt(s['final_win_mean'], '.2f')} ± {_fmt(s['final_win_std'], '.2f')} "
            f"({_fmt(s['final_win_min'], '.2f')}–{_fmt(s['final_win_max'], '.2f')}) | "
            f"{_fmt(s['final_return_mean'], '.2f')} | {s['seeds_reaching_80']}/{s['seeds']} | "
            f"{_fmt(s['steps_to_80_median'], ',.0f')} | {_fmt(s.get('episodes_to_80_median', float('nan')), ',.0f')} | "
            f"{_fmt(s['wall_to_80_median_s'], '.0f')} s | "
            f"{s['train_wall_s']:.0f} s | {s['steps_per_s']:,.0f} | {s['peak_rss_mb']:,.0f} MiB | "
            f"{_fmt(s.get('eval_win_mode', float('nan')), '.2f')} / "
            f"{_fmt(s.get('eval_win_sampled', float('nan')), '.2f')} ({int(s.get('eval_seeds', 0))}) |"
        )
    text = head + "\n".join(lines) + "\n"
    if scripted:
        text += "\nScripted armies on the same map: " + ", ".join(
            f"{p} {v['win_rate']:.3f} win rate over {v['episodes']} episodes" for p, v in scripted.items()
        ) + ".\n"
    return text


def plot_vs_k(summary: list[dict], scripted: dict | None, path: str, map_name: str) -> None:
    """Final win rate (mean, with the seeds' min–max as bars), episodes to 80 % (the median over
    the seeds that got there, each point labelled with how many of its seeds did) and train
    wall-clock against the number of groups."""
    import math

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    panels = (("final_win_mean", "final win rate"), ("episodes_to_80_median", "episodes to 80 % win rate"),
              ("train_wall_s", "training wall-clock (s)"))
    for ax, (key, label) in zip(axes, panels):
        if not any(math.isfinite(s.get(key, math.nan)) for s in summary):
            ax.text(0.5, 0.5, "no configuration\ngot there", ha="center", va="center", transform=ax.transAxes)
            ax.set_xlabel("groups k")
            ax.set_ylabel(label)
            continue
        for n, (dec, marker) in enumerate((("kmeans", "o-"), ("independent", "s"), ("grid", "^"),
                                           ("army_grid", "v"))):
            rows = sorted((s for s in summary if s["decomposition"] == dec), key=lambda s: s["k"])
            if not rows:
                continue
            ks, ys = [s["k"] for s in rows], [s.get(key, math.nan) for s in rows]
            ax.plot(ks, ys, marker, color=f"C{n}", label=dec)
            if key == "final_win_mean":
                # min–max over the seeds, not an SD: with 3 all-or-nothing seeds an SD bar leaves [0, 1]
                lo = [max(y - s["final_win_min"], 0.0) for s, y in zip(rows, ys)]
                hi = [max(s["final_win_max"] - y, 0.0) for s, y in zip(rows, ys)]
                ax.errorbar(ks, ys, yerr=[lo, hi], fmt="none", ecolor=f"C{n}", capsize=3)
            if key == "episodes_to_80_median":
                # the median hides the seeds that never got there: say how many did
                for s, y in zip(rows, ys):
                    tag = f"{s['seeds_reaching_80']}/{s['seeds']}"
                    if math.isfinite(y):
                        ax.annotate(tag, (s["k"], y), textcoords="offset points", xytext=(0, 6), ha="center",
                                    fontsize=7)
                    else:  # no seed got there: the tag alone, at the foot of the panel
                        ax.annotate(tag, (s["k"], 0.03), xycoords=("data", "axes fraction"), ha="center",
                                    fontsize=7, color=f"C{n}")
        if key == "final_win_mean":
            if scripted:
                for policy, style in (("blob", ":"), ("reference", "--")):
                    if policy in scripted:
                        ax.axhline(scripted[policy]["win_rate"], color="k", ls=style, lw=1, label=f"scripted {policy}")
            ax.set_ylim(-0.02, 1.02)
        ax.set_xscale("log", base=2)
        ks_all = [s["k"] for s in summary]
        ax.set_xlim(min(ks_all) / 1.25, max(ks_all) * 1.25)  # every panel over every k, got there or not
        ax.set_xlabel("groups k (log scale)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{map_name}: the cluster count k (bars: the seeds' min–max; "
                 "episodes to 80 %: median over the seeds that got there, labelled how many did)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ---------------------------------------------------------------------- single runs (acceptance)
def _restarts(rows: list[dict]) -> bool:
    """Whether the chunks' clock falls back somewhere in `rows`: a launch after the first."""
    walls = [r["wall_s"] for r in sorted(rows, key=lambda r: r["env_steps"])]
    return any(b < a for a, b in zip(walls, walls[1:]))


def run_clock(run_dir: str, rows: list[dict], launch_to_end: float) -> dict:
    """A run's wall-clock, from its first launch, as if it had never been interrupted: `at(row)`
    gives the seconds to the end of a metrics row's chunk, `to_end` to the end of training
    (`launch_to_end`: eval.json's `launch_to_train_end_s`, the last launch's), `launches` how many
    launches wrote rows (0 when launch.json does not record them), `machines` theirs and `days` the
    UTC dates (YYYY-MM-DD) they were launched on (this machine's speed drifts between sittings).

    With launch records (`runs.record_launch`) each row belongs to the last launch that started
    below its update (a resume drops the rows past its checkpoint, so no earlier launch's row is
    left there). The clock is the first launch's time before its chunks (imports, compiles), then
    each launch's chunks in turn; what an interrupted launch did after its last kept row, and every
    later launch's time before its chunks, are not counted: they are the interruption's cost, not
    the run's. Without records only one launch's clock can be read: NaN where the chunks' clock
    restarts, and otherwise the time before the first chunk is the launch time minus the chunks'."""
    from marl_cluster.runs import read_json

    nan = float("nan")
    path = os.path.join(run_dir, "launch.json")
    launches = read_json(path).get("launches", []) if os.path.exists(path) else []
    unknown = {"at": lambda r: nan, "to_end": nan, "launches": 0, "machines": [], "days": []}
    if not rows:
        return unknown
    if not launches or launches[0]["from_update"] != 0:
        if _restarts(rows):
            return unknown
        before = launch_to_end - max(r["wall_s"] for r in rows)
        return {"at": lambda r: r["wall_s"] + before, "to_end": launch_to_end, "launches": 0, "machines": [],
                "days": []}

    def owner(update: int) -> int:
        return max(i for i, launch in enumerate(launches) if launch["from_update"] < update)

    used = sorted({owner(int(r["update"])) for r in rows})
    spent = {i: max(r["wall_s"] for r in rows if owner(int(r["update"])) == i) for i in used}
    offset, start = {}, launches[0]["chunks_start"] - launches[0]["launched_at"]
    for i in used:  # the seconds before launch i's chunks, on the uninterrupted clock
        offset[i], start = start, start + spent[i]
    last = launches[used[-1]]
    # the last launch's training ran on after its last row (the stop rule's checks): eval.json says how long
    tail = launch_to_end - (last["chunks_start"] - last["launched_at"]) - spent[used[-1]]
    return {"at": lambda r: offset[owner(int(r["update"]))] + r["wall_s"],
            "to_end": offset[used[-1]] + spent[used[-1]] + max(tail, 0.0) if math.isfinite(tail) else nan,
            "launches": len(used), "machines": list(dict.fromkeys(launches[i]["machine"] for i in used)),
            "days": list(dict.fromkeys(_utc_day(launches[i]["launched_at"]) for i in used))}


def _utc_day(epoch_s: float) -> str:
    import datetime

    return datetime.datetime.fromtimestamp(float(epoch_s), datetime.timezone.utc).strftime("%Y-%m-%d")


def run_row(run_dir: str) -> dict:
    """One finished `experiments.run` directory (one seed) as a row of the acceptance table: its map
    and seed, decisions, episodes and wall-clock to the first 80 % training window, how it stopped,
    launch to the end of training, its evaluation by the mode and sampled (eval.json), the median
    of its chunks' decisions/s (metrics.csv `steps_per_s`), which says how fast the machine ran it,
    and its last launch's peak RSS to the end of training in MiB.

    A run continued with `--resume` restarts the chunks' clock at each launch (`wall_s` falls back
    in metrics.csv), and eval.json's launch time is the last launch's. Where launch.json records
    every launch (`runs.record_launch`), its clock is summed over them (`run_clock`) and
    `launches` says how many there were; where it does not (runs from before the records), its
    wall-clock columns are NaN and `resumed` is True. Its decisions, episodes and evaluation
    stand either way, since a resume is bit-exact."""
    import numpy as np

    from marl_cluster.metrics import over_last_episodes
    from marl_cluster.runs import load_config, read_json, read_metrics

    cfg = load_config(run_dir)
    if cfg.n_seeds != 1:
        raise ValueError(f"{run_dir} trained {cfg.n_seeds} seeds at once; the acceptance table takes one per run")
    rows = over_last_episodes(read_metrics(run_dir))
    ev = read_json(os.path.join(run_dir, "eval.json"))
    _, hit, episodes = first_crossing(rows)
    clock = run_clock(run_dir, rows, ev.get("launch_to_train_end_s", float("nan")))
    resumed = clock["launches"] > 1 or (clock["launches"] == 0 and _restarts(rows))
    return {
        "run": os.path.basename(os.path.normpath(run_dir)), "map": cfg.env.sim.map, "seed": cfg.seed,
        "decisions": int(max(r["env_steps"] for r in rows)), "stopped": ev.get("stopped", "?"),
        "decisions_to_80": hit["env_steps"] if hit else float("nan"), "episodes_to_80": episodes,
        "wall_to_80_s": clock["at"](hit) if hit else float("nan"), "launch_to_train_end_s": clock["to_end"],
        "launches": clock["launches"], "machines": clock["machines"], "days": clock["days"],
        # the env's groups as eval.json has them (ClusterEnv.n_groups): the independent agent's config
        # keeps an unused k, its groups are its allies, so the config's k is no fallback
        "groups": ev["k"],
        "mode": ev["win_rate"], "mode_ci95": ev["win_rate_ci95"], "sampled": ev["sampled"]["win_rate"],
        "episodes": ev["episodes"], "actions": ev.get("actions", "mode"), "resumed": resumed,
        "median_steps_per_s": float(np.median([r["steps_per_s"] for r in rows])) if rows else float("nan"),
        # the last launch's peak to the end of training ('' where eval.json predates it)
        "peak_rss_mib_train": ev.get("peak_rss_mib_train", ""),
    }


def _actions_note(row: dict) -> str:
    """' (mean)' where a run's deterministic policy is not the mode (TrainConfig.deterministic_action)."""
    return "" if row.get("actions", "mode") == "mode" else f" ({row['actions']})"


def _wall(row: dict, key: str) -> str:
    """A wall-clock cell: seconds (summed over the launches where there were several), or why there
    is none (a resumed run whose launches were not recorded)."""
    if row.get("resumed") and not math.isfinite(row[key]):
        return "– (resumed)"
    n = row.get("launches", 0)
    return f"{_fmt(row[key], '.0f')} s{f' ({n} launches)' if n > 1 else ''}"


def acceptance_table(run_rows: list[dict]) -> str:
    """The acceptance rows as a markdown table, with each map's medians under it."""
    import numpy as np

    head = ("| run | map | seed | decisions | stopped | decisions to 80 % | episodes to 80 % | "
            "launch to 80 % | launch to end of training | evaluation, mode (95 % interval) | sampled | "
            "chunks' median decisions/s |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = [
        f"| {r['run']} | {r['map']} | {r['seed']} | {r['decisions']:,} | {r['stopped']} | "
        f"{_fmt(float(r['decisions_to_80']), ',.0f')} | {_fmt(r['episodes_to_80'], ',.0f')} | "
        f"{_wall(r, 'wall_to_80_s')} | {_wall(r, 'launch_to_train_end_s')} | "
        f"{r['mode']:.3f} ({r['mode_ci95'][0]:.3f}–{r['mode_ci95'][1]:.3f}){_actions_note(r)} | {r['sampled']:.3f} | "
        f"{_fmt(r.get('median_steps_per_s', float('nan')), ',.0f')} |"
        for r in run_rows
    ]
    text = head + "\n".join(lines) + "\n"
    for m in sorted({r["map"] for r in run_rows}):
        mine = [r for r in run_rows if r["map"] == m]
        wins = sum(r["mode"] >= 0.9 for r in mine)
        launch = np.array([r["launch_to_train_end_s"] for r in mine], float)
        timed = int(np.isfinite(launch).sum())
        median = float(np.nanmedian(launch)) if timed else float("nan")
        over = "" if timed == len(mine) else f" (over the {timed} runs with a clock: the others resumed unrecorded)"
        text += (f"\n{m}: {wins} of {len(mine)} seeds win >= 90 % by the mode; median launch to the end of "
                 f"training {_fmt(median, '.0f')} s{over}.")
    return text + "\n"
