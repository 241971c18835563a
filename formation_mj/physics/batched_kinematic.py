"""The papers' ideal unicycle for B copies of one world at once: `KinematicSimulator` in [B, N] arrays.

Seed 000 (1), per robot, with pose (x [m], y [m], θ [rad]) and body velocity (v [m/s], ω [rad/s]):

    ẋ = v cos θ,   ẏ = v sin θ,   θ̇ = ω,
    v = R(ω_r + ω_l)/2,   ω = R(ω_r − ω_l)/L

(R wheel radius [m], L wheel separation [m], ω_l, ω_r wheel speeds [rad/s]). Every command is
held over the control step τ [s] (zero-order hold) and (1) is integrated with one classic RK4
step; since θ̇ = ω is constant over the step, the stages sit at θ, θ + τω/2 (twice), θ + τω and
the RK4 update is exactly

    x⁺ = x + (τ/6) v (cos θ + 4 cos(θ + τω/2) + cos(θ + τω)),
    y⁺ = y + (τ/6) v (sin θ + 4 sin(θ + τω/2) + sin(θ + τω)),
    θ⁺ = θ + τ ω                                   [m, m, rad]

(`formation_mj.physics.kinematic_backend._rk4_unicycle_fast`; local error O(τ⁵) in x, y, θ exact).

`BatchedKinematicSimulator` holds B copies × N robots in numpy arrays ``[B, N]`` and evaluates
that closed form for all B·N robots with the same floating-point operations, in the same order,
as `KinematicSimulator` does for its N (cos and sin of the stage angles θ + (τ·s)ω,
s ∈ {0, ½, 1}, of all robots in one [3, B·N] array each, the weights (1, 4, 1) applied with
the same ``np.dot``; cos θ and sin θ of stage s = 0 are kept from the previous step, whose
stage s = 1 computed them for the same number θ⁺ = θ + τω, so only two of the three stages
cost trigonometry). A copy is
therefore bit-identical to a `KinematicSimulator` given the same commands, in every command
mode (``unicycle`` (v, ω), ``wheels`` (ω_l, ω_r), ``voltage`` (u_l, u_r) → ω_wheel = u/K), with
``saturate`` (each wheel speed clipped to ``wheel_speed_limit``) and with the wheel stiction
dead band ω_s = τ_s R_m/K² [rad/s] of each copy's ``Conditions.wheel_stiction`` τ_s [N·m]
(R_m motor resistance [Ω], K motor constant [V·s/rad]): a wheel slower than ω_s does not turn.
``tests/test_batched_kinematic.py`` checks the identity against
``SimulatorBatch([KinematicSimulator(...) for _ in range(B)])``.

A copy whose step would take a robot past the world's edge (|x| or |y| >
`formation_mj.physics.world.WORLD_HALF_SIZE`) or to a non-finite state is reported in
``step``'s result with the `SimulationDiverged` the single simulator raises (same step, time
and reason) and is not advanced; the other copies advance. No Python loop runs over copies or
robots in ``step`` or the readers, except to word the errors of copies that diverged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from formation_mj.errors import SimulationDiverged
from formation_mj.maths import wrap_angle
from formation_mj.physics.batched import BatchedSimulator, check_commands
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.kinematic_backend import body_command
from formation_mj.physics.monitor import arena_violation, check_in_arena
from formation_mj.physics.simulator import COMMAND_MODES
from formation_mj.physics.world import WORLD_HALF_SIZE, RobotPlacement
from formation_mj.validation import check_choice, check_number

_STAGES = np.array([[0.0], [0.5], [1.0]])  # RK4 stage times / τ for θ (as in kinematic_backend)
_WEIGHTS = np.array([1.0, 4.0, 1.0])  # k1 + 2 k2 + 2 k3 + k4 with k2 = k3


def rk4_unicycle_batch(x, y, theta, v, omega, h):
    """One RK4 step of seed 000 (1) with (v [m/s], ω [rad/s]) held for ``h`` = τ [s], for
    arrays of any shape (all the same): the closed form

        x⁺ = x + (h/6) v (cos θ + 4 cos(θ + hω/2) + cos(θ + hω)),  y⁺ likewise with sin,
        θ⁺ = θ + hω,

    evaluated element by element with exactly the operations of
    `formation_mj.physics.kinematic_backend._rk4_unicycle_fast` (which does it for one [N]
    world): the stage angles θ + (h·s)ω, s ∈ {0, ½, 1}, in one [3, M] array, then the weights
    (1, 4, 1) by ``np.dot`` over the flattened M = B·N robots. Returns (x⁺, y⁺, θ⁺) in the
    input's shape."""
    shape = np.shape(x)
    angles = np.reshape(theta, -1) + (h * _STAGES) * np.reshape(omega, -1)  # [3, M]
    weight = (h / 6.0) * v
    x_new = x + weight * np.dot(_WEIGHTS, np.cos(angles)).reshape(shape)
    y_new = y + weight * np.dot(_WEIGHTS, np.sin(angles)).reshape(shape)
    return x_new, y_new, angles[2].reshape(shape)


