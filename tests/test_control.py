"""Decompositions, observations and group execution."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marl_cluster.config import EnvConfig, SimConfig
from marl_cluster.control import decompose, execute, observe
from marl_cluster.control.decompose import Groups
from marl_cluster.env import ClusterEnv, check_config
from marl_cluster.sim import maps
from marl_cluster.sim.types import MOVE


def test_independent_gives_each_unit_its_own_group():
    pos = jnp.arange(10.0).reshape(5, 2)
    alive = jnp.array([True, False, True, True, False])
    g = decompose.independent(pos, alive)
    assert g.labels.tolist() == [0, -1, 2, 3, -1]
    assert g.alive.tolist() == alive.tolist()
    np.testing.assert_array_equal(g.centers, pos)


def test_grid_sectors_and_centres():
    assert decompose.grid_shape(4, (64.0, 48.0)) == (2, 2)
    assert decompose.grid_shape(6, (64.0, 32.0)) == (3, 2)
    pos = jnp.array([[1.0, 1.0], [3.0, 1.0], [60.0, 2.0], [10.0, 40.0]])
    g = decompose.grid(pos, jnp.ones(4, bool), 4, jnp.array([64.0, 48.0]), (2, 2))
    assert g.labels.tolist() == [0, 0, 1, 2]
    assert g.alive.tolist() == [True, True, True, False]
    np.testing.assert_allclose(g.centers[0], [2.0, 1.0])
    np.testing.assert_allclose(g.centers[3], [48.0, 36.0])  # empty sector: its own centre


def test_army_grid_splits_the_living_allies_box_by_hand():
    assert decompose.factor_pairs(4) == ((1, 4), (2, 2), (4, 1))
    # the living allies span x 10..30, y 5..17 (the dead one at the far corner does not count):
    # 2 x 2 sectors are 10 x 6 (|log 10/6| = 0.51), 4 x 1 are 5 x 12 (0.88), 1 x 4 are 20 x 3
    # (1.90), so 2 x 2, split at x = 20 and y = 11, numbered row by row from the bottom left
    pos = jnp.array([[10.0, 5.0], [30.0, 17.0], [12.0, 14.0], [29.0, 6.0], [19.0, 9.0], [60.0, 60.0]])
    alive = jnp.array([True, True, True, True, True, False])
    g = decompose.army_grid(pos, alive, 4)
    assert g.labels.tolist() == [0, 3, 2, 1, 0, -1]
    assert g.alive.tolist() == [True, True, True, True]
    np.testing.assert_allclose(g.centers[0], [14.5, 7.0])
    # a wide box (x 0..40, y 0..4) goes 4 x 1 (10 x 4 sectors); an empty sector takes its centre
    pos = jnp.array([[0.0, 0.0], [40.0, 4.0], [1.0, 2.0]])
    g = decompose.army_grid(pos, jnp.ones(3, bool), 4)
    assert g.labels.tolist() == [0, 3, 0]
    assert g.alive.tolist() == [True, False, False, True]
    np.testing.assert_allclose(g.centers[1], [15.0, 2.0])
    # nobody alive: every label -1, every group empty, centres finite
    g = decompose.army_grid(pos, jnp.zeros(3, bool), 4)
    assert g.labels.tolist() == [-1, -1, -1] and not bool(g.alive.any())
    assert bool(jnp.isfinite(g.centers).all())


@pytest.mark.parametrize("map_name", ["hill", "flat", "defense"])
def test_army_grid_fills_every_sector_at_the_spawn_where_the_map_grid_does_not(map_name):
    """The reason for army_grid (issue 14): the map's sectors leave allies' groups empty at the
    spawn on hill, while the army's box puts allies in all 4."""
    scen = maps.make_scenario(map_name)
    battle = maps.reset(jax.random.PRNGKey(0), scen)
    pos, alive = battle.pos[: scen.n_allies], battle.alive[: scen.n_allies]
    g = jax.jit(decompose.army_grid, static_argnums=2)(pos, alive, 4)
    assert bool(g.alive.all()), np.bincount(np.asarray(g.labels), minlength=4)
    if map_name == "hill":
        size = scen.params.size
        fixed = decompose.grid(pos, alive, 4, size, decompose.grid_shape(4, tuple(np.asarray(size).tolist())))
        assert int(fixed.alive.sum()) < 4


