"""PSD collision avoidance on top of the l–ψ controller, seed 001 §4.4 (4.20)-(4.21), with
the hysteresis of §4.4.1 and the emergency stop of §5.2.3.

Each follower i runs the l–ψ law of seed 001 (4.8)-(4.13) (`LPsiFormation`, unchanged) with
TIME-VARYING desired values l^d_1i(t) [m], ψ^d_1i(t) [rad] that move by (4.20),
l̇^d_1i = k1 u1, ψ̇^d_1i = k2 u2 (k1 [m/s], k2 [rad/s]), from their initial values l^d_1i0,
ψ^d_1i0. The switches u1, u2 ∈ {−1, 0, +1} of (4.21) look at the robot's three range (PSD)
readings PSD_F, PSD_L, PSD_R [m] (front, left, right; 0.8 m = nothing seen) against the
thresholds ε_F, ε_L, ε_R [m]: both sides or the front blocked raise l^d (drop back), one side
blocked moves ψ^d away from it, and return clauses bring l^d, ψ^d back to their initial values.
A follower whose front reading is below d_crit_front [m], or a side reading below d_crit_side
[m], is stopped (§5.2.3) while (4.20) runs on. Leader robots have no avoidance.

Readings and choices (one line each; the argument, the full (4.21) and the measurements are on
the seed 001 page of the docs, docs/gen/papers/s001_psd_avoid.md):

- (4.20)'s printed l^d_1i = k1 u1 is read as the ODE l̇^d_1i = k1 u1 (forward Euler over the
  controller period).
- (4.21)'s u2: a printed row that duplicates the +1 case is dropped, and the last −1 clause
  (printed ψ^d > l^d_0) is read as the return clause ψ^d > ψ^d_0.
- The hysteresis of §4.4.1 is not specified: two bands, h_l, h_ψ around the initial values
  and h_ε on the thresholds.
- The seed's single critical distance of §5.2.3 is split into d_crit_front and d_crit_side.
- Thresholds and gains are not given by seed 001: the defaults fit the TurtleBot3 Burger.

``info`` adds, per robot: l_d [m], psi_d [rad] (the desired values used at this sample), u1,
u2 and stop (1 while the emergency stop holds the robot). ``target`` is `LPsiFormation`'s with
the current l^d, ψ^d.

Table (``[controller]``): the keys of ``s001_lpsi`` (``c``, ``alpha1``, ``alpha2``,
``leader``, ``pairs``; the pairs' l_d, psi_d_deg are the initial values l^d_1i0, ψ^d_1i0) plus::

    name = "s001_psd_avoid"
    k1 = 0.1              # m/s
    k2 = 0.1              # rad/s
    eps_front = 0.2       # m, ε_F
    eps_left = 0.17       # m, ε_L
    eps_right = 0.17      # m, ε_R
    eps_hyst = 0.03       # m, h_ε
    d_crit_front = 0.12   # m, emergency stop on the front reading
    d_crit_side = 0.07    # m, emergency stop on a side reading
    band_l = 0.01         # m, h_l
    band_psi = 0.02       # rad, h_ψ
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Self

import numpy as np

from formation_mj.control.controllers.base import ControlOutput, Observation, param
from formation_mj.control.controllers.s001_lpsi import LPsiFormation, LPsiParams
from formation_mj.control.feasibility import Condition, FeasibilityReport
from formation_mj.control.leaders import LeaderMotion
from formation_mj.errors import ConfigError
from formation_mj.physics.raycast import MAX_RANGE
from formation_mj.physics.robots import RobotSpec


def _above(x: float, x0: float, band: float) -> bool:
    return x > x0 + band


def _below(x: float, x0: float, band: float) -> bool:
    return x < x0 - band


def switches(front: float, left: float, right: float, l_d: float, l_d0: float, psi_d: float,
             psi_d0: float, eps_front: float, eps_left: float, eps_right: float,
             band_l: float = 0.0, band_psi: float = 0.0, hyst: float = 0.0) -> tuple[int, int]:
    """(u1, u2) of seed 001 (4.21) in the reading of the module docstring.

    Readings ``front``, ``left``, ``right`` [m]; desired and initial values [m, rad];
    thresholds ε [m]; the hysteresis bands ``band_l`` [m], ``band_psi`` [rad] around the
    initial values and ``hyst`` [m] on the thresholds. A sensor is BLOCKED when its reading is
    below ε; a return toward the initial value needs the sensor on the side the robot then
    moves to FAR (reading > ε + hyst) and the other one not blocked.
    """
    F, L, R = front < eps_front, left < eps_left, right < eps_right  # blocked: a hazard
    Ff, Lf, Rf = front > eps_front + hyst, left > eps_left + hyst, right > eps_right + hyst
    if (L and R) or F or (not L and not R and not F and _below(l_d, l_d0, band_l)):
        u1 = 1   # hazard on both sides or in front (situations 3, 4), or back up to l^d_0
    elif not (L and R) and Ff and _above(l_d, l_d0, band_l):
        u1 = -1  # return: the robot moves ahead, so the front must be far
    else:
        u1 = 0
    if (L and not R) or (Rf and not L and _below(psi_d, psi_d0, band_psi)):
        u2 = 1   # hazard on the left (situation 1), or return: ψ grows = the robot moves right
    elif (R and not L) or (Lf and not R and _above(psi_d, psi_d0, band_psi)):
        u2 = -1  # hazard on the right (situation 2), or return: the robot moves left
    else:
        u2 = 0
    return u1, u2


def emergency_stop(ranges: Sequence[float], d_crit_front: float, d_crit_side: float) -> bool:
    """Seed 001 §5.2.3: True while any of the (front, left, right) readings [m] is below its
    critical distance (``d_crit_front`` for the front, ``d_crit_side`` for the sides) [m]."""
    front, left, right = (float(x) for x in ranges)
    return front < d_crit_front or left < d_crit_side or right < d_crit_side


def _crit_problem(values: Mapping[str, float]) -> tuple[str, str] | None:
    """(key, message) if a critical distance is not below its thresholds (seed 001 §5.2.3:
    "a critical distance, which is lower than the thresholds"), else None."""
    for crit, eps in (("d_crit_front", ("eps_front",)), ("d_crit_side", ("eps_left", "eps_right"))):
        for e in eps:
            if not values[crit] < values[e]:
                return crit, (f"{values[crit]:g} m must be below {e} = {values[e]:g} m (seed 001 "
                              "sec. 5.2.3: the critical distance is lower than the thresholds)")
    return None


@dataclass(frozen=True, kw_only=True)
class PSDAvoidanceParams(LPsiParams):
    """The parameters of `PSDAvoidance` (see its docstring)."""

    k1: float = param(0.1, "m/s", "rate of the desired length, seed 001 (4.20)", high=10.0)
    k2: float = param(0.1, "rad/s", "rate of the desired angle, seed 001 (4.20)", high=100.0)
    eps_front: float = param(0.2, "m", "front threshold eps_F, seed 001 (4.21)", high=MAX_RANGE)
    eps_left: float = param(0.17, "m", "left threshold eps_L, seed 001 (4.21)", high=MAX_RANGE)
    eps_right: float = param(0.17, "m", "right threshold eps_R, seed 001 (4.21)", high=MAX_RANGE)
    eps_hyst: float = param(0.03, "m", "threshold hysteresis: 'beyond' in the return clauses of "
                                       "(4.21) means reading > eps + eps_hyst, seed 001 sec. 4.4.1",
                            high=MAX_RANGE, low_inclusive=True)
    d_crit_front: float = param(0.12, "m", "emergency stop: front reading below it -> v = w = 0, "
                                           "seed 001 sec. 5.2.3; below eps_front", high=MAX_RANGE)
    d_crit_side: float = param(0.07, "m", "emergency stop: left or right reading below it -> "
                                          "v = w = 0, seed 001 sec. 5.2.3; below eps_left, "
                                          "eps_right", high=MAX_RANGE)
    band_l: float = param(0.01, "m", "hysteresis half width around l^d_0, seed 001 sec. 4.4.1",
                          high=1.0, low_inclusive=True)
    band_psi: float = param(0.02, "rad", "hysteresis half width around psi^d_0, seed 001 sec. "
                                         "4.4.1", high=1.0, low_inclusive=True)


class PSDAvoidance(LPsiFormation):
    """Seed 001 (4.20)-(4.21) on top of (4.8)-(4.13), with the §5.2.3 emergency stop.

    Args:
        pairs: (follower, leader, l^d_0 [m], ψ^d_0 [rad]) per follower: the initial values.
        motions, robots: as `LPsiFormation`.
        **params: the `PSDAvoidanceParams` fields by name: c, alpha1, alpha2 as
            `LPsiFormation`; k1 [m/s], k2 [rad/s], eps_front, eps_left, eps_right, eps_hyst,
            d_crit_front, d_crit_side, band_l [m], band_psi [rad]: see the module docstring.
    """

    name = "s001_psd_avoid"
    equations = "seed 001 (4.8)-(4.13), (4.20)-(4.21), sec. 5.2.3"
    follow = None  # its law needs the PSD ranges, which follow_v0 does not sense
    needs_ranges = True
    params_type = PSDAvoidanceParams
    p: PSDAvoidanceParams

    def __init__(self, pairs: Sequence[tuple[int, int, float, float]],
                 motions: Mapping[int, LeaderMotion], robots: Sequence[RobotSpec] = (),
                 **params: float):
        super().__init__(pairs, motions, robots, **params)
        problem = _crit_problem(self.params())
        if problem:
            raise ValueError(problem[1])
        self.initial = list(self.pairs)  # (f, j, l^d_0, ψ^d_0)
        self._period = 0.0
        self._l_d: dict[int, float] = {}
        self._psi_d: dict[int, float] = {}

    @classmethod
    def build(cls, table, params, reference, formation, robots, field) -> Self:
        problem = _crit_problem(params)
        if problem:
            raise ConfigError(f"{field}.{problem[0]}", problem[1])
        return super().build(table, params, reference, formation, robots, field)

    # --- Controller interface --------------------------------------------------------
    def reset(self, n_robots: int, dt: float, observation: Observation | None = None) -> None:
        super().reset(n_robots, dt, observation)
        self._period = float(dt)
        self.pairs = list(self.initial)
        self._l_d = {f: l0 for f, _, l0, _ in self.initial}
        self._psi_d = {f: p0 for f, _, _, p0 in self.initial}

    def desired(self, i: int) -> tuple[float, float]:
        """(l^d [m], ψ^d [rad]) follower ``i`` uses at the next sample."""
        return self._l_d[i], self._psi_d[i]

    def compute(self, observation: Observation) -> ControlOutput:
        if self._n is None:
            raise RuntimeError("call reset() before compute()")
        ranges = observation.extras.get("ranges")
        if ranges is None:
            raise ValueError(f"{self.name} needs observation.extras['ranges'] [N, 3] (front, "
                             "left, right) [m]")
        ranges = np.asarray(ranges, dtype=float)
        if ranges.shape != (self._n, 3):
            raise ValueError(f"extras['ranges'] must have shape ({self._n}, 3), got {ranges.shape}")
        # the l–ψ law with the current desired values x^d_k
        self.pairs = [(f, j, self._l_d[f], self._psi_d[f]) for f, j, _, _ in self.initial]
        out = super().compute(observation)
        n = self._n
        info = dict(out.info)
        for key in ("l_d", "psi_d", "u1", "u2", "stop"):
            info[key] = np.zeros(n)
        cmd = np.array(out.cmd, dtype=float)
        T = self._period
        for f, _, l0, p0 in self.initial:
            l_d, psi_d = self._l_d[f], self._psi_d[f]
            front, left, right = ranges[f]
            u1, u2 = switches(front, left, right, l_d, l0, psi_d, p0, self.p.eps_front,
                              self.p.eps_left, self.p.eps_right, self.p.band_l, self.p.band_psi,
                              self.p.eps_hyst)
            stop = emergency_stop(ranges[f], self.p.d_crit_front, self.p.d_crit_side)
            if stop:
                cmd[f] = 0.0
            info["l_d"][f], info["psi_d"][f] = l_d, psi_d
            info["u1"][f], info["u2"][f], info["stop"][f] = u1, u2, float(stop)
            # (4.20), forward Euler; the hysteresis band around the initial values: with no
            # hazard a value inside it (where the return clause is off) is the initial value
            F, L, R = front < self.p.eps_front, left < self.p.eps_left, right < self.p.eps_right
            l_next = l_d + T * self.p.k1 * u1
            if not ((L and R) or F) and not (_above(l_next, l0, self.p.band_l)
                                             or _below(l_next, l0, self.p.band_l)):
                l_next = l0
            psi_next = psi_d + T * self.p.k2 * u2
            if L == R and not (_above(psi_next, p0, self.p.band_psi)
                               or _below(psi_next, p0, self.p.band_psi)):
                psi_next = p0
            self._l_d[f], self._psi_d[f] = l_next, psi_next
        return ControlOutput(cmd=cmd, target=out.target, info=info)

    def feasibility(self):
        """`LPsiFormation.feasibility` for the initial values l^d_0, ψ^d_0 (l^d only grows
        from l^d_0 or returns to it, so l^d > c holds throughout)."""
        current, self.pairs = self.pairs, list(self.initial)
        try:
            report = super().feasibility()
        finally:
            self.pairs = current
        if report is None:
            report = FeasibilityReport("", [])
        for crit, eps in (("d_crit_front", "eps_front"), ("d_crit_side", "eps_left"),
                          ("d_crit_side", "eps_right")):
            report.conditions.append(Condition.check(
                f"{crit} < {eps}", f"seed 001 sec. 5.2.3 {crit}", getattr(self.p, crit), "<",
                getattr(self.p, eps), "m; the critical distance is lower than the thresholds"))
        report.title = (f"seed 001 PSD avoidance on l-psi (k1 = {self.p.k1:g} m/s, k2 = {self.p.k2:g} "
                        f"rad/s, eps F/L/R = {self.p.eps_front:g}/{self.p.eps_left:g}/"
                        f"{self.p.eps_right:g} m); " + report.title)
        return report
