"""Named condition presets and per-episode randomization.

A preset is a set of `Conditions` changes plus the sensor and channel effects the
environments add on top of the physics: Gaussian observation noise, a delay of the
commands and i.i.d. loss of command packets. Randomization ranges are drawn once per
episode from the environment's seeded generator, so the same seed gives the same episode.

Preset values were chosen so that each one visibly changes what the seed 000 policy
achieves on ``transport_v0`` (measured RMS place error over the last half, default episode,
seeds 0-4: nominal 0.19 m; slippery 0.71-0.88 m; with voltage_scale 0.5 the saturated preset
changed nothing (0.19 m), at 0.35 it reaches 0.30-0.43 m with the box still carried, at 0.3
robots collided; see tests/test_policies.py):

====================  =============================================================
``nominal``           the default `Conditions` (μ = 1, full battery, datasheet torque)
``slippery``          floor friction μ = 0.05 (ice-like): the wheels slip when they
                      accelerate or turn
``saturated``         battery at 35 % and half the stall torque: a Burger tops out at
                      about 0.069 m/s, barely above what its formation place needs
``slippery+saturated`` both
====================  =============================================================
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from formation_mj.errors import ConfigError
from formation_mj.physics.conditions import Conditions
from formation_mj.validation import check_choice, check_number

PRESETS: dict[str, dict[str, float]] = {
    "nominal": {},
    "slippery": {"floor_friction": 0.05},
    "saturated": {"voltage_scale": 0.35, "torque_scale": 0.5},
    "slippery+saturated": {"floor_friction": 0.05, "voltage_scale": 0.35, "torque_scale": 0.5},
}

# What may be randomized per episode: (low bound, high bound) of the allowed values.
CHANNEL_FIELDS: dict[str, tuple[float, float, str]] = {
    "sensor_noise": (0.0, 1.0, "std of Gaussian noise added to every observation element [its unit]"),
    "action_delay": (0, 20, "control steps between an action and its effect"),
    "packet_loss": (0.0, 1.0, "probability that a robot's new command is lost (it keeps the last one)"),
}
PHYSICS_RANDOMIZABLE = ("floor_friction", "castor_friction", "payload_mass", "payload_friction",
                        "voltage_scale", "torque_scale")
RANDOMIZABLE = PHYSICS_RANDOMIZABLE + tuple(CHANNEL_FIELDS)


@dataclass(frozen=True)
class EpisodeConditions:
    """Everything physical about one episode: the physics `Conditions` and the channel."""

    physics: Conditions = field(default_factory=Conditions)
    sensor_noise: float = 0.0
    action_delay: int = 0
    packet_loss: float = 0.0


def _check_channel(name: str, value: Any, where: str) -> float:
    low, high, _ = CHANNEL_FIELDS[name]
    value = check_number(f"{where}.{name}", value, low, high)
    if name == "action_delay":
        if value != int(value):
            raise ConfigError(f"{where}.{name}", f"must be a whole number of steps, got {value:g}")
        return int(value)
    return value


@dataclass(frozen=True)
class ConditionSampler:
    """Draws `EpisodeConditions`: a preset, fixed overrides, then uniform ranges.

    Args:
        preset: one of `PRESETS`.
        overrides: fixed values (Conditions fields or channel fields) on top of the preset.
        randomize: name -> (low, high), drawn uniformly per episode (``action_delay`` as an
            integer in [low, high]).
    """

    preset: str = "nominal"
    overrides: Mapping[str, Any] = field(default_factory=dict)
    randomize: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    base: Conditions = field(default_factory=Conditions)

    def __post_init__(self):
        check_choice("preset", self.preset, PRESETS)
        allowed = set(Conditions.__dataclass_fields__) | set(CHANNEL_FIELDS)
        for key in self.overrides:
            if key not in allowed:
                raise ConfigError(f"conditions.{key}", f"unknown key; allowed: {', '.join(sorted(allowed))}")
        for key, bounds in self.randomize.items():
            if key not in RANDOMIZABLE:
                raise ConfigError(f"randomize.{key}",
                                  f"cannot be randomized; allowed: {', '.join(RANDOMIZABLE)}")
            if not (isinstance(bounds, (tuple, list)) and len(bounds) == 2):
                raise ConfigError(f"randomize.{key}", f"expected (low, high), got {bounds!r}")
            low, high = (check_number(f"randomize.{key}[{i}]", b) for i, b in enumerate(bounds))
            if low > high:
                raise ConfigError(f"randomize.{key}", f"low {low:g} > high {high:g}")
            self._values({key: low}, "randomize")  # both ends must be valid values
            self._values({key: high}, "randomize")
        self.fixed()  # the fixed part must be valid on its own

    def _values(self, values: Mapping[str, Any], where: str) -> EpisodeConditions:
        physics = {k: v for k, v in values.items() if k not in CHANNEL_FIELDS}
        channel: dict[str, Any] = {k: _check_channel(k, v, where) for k, v in values.items()
                                   if k in CHANNEL_FIELDS}
        try:
            conditions = self.base.replace(**physics) if physics else self.base
        except ConfigError as err:
            raise ConfigError(err.field.replace("conditions.", f"{where}.", 1), err.message) from None
        return EpisodeConditions(physics=conditions, **channel)

    def fixed(self) -> EpisodeConditions:
        """The conditions without randomization (preset + overrides)."""
        return self._values({**PRESETS[self.preset], **self.overrides}, "conditions")

    def sample(self, rng: np.random.Generator) -> EpisodeConditions:
        """One episode's conditions, drawn from ``rng`` (always the same number of draws)."""
        values = {**PRESETS[self.preset], **self.overrides}
        for key in sorted(self.randomize):
            low, high = self.randomize[key]
            if key == "action_delay":
                values[key] = int(rng.integers(int(low), int(high) + 1))
            else:
                values[key] = float(rng.uniform(low, high))
        return self._values(values, "randomize")
