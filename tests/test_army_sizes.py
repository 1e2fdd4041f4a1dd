"""Armies smaller than the arrays (issue 18, first part): `SimConfig.live_allies` /
`live_enemies` start only some of the units alive, drawn per episode in a range, the rest spawn
dead; without them the spawn is the one of before, draw for draw; bad values are refused naming
the field and what is allowed; a trained run plays smaller armies with `experiments.evaluate
--set` (tests/test_run.py)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from marl_cluster.config import SimConfig, parse_live_range
from marl_cluster.sim import maps


def spawn(sc, n=256):
    return jax.jit(jax.vmap(lambda k: maps.reset(k, sc, 0.5)))(jax.random.split(jax.random.PRNGKey(3), n))


def test_live_counts_are_drawn_per_episode_over_their_range():
    sc = maps.make_scenario("hill", live_allies="30-45", live_enemies="40")
    st = spawn(sc)
    na = sc.n_allies
    alive = np.asarray(st.health > 0)
    allies, enemies = alive[:, :na].sum(1), alive[:, na:].sum(1)
    assert allies.min() == 30 and allies.max() == 45 and len(set(allies.tolist())) > 10
    assert set(enemies.tolist()) == {40}
    # the dead are the arrays' last slots, and they hold and have no shields
    for row, n in zip(alive[:, :na], allies):
        assert row[:n].all() and not row[n:].any()
    assert np.all(np.asarray(st.shield)[:, :na][~alive[:, :na]] == 0)


def test_without_the_option_the_spawn_is_unchanged_and_with_all_alive_too():
    base = spawn(maps.make_scenario("hill"))
    for kw in ({}, {"live_allies": "45"}, {"live_enemies": "48"}):
        other = spawn(maps.make_scenario("hill", **kw))
        for a, b in zip(jax.tree_util.tree_leaves(base), jax.tree_util.tree_leaves(other)):
            assert np.array_equal(np.asarray(a), np.asarray(b)), kw
    # defense's own draw (38-58 of 58) is what live_enemies replaces
    sc = maps.make_scenario("defense", live_enemies="20-25")
    na = sc.n_allies
    e = np.asarray(spawn(sc).health[:, na:] > 0).sum(1)
    assert e.min() == 20 and e.max() == 25


@pytest.mark.parametrize("text, most, message", [
    ("46", 45, "<= 45, got '46'"), ("0", None, "1 <= LO"), ("5-3", None, "got '5-3'"), ("x", None, "got 'x'"),
    ("1-2-3", None, "got '1-2-3'"), (7, None, "got 7"),
])
def test_bad_live_sizes_are_refused_naming_the_field(text, most, message):
    with pytest.raises(ValueError, match="SimConfig.live_allies must be an integer N or a range LO-HI") as e:
        parse_live_range(text, "SimConfig.live_allies", most)
    assert message in str(e.value)


def test_the_config_and_the_map_check_the_sizes():
    assert parse_live_range("40", "f") == (40, 40) and parse_live_range("38-58", "f") == (38, 58)
    with pytest.raises(ValueError, match="SimConfig.live_enemies"):
        SimConfig(live_enemies="a-b")
    with pytest.raises(ValueError, match="<= 48"):
        maps.scenario_for(SimConfig(map="hill", live_enemies="49"))


def test_maps_scale_with_the_army():
    """SimConfig.map_scale s: lengths times s, armies times s^2 (issue 18's scaling study), so
    hill at s = sqrt(2) is 90 v 96 and at s = 2 is 180 v 192, flat 15 v 15 at sqrt(1/3); a scale
    whose map cannot place its armies is refused by make_scenario's own rule."""
    import math

    hill = maps.scenario_for(SimConfig(map="hill", map_scale=math.sqrt(2)))
    assert (hill.n_allies, hill.n_enemies) == (90, 96) and hill.name == "hill_x1.41421"
    np.testing.assert_allclose(np.asarray(hill.params.terrain), np.asarray(maps.make_scenario("hill").params.terrain)
                               * math.sqrt(2), rtol=1e-6)
    assert hill.params.time_limit == round(90 * math.sqrt(2) / 0.0625)
    big = maps.scenario_for(SimConfig(map="hill", map_scale=2.0))
    assert (big.n_allies, big.n_enemies) == (180, 192)
    state = maps.reset(jax.random.PRNGKey(0), big)
    pos = np.asarray(state.pos)
    assert (pos > 0).all() and (pos[:, 0] < 128).all() and (pos[:, 1] < 96).all()
    small = maps.scenario_for(SimConfig(map="flat", map_scale=math.sqrt(1 / 3)))
    assert (small.n_allies, small.n_enemies) == (15, 15)
    with pytest.raises(ValueError, match="hill_x0.57735' cannot place 16 units for enemy squad 0"):
        maps.scenario_for(SimConfig(map="hill", map_scale=math.sqrt(1 / 3)))
    with pytest.raises(ValueError, match="SimConfig.map_scale must be"):
        SimConfig(map_scale=0.0)
    with pytest.raises(ValueError, match=r"map 'flat_x2' is already scaled; .* on its map \('flat'\)"):
        maps.scenario_for(SimConfig(map="flat_x2", map_scale=2.0))  # training refuses it as the evaluation does
    assert maps.scaled(maps.HILL, 1.0) is maps.HILL


def test_scaled_map_names_resolve_to_their_map():
    from marl_cluster.sim.maps import split_scaled_name

    assert split_scaled_name("flat") == ("flat", 1.0)
    assert split_scaled_name("flat_x2") == ("flat", 2.0)
    assert split_scaled_name("hill_x1.41421") == ("hill", 1.41421)
    assert split_scaled_name("flat_xtwo") is None and split_scaled_name("moon_x2") is None


def test_only_flat_group_policy_plays_its_scaled_maps():
    """flat's group policy scales its walk with the map (issue 18); hill's and defense's walk to
    fixed waypoints, so on their scaled maps it is refused, by name, before anything compiles."""
    from marl_cluster import evaluation
    from marl_cluster.control.group_scripted import flat_groups

    assert evaluation.resolve_group_policy("flat_x2", "groups", 4) == (4, flat_groups)
    assert evaluation.resolve_group_policy("hill_x2", "all_centroid", None)[0] == 4  # a trivial one scales
    with pytest.raises(ValueError, match="hill's group-level policy walks to fixed waypoints"):
        evaluation.resolve_group_policy("hill_x2", "groups", 3)
    with pytest.raises(ValueError, match="unknown"):
        evaluation.evaluate_groups("flat_xtwo", 10, 4, "attack_move")


def test_a_map_is_evaluated_at_other_army_sizes(capsys):
    """`experiments.evaluate MAP --set env.sim.n_allies=N ...` plays the map's scripted armies at
    those sizes: the same battles as a map registered with those counts, through the unit level
    and through the env (issue 18's 15 v 15 on flat's own geometry); a `sim` of another map is
    refused."""
    import dataclasses
    import json

    from experiments import evaluate
    from marl_cluster import evaluation
    from marl_cluster.sim import scripted

    assert evaluate.main(["flat", "--policy", "reference", "--episodes", "8", "--json",
                          "--set", "env.sim.n_allies=15", "--set", "env.sim.n_enemies=15"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (out["n_allies"], out["n_enemies"], out["episodes"]) == (15, 15, 8)
    assert 0 <= out["mean_allies_alive"] <= 15
    try:  # the same battles, from a map whose own counts are 15
        maps.MAPS["flat15"] = dataclasses.replace(maps.FLAT, name="flat15", n_allies=15, n_enemies=15)
        scripted.REFERENCE["flat15"] = scripted.flat_reference
        same = evaluation.evaluate_scripted("flat15", "reference", 8)
    finally:
        maps.MAPS.pop("flat15")
        scripted.REFERENCE.pop("flat15")
    keys = ("win_rate", "loss_rate", "mean_allies_alive", "mean_enemies_alive")
    assert [out[k] for k in keys] == [same[k] for k in keys]

    sim = SimConfig(map="flat", n_allies=15, n_enemies=15)
    groups = evaluation.evaluate_groups("flat", 4, 4, "attack_move", sim=sim)
    assert (groups["n_allies"], groups["n_enemies"]) == (15, 15) and groups["mean_allies_alive"] <= 15
    with pytest.raises(ValueError, match="sim.map is 'flat', but the map evaluated is 'hill'"):
        evaluation.evaluate_scripted("hill", "blob", 4, sim=sim)
