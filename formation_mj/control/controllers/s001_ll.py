"""l–l leader–follower controller of seed 001 §4.3 ([DOK98], input–output linearisation).

Implements seed 001 (4.16)-(4.18). One follower (robot 3 of the paper, index ``follower``
here) keeps the distances l13, l23 [m] of its point P_3 = p_3 + c (cos φ_3, sin φ_3), at the
offset c [m] ahead of its axle, from two leaders 1 and 2 (positions p_k, headings φ_k, speeds
v_k [m/s]); ψ_k3 [rad] is the bearing of P_3 − p_k in leader k's frame and
γ_k = φ_k + ψ_k3 − φ_3 (4.16). The law (4.17) gives l̇_k3 = α_k (l_k3^d − l_k3) (4.18), with
α1, α2 > 0 [1/s] (seed 001 §4.3.2: 1, 1); it needs lengths above c and the follower off the
line through the two leaders (sin(γ1 − γ2) = 0 there). The leader robots are driven by a
`formation_mj.control.leaders` reference; the follower gets both leaders' poses and speeds
through `Observation.known(follower, k)` and ``leaders_of(follower)`` is both leaders (a lost
message from either skips the update). The controller keeps no memory.

Readings and choices (one line each; the argument is on the seed 001 page of the docs,
docs/gen/papers/s001_ll.md):

- ψ_k3 is the signed angle, as in `formation_mj.control.controllers.s001_lpsi`.
- v_3 of (4.17) is computed by Cramer's rule on the same two equations (no division by
  cos γ1; equal wherever cos γ1 ≠ 0, tested); sin(γ1 − γ2) is held at ±1e-6 at the paper's
  own singularity.
- The offset c is not given by seed 001: default 0.1 m, as for l–ψ.

``target``: for the follower, the centre that puts P_3 on the intersection of the circles of
radii l13^d, l23^d around the leaders; for a leader robot, its nominal pose. ``info``: l13,
l23, e_l13, e_l23, sin_g12 = sin(γ1 − γ2).

Table (``[controller]``)::

    name = "s001_ll"
    c = 0.1
    alpha1 = 1.0
    alpha2 = 1.0
    follower = 2
    leaders = [0, 1]              # robots 1 and 2 of the paper
    l_d = [0.3, 0.4]              # l13^d, l23^d [m]
    leader = {kind = "line", v = 0.1}    # or an array, one per leader robot
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from formation_mj.control.controllers.base import (
    IDLE_LEADER,
    ControllerParams,
    ControlOutput,
    FollowPart,
    FollowSetup,
    LeaderRobots,
    Observation,
    checked_poses,
    leader_motions,
    param,
    robot_index,
)
from formation_mj.control.controllers.s001_lpsi import LPsiFormation, follow_lpsi_pairs, offset_point
from formation_mj.control.feasibility import Condition, FeasibilityReport
from formation_mj.control.leaders import LeaderMotion
from formation_mj.errors import ConfigError
from formation_mj.physics.robots import RobotSpec
from formation_mj.validation import check_number

_SIN_MIN = 1e-6


def ll_law(P, phi3, leader1, leader2, l_d, alpha1, alpha2, c) -> tuple[float, float, dict]:
    """(v_3, ω_3, diagnostics) of (4.17) (Cramer form). ``leader_k`` = (x, y, φ, v)."""
    out = {}
    A_B, gam = [], []
    for k, (x, y, ph, v), ld, al in ((1, leader1, l_d[0], alpha1), (2, leader2, l_d[1], alpha2)):
        rx, ry = P[0] - x, P[1] - y
        l = math.hypot(rx, ry)
        beta = math.atan2(ry, rx)
        psi = beta - ph
        gam.append(beta - phi3)
        A_B.append(al * (ld - l) + v * math.cos(psi))
        out[f"l{k}3"], out[f"psi{k}3"] = l, psi
    (A, B), (g1, g2) = A_B, gam
    s12 = math.sin(g1 - g2)
    out["sin_g12"] = s12
    if abs(s12) < _SIN_MIN:
        s12 = math.copysign(_SIN_MIN, s12) if s12 != 0.0 else _SIN_MIN
    w3 = (A * math.cos(g2) - B * math.cos(g1)) / (c * s12)  # (4.17)
    v3 = (B * math.sin(g1) - A * math.sin(g2)) / s12  # Cramer: = (A − c ω_3 sin γ1)/cos γ1
    out["gamma1"], out["gamma2"] = g1, g2
    return v3, w3, out


def ll_law_paper(P, phi3, leader1, leader2, l_d, alpha1, alpha2, c) -> tuple[float, float]:
    """(v_3, ω_3) of (4.17) exactly as printed (for tests)."""
    (x1, y1, ph1, v1), (x2, y2, ph2, v2) = leader1, leader2
    l13 = math.hypot(P[0] - x1, P[1] - y1)
    l23 = math.hypot(P[0] - x2, P[1] - y2)
    b1 = math.atan2(P[1] - y1, P[0] - x1)
    b2 = math.atan2(P[1] - y2, P[0] - x2)
    psi13, psi23 = b1 - ph1, b2 - ph2
    g1, g2 = ph1 + psi13 - phi3, ph2 + psi23 - phi3
    w3 = (alpha1 * (l_d[0] - l13) * math.cos(g2) + v1 * math.cos(psi13) * math.cos(g2)
          - alpha2 * (l_d[1] - l23) * math.cos(g1) - v2 * math.cos(psi23) * math.cos(g1)) / (
        c * math.sin(g1 - g2))
    v3 = (alpha1 * (l_d[0] - l13) + v1 * math.cos(psi13) - c * w3 * math.sin(g1)) / math.cos(g1)
    return v3, w3


def desired_point(p1, p2, l1: float, l2: float, side_point) -> np.ndarray:
    """The intersection of the circles |P − p1| = l1, |P − p2| = l2 on the side of the line
    p1 p2 where ``side_point`` is (the proportional point on the line if they do not meet)."""
    p1, p2, q = (np.asarray(a, dtype=float)[:2] for a in (p1, p2, side_point))
    d_vec = p2 - p1
    d = float(np.hypot(*d_vec))
    if d < 1e-12:
        return p1.copy()
    u = d_vec / d
    nrm = np.array([-u[1], u[0]])
    a = (l1 * l1 - l2 * l2 + d * d) / (2.0 * d)
    h2 = l1 * l1 - a * a
    if h2 < 0.0:
        return p1 + u * (d * l1 / (l1 + l2))
    side = 1.0 if float(np.dot(q - p1, nrm)) >= 0.0 else -1.0
    return p1 + a * u + side * math.sqrt(h2) * nrm


# --- in follow_v0 ---------------------------------------------------------------------------
def _follow_keywords() -> dict[str, Any]:
    # seed 001 (4.19): the second leader 0.4 m to the right of the first, on a parallel line;
    # the follower at l13 = 0.3 m, l23 = 0.4 m from them
    return {"family": "ll", "robot": "burger", "n_followers": 2, "l_d": 0.4,
            "psi_d": -math.pi / 2, "l13_d": 0.3, "l23_d": 0.4,
            "leader": {"kind": "line", "v": 0.1}}


def _follow_parts(env, params: dict[str, Any], field: str) -> list[FollowPart]:
    """follower_0 by l–ψ on the leader (it has one robot ahead), follower k ≥ 1 by an l–l
    controller on robots k − 1 and k, its lengths those of the env's nominal formation
    measured from the offset point."""
    formation = env.formation
    n = formation.n + 1
    everyone = tuple(range(n))
    robots = [env.robot] * n
    c = float(params.get("c", 0.1))
    (l0, psi0), = follow_lpsi_pairs(formation.first[:1], formation.second[:1], c)
    head = {"name": LPsiFormation.name, **params, "leader": IDLE_LEADER,
            "pairs": [{"follower": 1, "leader": 0, "l_d": l0, "psi_d": psi0}]}
    parts: list[FollowPart] = [(LPsiFormation.from_table(head, None, None, robots, field=field),
                                everyone, {1: 1})]
    nominal = formation.nominal((0.0, 0.0, 0.0))  # heading 0: P = place + (c, 0)
    for i in range(1, formation.n):
        point = nominal[i + 1, :2] + (c, 0.0)
        l13, l23 = (float(np.hypot(*(point - nominal[k, :2]))) for k in (i - 1, i))
        table = {"name": LLFormation.name, **params, "leader": IDLE_LEADER, "follower": i + 1,
                 "leaders": [i - 1, i], "l_d": [l13, l23]}
        parts.append((LLFormation.from_table(table, None, None, robots, field=field), everyone,
                      {i + 1: i + 1}))
    return parts


@dataclass(frozen=True, kw_only=True)
class LLParams(ControllerParams):
    """The parameters of `LLFormation` (see its docstring)."""

    c: float = param(0.1, "m", "offset of the controlled point ahead of the axle, seed 001 (4.16)",
                     high=1e3)
    alpha1: float = param(1.0, "1/s", "gain on l13, seed 001 (4.17)-(4.18), §4.3.2", high=1e3)
    alpha2: float = param(1.0, "1/s", "gain on l23, seed 001 (4.17)-(4.18), §4.3.2", high=1e3)


class LLFormation(LeaderRobots):
    """Seed 001 (4.16)-(4.18): one follower on two leaders, leader robots on (v_r(t), ω_r(t)).

    Args:
        follower: the follower's index. leaders: the two leaders' indices (paper: 1, 2).
        l_d: (l13^d, l23^d) [m]. motions: {leader robot: `LeaderMotion`}.
        **params: the `LLParams` fields by name: c: offset c [m], alpha1, alpha2: α1, α2 [1/s].
    """

    name = "s001_ll"
    equations = "seed 001 (4.16)-(4.18)"
    follow = FollowSetup("ll", _follow_keywords, _follow_parts, summary=(
        "follower_0 by l–ψ on the leader (it has one robot ahead), follower k ≥ 1 by an l–l "
        "controller on robots k − 1 and k, its lengths those of the env's nominal formation "
        "measured from the offset point (c = 0.1 m, α1 = α2 = 1 1/s)"))
    params_type = LLParams
    p: LLParams
    TABLE_KEYS = ("leader", "follower", "leaders", "l_d")

    def __init__(self, follower: int, leaders: Sequence[int], l_d: Sequence[float],
                 motions: Mapping[int, LeaderMotion], robots: Sequence[RobotSpec] = (),
                 **params: float):
        self.follower = int(follower)
        self.leaders = tuple(int(j) for j in leaders)
        self.l_d = tuple(float(x) for x in l_d)
        self.motions = dict(motions)
        self.robots = list(robots)
        self.set_params(params)
        self._n = None
        self._pose0 = None

    @classmethod
    def build(cls, table, params, reference, formation, robots, field) -> Self:
        n = len(robots)
        if n < 3:
            raise ConfigError(field, f"the l-l controller needs at least 3 robots, got {n}")
        for key in ("follower", "leaders", "l_d"):
            if key not in table:
                raise ConfigError(f"{field}.{key}", "missing required key")
        f = robot_index(f"{field}.follower", table["follower"], n)
        raw = table["leaders"]
        if not isinstance(raw, list) or len(raw) != 2:
            raise ConfigError(f"{field}.leaders", f"expected two robot indices, got {raw!r}")
        leaders = [robot_index(f"{field}.leaders[{k}]", v, n) for k, v in enumerate(raw)]
        if leaders[0] == leaders[1] or f in leaders:
            raise ConfigError(f"{field}.leaders", f"need two distinct leaders other than the "
                                                  f"follower {f}, got {leaders}")
        raw = table["l_d"]
        if not isinstance(raw, list) or len(raw) != 2:
            raise ConfigError(f"{field}.l_d", f"expected [l13_d, l23_d] [m], got {raw!r}")
        l_d = []
        for k, v in enumerate(raw):
            x = check_number(f"{field}.l_d[{k}]", v, 0.0, 1e3, low_inclusive=False)
            if x <= params["c"]:
                raise ConfigError(f"{field}.l_d[{k}]", f"{x:g} m must exceed the offset c = "
                                                       f"{params['c']:g} m (seed 001 §4.3.1)")
            l_d.append(x)
        roots = [i for i in range(n) if i != f]
        motions = leader_motions(table, field, roots)
        return cls(f, leaders, l_d, motions, robots, **params)

    # --- Controller interface --------------------------------------------------------
    def leaders_of(self, i: int) -> tuple[int, ...]:
        return self.leaders if int(i) == self.follower else ()

    def reset(self, n_robots: int, dt: float, observation: Observation | None = None) -> None:
        n = int(n_robots)
        if max(self.follower, *self.leaders, *self.motions) >= n:
            raise ValueError(f"robot indices exceed {n} robots")
        self._reset_leaders(n, observation)

    def compute(self, observation: Observation) -> ControlOutput:
        poses = checked_poses(observation, self._n)
        n, c, f = len(poses), self.p.c, self.follower
        cmd, target = self._leader_rows(float(observation.t), poses)  # leaders: (v_r(t), ω_r(t))
        info = {k: np.zeros(n) for k in ("l13", "l23", "e_l13", "e_l23", "sin_g12")}
        k1, k2 = (np.asarray(observation.known(f, j), dtype=float) for j in self.leaders)
        own = poses[f]
        P = offset_point(own, c)
        v3, w3, d = ll_law(P, float(own[2]), k1[:4], k2[:4], self.l_d, self.p.alpha1, self.p.alpha2, c)
        cmd[f] = v3, w3
        Pd = desired_point(k1, k2, self.l_d[0], self.l_d[1], P)
        target[f] = Pd - c * np.array([math.cos(own[2]), math.sin(own[2])])
        info["l13"][f], info["l23"][f] = d["l13"], d["l23"]
        info["e_l13"][f], info["e_l23"][f] = self.l_d[0] - d["l13"], self.l_d[1] - d["l23"]
        info["sin_g12"][f] = d["sin_g12"]
        return ControlOutput(cmd=cmd, target=target, info=info)

    # --- theory ----------------------------------------------------------------------
    def feasibility(self) -> FeasibilityReport:
        """α1, α2 > 0, l^d > c, Theorem 4's straight parallel leaders (ω = 0, equal speeds;
        equal initial headings once ``reset`` has seen the poses) and, with the initial
        poses, that the desired triangle exists off the leaders' line."""
        l13, l23 = self.l_d
        conds = [Condition.check("alpha1 > 0", "seed 001 (4.18) alpha1", self.p.alpha1, ">", 0.0, "1/s"),
                 Condition.check("alpha2 > 0", "seed 001 (4.18) alpha2", self.p.alpha2, ">", 0.0, "1/s"),
                 Condition.check("min(l13_d, l23_d) > c", "seed 001 §4.3.1 l > c", min(l13, l23),
                                 ">", self.p.c, "m")]
        m1, m2 = (self.motions[j] for j in self.leaders)
        w_sup = max(m1.omega_sup(), m2.omega_sup())
        conds.append(Condition.check(
            "leaders on straight lines: sup |omega_1|, |omega_2| = 0", "seed 001 Theorem 4 omega",
            w_sup, "<=", 0.0, "rad/s; Theorem 4 covers straight parallel motion only"))
        dv = max(abs(a[2] - b[2]) for a, b in zip(m1.constant_pieces(), m2.constant_pieces())) \
            if len(m1.segments) == len(m2.segments) else math.inf
        conds.append(Condition.check("equal leader speeds v_1 = v_2 = K", "seed 001 Theorem 4 v",
                                     dv, "<=", 1e-12, "m/s; max |v_1 - v_2| over the segments"))
        if self._pose0 is not None:
            p1, p2 = self._pose0[self.leaders[0]], self._pose0[self.leaders[1]]
            dphi = abs(math.remainder(p1[2] - p2[2], 2 * math.pi))
            conds.append(Condition.check("equal initial leader headings phi_10 = phi_20",
                                         "seed 001 Theorem 4 phi0", dphi, "<=", 1e-9, "rad"))
            d = math.hypot(p2[0] - p1[0], p2[1] - p1[1])
            conds.append(Condition.check(
                "desired triangle exists off the leaders' line: |l13_d - l23_d| < d12 < l13_d + l23_d",
                "seed 001 §4.3.1 triangle", max(abs(l13 - l23) - d, d - (l13 + l23)), "<", 0.0,
                f"m; leader distance d12 = {d:.4g} m (assumes the leaders keep it)"))
        title = (f"seed 001 l-l (c = {self.p.c:g} m, alpha1 = {self.p.alpha1:g} 1/s, alpha2 = "
                 f"{self.p.alpha2:g} 1/s, follower {self.follower}, leaders {list(self.leaders)}, "
                 f"l_d = {list(self.l_d)} m)")
        return FeasibilityReport(title, conds)
