"""PSD collision avoidance on top of the l–ψ controller, seed 001 §4.4 (4.20)-(4.21), with
the hysteresis of §4.4.1 and the emergency stop of §5.2.3.

Each follower i runs the l–ψ law of seed 001 (4.8)-(4.13) (`LPsiFormation`, unchanged) with
TIME-VARYING desired values l^d_1i(t) [m], ψ^d_1i(t) [rad] that evolve from the robot's three
range (PSD) readings PSD_F, PSD_L, PSD_R [m] (front, left, right; 0.8 m = nothing seen):

    l̇^d_1i = k1 u1,   ψ̇^d_1i = k2 u2,   l^d_1i(0) = l^d_1i0,  ψ^d_1i(0) = ψ^d_1i0     (4.20)

with k1 [m/s], k2 [rad/s]. Write F, L, R for "blocked" (PSD_F < ε_F, PSD_L < ε_L,
PSD_R < ε_R, thresholds ε [m]), Ff, Lf, Rf for "far" (PSD > ε + h_ε, the threshold hysteresis
h_ε [m]; h_ε = 0: "beyond the threshold" of the seed), x^d ≷ x^d_0 ± h for a comparison with
the initial value outside the band h (h_l [m], h_ψ [rad]). Then

    u1 = +1  if (L and R) or F                                 (situations 3 and 4)
             or (¬L and ¬R and ¬F and l^d < l^d_0 − h_l)       (return from below)
         −1  if ¬(L and R) and Ff and l^d > l^d_0 + h_l        (return)
          0  else                                                                    (4.21)
    u2 = +1  if (L and ¬R)                                     (situation 1)
             or (Rf and ¬L and ψ^d < ψ^d_0 − h_ψ)              (return)
         −1  if (R and ¬L)                                     (situation 2)
             or (Lf and ¬R and ψ^d > ψ^d_0 + h_ψ)              (return)
          0  else

ψ is the l–ψ controller's bearing, counter-clockwise from the leader's heading (150° =
behind-left, 210° = behind-right), so raising ψ^d moves a follower behind its leader to the
RIGHT, lowering it to the LEFT: away from an obstacle on the left (u2 = +1) or on the right
(u2 = −1), the paper's first two situations; the third (both sides blocked) and the fourth
(front blocked) raise l^d (the robot drops back). "If the hazard from an obstacle is gone, the
desired values are forced to reach the initial values": the return clauses. The +1 and −1
cases of each u are disjoint, so the law is well defined.

How the extraction of the seed is read (it garbled (4.20)-(4.21)):

- (4.20) prints ``l^d_1i = k1 u1`` next to ``ψ̇^d_1i = k2 u2`` and initial conditions for both:
  read as l̇^d_1i = k1 u1. An initial condition only makes sense for an ODE; l^d = k1 u1 would
  make l^d ∈ {−k1, 0, k1}, a length that is zero or negative whenever u1 ≤ 0, and the text
  says the desired length "is increased" and is "forced to reach" its initial value, i.e. it
  moves in time. Integrated with forward Euler over the controller period T (the ``dt`` given
  to ``reset``, 1/controller_rate): x^d_{k+1} = x^d_k + T k u_k; the command at sample k uses
  x^d_k, so x^d(0) = x^d_0 exactly.
- u1 as printed: +1 if (PSD_L < ε_L and PSD_R < ε_R) or PSD_F < ε_F or (all three beyond
  their thresholds and l^d < l^d_0); −1 if (PSD_L > ε_L OR PSD_R > ε_R) and PSD_F > ε_F and
  l^d > l^d_0, i.e. "not both sides blocked": with one side blocked the angle (u2) does the
  avoiding while the length returns.
- u2: the printed array has four rows. Its second row, ``−1 if (PSD_L > ε_L and PSD_R > ε_R
  and ψ^d < ψ^d_0)``, repeats the +1 case's second clause word for word (stray
  ``\\end{pmatrix}`` included) and would contradict it: an extraction duplicate, dropped.
  The last −1 clause prints ``(PSD_L > ε_L and PSD_R < ε_R and ψ^d > l^d_0)``: it compares
  an angle with a length and is a subset of the first −1 clause; by symmetry with the +1 case
  and the text it is the return clause (PSD_L > ε_L and PSD_R > ε_R and ψ^d > ψ^d_0).
  So, as printed: u2 = +1 if (L and ¬R) or (¬L and ¬R and ψ^d < ψ^d_0); −1 if (¬L and R)
  or (¬L and ¬R and ψ^d > ψ^d_0). u2 does not look at PSD_F (as printed).

Hysteresis (§4.4.1: "the initial values are only reached if ... exactly the same as the
initial ones. For practical purposes a hysteresis is applied to this controller in order to
avoid consistently changing in the desired values"). The seed does not say which; two bands:

- Around the initial values: the return clauses compare with l^d_0 ± h_l, ψ^d_0 ± h_ψ, and
  when no hazard clause acts (u1: not (L and R) and not F; u2: L = R) a value inside the band
  is set to the initial value itself. So after an obstacle the desired values come back to
  l^d_0, ψ^d_0 exactly and stay there, with no ±1 flipping around them. (With a constant
  Euler step the return lands on x^d_0 + m k T anyway; the band makes it exact whatever the
  rounding or the step.)
- On the thresholds, h_ε: a hazard starts below ε, but a return clause waits until the sensor
  on the side the robot then moves to reads above ε + h_ε (the other side must merely not be
  blocked). Between ε and ε + h_ε the desired values hold, so a follower that has moved away
  from a wall stays there rather than drifting straight back into it; measured on
  s001_avoid_wall (kinematic): 0.083 m of body clearance to the wall with h_ε = 0.03 m, 0.058 m
  with h_ε = 0. With h_ε = 0 and zero bands the law is (4.21) as printed, except that a
  return moving the robot toward one side does not ask the other side to be beyond its
  threshold, only not blocked. Without that (both sides "far", as printed, with h_ε > 0) a
  follower whose neighbour reads between ε and ε + h_ε after the wall never returns
  (measured on MuJoCo: ψ^d_13 stuck at 197°).

Emergency stop (§5.2.3: "If the measured distance is below a critical distance, which is lower
than the thresholds defined in Section 4.4.1, the robot is forced to stop"): a follower whose
front reading is below d_crit_front [m] or a side reading below d_crit_side [m] gets the
command (0, 0) at that sample (the l–ψ command otherwise); (4.20) keeps running meanwhile, so a
blocked front keeps raising l^d and the robot starts again with a larger length once the gap
has opened. d_crit_front < ε_F and d_crit_side < ε_L, ε_R are enforced. Two critical
distances rather than one, because stopping helps only against what the robot drives into: two
followers side by side that both stop stay stopped forever, and so does one stopped beside a
wall (measured on MuJoCo with d_crit = 0.12 m on all three sensors: both followers of
s001_avoid_wall stop at t = 28.7 s for good, while (4.20) keeps winding their ψ^d). So
d_crit_side is set near contact; with d_crit_side = d_crit_front the stop is the seed's
single critical distance.

Thresholds and gains are not given by seed 001 (the EyeBot PSD values are not printed); the
defaults fit the TurtleBot3 Burger of this project: range sites 0.04 m ahead of the axle and
0.07 m to the sides, body radius 0.125 m; the kinematic backend casts rays against the other
robots' body circles, MuJoCo against their geoms (a 0.138 m chassis box), so MuJoCo reads a
neighbour up to 0.05 m farther away:

- ε_L = ε_R = 0.17 m and h_ε = 0.03 m: ε + h_ε = 0.20 m stays below the 0.209 m (kinematic;
  0.261 m on MuJoCo) a side sensor reads of the other follower in the (4.22) formation
  (l^d = 0.4 m, ψ^d = 150°/210°, centres 0.4 m apart), so the nominal formation is "far" on
  both sides and is not disturbed. A side reading of 0.17 m is 0.115 m between the body circle
  and a wall.
- ε_F = 0.2 m (far: 0.23 m): below the 0.235 m (MuJoCo 0.259 m) a follower at l = 0.3 m,
  ψ = 180° reads of its leader ((5.5)), so only a robot closer than that raises l^d. A 0.2 m
  front reading is 0.365 m between centres, 0.115 m above the 0.25 m collision distance (sum of
  the body radii).
- d_crit_front = 0.12 m: a centre distance of 0.285 m (kinematic: the stop is instantaneous),
  0.035 m above the collision distance. d_crit_side = 0.07 m: 0.015 m between body circles.
- k1 = 0.1 m/s, k2 = 0.1 rad/s: the l–ψ loop (α2 = 0.5 1/s, a 2 s time constant) follows a
  ramp of ψ^d k2/α2 = 0.2 rad behind, and whatever ψ^d has run ahead when the reading clears
  is overshoot that swings the follower back toward the wall: s001_avoid_wall (kinematic)
  keeps 0.083 m of body clearance with k2 = 0.1, 0.043 / 0.031 / 0.024 m with k2 = 0.15 /
  0.3 / 0.5 rad/s (measured). At l = 0.4 m, k2 = 0.1 rad/s moves a follower sideways at up to
  0.04 m/s, enough for a wall closing in at 8.5° at 0.1 m/s.
- h_l = 0.01 m, h_ψ = 0.02 rad (1.15°): wider than one Euler step (k1 T = 0.001 m,
  k2 T = 0.001 rad at 100 Hz; 0.005 at 20 Hz), so a return step always lands in the band.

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

``info`` adds, per robot: l_d [m], psi_d [rad] (the desired values used at this sample; 0 for
leader robots), u1, u2 (the switches of (4.21) at this sample) and stop (1 while the emergency
stop holds the robot). ``target`` is `LPsiFormation`'s with the current l^d, ψ^d, so a run's
position error measures how well a follower tracks its moving desired place. Leader robots
have no avoidance: they drive (v_r(t), ω_r(t)).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from formation_mj.control.controllers.base import ControlOutput, Observation, Param
from formation_mj.control.controllers.s001_lpsi import LPsiFormation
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


class PSDAvoidance(LPsiFormation):
    """Seed 001 (4.20)-(4.21) on top of (4.8)-(4.13), with the §5.2.3 emergency stop.

    Args:
        pairs: (follower, leader, l^d_0 [m], ψ^d_0 [rad]) per follower: the initial values.
        motions, robots: as `LPsiFormation`.
        **params: the `PARAMS` by name: c, alpha1, alpha2 as `LPsiFormation`; k1 [m/s],
            k2 [rad/s], eps_front, eps_left, eps_right, eps_hyst, d_crit_front, d_crit_side,
            band_l [m], band_psi [rad]: see the module docstring.
    """

    name = "s001_psd_avoid"
    equations = "seed 001 (4.8)-(4.13), (4.20)-(4.21), sec. 5.2.3"
    follow = None  # its law needs the PSD ranges, which follow_v0 does not sense
    needs_ranges = True
    PARAMS = {
        **LPsiFormation.PARAMS,
        "k1": Param(0.1, "m/s", "rate of the desired length, seed 001 (4.20)", high=10.0),
        "k2": Param(0.1, "rad/s", "rate of the desired angle, seed 001 (4.20)", high=100.0),
        "eps_front": Param(0.2, "m", "front threshold eps_F, seed 001 (4.21)", high=MAX_RANGE),
        "eps_left": Param(0.17, "m", "left threshold eps_L, seed 001 (4.21)", high=MAX_RANGE),
        "eps_right": Param(0.17, "m", "right threshold eps_R, seed 001 (4.21)", high=MAX_RANGE),
        "eps_hyst": Param(0.03, "m", "threshold hysteresis: 'beyond' in the return clauses of "
                                     "(4.21) means reading > eps + eps_hyst, seed 001 sec. 4.4.1",
                          high=MAX_RANGE, low_inclusive=True),
        "d_crit_front": Param(0.12, "m", "emergency stop: front reading below it -> v = w = 0, "
                                         "seed 001 sec. 5.2.3; below eps_front", high=MAX_RANGE),
        "d_crit_side": Param(0.07, "m", "emergency stop: left or right reading below it -> "
                                        "v = w = 0, seed 001 sec. 5.2.3; below eps_left, "
                                        "eps_right", high=MAX_RANGE),
        "band_l": Param(0.01, "m", "hysteresis half width around l^d_0, seed 001 sec. 4.4.1",
                        high=1.0, low_inclusive=True),
        "band_psi": Param(0.02, "rad", "hysteresis half width around psi^d_0, seed 001 sec. "
                                       "4.4.1", high=1.0, low_inclusive=True),
    }

    def __init__(self, pairs: Sequence[tuple[int, int, float, float]],
                 motions: Mapping[int, LeaderMotion], robots: Sequence[RobotSpec] = (),
                 **params: float):
        super().__init__(pairs, motions, robots, **params)
        problem = _crit_problem(self.params())
        if problem:
            raise ValueError(problem[1])
        self.initial = [tuple(p) for p in self.pairs]  # (f, j, l^d_0, ψ^d_0)
        self._period = 0.0
        self._l_d: dict[int, float] = {}
        self._psi_d: dict[int, float] = {}

    @classmethod
    def build(cls, table, params, reference, formation, robots, field) -> PSDAvoidance:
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
            u1, u2 = switches(front, left, right, l_d, l0, psi_d, p0, self.eps_front,
                              self.eps_left, self.eps_right, self.band_l, self.band_psi,
                              self.eps_hyst)
            stop = emergency_stop(ranges[f], self.d_crit_front, self.d_crit_side)
            if stop:
                cmd[f] = 0.0
            info["l_d"][f], info["psi_d"][f] = l_d, psi_d
            info["u1"][f], info["u2"][f], info["stop"][f] = u1, u2, float(stop)
            # (4.20), forward Euler; the hysteresis band around the initial values: with no
            # hazard a value inside it (where the return clause is off) is the initial value
            F, L, R = front < self.eps_front, left < self.eps_left, right < self.eps_right
            l_next = l_d + T * self.k1 * u1
            if not ((L and R) or F) and not (_above(l_next, l0, self.band_l)
                                             or _below(l_next, l0, self.band_l)):
                l_next = l0
            psi_next = psi_d + T * self.k2 * u2
            if L == R and not (_above(psi_next, p0, self.band_psi)
                               or _below(psi_next, p0, self.band_psi)):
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
                f"{crit} < {eps}", f"seed 001 sec. 5.2.3 {crit}", getattr(self, crit), "<",
                getattr(self, eps), "m; the critical distance is lower than the thresholds"))
        report.title = (f"seed 001 PSD avoidance on l-psi (k1 = {self.k1:g} m/s, k2 = {self.k2:g} "
                        f"rad/s, eps F/L/R = {self.eps_front:g}/{self.eps_left:g}/"
                        f"{self.eps_right:g} m); " + report.title)
        return report
