"""Typed, frozen configurations, and the names and constants every layer shares.

This module is a leaf: it imports nothing of the package, so the simulator, the environment and
the trainer all import their vocabulary from here (`Stance`, `Targeting`, `DT`, the network
`PRESETS`) and nothing here can form an import cycle.

Each config validates what it can on its own when built, before anything compiles, and raises a
ValueError that names the field, the value and what is allowed. What depends on a map (the map's
name, whether it can place the armies, `k <= n_allies`, a spawn curriculum needing a
`spawn_region`) is checked one layer up, by `marl_cluster.env.check_config` (called by
`ClusterEnv` and so by the trainer) and `marl_cluster.sim.maps.scenario_for`, which also build the
scenario. Building a config therefore builds nothing: no scenario, no array.
"""

from __future__ import annotations

import dataclasses
import enum

DT = 1.0 / 16.0  # seconds per world tick (StarCraft II "Faster" runs 16 game ticks a second)


class _Named(enum.IntEnum):
    """An int enum whose members are also known by a lower-case label ('attack_move'), the form
    configs and JSON hold."""

    @property
    def label(self) -> str:
        return self.name.lower()

    @classmethod
    def labels(cls) -> tuple[str, ...]:
        return tuple(m.label for m in cls)

    @classmethod
    def parse(cls, value, field: str | None = None):
        """The member for a label or member; a ValueError naming `field` and the labels otherwise."""
        if isinstance(value, cls):
            return value
        if isinstance(value, str) and value.upper() in cls.__members__ and value == value.lower():
            return cls[value.upper()]
        raise ValueError(f"{field or cls.__name__} must be one of {list(cls.labels())}, got {value!r}")


class Stance(_Named):
    """How a unit follows its order point. The values are what the simulator's `Orders.stance`
    arrays hold."""

    MOVE = 0  # walk to the target while the weapon cools down; fire when ready and in range
    ATTACK_MOVE = 1  # walk to the target, but stop when an enemy is in range and chase what is near
    HOLD = 2  # never move; fire at whatever comes into range


# the stances a group policy's members may be given (EnvConfig.stance); HOLD would never move
GROUP_STANCES = (Stance.MOVE, Stance.ATTACK_MOVE)


class Targeting(_Named):
    """Which enemy in range a unit fires at."""

    CLOSEST = 0  # the nearest one
    WEAKEST = 1  # the one with the least health + shield, ties by distance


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



# --------------------------------------------------------------------------------------- network
@dataclasses.dataclass(frozen=True)
class NetConfig:
    """Widths of the actor-critic (`agents.networks.ActorCritic`). `norm`: 'batch' (Table 1),
    'layer' or 'none'. `resolution` is the image size the preset is built for; a `TrainConfig`'s
    environment renders at it unless `EnvConfig.resolution` says otherwise."""

    resolution: int
    conv: tuple[tuple[int, int, int], ...]  # (features, kernel, stride) per conv layer
    pool: tuple[bool, ...]  # 2x2 average pool after each conv layer
    conv_norm: tuple[bool, ...]  # normalisation after each conv layer
    pre: tuple[int, ...]  # dense widths before the Bi-LSTM
    pre_norm: tuple[bool, ...]
    lstm: int  # hidden size of each direction
    post: tuple[int, ...]  # dense widths after the Bi-LSTM
    post_norm: tuple[bool, ...]
    critic: tuple[int, ...]  # widths of the centralised value MLP
    norm: str = "layer"


# `paper` is the paper's Table 1 (84 x 84 images, BatchNorm where the table has it). `fast` is
# sized for a CPU: 32 x 32 images, smaller widths, LayerNorm, and convolutions whose kernel equals
# their stride, which `networks.PatchConv` runs as a reshape and one matrix product (XLA's CPU
# convolutions and their gradients are slow for images this small; docs/performance.md has the
# timings). `smoke` is tiny, for tests.
PRESETS: dict[str, NetConfig] = {
    "paper": NetConfig(
        resolution=84,
        conv=((16, 4, 1), (16, 3, 1), (16, 3, 1)),
        pool=(True, True, False),
        conv_norm=(False, False, True),
        pre=(600, 300),
        pre_norm=(True, False),
        lstm=300,
        post=(300, 150, 150),
        post_norm=(True, True, True),
        critic=(300, 150),
        norm="batch",
    ),
    "fast": NetConfig(
        resolution=32,
        conv=((16, 4, 4), (32, 2, 2)),
        pool=(False, False),
        conv_norm=(False, False),
        pre=(128,),
        pre_norm=(True,),
        lstm=64,
        post=(64,),
        post_norm=(False,),
        critic=(128, 64),
        norm="layer",
    ),
    "smoke": NetConfig(
        resolution=16,
        conv=((8, 4, 4),),
        pool=(False,),
        conv_norm=(False,),
        pre=(32,),
        pre_norm=(False,),
        lstm=16,
        post=(16,),
        post_norm=(False,),
        critic=(32,),
        norm="layer",
    ),
}
PRESET_NAMES = tuple(PRESETS)


