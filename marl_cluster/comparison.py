"""The paper's comparison from single-seed runs (issue 14): configurations of one map, each a set of
`experiments.run` directories (one seed each), compared by episodes to an 80 % training win rate.

A configuration is named by its directories: `kmeans_k4_s0`, `kmeans_k4_s1`, ... are seeds 0, 1 of
`kmeans_k4` (the trailing `_sN` is dropped). For each configuration: its seeds' episodes to 80 %
(a seed that never got there enters at the episodes it had, censored, `stats.censored_episodes`),
each seed's final evaluation by the mode with its Wilson interval, and the ratio of the reference's
mean episodes to 80 % (the independent agent's, by default) over its own, with a bootstrap 95 %
interval over seeds (`stats.bootstrap_ratio`). Figure 3 against episodes, a thin line per seed.

Wall-clock to 80 % (launch to the first 80 % window, compiles and mode checks included) counts only
for a seed whose clock is a measurement: launched once, or resumed with every launch recorded in
launch.json (its clock is then summed over the launches, `summaries.run_clock`), on one machine that
nothing else used. A run that shared the machine says so in a file `shared_machine.txt` in its
directory (one line: what ran beside it, and when), written by whoever knows; its wall-clock is then
left out, and the tables say how many seeds each figure rests on. Clocks from different machines
(`runs.run_machine`: recorded in launch.json, or by hand in machine.txt) are never averaged or set
in one ratio: each machine has its own wall-clock table.

Why per-seed directories and not a sweep's vmapped seeds: each seed resumes on its own, and each is
exactly the default command's run (`python -m experiments.run MAP --seed N ...`).
"""

from __future__ import annotations

import csv
import math
import os
import re

from marl_cluster import runs, stats, summaries

REFERENCE = "independent"  # the configuration whose episodes are the ratio's numerator
SHARED = runs.SHARED  # in a run directory: its wall-clock is no measurement (what shared the machine)
_SEED_SUFFIX = re.compile(r"^(?P<config>.+)_s(?P<seed>\d+)$")


def config_name(run_dir: str) -> str:
    """`.../kmeans_k4_s3` -> 'kmeans_k4'; a directory without the `_sN` suffix is its own name."""
    base = os.path.basename(os.path.normpath(run_dir))
    m = _SEED_SUFFIX.match(base)
    return m.group("config") if m else base


def expand(paths: list[str]) -> list[str]:
    """Run directories from the arguments: a directory holding config.json is a run; any other
    directory stands for the runs directly inside it (sorted). A ValueError names an argument that
    is neither or holds no run."""
    out = []
    for p in paths:
        if os.path.isfile(os.path.join(p, "config.json")):
            out.append(p)
            continue
        if not os.path.isdir(p):
            raise ValueError(f"{p}: no such run directory")
        inside = sorted(os.path.join(p, d) for d in os.listdir(p) if os.path.isfile(os.path.join(p, d, "config.json")))
        if not inside:
            raise ValueError(f"{p} holds no run (no config.json in it or in the directories directly inside it)")
        out.extend(inside)
    return out


def seed_row(run_dir: str) -> dict:
    """One run as a row: `summaries.run_row`'s columns plus its configuration's name, its
    decomposition and k (`run_row`'s groups), the episodes it trained
    on, its episodes to 80 % as a `stats.Censored` (`to80`), and its wall-clock to 80 % in
    seconds (`wall_to80`: a `stats.Censored`, censored at launch-to-end for a seed that never
    got there, and summed over its launches where it was resumed (`summaries.run_clock`); None
    when `clock` is not "idle" but "resumed" (launches not recorded), "machines differ"
    (launches on two machines), "shared", with `shared` the reason read from SHARED, or
    "unrecorded"), and the machine it was launched on (`machine`, '' where unrecorded)."""
    from marl_cluster.runs import load_config, read_metrics, run_machine

    row = summaries.run_row(run_dir)
    cfg = load_config(run_dir)
    episodes = float(sum(float(r["episodes"]) for r in read_metrics(run_dir)))
    reached = row["episodes_to_80"]
    shared_path = os.path.join(run_dir, SHARED)
    shared = ""
    if os.path.exists(shared_path):
        with open(shared_path) as f:
            shared = " ".join(f.read().split()) or "(no reason given)"
    # "resumed": launches that were not recorded (summaries.run_clock); "unrecorded": an eval.json
    # from before launch_to_train_end_s was written
    clock = ("resumed" if row["resumed"] and not row["launches"] else "machines differ" if len(row["machines"]) > 1
             else "shared" if shared else "unrecorded" if not math.isfinite(row["launch_to_train_end_s"]) else "idle")
    wall = None
    if clock == "idle":
        hit = row["wall_to_80_s"]
        wall = (stats.Censored(float(hit), False) if math.isfinite(hit)
                else stats.Censored(float(row["launch_to_train_end_s"]), True))
    row.update(config=config_name(run_dir), decomposition=cfg.env.decomposition, k=row["groups"],
               train_episodes=episodes, to80=stats.censored_episodes(reached if math.isfinite(reached) else None,
                                                                    episodes),
               mode_to80=mode_episodes_to(run_dir, 0.8, episodes), clock=clock, shared=shared, wall_to80=wall,
               machine=row["machines"][0] if row["machines"] else run_machine(run_dir))
    return row


