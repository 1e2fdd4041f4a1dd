"""Mixed armies as data (issue 17, items 2 and 3): unit types per squad and per allied slot in
`MapSpec`, their validation, the type channels of the observation and the features that
`kmeans_features` clusters on. Every map here is a small `MapSpec` made in the test, so nothing
compiles larger than a 10-unit battle."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marl_cluster.config import EnvConfig, SimConfig, Stance
from marl_cluster.control import decompose, observe
from marl_cluster.env import ClusterEnv
from marl_cluster.sim import maps
from marl_cluster.sim.formations import Block
from marl_cluster.sim.maps import MapSpec, Squad, interleave
from marl_cluster.sim.units import unit_type

TINY = MapSpec(
    name="tiny_mixed",
    size=(32.0, 32.0),
    allies=Block(center=(9.0, 16.0), cols=2),
    ally_units=(("stalker", 0.5), ("zealot", 0.5)),
    squads=(
        Squad(Block(center=(22.0, 12.0), cols=2), Stance.HOLD, share=0.5, unit="marauder"),
        Squad(Block(center=(22.0, 20.0), cols=2), Stance.HOLD, share=0.5, unit="marine"),
    ),
    n_allies=6,
    n_enemies=4,
    time_limit_s=20.0,
)


@pytest.fixture(scope="module")
def tiny_env():
    maps.MAPS[TINY.name] = TINY
    try:
        yield ClusterEnv(EnvConfig(sim=SimConfig(map=TINY.name, n_battles=1), decomposition="kmeans_features",
                                   k=2, resolution=8))
    finally:
        maps.MAPS.pop(TINY.name, None)


def test_interleave_spreads_each_type_evenly():
    assert interleave([3, 3]) == [0, 1, 0, 1, 0, 1]
    assert interleave([4, 2]) == [0, 1, 0, 0, 1, 0]
    assert interleave([1]) == [0]
    for counts in ([27, 18], [5, 3, 2], [1, 44], [10, 0, 3]):
        out = interleave(counts)
        assert [out.count(t) for t in range(len(counts))] == counts
        # every prefix holds each type within one unit of its even share
        for i in range(1, len(out) + 1):
            for t, c in enumerate(counts):
                assert abs(out[:i].count(t) - c * i / len(out)) < 1.0 + 1e-9


def test_composition_follows_the_spec():
    sc = maps.make_scenario(TINY)
    assert sc.composition == ("stalker", "zealot") * 3 + ("marauder",) * 2 + ("marine",) * 2
    assert sc.unit_types == ("stalker", "zealot", "marauder", "marine")
    np.testing.assert_array_equal(sc.type_index(), [0, 1, 0, 1, 0, 1, 2, 2, 3, 3])
    u = sc.params.units
    want = [unit_type(t) for t in sc.composition]
    np.testing.assert_allclose(np.asarray(u.max_health), [t.health for t in want])
    np.testing.assert_allclose(np.asarray(u.range), [t.range for t in want])
    # the pair tables carry the Marauder's bonus against the armored Stalker only
    dmg_e = np.asarray(sc.params.pairs.dmg_e)  # [A, E] enemy on ally
    assert dmg_e[0, 0] == 20.0 and dmg_e[1, 0] == 10.0 and dmg_e[0, 2] == 6.0
    # a Stalker-only map is what it always was
    hill = maps.make_scenario("hill")
    assert hill.unit_types == ("stalker",) and len(hill.composition) == 93


def test_each_squad_is_laid_out_for_its_own_count():
    sc = maps.make_scenario(TINY)
    slots = np.asarray(sc.spawn.squad_slots)
    np.testing.assert_allclose(slots[0, :2], Block(center=(22.0, 12.0), cols=2).slots(2))
    np.testing.assert_allclose(slots[1, :2], Block(center=(22.0, 20.0), cols=2).slots(2))
    state = maps.reset(jax.random.PRNGKey(0), sc)
    enemy = np.asarray(state.pos[6:])
    assert (enemy[:2, 1] < 14).all() and (enemy[2:, 1] > 18).all()  # marauders low, marines high


def test_bad_mixes_are_refused_by_name():
    with pytest.raises(ValueError, match="unit type 'dragoon' is unknown"):
        maps.make_scenario(TINY.__class__(**{**TINY.__dict__, "ally_units": (("dragoon", 1.0),)}))
    with pytest.raises(ValueError, match="ally_units must name each unit type once with a share > 0"):
        maps.make_scenario(TINY.__class__(**{**TINY.__dict__, "ally_units": (("zealot", 0.5), ("zealot", 0.5))}))
    with pytest.raises(ValueError, match="share > 0"):
        maps.make_scenario(TINY.__class__(**{**TINY.__dict__, "ally_units": (("zealot", 0.0), ("stalker", 1.0))}))
    split = TINY.__class__(**{**TINY.__dict__, "split": (0.2, 0.8)})
    with pytest.raises(ValueError, match="random split needs one unit type for all its squads"):
        maps.make_scenario(split)


def test_type_channels_split_the_untyped_images(tiny_env):
    """Each side's type channels sum to the one-channel image of the same battle, the group images
    likewise, and the unit vector gains the type one-hot."""
    env = tiny_env
    params = env.default_params()
    obs, state = env.reset(jax.random.PRNGKey(1), params)
    assert obs.local.shape == (2, 8, 8, 2) and obs.world.shape == (8, 8, 4)
    assert env.n_local_channels == 2 and env.n_world_channels == 4 and env.n_unit_features == 8
    b, g = state.battle, state.groups
    u = params.scenario.params.units
    frac = observe.health_fraction(b.health, b.shield, u.max_health, u.max_shield)
    plain = observe.observe(b.pos, frac, g, 6, params.scenario.params.size, 8)
    np.testing.assert_allclose(np.asarray(obs.world[..., :2].sum(-1)), np.asarray(plain.world[..., 0]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(obs.world[..., 2:].sum(-1)), np.asarray(plain.world[..., 1]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(obs.local.sum(-1)), np.asarray(plain.local[..., 0]), atol=1e-6)
    # the Stalkers' channel holds the three Stalkers' health mass, the Zealots' the three Zealots'
    assert float(obs.world[..., 0].sum()) == pytest.approx(3.0, abs=1e-5)
    assert float(obs.world[..., 1].sum()) == pytest.approx(3.0, abs=1e-5)
    np.testing.assert_array_equal(np.asarray(obs.units[:, 4:]), np.eye(4)[[0, 1, 0, 1, 0, 1, 2, 2, 3, 3]])


def test_kmeans_features_groups_by_type(tiny_env):
    """With the type weight far above the block's extent, k = 2 puts the Stalkers in one group and
    the Zealots in the other, at reset and after the next decision (warm start)."""
    env = tiny_env
    params = env.default_params()
    obs, state = env.reset(jax.random.PRNGKey(2), params)
    labels = np.asarray(state.groups.labels)
    assert len(set(labels[0::2])) == 1 and len(set(labels[1::2])) == 1 and labels[0] != labels[1]
    feats = np.asarray(env.cluster_features(state.battle))
    assert feats.shape == (6, 3)  # two type columns, one health column
    np.testing.assert_allclose(feats[:, :2], np.eye(2)[[0, 1] * 3] * 10.0)
    np.testing.assert_allclose(feats[:, 2], 2.0)  # full health
    _, new, *_ = env.step_env(jax.random.PRNGKey(3), state, jnp.zeros((2, 2)), params)
    np.testing.assert_array_equal(np.asarray(new.groups.labels), labels)  # the same troops
    # the groups' centres are their members' mean positions
    pos = np.asarray(new.battle.pos[:6])
    for j in range(2):
        np.testing.assert_allclose(np.asarray(new.groups.centers[j]), pos[labels == j].mean(0), atol=1e-4)


def test_kmeans_features_without_features_is_position_kmeans():
    """F = 0 features: the same groups as `kmeans` from the same cold start."""
    rng = np.random.default_rng(0)
    pos = jnp.asarray(rng.uniform(0, 30, (20, 2)).astype(np.float32))
    alive = jnp.asarray(rng.random(20) > 0.2)
    key = jax.random.PRNGKey(4)
    a = decompose.kmeans(key, pos, alive, 3, 10, None)
    b = decompose.kmeans_features(key, pos, alive, jnp.zeros((20, 0)), 3, 10, None)
    np.testing.assert_array_equal(np.asarray(a.labels), np.asarray(b.labels))
    np.testing.assert_allclose(np.asarray(a.centers), np.asarray(b.centers))


def test_kmeans_features_config_is_validated():
    with pytest.raises(ValueError, match="kmeans_type_weight must be"):
        EnvConfig(decomposition="kmeans_features", kmeans_type_weight=-1.0)
    with pytest.raises(ValueError, match="kmeans_health_weight must be"):
        EnvConfig(kmeans_health_weight=float("nan"))
    with pytest.raises(ValueError, match="kmeans_features"):
        EnvConfig(decomposition="kmeans-features")


@pytest.mark.parametrize("decomposition", ["kmeans_features", "kmeans_learned"])
def test_a_mixed_map_trains_with_feature_kmeans(tiny_env, decomposition):
    """Two smoke-sized updates on the tiny mixed map: the network takes the type channels, the
    update runs and its parameters stay finite. With `kmeans_learned` the choice head learns
    (its gradient is not zero) and the trained policy plays through the evaluation path."""
    from marl_cluster import evaluation, metrics
    from marl_cluster.agents import train
    from marl_cluster.env import default_train_config

    cfg = default_train_config(TINY.name, "smoke", n_battles=8, k=2, decomposition=decomposition)
    cfg = dataclasses.replace(cfg, n_steps=4, total_steps=8 * 4 * 2, updates_per_chunk=2, n_minibatches=2)
    trainer = train.make_train(cfg)
    compiled = train.compile_trainer(trainer, jax.local_devices()[:1])
    ts0 = compiled.init()
    ts, m = compiled.chunk(ts0)
    assert int(ts.update[0]) == 2 and bool(m.params_finite.all())
    # the picks of every decision in every update's rollout (T x B of them), and the rows' shares
    n_choices = len(cfg.env.learned_type_weights) if decomposition == "kmeans_learned" else 0
    assert m.choices.shape == (1, 2, n_choices)
    weights = cfg.env.learned_type_weights if n_choices else ()
    rows = metrics.chunk_rows(m, 2, 64, 1.0, 1.0, weights)
    if n_choices:
        assert (np.asarray(m.choices).sum(-1) == cfg.n_steps * 8).all()
        shares = [rows[0][c] for c in metrics.choice_columns(weights)]
        np.testing.assert_allclose(shares, np.asarray(m.choices[0]).sum(0) / (2 * cfg.n_steps * 8))
    assert not [c for c in rows[0] if c.startswith("type_weight_")] or n_choices
    kernels = [x for x in jax.tree_util.tree_leaves(ts.params) if x.ndim == 5]  # [seeds, p, p, C_in, C_out]
    assert kernels and kernels[0].shape[3] == 2 + 4  # Ta local + (Ta + Te) world channels
    assert ("choice" in ts.params) == (decomposition == "kmeans_learned")
    if decomposition == "kmeans_learned":
        # the chooser acts on every decision but one that ended its episode (its pick is never applied)
        mask = train.policy_mask(trainer.parts, group_mask=jnp.asarray([[True, False]] * 3),
                                 done=jnp.asarray([False, True, False]))
        np.testing.assert_array_equal(np.asarray(mask), [[True, False, True], [True, False, False],
                                                         [True, False, True]])
        assert ts.params["choice"]["kernel"].shape[-1] == len(cfg.env.learned_type_weights)
        assert not np.allclose(np.asarray(ts.params["choice"]["kernel"]), np.asarray(ts0.params["choice"]["kernel"]))
        variables = {"params": jax.tree_util.tree_map(lambda a: a[0], ts.params)}
        out = evaluation.make_evaluate(trainer, 4)(variables, jax.random.PRNGKey(0))
        assert out["outcome"].shape == (4,)
        # every battle made at least its first decision, and none more than the episode holds
        per_battle = np.asarray(out["choice_counts"]).sum(1)
        assert out["choice_counts"].shape == (4, len(cfg.env.learned_type_weights))
        assert (per_battle >= 1).all() and (per_battle <= trainer.env.n_decisions).all()


# ------------------------------------------------------------------ kmeans_learned (issue 17, item 4)
def _learned_env(**kw):
    return ClusterEnv(EnvConfig(sim=SimConfig(map=TINY.name, n_battles=1), decomposition="kmeans_learned", k=2,
                                resolution=8, **kw))


def test_kmeans_learned_clusters_with_the_chosen_weight(tiny_env):
    """A decision given (moves, choice c) after one that picked c too groups the survivors exactly
    as `kmeans_features` with `kmeans_type_weight` = learned_type_weights[c] does (warm-started
    from the groups before); a pick that differs from the last one clusters from a cold start, as
    an episode's first clustering does; a bare move array keeps the config's weight."""
    weights = (0.0, 10.0)
    env = _learned_env(learned_type_weights=weights, kmeans_type_weight=10.0)
    params = env.default_params()
    _, state = env.reset(jax.random.PRNGKey(0), params)
    assert int(state.choice) == -1  # made at the config's weight
    # allies 0-2 on the left, 3-5 on the right, 11 cells apart; the types alternate (0, 1, 0, 1, 0, 1),
    # so grouping by place and grouping by type disagree
    left_right = jnp.asarray([[4.0, 10.0], [4.0, 13.0], [4.0, 16.0], [15.0, 10.0], [15.0, 13.0], [15.0, 16.0]])
    state = state.replace(battle=state.battle.replace(pos=state.battle.pos.at[:6].set(left_right)))
    moves = jnp.zeros(env.action_shape)
    key = jax.random.PRNGKey(1)
    for c, w in enumerate(weights):
        ref = ClusterEnv(EnvConfig(sim=SimConfig(map=TINY.name, n_battles=1), decomposition="kmeans_features", k=2,
                                   resolution=8, kmeans_type_weight=w))
        _, want, *_ = ref.step_env(key, state, moves, ref.default_params())
        same = state.replace(choice=jnp.int32(c))  # the last decision picked c too
        _, got, *_ = env.step_env(key, same, (moves, jnp.int32(c)), params)
        np.testing.assert_array_equal(np.asarray(got.groups.labels), np.asarray(want.groups.labels))
        np.testing.assert_allclose(np.asarray(got.groups.centers), np.asarray(want.groups.centers))
        assert int(got.choice) == c
    _, bare, *_ = env.step_env(key, same, moves, params)
    np.testing.assert_array_equal(np.asarray(bare.groups.labels), np.asarray(got.groups.labels))  # weight 10
    assert int(bare.choice) == 1
    # so the choice decides the groups: weight 10 splits by type, weight 0 by place
    _, by_place, *_ = env.step_env(key, state.replace(choice=jnp.int32(0)), (moves, jnp.int32(0)), params)
    types = np.asarray(env.unit_type[: env.scenario.n_allies])
    by_type = np.asarray(got.groups.labels)
    assert all(len(set(types[by_type == g])) == 1 for g in range(2))
    place = np.asarray(by_place.groups.labels)
    assert len(set(place[:3])) == 1 and len(set(place[3:])) == 1 and place[0] != place[3]
    # then weight 10 again: warm-started from the place groups K-means would keep them, a local
    # optimum (within-group squared distances 302, against 197 for the type split: a type-1 unit on
    # the left is 89 from its own group's centre and 143 from the other's), so the changed pick
    # clusters from a cold start instead, which finds the type split
    _, switched, *_ = env.step_env(key, by_place.replace(battle=state.battle), (moves, jnp.int32(1)), params)
    warm = env.cluster(key, switched.battle, by_place.groups, jnp.int32(1))
    cold = env.cluster(key, switched.battle, None, jnp.int32(1))
    np.testing.assert_array_equal(np.asarray(warm.labels), place)
    np.testing.assert_array_equal(np.asarray(switched.groups.labels), np.asarray(cold.labels))
    again = np.asarray(switched.groups.labels)
    assert all(len(set(types[again == g])) == 1 for g in range(2))  # by type, as at the reset
    assert int(switched.choice) == 1


def test_the_evaluation_counts_the_picks_of_running_battles(tiny_env):
    """An actor that always picks weight 2 puts every live decision in column 2, and a battle's
    count stops when it ends: a battle won or lost early counted fewer decisions than the episode
    holds, one still running at the time limit all of them."""
    from marl_cluster import evaluation
    from marl_cluster.control.group_scripted import centroid_groups
    from marl_cluster.sim.types import LOSS, WIN

    env = _learned_env()
    attack = evaluation.group_actor(env, centroid_groups)  # every group at the enemies: battles end early

    def act(variables, obs, state, key):  # attack, cluster with learned_type_weights[2]
        moves = attack(variables, obs, state, key)
        return moves, jnp.full(moves.shape[:1], 2, jnp.int32)

    out = jax.device_get(evaluation.make_env_play(env, act, 8)(None, jax.random.PRNGKey(1)))
    counts, outcome = np.asarray(out["choice_counts"]), np.asarray(out["outcome"])
    assert counts.shape == (8, len(env.config.learned_type_weights))
    assert (counts[:, [0, 1, 3]] == 0).all() and (counts[:, 2] >= 1).all()
    ended = (outcome == WIN) | (outcome == LOSS)
    assert ended.any()
    assert (counts[ended, 2] < env.n_decisions).all() and (counts[~ended, 2] == env.n_decisions).all()
    shares = evaluation.choice_shares(counts, env.config.learned_type_weights)
    assert shares == {"0": 0.0, "3": 0.0, "10": 1.0, "30": 0.0}
    assert evaluation.choice_shares(np.array([[1, 0, 2, 1], [0, 0, 0, 0]]), (0, 3, 10, 30)) == {
        "0": 0.25, "3": 0.0, "10": 0.5, "30": 0.25}


def test_kmeans_learned_is_validated_before_anything_compiles(tiny_env):
    from marl_cluster.config import override

    with pytest.raises(ValueError, match="learned_type_weights must be a tuple of at least 2"):
        EnvConfig(decomposition="kmeans_learned", learned_type_weights=(1.0,))
    with pytest.raises(ValueError, match=r"learned_type_weights\[1\] must be >= 0"):
        EnvConfig(decomposition="kmeans_learned", learned_type_weights=(1.0, -2.0))
    with pytest.raises(ValueError, match="several allied unit types; map 'hill' has one"):
        ClusterEnv(EnvConfig(sim=SimConfig(map="hill"), decomposition="kmeans_learned"))
    cfg = override(EnvConfig(), "learned_type_weights", "0, 5,20")
    assert cfg.learned_type_weights == (0.0, 5.0, 20.0)
    with pytest.raises(ValueError, match="comma-separated numbers"):
        override(EnvConfig(), "learned_type_weights", "0,heavy")


def test_with_choice_adds_one_agent_column():
    """The choice's column of log_prob and entropy is its own categorical's; the groups' columns are
    the base distribution's."""
    from marl_cluster.agents.distributions import FactorizedCategorical, WithChoice

    base = FactorizedCategorical(2, 3)
    dist = WithChoice(base, 4)
    g_logits = jax.random.normal(jax.random.PRNGKey(0), (5, 2, 6))
    c_logits = jnp.log(jnp.asarray([[0.1, 0.2, 0.3, 0.4]] * 5))
    raw = dist.sample_no_postprocessing((g_logits, c_logits), jax.random.PRNGKey(1))
    assert raw[0].shape == (5, 2, 2) and raw[1].shape == (5,) and raw[1].dtype == jnp.int32
    lp = dist.log_prob((g_logits, c_logits), raw)
    assert lp.shape == (5, 3)
    np.testing.assert_allclose(np.asarray(lp[:, :2]), np.asarray(base.log_prob(g_logits, raw[0])), rtol=1e-6)
    np.testing.assert_allclose(np.exp(np.asarray(lp[:, 2])), np.asarray([0.1, 0.2, 0.3, 0.4])[np.asarray(raw[1])],
                               rtol=1e-5)
    ent = dist.entropy((g_logits, c_logits), None)
    p = np.asarray([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(np.asarray(ent[:, 2]), -(p * np.log(p)).sum(), rtol=1e-5)
    moves, choice = dist.mode((g_logits, c_logits))
    assert moves.shape == (5, 2, 2) and bool((choice == 3).all())


def test_crossfire_is_the_registered_mixed_map():
    """45 allies (27 Stalkers, 18 Zealots) against 18 Marauders and 42 Marines who charge a point;
    its reference plan plays through kmeans_features, and kmeans_learned accepts it."""
    from collections import Counter

    from marl_cluster.control.group_scripted import GROUP_DECOMPOSITIONS, GROUP_POLICIES

    sc = maps.make_scenario("crossfire")
    na = sc.n_allies
    assert (na, sc.n_enemies) == (45, 60)
    assert Counter(sc.composition[:na]) == {"stalker": 27, "zealot": 18}
    assert Counter(sc.composition[na:]) == {"marauder": 18, "marine": 42}
    assert float(sc.params.objective[2]) > 0
    assert "crossfire" in GROUP_POLICIES and GROUP_DECOMPOSITIONS["crossfire"] == "kmeans_features"
    env = ClusterEnv(EnvConfig(sim=SimConfig(map="crossfire"), decomposition="kmeans_learned"))
    assert env.n_cluster_choices == len(EnvConfig().learned_type_weights)


def test_flat_mixed_is_flat_with_mixed_armies():
    """flat's block and arc, each side 27 Stalkers and 18 Zealots; the arc's lower wing (spawned
    first, so the first half of the enemies, which flat's plan fights first) is the Stalkers."""
    from collections import Counter

    from marl_cluster.control.group_scripted import GROUP_DECOMPOSITIONS, GROUP_POLICIES, flat_groups

    sc, flat = maps.make_scenario("flat_mixed"), maps.make_scenario("flat")
    na = sc.n_allies
    assert (na, sc.n_enemies) == (flat.n_allies, flat.n_enemies) == (45, 45)
    assert Counter(sc.composition[:na]) == Counter(sc.composition[na:]) == {"stalker": 27, "zealot": 18}
    assert set(sc.composition[na:na + 27]) == {"stalker"}
    slots = np.asarray(sc.spawn.squad_slots)  # [2, E, 2]
    assert slots[0, :27, 1].mean() < 32.0 < slots[1, :18, 1].mean()  # Stalkers below the army's row, Zealots above
    assert tuple(np.asarray(sc.params.size)) == tuple(np.asarray(flat.params.size))
    assert GROUP_POLICIES["flat_mixed"] is flat_groups and "flat_mixed" not in GROUP_DECOMPOSITIONS
    env = ClusterEnv(EnvConfig(sim=SimConfig(map="flat_mixed"), decomposition="kmeans_learned"))
    assert env.n_cluster_choices == len(EnvConfig().learned_type_weights)
