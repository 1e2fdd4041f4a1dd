"""The paper's comparison from single-seed runs of one map: episodes to 80 % per configuration, the
independent agent's ratio over each with a bootstrap interval, each seed's evaluation with its
Wilson interval, the wall-clock to 80 % where it was measured (one launch, no `shared_machine.txt`
in the run directory), and Figure 3 against episodes (issue 14; `marl_cluster.comparison`).

    python -m experiments.compare /work/runs/i14/hill [--out docs/results/i14/hill] [--reference independent]

Each argument is a run directory of `experiments.run` or a directory of them; `NAME_sN` is seed N of
configuration NAME.
"""

from __future__ import annotations

import sys

from marl_cluster import cli, comparison


def main(argv: list[str] | None = None) -> int:
    ap = cli.ArgumentParser(prog="python -m experiments.compare", description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run directories (one seed each), or directories holding them")
    ap.add_argument("--out", default=None, help="write compare.md, seeds.csv and the curves here")
    ap.add_argument("--reference", default=comparison.REFERENCE,
                    help="the configuration whose episodes to 80 %% are the ratio's numerator (default: %(default)s)")
    args = ap.parse_args(argv)
    try:
        text = comparison.compare(comparison.expand(args.runs), args.out, args.reference)
    except ValueError as e:
        return cli.fail(e)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
