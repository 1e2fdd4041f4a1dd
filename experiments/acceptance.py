"""The acceptance table of single-seed runs (issue 13): per run its decisions, episodes and
wall-clock to 80 %, how it stopped, launch to the end of training, and its evaluation by the mode
and sampled; per map how many seeds win >= 90 % by the mode and the median wall-clock.

    python -m experiments.acceptance runs/defense_s0 runs/defense_s1 ... [--out docs/results/acceptance.md]
"""

from __future__ import annotations

import sys

from marl_cluster import cli, summaries


def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(prog="python -m experiments.acceptance", description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="finished run directories of experiments.run, one seed each")
    ap.add_argument("--out", default=None, help="write the markdown table here as well as printing it")
    args = ap.parse_args(argv)
    try:
        table = summaries.acceptance_table([summaries.run_row(d) for d in args.runs])
    except ValueError as e:
        return cli.fail(e)
    print(table, end="")
    if args.out:
        with open(args.out, "w") as f:
            f.write(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
