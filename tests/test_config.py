"""config.py: a leaf that builds nothing, its enums, `override` parsing and the JSON round trip."""

from __future__ import annotations

import ast
import dataclasses
import json
import os
import subprocess
import sys

import pytest

from marl_cluster import config as C
from marl_cluster.config import (
    DT,
    GROUP_STANCES,
    PRESETS,
    EnvConfig,
    SimConfig,
    Stance,
    Targeting,
    TrainConfig,
    config_to_dict,
    override,
    train_config_from_dict,
)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _python(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


# ------------------------------------------------------------------------------------ a leaf
def test_config_imports_nothing_of_the_package_not_even_lazily():
    tree = ast.parse(open(C.__file__).read())
    imported = []
    for node in ast.walk(tree):  # every import, at top level or inside a function
        if isinstance(node, ast.Import):
            imported += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            imported.append("." * node.level + (node.module or ""))
    assert imported, "the walk found no import at all"
    inside = [m for m in imported if m.startswith(("marl_cluster", "."))]
    assert not inside, inside
    assert "__import__" not in open(C.__file__).read() and "importlib" not in open(C.__file__).read()


def test_importing_and_using_config_loads_no_other_module_of_the_package_nor_jax():
    code = (
        "import sys, json\n"
        "from marl_cluster import config as C\n"
        "t = C.TrainConfig(); C.SimConfig(map='defense', n_allies=12); C.EnvConfig(decomposition='independent')\n"
        "t2 = C.train_config_from_dict(json.loads(json.dumps(C.config_to_dict(t))))\n"
        "C.override(t2, 'env.sim.n_battles', '64'); t2.resolved_env; t2.net\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.startswith('marl_cluster') or m == 'jax')))\n"
    )
    assert json.loads(_python(code)) == ["marl_cluster", "marl_cluster.config"]


def test_defaults_build_no_scenario():
    code = (
        "import sys\n"
        "from marl_cluster.config import SimConfig, EnvConfig, TrainConfig\n"
        "SimConfig(); EnvConfig(); TrainConfig(); SimConfig(map='no such map')\n"
        "print('marl_cluster.sim.maps' in sys.modules)\n"
    )
    assert _python(code) == "False"


# ------------------------------------------------------------------------------------ enums
def test_stance_values_are_what_the_simulator_uses():
    from marl_cluster.sim import types

    assert (int(Stance.MOVE), int(Stance.ATTACK_MOVE), int(Stance.HOLD)) == (0, 1, 2)
    assert (types.MOVE, types.ATTACK_MOVE, types.HOLD) == (Stance.MOVE, Stance.ATTACK_MOVE, Stance.HOLD)
    assert types.HOLD is Stance.HOLD  # one definition, not a copy


@pytest.mark.parametrize("enum", [Stance, Targeting])
def test_enum_labels_round_trip(enum):
    for member in enum:
        assert enum.parse(member.label) is member
        assert enum.parse(member) is member
        assert member.label == member.name.lower()
    assert enum.labels() == tuple(m.label for m in enum)


@pytest.mark.parametrize("bad", ["dance", "MOVE", "Attack_Move", 1, None])
def test_enum_parse_names_the_field_and_the_labels(bad):
    with pytest.raises(ValueError, match=r"SimConfig\.stance must be one of \['move', 'attack_move', 'hold'\]"):
        Stance.parse(bad, "SimConfig.stance")


def test_config_name_lists_come_from_the_enums():
    assert C.STANCE_NAMES == tuple(s.label for s in GROUP_STANCES) == ("move", "attack_move")
    assert EnvConfig(stance="move").group_stance is Stance.MOVE
    with pytest.raises(ValueError, match="EnvConfig.stance"):
        EnvConfig(stance="hold")  # a group policy's members always move
    for t in Targeting.labels():
        assert SimConfig(ally_targeting=t, enemy_targeting=t).ally_targeting == t
    with pytest.raises(ValueError, match=r"SimConfig\.enemy_targeting must be one of \['closest', 'weakest'\]"):
        SimConfig(enemy_targeting="random")


def test_the_scenario_holds_the_enums_and_the_one_dt():
    import jax

    from marl_cluster.sim import maps
    from marl_cluster.sim.types import SimParams

    assert SimParams.__dataclass_fields__["dt"].default == DT == 1.0 / 16.0
    sc = maps.scenario_for(SimConfig(map="hill", ally_targeting="weakest"))
    assert sc.params.ally_targeting is Targeting.WEAKEST and sc.params.enemy_targeting is Targeting.CLOSEST
    assert float(sc.params.dt) == DT
    assert sc.params.time_limit == round(maps.HILL.time_limit_s / DT)
    assert [int(s) for s in sc.spawn.squad_stance] == [Stance.HOLD]
    # the time limit is static: a Python int, not a traced leaf, so shapes can be computed from it
    assert isinstance(sc.params.time_limit, int)
    n_leaves = len(jax.tree_util.tree_leaves(sc.params))
    assert len(jax.tree_util.tree_leaves(sc.params.replace(time_limit=7))) == n_leaves
    assert jax.tree_util.tree_structure(sc.params.replace(time_limit=7)) != jax.tree_util.tree_structure(sc.params)
    assert sc.params.n_decisions(8) == -(-sc.params.time_limit // 8)


# ------------------------------------------------------------------------------------ resolution
def test_resolution_comes_from_the_preset_when_trained():
    assert EnvConfig().resolution is None and EnvConfig().image_resolution == C.DEFAULT_RESOLUTION
    for name, net in PRESETS.items():
        t = TrainConfig(preset=name)
        assert t.net is net and t.resolved_env.resolution == net.resolution
        assert t.env.resolution is None  # not stored a second time
    t = TrainConfig(env=EnvConfig(resolution=48), preset="paper")  # an explicit size wins, no cross-check
    assert t.resolved_env.resolution == 48
    # switching the preset follows it
    assert override(TrainConfig(preset="fast"), "preset", "paper").resolved_env.resolution == 84


# ------------------------------------------------------------------------------------ JSON
def _cfg():
    env = EnvConfig(sim=SimConfig(map="defense", n_battles=32, n_allies=20, ally_targeting="weakest"),
                    decomposition="grid", k=6, stance="move", spawn_spread=0.0, terrain_channel=True)
    return TrainConfig(env=env, preset="smoke", n_steps=8, n_minibatches=2, total_steps=10_000, anneal_lr=False)


@pytest.mark.parametrize("cfg", [TrainConfig(), _cfg(), dataclasses.replace(_cfg(), env=EnvConfig(resolution=40))])
def test_config_to_dict_round_trips_through_json(cfg):
    d = json.loads(json.dumps(config_to_dict(cfg)))
    back = train_config_from_dict(d)
    assert back == cfg
    assert config_to_dict(back) == d


# a run directory's config.json as the code before the leaf config wrote it: the preset's
# resolution stored in env, and no n_groups-like derived values
OLD_CONFIG = {
    "env": {
        "sim": {"map": "hill", "n_battles": 256, "n_allies": None, "n_enemies": None, "frame_skip": 8,
                "ally_targeting": "closest", "enemy_targeting": "closest"},
        "decomposition": "kmeans", "k": 4, "kmeans_iters": 10, "kmeans_inits": 1, "resolution": 32,
        "action_scale": 8.0, "terrain_channel": False, "stance": "attack_move", "win_bonus": 1.0,
        "loss_penalty": 1.0, "timeout_penalty": 0.5, "approach_shaping": 1.0, "spawn_spread": 0.5,
    },
    "preset": "fast", "n_steps": 16, "total_steps": 3000000, "n_epochs": 4, "n_minibatches": 4, "lr": 0.0003,
    "anneal_lr": True, "gamma": 0.99, "gae_lambda": 0.95, "clip_eps": 0.2, "vf_coef": 0.5, "ent_coef": 0.01,
    "max_grad_norm": 0.5, "buffer": "images", "updates_per_chunk": 10, "seed": 0, "n_seeds": 1,
}


def test_an_old_run_directorys_config_still_loads():
    cfg = train_config_from_dict(json.loads(json.dumps(OLD_CONFIG)))
    assert cfg.preset == "fast" and cfg.env.sim.map == "hill" and cfg.env.spawn_spread == 0.5
    assert cfg.env.resolution is None and cfg.resolved_env.resolution == 32  # the preset's, read back as such
    from marl_cluster.env import default_train_config

    # what today's defaults give for the same run, less the learner defaults changed since (issue
    # 13), which the old file stores (lr, ent_coef) or reads back as they were (head)
    then = dataclasses.replace(default_train_config("hill", "fast"), head="tanh", lr=3e-4, ent_coef=0.01)
    assert cfg == then
    # an older one still, from before kmeans_inits, terrain_channel and spawn_spread existed
    older = json.loads(json.dumps(OLD_CONFIG))
    for f in ("kmeans_inits", "terrain_channel", "spawn_spread"):
        del older["env"][f]
    assert train_config_from_dict(older).env.spawn_spread == 0.0
    # a resolution that is not the preset's is kept as set
    other = json.loads(json.dumps(OLD_CONFIG))
    other["preset"] = "paper"
    assert train_config_from_dict(other).resolved_env.resolution == 32


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: d["env"].update(n_groups=4), r"config 'env' has unknown field\(s\) \['n_groups'\]"),
        (lambda d: d["env"]["sim"].update(colour="red"), r"config 'env.sim' has unknown field\(s\) \['colour'\]"),
        (lambda d: d.update(env=[1, 2]), "config 'env' must be a mapping of EnvConfig fields, got list"),
        (lambda d: d.update(preset="huge"), "TrainConfig.preset"),
        (lambda d: d["env"].update(k=0), "EnvConfig.k"),
    ],
)
def test_a_bad_config_dict_names_what_is_wrong(mutate, match):
    d = json.loads(json.dumps(OLD_CONFIG))
    mutate(d)
    with pytest.raises(ValueError, match=match):
        train_config_from_dict(d)
    with pytest.raises(ValueError, match="config must be a mapping"):
        train_config_from_dict(["not", "a", "dict"])


