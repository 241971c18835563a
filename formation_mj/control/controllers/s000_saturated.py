"""Saturated trajectory-tracking and virtual-structure formation controller of seed 000.

Single robot, seed 000 (2)-(8), with the reference (x_d, y_d) [m], the pose (x, y, θ)
[m, m, rad] and the control step τ [s]:

    e_x = x_d − x,  e_y = y_d − y,  D = sqrt(e_x² + e_y²)  [m]
    θ_d = atan2(e_y, e_x)|unwrap,  e_θ = θ_d − θ  [rad]                      seed 000 (2)
    θ̂̇_d(t) = (θ_d(t) − θ_d(t − τ)) / τ  [rad/s]                             seed 000 (6)
    v = v_max cos(e_θ) η_v D / (1 + η_v D)  [m/s]                           seed 000 (7)
    ω = (ω_max − Ω_max) tanh(η_ω e_θ) + θ̂̇_d  [rad/s]                       seed 000 (8)

v_max [m/s], ω_max [rad/s]: the speed limits; η_v [1/m], η_ω [1/rad]: gains; Ω_max [rad/s]:
the bound assumed on |θ̂̇_d|; ε_θ [rad/s]: the margin of the gain conditions (9)-(10).
Defaults: seed 000 Table 1. Under (9)-(10) the output is within the limits and never clipped.

N robots, seed 000 (14)-(19): robot i tracks its place of the circular virtual structure (15)
with the same law ((18)-(19)); the virtual leader (i = 0) is a unicycle (1) run by the law
too (``[formation] leader = "unicycle"``, default; `formation_mj.control.formation`) or
rides on the reference (``leader = "reference"``). Without a formation every robot tracks the
reference itself.

Readings and choices (one line each; the argument is on the seed 000 page of the docs,
docs/gen/papers/s000_saturated.md):

- (19) prints θ̂̇_d without index: each robot uses the estimate (6) of its own θ_d,i.
- (2) is unwrapped (θ_d continuous, the measured θ unwrapped the same way; first step on the
  branch nearest the heading).
- The first step of (6) takes θ_d(−τ) = θ_d(0), so θ̂̇_d(0) = 0.
- D = 0 (atan2(0, 0) undefined): θ_d keeps its previous value.

Table (``[controller]``, as envs/s000_ex2_pentagon.toml): ``name = "s000_saturated_tracking"``,
``v_max``, ``omega_max``, ``eta_v``, ``eta_omega``, ``Omega_max``, ``epsilon_theta`` (the
`SaturatedTrackingParams` fields); the formation is the scenario's ``[formation]`` table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Self

import numpy as np

from formation_mj.control.controllers.base import (
    Controller,
    ControllerParams,
    ControlOutput,
    Observation,
    TransportSetup,
    checked_poses,
    param,
)
from formation_mj.control.feasibility import Condition, FeasibilityReport
from formation_mj.control.formation import CircularFormation, VirtualLeader
from formation_mj.maths import wrap_angle
from formation_mj.physics.robots import RobotSpec

_D_MIN = 1e-12  # [m]; below it atan2(e_y, e_x) is treated as undefined


# envs/transport_pentagon.toml [controller]
PENTAGON_BURGER_GAINS: dict[str, float] = {
    "v_max": 0.12, "omega_max": 1.25, "eta_v": 6.2, "eta_omega": 10.0,
    "Omega_max": 0.5, "epsilon_theta": 0.05,
}

# Rule of s000_default_gains (fractions read off the pentagon's Burger values).
_V_SHARE = 0.545  # share of the wheel-speed budget r·ω_wheel^max given to v_max
_EPSILON_SHARE = 0.04  # ε_θ = 0.04 ω_max  (Burger 0.05)
_OMEGA_SHARE = 0.4  # Ω_max = 0.4 ω_max  (Burger 0.5; (10) needs < 1 − 0.04)
_ETA_V_SHARE = 0.97  # η_v = 0.97 × the bound of (9)  (Burger 6.2 of 6.39)


def s000_default_gains(robot: RobotSpec) -> dict[str, float]:
    """Seed 000 gains for ``robot`` that satisfy (9), (10) and the wheel-speed limit.

    Burger: `PENTAGON_BURGER_GAINS`. Other robots, with W = r·ω_wheel^max [m/s] the wheel
    budget and L the wheel separation:

        v_max = min(v_adv, 0.545 W),  ω_max = min(ω_adv, (W − v_max)/(L/2))   (wheel limit)
        ε_θ = 0.04 ω_max,  Ω_max = 0.4 ω_max < ω_max − ε_θ                      (10)
        η_v = 0.97 · 2(ω_max − 2ε_θ)/(3 v_max),  η_ω = 10                      (9)

    (v_adv, ω_adv the robot's advertised limits). For ``s000_small`` this gives Table 1's
    v_max = 0.52 m/s and ω_max = 11.5 rad/s.
    """
    if robot.name == "burger":
        return dict(PENTAGON_BURGER_GAINS)
    budget = robot.wheel_radius * robot.wheel_speed_limit
    v_max = min(robot.v_max, _V_SHARE * budget)
    omega_max = min(robot.omega_max, (budget - v_max) / (robot.wheel_separation / 2.0))
    epsilon = _EPSILON_SHARE * omega_max
    return {
        "v_max": v_max,
        "omega_max": omega_max,
        "eta_v": _ETA_V_SHARE * 2.0 * (omega_max - 2.0 * epsilon) / (3.0 * v_max),
        "eta_omega": 10.0,
        "Omega_max": _OMEGA_SHARE * omega_max,
        "epsilon_theta": epsilon,
    }


@dataclass(frozen=True, kw_only=True)
class SaturatedTrackingParams(ControllerParams):
    """The parameters of `SaturatedTracking` (see its docstring)."""

    # search ranges (formation-mj tune) sized for the TurtleBot3 Burger of the transport
    # task (wheel budget 0.22 m/s, the paper's set η_v = 6.2, η_ω = 10, Ω_max = 0.5)
    v_max: float = param(0.52, "m/s", "maximum translational speed, seed 000 (7)", search=(0.08, 0.2))
    omega_max: float = param(11.5, "rad/s", "maximum angular speed, seed 000 (8)", search=(0.5, 2.8))
    eta_v: float = param(10.0, "1/m", "distance gain, seed 000 (7)", search=(1.0, 200.0))
    eta_omega: float = param(10.0, "1/rad", "heading gain, seed 000 (8)", search=(1.0, 100.0))
    Omega_max: float = param(7.9, "rad/s", "bound on |estimated dθ_d/dt|, seed 000 (8), (10)",
                             search=(0.05, 2.0))
    epsilon_theta: float = param(0.1, "rad/s", "margin of the gain conditions, seed 000 (9)-(10)",
                                 search=(0.005, 0.5))


class SaturatedTracking(Controller):
    """Seed 000 (7)-(8) for one robot, (18)-(19) with (15) for a circular formation.

    Args:
        reference: the trajectory (x_d, y_d) of the robot, or of the formation centre.
        formation: a `CircularFormation`, or None (each robot tracks the reference).
        robots: the robots' specs (used by `feasibility` for the wheel-speed limit).
        **params: the `SaturatedTrackingParams` fields by name (defaults: seed 000 Table 1):
            v_max [m/s] of (7), omega_max: ω_max [rad/s] of (8), eta_v: η_v [1/m] of (7),
            eta_omega: η_ω [1/rad] of (8), Omega_max: Ω_max [rad/s] of (8), (10),
            epsilon_theta: ε_θ [rad/s] of (9)-(10).
    """

    name = "s000_saturated_tracking"
    equations = "seed 000 (2), (6)-(10), (14)-(19)"
    transport = TransportSetup(default_gains=s000_default_gains)
    params_type = SaturatedTrackingParams
    p: SaturatedTrackingParams

    def __init__(self, reference, formation: CircularFormation | None = None,
                 robots: Sequence[RobotSpec] = (), **params: float):
        self.reference = reference
        self.formation = formation
        self.robots = list(robots)
        self.set_params(params)
        self._dt: float | None = None
        self._n: int | None = None

    @classmethod
    def build(cls, table, params, reference, formation, robots, field) -> Self:
        return cls(reference, formation, robots, **params)

    # --- Controller interface --------------------------------------------------------
    def reset(self, n_robots: int, dt: float, observation: Observation | None = None) -> None:
        """Forget θ_d memory; put the virtual leader at its initial pose."""
        if self.formation is not None and self.formation.n_robots != n_robots:
            raise ValueError(f"the formation has {self.formation.n_robots} places for {n_robots} robots")
        if not dt > 0:
            raise ValueError("dt must be positive")
        self._n = int(n_robots)
        self._dt = float(dt)
        self._prev_theta_d: np.ndarray | None = None
        self._prev_theta: np.ndarray | None = None
        self.leader: VirtualLeader | None = None
        self._leader_cmd = (0.0, 0.0)
        if self.formation is not None:
            self.leader = VirtualLeader(self.reference, self.formation.initial_leader_pose(self.reference),
                                        self.formation.leader)
        # Row 0 of the internal arrays is the leader when it runs the law itself.
        self._lead = 1 if (self.leader is not None and self.leader.model == "unicycle") else 0

    @property
    def leader_pose(self) -> np.ndarray | None:
        """(x_0, y_0, θ_0) of the virtual leader used by the last `compute` (None without
        a formation)."""
        return None if self.leader is None else self.leader.pose.copy()

    @property
    def leader_command(self) -> tuple[float, float]:
        """(v_0, ω_0) the leader applies over the step after the last `compute`."""
        return self._leader_cmd

    def _bring_leader_to(self, leader: VirtualLeader, t: float, dt: float) -> None:
        if leader.model == "reference":
            leader.track(t)
            return
        # The leader's command is held over each step (as the robots'); catch up to t.
        while leader.time + 0.5 * dt < t:
            leader.advance(self._leader_cmd[0], self._leader_cmd[1], dt)

    def compute(self, observation: Observation) -> ControlOutput:
        poses = checked_poses(observation, self._n)
        n, dt = len(poses), self._dt  # both set by reset (checked_poses raises before it)
        assert dt is not None
        t = float(observation.t)
        lead = self._lead
        m = n + lead
        pos = np.empty((m, 2))
        heading = np.empty(m)
        targets = np.empty((m, 2))
        ref = self.reference.position(t)
        if self.leader is not None and self.formation is not None:  # a leader iff a formation
            self._bring_leader_to(self.leader, t, dt)
            lp = self.leader.pose
            if lead:
                pos[0] = lp[:2]
                heading[0] = lp[2]
                targets[0] = ref
            targets[lead:] = self.formation.targets(lp)  # B_i^des, seed 000 (15)
        else:
            targets[:] = ref
        pos[lead:] = poses[:, :2]
        heading[lead:] = poses[:, 2]

        e = targets - pos
        ex, ey = e[:, 0], e[:, 1]
        dist = np.hypot(ex, ey)  # D_i
        bearing = np.arctan2(ey, ex)
        defined = dist > _D_MIN
        if self._prev_theta is None or self._prev_theta_d is None:  # (set together)
            theta = heading.copy()
            theta_d = np.where(defined, theta + wrap_angle(bearing - theta), theta)
            theta_d_dot = np.zeros(m)  # θ_d(−τ) := θ_d(0)
        else:
            theta = self._prev_theta + wrap_angle(heading - self._prev_theta)
            prev = self._prev_theta_d
            theta_d = np.where(defined, prev + wrap_angle(bearing - prev), prev)  # seed 000 (2)
            theta_d_dot = (theta_d - prev) / dt  # seed 000 (6)
        self._prev_theta, self._prev_theta_d = theta, theta_d

        e_theta = theta_d - theta
        eta_d = self.p.eta_v * dist
        v = self.p.v_max * np.cos(e_theta) * eta_d / (1.0 + eta_d)  # seed 000 (7) / (18)
        omega = ((self.p.omega_max - self.p.Omega_max) * np.tanh(self.p.eta_omega * e_theta)
                 + theta_d_dot)  # (8)/(19)

        if lead:
            self._leader_cmd = (float(v[0]), float(omega[0]))
        cmd = np.empty((n, 2))
        cmd[:, 0] = v[lead:]
        cmd[:, 1] = omega[lead:]
        info = {
            "D": dist[lead:],
            "e_theta": e_theta[lead:],
            "e_x": ex[lead:].copy(),
            "e_y": ey[lead:].copy(),
            "theta_d": theta_d[lead:],
            "theta_d_dot_hat": theta_d_dot[lead:],
        }
        return ControlOutput(cmd=cmd, target=targets[lead:].copy(), info=info)

    # --- theory ----------------------------------------------------------------------
    def ultimate_bounds(self, zeta: float = 0.0) -> tuple[float, float]:
        """(b_D [m], b_eθ [rad]) of the proof sketch of seed 000, for 0 ≤ ζ ≪ 1:

        b_eθ = sqrt(2+ζ)/sqrt(2−ζ) (1+ζ)/(2η_ω) ln((ω_max − Ω_max + ε_θ)/(ω_max − Ω_max − ε_θ)),
        b_D = sqrt(2+ζ)/sqrt(2−ζ) (1+ζ) |v_sup| / (η_v (v_max δ_θ² − |v_sup|)), with
        δ_θ = cos(b_eθ) (our reading of δ_θ, which the slides do not define). Table 1 and
        Example 1 give b_eθ = 2.78e-3 rad at ζ = 0 (the slides' 2.8e-3).
        """
        p = self.p
        k = math.sqrt(2.0 + zeta) / math.sqrt(2.0 - zeta) * (1.0 + zeta)
        gap = p.omega_max - p.Omega_max
        b_e = k / (2.0 * p.eta_omega) * math.log((gap + p.epsilon_theta) / (gap - p.epsilon_theta))
        v_sup = self.reference.speed_sup()
        denom = p.eta_v * (p.v_max * math.cos(b_e) ** 2 - v_sup)
        b_d = k * v_sup / denom if denom > 0 else math.inf
        return b_d, b_e

    def feasibility(self) -> FeasibilityReport:
        """Seed 000 (9), (10), Assumption 3, the wheel-speed limit of each robot type and,
        with a formation, Assumption 4 (16) and (17)."""
        p = self.p
        v_sup = self.reference.speed_sup()
        conds = [
            Condition.check(
                "gain eta_v < 2(omega_max - 2 epsilon_theta)/(3 v_max)", "seed 000 (9)",
                p.eta_v, "<", 2.0 * (p.omega_max - 2.0 * p.epsilon_theta) / (3.0 * p.v_max),
                "eta_v [1/m]"),
            Condition.check(
                "Omega_max < omega_max - epsilon_theta", "seed 000 (10)",
                p.Omega_max, "<", p.omega_max - p.epsilon_theta, "rad/s"),
            Condition.check(
                "v_max > |v_traj^sup|", "seed 000 Assumption 3",
                p.v_max, ">", v_sup, "m/s; the robots must outrun the reference"),
        ]
        for spec in {s.name: s for s in self.robots}.values():
            need = (p.v_max + p.omega_max * spec.wheel_separation / 2.0) / spec.wheel_radius
            conds.append(Condition.check(
                f"{spec.name}: (v_max + omega_max L/2)/R <= wheel speed limit",
                "seed 000 (1), Table 1", need, "<=", spec.wheel_speed_limit,
                "rad/s; wheel speed at v_max and omega_max together"))
        if self.formation is not None:
            r_f, r_min = self.formation.radius, self.reference.min_curvature_radius()
            conds.append(Condition.check(
                "R_f < R_des^min", "seed 000 (16)", r_f, "<", r_min,
                "m; Assumption 4: the formation radius must be below the reference's minimum "
                "radius of curvature, else the inner places reverse and turn abruptly"))
            conds.append(Condition.check(
                "|v_traj^sup| (1 + R_f/R_des^min) < v_max", "seed 000 (17)",
                v_sup * (1.0 + r_f / r_min), "<", p.v_max,
                "m/s; the outer places' speed must stay below v_max"))
        title = (f"seed 000 saturated tracking (v_max = {p.v_max:g} m/s, omega_max = "
                 f"{p.omega_max:g} rad/s, eta_v = {p.eta_v:g}, eta_omega = {p.eta_omega:g}, "
                 f"Omega_max = {p.Omega_max:g} rad/s, epsilon_theta = {p.epsilon_theta:g})")
        return FeasibilityReport(title, conds)
