"""What robots measure and tell each other: the real-robot effects of seed 001.

- `Odometry`: wheel encoders with a finite number of ticks, tick noise and missing ticks,
  integrated to a pose with seed 001 (2.1)-(2.2). Controllers then see the odometry pose
  instead of the truth.
- `MessageChannel`: every robot broadcasts its measured state (x, y, θ, v, ω) at each
  controller update; each message (sender → receiver) arrives after a delay unless it is
  lost (i.i.d., seed 001 sec. 4.2.2).
- `Effects`: the scenario's ``[effects]`` table, validated (``controller_rate``,
  ``[effects.channel]``, ``[effects.encoders]``).

All randomness comes from the generator passed in (the run's seed).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from formation_mj.errors import ConfigError
from formation_mj.maths import TWO_PI, whole_multiple, wrap_angle
from formation_mj.physics.robots import RobotSpec
from formation_mj.validation import check_keys, check_number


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
    """Real-robot effects of a run (the scenario's ``[effects]``); the defaults are ideal.

    Attributes:
        controller_rate: Hz at which the controller samples, its output held between
            samples (zero-order hold); None: every control step.
        channel_delay: s from a message's sending to its arrival.
        channel_loss: probability that one message (sender → receiver) is lost.
        encoders: controllers see odometry from these encoders; None: the truth.
    """

    controller_rate: float | None = None
    channel_delay: float = 0.0
    channel_loss: float = 0.0
    encoders: EncoderSpec | None = None

    @property
    def ideal(self) -> bool:
        return (self.controller_rate is None and self.channel_delay == 0.0
                and self.channel_loss == 0.0 and self.encoders is None)

    def controller_period_steps(self, control_dt: float, field_name: str = "effects.controller_rate") -> int:
        """Control steps per controller sample (1 without a controller_rate)."""
        if self.controller_rate is None:
            return 1
        return whole_multiple(field_name, 1.0 / self.controller_rate, control_dt, "control_dt =",
                              label=f"the controller period 1/{self.controller_rate:g} s")

    def delay_updates(self, control_dt: float) -> int:
        """Controller updates a message takes to arrive."""
        period = self.controller_period_steps(control_dt) * control_dt
        return whole_multiple("effects.channel.delay", self.channel_delay, period,
                              "the controller period", minimum=0)

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], field_name: str = "effects") -> Effects:
        check_keys(field_name, table, ("controller_rate", "channel", "encoders"))
        rate = table.get("controller_rate")
        if rate is not None:
            rate = check_number(f"{field_name}.controller_rate", rate, 0.0, 1e4, low_inclusive=False)
        channel = table.get("channel", {})
        if not isinstance(channel, Mapping):
            raise ConfigError(f"{field_name}.channel", f"expected a table, got {channel!r}")
        check_keys(f"{field_name}.channel", channel, ("delay", "loss"))
        delay = check_number(f"{field_name}.channel.delay", channel.get("delay", 0.0), 0.0, 60.0)
        loss = check_number(f"{field_name}.channel.loss", channel.get("loss", 0.0), 0.0, 1.0)
        encoders = None
        if "encoders" in table:
            encoders = _encoders(table["encoders"], f"{field_name}.encoders")
        return cls(controller_rate=rate, channel_delay=delay, channel_loss=loss, encoders=encoders)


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


def _encoders(table: Any, field_name: str) -> EncoderSpec:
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


class Odometry:
    """Dead reckoning from wheel encoders, seed 001 (2.1)-(2.2), for all robots at once.

    Per low-level sample k and side s: the encoder counter advances by the ticks the wheel
    turned, Δe_s = ⌊φ_s(k)·T/2π⌋ − ⌊φ_s(k−1)·T/2π⌋ (T ticks per revolution, φ_s the wheel
    angle [rad]), plus noise, minus missing ticks. With TPM = T/(2π r) ticks per metre and d
    the wheel separation [m]:

        Δpos_s = Δe_s / TPM,  Δpos = (Δpos_R + Δpos_L)/2,  Δangle = (Δpos_R − Δpos_L)/d   (2.1)
        x(k+1) = x(k) + Δpos cos φ(k),  y(k+1) = y(k) + Δpos sin φ(k),
        φ(k+1) = φ(k) + Δangle                                                         (2.2)

    Velocities are Δpos/Δt and Δangle/Δt of the last sample.
    """

    def __init__(self, spec: EncoderSpec, robots: Sequence[RobotSpec], rng: np.random.Generator):
        self.spec, self.rng = spec, rng
        self.radius = np.array([r.wheel_radius for r in robots])
        self.separation = np.array([r.wheel_separation for r in robots])
        self.ticks_per_metre = spec.ticks_per_rev / (TWO_PI * self.radius)
        self._rate = np.array(spec.missing_rate)
        self._size = np.array(spec.missing_size)

    def reset(self, poses: np.ndarray, wheel_angles: np.ndarray) -> None:
        self.pose = np.array(poses, dtype=float)
        self.velocity = np.zeros((len(self.pose), 2))
        self._true_count = self._counts(wheel_angles)

    def _counts(self, wheel_angles: np.ndarray) -> np.ndarray:
        return np.floor(np.asarray(wheel_angles) * (self.spec.ticks_per_rev / TWO_PI))

    def update(self, wheel_angles: np.ndarray, dt: float) -> None:
        """One low-level sample with the wheels at ``wheel_angles`` [N, 2] (left, right)."""
        counts = self._counts(wheel_angles)
        ticks = counts - self._true_count
        self._true_count = counts
        n = ticks.shape
        if self.spec.noise:
            ticks = ticks + self.rng.integers(-self.spec.noise, self.spec.noise + 1, size=n)
        if self._rate.any():
            missing = self.rng.random(n) < self._rate
            lost = np.minimum(np.abs(ticks), self._size) * missing
            ticks = ticks - np.sign(ticks) * lost
        metres = ticks / self.ticks_per_metre[:, None]
        dpos = (metres[:, 1] + metres[:, 0]) / 2.0
        dangle = (metres[:, 1] - metres[:, 0]) / self.separation
        phi = self.pose[:, 2]
        self.pose[:, 0] += dpos * np.cos(phi)
        self.pose[:, 1] += dpos * np.sin(phi)
        self.pose[:, 2] = wrap_angle(phi + dangle)
        self.velocity[:, 0] = dpos / dt
        self.velocity[:, 1] = dangle / dt


class MessageChannel:
    """Broadcast of every robot's state to every other, with a delay of ``delay`` controller
    updates and i.i.d. loss of each (sender, receiver) message with probability ``loss``.

    ``received[i, j]`` is the last state of robot j that reached robot i (its own row is its
    own measurement, never delayed or lost); before a first message arrives, robots know each
    other's initial states (the formation's set-up)."""

    def __init__(self, n: int, delay: int, loss: float, rng: np.random.Generator):
        self.n, self.delay, self.loss, self.rng = n, int(delay), float(loss), rng
        self._own = np.eye(n, dtype=bool)

    def reset(self, states: np.ndarray) -> None:
        self.received = np.broadcast_to(states, (self.n, *states.shape)).copy()
        self.fresh = self._own.copy()
        self._queue: deque[np.ndarray] = deque()

    def exchange(self, states: np.ndarray) -> None:
        """Robots send ``states`` [N, 5] now; what arrives now updates ``received``/``fresh``."""
        self._queue.append(np.array(states, dtype=float))
        arriving = self._queue.popleft() if len(self._queue) > self.delay else None
        if arriving is None:
            arrived = np.zeros((self.n, self.n), dtype=bool)
        else:
            arrived = (~(self.rng.random((self.n, self.n)) < self.loss) if self.loss > 0
                       else np.ones((self.n, self.n), bool))
            self.received[arrived] = np.broadcast_to(arriving, (self.n, self.n, 5))[arrived]
        self.received[self._own] = states
        self.fresh = arrived | self._own


class Perception:
    """What a controller gets under the run's `Effects`, step by step.

    ``sense()`` runs the low level once per control step (encoders → odometry);
    ``observation(t)`` builds the controller's `Observation` at a controller update: own
    measured poses and velocities (odometry or truth), the messages exchanged now
    (``received``, ``fresh``) and, for controllers that need them, the range readings and
    the ``camera``'s sample (`formation_mj.control.camera.Camera`, its own generator).
    """

    def __init__(self, effects: Effects, sim, control_dt: float, rng: np.random.Generator,
                 needs_ranges: bool = False, camera=None):
        self.effects, self.sim, self.dt, self.needs_ranges = effects, sim, control_dt, needs_ranges
        self.camera = camera
        self.odometry = Odometry(effects.encoders, sim.robots, rng) if effects.encoders else None
        self.channel = None
        if effects.channel_delay > 0 or effects.channel_loss > 0:
            self.channel = MessageChannel(sim.n_robots, effects.delay_updates(control_dt),
                                          effects.channel_loss, rng)

    def reset(self) -> None:
        if self.camera is not None:
            self.camera.reset()
        if self.odometry is not None:
            self.odometry.reset(self.sim.robot_poses(), self.sim.wheel_angles())
        if self.channel is not None:
            self.channel.reset(self._states())

    def sense(self) -> None:
        """The low level's sample after a control step: encoders and odometry."""
        if self.odometry is not None:
            self.odometry.update(self.sim.wheel_angles(), self.dt)

    def measured(self) -> tuple[np.ndarray, np.ndarray]:
        """(poses [N, 3], velocities [N, 2]) the robots measure of themselves."""
        if self.odometry is not None:
            return self.odometry.pose.copy(), self.odometry.velocity.copy()
        return (np.array(self.sim.robot_poses(), dtype=float),
                np.array(self.sim.body_velocities(), dtype=float))

    def _states(self) -> np.ndarray:
        poses, velocities = self.measured()
        return np.concatenate([poses, velocities], axis=1)

    def observation(self, t: float, truth: tuple[np.ndarray, np.ndarray] | None = None):
        """The controller's `Observation` at ``t``; ``truth`` (poses, velocities) already read
        by the caller is used as the measurement when no encoders are modelled."""
        from formation_mj.control.controllers.base import Observation

        if truth is not None and self.odometry is None:
            poses, velocities = truth[0].copy(), truth[1].copy()
        else:
            poses, velocities = self.measured()
        extras: dict[str, Any] = {}
        if self.channel is not None:
            self.channel.exchange(np.concatenate([poses, velocities], axis=1))
            extras["received"] = self.channel.received.copy()
            extras["fresh"] = self.channel.fresh.copy()
        if self.needs_ranges:
            extras["ranges"] = self.sim.range_readings()
        if self.camera is not None:
            extras["camera"] = self.camera.sample(t)
        return Observation(t, poses, velocities, extras)

    def lost(self, controller) -> np.ndarray:
        """[N] bool: robot i missed a message from one of its leaders at this update."""
        n = self.sim.n_robots
        if self.channel is None:
            return np.zeros(n, dtype=bool)
        fresh = self.channel.fresh
        return np.array([not all(fresh[i, j] for j in controller.leaders_of(i)) for i in range(n)])