# ------------------------------------------------------------------------------------ override
@pytest.mark.parametrize(
    "path, text, want",
    [
        ("anneal_lr", "false", False),
        ("anneal_lr", "True", True),
        ("anneal_lr", "0", False),
        ("env.terrain_channel", "1", True),
        ("n_steps", "32", 32),
        ("lr", "1e-3", 1e-3),
        ("lr", "2", 2.0),
        ("env.sim.n_allies", "12", 12),
        ("env.sim.n_allies", "None", None),
        ("env.resolution", "64", 64),
        ("env.decomposition", "grid", "grid"),
        ("env.stance", "move", "move"),
        ("env.sim.enemy_targeting", "weakest", "weakest"),
        ("env.time_in_obs", "true", True),
        ("env.shaping_gamma", "0.99", 0.99),
        ("env.shaping_gamma", "None", None),
        ("env.terminal_potential", "final", "final"),
        ("head", "linear", "linear"),
        ("lr_schedule", "anneal_fixed", "anneal_fixed"),
        ("lr_anneal_steps", "1000000", 1000000),
        ("discount_shaping", "true", True),
        ("ent_coef_final", "-0.01", -0.01),
        ("ent_coef_final", "None", None),
        ("ent_anneal_steps", "600000", 600000),
    ],
)
def test_override_parses_to_the_fields_type(path, text, want):
    cfg = override(TrainConfig(), path, text)
    got = cfg
    for part in path.split("."):
        got = getattr(got, part)
    assert got == want and type(got) is type(want)


