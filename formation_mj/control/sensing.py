"""What robots measure and tell each other: the real-robot effects of seed 001.

- `Odometry`: wheel encoders with a finite number of ticks, tick noise and missing ticks,
  integrated to a pose with seed 001 (2.1)-(2.2). Controllers then see the odometry pose
  instead of the truth.
- `MessageChannel`: every robot broadcasts its measured state (x, y, θ, v, ω) at each
  controller update; each message (sender → receiver) arrives after a delay unless it is
  lost (i.i.d., seed 001 sec. 4.2.2).
- `Perception`: what a controller gets under a run's `formation_mj.control.effects.Effects`
  (odometry or the truth, with the sensor effects; the messages; ranges; the camera).

All randomness comes from the generator passed in (the run's seed).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from formation_mj.control.effects import Effects, EncoderSpec, SensorEffects
from formation_mj.maths import TWO_PI, wrap_angle
from formation_mj.physics.robots import RobotSpec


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
    measured poses and velocities (odometry or truth, through ``sensor_noise`` and
    ``sensor_dropout``; the messages carry these readings), the messages exchanged now
    (``received``, ``fresh``) and, for controllers that need them, the range readings and
    the ``camera``'s sample (`formation_mj.control.camera.Camera`, its own generator).
    """

    def __init__(self, effects: Effects, sim, control_dt: float, rng: np.random.Generator,
                 needs_ranges: bool = False, camera=None):
        self.effects, self.sim, self.dt, self.needs_ranges = effects, sim, control_dt, needs_ranges
        self.camera = camera
        self.odometry = Odometry(effects.odometry, sim.robots, rng) if effects.odometry else None
        self.channel = None
        if effects.message_delay > 0 or effects.message_loss > 0:
            self.channel = MessageChannel(sim.n_robots, effects.delay_updates(control_dt),
                                          effects.message_loss, rng)
        self.sensors = None
        if effects.sensor_noise > 0 or effects.sensor_dropout > 0:
            self.sensors = SensorEffects(effects.sensor_noise, effects.sensor_dropout, rng)

    def reset(self) -> None:
        if self.camera is not None:
            self.camera.reset()
        if self.odometry is not None:
            self.odometry.reset(self.sim.robot_poses(), self.sim.wheel_angles())
        if self.sensors is not None:
            self.sensors.reset()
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
        if self.sensors is not None:  # what the controller reads: noisy, perhaps the last reading
            states = self.sensors.apply(np.concatenate([poses, velocities], axis=1))
            poses, velocities = states[:, :3], states[:, 3:]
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
