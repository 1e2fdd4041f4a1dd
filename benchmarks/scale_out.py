"""Weak scaling of training over processes, as a user of several machines would see it.

    python -m benchmarks.scale_out                      # hill, 128 battles per process, 2 rounds
    python -m benchmarks.scale_out --battles 128 --rounds 3 --json
    python -m benchmarks.scale_out --paired --rounds 3 --modes one two_processes   # `one` beside each

Each configuration is a real `python -m experiments.run` (fast preset, K-means k = 4), started
fresh, trained for a few chunks and timed from its own `metrics.csv` (the median of the chunks'
decisions/s after the first, which holds the compile; the run's one-battle evaluation after
training is not timed). The configurations, timed in turn, round
after round (order reversed every other round), so drift on a shared machine falls on all alike:

* `one`: one process pinned to core 0, one device, B battles: the unit of work.
* `two_independent`: two unrelated single-process runs at once, pinned to cores 0 and 1, B
  battles each; their decisions/s summed. This is what two cores can give with nothing shared,
  so it separates the machine (shared caches, memory, a core that is a hyper-thread) from the
  scale-out code.
* `two_processes`: one run of 2 processes over 127.0.0.1 (`--num-processes 2`), pinned to cores 0
  and 1, one device each, 2B battles in all: what scale-out gives.
* `two_devices`: one process with 2 devices and both cores, 2B battles: the single-machine
  default, where XLA's intra-op threads already use the second core.

Each pinned process also runs XLA's CPU code on one thread (`--xla_cpu_multi_thread_eigen=false`).
Weak-scaling efficiency is `two_processes / one`; the part lost to scale-out itself (collectives,
synchronisation, the host loop) is `two_processes / two_independent`.

This machine's speed drifts by as much as the effects measured, within minutes. With `--paired`
every other mode is timed right after (or, every other round, right before) its own run of `one`,
and its `vs_one` is the median of those adjacent ratios, so a slow phase falls on both sides of
each ratio instead of on whichever mode ran in it.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile

from benchmarks.common import emit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MODES = ("one", "two_independent", "two_processes", "two_devices")
COLUMNS = [("mode", ""), ("processes", "d"), ("battles", "d"), ("decisions_per_s", ",.0f"),
           ("rounds", "d"), ("vs_one", ".2f")]


def schedule(modes: list[str], rounds: int, paired: bool) -> list[list[tuple[str, str | None]]]:
    """Per round, the runs in order as (mode, the mode it is paired with or None). Unpaired: every
    mode once, the order reversed every other round. Paired: for each mode but `one`, a run of `one`
    and of the mode side by side, `one` first in even rounds and second in odd ones."""
    out = []
    for r in range(rounds):
        if not paired:
            order = modes if r % 2 == 0 else modes[::-1]
            out.append([(m, None) for m in order])
            continue
        runs = []
        for m in (m for m in modes if m != "one"):
            pair = [("one", m), (m, m)]
            runs += pair if r % 2 == 0 else pair[::-1]
        out.append(runs)
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(pinned: bool) -> dict:
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)  # experiments.run sets the device count itself
    if pinned:
        env["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false"
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _start(out: str, args: list[str], core: int | None, log_path: str | None = None) -> subprocess.Popen:
    """One `experiments.run` process writing its log to `log_path` (default: beside `out`), pinned
    to `core` if given."""
    cmd = [sys.executable, "-m", "experiments.run", *args, "--out", out]
    log = open(log_path or out + ".log", "w")
    pin = (lambda: os.sched_setaffinity(0, {core})) if core is not None else None
    return subprocess.Popen(cmd, cwd=ROOT, env=_env(core is not None), stdout=log, stderr=subprocess.STDOUT,
                            preexec_fn=pin)


def _wait(procs: list[subprocess.Popen], outs: list[str], timeout_s: float) -> None:
    try:
        for p in procs:
            p.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        for p in procs:
            p.kill()
        raise RuntimeError(f"a run did not finish in {timeout_s:.0f} s; its log: {outs[0]}.log") from None
    for p, o in zip(procs, outs):
        if p.returncode != 0:
            with open(o + ".log") as f:
                tail = f.read()[-3000:]
            raise RuntimeError(f"experiments.run {' '.join(p.args[3:])} failed (exit {p.returncode}):\n{tail}")


def chunk_rate(run_dir: str) -> float:
    """Median decisions/s over a run's chunks after the first (the first holds the compile)."""
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        rows = sorted(csv.DictReader(f), key=lambda r: int(r["update"]))
    rates = [float(r["steps_per_s"]) for r in rows[1:]]
    if not rates:
        raise RuntimeError(f"{run_dir} wrote fewer than 2 chunks; raise --chunks")
    return statistics.median(rates)