def mode_episodes_to(run_dir: str, target: float, episodes: float) -> stats.Censored | None:
    """The training episodes seed 0 had had at the first mode check whose win rate reached
    `target`; censored at `episodes` (all it trained on) if none did; None for a run without
    periodic mode checks (mode_checks.csv, `experiments.run --mode-check-every`).

    The stop rule's checks count too: each is the same measurement (the policy by the mode on
    fresh battles at one update), made when the training win rate passes the target. A run from
    before they were written to mode_checks.csv has them only in eval.json (`stop_checks`), and
    their training episodes are read from metrics.csv. Without them a seed solved by the mode
    between two periodic checks would enter as never having got there."""
    from marl_cluster.metrics import MODE_CHECK_COLUMNS, read_csv
    from marl_cluster.runs import read_json, read_metrics

    path = os.path.join(run_dir, "mode_checks.csv")
    if not os.path.exists(path):
        return None
    checks = [(r["update"], r["train_episodes"], r["win_rate"]) for r in read_csv(path, MODE_CHECK_COLUMNS)
              if r["seed"] == 0]
    ev_path = os.path.join(run_dir, "eval.json")
    stop_checks = read_json(ev_path).get("stop_checks", []) if os.path.exists(ev_path) else []
    if stop_checks:
        so_far, total = {}, 0.0  # seed 0's training episodes through each update
        for r in sorted((r for r in read_metrics(run_dir) if r["seed"] == 0), key=lambda r: r["update"]):
            total += float(r["episodes"])
            so_far[int(r["update"])] = total
        checks += [(c["update"], so_far[c["update"]], c["mode_win_rates"][0]) for c in stop_checks
                   if c["update"] in so_far]
    hit = next((eps for _, eps, win in sorted(checks) if win >= target), None)
    return stats.censored_episodes(hit, episodes)


def group(rows: list[dict]) -> dict[str, list[dict]]:
    """Rows by configuration, in the order each first appears; a ValueError if they span several
    maps or one configuration has a seed twice."""
    maps = sorted({r["map"] for r in rows})
    if len(maps) > 1:
        raise ValueError(f"a comparison is of one map; these runs are of {maps}")
    out: dict[str, list[dict]] = {}
    for r in rows:
        mine = out.setdefault(r["config"], [])
        if any(o["seed"] == r["seed"] for o in mine):
            raise ValueError(f"configuration {r['config']!r} has seed {r['seed']} twice ({r['run']})")
        mine.append(r)
    return out


def config_summary(name: str, rows: list[dict], reference: list[dict] | None) -> dict:
    """One configuration over its seeds: seeds, how many reached 80 %, the mean and sample SD of
    episodes to 80 % (censored seeds at their lower bound), the mean evaluation by the mode and
    sampled, how many seeds won >= 90 % by the mode, and the reference's ratio over it (None for the
    reference itself or when there is none)."""
    import numpy as np

    to80 = [r["to80"] for r in rows]
    ratio = stats.bootstrap_ratio([r["to80"] for r in reference], to80) if reference and reference is not rows else None
    return {
        "config": name, "decomposition": rows[0]["decomposition"], "k": rows[0]["k"], "seeds": len(rows),
        "reached_80": sum(not c.censored for c in to80), "censored": sum(c.censored for c in to80),
        "episodes_to_80_mean": float(np.mean([c.value for c in to80])),
        "episodes_to_80_sd": stats.sample_sd([c.value for c in to80]),
        "eval_mode_mean": float(np.mean([r["mode"] for r in rows])),
        "eval_sampled_mean": float(np.mean([r["sampled"] for r in rows])),
        "won_90": sum(r["mode"] >= 0.9 for r in rows), "ratio": ratio,
    }


