"""Train one map under many decompositions and cluster counts, and compare them.

    python -m experiments.sweep hill --k 1 2 3 4 6 8 --independent --grid --seeds 3
    python -m experiments.sweep flat --k 4 --independent --seeds 3 --total-steps 3e5 --out sweeps/flat
    python -m experiments.sweep hill --k 2 4 --out sweeps/hill --resume   # skip finished configurations

Every configuration is one `experiments.run` (its seeds vmapped inside one program) in its own
process, so its wall-clock and peak RSS are its own; its run directory sits under the sweep
directory with all of `experiments.run`'s artefacts and a `train.log`. The sweep directory gets:
  * sweep.json       what was asked for (a different sweep in the same directory is refused)
  * scripted.json    the scripted armies (blob, the map's reference) on the same map
  * curves.csv       every configuration's metric rows (one per chunk and seed)
  * summary.csv      per configuration: final win rate over seeds, steps, episodes and wall-clock to 80 %,
                     total wall-clock, peak RSS (also printed as summary.md)
  * curves.png       the paper's Figure 3 (metrics.plot_curves): return and win rate over the last
                     100 episodes against steps
  * vs_k.png         final win rate, steps to 80 % and wall-clock against k
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time

TARGET = 0.8  # the win rate whose first crossing the summary times


def configurations(ks: list[int], independent: bool, grid: bool, grid_k: int) -> list[dict]:
    """The sweep's configurations in run order: kmeans per k, then independent, then grid."""
    out = [{"name": f"kmeans_k{k}", "decomposition": "kmeans", "k": k} for k in ks]
    if independent:
        out.append({"name": "independent", "decomposition": "independent", "k": None})
    if grid:
        out.append({"name": f"grid_k{grid_k}", "decomposition": "grid", "k": grid_k})
    return out


def validate(args) -> tuple[list[dict], int]:
    """Check everything before any training starts; returns (configurations, allied army size)."""
    from marl_cluster.sim.maps import MAPS, make_scenario

    if args.map not in MAPS:
        raise ValueError(f"map {args.map!r} is unknown; known maps: {', '.join(sorted(MAPS))}")
    if args.k is not None and len(args.k) == 0:
        raise ValueError("--k needs at least one cluster count")
    configs = configurations(args.k or [], args.independent, args.grid, args.grid_k)
    if not configs:
        raise ValueError("nothing to sweep: give --k K [K ...], --independent or --grid")
    n_allies = make_scenario(args.map).n_allies
    for k in (args.k or []) + ([args.grid_k] if args.grid else []):
        if not 1 <= k <= n_allies:
            raise ValueError(f"--k {k} is out of range: the {args.map} army has {n_allies} allies, so k is in "
                             f"[1, {n_allies}]")
    if len(set(c["name"] for c in configs)) != len(configs):
        raise ValueError(f"--k lists a cluster count twice: {args.k}")
    if args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    return configs, n_allies


def sweep_identity(args, configs) -> dict:
    return {
        "map": args.map, "configurations": configs, "seeds": args.seeds, "seed": args.seed,
        "total_steps": args.total_steps, "battles": args.battles, "preset": args.preset, "set": args.set or [],
        "updates_per_chunk": args.updates_per_chunk, "eval_episodes": args.eval_episodes,
    }


def run_command(args, c: dict, run_dir: str, resume: bool) -> list[str]:
    cmd = [sys.executable, "-m", "experiments.run", args.map, "--decomposition", c["decomposition"],
           "--preset", args.preset, "--seeds", str(args.seeds), "--seed", str(args.seed), "--out", run_dir,
           "--target-win-rate", "2", "--eval-episodes", str(args.eval_episodes), "--no-gif"]
    if c["k"] is not None:
        cmd += ["--k", str(c["k"])]
    for flag, value in (("--total-steps", args.total_steps), ("--battles", args.battles),
                        ("--updates-per-chunk", args.updates_per_chunk)):
        if value is not None:
            cmd += [flag, str(value)]
    for item in args.set or []:
        cmd += ["--set", item]
    if resume:
        cmd.append("--resume")
    return cmd


def run_one(cmd: list[str], log_path: str) -> tuple[int, float, float]:
    """Run a configuration; its progress bar goes to the terminal, everything to `log_path`.
    Returns (exit status, wall-clock s, the child's peak RSS in MiB, from wait4)."""
    t0 = time.perf_counter()
    with open(log_path, "a") as log:
        p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.PIPE, text=True, bufsize=1)
        for line in p.stderr:  # tqdm redraws with \r; pass it through and keep a copy
            sys.stderr.write(line)
            log.write(line)
        _, status, usage = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
    return p.returncode, time.perf_counter() - t0, usage.ru_maxrss / 1024.0


