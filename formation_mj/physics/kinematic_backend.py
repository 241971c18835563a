"""The papers' ideal robot: the unicycle of seed 000 (1), integrated with RK4.

Seed 000 (1), per robot, with pose (x [m], y [m], θ [rad]) and body velocity
(v [m/s], ω [rad/s]):

    ẋ = v cos θ,   ẏ = v sin θ,   θ̇ = ω,
    v = R(ω_r + ω_l)/2,   ω = R(ω_r − ω_l)/L

(R wheel radius [m], L wheel separation [m], ω_l, ω_r wheel speeds [rad/s]).

`KinematicSimulator` holds each command constant over the control step τ (zero-order hold)
and integrates (1) over it with one step of the classic fourth-order Runge-Kutta method.
Because θ̇ = ω is constant over the step, the RK4 stages are θ, θ + τω/2 (twice) and
θ + τω, and the RK4 update reduces exactly to

    x⁺ = x + τ v (cos θ + 4 cos(θ + τω/2) + cos(θ + τω)) / 6,   (same with sin for y)
    θ⁺ = θ + τ ω,

which is what `formation_mj.maths.rk4_unicycle` evaluates, vectorised over robots (local error O(τ⁵) in x, y;
θ exact).

Command modes (see `formation_mj.physics.simulator.Simulator.step`):

- ``unicycle``: (v, ω) applied as given.
- ``wheels``: (ω_l, ω_r) [rad/s], converted with `RobotSpec.body_velocity`.
- ``voltage``: (u_l, u_r) [V]. The ideal model has no motor dynamics; it uses the
  steady-state no-load map of the DC motor, ω_wheel = u / K with K = V_nom/ω_0 [V·s/rad]
  (`MotorSpec.motor_constant`), i.e. the speed the wheel settles at with no load torque.

Like the papers' model it does NOT saturate by default: the applied command is exactly the
one given. ``saturate=True`` clips each wheel speed to ``spec.wheel_speed_limit`` (then
the body velocity is recomputed from the clipped wheel speeds). `Conditions` and payload
are accepted for interface compatibility and ignored (no contact, no slip, no payload: the
payload readers return None); obstacles do not stop the robots but are seen by the range
sensors and the camera queries (`formation_mj.physics.raycast`) and overlaps with them are
reported by `collisions` (`formation_mj.physics.footprints`). ``seed`` is unused; the model is deterministic.

The ideal model has no physics to go implausible and needs no floor (the papers simulate
it in the open plane), but a controller gone wrong or an unbounded command can still send
its robots off towards overflow: a step that takes a robot past the world's edge
(`formation_mj.physics.world.WORLD_HALF_SIZE`, 10 km, the bound on scenario poses) raises
`SimulationDiverged`, as a non-finite state does.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from formation_mj.errors import SimulationDiverged
from formation_mj.maths import wrap_angle
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.monitor import arena_violation, check_in_arena
from formation_mj.physics.simulator import COMMAND_MODES, Simulator
from formation_mj.physics.world import WORLD_HALF_SIZE, Obstacle, PayloadSpec, RobotPlacement, check_obstacles
from formation_mj.validation import check_choice, check_number

_STAGES = np.array([[0.0], [0.5], [1.0]])  # RK4 stage times / h for θ
_WEIGHTS = np.array([1.0, 4.0, 1.0])  # k1 + 2 k2 + 2 k3 + k4 with k2 = k3


def _rk4_unicycle_fast(x, y, theta, v, omega, h):
    """`formation_mj.maths.rk4_unicycle` for 1-D arrays with fewer numpy calls (the simulator's hot path)."""
    angles = theta + (h * _STAGES) * omega  # [3, N]: θ, θ + hω/2, θ + hω
    weight = (h / 6.0) * v
    x_new = x + weight * np.dot(_WEIGHTS, np.cos(angles))
    y_new = y + weight * np.dot(_WEIGHTS, np.sin(angles))
    return x_new, y_new, angles[2]


def body_command(cmd: np.ndarray, mode: str, motor_k: np.ndarray, limit: np.ndarray, saturate: bool,
                 to_wheels, to_body):
    """The (v [m/s], ω [rad/s]) a command applies, for robots ``[..., N]`` (one world or a
    batch): ``unicycle`` as given, ``wheels`` through seed 000 (1), ``voltage`` through the
    no-load map ω_wheel = u / K (``motor_k`` K [V·s/rad], per robot). With ``saturate``
    each wheel speed is clipped at ``limit`` [rad/s] first. Also returns the wheel speeds
    requested before any clipping (None for an unclipped unicycle command: computed
    lazily). ``to_wheels``/``to_body`` convert between (v, ω) and wheel speeds."""
    wheels = None
    if mode == "unicycle":
        v, omega = cmd[..., 0].copy(), cmd[..., 1].copy()  # copies: no aliasing of the caller's array
    elif mode == "wheels":
        wheels = cmd.copy()
    else:
        wheels = cmd / motor_k[:, None]  # steady-state no-load: ω_wheel = u / K
    if saturate:
        if wheels is None:
            wheels = to_wheels(v, omega)
        requested = wheels
        v, omega = to_body(np.clip(wheels, -limit[:, None], limit[:, None]))
    else:
        if wheels is not None:
            v, omega = to_body(wheels)
        requested = wheels
    return v, omega, requested


class KinematicSimulator(Simulator):
    """Ideal unicycle backend (seed 000 (1), RK4 with the command held over each step).

    Args:
        placements: robots and their initial poses.
        control_dt: τ [s], the length of one ``step``.
        conditions: accepted for interface compatibility; ignored by the ideal model.
        payload: accepted and ignored (no contact model).
        obstacles: static obstacles (validated): no contact model, but range readings, line
            of sight, nearest obstacle and the collision report see them.
        seed: unused (deterministic model).
        saturate: clip each wheel speed to its ``spec.wheel_speed_limit`` [rad/s]
            (default False: the papers' unsaturated model).
    """

    def __init__(self, placements: Sequence[RobotPlacement], control_dt: float,
                 conditions: Conditions | None = None, payload: PayloadSpec | None = None,
                 obstacles: Sequence[Obstacle] = (), seed: int = 0, saturate: bool = False):
        placements = list(placements)
        if not placements:
            raise ValueError("KinematicSimulator needs at least one robot")
        self.control_dt = check_number("control_dt", control_dt, 0.0, math.inf, low_inclusive=False)
        self.conditions = conditions or Conditions()
        self.placements = tuple(placements)
        self.robots = [p.spec for p in self.placements]
        self.payload = payload
        self.obstacles = tuple(obstacles)
        check_obstacles(self.obstacles)
        self.seed = seed
        self.saturate = bool(saturate)
        self._initial = np.array([[p.x, p.y, p.theta] for p in placements], dtype=float)
        if not np.all(np.isfinite(self._initial)):
            raise ValueError("initial poses must be finite")
        check_in_arena(self.placements, WORLD_HALF_SIZE)
        n = len(placements)
        self._r = np.array([s.wheel_radius for s in self.robots])
        self._half_track = np.array([s.wheel_separation / 2.0 for s in self.robots])
        self._k = np.array([s.motor.motor_constant for s in self.robots])
        self._limit = np.array([s.wheel_speed_limit for s in self.robots])
        self._shape = (n, 2)
        self._arena_squared = WORLD_HALF_SIZE ** 2
        self.reset()

    # --- Simulator interface ----------------------------------------------------------
    @property
    def time(self) -> float:
        return self._steps * self.control_dt

    @property
    def steps(self) -> int:
        """Control steps taken since the last reset."""
        return self._steps

    def reset(self, poses: np.ndarray | None = None) -> None:
        start = self._initial if poses is None else np.asarray(poses, dtype=float)
        if start.shape != self._initial.shape or not np.all(np.isfinite(start)):
            raise ValueError(f"poses must be finite with shape {self._initial.shape}, got {start.shape}")
        self._x = start[:, 0].copy()
        self._y = start[:, 1].copy()
        self._theta = start[:, 2].copy()
        n = len(self.robots)
        self._v = np.zeros(n)
        self._omega = np.zeros(n)
        self._requested_wheels = np.zeros((n, 2))
        self._distance = np.zeros(n)
        self._turned = np.zeros(n)
        self._steps = 0

    @property
    def _stiction_speed(self) -> np.ndarray | None:
        """Dead band [rad/s] of the wheel speed from ``Conditions.wheel_stiction`` τ_s: the
        no-load speed of the voltage u = τ_s R/K that just overcomes it, ω_s = τ_s R/K²."""
        tau = self.conditions.wheel_stiction
        if tau == 0.0:
            return None
        return np.array([tau * r.motor.resistance / r.motor.motor_constant ** 2 for r in self.robots])

    def _stick(self, v, omega, dead_band):
        """Wheels slower than the dead band [rad/s] do not turn (static friction)."""
        wheels = self._wheels_from_body(v, omega)
        wheels[np.abs(wheels) < dead_band[:, None]] = 0.0
        return self._body_from_wheels(wheels)

    def wheel_angles(self) -> np.ndarray:
        """(left, right) [rad] turned since the reset, from the applied (v, ω)."""
        return self._wheels_from_body(self._distance, self._turned)

    def _wheels_from_body(self, v, omega):
        return np.stack([(v - omega * self._half_track) / self._r,
                         (v + omega * self._half_track) / self._r], axis=1)

    def _body_from_wheels(self, wheels):
        wl, wr = wheels[:, 0], wheels[:, 1]
        return self._r * (wr + wl) / 2.0, self._r * (wr - wl) / (2.0 * self._half_track)

    def step(self, command: np.ndarray, mode: str = "unicycle") -> None:
        """Hold ``command`` [N, 2] for ``control_dt`` and integrate seed 000 (1) with RK4.

        Raises `SimulationDiverged` (state left unchanged) if the new state is not finite or
        a robot left the arena.
        """
        cmd = np.array(command, dtype=float)  # a copy: the state must not alias the caller
        if cmd.shape != self._shape:
            raise ValueError(f"command must have shape {self._shape}, got {cmd.shape}")
        if mode not in COMMAND_MODES:
            check_choice("mode", mode, COMMAND_MODES)
        v, omega, requested = body_command(cmd, mode, self._k, self._limit, self.saturate,
                                           self._wheels_from_body, self._body_from_wheels)
        flat = cmd.ravel()
        if not math.isfinite(np.dot(flat, flat)):  # NaN/inf anywhere makes the sum non-finite
            self._diverged(~np.isfinite(cmd).all(axis=1), "non-finite command", cmd, mode)
        dead_band = self._stiction_speed
        if dead_band is not None:
            v, omega = self._stick(v, omega, dead_band)
        x, y, theta = _rk4_unicycle_fast(self._x, self._y, self._theta, v, omega, self.control_dt)
        # Σ (x_i² + y_i²) is NaN or inf if any x_i or y_i is, and it is below the arena's
        # A² if every robot is inside the inscribed circle; only otherwise are the robots
        # looked at one by one. θ⁺ = θ + τω is finite since the command is. Two reductions
        # instead of isfinite and bound checks per robot (hot path).
        spread = x.dot(x) + y.dot(y)
        if not spread <= self._arena_squared:  # also True for NaN
            if not math.isfinite(spread):
                self._diverged(~(np.isfinite(x) & np.isfinite(y) & np.isfinite(theta)),
                               "non-finite robot state", cmd, mode)
            outside = arena_violation(x, y, half_size=WORLD_HALF_SIZE)
            if outside is not None:
                raise SimulationDiverged(self._steps + 1, (self._steps + 1) * self.control_dt,
                                         f"{outside}; command was {cmd.tolist()} in mode {mode!r}")
        # θ is kept unwrapped inside (readers wrap it); 1e5 rad still has 1e-11 rad resolution.
        self._x, self._y, self._theta = x, y, theta
        self._v, self._omega = v, omega
        self._distance += v * self.control_dt  # for the wheel angles (encoders)
        self._turned += omega * self.control_dt
        self._requested_wheels = requested  # None: computed lazily from (v, ω)
        self._steps += 1

    def _diverged(self, bad_mask, what, cmd, mode) -> None:
        bad = np.flatnonzero(bad_mask)
        if bad.size:  # (otherwise only a sum of squares overflowed: the values are finite)
            raise SimulationDiverged(
                self._steps + 1, (self._steps + 1) * self.control_dt,
                f"{what} (robots {bad.tolist()}); command was {cmd[bad].tolist()} in mode {mode!r}")

    # --- readers --------------------------------------------------------------------
    def robot_poses(self) -> np.ndarray:
        out = np.empty((len(self._x), 3))
        out[:, 0] = self._x
        out[:, 1] = self._y
        out[:, 2] = wrap_angle(self._theta)
        return out

    def body_velocities(self) -> np.ndarray:
        """The (v, ω) applied during the last step (zeros after reset)."""
        out = np.empty((len(self._v), 2))
        out[:, 0] = self._v
        out[:, 1] = self._omega
        return out

    def wheel_speeds(self) -> np.ndarray:
        """(ω_l, ω_r) [rad/s] of the applied (v, ω), seed 000 (1) inverted."""
        return self._wheels_from_body(self._v, self._omega)

    def motor_voltages(self) -> np.ndarray:
        """K·ω_wheel [V]: the steady-state no-load voltage of the applied wheel speeds."""
        return self.wheel_speeds() * self._k[:, None]

    def motor_torques(self) -> np.ndarray:
        """Zeros: the ideal model has no load."""
        return np.zeros((len(self.robots), 2))

    def motor_saturated(self) -> np.ndarray:
        """|requested wheel speed| > ``wheel_speed_limit`` during the last step (the request
        before any clipping, so ``saturate=True`` still reports where it clipped)."""
        requested = self._requested_wheels
        if requested is None:
            requested = self.wheel_speeds()
        return np.abs(requested) > self._limit[:, None]

    def slip_ratios(self) -> np.ndarray:
        """Zeros: no slip in the ideal model."""
        return np.zeros((len(self.robots), 2))

    def range_readings(self) -> np.ndarray:
        """Analytic ray casting against the obstacles and the other robots' body circles."""
        from formation_mj.physics.raycast import range_readings

        return range_readings(self.robot_poses(), self.robots, self.obstacles)

    def _obstacle_shapes(self):
        """The obstacles' outlines and circles (`raycast.obstacle_shapes`, built once per world)."""
        from formation_mj.physics.raycast import obstacle_shapes

        return obstacle_shapes(self.obstacles)

    def line_of_sight(self, i: int, j: int) -> bool:
        """Exact: the segment between the two centres against every obstacle's footprint
        (`formation_mj.physics.raycast.ObstacleShapes.line_of_sight`)."""
        i, j = int(i), int(j)
        return self._obstacle_shapes().line_of_sight((self._x[i], self._y[i]), (self._x[j], self._y[j]))

    def nearest_obstacle(self, i: int, bearing_min: float, bearing_max: float,
                         max_range: float) -> tuple[float, float]:
        """Exact (`formation_mj.physics.raycast.ObstacleShapes.nearest`)."""
        i = int(i)
        return self._obstacle_shapes().nearest((self._x[i], self._y[i]), float(self._theta[i]),
                                               float(bearing_min), float(bearing_max), float(max_range))
