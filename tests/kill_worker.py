"""`python -m experiments.run ARGS...` that SIGKILLs itself at a chosen point: the worker of test_kill.

    KILL_AT=SAVE:PHASE python tests/kill_worker.py RUN_ARGS...

SAVE counts this process's checkpoint saves from 1 (one per chunk); PHASE is where in that save's
chunk the process dies:

- `metrics`: the chunk's metrics rows are on disk, no checkpoint of it is;
- `best`: orbax has written the best checkpoint's files into its temporary directory and is about
  to rename it into place (the widest window inside a write). Only a chunk that saves a best
  writes one; in the others the process dies as `latest`;
- `latest`: the best (if any) is in place, the latest is mid-write as above;
- `saved`: both checkpoints are complete, the next chunk has not started.

Without KILL_AT the run is not touched. The exit status is the run's, or -9 from the kill.
"""

from __future__ import annotations

import os
import signal
import sys

PHASES = ("metrics", "best", "latest", "saved")


def _die() -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    os.kill(os.getpid(), signal.SIGKILL)


def install(save_index: int, phase: str) -> None:
    """Patch the run's writers so that the process dies at `phase` of its `save_index`-th save."""
    import orbax.checkpoint

    from marl_cluster import checkpoint, metrics

    try:  # orbax's private module: a version that moves it must fail here, not skip the mid-write kills
        from orbax.checkpoint._src.path import atomicity

        atomicity.AtomicRenameTemporaryPath.finalize  # noqa: B018
    except (ImportError, AttributeError) as e:
        raise SystemExit(f"tests/kill_worker.py: orbax-checkpoint {orbax.checkpoint.__version__} has no "
                         f"AtomicRenameTemporaryPath.finalize to kill a write in ({e}); update the worker") from e

    if phase not in PHASES:
        raise SystemExit(f"KILL_AT phase must be one of {PHASES}, got {phase!r}")
    count = {"saves": 0, "best": False}
    write, save = metrics.MetricsCSV.write, checkpoint.RunCheckpoints.save
    finalize = atomicity.AtomicRenameTemporaryPath.finalize

    def write_then_die(self, rows):
        write(self, rows)
        if phase == "metrics" and count["saves"] + 1 == save_index:
            _die()

    def counted_save(self, step, state, best=False):
        count["saves"] += 1
        count["best"] = best
        save(self, step, state, best=best)
        if count["saves"] == save_index and phase == "saved":
            _die()

    async def finalize_or_die(self):
        # orbax finalises a checkpoint by renaming its temporary directory into checkpoints/best/STEP
        # or checkpoints/latest/STEP
        which = self.get_final().parent.name
        wanted = "best" if phase == "best" and count["best"] else "latest"
        if count["saves"] == save_index and phase in ("best", "latest") and which == wanted:
            _die()
        return await finalize(self)

    metrics.MetricsCSV.write = write_then_die
    checkpoint.RunCheckpoints.save = counted_save
    atomicity.AtomicRenameTemporaryPath.finalize = finalize_or_die


def main(argv: list[str]) -> int:
    import tempfile

    import jax

    # the test process's compile cache (tests/conftest.py), so each restart skips most compiles
    jax.config.update("jax_compilation_cache_dir", os.path.join(tempfile.gettempdir(), "marl_cluster_jax_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    spec = os.environ.get("KILL_AT")
    if spec:
        index, phase = spec.split(":")
        install(int(index), phase)
    from experiments import run

    return run.main(argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
