"""Checkpoints of a training run with orbax: `latest` and `best`, each with its step.

orbax writes a checkpoint into a temporary directory and renames it when complete, so a crash
while writing leaves the previous checkpoint loadable; `latest` keeps the two newest.
"""

from __future__ import annotations

import os

import jax


class RunCheckpoints:
    """The checkpoints under `run_dir/checkpoints/{latest,best}`."""

    def __init__(self, run_dir: str):
        import orbax.checkpoint as ocp

        self._ocp = ocp
        root = os.path.abspath(os.path.join(run_dir, "checkpoints"))
        opts = ocp.CheckpointManagerOptions(max_to_keep=2, create=True)
        self.latest = ocp.CheckpointManager(os.path.join(root, "latest"), options=opts)
        self.best = ocp.CheckpointManager(
            os.path.join(root, "best"), options=ocp.CheckpointManagerOptions(max_to_keep=1, create=True)
        )

    def save(self, step: int, state, best: bool = False) -> None:
        """Save `state` (a pytree) as latest at `step` (and as best); waits until it is on disk."""
        args = self._ocp.args.StandardSave(state)
        self.latest.save(step, args=args, force=True)
        self.latest.wait_until_finished()
        if best:
            self.best.save(step, args=self._ocp.args.StandardSave(state), force=True)
            self.best.wait_until_finished()

    def latest_step(self) -> int | None:
        return self.latest.latest_step()

    def restore_latest(self, like):
        """The latest checkpoint restored into the structure of `like`; a clear error if none
        exists or it cannot be read."""
        return self._restore(self.latest, like)

    def restore_best(self, like):
        """The best checkpoint (the highest win rate over a full window of episodes so far, or the
        first checkpoint until there is one), like `restore_latest`."""
        return self._restore(self.best, like)

    def _restore(self, manager, like):
        step = manager.latest_step()
        if step is None:
            raise FileNotFoundError(f"no checkpoint under {manager.directory}")
        abstract = jax.tree_util.tree_map(
            lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=getattr(a, "sharding", None))
            if hasattr(a, "shape") else a,
            like,
        )
        try:
            state = manager.restore(step, args=self._ocp.args.StandardRestore(abstract))
        except Exception as e:  # orbax raises many kinds; the user needs to know which file failed
            # the first line of orbax's message: it can run to pages, and a command prints this as one line
            first = next((line.strip() for line in str(e).splitlines() if line.strip()), type(e).__name__)
            raise RuntimeError(f"checkpoint {manager.directory}/{step} is unreadable: {first[:300]}") from e
        return step, state

    def close(self) -> None:
        self.latest.close()
        self.best.close()