def _episodes(value: float) -> str:
    return f"{value:,.0f}"


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:,.1f} min"


def _censored_cell(c: stats.Censored | None, fmt=_episodes) -> str:
    if c is None:
        return "–"
    return f"≥ {fmt(c.value)} (never reached)" if c.censored else fmt(c.value)


def _mean_and_ratio(values: list[stats.Censored], ref: list[stats.Censored] | None, fmt) -> tuple[str, str]:
    """The cells 'mean ± SD (n censored)' of one configuration's seeds and the reference's bootstrap
    ratio over them ('–' without a reference)."""
    import numpy as np

    sd = stats.sample_sd([x.value for x in values])
    cens = sum(x.censored for x in values)
    mean = (f"{fmt(float(np.mean([x.value for x in values])))}{f' ± {fmt(sd)}' if math.isfinite(sd) else ''}"
            f"{f' ({cens} censored)' if cens else ''}")
    return mean, stats.bootstrap_ratio(ref, values).text() if ref else "–"


def mode_table(groups: dict[str, list[dict]], reference: str) -> str:
    """Per configuration whose every seed made periodic mode checks: the training episodes until
    the mode first won 80 % of a check (censored seeds at their lower bound), with the reference's
    ratio over it; '' when no configuration has them."""
    have = {n: rows for n, rows in groups.items() if all(r["mode_to80"] is not None for r in rows)}
    if not have:
        return ""
    ref = have.get(reference)
    text = ("\nBy the mode: training episodes until each seed's policy, by the mode of its actions, first won "
            "80 % of a check: the periodic ones (`experiments.run --mode-check-every`) and the stop rule's, "
            "which run only once the training win rate passes its target.\n\n"
            f"| configuration | seeds | reached 80 % | episodes, mean ± SD | {reference} ÷ this (bootstrap 95 % "
            "interval) |\n|---|---|---|---|---|\n")
    for name, rows in have.items():
        c = [r["mode_to80"] for r in rows]
        mean, ratio = _mean_and_ratio(c, [r["mode_to80"] for r in ref] if ref and ref is not rows else None, _episodes)
        text += f"| {name} | {len(rows)} | {sum(not x.censored for x in c)} | {mean} | {ratio} |\n"
    return text


def wall_table(groups: dict[str, list[dict]], reference: str) -> str:
    """Per configuration: wall-clock from launch to 80 % over the seeds whose clock is a measurement
    (mean ± SD; a seed that never got there at its launch-to-end, a lower bound), the reference's
    ratio over it with its bootstrap interval, and the median over the same seeds of each one's
    median decisions/s a chunk. One table per machine the measured clocks come from, so that no
    mean or ratio mixes machines."""
    import numpy as np

    measured = [r for rows in groups.values() for r in rows if r["wall_to80"] is not None]
    machines = list(dict.fromkeys(r["machine"] for r in measured)) or [""]
    text = ("\nWall-clock: launch to the first 80 % window (compiles and mode checks included), over the seeds "
            f"whose clock is a measurement: one launch, nothing else on the machine (a run that shared it has a "
            f"`{SHARED}` saying what and when)")
    text += (f", all on {machines[0] or 'an unrecorded machine'}.\n" if len(machines) == 1 else
             f", on {len(machines)} machines: a table for each, since a clock from one is no measure of another.\n")
    for m in machines:
        if len(machines) > 1:
            text += f"\nOn {m or 'an unrecorded machine'}:\n"

        def here(r: dict, m: str = m) -> bool:
            return r["wall_to80"] is not None and r["machine"] == m

        ref = [r["wall_to80"] for r in groups.get(reference, []) if here(r)]
        text += (f"\n| configuration | seeds with a measured clock | wall-clock to 80 %, mean ± SD | {reference} ÷ "
                 "this (bootstrap 95 % interval) | decisions/s a chunk, median |\n|---|---|---|---|---|\n")
        for name, rows in groups.items():
            mine = [r for r in rows if here(r)]
            why = ["elsewhere" if r["wall_to80"] is not None else r["clock"] for r in rows if not here(r)]
            why += ["summed" for r in mine if r["launches"] > 1]
            words = {"elsewhere": "on another machine", "machines differ": "resumed on another machine",
                     "summed": "summed over its launches"}
            note = ", ".join(f"{why.count(c)} {words.get(c, c)}" for c in
                             ("summed", "resumed", "machines differ", "shared", "unrecorded", "elsewhere")
                             if why.count(c))
            seeds = f"{len(mine)} of {len(rows)}{f' ({note})' if note else ''}"
            if not mine:
                text += f"| {name} | {seeds} | – | – | – |\n"
                continue
            mean, ratio = _mean_and_ratio([r["wall_to80"] for r in mine], ref if name != reference else None,
                                          _minutes)
            rate = float(np.median([r["median_steps_per_s"] for r in mine]))
            text += f"| {name} | {seeds} | {mean} | {ratio} | {rate:,.0f} |\n"
        text += _days_note(groups, here, reference)
    return text


