"""Collect finished sweeps into docs/results.md: tables, figures and raw CSVs, nothing by hand.

    python -m experiments.report sweeps/hill sweeps/flat sweeps/defense --out docs

For each sweep directory this first re-summarises the sweep from its runs' metrics (as
`experiments.sweep` does at the end of a sweep), then copies summary.csv, curves.csv,
scripted.json, curves.png and vs_k.png to OUT/results/MAP_*, and writes OUT/results.md. That
file holds, per map, the command that re-runs the sweep, its total wall-clock and the summary
table, all read from the sweep's files. The discussion of the paper's claims comes from a
hand-written file (`--claims`, default OUT/results/claims.md), which quotes those tables and is
inserted as it is.

Issue 14's products go in too: `--tune DIR` (a grid of `experiments.tune`: its table and picks)
and `--compare DIR` (what `experiments.compare --out DIR` wrote: episodes to 80 %, the ratios with
their intervals, each seed's Wilson interval, Figure 3 against episodes). A directory inside OUT is
linked where it is; one outside is copied to OUT/results/ first.

    python -m experiments.report sweeps/hill_k --tune docs/results/i14/tune_hill \
        --compare docs/results/i14/hill --compare docs/results/i14/flat --out docs
"""

from __future__ import annotations

import csv
import os
import shutil
import sys

from marl_cluster import cli, runs, summaries

# env fields whose defaults have changed or may change; a sweep run under another value gets a
# --set in its re-run command, so the command still reproduces it
PINNED_ENV_FIELDS = ("stance", "approach_shaping", "action_scale", "kmeans_iters", "terrain_channel",
                     "win_bonus", "loss_penalty", "timeout_penalty", "spawn_spread")


def pinned_defaults(sweep_dir: str, ident: dict) -> list[str]:
    """`env.FIELD=VALUE` for every pinned env field in which the sweep's runs differ from today's
    default and that the sweep did not --set itself."""
    import dataclasses

    from marl_cluster.config import EnvConfig
    from marl_cluster.env import default_train_config

    # what a run of this sweep would get today, and what a field absent from an old config.json
    # was when it ran (the field did not exist yet: its dataclass default)
    defaults = dataclasses.asdict(default_train_config(ident["map"], ident.get("preset", "fast")).env)
    absent = {f.name: f.default for f in dataclasses.fields(EnvConfig)}
    for c in ident["configurations"]:
        path = os.path.join(sweep_dir, c["name"], "config.json")
        if os.path.exists(path):
            env = runs.read_json(path).get("env")
            if not isinstance(env, dict):
                raise ValueError(f"{path} has no 'env' section: it is not a config.json experiments.run wrote")
            break
    else:
        return []
    given = {item.split("=", 1)[0] for item in ident.get("set", [])}
    out = []
    for name in PINNED_ENV_FIELDS:
        value = env.get(name, absent.get(name))
        if name in defaults and value != defaults[name] and f"env.{name}" not in given:
            out.append(f"env.{name}={value}")
    return out


def command(ident: dict, out: str, sweep_dir: str | None = None) -> str:
    """The command line that re-runs a sweep, rebuilt from its sweep.json (and, given the sweep
    directory, its runs' configs: see `pinned_defaults`)."""
    ks = [c["k"] for c in ident["configurations"] if c["decomposition"] == "kmeans"]
    parts = ["python -m experiments.sweep", ident["map"]]
    if ks:
        parts += ["--k", *map(str, ks)]
    if any(c["decomposition"] == "independent" for c in ident["configurations"]):
        parts.append("--independent")
    grids = [c for c in ident["configurations"] if c["decomposition"] in ("grid", "army_grid")]
    for c in grids:
        parts.append("--grid" if c["decomposition"] == "grid" else "--army-grid")
    if grids:
        parts += ["--grid-k", str(grids[0]["k"])]
    parts += ["--seeds", str(ident["seeds"])]
    for flag, key in (("--total-steps", "total_steps"), ("--battles", "battles"),
                      ("--updates-per-chunk", "updates_per_chunk"), ("--eval-episodes", "eval_episodes")):
        if ident.get(key) is not None:
            parts += [flag, str(ident[key])]
    if ident["preset"] != "fast":
        parts += ["--preset", ident["preset"]]
    for item in list(ident.get("set", [])) + (pinned_defaults(sweep_dir, ident) if sweep_dir else []):
        parts += ["--set", item]
    parts += ["--out", out]
    return " ".join(parts)


