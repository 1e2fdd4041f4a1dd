"""Typed, frozen configurations. Each validates itself when built, before anything compiles, and
raises a ValueError that names the field, the value and what is allowed."""

from __future__ import annotations

import dataclasses
import functools


def check_int(cls: str, field: str, value, lo: int | None = 1, hi: int | None = None) -> None:
    """Raise unless `value` is an int in [lo, hi]."""
    ok = isinstance(value, int) and not isinstance(value, bool)
    if ok and lo is not None and value < lo:
        ok = False
    if ok and hi is not None and value > hi:
        ok = False
    if not ok:
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{cls}.{field} must be an integer {rng}, got {value!r}")


def check_float(cls: str, field: str, value, lo: float | None = None, hi: float | None = None,
                lo_open: bool = False) -> None:
    """Raise unless `value` is a finite number in the given range (`lo_open`: strictly above lo)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{cls}.{field} must be a number, got {value!r}") from None
    bad = v != v or v in (float("inf"), float("-inf"))
    if lo is not None and (v <= lo if lo_open else v < lo):
        bad = True
    if hi is not None and v > hi:
        bad = True
    if bad:
        lo_s = "" if lo is None else (f"> {lo}" if lo_open else f">= {lo}")
        hi_s = "" if hi is None else f"<= {hi}"
        rng = " and ".join(s for s in (lo_s, hi_s) if s) or "finite"
        raise ValueError(f"{cls}.{field} must be {rng}, got {value!r}")


def check_choice(cls: str, field: str, value, allowed) -> None:
    """Raise unless `value` is one of `allowed`."""
    if value not in allowed:
        raise ValueError(f"{cls}.{field} must be one of {sorted(allowed)}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """What to simulate: the map, how many battles side by side, the armies, the decision length.

    `n_allies` / `n_enemies` None take the map's defaults.
    """

    map: str = "hill"
    n_battles: int = 1024
    n_allies: int | None = None
    n_enemies: int | None = None
    frame_skip: int = 8
    ally_targeting: str = "closest"
    enemy_targeting: str = "closest"

    def __post_init__(self):
        from marl_cluster.sim.maps import MAPS

        check_choice("SimConfig", "map", self.map, MAPS)
        check_int("SimConfig", "n_battles", self.n_battles)
        if self.n_allies is not None:
            check_int("SimConfig", "n_allies", self.n_allies)
        if self.n_enemies is not None:
            check_int("SimConfig", "n_enemies", self.n_enemies)
        check_int("SimConfig", "frame_skip", self.frame_skip)
        check_choice("SimConfig", "ally_targeting", self.ally_targeting, ("closest", "weakest"))
        check_choice("SimConfig", "enemy_targeting", self.enemy_targeting, ("closest", "weakest"))
        _ = self.scenario  # raises if the map cannot place the requested armies

    @functools.cached_property
    def scenario(self):
        """The validated `Scenario` for this configuration."""
        from marl_cluster.sim.maps import make_scenario

        return make_scenario(
            self.map,
            self.n_allies,
            self.n_enemies,
            ally_targeting=self.ally_targeting,
            enemy_targeting=self.enemy_targeting,
        )


DECOMPOSITIONS = ("kmeans", "independent", "grid")
STANCE_NAMES = ("move", "attack_move")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The decision-level environment: how the army is grouped, seen and commanded.

    One decision = cluster the living allies into groups -> observe -> each group gets a 2-D move
    in [-1, 1]^2 -> every member walks to `center + action_scale * action` for `sim.frame_skip`
    world ticks. `decomposition='independent'` makes every ally its own group (k = n_allies).
    """

    sim: SimConfig = SimConfig()
    decomposition: str = "kmeans"
    k: int = 4
    kmeans_iters: int = 10
    # k-means++ seedings of a cold start (each episode's first clustering), best inertia kept;
    # warm starts track the groups from there. 1 is cheapest: the spawn block is regular.
    kmeans_inits: int = 1
    resolution: int = 32  # square observation images, R x R (the paper: 84)
    action_scale: float = 8.0  # the paper's "constant coefficient" c, in cells
    terrain_channel: bool = False  # add impassable terrain as a third global channel
    # how members follow the group target (see sim.types). attack_move: stop to fight what is in
    # range, chase what comes within 9 cells. With "move" a group sent at the enemy walks into it
    # between shots: hill's reference strategy as a group policy then loses 95 % of its episodes
    # instead of winning 98 % (README, "Training"), and PPO on hill only learns to avoid the fight.
    stance: str = "attack_move"
    win_bonus: float = 1.0
    loss_penalty: float = 1.0
    timeout_penalty: float = 0.5
    # potential-based reward for closing in on the enemy (env.ClusterEnv.potential); 0 turns it off.
    # Without it a random policy on hill never comes within range of the holding enemy, so every
    # episode times out with zero damage and PPO has nothing to learn from (measured: 60 updates).
    approach_shaping: float = 1.0
    # a curriculum of starting states: the chance that a training episode starts with the allied
    # block anywhere in the map's `spawn_region` instead of its usual place. Evaluation always uses
    # the usual start (EnvParams.spawn_spread = 0).
    spawn_spread: float = 0.0

    def __post_init__(self):
        c = "EnvConfig"
        if not isinstance(self.sim, SimConfig):
            raise ValueError(f"{c}.sim must be a SimConfig, got {type(self.sim).__name__}")
        check_choice(c, "decomposition", self.decomposition, DECOMPOSITIONS)
        n_allies = self.sim.scenario.n_allies
        if self.decomposition != "independent":
            check_int(c, "k", self.k, 1, n_allies)
        check_int(c, "kmeans_iters", self.kmeans_iters, 1)
        check_int(c, "kmeans_inits", self.kmeans_inits, 1)
        check_int(c, "resolution", self.resolution, 8, 512)
        check_float(c, "action_scale", self.action_scale, 0.0, lo_open=True)
        check_choice(c, "stance", self.stance, STANCE_NAMES)
        for f in ("win_bonus", "loss_penalty", "timeout_penalty", "approach_shaping"):
            check_float(c, f, getattr(self, f), 0.0)
        check_float(c, "spawn_spread", self.spawn_spread, 0.0, 1.0)
        if self.spawn_spread > 0:
            from marl_cluster.sim.maps import MAPS

            if MAPS[self.sim.map].spawn_region is None:
                with_region = sorted(m for m, spec in MAPS.items() if spec.spawn_region is not None)
                raise ValueError(
                    f"{c}.spawn_spread={self.spawn_spread} needs a map with a spawn_region; "
                    f"map {self.sim.map!r} has none (maps with one: {with_region})"
                )

    @property
    def n_groups(self) -> int:
        """Groups per battle: k, or one per ally for the independent decomposition."""
        return self.sim.scenario.n_allies if self.decomposition == "independent" else self.k