def measure(mode: str, tmp: str, tag: str, map_name: str, battles: int, per_chunk: int, chunks: int,
            timeout_s: float) -> float:
    """Decisions/s of one configuration (all its processes together)."""
    base = [map_name, "--preset", "fast", "--k", "4", "--updates-per-chunk", str(per_chunk), "--max-chunks",
            str(chunks), "--no-gif", "--stop-check-episodes", "0", "--target-win-rate", "2", "--eval-episodes", "1"]
    if mode == "one":
        outs = [os.path.join(tmp, f"{tag}_one")]
        procs = [_start(outs[0], [*base, "--battles", str(battles), "--devices", "1"], core=0)]
    elif mode == "two_independent":
        outs = [os.path.join(tmp, f"{tag}_ind{i}") for i in range(2)]
        procs = [_start(o, [*base, "--battles", str(battles), "--devices", "1"], core=i) for i, o in enumerate(outs)]
    elif mode == "two_processes":
        # one run directory for both processes, as a multi-process run needs (orbax's checkpoints
        # wait for every process's part in it; different directories would wait for good)
        coord = f"127.0.0.1:{_free_port()}"
        outs = [os.path.join(tmp, f"{tag}_procs")] * 2
        procs = [_start(o, [*base, "--battles", str(2 * battles), "--devices", "1", "--coordinator", coord,
                            "--num-processes", "2", "--process-id", str(i)], core=i, log_path=f"{o}_{i}.log")
                 for i, o in enumerate(outs)]
    elif mode == "two_devices":
        outs = [os.path.join(tmp, f"{tag}_dev2")]
        procs = [_start(outs[0], [*base, "--battles", str(2 * battles), "--devices", "2"], core=None)]
    else:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    _wait(procs, outs, timeout_s)
    if mode == "two_independent":
        return sum(chunk_rate(o) for o in outs)
    return chunk_rate(outs[0])  # process 0 writes the metrics of a multi-process run, global decisions


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.scale_out", description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="hill")
    ap.add_argument("--battles", type=int, default=128, help="battles per process (per core)")
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    ap.add_argument("--updates-per-chunk", type=int, default=2)
    ap.add_argument("--chunks", type=int, default=5,
                    help="chunks per run; the first (compile) is not timed, and the median of the rest is robust "
                         "to the ends of two runs that started or finish a few seconds apart")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--paired", action="store_true",
                    help="time `one` beside each other mode and take the median of the adjacent ratios")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds one configuration may take")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.battles < 1 or args.chunks < 2 or args.rounds < 1 or args.updates_per_chunk < 1:
        ap.error("--battles, --updates-per-chunk and --rounds must be >= 1 and --chunks >= 2")
    if args.paired and ("one" not in args.modes or len(args.modes) < 2):
        ap.error(f"--paired times `one` beside each other mode: --modes needs one and another, got {args.modes}")
    if len(os.sched_getaffinity(0)) < 2 and any(m != "one" for m in args.modes):
        ap.error(f"the two-core modes need 2 cores; this process may use {len(os.sched_getaffinity(0))}")
    tmp = tempfile.mkdtemp(prefix="scale_out_")
    rates: dict[str, list[float]] = {m: [] for m in args.modes}
    ratios: dict[str, list[float]] = {m: [] for m in args.modes if m != "one"}  # --paired: m / its own one
    try:
        for r, runs in enumerate(schedule(args.modes, args.rounds, args.paired)):
            half: list[tuple[str, float]] = []  # --paired: the pair's runs timed so far
            for i, (m, pair) in enumerate(runs):
                print(f"  round {r + 1}: {m} ...", file=sys.stderr, flush=True)
                rate = measure(m, tmp, f"r{r}_{i}", args.map, args.battles, args.updates_per_chunk, args.chunks,
                               args.timeout)
                rates[m].append(rate)
                print(f"  round {r + 1}: {m}: {rate:,.0f} decisions/s", file=sys.stderr, flush=True)
                if pair is not None:  # a pair is two consecutive runs: `one` and `pair`, in either order
                    half.append((m, rate))
                    if len(half) == 2:
                        both = dict(half)
                        ratios[pair].append(both[pair] / both["one"])
                        half = []
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    med = {m: statistics.median(v) for m, v in rates.items()}
    one = med.get("one")

    def vs_one(m: str) -> float:
        if m == "one":
            return 1.0
        if args.paired:
            return statistics.median(ratios[m])
        return med[m] / one if one else float("nan")

    rows = [{"mode": m, "processes": 1 if m in ("one", "two_devices") else 2,
             "battles": args.battles * (1 if m == "one" else 2), "decisions_per_s": med[m], "rounds": len(v),
             "vs_one": vs_one(m), "all": v, "map": args.map, "paired": args.paired,
             **({"pair_ratios": ratios[m]} if args.paired and m != "one" else {})}
            for m, v in rates.items()]
    emit(rows, COLUMNS, args.json)
    if not args.json and one and "two_processes" in med:
        how = "median of adjacent pairs" if args.paired else "medians"
        also = (f"; two processes / two independent runs: {med['two_processes'] / med['two_independent']:.2f}"
                if "two_independent" in med else "")
        print(f"weak scaling, two processes / one ({how}): {vs_one('two_processes'):.2f}x{also}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
