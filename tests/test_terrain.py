"""terrain.push_out by hand: a centre that ends a tick inside an inflated rectangle goes back out
on the side it came from, or by the nearest side when it came from nowhere (or from two sides)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from marl_cluster.sim import terrain

# one wall, 10 x 4; units of radius 0.5, so the centre must stay out of (9.5, 9.5)-(20.5, 14.5)
WALL = jnp.array([[10.0, 10.0, 20.0, 14.0]])
R = 0.5


def push(old, new, rects=WALL):
    old, new = jnp.asarray([old], jnp.float32), jnp.asarray([new], jnp.float32)
    return np.asarray(terrain.push_out(old, new, jnp.full(1, R), rects))[0]


@pytest.mark.parametrize(
    "new, expect",
    [
        ([12.0, 10.2], [12.0, 9.5]),  # 0.7 below the bottom face of the inflated box: out through it
        ([19.9, 12.0], [20.5, 12.0]),  # 0.6 from the right face
        ([15.0, 14.1], [15.0, 14.5]),  # 0.4 from the top face
        ([9.8, 13.0], [9.5, 13.0]),  # 0.3 from the left face
    ],
)
def test_a_centre_that_was_inside_leaves_by_the_nearest_face(new, expect):
    np.testing.assert_allclose(push(new, new), expect, atol=1e-6)


def test_a_centre_leaves_on_the_side_it_came_from_even_if_another_is_nearer():
    # came from the left (x = 9 <= 9.5) and ends 0.5 in from the left face but 0.3 from the top:
    # back to the left face (sliding along the wall), not over the top (tunnelling)
    np.testing.assert_allclose(push([9.0, 14.2], [10.0, 14.2]), [9.5, 14.2], atol=1e-6)
    # came from below, 3 in from the left face but only 0.2 from the bottom one
    np.testing.assert_allclose(push([13.0, 9.0], [13.0, 9.7]), [13.0, 9.5], atol=1e-6)


def test_from_a_corner_the_nearer_of_the_two_sides_it_came_from():
    # old is left of and above the box; the new point is 0.3 in from the left, 0.2 in from the top
    np.testing.assert_allclose(push([9.0, 15.0], [9.8, 14.3]), [9.8, 14.5], atol=1e-6)


def test_points_outside_and_on_the_edge_are_unchanged():
    for p in ([5.0, 5.0], [9.5, 12.0], [21.0, 15.0], [15.0, 14.5]):
        np.testing.assert_allclose(push(p, p), p, atol=0)


def test_every_rectangle_is_handled():
    rects = jnp.array([[10.0, 10.0, 20.0, 14.0], [30.0, 0.0, 34.0, 40.0]])
    np.testing.assert_allclose(push([29.0, 20.0], [29.8, 20.0], rects), [29.5, 20.0], atol=1e-6)
    np.testing.assert_allclose(push([12.0, 9.0], [12.0, 10.0], rects), [12.0, 9.5], atol=1e-6)


def test_inside_is_strict():
    pos = jnp.array([[9.5, 12.0], [9.51, 12.0], [9.49, 12.0]])
    got = terrain.inside(pos, jnp.full(3, R), WALL)
    assert np.asarray(got).tolist() == [False, True, False]
    assert not np.asarray(terrain.inside(pos, jnp.full(3, R), jnp.zeros((0, 4)))).any()
