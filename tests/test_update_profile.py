"""The update profiler: its op counter on hand-computed programs, and one tiny profile end to end."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import pytest

from benchmarks.update_profile import count_ops


def test_count_ops_multiplies_scans_and_counts_dots_by_hand():
    # a [4, 5] @ [5, 5] product, scanned 3 times: 3 x 2 x (4 x 5 outputs) x 5 contracted
    f = lambda a, b: jax.lax.scan(lambda c, _: (c @ b, None), a, None, length=3)[0]  # noqa: E731
    dots, other = count_ops(jax.make_jaxpr(f)(jnp.ones((4, 5)), jnp.ones((5, 5))).jaxpr)
    assert dots == 3 * 2 * 4 * 5 * 5
    assert other == 0


def test_count_ops_counts_arithmetic_not_data_movement():
    # sin, mul, add on 10 elements inside a jit: 30 ops; a reshape and a transpose add none
    f = jax.jit(lambda x: (jnp.sin(x) * 2 + 1).reshape(2, 5).T)
    dots, other = count_ops(jax.make_jaxpr(f)(jnp.ones((10,))).jaxpr)
    assert (dots, other) == (0, 30)


def test_count_ops_nested_scans_and_batched_dots():
    # vmap of a [2, 3] @ [3, 7] over 6, in a scan of 4 inside a scan of 5
    def f(a, b):
        inner = lambda c, _: (c, jax.vmap(lambda x: x @ b)(a))  # noqa: E731
        outer = lambda c, _: (c, jax.lax.scan(inner, c, None, length=4)[1])  # noqa: E731
        return jax.lax.scan(outer, 0.0, None, length=5)[1]

    dots, _ = count_ops(jax.make_jaxpr(f)(jnp.ones((6, 2, 3)), jnp.ones((3, 7))).jaxpr)
    assert dots == 5 * 4 * 6 * 2 * (2 * 7) * 3
    assert math.isfinite(dots)


@pytest.mark.bench
@pytest.mark.slow
def test_profile_runs_and_its_parts_are_consistent():
    from benchmarks.update_profile import profile

    out = profile("skirmish", "smoke", 2, 4, repeats=1, warmup_updates=1)
    rows = {r["part"].strip(): r for r in out["rows"]}
    assert rows["update (whole)"]["share_of_update"] == pytest.approx(1.0)
    # the epochs do every minibatch's forward pass and its gradient: more matmul work than the forwards alone
    assert rows["learning (GAE + epochs)"]["matmul_gflop"] > rows["epochs' forward passes"]["matmul_gflop"] > 0
    # the physics' pair work is elementwise, and the rollout's network is matrix products
    assert rows["physics"]["other_gop"] > 0 and rows["network forward + sampling"]["matmul_gflop"] > 0
    assert all(v > 0 for v in out["ceilings"].values())