def return_table(curves_csv: str) -> str:
    """Per configuration, the mean return over seeds (each seed's over its last 100 episodes) at
    its first and last chunk with finished episodes, and the first step at which that mean reached
    the independent configuration's final mean return (the paper's "converges in fewer episodes",
    read on the return curve)."""
    import math
    from collections import defaultdict

    from marl_cluster.metrics import over_last_episodes

    with open(curves_csv, newline="") as f:
        raw = list(csv.DictReader(f))
    order = list(dict.fromkeys(r["config"] for r in raw))
    rows = []
    for c in order:
        mine = [{k: (v if k in ("config", "decomposition") else float(v)) for k, v in r.items()}
                for r in raw if r["config"] == c]
        rows += over_last_episodes(mine)
    by = defaultdict(lambda: defaultdict(list))
    for r in rows:
        v = r["mean_return"]
        if math.isfinite(v):
            by[r["config"]][int(float(r["env_steps"]))].append(v)
    curves = {c: sorted((s, sum(v) / len(v)) for s, v in by[c].items()) for c in order if by[c]}
    ref = curves.get("independent")
    target = ref[-1][1] if ref else None
    head = "| configuration | return, first chunk | return, last chunk | change |"
    head += " steps to reach independent's final return |" if target is not None else ""
    lines = [head, "|---|---|---|---|" + ("---|" if target is not None else "")]
    for c, pts in curves.items():
        line = f"| {c} | {pts[0][1]:.2f} (at {pts[0][0]:,}) | {pts[-1][1]:.2f} (at {pts[-1][0]:,}) | " \
               f"{pts[-1][1] - pts[0][1]:+.2f} |"
        if target is not None:
            hit = next((s for s, v in pts if v >= target), None)
            line += f" {hit:,} |" if hit is not None else " not reached |"
        lines.append(line)
    note = ("Mean episode return over seeds, each seed's over its last 100 episodes (the task's return, "
            "without the shaping term).")
    if target is not None:
        note += f" Independent's final mean return is {target:.2f}."
    return note + "\n\n" + "\n".join(lines)


def map_section(sweep_dir: str, results_dir: str) -> tuple[str, str]:
    """Copy one sweep's artefacts; returns (map name, its markdown section)."""
    ident = runs.read_json(os.path.join(sweep_dir, "sweep.json"))
    for key in ("map", "configurations", "seeds", "preset"):
        if key not in ident:
            raise ValueError(f"{sweep_dir}/sweep.json lacks {key!r}: it is not a sweep.json experiments.sweep wrote")
    # re-summarise from the runs' own metrics first, so every table and plot comes from today's
    # summarising code even for a sweep that finished before it changed
    scripted = None
    if os.path.exists(os.path.join(sweep_dir, "scripted.json")):
        scripted = runs.read_json(os.path.join(sweep_dir, "scripted.json"))
    summaries.write_outputs(sweep_dir, ident["configurations"], scripted, ident["map"])
    # files are named after the sweep directory, so two sweeps of one map (e.g. defense and a k
    # sweep of it in defense_k) keep their own figures
    name = os.path.basename(os.path.normpath(sweep_dir))
    title = name if name == ident["map"] else f"{name} ({ident['map']})"
    for src, dst in (("summary.csv", "summary.csv"), ("curves.csv", "curves.csv"), ("scripted.json", "scripted.json"),
                     ("curves.png", "curves.png"), ("curves_episodes.png", "curves_episodes.png"),
                     ("vs_k.png", "vs_k.png")):
        if os.path.exists(os.path.join(sweep_dir, src)):
            shutil.copyfile(os.path.join(sweep_dir, src), os.path.join(results_dir, f"{name}_{dst}"))
    with open(os.path.join(sweep_dir, "summary.csv")) as f:
        rows = list(csv.DictReader(f))
    summary = []
    for r in rows:
        d = {}
        for k, v in r.items():
            try:
                d[k] = int(v) if k in ("k", "seeds", "env_steps", "seeds_reaching_80") else float(v)
            except ValueError:
                d[k] = v
        summary.append(d)
    finished = len(summary)
    asked = len(ident["configurations"])
    wall = sum(s["train_wall_s"] for s in summary)
    # each configuration's launch.json names the machine it trained on (runs.run_machine)
    machines = sorted({runs.run_machine(os.path.join(sweep_dir, c["name"])) for c in ident["configurations"]} - {""})
    ran_on = f"Ran on {' and '.join(machines)}." if machines else "Its machine is not recorded."
    lines = [
        f"### {title}",
        "",
        f"`{command(ident, os.path.join('sweeps', name), sweep_dir)}`",
        "",
        f"{finished} of {asked} configurations finished; together they trained for {wall / 60:.1f} min "
        f"(sum of the configurations' wall-clock, evaluation included). {ran_on}",
        "",
        summaries.markdown_table(summary, scripted).rstrip(),
        "",
        return_table(os.path.join(sweep_dir, "curves.csv")),
        "",
        f"![{name}: return and win rate against steps](results/{name}_curves.png)",
        "",
    ]
    if os.path.exists(os.path.join(results_dir, f"{name}_curves_episodes.png")):
        lines += [f"![{name}: return and win rate against episodes](results/{name}_curves_episodes.png)", ""]
    if os.path.exists(os.path.join(results_dir, f"{name}_vs_k.png")) and len({s["k"] for s in summary}) > 2:
        lines += [f"![{name}: against k](results/{name}_vs_k.png)", ""]
    raw = ", ".join(f"[`{name}_{f}`](results/{name}_{f})" for f in ("summary.csv", "curves.csv", "scripted.json"))
    lines += [f"Raw data: {raw}.", ""]
    return name, "\n".join(lines)