def _days_note(groups: dict[str, list[dict]], here, reference: str) -> str:
    """Which UTC days each configuration's measured clocks (`here(row)`) were launched on, and a
    warning where the reference's and a configuration's share no day: this machine's speed drifts
    by up to 2x between sittings, which such a ratio takes in along with the configurations' own
    difference. '' when no launch was recorded with its time."""
    days = {name: sorted({d for r in rows if here(r) for d in r.get("days", [])}) for name, rows in groups.items()}
    days = {name: d for name, d in days.items() if d}
    if not days:
        return ""
    text = "\nLaunched (UTC days): " + "; ".join(f"{name} {', '.join(d)}" for name, d in days.items()) + "."
    ref = set(days.get(reference, []))
    apart = [name for name, d in days.items() if name != reference and ref and not ref & set(d)]
    if apart:
        text += (f" {reference}'s clocks and those of {', '.join(apart)} come from different days: the machine's "
                 "speed drifts between sittings (up to 2× here), and their ratio takes that in; compare the chunk "
                 "rates, or measure the speed ratio in one process (`python -m benchmarks.train_throughput "
                 "--interleave`).")
    return text + "\n"


def _wall_cell(r: dict) -> str:
    if r["wall_to80"] is None:
        return f"– ({r['clock']})"
    return _censored_cell(r["wall_to80"], _minutes) + (f" ({r['launches']} launches)" if r["launches"] > 1 else "")


def markdown(groups: dict[str, list[dict]], summaries_: list[dict], reference: str) -> str:
    """The per-configuration table (with the ratio column) and the per-seed table."""
    text = ("| configuration | decomposition | k | seeds | reached 80 % | episodes to 80 %, mean ± SD | "
            f"{reference} ÷ this (bootstrap 95 % interval) | won ≥ 90 % by the mode | evaluation, mode | sampled |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n")
    for s in summaries_:
        sd = "" if not math.isfinite(s["episodes_to_80_sd"]) else f" ± {s['episodes_to_80_sd']:,.0f}"
        cens = f" ({s['censored']} censored)" if s["censored"] else ""
        ratio = "–" if s["ratio"] is None else s["ratio"].text()
        text += (f"| {s['config']} | {s['decomposition']} | {s['k']} | {s['seeds']} | {s['reached_80']} | "
                 f"{s['episodes_to_80_mean']:,.0f}{sd}{cens} | {ratio} | {s['won_90']} of {s['seeds']} | "
                 f"{s['eval_mode_mean']:.3f} | {s['eval_sampled_mean']:.3f} |\n")
    text += mode_table(groups, reference)
    text += wall_table(groups, reference)
    text += ("\n| run | configuration | seed | decisions | stopped | training episodes | episodes to 80 % | "
             "by the mode, to 80 % | wall-clock to 80 % | evaluation, mode (Wilson 95 % interval) | sampled |\n"
             "|---|---|---|---|---|---|---|---|---|---|---|\n")
    for name, rows in groups.items():
        for r in sorted(rows, key=lambda r: r["seed"]):
            lo, hi = r["mode_ci95"]
            text += (f"| {r['run']} | {name} | {r['seed']} | {r['decisions']:,} | {r['stopped']} | "
                     f"{r['train_episodes']:,.0f} | {_censored_cell(r['to80'])} | {_censored_cell(r['mode_to80'])} | "
                     f"{_wall_cell(r)} | "
                     f"{r['mode']:.3f} ({lo:.3f}–{hi:.3f}) | {r['sampled']:.3f} |\n")
    shared = [(r["run"], r["shared"]) for rows in groups.values() for r in rows if r["shared"]]
    if shared:
        text += "\nRuns that shared the machine (their wall-clock is left out):\n\n"
        text += "".join(f"- {run}: {why}\n" for run, why in sorted(shared))
    return text