def test_override_sets_an_optional_field_back_to_none():
    cfg = override(TrainConfig(env=EnvConfig(resolution=64)), "env.resolution", "None")
    assert cfg.env.resolution is None


@pytest.mark.parametrize(
    "path, text, match",
    [
        ("learning_rate", "1", r"TrainConfig has no field 'learning_rate'.*fields: \["),
        ("env.kk", "1", r"EnvConfig has no field 'kk' \(in 'env.kk'\)"),
        ("env.sim.colour", "1", r"SimConfig has no field 'colour' \(in 'env.sim.colour'\)"),
        ("lr.x", "1", r"TrainConfig.lr is not a config section, so 'lr.x' is invalid"),
        ("env", "x", r"env is a config section; set one of its fields"),
        ("anneal_lr", "yes", r"anneal_lr must be true or false, got 'yes'"),
        ("n_steps", "1.5", r"n_steps must be an integer, got '1.5'"),
        ("env.sim.n_allies", "many", r"env.sim.n_allies must be an integer or None, got 'many'"),
        ("lr", "fast", r"lr must be a number, got 'fast'"),
        ("env.k", "0", r"EnvConfig.k must be an integer >= 1, got 0"),  # parsed, then validated
        ("lr", "-1", r"TrainConfig.lr must be > 0.0"),
        ("env.stance", "dance", r"EnvConfig.stance must be one of"),
        ("n_steps", "None", r"n_steps must be an integer, got 'None'"),  # not an optional field
        ("env.time_in_obs", "maybe", r"env.time_in_obs must be true or false, got 'maybe'"),
        ("env.shaping_gamma", "1.5", r"EnvConfig.shaping_gamma must be >= 0.0 and <= 1.0, got 1.5"),
        ("env.terminal_potential", "last", r"EnvConfig.terminal_potential must be one of .*'zero'\], got 'last'"),
        ("head", "relu",
         r"TrainConfig.head must be one of \['binned_normal', 'discrete', 'linear', 'tanh'\], got 'relu'"),
        ("lr_schedule", "cosine", r"TrainConfig.lr_schedule must be one of .*'anneal_fixed'.*got 'cosine'"),
        ("lr_anneal_steps", "0", r"TrainConfig.lr_anneal_steps must be an integer >= 1, got 0"),
        ("discount_shaping", "yes", r"discount_shaping must be true or false, got 'yes'"),
        ("ent_coef_final", "-2", r"TrainConfig.ent_coef_final must be >= -1.0 and <= 1.0, got -2"),
        ("ent_anneal_steps", "0", r"TrainConfig.ent_anneal_steps must be an integer >= 1, got 0"),
    ],
)
def test_override_errors_name_the_path_and_what_is_allowed(path, text, match):
    with pytest.raises(ValueError, match=match):
        override(TrainConfig(), path, text)


