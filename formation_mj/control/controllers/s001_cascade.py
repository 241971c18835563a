"""Cascade formation-tracking controller of seed 001 §4.1 ([PLNS98] extended by [LA06]).

Implements seed 001 (4.2)-(4.5): a virtual reference robot (x_r, y_r, φ_r) [m, m, rad] runs the
unicycle (3.1) with inputs v_r(t) [m/s], ω_r(t) [rad/s] (`formation_mj.control.leaders`);
robot i (pose x_i, y_i, φ_i) keeps the formation vector d_ri = (d_xri, d_yri) [m], in GLOBAL
coordinates, from it (its place is (x_r − d_xri, y_r − d_yri)). With the errors (4.5)

    (x_ei, y_ei) = Rot(φ_i)ᵀ (x_r − x_i − d_xri, y_r − y_i − d_yri)  [m],  φ_ei = φ_r − φ_i  [rad]

every robot applies Theorem 1's law

    v_i = v_r + c2 x_ei   [m/s],     ω_i = ω_r + c1 φ_ei   [rad/s]          seed 001 (4.3)

with c1, c2 > 0 [1/s]; globally K-exponentially stable when ω_r is persistently exciting
(4.4) over a window δ [s] (a straight line, ω_r = 0, is not covered, §4.1.3).

Readings and choices (one line each; the argument and the numbers are on the seed 001 page of
the docs, docs/gen/papers/s001_cascade.md):

- φ_ei is wrapped to (−π, π] (an unwrapped φ_e would make a robot turn whole laps).
- Seed 001 gives no gains: c1 = 1 1/s, c2 = 0.1 1/s = 2ω_r (critically damped near the
  reference for the paper's ω_r = 0.05 rad/s); `feasibility` prints the resulting rate.
- The reference is exact at every t and known to all: no messages, ``leaders_of`` is empty.
- ``target`` is each robot's place; ``info`` holds x_e, y_e, phi_e (4.5) and
  e_norm = sqrt(x_e² + y_e²).

Table (``[controller]``): ``name = "s001_cascade"``, ``leader = {kind = "unicycle", v = 0.1,
omega = 0.05, pose = [0.0, -2.0, 0.0]}`` (any `formation_mj.control.leaders` kind; ``pose`` is
q_r,0 and required), ``offsets = [[0, 0], [0.5, 0.5], [0.5, -0.5]]`` (d_ri [m], one per
robot, in robot order), ``c1``, ``c2``, ``pe_window`` (δ of (4.4) used by the report, s).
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
    checked_poses,
    param,
)
from formation_mj.control.feasibility import Condition, FeasibilityReport
from formation_mj.control.leaders import Leader, LeaderMotion, make_leader
from formation_mj.errors import ConfigError
from formation_mj.maths import wrap_angle
from formation_mj.physics.robots import RobotSpec
from formation_mj.validation import check_number


def slow_rate(c2: float, omega_r: float) -> float:
    """The slowest decay rate [1/s] of the linearised position errors, −max Re λ of
    λ² + c2 λ + ω_r² = 0 (0 when ω_r = 0: no convergence of y_e)."""
    disc = c2 * c2 - 4.0 * omega_r * omega_r
    if disc <= 0:
        return c2 / 2.0
    return (c2 - math.sqrt(disc)) / 2.0


@dataclass(frozen=True, kw_only=True)
class CascadeParams(ControllerParams):
    """The parameters of `CascadeFormation` (see its docstring)."""

    c1: float = param(1.0, "1/s", "heading gain, seed 001 (4.3) (not given by seed 001)", high=1e6)
    c2: float = param(0.1, "1/s", "along-track gain, seed 001 (4.3) (2 omega_r of §4.1.2: "
                                  "critically damped)", high=1e6)
    pe_window: float = param(10.0, "s", "window delta of the persistent-excitation report, "
                                        "seed 001 (4.4)", high=1e6)


class CascadeFormation(Controller):
    """Seed 001 (4.3) with the extended error coordinates (4.5).

    Args:
        motion: the reference inputs (v_r(t), ω_r(t)).
        pose0: the virtual robot's initial pose q_r,0 (x, y, φ) [m, m, rad].
        offsets: d_ri [m], [N, 2], one row per robot.
        robots: the robots' specs (unused by the law).
        **params: the `CascadeParams` fields by name: c1 [1/s] and c2 [1/s] of (4.3), pe_window: δ [s]
            for the report of (4.4).
    """

    name = "s001_cascade"
    equations = "seed 001 (4.1)-(4.5)"
    params_type = CascadeParams
    p: CascadeParams
    TABLE_KEYS = ("leader", "offsets")

    def __init__(self, motion: LeaderMotion, pose0: Sequence[float], offsets,
                 robots: Sequence[RobotSpec] = (), **params: float):
        self.motion = motion
        self.pose0 = np.asarray(pose0, dtype=float).reshape(3)
        self.offsets = np.asarray(offsets, dtype=float).reshape(-1, 2)
        self.robots = list(robots)
        self.set_params(params)
        self._n: int | None = None

    @classmethod
    def build(cls, table, params, reference, formation, robots, field) -> Self:
        if "leader" not in table:
            raise ConfigError(f"{field}.leader", "missing required key: the virtual reference "
                                                 "robot, e.g. {kind = \"unicycle\", v = 0.1, "
                                                 "omega = 0.05, pose = [0, -2, 0]}")
        leader: Leader = make_leader(table["leader"], f"{field}.leader", pose="required")
        raw = table.get("offsets")
        if raw is None:
            raise ConfigError(f"{field}.offsets", "missing required key: d_ri = [dx, dy] [m] "
                                                  "for every robot, in robot order")
        if not isinstance(raw, list) or (robots and len(raw) != len(robots)):
            raise ConfigError(f"{field}.offsets", f"expected {len(robots)} pairs [dx, dy] (one "
                                                  f"per robot), got {raw!r}")
        offsets = []
        for i, row in enumerate(raw):
            if not isinstance(row, list) or len(row) != 2:
                raise ConfigError(f"{field}.offsets[{i}]", f"expected [dx, dy] [m], got {row!r}")
            offsets.append([check_number(f"{field}.offsets[{i}][{k}]", v, -1e4, 1e4)
                            for k, v in enumerate(row)])
        motion, pose0 = leader.motion, leader.pose0
        # no smooth kinds and pose="required": make_leader gave a LeaderMotion and its pose
        assert isinstance(motion, LeaderMotion) and pose0 is not None
        return cls(motion, pose0, offsets, robots, **params)

    # --- Controller interface --------------------------------------------------------
    def reset(self, n_robots: int, dt: float, observation: Observation | None = None) -> None:
        if len(self.offsets) != n_robots:
            raise ValueError(f"{len(self.offsets)} formation vectors d_ri for {n_robots} robots")
        self._n = int(n_robots)

    def reference_pose(self, t: float) -> np.ndarray:
        """(x_r, y_r, φ_r) of the virtual robot at ``t`` (exact)."""
        return self.motion.pose(t, self.pose0)

    def compute(self, observation: Observation) -> ControlOutput:
        poses = checked_poses(observation, self._n)
        t = float(observation.t)
        xr, yr, phr = self.reference_pose(t)
        v_r, w_r = self.motion.command(t)
        places = np.array([xr, yr]) - self.offsets  # (x_r − d_xri, y_r − d_yri)
        dx = places[:, 0] - poses[:, 0]
        dy = places[:, 1] - poses[:, 1]
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        x_e = c * dx + s * dy  # seed 001 (4.5)
        y_e = -s * dx + c * dy
        phi_e = wrap_angle(phr - poses[:, 2])
        cmd = np.empty((len(poses), 2))
        cmd[:, 0] = v_r + self.p.c2 * x_e  # seed 001 (4.3)
        cmd[:, 1] = w_r + self.p.c1 * phi_e
        info = {"x_e": x_e, "y_e": y_e, "phi_e": phi_e, "e_norm": np.hypot(x_e, y_e)}
        return ControlOutput(cmd=cmd, target=places, info=info)

    # --- theory ----------------------------------------------------------------------
    def feasibility(self) -> FeasibilityReport:
        """Theorem 1 of seed 001: c1 > 0, c2 > 0, and (4.4) with δ = ``pe_window``."""
        k = self.motion.excitation_level(self.p.pe_window)
        w_tail = self.motion.segments[-1].omega
        rate = slow_rate(self.p.c2, w_tail)
        conds = [
            Condition.check("c1 > 0", "seed 001 (4.3) c1", self.p.c1, ">", 0.0, "1/s"),
            Condition.check("c2 > 0", "seed 001 (4.3) c2", self.p.c2, ">", 0.0, "1/s"),
            Condition.check(
                f"persistent excitation: inf_t integral_t^(t+{self.p.pe_window:g} s) omega_r^2 > 0",
                "seed 001 (4.4)", k, ">", 0.0,
                f"rad^2/s; k = {k:.6g} with delta = {self.p.pe_window:g} s, sup|omega_r| = "
                f"{self.motion.omega_sup():.6g} rad/s, sup|v_r| = {self.motion.speed_sup():.6g} "
                f"m/s; a straight line (omega_r = 0) is not covered; linearised position errors "
                f"decay at {rate:.4g} 1/s for the final omega_r = {w_tail:.4g} rad/s"),
        ]
        title = (f"seed 001 cascade formation tracking (c1 = {self.p.c1:g} 1/s, c2 = {self.p.c2:g} "
                 f"1/s, leader {self.motion.kind} {self.motion.params})")
        return FeasibilityReport(title, conds)