# --------------------------------------------------------------------------------------- sim
def parse_live_range(text, field: str, most: int | None = None) -> tuple[int, int]:
    """A live army size, "N" or "LO-HI", as (lo, hi) with 1 <= lo <= hi (<= `most` when given); a
    ValueError naming the field, the value and what is allowed otherwise."""
    allowed = "an integer N or a range LO-HI with 1 <= LO <= HI" + (f" <= {most}" if most is not None else "")
    parts = str(text).split("-") if isinstance(text, str) else None
    try:
        lo, hi = (int(parts[0]), int(parts[-1])) if parts and len(parts) <= 2 else (None, None)
    except ValueError:
        lo = hi = None
    if lo is None or not 1 <= lo <= hi or (most is not None and hi > most):
        raise ValueError(f"{field} must be {allowed}, got {text!r}")
    return lo, hi


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """What to simulate: the map, how many battles side by side, the armies, the decision length.

    `n_allies` / `n_enemies` None take the map's defaults. The map's name and whether it can place
    the armies are checked where the scenario is built (`sim.maps.scenario_for`, `env.check_config`).

    `live_allies` / `live_enemies`: how many of the `n_allies` / `n_enemies` units each episode
    starts alive, as "N" or "LO-HI" (a uniform draw per episode, inclusive); the rest of the
    fixed-size arrays spawn dead, so a policy built for the full armies plays smaller ones (issue
    18). None: every ally, and the map's own enemy total (defense draws 38-58).

    `map_scale` s: the map with every length times s and its armies times s^2 (`sim.maps.scaled`),
    e.g. s = sqrt(2) for hill at 90 v 96, s = 2 for 180 v 192; `n_allies` / `n_enemies` None then
    take the scaled map's counts.
    """

    map: str = "hill"
    n_battles: int = 1024
    n_allies: int | None = None
    n_enemies: int | None = None
    frame_skip: int = 8  # world ticks per decision
    ally_targeting: str = Targeting.CLOSEST.label  # a `Targeting` label
    enemy_targeting: str = Targeting.CLOSEST.label
    live_allies: str | None = None  # "N" or "LO-HI"
    live_enemies: str | None = None
    map_scale: float = 1.0

    def __post_init__(self):
        c = "SimConfig"
        check_float(c, "map_scale", self.map_scale, 0.0, lo_open=True)
        for f in ("live_allies", "live_enemies"):
            if getattr(self, f) is not None:
                parse_live_range(getattr(self, f), f"{c}.{f}")
        if not isinstance(self.map, str) or not self.map:
            raise ValueError(f"{c}.map must be a map name, got {self.map!r}")
        check_int(c, "n_battles", self.n_battles)
        if self.n_allies is not None:
            check_int(c, "n_allies", self.n_allies)
        if self.n_enemies is not None:
            check_int(c, "n_enemies", self.n_enemies)
        check_int(c, "frame_skip", self.frame_skip)
        Targeting.parse(self.ally_targeting, f"{c}.ally_targeting")
        Targeting.parse(self.enemy_targeting, f"{c}.enemy_targeting")