# ------------------------------------------------------------------------------------ map checks
def test_map_dependent_checks_run_where_the_scenario_is_built():
    from marl_cluster.env import ClusterEnv, check_config, default_train_config

    cfg = EnvConfig(sim=SimConfig(map="moon"))  # a config alone cannot know the maps
    known = (r"SimConfig.map must be one of \['crossfire', 'defense', 'flat', 'flat_mixed', 'hill', 'skirmish'\] "
             r"\(or MAP_xS, the map scaled by S\), got 'moon'")
    for build in (check_config, ClusterEnv):
        with pytest.raises(ValueError, match=known):
            build(cfg)
    with pytest.raises(ValueError, match="SimConfig.map must be one of"):
        default_train_config("moon")
    with pytest.raises(ValueError, match="SimConfig.map must be one of"):
        default_train_config("hill_xbig")
    assert default_train_config("flat_x2", "smoke").env.sim.map == "flat_x2"  # flat scaled by 2: 180 v 180
    with pytest.raises(ValueError, match=r"EnvConfig.k must be an integer in \[1, 6\], got 7"):
        default_train_config("skirmish", "smoke", k=7)
    with pytest.raises(ValueError, match="cannot place 400 units"):
        check_config(EnvConfig(sim=SimConfig(map="flat", n_enemies=400)))
    assert ClusterEnv(EnvConfig(sim=SimConfig(map="skirmish"), decomposition="independent", k=99)).n_groups == 6