def scripted_references(map_name: str, episodes: int) -> dict:
    """Win rates of the blob and (where the map has one) reference armies, from experiments.evaluate."""
    from marl_cluster.sim.scripted import REFERENCE

    out = {}
    for policy in ("blob", "reference") if map_name in REFERENCE else ("blob",):
        cmd = [sys.executable, "-m", "experiments.evaluate", map_name, "--policy", policy, "--episodes",
               str(episodes), "--json"]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError(f"scripted evaluation of {policy} failed:\n{p.stderr[-2000:]}")
        out[policy] = json.loads(p.stdout.strip().splitlines()[-1])
    return out


def summarise(config: dict, rows: list[dict], run_info: dict, eval_info: dict | None) -> dict:
    """One summary row from a configuration's metric rows (all seeds). Win rates and returns are
    each seed's over its latest >= 100 episodes at each chunk (`metrics.over_last_episodes`)."""
    import numpy as np

    from marl_cluster.metrics import over_last_episodes

    rows = over_last_episodes(rows)
    seeds = sorted({int(r["seed"]) for r in rows})
    finals, reach_steps, reach_wall, reach_episodes = [], [], [], []
    for s in seeds:
        mine = sorted((r for r in rows if int(r["seed"]) == s), key=lambda r: r["env_steps"])
        # episodes finished up to and including each chunk: the paper counts convergence in episodes
        done = np.cumsum([float(r["episodes"]) for r in mine])
        rated = [(r, n) for r, n in zip(mine, done) if np.isfinite(r["win_rate"])]
        finals.append(rated[-1][0]["win_rate"] if rated else float("nan"))
        # reaching 80 % needs a full window: before 100 episodes a seed can read 1.00 off three
        hit, n = next(((r, n) for r, n in rated if r["win_rate"] >= TARGET and r["window_full"]),
                      (None, float("nan")))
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
        "final_win_std": float(np.nanstd(finals)) if np.isfinite(finals).any() else float("nan"),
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
    """curves.csv, summary.csv, summary.md and the plots from the finished configurations."""
    from marl_cluster import metrics

    all_rows, summary, by_config = [], [], {}
    for c in configs:
        run_dir = os.path.join(out, c["name"])
        info_path = os.path.join(run_dir, "sweep_run.json")
        if not os.path.exists(info_path):
            continue
        with open(info_path) as f:
            info = json.load(f)
        rows = metrics.read_csv(os.path.join(run_dir, "metrics.csv"))
        eval_path = os.path.join(run_dir, "eval.json")
        eval_info = None
        if os.path.exists(eval_path):
            with open(eval_path) as f:
                eval_info = json.load(f)
        for r in rows:
            all_rows.append({"config": c["name"], "decomposition": c["decomposition"], "k": info["groups"], **r})
        by_config[c["name"]] = metrics.over_last_episodes(rows)
        summary.append(summarise(c, rows, info, eval_info))
    if not summary:
        return []
    with open(os.path.join(out, "curves.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, ["config", "decomposition", "k", *metrics.COLUMNS])
        w.writeheader()
        w.writerows(all_rows)
    with open(os.path.join(out, "summary.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, SUMMARY_COLUMNS)
        w.writeheader()
        w.writerows(summary)
    with open(os.path.join(out, "summary.md"), "w") as f:
        f.write(markdown_table(summary, scripted))
    lines = {f"scripted {p}": v["win_rate"] for p, v in (scripted or {}).items()}
    metrics.plot_curves(by_config, os.path.join(out, "curves.png"), f"{map_name}: mean over seeds, min–max shaded",
                        lines)
    plot_vs_k(summary, scripted, os.path.join(out, "vs_k.png"), map_name)
    return summary


def _fmt(v, spec):
    import math

    if isinstance(v, float) and math.isnan(v):
        return "–"
    return format(v, spec)


def markdown_table(summary: list[dict], scripted: dict | None) -> str:
    head = ("| configuration | groups | seeds | steps | final win rate (mean ± sd, min–max) | final return | "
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
    """Final win rate, steps to 80 % and train wall-clock against the number of groups."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    panels = (("final_win_mean", "final win rate"), ("steps_to_80_median", "steps to 80 % win rate"),
              ("train_wall_s", "training wall-clock (s)"))
    import math

    for ax, (key, label) in zip(axes, panels):
        if not any(math.isfinite(s[key]) for s in summary):
            ax.text(0.5, 0.5, "no configuration\ngot there", ha="center", va="center", transform=ax.transAxes)
            ax.set_xlabel("groups k")
            ax.set_ylabel(label)
            continue
        for dec, marker in (("kmeans", "o-"), ("independent", "s"), ("grid", "^")):
            pts = sorted((s["k"], s[key]) for s in summary if s["decomposition"] == dec)
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], marker, label=dec)
        if key == "final_win_mean":
            errs = [(s["k"], s["final_win_std"], s[key]) for s in summary if s["decomposition"] == "kmeans"]
            ax.errorbar([e[0] for e in errs], [e[2] for e in errs], yerr=[e[1] for e in errs], fmt="none",
                        ecolor="C0", capsize=3)
            if scripted:
                for policy, style in (("blob", ":"), ("reference", "--")):
                    if policy in scripted:
                        ax.axhline(scripted[policy]["win_rate"], color="k", ls=style, lw=1, label=f"scripted {policy}")
            ax.set_ylim(-0.02, 1.02)
        ax.set_xscale("log", base=2)
        ax.set_xlabel("groups k (log scale)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{map_name}: the cluster count k (steps to 80 %: median over the seeds that got there)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.sweep", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("map")
    ap.add_argument("--k", type=int, nargs="*", default=None, help="cluster counts for the kmeans decomposition")
    ap.add_argument("--independent", action="store_true", help="add every-unit-its-own-group")
    ap.add_argument("--grid", action="store_true", help="add the fixed grid decomposition (--grid-k sectors)")
    ap.add_argument("--grid-k", type=int, default=4)
    ap.add_argument("--seeds", type=int, default=3, help="seeds per configuration (vmapped in one program)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--total-steps", default=None, help="decisions per seed and configuration (run's default)")
    ap.add_argument("--battles", type=int, default=None)
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--updates-per-chunk", type=int, default=None)
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE", help="config override for every run")
    ap.add_argument("--eval-episodes", type=int, default=1000)
    ap.add_argument("--scripted-episodes", type=int, default=1000, help="0: no scripted reference lines")
    ap.add_argument("--out", default=None, help="sweep directory (default sweeps/MAP)")
    ap.add_argument("--resume", action="store_true", help="finish an interrupted sweep, skipping finished runs")
    args = ap.parse_args(argv)
    out = args.out or os.path.join("sweeps", args.map)
    try:
        configs, n_allies = validate(args)
        if args.total_steps is not None:
            args.total_steps = int(float(args.total_steps))
        ident = sweep_identity(args, configs)
        check_runs_configs(args, configs)
        from experiments.run import claim_dir

        claim_dir(out, "sweep.json", ident, args.resume, "sweep")
    except ValueError as e:
        ap.error(str(e))

    scripted = None
    if args.scripted_episodes > 0:
        path = os.path.join(out, "scripted.json")
        if os.path.exists(path):
            with open(path) as f:
                scripted = json.load(f)
        else:
            print(f"scripted armies on {args.map} ({args.scripted_episodes} episodes each) ...", file=sys.stderr)
            scripted = scripted_references(args.map, args.scripted_episodes)
            with open(path, "w") as f:
                json.dump(scripted, f, indent=2)
    t_sweep = time.perf_counter()
    for i, c in enumerate(configs, 1):
        run_dir = os.path.join(out, c["name"])
        info_path = os.path.join(run_dir, "sweep_run.json")
        tag = f"[{i}/{len(configs)}] {args.map} {c['name']}"
        if os.path.exists(info_path):
            print(f"{tag}: finished earlier, skipped", file=sys.stderr)
            continue
        resume = os.path.exists(os.path.join(run_dir, "checkpoints", "latest"))
        print(f"{tag}: {'resuming' if resume else 'training'} ({time.perf_counter() - t_sweep:.0f} s into the sweep)",
              file=sys.stderr, flush=True)
        os.makedirs(run_dir, exist_ok=True)
        if resume and not os.listdir(os.path.join(run_dir, "checkpoints", "latest")):
            resume = False
        status, wall, rss = run_one(run_command(args, c, run_dir, resume), os.path.join(run_dir, "train.log"))
        if status != 0:
            print(f"{tag}: failed with exit status {status}; see {run_dir}/train.log", file=sys.stderr)
            return status
        groups = n_allies if c["decomposition"] == "independent" else c["k"]
        with open(info_path, "w") as f:
            json.dump({"wall_s": wall, "peak_rss_mb": rss, "groups": groups, "resumed": resume}, f)
        write_outputs(out, configs, scripted, args.map)
    summary = write_outputs(out, configs, scripted, args.map)
    if summary:
        print(markdown_table(summary, scripted))
    print(f"sweep written to {out} ({time.perf_counter() - t_sweep:.0f} s)", file=sys.stderr)
    return 0


def check_runs_configs(args, configs) -> None:
    """Build each configuration's TrainConfig (as experiments.run will) so that a bad preset,
    override or batch fails now, not after hours of earlier configurations."""
    from experiments.run import build_config

    for c in configs:
        ns = argparse.Namespace(map=args.map, decomposition=c["decomposition"], k=c["k"] or 4, preset=args.preset,
                                battles=args.battles, seed=args.seed, seeds=args.seeds, total_steps=args.total_steps,
                                updates_per_chunk=args.updates_per_chunk, set=args.set)
        build_config(ns)


if __name__ == "__main__":
    sys.exit(main())