# --------------------------------------------------------------------------------------- env
DECOMPOSITIONS = ("kmeans", "kmeans_features", "kmeans_learned", "independent", "grid", "army_grid")
STANCE_NAMES = tuple(s.label for s in GROUP_STANCES)
TERMINAL_POTENTIALS = ("zero", "final")  # EnvConfig.terminal_potential
# the image size of an environment used on its own (EnvConfig.resolution None, no TrainConfig);
# a TrainConfig's environment takes its preset's instead
DEFAULT_RESOLUTION = 32


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The decision-level environment: how the army is grouped, seen and commanded.

    One decision = cluster the living allies into groups -> observe -> each group gets a 2-D move
    in [-1, 1]^2 -> every member walks to `center + action_scale * action` for `sim.frame_skip`
    world ticks. `decomposition='independent'` makes every ally its own group (k = n_allies,
    `ClusterEnv.n_groups`).
    """

    sim: SimConfig = SimConfig()
    decomposition: str = "kmeans"
    k: int = 4  # groups per battle (ignored by 'independent'); at most the army's size
    kmeans_iters: int = 10
    # k-means++ seedings of a cold start (each episode's first clustering), best inertia kept;
    # warm starts track the groups from there. 1 is cheapest: the spawn block is regular.
    kmeans_inits: int = 1
    # decomposition 'kmeans_features': K-means on position plus each ally's unit-type one-hot times
    # `kmeans_type_weight` and its health fraction times `kmeans_health_weight`, both in cells (two
    # units of different types are sqrt(2) * w apart in the type coordinates; the allied block is
    # about 6 x 13 cells, so 10 splits by type before it splits by place). A map with one ally type
    # has no type coordinates; a weight of 0 drops its coordinates.
    kmeans_type_weight: float = 10.0
    kmeans_health_weight: float = 2.0
    # decomposition 'kmeans_learned': `kmeans_features` whose type weight the policy picks at each
    # decision from these values (cells), a categorical action of the whole army beside the groups'
    # moves; the next decision's groups are clustered with it. An episode's first clustering, and
    # an actor that gives no choice (the adapters, the scripted group policies), use
    # `kmeans_type_weight`. 0 groups by place alone, 30 by type first on any allied block here.
    learned_type_weights: tuple[float, ...] = (0.0, 3.0, 10.0, 30.0)
    # square observation images, R x R (the paper: 84). None: the preset's `NetConfig.resolution`
    # when trained (`TrainConfig.resolved_env`), DEFAULT_RESOLUTION when the env is used alone
    resolution: int | None = None
    action_scale: float = 8.0  # the paper's "constant coefficient" c, in cells
    terrain_channel: bool = False  # add impassable terrain as a third global channel
    # how members follow the group target, a label of GROUP_STANCES (see config.Stance).
    # attack_move: stop to fight what is in range, chase what comes within reach. With "move" a
    # group sent at the enemy walks into it between shots, so a group policy that wins with
    # attack_move loses with it, and PPO on hill only learns to avoid the fight (docs/training.md).
    stance: str = Stance.ATTACK_MOVE.label
    win_bonus: float = 1.0
    loss_penalty: float = 1.0
    timeout_penalty: float = 0.5
    # potential-based reward for closing in on the enemy (env.ClusterEnv.potential); 0 turns it off.
    # Without it a random policy on hill never comes within range of the holding enemy, so every
    # episode times out with zero damage and PPO has nothing to learn from.
    approach_shaping: float = 1.0
    # a curriculum of starting states: the chance that a training episode starts with the allied
    # block anywhere in the map's `spawn_region` instead of its usual place (the map must have
    # one). Evaluation always uses the usual start (EnvParams.spawn_spread = 0).
    spawn_spread: float = 0.0
    # Learner options under test (issue 13); each default keeps the published behaviour.
    # time_in_obs: add the fraction of the episode's time limit still left (`Observation.time_left`,
    # 1 at the start, 0 at the limit) to every group's features and to the critic. Episodes end on
    # a clock the policy cannot otherwise see, so without it neither the value of a state nor the
    # choice between pressing on and waiting can depend on the time left. Off, the network and its
    # parameter tree are exactly today's.
    time_in_obs: bool = False
    # shaping_gamma: None gives today's shaping term phi(s') - phi(s); a number g gives
    # g * phi(s') - phi(s) (phi = 0 at the end). Only with g equal to PPO's gamma does the
    # shaping sum to -phi(s0) in every discounted return, which is what makes it policy-invariant
    # (Ng et al. 1999); undiscounted it pays a little for standing still under gamma < 1.
    # `TrainConfig.discount_shaping` sets it to the trainer's gamma.
    shaping_gamma: float | None = None
    # terminal_potential: the potential the shaping gives an episode's end. "zero" (today's):
    # phi(end) = 0 however the episode ended, the textbook form; its last term, -phi(s), pays an
    # episode that times out far from the enemy back every cell it never closed (about +0.5 on
    # hill from the spawn, as much as the time-out penalty costs), so under gamma < 1 hanging back
    # at the end is nearly free. "final": phi(end) is the final state's own potential, which is
    # already 0 after a wipe-out (wins and losses by elimination are unchanged); a time-out keeps
    # what distance it ended at, so the shaping sums to phi(end) - phi(start) undiscounted.
    terminal_potential: str = "zero"

    def __post_init__(self):
        c = "EnvConfig"
        if not isinstance(self.sim, SimConfig):
            raise ValueError(f"{c}.sim must be a SimConfig, got {type(self.sim).__name__}")
        check_choice(c, "decomposition", self.decomposition, DECOMPOSITIONS)
        if self.decomposition != "independent":
            check_int(c, "k", self.k, 1)  # the upper bound, the army's size, needs the map
        check_int(c, "kmeans_iters", self.kmeans_iters, 1)
        check_int(c, "kmeans_inits", self.kmeans_inits, 1)
        check_float(c, "kmeans_type_weight", self.kmeans_type_weight, 0.0)
        check_float(c, "kmeans_health_weight", self.kmeans_health_weight, 0.0)
        w = self.learned_type_weights
        if not isinstance(w, tuple) or len(w) < 2:
            raise ValueError(f"{c}.learned_type_weights must be a tuple of at least 2 weights (cells), got {w!r}")
        for i, v in enumerate(w):
            check_float(c, f"learned_type_weights[{i}]", v, 0.0)
        if self.resolution is not None:
            check_int(c, "resolution", self.resolution, 8, 512)
        check_float(c, "action_scale", self.action_scale, 0.0, lo_open=True)
        if not isinstance(self.terrain_channel, bool):
            raise ValueError(f"{c}.terrain_channel must be true or false, got {self.terrain_channel!r}")
        check_choice(c, "stance", self.stance, STANCE_NAMES)
        for f in ("win_bonus", "loss_penalty", "timeout_penalty", "approach_shaping"):
            check_float(c, f, getattr(self, f), 0.0)
        check_float(c, "spawn_spread", self.spawn_spread, 0.0, 1.0)
        if not isinstance(self.time_in_obs, bool):
            raise ValueError(f"{c}.time_in_obs must be true or false, got {self.time_in_obs!r}")
        if self.shaping_gamma is not None:
            check_float(c, "shaping_gamma", self.shaping_gamma, 0.0, 1.0)
        check_choice(c, "terminal_potential", self.terminal_potential, TERMINAL_POTENTIALS)

    @property
    def image_resolution(self) -> int:
        """R of the R x R images this environment renders."""
        return DEFAULT_RESOLUTION if self.resolution is None else self.resolution

    @property
    def group_stance(self) -> Stance:
        """The `Stance` every group member is ordered with."""
        return Stance.parse(self.stance)


# --------------------------------------------------------------------------------------- train
TRAIN_BATTLES = 256  # default battles side by side for training (SimConfig's 1024 is for the env alone)
BUFFER_NAMES = ("images", "units")
HEAD_NAMES = ("tanh", "linear", "discrete", "binned_normal")  # TrainConfig.head
CATEGORICAL_HEADS = ("discrete", "binned_normal")  # heads whose actions are bins (a closed-form mean)
LR_SCHEDULES = ("anneal_total", "constant", "anneal_fixed")  # TrainConfig.lr_schedule
DETERMINISTIC_ACTIONS = ("mode", "mean")  # TrainConfig.deterministic_action
CRITIC_UNITS = ("flat", "pooled")  # TrainConfig.critic_units


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """PPO on the decision-level environment.

    The network is `PRESETS[preset]`; the environment renders at the preset's resolution unless
    `env.resolution` sets one (`resolved_env` is the environment the trainer builds).
    """

    env: EnvConfig = EnvConfig()
    preset: str = "fast"
    n_steps: int = 16  # decisions per battle per rollout
    total_steps: int = 3_000_000  # environment decisions (battles x decisions) to train for
    n_epochs: int = 4
    n_minibatches: int = 4
    # lr 1e-3 and ent_coef 0.001 go with the discrete head (issue 13): with 3e-4 and 0.01 the
    # categoricals stayed near uniform when training first passed the target, and their mode lost
    # (docs/training.md, "A learner that wins: the defaults of issue 13")
    lr: float = 1e-3
    anneal_lr: bool = True  # False: a constant learning rate, whatever lr_schedule says
    # How the learning rate falls (with anneal_lr). "anneal_total" (today's): linearly to 0 over
    # total_steps, so the same seed at two budgets sees two learning rates at the same update and
    # learns two different things. "constant": lr throughout. "anneal_fixed": linearly to 0 over
    # lr_anneal_steps decisions whatever total_steps is (0 after them), so a short run is the
    # start of a long one and runs of different budgets compare update for update.
    lr_schedule: str = "anneal_total"
    lr_anneal_steps: int = 3_000_000  # decisions, the horizon of "anneal_fixed" (ignored otherwise)
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.001
    # An entropy-bonus schedule (issue 13, under test): None keeps ent_coef throughout (today's).
    # A number moves the coefficient linearly from ent_coef at the first update to ent_coef_final
    # after ent_anneal_steps decisions, and holds it there. A negative final value is a penalty on
    # entropy: it sharpens the policy late, so that its mode (what evaluations and the stop check
    # play) comes to be the policy that was trained, instead of a broad policy's favourite bin.
    ent_coef_final: float | None = None
    ent_anneal_steps: int = 1_000_000  # decisions (per seed), the horizon of the schedule
    max_grad_norm: float = 0.5
    # The actor's output layer (agents.networks.ActorCritic). "discrete" (the default since issue
    # 13): each action component is drawn from its own categorical over `action_bins` evenly
    # spaced values of [-1, 1] (agents.distributions); while it is broad its mode lags its
    # samples, so see deterministic_action. The others are read as brax's tanh-Gaussian
    # (move = tanh(N(loc, softplus(s) + 0.001))). "tanh" (the default before): Dense + tanh, so loc and s lie in
    # [-1, 1]: the mode tanh(loc) never exceeds tanh(1) = 0.76 (a group cannot be sent the full
    # action_scale by the mode), and the pre-tanh std stays within [0.31, 1.31]. "linear": loc is
    # the Dense output itself, so the mode reaches any point of (-1, 1); s = 3 tanh(raw / 3), so the
    # pre-tanh std stays within (0.05, 3.05), bounded both ways with a gradient everywhere.
    # "binned_normal": the same categoricals as "discrete", each a normal density (loc, std) at
    # the bins, so its mode is the bin nearest loc and follows the samples' drift.
    head: str = "discrete"
    action_bins: int = 5  # values per action component with head="discrete" (odd: 0 is one)
    # The deterministic policy that evaluations and the stop check play ("mode" in eval.json and
    # the acceptance table). "mode": the distribution's most probable action. "mean" (head
    # "discrete" only): each component's expected value, the move a broad policy's samples make on
    # average; a broad categorical's mode sends every group the full value of one bin instead
    # (docs/training.md). The tanh-Gaussian heads have no closed-form mean, so they take "mode".
    deterministic_action: str = "mode"
    # discount_shaping: the environment's shaping uses this config's gamma (env.shaping_gamma =
    # gamma, `resolved_env`), the policy-invariant form; an env.shaping_gamma set to another
    # value is an error. False: env.shaping_gamma as given (None: today's undiscounted term).
    discount_shaping: bool = False
    buffer: str = "images"  # what the rollout keeps: "images" (float16) or "units" (re-rasterised)
    # How the centralised critic reads every unit's state (issue 18). "flat" (today's): the [U, F]
    # unit vector flattened into its first layer, so the parameters fix the army's size and a
    # checkpoint only loads at the size it was trained at. "pooled": a shared per-unit layer,
    # then the masked means over living allies and over living enemies and both sides' living
    # counts / 50, so no parameter depends on U and one policy plays any army size (with the
    # independent agent the groups are the allies, and the Bi-LSTM reads any number of them).
    critic_units: str = "flat"
    updates_per_chunk: int = 10  # updates fused into one jitted call between host logs
    seed: int = 0
    n_seeds: int = 1

    def __post_init__(self):
        c = "TrainConfig"
        if not isinstance(self.env, EnvConfig):
            raise ValueError(f"{c}.env must be an EnvConfig, got {type(self.env).__name__}")
        check_choice(c, "preset", self.preset, PRESET_NAMES)
        check_choice(c, "buffer", self.buffer, BUFFER_NAMES)
        check_choice(c, "head", self.head, HEAD_NAMES)
        check_choice(c, "lr_schedule", self.lr_schedule, LR_SCHEDULES)
        check_choice(c, "deterministic_action", self.deterministic_action, DETERMINISTIC_ACTIONS)
        check_choice(c, "critic_units", self.critic_units, CRITIC_UNITS)
        if self.deterministic_action == "mean" and self.head not in CATEGORICAL_HEADS:
            raise ValueError(
                f"{c}.deterministic_action='mean' needs a categorical head {CATEGORICAL_HEADS} (the "
                f"expected value of each categorical), got head={self.head!r}, whose tanh-Gaussian has no "
                "closed-form mean; use 'mode'"
            )
        if not isinstance(self.discount_shaping, bool):
            raise ValueError(f"{c}.discount_shaping must be true or false, got {self.discount_shaping!r}")
        for f in ("n_steps", "total_steps", "n_epochs", "n_minibatches", "updates_per_chunk", "n_seeds"):
            check_int(c, f, getattr(self, f))
        check_int(c, "action_bins", self.action_bins, 2)
        check_int(c, "seed", self.seed, 0)
        if not isinstance(self.anneal_lr, bool):
            raise ValueError(f"{c}.anneal_lr must be true or false, got {self.anneal_lr!r}")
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
        check_int(c, "lr_anneal_steps", self.lr_anneal_steps)
        if self.ent_coef_final is not None:
            check_float(c, "ent_coef_final", self.ent_coef_final, -1.0, 1.0)
        check_int(c, "ent_anneal_steps", self.ent_anneal_steps)
        if self.lr_schedule == "anneal_fixed" and self.lr_anneal_steps < self.steps_per_update:
            raise ValueError(
                f"{c}.lr_anneal_steps={self.lr_anneal_steps} is less than one rollout "
                f"({self.steps_per_update} decisions), so 'anneal_fixed' would never train; raise it"
            )
        if not self.anneal_lr and self.lr_schedule != "anneal_total":
            raise ValueError(
                f"{c}.anneal_lr=False means a constant learning rate, which contradicts "
                f"lr_schedule={self.lr_schedule!r}; set lr_schedule alone"
            )
        if self.discount_shaping and self.env.shaping_gamma not in (None, self.gamma):
            raise ValueError(
                f"{c}.discount_shaping=True sets env.shaping_gamma to gamma={self.gamma}, but "
                f"env.shaping_gamma={self.env.shaping_gamma}; unset one of them"
            )

    @property
    def net(self) -> NetConfig:
        """The actor-critic's widths: the preset's."""
        return PRESETS[self.preset]

    @property
    def resolved_env(self) -> EnvConfig:
        """`env` with its image resolution filled in from the preset where it sets none, and its
        shaping discounted by `gamma` under `discount_shaping`."""
        env = self.env
        if env.resolution is None:
            env = dataclasses.replace(env, resolution=self.net.resolution)
        if self.discount_shaping:
            env = dataclasses.replace(env, shaping_gamma=self.gamma)
        return env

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


# --------------------------------------------------------------------------------------- JSON
def config_to_dict(cfg) -> dict:
    """A (nested) config as plain JSON-able data (tuples as lists, as JSON reads them back)."""
    def plain(v):
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return [plain(x) for x in v] if isinstance(v, (tuple, list)) else v
    return plain(dataclasses.asdict(cfg))


def _fields_of(cls, d, where: str) -> dict:
    if not isinstance(d, dict):
        raise ValueError(f"{where} must be a mapping of {cls.__name__} fields, got {type(d).__name__}")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"{where} has unknown field(s) {unknown}; {cls.__name__} fields: {sorted(known)}")
    return dict(d)


def _tuples(value):
    """JSON lists back to the tuples the frozen configs hold."""
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


# TrainConfig fields added after runs were already being written, with the behaviour those runs had
_ABSENT_FROM_OLDER_RUNS = {"head": "tanh", "action_bins": 5, "deterministic_action": "mode",
                           "lr_schedule": "anneal_total", "discount_shaping": False}


def train_config_from_dict(d: dict) -> TrainConfig:
    """Inverse of `config_to_dict` for a `TrainConfig`. Fields absent from `d` (an older run's
    config.json) take the behaviour the code had before they existed (`_ABSENT_FROM_OLDER_RUNS`)
    or, for the rest, today's defaults; unknown fields raise a ValueError naming them.

    Older config.json files stored the preset's image resolution as `env.resolution`; a value
    equal to the preset's reads back as None (the preset's), so it compares equal to a new one.
    """
    top = _fields_of(TrainConfig, d, "config")
    # a field that did not exist when the run was written means what the code did then, not
    # today's default (an older run's checkpoint has a tanh-Gaussian head whatever the default is)
    top = {**_ABSENT_FROM_OLDER_RUNS, **top}
    env = _fields_of(EnvConfig, top.get("env", {}), "config 'env'")
    sim = _fields_of(SimConfig, env.get("sim", {}), "config 'env.sim'")
    env = {k: _tuples(v) for k, v in env.items()}  # JSON lists back to tuples (learned_type_weights)
    env["sim"] = SimConfig(**sim)
    preset = top.get("preset", TrainConfig.preset)
    if preset in PRESETS and env.get("resolution") == PRESETS[preset].resolution:
        env["resolution"] = None
    return TrainConfig(**{**top, "env": EnvConfig(**env)})


# --------------------------------------------------------------------------------------- override
_BOOL = {"true": True, "1": True, "false": False, "0": False}


def _parse(path: str, type_text: str, text: str):
    """`text` parsed to the field type `type_text` (the annotation as written, e.g. 'int | None')."""
    kinds = [t.strip() for t in type_text.split("|")]
    if "None" in kinds and text in ("None", "none", "null"):
        return None
    kind = next((k for k in kinds if k != "None"), "str")
    if kind == "bool":
        if text.lower() not in _BOOL:
            raise ValueError(f"{path} must be true or false, got {text!r}")
        return _BOOL[text.lower()]
    if kind == "int":
        try:
            return int(text)
        except ValueError:
            none = " or None" if "None" in kinds else ""
            raise ValueError(f"{path} must be an integer{none}, got {text!r}") from None
    if kind == "float":
        try:
            return float(text)
        except ValueError:
            raise ValueError(f"{path} must be a number, got {text!r}") from None
    if kind == "tuple[float, ...]":  # comma-separated, e.g. "0,3,10,30"
        try:
            return tuple(float(v) for v in text.strip("()[] ").split(","))
        except ValueError:
            raise ValueError(f"{path} must be comma-separated numbers (e.g. 0,3,10), got {text!r}") from None
    return text


def override(cfg, dotted: str, text: str, _prefix: str = ""):
    """`cfg` with the field at `dotted` (e.g. 'env.k', 'lr', 'env.sim.n_battles') set from `text`,
    parsed to the field's declared type ('None' sets an optional field to None). The new config
    validates itself; an unknown field, a dotted path into a non-section or an unparsable value
    raises a ValueError naming the path."""
    head, _, rest = dotted.partition(".")
    name = type(cfg).__name__
    path = f"{_prefix}{head}"
    fields = {f.name: f for f in dataclasses.fields(cfg)}
    if head not in fields:
        raise ValueError(f"{name} has no field {head!r} (in {_prefix + dotted!r}); fields: {sorted(fields)}")
    current = getattr(cfg, head)
    if rest:
        if not dataclasses.is_dataclass(current):
            raise ValueError(f"{name}.{head} is not a config section, so {_prefix + dotted!r} is invalid")
        return dataclasses.replace(cfg, **{head: override(current, rest, text, f"{path}.")})
    if dataclasses.is_dataclass(current):
        sub = sorted(f.name for f in dataclasses.fields(current))
        raise ValueError(f"{path} is a config section; set one of its fields ({path}.FIELD), one of {sub}")
    # the annotation as written (this module postpones annotations, so it is a string)
    return dataclasses.replace(cfg, **{head: _parse(path, str(fields[head].type), text)})

