"""Typed, frozen configurations. Each validates itself when built, before anything compiles, and
raises a ValueError that names the field, the value and what is allowed."""

from __future__ import annotations

import dataclasses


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
        self.scenario()  # raises if the map cannot place the requested armies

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
