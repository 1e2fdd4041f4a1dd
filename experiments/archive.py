"""Copy the result files of a run or a sweep (JSON, CSV, Markdown, PNG, and the clock's
notes shared_machine.txt and machine.txt; no checkpoints, no TensorBoard events) into another
directory, keeping the layout: how a long run's numbers reach
`docs/results/` as soon as it ends, and how a grid goes on on a new machine.

    python -m experiments.archive /work/runs/i14/tune_hill docs/results/i14/tune_hill   # keep the results
    python -m experiments.archive docs/results/i14/tune_hill /work/runs/i14/tune_hill --keep-existing   # restore

A sweep (and so `experiments.tune`) skips every configuration whose sweep_run.json is in its
directory, so after the restore the same sweep command trains only what had not finished.
`--keep-existing` leaves every file already in DST alone: a run that went on after its files were
kept has newer ones than the copy.
"""

from __future__ import annotations

import sys

from marl_cluster import cli, runs


def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(prog="python -m experiments.archive", description=__doc__.split("\n\n")[0])
    ap.add_argument("src", help="a run directory, a sweep directory or any tree of them")
    ap.add_argument("dst", help="where the result files go (created if missing)")
    ap.add_argument("--keep-existing", action="store_true", help="do not overwrite a file already in DST")
    args = ap.parse_args(argv)
    try:
        copied = runs.copy_results(args.src, args.dst, args.keep_existing)
    except (ValueError, OSError) as e:
        return cli.fail(e)
    print(f"{len(copied)} result files copied from {args.src} to {args.dst}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
