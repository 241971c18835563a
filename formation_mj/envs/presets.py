"""Named condition presets and per-episode randomization.

A preset is a set of `Conditions` changes; an env's ``effects`` keyword adds the real-robot
effects of `formation_mj.control.effects` (the schema of a scenario's ``[effects]``: sensor
noise and dropout, command delay and loss, and for a task with messages between robots
their delay and loss). Randomization ranges over both are drawn once per episode from the
environment's seeded generator, so the same seed gives the same episode.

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

from formation_mj.control.effects import DELAY_FIELDS, EFFECT_FIELDS, RENAMED, Effects, check_supported
from formation_mj.errors import ConfigError
from formation_mj.physics.conditions import Conditions
from formation_mj.validation import check_choice, check_number

PRESETS: dict[str, dict[str, float]] = {
    "nominal": {},
    "slippery": {"floor_friction": 0.05},
    "saturated": {"voltage_scale": 0.35, "torque_scale": 0.5},
    "slippery+saturated": {"floor_friction": 0.05, "voltage_scale": 0.35, "torque_scale": 0.5},
}

# The effects every env models (`formation_mj.control.effects`); a task that has messages
# between robots adds MESSAGE_EFFECTS.
ENV_EFFECTS: tuple[str, ...] = ("sensor_noise", "sensor_dropout", "command_delay", "command_loss")
MESSAGE_EFFECTS: tuple[str, ...] = ("message_delay", "message_loss")
PHYSICS_RANDOMIZABLE = ("floor_friction", "castor_friction", "payload_mass", "payload_friction",
                        "voltage_scale", "torque_scale")
EFFECTS_RANDOMIZABLE = tuple(name for name, spec in EFFECT_FIELDS.items() if spec.randomizable)
RANDOMIZABLE = PHYSICS_RANDOMIZABLE + EFFECTS_RANDOMIZABLE
# The order in which randomized values are drawn from an episode's generator: fixed, so a
# seed gives the same episode whatever order the ranges were given in. The first nine keep
# the order they were drawn in under their former names (alphabetical: action_delay,
# castor_friction, floor_friction, packet_loss, ...), so seeds drawn before the effects had
# one schema give the same episodes now.
DRAW_ORDER = ("command_delay", "castor_friction", "floor_friction", "command_loss", "payload_friction",
              "payload_mass", "sensor_noise", "torque_scale", "voltage_scale", "sensor_dropout",
              "message_delay", "message_loss")
assert sorted(DRAW_ORDER) == sorted(RANDOMIZABLE)


@dataclass(frozen=True)
class EpisodeConditions:
    """Everything physical about one episode: the physics `Conditions`, the `Effects`, and
    the effects' delays in control steps."""

    physics: Conditions = field(default_factory=Conditions)
    effects: Effects = field(default_factory=Effects)
    command_delay_steps: int = 0
    message_delay_steps: int = 0


