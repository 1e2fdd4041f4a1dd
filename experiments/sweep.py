"""Train one map under many decompositions and cluster counts, and compare them.

    python -m experiments.sweep hill --k 1 2 3 4 6 8 --independent --grid --seeds 3
    python -m experiments.sweep hill --k 3 --army-grid --grid-k 4 --seeds 5   # sectors of the army's box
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
                     100 episodes against steps, a thin line per seed under their mean
  * curves_episodes.png  the same against episodes, the paper's axis
  * vs_k.png         final win rate (seeds' min–max), episodes to 80 % (seeds that got there) and wall-clock against k
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from marl_cluster import cli, runs, summaries


def configurations(ks: list[int], independent: bool, grid: bool, grid_k: int, army_grid: bool = False) -> list[dict]:
    """The sweep's configurations in run order: kmeans per k, then independent, then grid, then
    army_grid (both grids with `grid_k` sectors)."""
    out = [{"name": f"kmeans_k{k}", "decomposition": "kmeans", "k": k} for k in ks]
    if independent:
        out.append({"name": "independent", "decomposition": "independent", "k": None})
    if grid:
        out.append({"name": f"grid_k{grid_k}", "decomposition": "grid", "k": grid_k})
    if army_grid:
        out.append({"name": f"army_grid_k{grid_k}", "decomposition": "army_grid", "k": grid_k})
    return out


def validate(args) -> tuple[list[dict], int]:
    """Check everything before any training starts; returns (configurations, allied army size)."""
    from marl_cluster.sim.maps import MAPS, make_scenario

    if args.map not in MAPS:
        raise ValueError(f"map {args.map!r} is unknown; known maps: {', '.join(sorted(MAPS))}")
    if args.k is not None and len(args.k) == 0:
        raise ValueError("--k needs at least one cluster count")
    configs = configurations(args.k or [], args.independent, args.grid, args.grid_k, args.army_grid)
    if not configs:
        raise ValueError("nothing to sweep: give --k K [K ...], --independent, --grid or --army-grid")
    n_allies = make_scenario(args.map).n_allies
    for k in (args.k or []) + ([args.grid_k] if args.grid or args.army_grid else []):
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
            last = (p.stderr.strip().splitlines() or ["no message"])[-1]
            raise RuntimeError(f"the scripted evaluation of {policy} on {map_name} failed: {last}")
        out[policy] = json.loads(p.stdout.strip().splitlines()[-1])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(prog="python -m experiments.sweep", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("map")
    ap.add_argument("--k", type=int, nargs="*", default=None, help="cluster counts for the kmeans decomposition")
    ap.add_argument("--independent", action="store_true", help="add every-unit-its-own-group")
    ap.add_argument("--grid", action="store_true", help="add the fixed grid decomposition (--grid-k sectors)")
    ap.add_argument("--army-grid", action="store_true",
                    help="add the grid over the living allies' bounding box, recomputed every decision "
                         "(--grid-k sectors)")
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
            args.total_steps = runs.parse_count(args.total_steps, "--total-steps")
        ident = sweep_identity(args, configs)
        check_runs_configs(args, configs)
        runs.claim_dir(out, "sweep.json", ident, args.resume, "sweep")
    except ValueError as e:
        ap.error(str(e))

    scripted = None
    if args.scripted_episodes > 0:
        path = os.path.join(out, "scripted.json")
        if os.path.exists(path):
            try:
                scripted = runs.read_json(path)
            except ValueError as e:
                return cli.fail(f"{e}; delete it to evaluate the scripted armies again")
        else:
            print(f"scripted armies on {args.map} ({args.scripted_episodes} episodes each) ...", file=sys.stderr)
            try:
                scripted = scripted_references(args.map, args.scripted_episodes)
            except RuntimeError as e:
                return cli.fail(str(e))
            runs.write_json(path, scripted)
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
        runs.write_json(info_path, {"wall_s": wall, "peak_rss_mb": rss, "groups": groups, "resumed": resume},
                        indent=None)
        try:
            summaries.write_outputs(out, configs, scripted, args.map)
        except ValueError as e:
            return cli.fail(str(e))
    try:
        summary = summaries.write_outputs(out, configs, scripted, args.map)
    except ValueError as e:
        return cli.fail(str(e))
    if summary:
        print(summaries.markdown_table(summary, scripted))
    print(f"sweep written to {out} ({time.perf_counter() - t_sweep:.0f} s)", file=sys.stderr)
    return 0


def check_runs_configs(args, configs) -> None:
    """Build each configuration's TrainConfig (as experiments.run will) so that a bad preset,
    override or batch fails now, not after hours of earlier configurations."""
    for c in configs:
        runs.build_config(args.map, args.preset, c["decomposition"], c["k"] or 4, args.battles, args.seed,
                          args.seeds, args.total_steps, args.updates_per_chunk, args.set)


if __name__ == "__main__":
    sys.exit(main())
