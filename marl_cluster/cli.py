"""What the command lines in `experiments/` share: bad input ends in one line, never a traceback.

`ArgumentParser.error` (argparse's own errors and every `ap.error(...)` of a check) prints
`PROG: error: WHAT IS WRONG` and exits with status 2, without argparse's usage block; `fail`
prints `error: ...` for what goes wrong once the work has begun (an unreadable checkpoint) and
returns the status 2 for `main` to return.
"""

from __future__ import annotations

import argparse
import sys


class ArgumentParser(argparse.ArgumentParser):
    """`argparse.ArgumentParser` whose errors are one line (`--help` still shows the usage)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(str(message).split())} (--help for usage)\n")


def fail(message) -> int:
    """Print `error: message` as one line on stderr; 2, the status to exit with."""
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr)
    return 2
