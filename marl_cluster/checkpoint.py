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
        # the handler named up front lets `item_metadata` read a step's array shapes before a restore
        self.latest = ocp.CheckpointManager(os.path.join(root, "latest"), options=opts,
                                            item_handlers=ocp.StandardCheckpointHandler())
        self.best = ocp.CheckpointManager(
            os.path.join(root, "best"), options=ocp.CheckpointManagerOptions(max_to_keep=1, create=True),
            item_handlers=ocp.StandardCheckpointHandler(),
        )

    def save(self, step: int, state, best: bool = False) -> None:
        """Save `state` (a pytree) as latest at `step` (and first as best); waits until it is on disk.

        The best is written first so that a process killed between the two writes resumes from the
        previous latest and redoes this step, saving the same best again, rather than resuming past
        a best it never wrote. A best already complete at `step` is that same state (resumes are
        exact), so it is kept rather than written twice."""
        if best and self.best.latest_step() != step:
            self.best.save(step, args=self._ocp.args.StandardSave(state), force=True)
            self.best.wait_until_finished()
        self.latest.save(step, args=self._ocp.args.StandardSave(state), force=True)
        self.latest.wait_until_finished()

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
        _check_shapes(manager, step, like)
        abstract = jax.tree_util.tree_map(
            lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=getattr(a, "sharding", None))
            if hasattr(a, "shape") else a,
            like,
        )
        try:
            try:
                state = manager.restore(step, args=self._ocp.args.StandardRestore(abstract))
            except ValueError as e:
                # orbax compares tree structures, not just arrays: a state that gained a None field
                # since (EnvState.choice, None unless kmeans_learned) no longer restores a checkpoint
                # with the same arrays; `_check_shapes` passed, so restore them by path instead
                if "tree structures do not match" not in str(e):
                    raise
                state = _restore_by_path(manager, step, abstract)
        except Exception as e:  # orbax raises many kinds; the user needs to know which file failed
            # the first line of orbax's message: it can run to pages, and a command prints this as one line
            first = next((line.strip() for line in str(e).splitlines() if line.strip()), type(e).__name__)
            raise RuntimeError(f"checkpoint {manager.directory}/{step} is unreadable: {first[:300]}") from e
        return step, state

    def close(self) -> None:
        self.latest.close()
        self.best.close()


def _path_name(path) -> str:
    """"params/Dense_0/kernel" for a key path, whether its keys are a dataclass's or a dict's."""
    return "/".join(str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k)))) for k in path)


def _restore_by_path(manager, step: int, abstract):
    """Checkpoint `step` restored into `abstract`'s structure by matching its arrays' paths: the
    checkpoint's own tree (from its metadata) is restored with `abstract`'s shapes, dtypes and
    shardings at each path, then put back in `abstract`'s order. For a checkpoint whose arrays are
    exactly `abstract`'s (`_check_shapes`) but whose tree differs in empty (None) nodes."""
    import orbax.checkpoint as ocp

    meta = manager.item_metadata(step)
    leaves, treedef = jax.tree_util.tree_flatten_with_path(abstract)
    wanted = {_path_name(p): leaf for p, leaf in leaves}
    target = jax.tree_util.tree_map_with_path(lambda p, _: wanted[_path_name(p)], getattr(meta, "tree", meta))
    restored = manager.restore(step, args=ocp.args.StandardRestore(target))
    got = {_path_name(p): leaf for p, leaf in jax.tree_util.tree_flatten_with_path(restored)[0]}
    return jax.tree_util.tree_unflatten(treedef, [got[_path_name(p)] for p, _ in leaves])


def _flat_shapes(tree) -> dict[str, tuple]:
    """{"params/Dense_0/kernel": shape, ...} for every array leaf of `tree` (a train state, or the
    tree of orbax's ArrayMetadata), keyed by path so that a dataclass and a dict of the same state
    line up."""
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        if hasattr(leaf, "shape"):
            out[_path_name(path)] = tuple(leaf.shape)
    return out


def _check_shapes(manager, step: int, like) -> None:
    """A ValueError naming the arrays whose shapes differ between checkpoint `step` and `like` (the
    state this config builds), instead of orbax's or flax's traceback on the first of them."""
    try:
        meta = manager.item_metadata(step)
    except Exception:  # unreadable metadata: the restore itself reports the broken file
        return
    saved = _flat_shapes(getattr(meta, "tree", meta))
    asked = _flat_shapes(like)
    differ = [(k, saved[k], asked[k]) for k in asked if k in saved and saved[k] != asked[k]]
    missing = sorted(set(asked) ^ set(saved))
    if not differ and not missing:
        return
    parts = [f"{k} is {_shape(a)} in the checkpoint and {_shape(b)} in this config" for k, a, b in differ[:3]]
    if len(differ) > 3:
        parts.append(f"{len(differ) - 3} more arrays differ")
    if missing:
        parts.append(f"{len(missing)} arrays are in only one of them (e.g. {missing[0]})")
    raise ValueError(f"checkpoint {manager.directory}/{step} was saved by a run of another shape: "
                     + "; ".join(parts) + " (this config sizes the network or the state differently: groups, army "
                     "size, battles or image resolution)")


def _shape(shape: tuple) -> str:
    return "(" + ", ".join(str(n) for n in shape) + ")"