SEED_COLUMNS = ["run", "config", "decomposition", "k", "seed", "decisions", "stopped", "train_episodes",
                "episodes_to_80", "censored", "mode_episodes_to_80", "mode_censored",
                "wall_to_80_s", "wall_censored", "clock", "launches", "machine", "days", "median_steps_per_s",
                "peak_rss_mib_train", "mode", "mode_lo", "mode_hi", "sampled"]


def write_seed_csv(groups: dict[str, list[dict]], path: str) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=SEED_COLUMNS)
        w.writeheader()
        for rows in groups.values():
            for r in rows:
                m, t = r["mode_to80"], r["wall_to80"]
                w.writerow({**{k: r[k] for k in SEED_COLUMNS if k in r}, "episodes_to_80": r["to80"].value,
                            "wall_to_80_s": "" if t is None else round(t.value, 1),
                            "wall_censored": "" if t is None else t.censored,
                            "censored": r["to80"].censored, "mode_episodes_to_80": "" if m is None else m.value,
                            "mode_censored": "" if m is None else m.censored,
                            "mode_lo": r["mode_ci95"][0], "mode_hi": r["mode_ci95"][1],
                            "days": " ".join(r.get("days", []))})


def curves(groups: dict[str, list[dict]], dirs: dict[str, str]) -> dict[str, list[dict]]:
    """Each configuration's window win rates and returns (`metrics.over_last_episodes`) with every
    run's rows relabelled by its seed, for `metrics.plot_curves`."""
    from marl_cluster.metrics import over_last_episodes
    from marl_cluster.runs import read_metrics

    out = {}
    for name, rows in groups.items():
        merged = []
        for r in rows:
            merged += [dict(m, seed=r["seed"]) for m in over_last_episodes(read_metrics(dirs[r["run"]]))]
        out[name] = merged
    return out


def compare(run_dirs: list[str], out: str | None, reference: str = REFERENCE) -> str:
    """The comparison's markdown; with `out`, also compare.md, seeds.csv and Figure 3 against
    episodes and decisions (curves_episodes.png, curves.png) there."""
    from marl_cluster import metrics

    rows = [seed_row(d) for d in run_dirs]
    dirs = {}
    for d, r in zip(run_dirs, rows):
        if r["run"] in dirs:
            raise ValueError(f"two run directories are named {r['run']!r} ({dirs[r['run']]} and {d})")
        dirs[r["run"]] = d
    groups = group(rows)
    ref = groups.get(reference)
    sums = [config_summary(n, g, ref) for n, g in groups.items()]
    text = f"# {rows[0]['map']}: episodes to an 80 % training win rate\n\n" + markdown(groups, sums, reference)
    if ref is None:
        text += f"\nNo configuration is named {reference!r}, so there is no ratio.\n"
    if out:
        os.makedirs(out, exist_ok=True)
        with open(os.path.join(out, "compare.md"), "w") as f:
            f.write(text)
        write_seed_csv(groups, os.path.join(out, "seeds.csv"))
        cs = curves(groups, dirs)
        title = f"{rows[0]['map']}: last 100 episodes, each seed and their mean"
        metrics.plot_curves(cs, os.path.join(out, "curves_episodes.png"), title=title, x="episodes")
        metrics.plot_curves(cs, os.path.join(out, "curves.png"), title=title)
    return text