LANE_COLUMNS = (
    ("win_rate", "win rate"),
    ("allocation_corr", "corr(ally split, enemy split)"),
    ("allocation_error", "mean abs(ally split − enemy split)"),
    ("in_centre_at_contact", "at the point at contact"),
    ("reserve_share", "out of reach after contact"),
    ("reserve_to_weaker", "free allies joining the weaker side"),
    ("reserve_to_other", "... the other side"),
)


def lanes_section(lanes_dir: str, results_dir: str) -> str:
    """Copy experiments.lanes' lanes.json / lanes.png as results/NAME.json / NAME.png, NAME being
    the analysis directory's name (so two analyses of one map do not overwrite each other); returns
    the markdown section."""
    d = runs.read_json(os.path.join(lanes_dir, "lanes.json"))
    for key in ("map", "runs", "episodes", "lookahead", "policies"):
        if key not in d:
            raise ValueError(f"{lanes_dir}/lanes.json lacks {key!r}: it is not a lanes.json experiments.lanes wrote")
    name = os.path.basename(os.path.normpath(lanes_dir))
    shutil.copyfile(os.path.join(lanes_dir, "lanes.json"), os.path.join(results_dir, f"{name}.json"))
    if os.path.exists(os.path.join(lanes_dir, "lanes.png")):
        shutil.copyfile(os.path.join(lanes_dir, "lanes.png"), os.path.join(results_dir, f"{name}.png"))

    def cell(v):
        return "–" if v is None else f"{v:.2f}"

    run_dirs = " ".join(d["runs"])
    lines = [
        f"### Behaviour on {d['map']} ({name}): lanes, reserve, reinforcement",
        "",
        f"`python -m experiments.lanes {run_dirs} --episodes {d['episodes']} --lookahead {d['lookahead']}`",
        "",
        f"{d['episodes']} episodes per policy and seed from the usual spawn (trained policies sample their "
        f"actions). 'Ally split' is the share of the allies committed to a lane that are in the left one, "
        f"at the first decision in which anyone is hit; 'out of reach' is averaged over the "
        f"{d['lookahead']} decisions after contact; 'free allies joining' counts the allies out of reach at "
        f"contact that come within reach of an enemy in those {d['lookahead']} decisions, by side (the "
        "weaker side has more living enemies per engaged ally at contact).",
        "",
        "| policy | " + " | ".join(h for _, h in LANE_COLUMNS) + " |",
        "|---|" + "---|" * len(LANE_COLUMNS),
    ]
    for label, summ in d["policies"].items():
        lines.append(f"| {label} | " + " | ".join(cell(summ.get(k)) for k, _ in LANE_COLUMNS) + " |")
    lines += ["", f"![{name}](results/{name}.png)", "",
              f"Raw data: [`{name}.json`](results/{name}.json).", ""]
    return "\n".join(lines)


