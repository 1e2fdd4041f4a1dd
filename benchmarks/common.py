"""Shared helpers for the benchmarks: timing, peak memory, and printing a table or JSON lines."""

from __future__ import annotations

import json
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, in MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def time_compiled(run: Callable[[], object], repeats: int) -> tuple[float, list[float]]:
    """Call `run` once to warm up, then `repeats` times; returns (median s, all timings)."""
    import jax

    jax.block_until_ready(run())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(run())
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def tree_mb(tree) -> float:
    """Bytes held by the arrays of a pytree, in MiB."""
    import jax

    return sum(a.size * a.dtype.itemsize for a in jax.tree_util.tree_leaves(tree)) / 2**20


def emit(rows: list[dict], columns: list[tuple[str, str]], as_json: bool) -> None:
    """Print `rows` as JSON lines or as an aligned table of `columns` ((key, format) pairs)."""
    if as_json:
        for r in rows:
            print(json.dumps(r), flush=True)
        return
    head = [k for k, _ in columns]
    cells = [[format(r[k], f) if f else str(r[k]) for k, f in columns] for r in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(head)]
    print("  ".join(h.rjust(w) for h, w in zip(head, widths)))
    for c in cells:
        print("  ".join(v.rjust(w) for v, w in zip(c, widths)))


def run_isolated(module: str, one: str, extra: list[str]) -> dict | None:
    """Run one configuration as `python -m module --one ONE ...` in a fresh process (so its
    compile time and peak RSS are its own) and return the JSON row it prints last; None (with
    its stderr shown) if it failed."""
    cmd = [sys.executable, "-m", module, "--one", one, *extra]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        print(out.stderr, file=sys.stderr)
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_grid(module: str, configs: list[str], extra: list[str], columns: list[tuple[str, str]], as_json: bool,
             headline: str) -> list[dict] | None:
    """Run every configuration of `configs` in a fresh process (`run_isolated`), streaming each row
    as JSON (`as_json`) or a progress line showing the row's `headline` key, then the table; the
    rows, or None as soon as one configuration fails."""
    rows = []
    for one in configs:
        print(f"  running {one} ...", file=sys.stderr, flush=True)
        row = run_isolated(module, one, extra)
        if row is None:
            return None
        rows.append(row)
        if as_json:
            emit([row], columns, True)
        else:
            print(f"  {one}: {row[headline]:,.0f} {headline.replace('_per_s', '/s').replace('_', ' ')}",
                  file=sys.stderr)
    if not as_json:
        emit(rows, columns, False)
    return rows