class BatchedKinematicSimulator(BatchedSimulator):
    """B copies of the ideal unicycle world (seed 000 (1), RK4 with the command held over τ).

    Args:
        placements: the robots and their initial poses: one sequence of `RobotPlacement` for
            every copy, or B sequences (one per copy, the same robot types in the same order).
        control_dt: τ [s], the length of one ``step``.
        n_envs: B, the number of copies.
        conditions: the conditions every copy starts with (or B of them); only
            ``wheel_stiction`` changes the ideal model (its dead band). None: `Conditions()`.
        saturate: clip each wheel speed to its ``spec.wheel_speed_limit`` [rad/s] (default
            False: the papers' unsaturated model).

    Beyond the `BatchedSimulator` readers: ``steps`` [B], ``wheel_angles`` [B, N, 2] [rad] and
    ``motor_voltages`` [B, N, 2] [V], as `KinematicSimulator` has them.
    """

    def __init__(self, placements, control_dt: float, n_envs: int,
                 conditions: Conditions | Sequence[Conditions] | None = None, saturate: bool = False):
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs must be a whole number >= 1, got {n_envs!r}")
        n_envs = int(n_envs)
        placements = list(placements)
        if not placements:
            raise ValueError("BatchedKinematicSimulator needs at least one robot")
        if isinstance(placements[0], RobotPlacement):
            per_copy = [placements] * n_envs
        else:
            per_copy = [list(p) for p in placements]
            if len(per_copy) != n_envs:
                raise ValueError(f"placements: got {len(per_copy)} copies' placements for n_envs = {n_envs}")
        first = per_copy[0]
        if not first:
            raise ValueError("BatchedKinematicSimulator needs at least one robot")
        names = [p.spec.name for p in first]
        for b, copy in enumerate(per_copy):
            if [p.spec.name for p in copy] != names:
                raise ValueError(f"placements of copy {b} have other robots than copy 0 ({names})")
        self.control_dt = check_number("control_dt", control_dt, 0.0, math.inf, low_inclusive=False)
        self.placements = tuple(first)
        self.robots = tuple(p.spec for p in first)
        self.saturate = bool(saturate)
        self._b = n_envs
        n = len(self.robots)
        self._initial = np.array([[[p.x, p.y, p.theta] for p in copy] for copy in per_copy], dtype=float)
        if not np.all(np.isfinite(self._initial)):
            raise ValueError("initial poses must be finite")
        if per_copy[0] is per_copy[-1]:
            check_in_arena(first, WORLD_HALF_SIZE)
        else:
            for copy in per_copy:
                check_in_arena(copy, WORLD_HALF_SIZE)
        self._r = np.array([s.wheel_radius for s in self.robots])
        self._half_track = np.array([s.wheel_separation / 2.0 for s in self.robots])
        self._k = np.array([s.motor.motor_constant for s in self.robots])
        self._limit = np.array([s.wheel_speed_limit for s in self.robots])
        # robot pairs i < j, their contact distance² (r_i + r_j)² [P, 1] and which robots they hold [N, P]
        radius = np.array([s.body_radius for s in self.robots])
        self._pair_i, self._pair_j = np.triu_indices(n, k=1)
        self._pair_touch = ((radius[:, None] + radius[None]) ** 2)[self._pair_i, self._pair_j][:, None]
        self._pair_robots = np.zeros((n, self._pair_i.size))
        self._pair_robots[self._pair_i, np.arange(self._pair_i.size)] = 1.0
        self._pair_robots[self._pair_j, np.arange(self._pair_i.size)] = 1.0
        self._h_stages = (self.control_dt * _STAGES)[1:]  # τ/2, τ: stages 2 and 3 (stage 1 is θ itself)
        # per copy: conditions and the stiction dead band [rad/s] they give each robot
        self._conditions: list[Conditions] = [Conditions()] * n_envs
        self._dead_band = np.zeros((n_envs, n))
        self._sticky = np.zeros(n_envs, dtype=bool)
        if conditions is None or isinstance(conditions, Conditions):
            conditions = [conditions or Conditions()] * n_envs
        conditions = list(conditions)
        if len(conditions) != n_envs:
            raise ValueError(f"conditions: got {len(conditions)} for n_envs = {n_envs}")
        for b, c in enumerate(conditions):
            self.apply_conditions(b, c)
        # state, [B, N] (θ unwrapped; the readers wrap it)
        self._x = self._initial[:, :, 0].copy()
        self._y = self._initial[:, :, 1].copy()
        self._theta = self._initial[:, :, 2].copy()
        self._v = np.zeros((n_envs, n))
        self._omega = np.zeros((n_envs, n))
        self._distance = np.zeros((n_envs, n))
        self._turned = np.zeros((n_envs, n))
        self._requested = np.zeros((n_envs, n, 2))  # wheel speeds asked for in the last step
        self._lazy = np.zeros(n_envs, dtype=bool)  # requested = wheel speeds of the applied (v, ω)
        self._steps = np.zeros(n_envs, dtype=np.int64)
        # cos, sin of the RK4 stage angles [2, 3, B·N]; stage 1 (row 0) always holds cos θ, sin θ
        self._trig = np.empty((2, 3, n_envs * n))
        self._trig_rows = self._trig.reshape(2, 3, n_envs, n)  # a view: [2, 3, B, N]
        self._trig_rows[0, 0] = np.cos(self._theta)
        self._trig_rows[1, 0] = np.sin(self._theta)

    # --- BatchedSimulator interface ----------------------------------------------------
    @property
    def n_envs(self) -> int:
        return self._b

    def _env(self, env_id) -> int:
        if isinstance(env_id, bool) or not isinstance(env_id, (int, np.integer)) or not 0 <= env_id < self._b:
            raise ValueError(f"env_id must be a copy index in [0, {self._b}), got {env_id!r}")
        return int(env_id)

    def conditions(self, env_id: int) -> Conditions:
        return self._conditions[self._env(env_id)]

    def apply_conditions(self, env_id: int, conditions: Conditions) -> None:
        """Copy ``env_id`` runs under ``conditions`` from its next step on. The ideal model only
        stores them; ``wheel_stiction`` τ_s [N·m] sets the copy's dead band
        ω_s = τ_s R_m/K² [rad/s] per robot (`KinematicSimulator._stiction_speed`)."""
        b = self._env(env_id)
        if not isinstance(conditions, Conditions):
            raise ValueError(f"conditions must be a Conditions, got {type(conditions).__name__}")
        self._conditions[b] = conditions
        tau = conditions.wheel_stiction
        self._sticky[b] = tau != 0.0
        self._dead_band[b] = [tau * r.motor.resistance / r.motor.motor_constant ** 2 for r in self.robots]
        self._any_sticky = bool(self._sticky.any())

    def reset(self, env_ids: Sequence[int], poses: np.ndarray | None = None) -> None:
        """Copies ``env_ids`` back to time 0, at rest, robots at ``poses`` [len(env_ids), N, 3]
        (None: each copy's initial poses)."""
        ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self._b):
            raise ValueError(f"env_ids must be copy indices in [0, {self._b}), got {ids.tolist()}")
        if poses is None:
            start = self._initial[ids]
        else:
            start = np.asarray(poses, dtype=float)
            shape = (ids.size, self.n_robots, 3)
            if start.shape != shape or not np.all(np.isfinite(start)):
                raise ValueError(f"poses must be finite with shape {shape}, got {start.shape}"
                                 + ("" if start.shape != shape else " with non-finite values"))
        self._x[ids] = start[:, :, 0]
        self._y[ids] = start[:, :, 1]
        self._theta[ids] = start[:, :, 2]
        self._trig_rows[0, 0, ids] = np.cos(start[:, :, 2])
        self._trig_rows[1, 0, ids] = np.sin(start[:, :, 2])
        for array in (self._v, self._omega, self._distance, self._turned, self._requested):
            array[ids] = 0.0
        self._lazy[ids] = False
        self._steps[ids] = 0

    # (v, ω) <-> (ω_l, ω_r), seed 000 (1), with the operations of KinematicSimulator
    def _wheels_from_body(self, v, omega):
        return np.stack([(v - omega * self._half_track) / self._r,
                         (v + omega * self._half_track) / self._r], axis=-1)

    def _body_from_wheels(self, wheels):
        wl, wr = wheels[..., 0], wheels[..., 1]
        return self._r * (wr + wl) / 2.0, self._r * (wr - wl) / (2.0 * self._half_track)

    def step(self, commands: np.ndarray, mode: str = "unicycle",
             active: np.ndarray | None = None) -> list[SimulationDiverged | None]:
        """Hold ``commands`` [B, N, 2] for τ and integrate seed 000 (1) with RK4 in the
        ``active`` copies (bool [B]; all when None). Returns per copy the `SimulationDiverged`
        that `KinematicSimulator.step` would raise (that copy is left unchanged) or None.
        ``ValueError`` before anything moves for commands of another shape or not finite, or
        an ``active`` mask of another shape; `ConfigError` for an unknown ``mode``."""
        cmd = check_commands(commands, self._b, self.n_robots)
        if active is not None:
            active = np.asarray(active, dtype=bool)
            if active.shape != (self._b,):
                raise ValueError(f"active must be a bool mask of shape ({self._b},), got {active.shape}")
        if mode not in COMMAND_MODES:
            check_choice("mode", mode, COMMAND_MODES)
        h = self.control_dt
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging copy is reported, not warned about
            v, omega, requested = body_command(cmd, mode, self._k, self._limit, self.saturate,
                                               self._wheels_from_body, self._body_from_wheels)
            if self._any_sticky:
                stuck = self._wheels_from_body(v, omega)
                stuck[np.abs(stuck) < self._dead_band[:, :, None]] = 0.0
                v_stuck, omega_stuck = self._body_from_wheels(stuck)
                sticky = self._sticky[:, None]
                v = np.where(sticky, v_stuck, v)
                omega = np.where(sticky, omega_stuck, omega)
            # RK4 closed form, rk4_unicycle_batch inlined (hot path). The first stage's cos θ,
            # sin θ are those of the last step's third stage (the same number θ + τω): kept
            # in row 0 of the [3, B·N] trigonometric buffers, only stages 2 and 3 are evaluated.
            angles = self._theta.reshape(-1) + self._h_stages * omega.reshape(-1)  # [2, B·N]
            cos, sin = self._trig[0], self._trig[1]
            np.cos(angles, out=cos[1:])
            np.sin(angles, out=sin[1:])
            weight = (h / 6.0) * v
            shape = v.shape
            x = self._x + weight * np.dot(_WEIGHTS, cos).reshape(shape)
            y = self._y + weight * np.dot(_WEIGHTS, sin).reshape(shape)
            theta = angles[1].reshape(shape)
            # |x|, |y| <= A fails for NaN too; θ⁺ non-finite makes cos, sin and so x⁺ NaN
            reach_x, reach_y = np.abs(x).max(), np.abs(y).max()  # NaN if any is
        diverged: list[SimulationDiverged | None] = [None] * self._b
        if reach_x <= WORLD_HALF_SIZE and reach_y <= WORLD_HALF_SIZE:
            advance = active
        else:
            inside = (np.abs(x) <= WORLD_HALF_SIZE) & (np.abs(y) <= WORLD_HALF_SIZE)
            ok = inside.all(axis=1)
            bad = ~ok if active is None else ~ok & active
            for b in np.flatnonzero(bad):
                diverged[b] = self._divergence(int(b), x[b], y[b], theta[b], cmd[b], mode)
            advance = ok if active is None else ok & active
        self._commit(advance, x, y, theta, v, omega, requested)
        return diverged

    def _commit(self, advance, x, y, theta, v, omega, requested) -> None:
        """The new state of the copies that ``advance`` (bool [B]; None: all)."""
        h = self.control_dt
        if advance is None:
            self._x, self._y, self._theta = x, y, theta
            self._v, self._omega = v, omega
            self._trig[:, 0] = self._trig[:, 2]  # cos θ⁺, sin θ⁺ for the next step's stage 1
            self._distance += v * h  # for the wheel angles (encoders)
            self._turned += omega * h
            if requested is None:
                self._lazy[:] = True
            else:
                self._requested = requested
                self._lazy[:] = False
            self._steps += 1
            return
        rows = advance[:, None]
        for state, new in ((self._x, x), (self._y, y), (self._theta, theta), (self._v, v),
                           (self._omega, omega)):
            np.copyto(state, new, where=rows)
        np.copyto(self._trig_rows[:, 0], self._trig_rows[:, 2], where=rows)
        with np.errstate(over="ignore", invalid="ignore"):  # (v, ω) of the copies left behind
            np.add(self._distance, v * h, out=self._distance, where=rows)
            np.add(self._turned, omega * h, out=self._turned, where=rows)
        if requested is None:
            self._lazy |= advance
        else:
            np.copyto(self._requested, requested, where=rows[:, :, None])
            self._lazy &= ~advance
        self._steps += advance

    def _divergence(self, b, x, y, theta, cmd, mode) -> SimulationDiverged:
        """The error `KinematicSimulator.step` raises for copy ``b``'s new state (x, y, θ [N])."""
        step = int(self._steps[b]) + 1
        time = step * self.control_dt
        bad = np.flatnonzero(~(np.isfinite(x) & np.isfinite(y) & np.isfinite(theta)))
        if bad.size:
            return SimulationDiverged(step, time, f"non-finite robot state (robots {bad.tolist()}); "
                                                  f"command was {cmd[bad].tolist()} in mode {mode!r}")
        outside = arena_violation(x, y, half_size=WORLD_HALF_SIZE)
        return SimulationDiverged(step, time, f"{outside}; command was {cmd.tolist()} in mode {mode!r}")

    # --- readers: every copy at once --------------------------------------------------
    def steps(self) -> np.ndarray:
        """[B] control steps taken since each copy's last reset."""
        return self._steps.copy()

    def times(self) -> np.ndarray:
        return self._steps * self.control_dt

    def robot_poses(self) -> np.ndarray:
        out = np.empty(self._x.shape + (3,))
        out[..., 0] = self._x
        out[..., 1] = self._y
        out[..., 2] = wrap_angle(self._theta)
        return out

    def body_velocities(self) -> np.ndarray:
        """[B, N, 2] the (v, ω) applied during each copy's last step (zeros after reset)."""
        return np.stack([self._v, self._omega], axis=-1)

    def wheel_speeds(self) -> np.ndarray:
        """[B, N, 2] (ω_l, ω_r) [rad/s] of the applied (v, ω), seed 000 (1) inverted."""
        return self._wheels_from_body(self._v, self._omega)

    def wheel_angles(self) -> np.ndarray:
        """[B, N, 2] (left, right) [rad] turned since each copy's reset."""
        return self._wheels_from_body(self._distance, self._turned)

    def motor_voltages(self) -> np.ndarray:
        """[B, N, 2] K·ω_wheel [V]: the steady-state no-load voltage of the applied wheel speeds."""
        return self.wheel_speeds() * self._k[:, None]

    def motor_saturated(self) -> np.ndarray:
        """[B, N, 2] |requested wheel speed| > ``wheel_speed_limit`` in the last step (the
        request before any clipping, so ``saturate=True`` still reports where it clipped)."""
        requested = np.where(self._lazy[:, None, None], self.wheel_speeds(), self._requested)
        return np.abs(requested) > self._limit[:, None]

    def robot_tilts(self) -> np.ndarray:
        """[B, N] zeros: the ideal robots never tilt."""
        return np.zeros(self._x.shape)

    def robot_contacts(self) -> np.ndarray:
        """[B, N] bool: the robot's body disc (``RobotSpec.body_radius``) overlaps another
        robot's, (x_i − x_j)² + (y_i − y_j)² < (r_i + r_j)² [m²] (the criterion and the
        operations of `formation_mj.physics.footprints.Footprints`). Evaluated for the
        N(N−1)/2 pairs i < j of all copies as [P, B] arrays (robots first: numpy's loops then
        run over the B copies, not over N-long rows); a robot touches if one of its pairs
        does (a [N, P] × [P, B] product with the pairs' robots)."""
        xt, yt = self._x.T.copy(), self._y.T.copy()  # [N, B]
        i, j = self._pair_i, self._pair_j
        dx, dy = xt[i] - xt[j], yt[i] - yt[j]
        overlap = dx * dx + dy * dy < self._pair_touch  # [P, B]
        return (self._pair_robots @ overlap).T > 0.0
