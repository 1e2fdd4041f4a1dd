"""The tuning protocol of issue 14: the same small grid of learning rates and entropy bonuses for
every decomposition, so that no decomposition is compared at settings tuned for another.

    python -m experiments.tune hill --out /work/runs/tune_hill                 # run the grid (resumable)
    python -m experiments.tune hill --out /work/runs/tune_hill --report-only   # the table and the picks
    python -m experiments.tune hill --lrs 1e-4 3e-4 --ent-coefs 0.003 0.01 0.03 --out DIR   # the issue's grid

Each trial (one learning rate x one entropy coefficient) is one `experiments.sweep` of K-means k
(`--k`, default 4) and the independent agent, `--seeds` seeds each (default 2) at a fixed budget
(`--total-steps`, default 200,000 decisions; sweeps never stop early), in its own sub-directory
`lr{LR}_ent{ENT}`; an interrupted grid goes on with the same command (finished runs are skipped).

The pick, per decomposition: the trial with the best mean evaluation win rate by the mode over its
seeds; ties go to fewer median episodes to 80 % (a trial none of whose seeds got there loses the
tie). Writes `tune.json` (every trial's figures and the picks) and `tune.md` (the table) into the
grid's directory.

The default grid is learning rate {3e-4, 1e-3} x entropy coefficient {0.001, 0.003, 0.01}: it
holds today's defaults (1e-3, 0.001, chosen for the discrete head in issue 13) and the issue's
middle values. The issue's own grid ({1e-4, 3e-4} x {0.003, 0.01, 0.03}) was centred on the
defaults before that change; `--lrs` and `--ent-coefs` run it.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys

from marl_cluster import cli

DEFAULT_LRS = (3e-4, 1e-3)
DEFAULT_ENT_COEFS = (0.001, 0.003, 0.01)


def trial_name(lr: float, ent: float) -> str:
    return f"lr{lr:g}_ent{ent:g}"


def validate(args) -> None:
    """Every bad value is refused before anything runs."""
    from marl_cluster.sim.maps import MAPS

    if args.map not in MAPS:
        raise ValueError(f"map {args.map!r} is unknown; known maps: {', '.join(sorted(MAPS))}")
    for name, values in (("--lrs", args.lrs), ("--ent-coefs", args.ent_coefs)):
        if not values:
            raise ValueError(f"{name} needs at least one value")
        if len(set(values)) != len(values):
            raise ValueError(f"{name} lists a value twice: {values}")
    for lr in args.lrs:
        if not (math.isfinite(lr) and lr > 0):
            raise ValueError(f"--lrs: every learning rate must be a positive number, got {lr}")
    for ent in args.ent_coefs:
        if not (math.isfinite(ent) and ent >= 0):
            raise ValueError(f"--ent-coefs: every entropy coefficient must be a number >= 0, got {ent}")
    for item in args.set or []:
        if item.split("=", 1)[0].strip() in ("lr", "ent_coef"):
            raise ValueError(f"--set {item}: the grid sets lr and ent_coef itself (--lrs, --ent-coefs)")
    if args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    if args.total_steps < 1:
        raise ValueError(f"--total-steps must be >= 1, got {args.total_steps}")
    if args.k < 1:
        raise ValueError(f"--k must be >= 1, got {args.k}")


def sweep_command(args, lr: float, ent: float) -> list[str]:
    out = os.path.join(args.out, trial_name(lr, ent))
    cmd = [sys.executable, "-m", "experiments.sweep", args.map, "--k", str(args.k), "--independent",
           "--seeds", str(args.seeds), "--seed", str(args.seed), "--total-steps", str(args.total_steps),
           "--set", f"lr={lr}", "--set", f"ent_coef={ent}", "--out", out,
           "--eval-episodes", str(args.eval_episodes), "--scripted-episodes", str(args.scripted_episodes)]
    for flag, value in (("--battles", args.battles), ("--preset", args.preset),
                        ("--updates-per-chunk", args.updates_per_chunk)):
        if value is not None:
            cmd += [flag, str(value)]
    for item in args.set or []:
        cmd += ["--set", item]
    if os.path.exists(os.path.join(out, "sweep.json")):
        cmd.append("--resume")
    return cmd


def _num(v: str) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def read_trials(out: str, lrs, ent_coefs) -> list[dict]:
    """One row per finished (trial, decomposition) from the trials' summary.csv files."""
    rows = []
    for lr in lrs:
        for ent in ent_coefs:
            path = os.path.join(out, trial_name(lr, ent), "summary.csv")
            if not os.path.exists(path):
                continue
            with open(path, newline="") as f:
                for r in csv.DictReader(f):
                    try:
                        rows.append({
                            "trial": trial_name(lr, ent), "lr": lr, "ent_coef": ent,
                            "decomposition": r["decomposition"], "k": int(r["k"]), "seeds": int(r["seeds"]),
                            "eval_win_mode": _num(r["eval_win_mode"]), "eval_win_sampled": _num(r["eval_win_sampled"]),
                            "final_win_mean": _num(r["final_win_mean"]), "final_win_std": _num(r["final_win_std"]),
                            "seeds_reaching_80": int(r["seeds_reaching_80"]),
                            "episodes_to_80_median": _num(r["episodes_to_80_median"]),
                            "train_wall_s": _num(r["train_wall_s"]),
                        })
                    except (KeyError, ValueError) as e:
                        raise ValueError(f"{path}: not a sweep summary ({e})") from None
    return rows


