"""What each part costs as the army grows (issue 18's scaling study): N allies against as many
enemies on flat scaled with the army (`SimConfig.map_scale` = sqrt(N / 45), so the density and the
formations' spacing stay), from 15 to 360.

    python -m benchmarks.scaling --out docs/results/scaling                 # N = 15 45 90 180 360
    python -m benchmarks.scaling --ns 15 45 90 --max-independent 90 --out /tmp/scaling
    python -m benchmarks.scaling --plot-only --out docs/results/scaling     # redraw from rows.jsonl

Per N, each in a fresh process (`benchmarks.env_throughput`, `benchmarks.train_throughput`):
- the simulator: world steps/s of the scripted blob and the battle state's MiB, `--sim-battles`
  battles;
- training, `--train-battles` battles: decisions/s, peak RSS and the rollout buffer's bytes per
  decision for K-means with k = 4 and k = N / 11 (rounded; 4 at N = 45) and for the independent
  agent up to `--max-independent` N.

It writes `rows.jsonl` (every row as it comes, so a stopped study keeps what it measured),
`scaling.md` (the tables and, per series, the exponent b of a least-squares fit cost ~ N^b on
log-log axes) and `scaling.png` (the log-log plots). Timings are a result only on an otherwise
idle machine; quote the sitting.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys

FLAT = "flat"


def map_for(n: int) -> str:
    """The scaled flat that holds N allies (`maps.get_map` reads MAP_xS)."""
    return FLAT if n == 45 else f"{FLAT}_x{math.sqrt(n / 45):.6g}"


def kmeans_ks(n: int) -> list[int]:
    """k = 4 and k = N / 11 (the paper's 45 units in 4 groups, held as the army grows)."""
    return sorted({4, max(1, round(n / 11))})


def _json_rows(cmd: list[str]) -> list[dict]:
    print("  $ " + " ".join(cmd[2:]), file=sys.stderr, flush=True)
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        tail = (p.stderr.strip().splitlines() or ["no message"])[-1]
        print(f"  failed: {tail}", file=sys.stderr)
        return []
    return [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]


def measure_n(n: int, args) -> list[dict]:
    """Every row for one army size."""
    m = map_for(n)
    py = [sys.executable, "-m"]
    rows = []
    for r in _json_rows(py + ["benchmarks.env_throughput", "--maps", m, "--batches", str(args.sim_battles),
                              "--ticks", str(args.ticks), "--repeats", str(args.repeats), "--json"]):
        rows.append({"n": n, "part": "simulator", "series": "blob", **r})
    ks = kmeans_ks(n) + ([0] if n <= args.max_independent else [])
    for k in ks:
        for r in _json_rows(py + ["benchmarks.train_throughput", "--map", m, "--presets", args.preset, "--ks", str(k),
                                  "--battles", str(args.train_battles), "--repeats", str(args.repeats), "--json"]):
            series = "independent" if k == 0 else ("kmeans k=4" if k == 4 else "kmeans k=N/11")
            rows.append({"n": n, "part": "trainer", "series": series, "k": k, **r})
    return rows


def fit_exponent(ns, ys) -> float:
    """b of the least-squares line log y = a + b log N (nan with fewer than two points)."""
    pts = [(math.log(n), math.log(y)) for n, y in zip(ns, ys) if y > 0]
    if len(pts) < 2:
        return float("nan")
    mx = sum(x for x, _ in pts) / len(pts)
    my = sum(y for _, y in pts) / len(pts)
    sxx = sum((x - mx) ** 2 for x, _ in pts)
    return sum((x - mx) * (y - my) for x, y in pts) / sxx if sxx > 0 else float("nan")


# (part, metric, what it is, its cost form: the value itself or its reciprocal per unit of work)
METRICS = [
    ("simulator", "world_steps_per_s", "simulator: seconds per world step (1 / world steps/s)", True),
    ("simulator", "state_mb", "simulator: battle state MiB", False),
    ("trainer", "decisions_per_s", "trainer: seconds per decision (1 / decisions/s)", True),
    ("trainer", "peak_rss_mb", "trainer: peak RSS MiB", False),
    ("trainer", "buffer_bytes_per_decision", "trainer: rollout buffer bytes per decision", False),
]


def series_of(rows, part, metric, reciprocal):
    """{series: ([N...], [cost...])} sorted by N."""
    out: dict[str, tuple[list, list]] = {}
    for r in sorted((r for r in rows if r["part"] == part and metric in r), key=lambda r: r["n"]):
        ns, ys = out.setdefault(r["series"], ([], []))
        ns.append(r["n"])
        ys.append(1.0 / r[metric] if reciprocal else r[metric])
    return out


def write_report(rows: list[dict], out: str) -> None:
    """scaling.md (tables, exponents) and scaling.png (log-log plots) from the rows."""
    lines = ["# Cost against army size (flat scaled with the army)", "",
             "Written by `python -m benchmarks.scaling`; every number is in `rows.jsonl`.", ""]
    sim = sorted((r for r in rows if r["part"] == "simulator"), key=lambda r: r["n"])
    if sim:
        lines += ["| N | map | battles | world steps/s | battle state MiB | peak RSS MiB |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {r['n']} | {r['map']} | {r['batch']} | {r['world_steps_per_s']:,.0f} | {r['state_mb']:.2f} | "
                  f"{r['peak_rss_mb']:,.0f} |" for r in sim]
        lines.append("")
    tr = sorted((r for r in rows if r["part"] == "trainer"), key=lambda r: (r["n"], r["series"]))
    if tr:
        lines += ["| N | decomposition | groups | battles | decisions/s | peak RSS MiB | buffer bytes per decision |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {r['n']} | {r['series']} | {r['groups']} | {r['battles']} | {r['decisions_per_s']:,.0f} | "
                  f"{r['peak_rss_mb']:,.0f} | {r['buffer_bytes_per_decision']:,.0f} |" for r in tr]
        lines.append("")
    lines += ["Exponents b of cost ~ N^b (least squares on log-log axes):", "",
              "| cost | series | N | b |", "|---|---|---|---|"]
    for part, metric, what, recip in METRICS:
        for name, (ns, ys) in series_of(rows, part, metric, recip).items():
            lines.append(f"| {what} | {name} | {', '.join(map(str, ns))} | {fit_exponent(ns, ys):.2f} |")
    with open(os.path.join(out, "scaling.md"), "w") as f:
        f.write("\n".join(lines) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    all_ns = sorted({r["n"] for r in rows})
    for ax, (part, metric, what, recip) in zip(axes.flat, METRICS):
        for name, (ns, ys) in series_of(rows, part, metric, recip).items():
            ax.loglog(ns, ys, "o-", label=f"{name} (b = {fit_exponent(ns, ys):.2f})")
        ax.set_xticks(all_ns, [str(n) for n in all_ns])
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_title(what, fontsize=9)
        ax.set_xlabel("allies N (as many enemies)")
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
    for ax in list(axes.flat)[len(METRICS):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "scaling.png"), dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.scaling", description=__doc__.splitlines()[0])
    ap.add_argument("--ns", nargs="+", type=int, default=[15, 45, 90, 180, 360], help="army sizes")
    ap.add_argument("--max-independent", type=int, default=180, help="the largest N the independent agent runs at")
    ap.add_argument("--sim-battles", type=int, default=64)
    ap.add_argument("--train-battles", type=int, default=64)
    ap.add_argument("--ticks", type=int, default=160)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--out", required=True, help="directory for rows.jsonl, scaling.md and scaling.png")
    ap.add_argument("--plot-only", action="store_true", help="redraw scaling.md and scaling.png from rows.jsonl")
    args = ap.parse_args(argv)
    for name in ("sim_battles", "train_battles", "ticks", "repeats"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if any(n < 1 for n in args.ns):
        ap.error(f"--ns must all be >= 1, got {args.ns}")
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "rows.jsonl")
    if not args.plot_only:
        for n in args.ns:
            for row in measure_n(n, args):
                with open(path, "a") as f:
                    f.write(json.dumps(row) + "\n")
    if not os.path.exists(path):
        ap.error(f"{path} does not exist: run without --plot-only first")
    with open(path) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    write_report(rows, args.out)
    print(f"wrote {args.out}/scaling.md and scaling.png from {len(rows)} rows", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