PRESET_NAMES = ("paper", "fast", "smoke")
TRAIN_BATTLES = 256  # default battles side by side for training (SimConfig's 1024 is for the env alone)
BUFFER_NAMES = ("images", "units")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """PPO on the decision-level environment. `env.resolution` must match the preset's."""

    env: EnvConfig = EnvConfig()
    preset: str = "fast"
    n_steps: int = 16  # decisions per battle per rollout
    # environment decisions (battles x decisions) to train for; at ~2,000 decisions/s on 2 cores, 25 min
    total_steps: int = 3_000_000
    n_epochs: int = 4
    n_minibatches: int = 4
    lr: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.01
    max_grad_norm: float = 0.5
    buffer: str = "images"  # what the rollout keeps: "images" (float16) or "units" (re-rasterised)
    updates_per_chunk: int = 10  # updates fused into one jitted call between host logs
    seed: int = 0
    n_seeds: int = 1

    def __post_init__(self):
        c = "TrainConfig"
        check_choice(c, "preset", self.preset, PRESET_NAMES)
        check_choice(c, "buffer", self.buffer, BUFFER_NAMES)
        from marl_cluster.agents.networks import PRESETS

        want = PRESETS[self.preset].resolution
        if self.env.resolution != want:
            raise ValueError(
                f"{c}.env.resolution must be {want} for preset {self.preset!r}, got {self.env.resolution}"
            )
        for f in ("n_steps", "total_steps", "n_epochs", "n_minibatches", "updates_per_chunk", "n_seeds"):
            check_int(c, f, getattr(self, f))
        check_int(c, "seed", self.seed, 0)
        check_float(c, "lr", self.lr, 0.0, lo_open=True)
        check_float(c, "gamma", self.gamma, 0.0, 1.0)
        check_float(c, "gae_lambda", self.gae_lambda, 0.0, 1.0)
        check_float(c, "clip_eps", self.clip_eps, 0.0, lo_open=True)
        for f in ("vf_coef", "ent_coef", "max_grad_norm"):
            check_float(c, f, getattr(self, f), 0.0)
        if self.n_steps % self.n_minibatches:
            raise ValueError(
                f"{c}.n_minibatches={self.n_minibatches} must divide n_steps={self.n_steps} "
                "(each minibatch holds every battle at n_steps / n_minibatches of its rollout steps)"
            )
        if self.n_updates < 1:
            raise ValueError(
                f"{c}.total_steps={self.total_steps} is less than one rollout "
                f"({self.steps_per_update} decisions); raise total_steps"
            )

    @property
    def steps_per_update(self) -> int:
        """Environment decisions per PPO update (battles x rollout length)."""
        return self.env.sim.n_battles * self.n_steps

    @property
    def n_updates(self) -> int:
        return self.total_steps // self.steps_per_update

    @property
    def n_chunks(self) -> int:
        return -(-self.n_updates // self.updates_per_chunk)


def default_train_config(map_name: str = "hill", preset: str = "fast", **env_kwargs) -> TrainConfig:
    """A `TrainConfig` with the preset's image resolution filled in."""
    from marl_cluster.agents.networks import PRESETS

    check_choice("TrainConfig", "preset", preset, PRESETS)
    from marl_cluster.sim.maps import MAPS

    check_choice("SimConfig", "map", map_name, MAPS)
    # the map's spawn curriculum for training, unless the caller sets one
    env_kwargs.setdefault("spawn_spread", MAPS[map_name].train_spawn_spread)
    sim_kwargs = {k: env_kwargs.pop(k) for k in list(env_kwargs) if k in SimConfig.__dataclass_fields__}
    # 256 battles: at 2,200 decisions/s an update takes ~2 s, so PPO gets ~30 updates a minute
    sim_kwargs.setdefault("n_battles", TRAIN_BATTLES)
    env = EnvConfig(sim=SimConfig(map=map_name, **sim_kwargs), resolution=PRESETS[preset].resolution, **env_kwargs)
    return TrainConfig(env=env, preset=preset)


def config_to_dict(cfg) -> dict:
    """A (nested) config as plain JSON-able data."""
    return dataclasses.asdict(cfg)


def train_config_from_dict(d: dict) -> TrainConfig:
    """Inverse of `config_to_dict` for a `TrainConfig`."""
    env = dict(d["env"])
    env["sim"] = SimConfig(**env["sim"])
    return TrainConfig(**{**d, "env": EnvConfig(**env)})


def override(cfg, dotted: str, text: str):
    """`cfg` with the field at `dotted` (e.g. 'env.k', 'lr', 'env.sim.n_battles') set from `text`,
    parsed to the field's current type; a clear error for an unknown field."""
    head, _, rest = dotted.partition(".")
    fields = {f.name: f for f in dataclasses.fields(cfg)}
    if head not in fields:
        raise ValueError(f"{type(cfg).__name__} has no field {head!r}; fields: {sorted(fields)}")
    current = getattr(cfg, head)
    if rest:
        if not dataclasses.is_dataclass(current):
            raise ValueError(f"{type(cfg).__name__}.{head} is not a config section, so {dotted!r} is invalid")
        return dataclasses.replace(cfg, **{head: override(current, rest, text)})
    if isinstance(current, bool):
        if text.lower() not in ("true", "false", "1", "0"):
            raise ValueError(f"{head} must be true or false, got {text!r}")
        value = text.lower() in ("true", "1")
    elif isinstance(current, int) or (current is None and text.lstrip("-").isdigit()):
        try:
            value = int(text)
        except ValueError:
            raise ValueError(f"{head} must be an integer, got {text!r}") from None
    elif isinstance(current, float):
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{head} must be a number, got {text!r}") from None
    else:
        value = None if text == "None" else text
    return dataclasses.replace(cfg, **{head: value})