def pick(rows: list[dict]) -> dict[str, dict]:
    """The best trial per decomposition: highest mean evaluation win rate by the mode, ties to fewer
    median episodes to 80 % (NaN, never reached, counts as infinitely many)."""
    best: dict[str, dict] = {}
    for r in rows:
        win = r["eval_win_mode"] if math.isfinite(r["eval_win_mode"]) else -1.0
        eps = r["episodes_to_80_median"] if math.isfinite(r["episodes_to_80_median"]) else math.inf
        key = (win, -eps)
        cur = best.get(r["decomposition"])
        if cur is None or key > cur[0]:
            best[r["decomposition"]] = (key, r)
    return {d: r for d, (_, r) in best.items()}


def markdown(rows: list[dict], picks: dict[str, dict]) -> str:
    head = ("| decomposition | lr | ent_coef | seeds | evaluation, mode (mean) | sampled | final training win rate "
            "(mean ± sample sd) | seeds ≥ 80 % | episodes to 80 % (median) | train wall | picked |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n")

    def f(v, spec):
        return format(v, spec) if math.isfinite(v) else "–"

    lines = []
    for r in sorted(rows, key=lambda r: (r["decomposition"], r["lr"], r["ent_coef"])):
        chosen = "**yes**" if picks.get(r["decomposition"]) is r else ""
        lines.append(
            f"| {r['decomposition']} (k = {r['k']}) | {r['lr']:g} | {r['ent_coef']:g} | {r['seeds']} | "
            f"{f(r['eval_win_mode'], '.3f')} | {f(r['eval_win_sampled'], '.3f')} | "
            f"{f(r['final_win_mean'], '.2f')} ± {f(r['final_win_std'], '.2f')} | "
            f"{r['seeds_reaching_80']}/{r['seeds']} | "
            f"{f(r['episodes_to_80_median'], ',.0f')} | {f(r['train_wall_s'], '.0f')} s | {chosen} |")
    return head + "\n".join(lines) + "\n"


def finished_by_decomposition(rows: list[dict]) -> dict[str, int]:
    """{decomposition: trials that have its row}."""
    out: dict[str, set] = {}
    for r in rows:
        out.setdefault(r["decomposition"], set()).add(r["trial"])
    return {d: len(t) for d, t in sorted(out.items())}


def finished_text(result: dict) -> str:
    """Which picks of a `tune.json` are final (every trial in) and which are not, e.g.
    "independent 4 of 6 (its pick is not final); kmeans 6 of 6"; counted from its rows."""
    asked = result["trials_asked"]
    return "; ".join(f"{d} {n} of {asked}" + ("" if n == asked else " (its pick is not final)")
                     for d, n in finished_by_decomposition(result.get("rows", [])).items())


def completeness(result: dict) -> str:
    """The line under the table: `finished_text`."""
    text = finished_text(result)
    return "\nTrials finished: " + text + ".\n" if text else ""


def report(args) -> dict:
    rows = read_trials(args.out, args.lrs, args.ent_coefs)
    picks = pick(rows)
    result = {
        "map": args.map, "lrs": list(args.lrs), "ent_coefs": list(args.ent_coefs), "k": args.k,
        "seeds": args.seeds, "total_steps": args.total_steps,
        "trials_finished": len({r["trial"] for r in rows}), "trials_asked": len(args.lrs) * len(args.ent_coefs),
        # a trial's sweep runs K-means first: its summary can hold one decomposition's row only
        "trials_finished_by_decomposition": finished_by_decomposition(rows),
        "rows": rows, "picks": {d: {"lr": r["lr"], "ent_coef": r["ent_coef"]} for d, r in picks.items()},
    }
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "tune.json"), "w") as fh:
        json.dump(result, fh, indent=1, allow_nan=True)
    text = markdown(rows, picks) + completeness(result)
    with open(os.path.join(args.out, "tune.md"), "w") as fh:
        fh.write(text)
    return {"result": result, "text": text}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.tune", description=__doc__.split("\n\n")[0],
                                 epilog=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("map")
    ap.add_argument("--lrs", type=float, nargs="+", default=list(DEFAULT_LRS))
    ap.add_argument("--ent-coefs", type=float, nargs="+", default=list(DEFAULT_ENT_COEFS))
    ap.add_argument("--k", type=int, default=4, help="K-means groups (the independent agent always runs too)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--total-steps", type=float, default=2e5, help="decisions per seed and trial")
    ap.add_argument("--battles", type=int, default=None)
    ap.add_argument("--preset", default=None)
    ap.add_argument("--updates-per-chunk", type=int, default=None)
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE", help="config override for every run")
    ap.add_argument("--eval-episodes", type=int, default=1000)
    ap.add_argument("--scripted-episodes", type=int, default=0, help="the sweeps' scripted lines (0: none)")
    ap.add_argument("--out", required=True, help="the grid's directory (keep it outside the work tree)")
    ap.add_argument("--report-only", action="store_true", help="write the table from the finished trials")
    args = ap.parse_args(argv)
    args.total_steps = int(args.total_steps)
    try:
        validate(args)
    except ValueError as e:
        return cli.fail(str(e))
    if not args.report_only:
        for lr in args.lrs:
            for ent in args.ent_coefs:
                cmd = sweep_command(args, lr, ent)
                print(f"[tune] trial {trial_name(lr, ent)}: {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
                if subprocess.run(cmd).returncode != 0:
                    return cli.fail(f"trial {trial_name(lr, ent)} failed; rerun the same command to go on")
    out = report(args)
    print(out["text"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