def _place(src_dir: str, files: tuple[str, ...], name: str, out: str, results_dir: str) -> dict[str, str]:
    """Where each of `files` of `src_dir` is linked from OUT/results.md: in place when `src_dir` lies
    inside OUT (a directory already committed under docs/), otherwise copied to results/NAME_FILE."""
    rel = os.path.relpath(src_dir, out)
    inside = not rel.startswith(os.pardir) and not os.path.isabs(rel)
    links = {}
    for f in files:
        path = os.path.join(src_dir, f)
        if not os.path.exists(path):
            continue
        if inside:
            links[f] = os.path.join(rel, f).replace(os.sep, "/")
        else:
            shutil.copyfile(path, os.path.join(results_dir, f"{name}_{f}"))
            links[f] = f"results/{name}_{f}"
    return links


def tune_section(tune_dir: str, out: str, results_dir: str) -> str:
    """The tuning grid of `experiments.tune` (its tune.json, rewritten from the trials' summaries
    first when they are there): the command, the table of every trial and each decomposition's pick."""
    from experiments import tune

    d = runs.read_json(os.path.join(tune_dir, "tune.json"))
    for key in ("map", "lrs", "ent_coefs", "k", "seeds", "total_steps", "picks", "trials_finished", "trials_asked"):
        if key not in d:
            raise ValueError(f"{tune_dir}/tune.json lacks {key!r}: it is not a tune.json experiments.tune wrote")
    name = os.path.basename(os.path.normpath(tune_dir))
    cmd = (f"python -m experiments.tune {d['map']} --lrs {' '.join(f'{v:g}' for v in d['lrs'])} "
           f"--ent-coefs {' '.join(f'{v:g}' for v in d['ent_coefs'])} --k {d['k']} --seeds {d['seeds']} "
           f"--total-steps {d['total_steps']} --out {os.path.join('/work/runs', name)}")
    rows = d.get("rows", [])
    picks = {dec: next((r for r in rows if r["decomposition"] == dec and r["lr"] == p["lr"]
                        and r["ent_coef"] == p["ent_coef"]), None) for dec, p in d["picks"].items()}
    links = _place(tune_dir, ("tune.json", "tune.md"), name, out, results_dir)
    picked = "; ".join(f"{dec}: lr {p['lr']:g}, entropy coefficient {p['ent_coef']:g}"
                       for dec, p in d["picks"].items()) or "none yet"
    lines = [
        f"### Tuning on {d['map']} ({name})",
        "",
        f"`{cmd}`",
        "",
        f"Trials finished: {tune.finished_text(d) or 'none'}; {d['seeds']} seeds each, "
        f"{d['total_steps']:,} decisions a seed. The pick per decomposition is the setting with the best "
        "mean evaluation win rate by the mode, ties to fewer median episodes to 80 %. Picks: " + picked + ".",
        "",
        tune.markdown(rows, {dec: r for dec, r in picks.items() if r is not None}).rstrip(),
        "",
        "Raw data: " + ", ".join(f"[`{os.path.basename(v)}`]({v})" for v in links.values()) + ".",
        "",
    ]
    return "\n".join(lines)


def compare_section(compare_dir: str, out: str, results_dir: str) -> str:
    """What `experiments.compare --out DIR` wrote, its heading demoted under the map's, with Figure 3
    against episodes and decisions."""
    path = os.path.join(compare_dir, "compare.md")
    try:
        with open(path) as f:
            body = f.read().strip()
    except OSError as e:
        raise ValueError(f"{path} cannot be read: {e}") from None
    if not body.startswith("# "):
        raise ValueError(f"{path} does not start with a '# ' heading: it is not a compare.md experiments.compare wrote")
    # every map's directory is `compare`: name a copy after its parent too, so maps don't collide
    name = "_".join(os.path.normpath(os.path.abspath(compare_dir)).split(os.sep)[-2:])
    links = _place(compare_dir, ("compare.md", "seeds.csv", "curves_episodes.png", "curves.png"), name, out,
                   results_dir)
    rel = os.path.relpath(compare_dir, out).replace(os.sep, "/")
    where = compare_dir if rel.startswith(os.pardir) else rel
    lines = ["###" + body.split("\n", 1)[0][1:] + f" (`{where}`)", "", body.split("\n", 1)[1].strip() if "\n" in body
             else "", ""]
    for f, what in (("curves_episodes.png", "against episodes"), ("curves.png", "against decisions")):
        if f in links:
            lines += [f"![{name}: each seed and their mean, {what}]({links[f]})", ""]
    raw = [f"[`{os.path.basename(v)}`]({v})" for f, v in links.items() if f.endswith((".csv", ".md"))]
    lines += ["Raw data: " + ", ".join(raw) + ".", ""]
    return "\n".join(lines)


