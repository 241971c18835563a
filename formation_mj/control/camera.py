"""A follower's camera: range and bearing of the robot it follows, and the nearest obstacle.

Seed 004 §2-3: follower F sees its leader L only through an on-board camera, as range ρ [m]
and bearing α [rad] of L's centre in F's frame {F} (x forward, y left), and only while
ρ_min ≤ ρ ≤ ρ_max, α_min ≤ α ≤ α_max and no obstacle blocks the line of sight. Within the
same field of view, out to ρ_o,sen, it measures the nearest obstacle point (distance ρ_o
from F's centre and bearing α_o in {F}).

`CameraSpec` is the sensor's description (a scenario's ``[sensors.camera]`` table, or the
defaults a controller declares); the detection itself, on both backends, is `Camera`.

A detection at a sample: robot i watching robot j = ``targets[i]`` sees it when its true
range ρ and bearing α (from the simulator's true poses) satisfy ρ_min ≤ ρ ≤ ρ_max and
α_min ≤ α ≤ α_max, ``sim.line_of_sight(i, j)`` holds, and a uniform draw is not below
``dropout``; the reported ρ, α then carry Gaussian noise (α wrapped to (-π, π]). The nearest
obstacle point is ``sim.nearest_obstacle(i, alpha_min, alpha_max, obstacle_range)``, for
every robot (also one that watches nobody), without noise. Samples are taken every
``1/rate`` s (every control step without a rate) and the last one is held in between. All
randomness comes from the generator given to `Camera`, drawn in a fixed order at each
sample (dropout draws [N], then ρ noise [N], then α noise [N], each only when its parameter
is non-zero), so the same seed gives bit-identical samples.

In a scenario file::

    [sensors.camera]              # optional; for controllers with needs_camera
    rho_min = 0.3                 # m, [0, 100)
    rho_max = 3.0                 # m, (rho_min, 100]
    alpha_min = -0.7854           # rad, [-π, 0)
    alpha_max = 0.7854            # rad, (0, π]
    obstacle_range = 1.0          # m, (0, 100]: ρ_o,sen
    rate = 10.0                   # Hz, (0, 1e4]; 1/rate a whole multiple of control_dt
    noise_rho = 0.01              # m, [0, 10]
    noise_alpha = 0.005           # rad, [0, π]
    dropout = 0.05                # [0, 1]

What a controller with ``needs_camera`` receives, ``observation.extras["camera"]``, a dict of
arrays of length N (one row per robot; a robot that watches nobody has ``target`` −1 and
``visible`` False):

    target              int    the robot it watches (its ``leaders_of(i)[0]``), −1 for none
    visible             bool   that robot detected at this sample
    rho, alpha          float  [m], [rad] of the detection (NaN when not visible)
    obstacle_seen       bool   an obstacle point within the field of view and obstacle_range
    obstacle_distance   float  [m] from the robot's centre to that point (inf when none)
    obstacle_bearing    float  [rad] of that point in the robot's frame (NaN when none)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from formation_mj.errors import ConfigError
from formation_mj.maths import whole_multiple, wrap_angle
from formation_mj.validation import check_keys, check_number

__all__ = ["CAMERA_KEYS", "Camera", "CameraSpec"]

# The keys of [sensors.camera]: CameraSpec's fields.
CAMERA_KEYS = ("rho_min", "rho_max", "alpha_min", "alpha_max", "obstacle_range", "rate",
               "noise_rho", "noise_alpha", "dropout")
MAX_CAMERA_RANGE = 100.0  # [m]: far beyond any camera; bounds rho_max and obstacle_range
MAX_CAMERA_RATE = 1e4  # [Hz], as effects.controller_rate


@dataclass(frozen=True)
class CameraSpec:
    """The camera of every follower (all robots alike).

    Attributes:
        rho_min, rho_max: detection range limits [m] (seed 004 Table 3: ρ_min, ρ_max).
        alpha_min, alpha_max: bearing limits [rad] of the field of view, α_min < 0 < α_max.
        obstacle_range: ρ_o,sen [m], how far obstacle points are measured within the field
            of view.
        rate: samples per second [Hz]; None: one sample every control step. Between samples
            the last detection is held.
        noise_rho, noise_alpha: standard deviations [m], [rad] of Gaussian noise on ρ, α.
        dropout: probability that a detection that would succeed is missed at a sample.
    """

    rho_min: float = 0.0
    rho_max: float = 5.0
    alpha_min: float = -math.pi / 4
    alpha_max: float = math.pi / 4
    obstacle_range: float = 1.0
    rate: float | None = None
    noise_rho: float = 0.0
    noise_alpha: float = 0.0
    dropout: float = 0.0

    def validate(self, field: str = "camera") -> CameraSpec:
        """This spec if every value is in range, else `ConfigError` naming
        ``<field>.<name>``: 0 <= rho_min < rho_max <= 100 m, -π <= alpha_min < 0 < alpha_max
        <= π rad, obstacle_range in (0, 100] m, rate in (0, 1e4] Hz or None, noise_rho in
        [0, 10] m, noise_alpha in [0, π] rad, dropout in [0, 1]."""
        check_number(f"{field}.rho_min", self.rho_min, 0.0, MAX_CAMERA_RANGE, high_inclusive=False)
        check_number(f"{field}.rho_max", self.rho_max, 0.0, MAX_CAMERA_RANGE, low_inclusive=False)
        if not self.rho_min < self.rho_max:
            raise ConfigError(f"{field}.rho_max", f"{self.rho_max:g} m must be above rho_min = "
                                                  f"{self.rho_min:g} m")
        check_number(f"{field}.alpha_min", self.alpha_min, -math.pi, 0.0, high_inclusive=False)
        check_number(f"{field}.alpha_max", self.alpha_max, 0.0, math.pi, low_inclusive=False)
        check_number(f"{field}.obstacle_range", self.obstacle_range, 0.0, MAX_CAMERA_RANGE,
                     low_inclusive=False)
        if self.rate is not None:
            check_number(f"{field}.rate", self.rate, 0.0, MAX_CAMERA_RATE, low_inclusive=False)
        check_number(f"{field}.noise_rho", self.noise_rho, 0.0, 10.0)
        check_number(f"{field}.noise_alpha", self.noise_alpha, 0.0, math.pi)
        check_number(f"{field}.dropout", self.dropout, 0.0, 1.0)
        return self

    def period_steps(self, control_dt: float, field: str = "camera") -> int:
        """Control steps per sample: 1 without a rate, else (1/rate)/control_dt, which must
        be a whole number (`ConfigError` on ``<field>.rate`` otherwise)."""
        if self.rate is None:
            return 1
        return whole_multiple(f"{field}.rate", 1.0 / self.rate, control_dt, "control_dt =",
                              label=f"the camera period 1/{self.rate:g} s")

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], field: str = "sensors.camera") -> CameraSpec:
        """A validated spec from a scenario's ``[sensors.camera]`` table (strict keys
        `CAMERA_KEYS`, defaults for those left out); `ConfigError` naming
        ``<field>.<key>``."""
        if not isinstance(table, Mapping):
            raise ConfigError(field, f"expected a table, got {table!r}")
        check_keys(field, table, CAMERA_KEYS)
        values = {}
        for f in fields(cls):
            if f.name in table:
                values[f.name] = check_number(f"{field}.{f.name}", table[f.name])
        return cls(**values).validate(field)


class Camera:
    """Every robot's camera (module docstring): what ``observation.extras["camera"]`` holds.

    Args:
        spec: the camera (`CameraSpec`, validated here).
        sim: the simulator (`formation_mj.physics.simulator.Simulator`): true poses,
            ``line_of_sight`` and ``nearest_obstacle``.
        control_dt: the control step [s]; ``1/spec.rate`` must be a whole multiple of it.
        rng: the generator every random draw comes from (dropout, noise).
        targets: [N] the robot each robot watches, −1 for none (not itself).
    """

    def __init__(self, spec: CameraSpec, sim, control_dt: float, rng: np.random.Generator,
                 targets: Sequence[int], field: str = "camera"):
        self.spec = spec.validate(field)
        self.sim, self.rng = sim, rng
        self.control_dt = float(control_dt)
        self.every = spec.period_steps(self.control_dt, field)
        self.period = self.every * self.control_dt  # [s] between samples
        n = sim.n_robots
        targets = [int(t) for t in targets]
        if len(targets) != n:
            raise ConfigError(f"{field}.targets", f"expected one target per robot ({n}), got {len(targets)}")
        for i, t in enumerate(targets):
            if not (t == -1 or (0 <= t < n and t != i)):
                raise ConfigError(f"{field}.targets", f"robot {i} watches {t}; allowed: another "
                                                      f"robot 0..{n - 1} or -1 for none")
        self.targets = np.array(targets, dtype=int)
        self.reset()

    def reset(self) -> None:
        """Forget the held sample: the next `sample` takes a new one."""
        self._held: dict[str, np.ndarray] | None = None
        self._next_due = -math.inf

    def sample(self, t: float) -> dict[str, np.ndarray]:
        """The camera's readings at time ``t`` [s] (a copy; keys and units in the module
        docstring): a new sample when ``t`` has reached the next sample time (multiples of
        the period), else the one held."""
        if self._held is None or t >= self._next_due - 1e-9 * self.period:
            self._held = self._measure()
            self._next_due = (math.floor(t / self.period + 1e-9) + 1) * self.period
        return {key: value.copy() for key, value in self._held.items()}

    def _measure(self) -> dict[str, np.ndarray]:
        spec, sim, n = self.spec, self.sim, len(self.targets)
        poses = np.asarray(sim.robot_poses(), dtype=float)
        watching = self.targets >= 0
        j = np.where(watching, self.targets, np.arange(n))
        offset = poses[j, :2] - poses[:, :2]
        rho = np.hypot(offset[:, 0], offset[:, 1])
        alpha = wrap_angle(np.arctan2(offset[:, 1], offset[:, 0]) - poses[:, 2])
        visible = (watching & (rho >= spec.rho_min) & (rho <= spec.rho_max)
                   & (alpha >= spec.alpha_min) & (alpha <= spec.alpha_max))
        # fixed draw order and sizes, whatever is visible: the stream does not depend on the state
        if spec.dropout > 0.0:
            visible &= ~(self.rng.random(n) < spec.dropout)
        noise_rho = self.rng.normal(0.0, spec.noise_rho, n) if spec.noise_rho > 0.0 else 0.0
        noise_alpha = self.rng.normal(0.0, spec.noise_alpha, n) if spec.noise_alpha > 0.0 else 0.0
        for i in np.flatnonzero(visible):  # the ray cast last: the dearest test
            visible[i] = sim.line_of_sight(int(i), int(j[i]))
        rho = np.where(visible, np.maximum(rho + noise_rho, 0.0), math.nan)  # a range is >= 0
        alpha = np.where(visible, wrap_angle(alpha + noise_alpha), math.nan)
        distance, bearing = np.full(n, math.inf), np.full(n, math.nan)
        for k in range(n):
            distance[k], bearing[k] = sim.nearest_obstacle(k, spec.alpha_min, spec.alpha_max,
                                                           spec.obstacle_range)
        return {"target": self.targets.copy(), "visible": visible, "rho": rho, "alpha": alpha,
                "obstacle_seen": np.isfinite(distance), "obstacle_distance": distance,
                "obstacle_bearing": bearing}
