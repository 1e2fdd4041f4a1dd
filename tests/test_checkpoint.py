"""RunCheckpoints restores a checkpoint saved before the state gained a None field."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from marl_cluster.checkpoint import RunCheckpoints


@struct.dataclass
class _Inner:
    x: jnp.ndarray
    y: jnp.ndarray


@struct.dataclass
class _InnerLater:
    """_Inner with a field added since, None in this state (as EnvState.choice is for every
    decomposition but kmeans_learned)."""

    x: jnp.ndarray
    y: jnp.ndarray
    extra: jnp.ndarray | None = None


@struct.dataclass
class _State:
    inner: object
    step: jnp.ndarray


def test_a_checkpoint_from_before_a_none_field_restores_by_path(tmp_path):
    saved = _State(inner=_Inner(x=jnp.arange(3.0), y=jnp.ones((2, 2), jnp.int32)), step=jnp.int32(7))
    ck = RunCheckpoints(str(tmp_path))
    ck.save(5, saved)
    ck.close()
    like = _State(inner=_InnerLater(x=jnp.zeros(3), y=jnp.zeros((2, 2), jnp.int32)), step=jnp.int32(0))
    ck = RunCheckpoints(str(tmp_path))
    step, got = ck.restore_latest(like)
    ck.close()
    assert step == 5 and isinstance(got.inner, _InnerLater) and got.inner.extra is None
    np.testing.assert_array_equal(np.asarray(got.inner.x), [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(np.asarray(got.inner.y), np.ones((2, 2)))
    assert got.inner.y.dtype == jnp.int32 and int(got.step) == 7