# ------------------------------------------------------------------------------------ learner options
def test_learner_defaults_and_an_old_runs_config():
    """The learner's defaults since issue 13 (a discrete head, lr 1e-3, ent_coef 0.001); the other
    options under test stay off. An old run's config.json, written before `head` and the other
    options existed, reads back as it trained (a tanh head), whatever today's defaults are."""
    t = TrainConfig()
    assert (t.head, t.action_bins, t.deterministic_action, t.lr, t.ent_coef) == ("discrete", 5, "mode", 1e-3, 1e-3)
    from marl_cluster.env import default_train_config

    # the default command's head per map (env.TRAIN_HEADS): defense's is unimodal, and --set still wins
    assert [default_train_config(m).head for m in ("hill", "flat", "defense")] == ["discrete", "discrete",
                                                                                   "binned_normal"]
    assert (t.env.time_in_obs, t.env.shaping_gamma) == (False, None)
    assert (t.lr_schedule, t.anneal_lr, t.discount_shaping) == ("anneal_total", True, False)
    old = train_config_from_dict(json.loads(json.dumps(OLD_CONFIG)))
    assert old.env.time_in_obs is False and old.env.shaping_gamma is None
    assert (old.head, old.deterministic_action, old.lr, old.ent_coef) == ("tanh", "mode", 3e-4, 0.01)
    assert old.resolved_env.shaping_gamma is None


def test_discount_shaping_takes_the_trainers_gamma():
    t = TrainConfig(gamma=0.97, discount_shaping=True)
    assert t.env.shaping_gamma is None and t.resolved_env.shaping_gamma == 0.97
    # setting both to the same value is fine; to different values names both
    both = TrainConfig(env=EnvConfig(shaping_gamma=0.97), gamma=0.97, discount_shaping=True)
    assert both.resolved_env.shaping_gamma == 0.97
    with pytest.raises(ValueError, match=r"discount_shaping=True sets env.shaping_gamma to gamma=0.99, but "
                                         r"env.shaping_gamma=0.9"):
        TrainConfig(env=EnvConfig(shaping_gamma=0.9), discount_shaping=True)
    # an explicit env.shaping_gamma without the switch is used as given
    assert TrainConfig(env=EnvConfig(shaping_gamma=0.9)).resolved_env.shaping_gamma == 0.9


def test_lr_schedule_checks_name_the_conflict():
    small = dict(env=EnvConfig(sim=SimConfig(n_battles=8)), n_steps=4, n_minibatches=2, total_steps=320)
    with pytest.raises(ValueError, match=r"lr_anneal_steps=31 is less than one rollout \(32 decisions\)"):
        TrainConfig(**small, lr_schedule="anneal_fixed", lr_anneal_steps=31)
    TrainConfig(**small, lr_schedule="anneal_fixed", lr_anneal_steps=32)
    TrainConfig(**small, lr_anneal_steps=1)  # ignored unless anneal_fixed
    with pytest.raises(ValueError, match=r"anneal_lr=False means a constant learning rate.*'anneal_fixed'"):
        TrainConfig(**small, anneal_lr=False, lr_schedule="anneal_fixed")


def test_learner_options_round_trip_through_json():
    cfg = TrainConfig(env=EnvConfig(time_in_obs=True, shaping_gamma=0.99), head="linear", lr_schedule="anneal_fixed",
                      lr_anneal_steps=1_000_000, discount_shaping=True)
    assert train_config_from_dict(json.loads(json.dumps(config_to_dict(cfg)))) == cfg


def test_an_old_run_directory_can_be_claimed_again_for_resume(tmp_path):
    """`--resume` compares the stored config.json with today's config of the same run: an older
    version's file (resolution stored, fields added since missing) must count as the same run."""
    from marl_cluster import runs

    out = tmp_path / "old_run"
    out.mkdir()
    (out / "config.json").write_text(json.dumps(OLD_CONFIG))
    today = config_to_dict(train_config_from_dict(json.loads(json.dumps(OLD_CONFIG))))
    runs.prepare_run_dir(str(out), today, resume=True)
    assert json.loads((out / "config.json").read_text()) == today
    changed = {**today, "lr": today["lr"] * 2}
    with pytest.raises(ValueError, match="holds a different run"):
        runs.prepare_run_dir(str(out), changed, resume=True)
