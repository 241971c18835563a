"""The real-robot effects between the world and what drives the robots, as one schema.

A scenario's ``[effects]`` table and an environment's ``effects={...}`` keyword take the
same fields with the same names and units (`EFFECT_FIELDS`); an env's ``preset`` and
``randomize`` are values and ranges over them (`formation_mj.envs.presets`). Where each
field acts:

- **sensing**: ``sensor_noise`` (Gaussian noise on what is measured) and
  ``sensor_dropout`` (a reading that does not come: the last one is kept); ``odometry``
  (wheel encoders integrated to a pose, seed 001 (2.1)-(2.2), instead of the truth);
- **messages between robots**: ``message_delay`` and ``message_loss`` (seed 001
  sec. 4.2.2: every robot broadcasts its measured state, each message (sender → receiver)
  lost i.i.d.);
- **commands to the robots**: ``command_delay`` and ``command_loss`` (a robot that loses
  its command keeps executing the last one it received);
- **timing**: ``controller_rate`` (a controller that samples slower than the control step,
  its output held in between).

Not every runner models every field; each says which it does (``supported``), and a value
it does not model is refused by `Effects.check_supported` with the list of what it does,
never ignored. Delays are in seconds and must be whole multiples of the period they are
counted in (the controller period in scenario runs, the env's ``control_dt`` in envs).

This module also holds the command channel both runners use (`CommandChannel`, and
`BatchedCommandChannel` for B env copies) and `SensorEffects`, the noise and dropout that
scenario runs apply to the controller's readings (an env adds the noise in its task's
``observe`` and the dropout in `formation_mj.envs.core.TaskCopies.observe`, from the same
fields). All randomness comes from the generator passed in.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from formation_mj.errors import ConfigError
from formation_mj.maths import whole_multiple
from formation_mj.validation import check_keys, check_number


@dataclass(frozen=True)
class EffectField:
    """One field of the schema: its unit, what it means, and its allowed range [low, high]
    (``low`` excluded where ``low_inclusive`` is False)."""

    unit: str
    meaning: str
    low: float = 0.0
    high: float = 1.0
    low_inclusive: bool = True
    randomizable: bool = True


# One table, so the validation, the error messages and the generated schema page agree.
EFFECT_FIELDS: dict[str, EffectField] = {
    "sensor_noise": EffectField(
        "the reading's unit", "std of zero-mean Gaussian noise added to every measured quantity "
        "(an env: every observation element; a scenario run: the poses [m, rad] and velocities "
        "[m/s, rad/s] the controller sees)"),
    "sensor_dropout": EffectField(
        "1", "probability that a robot's new reading does not come (the last one is kept): "
        "a whole observation at an env step, the pose and velocity at a scenario run's "
        "controller sample"),
    "odometry": EffectField(
        "table", "wheel encoders (`EncoderSpec` fields: ticks_per_rev, noise, missing_rate, "
        "missing_size); controllers see the odometry pose of seed 001 (2.1)-(2.2) instead of "
        "the truth", randomizable=False),
    "message_delay": EffectField("s", "from a robot's message to its arrival at the others",
                                 high=60.0),
    "message_loss": EffectField("1", "probability that one message (sender → receiver) is lost"),
    "command_delay": EffectField("s", "from a command to the robot executing it", high=60.0),
    "command_loss": EffectField(
        "1", "probability per step that a robot's new command is lost (it keeps executing "
        "the last one it received)"),
    "controller_rate": EffectField(
        "Hz", "the controller samples at this rate and holds its output in between; unset: "
        "every control step", high=1e4, low_inclusive=False, randomizable=False),
}

DELAY_FIELDS = ("message_delay", "command_delay")

# Former names, so that an old file or keyword is answered with the new one.
RENAMED: dict[str, str] = {
    "action_delay": "command_delay (now in seconds: steps × control_dt)",
    "packet_loss": "command_loss",
    "channel": "message_delay and message_loss (flat fields of [effects])",
    "encoders": "odometry",
}


@dataclass(frozen=True)
class EncoderSpec:
    """Wheel encoders (both robots' sides alike).

    Attributes:
        ticks_per_rev: ticks per wheel revolution (resolution 2π/ticks_per_rev rad).
        noise: each sample's tick increment gets a uniform integer in [-noise, noise] added
            (seed 001 sec. 4.2.2: "a uniformly, zero-mean distributed random number").
        missing_rate: (left, right) probability per sample that ticks go missing.
        missing_size: (left, right) number of ticks lost when they do (seed 001 Fig. 4.7:
            rate 10 %, one tick left, two right).
    """

    ticks_per_rev: int = 2048
    noise: int = 0
    missing_rate: tuple[float, float] = (0.0, 0.0)
    missing_size: tuple[int, int] = (1, 2)


@dataclass(frozen=True)
class Effects:
    """The effects of a run or an env episode; the defaults are ideal (`EFFECT_FIELDS` says
    what each field means and allows)."""

    sensor_noise: float = 0.0
    sensor_dropout: float = 0.0
    odometry: EncoderSpec | None = None
    message_delay: float = 0.0
    message_loss: float = 0.0
    command_delay: float = 0.0
    command_loss: float = 0.0
    controller_rate: float | None = None

    @property
    def ideal(self) -> bool:
        return self == Effects()

    def active(self) -> list[str]:
        """The fields that differ from the ideal, in schema order."""
        ideal = Effects()
        return [f.name for f in dataclasses.fields(self) if getattr(self, f.name) != getattr(ideal, f.name)]

    def check_supported(self, supported: Iterable[str], where: str, runner: str) -> None:
        """`ConfigError` on ``where``.<field> for the first active field ``runner`` does not
        model (a value never silently ignored)."""
        check_supported(self.active(), supported, where, runner)

    def steps(self, name: str, period: float, what: str, field_name: str = "effects") -> int:
        """The delay ``name`` [s] in whole ``period``s [s] (`ConfigError` otherwise)."""
        return whole_multiple(f"{field_name}.{name}", getattr(self, name), period, what, minimum=0)

    def controller_period_steps(self, control_dt: float, field_name: str = "effects.controller_rate") -> int:
        """Control steps per controller sample (1 without a controller_rate)."""
        if self.controller_rate is None:
            return 1
        return whole_multiple(field_name, 1.0 / self.controller_rate, control_dt, "control_dt =",
                              label=f"the controller period 1/{self.controller_rate:g} s")

    def delay_updates(self, control_dt: float) -> int:
        """Controller updates a message takes to arrive."""
        period = self.controller_period_steps(control_dt) * control_dt
        return self.steps("message_delay", period, "the controller period")

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], field_name: str = "effects") -> Effects:
        """Build from a TOML table or keyword dict; an unknown, renamed or out-of-range key
        raises `ConfigError` naming it."""
        if not isinstance(table, Mapping):
            raise ConfigError(field_name, f"expected a table, got {table!r}")
        for key in table:
            if key in RENAMED:
                raise ConfigError(f"{field_name}.{key}", f"renamed: use {RENAMED[key]}")
        check_keys(field_name, table, EFFECT_FIELDS)
        values: dict[str, Any] = {}
        for key, value in table.items():
            if key == "odometry":
                values[key] = encoder_spec(value, f"{field_name}.odometry")
            elif key == "controller_rate" and value is None:
                values[key] = None
            else:
                values[key] = check_value(key, value, f"{field_name}.{key}")
        return cls(**values)


def check_value(name: str, value: Any, field_name: str) -> float:
    """A numeric effect's value checked against its range."""
    spec = EFFECT_FIELDS[name]
    return check_number(field_name, value, spec.low, spec.high, low_inclusive=spec.low_inclusive)


def check_supported(names: Iterable[str], supported: Iterable[str], where: str, runner: str) -> None:
    """`ConfigError` on ``where``.<name> for the first of ``names`` not in ``supported``."""
    supported = list(supported)
    for name in names:
        if name not in supported:
            raise ConfigError(f"{where}.{name}",
                              f"{runner} does not model this effect; it models: {', '.join(supported)}")


def _pair(field_name: str, value: Any, low: float, high: float, integer: bool) -> tuple:
    if not (isinstance(value, (list, tuple)) and len(value) == 2):
        raise ConfigError(field_name, f"expected [left, right], got {value!r}")
    out = []
    for side, v in zip(("left", "right"), value):
        number = check_number(f"{field_name}[{side}]", v, low, high)
        if integer and number != int(number):
            raise ConfigError(f"{field_name}[{side}]", f"expected a whole number of ticks, got {v!r}")
        out.append(int(number) if integer else number)
    return tuple(out)


def encoder_spec(table: Any, field_name: str) -> EncoderSpec:
    """An `EncoderSpec` from its table (missing keys take the defaults)."""
    if not isinstance(table, Mapping):
        raise ConfigError(field_name, f"expected a table, got {table!r}")
    check_keys(field_name, table, ("ticks_per_rev", "noise", "missing_rate", "missing_size"))
    defaults = EncoderSpec()
    ticks = check_number(f"{field_name}.ticks_per_rev",
                         table.get("ticks_per_rev", defaults.ticks_per_rev), 1, 1e7)
    noise = check_number(f"{field_name}.noise", table.get("noise", defaults.noise), 0, 1e4)
    for name, value in (("ticks_per_rev", ticks), ("noise", noise)):
        if value != int(value):
            raise ConfigError(f"{field_name}.{name}", f"expected a whole number, got {value:g}")
    return EncoderSpec(
        ticks_per_rev=int(ticks), noise=int(noise),
        missing_rate=_pair(f"{field_name}.missing_rate", table.get("missing_rate", defaults.missing_rate),
                           0.0, 1.0, False),
        missing_size=_pair(f"{field_name}.missing_size", table.get("missing_size", defaults.missing_size),
                           0, 1e4, True))


# --- the sensor effects -------------------------------------------------------------------
class SensorEffects:
    """``sensor_noise`` and ``sensor_dropout`` on readings, one row per robot.

    ``apply(readings)`` adds the noise (one Gaussian draw per element, only when the noise
    is on), then keeps the previous row of each robot whose reading dropped out (one uniform
    draw per robot, only when dropout is on; never on the first reading after `reset`)."""

    def __init__(self, noise: float, dropout: float, rng: np.random.Generator):
        self.noise, self.dropout, self.rng = float(noise), float(dropout), rng
        self.last: np.ndarray | None = None

    def reset(self) -> None:
        self.last = None

    def apply(self, readings: np.ndarray) -> np.ndarray:
        out = np.array(readings, dtype=float)
        if self.noise > 0:
            out = out + self.rng.normal(0.0, self.noise, size=out.shape)
        if self.dropout > 0:
            if self.last is not None:
                dropped = self.rng.random(len(out)) < self.dropout
                out[dropped] = self.last[dropped]
            self.last = out.copy()
        return out


# --- the command channel ------------------------------------------------------------------
class CommandChannel:
    """Robot commands through a channel with a delay of ``delay`` control steps and i.i.d.
    loss of each robot's packet with probability ``loss`` (a robot that loses its packet
    keeps executing the last command it received). Draws come from the generator passed in."""

    def __init__(self, n_robots: int, delay: int, loss: float, rng: np.random.Generator):
        self.delay, self.loss, self.rng = int(delay), float(loss), rng
        self.queue: deque[np.ndarray] = deque(np.zeros((n_robots, 2)) for _ in range(self.delay))
        self.held = np.zeros((n_robots, 2))

    def send(self, commands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Commands the robots execute now, and which robots lost this step's packet."""
        self.queue.append(np.array(commands, dtype=float))
        arriving = self.queue.popleft()
        lost = self.rng.random(len(arriving)) < self.loss if self.loss > 0 else np.zeros(len(arriving), bool)
        self.held = np.where(lost[:, None], self.held, arriving)
        return self.held.copy(), lost


class BatchedCommandChannel:
    """The `CommandChannel` of B copies at once: copy b behaves exactly as its own
    ``CommandChannel(n_robots, delay_b, loss_b, rng_b)`` (the same draws from its generator,
    in the same order). A copy with no delay and no loss passes its commands straight
    through without a Python call per copy (the nominal case; that channel draws nothing)."""

    def __init__(self, n_envs: int, n_robots: int):
        self.n_robots = n_robots
        self.channels: list[CommandChannel | None] = [None] * n_envs
        self.ideal = np.ones(n_envs, dtype=bool)

    def reset(self, env_id: int, delay: int, loss: float, rng: np.random.Generator) -> None:
        """Copy ``env_id`` starts an episode with a fresh channel (``delay`` steps, ``loss``)."""
        self.channels[env_id] = CommandChannel(self.n_robots, delay, loss, rng)
        self.ideal[env_id] = delay == 0 and loss == 0

    def send(self, commands: np.ndarray, active: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Commands [B, N, 2] the robots execute now, and which robots lost their packet [B, N].
        Copies not ``active`` (bool [B]) keep their queue as it is."""
        executed = np.array(commands, dtype=float)
        lost = np.zeros(executed.shape[:2], dtype=bool)
        for b in np.flatnonzero(~self.ideal):
            if active is None or active[b]:
                channel = self.channels[b]
                assert channel is not None  # every copy's is set by its reset
                executed[b], lost[b] = channel.send(commands[b])
        return executed, lost