@dataclass(frozen=True)
class ConditionSampler:
    """Draws `EpisodeConditions`: a preset, fixed values, then uniform ranges.

    Args:
        preset: one of `PRESETS`.
        overrides: fixed `Conditions` values on top of the preset (the ``conditions`` keyword).
        randomize: name -> (low, high), drawn uniformly per episode, over `RANDOMIZABLE`
            (a delay as a whole number of control steps in [low, high] s).
        base: the physics the preset and the values change.
        effects: fixed `Effects` values (the ``effects`` keyword, the scenario's schema).
        control_dt: the env's control step [s]; delays are whole multiples of it.
        supported: the effects the env models (others are refused, naming the field).
        runner: the env's name, for those messages.
    """

    preset: str = "nominal"
    overrides: Mapping[str, Any] = field(default_factory=dict)
    randomize: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    base: Conditions = field(default_factory=Conditions)
    effects: Mapping[str, Any] = field(default_factory=dict)
    control_dt: float = 0.1
    supported: tuple[str, ...] = ENV_EFFECTS
    runner: str = "this env"

    def __post_init__(self):
        check_choice("preset", self.preset, PRESETS)
        allowed = set(Conditions.__dataclass_fields__)
        for key in self.overrides:
            if key in RENAMED or key in EFFECT_FIELDS:
                hint = RENAMED[key] if key in RENAMED else key
                raise ConfigError(f"conditions.{key}",
                                  f"an effect, not a physical condition: give it as effects={{...}} ({hint})")
            if key not in allowed:
                raise ConfigError(f"conditions.{key}", f"unknown key; allowed: {', '.join(sorted(allowed))}")
        fixed = Effects.from_mapping(self.effects, "effects")
        fixed.check_supported(self.supported, "effects", self.runner)
        for key, bounds in self.randomize.items():
            if key in RENAMED:
                raise ConfigError(f"randomize.{key}", f"renamed: use {RENAMED[key]}")
            if key not in RANDOMIZABLE:
                raise ConfigError(f"randomize.{key}",
                                  f"cannot be randomized; allowed: {', '.join(RANDOMIZABLE)}")
            if key in EFFECT_FIELDS:
                check_supported([key], self.supported, "randomize", self.runner)
            if not (isinstance(bounds, (tuple, list)) and len(bounds) == 2):
                raise ConfigError(f"randomize.{key}", f"expected (low, high), got {bounds!r}")
            low, high = (check_number(f"randomize.{key}[{i}]", b) for i, b in enumerate(bounds))
            if low > high:
                raise ConfigError(f"randomize.{key}", f"low {low:g} > high {high:g}")
            self._values({key: low}, "randomize")  # both ends must be valid values
            self._values({key: high}, "randomize")
        self.fixed()  # the fixed part must be valid on its own

    def _step_range(self, key: str, low: float, high: float) -> tuple[int, int]:
        """A delay range [low, high] s in whole control steps (its ends must be whole ones)."""
        first, last = (Effects.from_mapping({key: v}, "randomize").steps(key, self.control_dt, "control_dt =",
                                                                         "randomize") for v in (low, high))
        return first, last

    def _values(self, values: Mapping[str, Any], where: str,
                effects_where: str | None = None) -> EpisodeConditions:
        """The episode of ``values``; a bad one raises `ConfigError` on ``where``.<name>
        (``effects_where``.<name> for an effect, when given)."""
        physics = {k: v for k, v in values.items() if k not in EFFECT_FIELDS}
        effects = {k: v for k, v in values.items() if k in EFFECT_FIELDS}
        try:
            conditions = self.base.replace(**physics) if physics else self.base
        except ConfigError as err:
            raise ConfigError(err.field.replace("conditions.", f"{where}.", 1), err.message) from None
        effects_where = effects_where or where
        chosen = Effects.from_mapping(effects, effects_where)
        steps = {f"{name}_steps": chosen.steps(name, self.control_dt, "control_dt =", effects_where)
                 for name in DELAY_FIELDS}
        return EpisodeConditions(physics=conditions, effects=chosen, **steps)

    def _fixed_values(self) -> dict[str, Any]:
        return {**PRESETS[self.preset], **self.overrides, **self.effects}

    def fixed(self) -> EpisodeConditions:
        """The conditions without randomization (preset + fixed values)."""
        return self._values(self._fixed_values(), "conditions", "effects")

    def sample(self, rng: np.random.Generator) -> EpisodeConditions:
        """One episode's conditions, drawn from ``rng`` in `DRAW_ORDER` (always the same
        number of draws)."""
        values = self._fixed_values()
        for key in DRAW_ORDER:
            if key not in self.randomize:
                continue
            low, high = self.randomize[key]
            if key in DELAY_FIELDS:
                first, last = self._step_range(key, low, high)
                values[key] = int(rng.integers(first, last + 1)) * self.control_dt
            else:
                values[key] = float(rng.uniform(low, high))
        return self._values(values, "randomize")