@pytest.mark.parametrize("res", [8, 17, 32])
def test_images_sum_to_the_health_mass_they_splat(res):
    key = jax.random.PRNGKey(0)
    pos = jax.random.uniform(key, (12, 2)) * jnp.array([64.0, 48.0])
    pos = pos.at[0].set(jnp.array([0.0, 48.0]))  # on the map's corner
    frac = jax.random.uniform(jax.random.PRNGKey(1), (12,)).at[3].set(0.0)
    labels = jnp.array([0, 1, 1, 0, -1, 2], jnp.int32)
    groups = Groups(labels=labels, centers=jnp.zeros((3, 2)), alive=jnp.array([True, True, True]))
    obs = observe.observe(pos, frac, groups, 6, jnp.array([64.0, 48.0]), res)
    assert obs.local.shape == (3, res, res, 1) and obs.world.shape == (res, res, 2)
    np.testing.assert_allclose(obs.world[..., 0].sum(), frac[:6].sum(), rtol=1e-5)
    np.testing.assert_allclose(obs.world[..., 1].sum(), frac[6:].sum(), rtol=1e-5)
    for g in range(3):
        np.testing.assert_allclose(obs.local[g].sum(), frac[:6][labels == g].sum(), rtol=1e-5, atol=1e-6)


def test_splat_puts_a_unit_on_its_pixel():
    # a unit at the centre of pixel (row 2, column 5) of an 8x8 image of a 16x16 map
    pos = jnp.array([[5.5 * 2.0, 2.5 * 2.0]])
    groups = Groups(labels=jnp.array([0]), centers=jnp.zeros((1, 2)), alive=jnp.array([True]))
    obs = observe.observe(pos, jnp.array([0.5]), groups, 1, jnp.array([16.0, 16.0]), 8)
    img = np.asarray(obs.local[0, :, :, 0])
    assert img[2, 5] == pytest.approx(0.5) and img.sum() == pytest.approx(0.5)


def test_terrain_image_covers_the_ridge():
    img = observe.terrain_image(np.array([[0.0, 0.0, 8.0, 16.0]]), (16.0, 16.0), 4)
    np.testing.assert_allclose(img[:, :2], 1.0)
    np.testing.assert_allclose(img[:, 2:], 0.0)


def test_actions_move_groups_where_they_should():
    groups = Groups(
        labels=jnp.array([0, 0, 1, -1, 2], jnp.int32),
        centers=jnp.array([[10.0, 10.0], [30.0, 20.0], [63.0, 1.0]]),
        alive=jnp.array([True, True, True]),
    )
    actions = jnp.array([[1.0, 0.0], [-0.5, 0.25], [1.0, -1.0]])
    pos = jnp.array([[9.0, 9.0], [11.0, 11.0], [30.0, 20.0], [5.0, 5.0], [63.0, 1.0]])
    orders = execute.execute(groups, actions, pos, 4.0, jnp.array([64.0, 48.0]), MOVE)
    np.testing.assert_allclose(orders.target[0], [14.0, 10.0])
    np.testing.assert_allclose(orders.target[1], [14.0, 10.0])
    np.testing.assert_allclose(orders.target[2], [28.0, 21.0])
    np.testing.assert_allclose(orders.target[3], [5.0, 5.0])  # the dead stay where they lie
    np.testing.assert_allclose(orders.target[4], [64.0, 0.0])  # clipped to the map
    assert orders.stance.tolist() == [MOVE] * 5


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"k": 0}, "k"),
        ({"k": 46}, "k"),
        ({"kmeans_iters": 0}, "kmeans_iters"),
        ({"kmeans_inits": 0}, "kmeans_inits"),
        ({"resolution": 7}, "resolution"),
        ({"action_scale": 0.0}, "action_scale"),
        ({"action_scale": -2.0}, "action_scale"),
        ({"decomposition": "voronoi"}, "decomposition"),
        ({"stance": "dance"}, "stance"),
        ({"spawn_spread": 1.5}, "spawn_spread"),
        ({"spawn_spread": -0.1}, "spawn_spread"),
    ],
)
def test_bad_env_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        check_config(EnvConfig(sim=SimConfig(map="hill"), **kwargs))


def test_spawn_spread_needs_a_map_with_a_spawn_region():
    with pytest.raises(ValueError, match="spawn_spread.*'flat' has none"):
        check_config(EnvConfig(sim=SimConfig(map="flat"), spawn_spread=0.5))


def test_independent_ignores_k_and_uses_the_army():
    cfg = EnvConfig(decomposition="independent", k=999)
    assert ClusterEnv(cfg).n_groups == 45