# what the sweep tables' columns mean (only where there are sweeps)
SWEEP_COLUMNS = (
    "In the sweep tables the final win rate is each seed's win rate over its last 100 episodes (the paper's "
    "window: the last chunks of updates whose episodes add up to at least 100), as mean ± sd "
    "and min–max over seeds. 'Evaluation' plays each seed's final policy from the usual spawn, "
    "by the mode of its actions and by sampling them. Steps, episodes and wall-clock to 80 % "
    "are medians over the seeds that got there (at a seed's first full 100-episode window at 80 % "
    "or above). Decisions/s is the median over chunks, for all seeds together. Peak RSS is the "
    "configuration's process. 'Scripted' lines are `experiments.evaluate` over 1,000 episodes."
)


def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(prog="python -m experiments.report", description=__doc__.splitlines()[0])
    ap.add_argument("sweeps", nargs="*", help="sweep directories written by experiments.sweep")
    ap.add_argument("--out", default="docs", help="where results.md and results/ go")
    ap.add_argument("--claims", default=None, help="hand-written discussion (default OUT/results/claims.md)")
    ap.add_argument("--lanes", action="append", default=[], metavar="DIR",
                    help="a directory written by experiments.lanes (lanes.json, lanes.png) to include")
    ap.add_argument("--tune", action="append", default=[], metavar="DIR",
                    help="a grid directory of experiments.tune (tune.json) to include")
    ap.add_argument("--compare", action="append", default=[], metavar="DIR",
                    help="a directory written by experiments.compare --out (compare.md) to include")
    args = ap.parse_args(argv)
    if not (args.sweeps or args.tune or args.compare):
        ap.error("nothing to report: give sweep directories, --tune or --compare")
    for dirs, name, what in ((args.sweeps, "summary.csv", "finished sweep"),
                             (args.lanes, "lanes.json", "lane analysis"),
                             (args.tune, "tune.json", "tuning grid (experiments.tune --report-only writes it)"),
                             (args.compare, "compare.md", "comparison (experiments.compare --out writes it)")):
        for d in dirs:
            if not os.path.exists(os.path.join(d, name)):
                ap.error(f"{d} holds no {what}: no {name}")
    results_dir = os.path.join(args.out, "results")
    os.makedirs(results_dir, exist_ok=True)
    claims_path = args.claims or os.path.join(results_dir, "claims.md")
    try:
        sections = [tune_section(d, args.out, results_dir) for d in args.tune]
        sections += [compare_section(d, args.out, results_dir) for d in args.compare]
        sections += [map_section(d, results_dir)[1] for d in args.sweeps]
        sections += [lanes_section(d, results_dir) for d in args.lanes]
    except ValueError as e:
        return cli.fail(e)
    generated_by = (args.sweeps + [f"--tune {d}" for d in args.tune] + [f"--compare {d}" for d in args.compare]
                    + [f"--lanes {d}" for d in args.lanes] + ([f"--claims {args.claims}"] if args.claims else []))
    text = [
        "# Results: clustered vs independent control",
        "",
        f"Generated by `python -m experiments.report {' '.join(generated_by)} "
        f"--out {args.out}` from the files it names; "
        "the discussion below the tables is hand-written from them.",
        "",
        "Each section names the machines its runs trained on; a wall-clock is compared only with one "
        "from the same machine.",
        "",
        *([SWEEP_COLUMNS, ""] if args.sweeps else []),
        "## Runs",
        "",
        *sections,
    ]
    if os.path.exists(claims_path):
        with open(claims_path) as f:
            text += ["## The paper's claims", "", f.read().strip(), ""]
    with open(os.path.join(args.out, "results.md"), "w") as f:
        f.write("\n".join(text) + "\n")
    print(f"wrote {os.path.join(args.out, 'results.md')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
