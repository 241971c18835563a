"""l–ψ leader–follower controller of seed 001 §4.2 ([DOK98], input–output linearisation).

Implements seed 001 (4.8)-(4.13). A follower i keeps the distance l [m] and the bearing ψ
[rad] of its point P_i = p_i + c (cos φ_i, sin φ_i), the offset c [m] AHEAD of its axle, as
seen from its leader j (position p_j, heading φ_j, inputs v_j [m/s], ω_j [rad/s]); ψ is
counter-clockwise from the leader's heading (4.12)-(4.13), γ = φ_j + ψ − φ_i (4.8). The law
(4.9)-(4.10), with gains α1, α2 > 0 [1/s] (seed 001 §4.2.2: 0.5, 0.5), gives the closed loop
l̇ = α1 (l^d − l), ψ̇ = α2 (ψ^d − ψ) (4.11); it requires l > c. Robots that are nobody's
follower are leader robots driven by a `formation_mj.control.leaders` reference (v_r, ω_r).
The followers get the leader's pose and inputs through `Observation.known(i, j)`;
``leaders_of(i)`` is (j,), so a lost message skips the update (§4.2.2).

Readings the extraction forced (one line each; the argument and the numbers are on the seed
001 page of the docs, docs/gen/papers/s001_lpsi.md):

- ψ of (4.12) is printed as an arccos; read as the SIGNED angle (atan2, in [0, 2π)), which
  (4.8) is the kinematics of and which holds ψ^d = 210°.
- ψ^d − ψ is wrapped to (−π, π].
- (4.9)-(4.10) are evaluated multiplied out, without the division by cos γ (equal wherever
  cos γ ≠ 0, tested).
- Theorem 2's β1 of (4.14) is read from the steady state of (4.9) as printed, with
  (K2 l − K1 sin ψ^d); the runs settle on the "+" branch where the paper prints "−".
- The offset c is not given by seed 001: default 0.1 m.

``target``: for a follower, the centre that puts P_i on its desired place P_i^d with its
current heading; for a leader robot, its nominal pose. ``info``: l, psi [rad, in [0, 2π)],
e_l, e_psi, gamma (0 for leader robots).

Table (``[controller]``)::

    name = "s001_lpsi"
    c = 0.1                       # m
    alpha1 = 0.5                  # 1/s
    alpha2 = 0.5                  # 1/s
    leader = {kind = "unicycle", v = 0.1, omega = 0.1}   # or an array, one per leader robot
    pairs = [{follower = 1, leader = 0, l_d = 0.3, psi_d_deg = 210.0},
             {follower = 2, leader = 0, l_d = 0.3, psi_d_deg = 150.0}]

Robot indices are 0-based scenario order. ψ^d is given in DEGREES (``psi_d_deg``) or in
radians (``psi_d``), exactly one of them. A follower may itself lead another pair (chains);
every chain must end at a leader robot.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Self

import numpy as np

from formation_mj.control.controllers.base import (
    IDLE_LEADER,
    ControllerParams,
    ControlOutput,
    FollowPart,
    FollowSetup,
    LeaderRobots,
    Observation,
    check_chains,
    checked_poses,
    follower_pair,
    leader_motions,
    param,
)
from formation_mj.control.feasibility import Condition, FeasibilityReport
from formation_mj.control.leaders import LeaderMotion
from formation_mj.errors import ConfigError
from formation_mj.maths import wrap_angle
from formation_mj.physics.robots import RobotSpec
from formation_mj.validation import check_keys, check_number

_TWO_PI = 2.0 * math.pi
PAIR_KEYS = ("follower", "leader", "l_d", "psi_d_deg", "psi_d")


def offset_point(pose: np.ndarray, c: float) -> np.ndarray:
    """P = p + c (cos φ, sin φ) [m] for poses [..., 3]."""
    return pose[..., :2] + c * np.stack([np.cos(pose[..., 2]), np.sin(pose[..., 2])], axis=-1)


def l_psi(leader_pose, follower_pose, c: float) -> tuple[float, float]:
    """(l [m], ψ [rad] in [0, 2π)) of seed 001 (4.12)-(4.13), ψ signed (see the docstring)."""
    r = offset_point(np.asarray(follower_pose, dtype=float), c) - np.asarray(leader_pose[:2], dtype=float)
    ph = float(leader_pose[2])
    local_x = math.cos(ph) * r[0] + math.sin(ph) * r[1]
    local_y = -math.sin(ph) * r[0] + math.cos(ph) * r[1]
    return math.hypot(r[0], r[1]), math.atan2(local_y, local_x) % _TWO_PI


def lpsi_law(l, psi, gamma, v_j, w_j, l_d, psi_d, alpha1, alpha2, c) -> tuple[float, float]:
    """(v_i, ω_i) of (4.9)-(4.10) in the form without the 1/cos γ (see the docstring)."""
    a = alpha1 * (l_d - l)
    b = alpha2 * float(wrap_angle(psi_d - psi))
    p = a + v_j * math.cos(psi)
    q = b * l + l * w_j - v_j * math.sin(psi)
    cg, sg = math.cos(gamma), math.sin(gamma)
    return p * cg - q * sg, (p * sg + q * cg) / c


def lpsi_law_paper(l, psi, gamma, v_j, w_j, l_d, psi_d, alpha1, alpha2, c) -> tuple[float, float]:
    """(v_i, ω_i) of (4.9)-(4.10) exactly as printed (singular at cos γ = 0; for tests)."""
    rho = (alpha1 * (l_d - l) + v_j * math.cos(psi)) / math.cos(gamma)  # (4.10)
    w = math.cos(gamma) / c * (alpha2 * l * float(wrap_angle(psi_d - psi)) - v_j * math.sin(psi)
                               + l * w_j + rho * math.sin(gamma))  # (4.9)
    return rho - c * w * math.tan(gamma), w


def theorem2(K1: float, K2: float, l_d: float, psi_d: float, c: float) -> tuple[float, float]:
    """(β1 [rad/s], β2 [rad]) of seed 001 (4.14) for a leader on v = K1, ω = K2, in the
    reading consistent with (4.9) (see the docstring)."""
    A = K2 * l_d - K1 * math.sin(psi_d)
    B = K1 * math.cos(psi_d)
    return math.hypot(A, B) / c, math.atan2(B, A)


# --- in follow_v0 ---------------------------------------------------------------------------
def follow_lpsi_pairs(l_d, psi_d, c: float) -> list[tuple[float, float]]:
    """follow_v0's l–ψ places (axle centre at l, ψ from the followed robot's axle) in the terms
    of seed 001 (4.12)-(4.13), which place the point P = p + c (cos φ, sin φ) ahead of the
    follower's axle: with the follower's heading equal to its leader's (the steady state on
    a straight path) P lies at l (cos ψ, sin ψ) + (c, 0) in the leader's frame, so l' = ‖that‖
    [m], ψ' = its angle [rad]."""
    out = []
    for l, psi in zip(l_d, psi_d):
        x, y = l * np.cos(psi) + c, l * np.sin(psi)
        out.append((float(np.hypot(x, y)), float(np.arctan2(y, x))))
    return out


def _follow_keywords() -> dict[str, Any]:
    # seed 001 (4.15): two followers on the leader at l = 0.3 m, ψ = 210° and 150° (here axle
    # to axle; the policy moves them to the controller's offset point), leader on a circle
    return {"family": "lpsi", "robot": "burger", "n_followers": 2, "follows": [0, 0],
            "l_d": 0.3, "psi_d": [math.radians(210.0), math.radians(150.0)],
            "leader": {"kind": "unicycle", "v": 0.1, "omega": 0.1}}


def _follow_parts(env, params: dict[str, Any], field: str) -> list[FollowPart]:
    """One l–ψ controller for every follower, its pairs the env's places moved to the offset
    point (`follow_lpsi_pairs`)."""
    formation = env.formation
    n = formation.n + 1
    c = float(params.get("c", 0.1))
    pairs = [{"follower": i + 1, "leader": int(j), "l_d": l, "psi_d": psi}
             for i, (j, (l, psi)) in enumerate(zip(formation.follows, follow_lpsi_pairs(
                 formation.first, formation.second, c)))]
    table = {"name": LPsiFormation.name, **params, "leader": IDLE_LEADER, "pairs": pairs}
    controller = LPsiFormation.from_table(table, None, None, [env.robot] * n, field=field)
    return [(controller, tuple(range(n)), {i + 1: i + 1 for i in range(formation.n)})]


@dataclass(frozen=True, kw_only=True)
class LPsiParams(ControllerParams):
    """The parameters of `LPsiFormation` (see its docstring)."""

    c: float = param(0.1, "m", "offset of the controlled point ahead of the axle, seed 001 (4.8), "
                               "(4.12)", high=1e3)
    alpha1: float = param(0.5, "1/s", "distance gain, seed 001 (4.10)-(4.11), §4.2.2", high=1e3,
                          search=(0.05, 20.0))
    alpha2: float = param(0.5, "1/s", "bearing gain, seed 001 (4.9), (4.11), §4.2.2", high=1e3,
                          search=(0.05, 20.0))


class LPsiFormation(LeaderRobots):
    """Seed 001 (4.8)-(4.13): followers on l–ψ pairs, leader robots on (v_r(t), ω_r(t)).

    Args:
        pairs: (follower, leader, l^d [m], ψ^d [rad]) per follower.
        motions: {leader robot index: its `LeaderMotion`}.
        robots: the robots' specs.
        **params: the `LPsiParams` fields by name: c: offset c [m], alpha1, alpha2: α1, α2
            [1/s] of (4.10)-(4.11).
    """

    name = "s001_lpsi"
    equations = "seed 001 (4.8)-(4.14)"
    follow: ClassVar[FollowSetup | None] = FollowSetup(
        "lpsi", _follow_keywords, _follow_parts, on_observations=True, summary=(
        "one l–ψ controller for every follower, its pairs the env's places moved to the offset "
        "point (`follow_lpsi_pairs`; c = 0.1 m, α1 = α2 = 0.5 1/s by default)"))
    params_type = LPsiParams
    p: LPsiParams
    TABLE_KEYS = ("leader", "pairs")

    def __init__(self, pairs: Sequence[tuple[int, int, float, float]],
                 motions: Mapping[int, LeaderMotion], robots: Sequence[RobotSpec] = (),
                 **params: float):
        self.pairs = [(int(f), int(j), float(l_d), float(p_d)) for f, j, l_d, p_d in pairs]
        self.motions = dict(motions)
        self.robots = list(robots)
        self.set_params(params)
        self._leader = {f: j for f, j, _, _ in self.pairs}
        self._n = None
        self._pose0 = None

    @classmethod
    def build(cls, table, params, reference, formation, robots, field) -> Self:
        n = len(robots)
        raw = table.get("pairs")
        if not isinstance(raw, list) or not raw or not all(isinstance(p, dict) for p in raw):
            raise ConfigError(f"{field}.pairs", "expected a non-empty array of tables {follower, "
                                                "leader, l_d, psi_d_deg (or psi_d)}")
        pairs: list[tuple[int, int, float, float]] = []
        followers: dict[int, int] = {}
        for k, p in enumerate(raw):
            where = f"{field}.pairs[{k}]"
            check_keys(where, p, PAIR_KEYS)
            f, j = follower_pair(where, p, ("follower", "leader", "l_d"), n, followers)
            l_d = check_number(f"{where}.l_d", p["l_d"], 0.0, 1e3, low_inclusive=False)
            if l_d <= params["c"]:
                raise ConfigError(f"{where}.l_d", f"{l_d:g} m must exceed the offset c = "
                                                  f"{params['c']:g} m (seed 001 (4.8): l > c)")
            if ("psi_d_deg" in p) == ("psi_d" in p):
                raise ConfigError(f"{where}.psi_d_deg", "give exactly one of psi_d_deg (degrees) "
                                                        "or psi_d (radians)")
            if "psi_d_deg" in p:
                psi_d = math.radians(check_number(f"{where}.psi_d_deg", p["psi_d_deg"], -720.0, 720.0))
            else:
                psi_d = check_number(f"{where}.psi_d", p["psi_d"], -4 * math.pi, 4 * math.pi)
            followers[f] = j
            pairs.append((f, j, l_d, psi_d))
        check_chains(f"{field}.pairs", followers)  # every chain must end at a leader robot
        roots = [i for i in range(n) if i not in followers]
        motions = leader_motions(table, field, roots)
        return cls(pairs, motions, robots, **params)

    # --- Controller interface --------------------------------------------------------
    def leaders_of(self, i: int) -> tuple[int, ...]:
        j = self._leader.get(int(i))
        return () if j is None else (j,)

    def reset(self, n_robots: int, dt: float, observation: Observation | None = None) -> None:
        n = int(n_robots)
        used = set(self._leader) | set(self._leader.values()) | set(self.motions)
        if used and max(used) >= n:
            raise ValueError(f"robot index {max(used)} for {n} robots")
        missing = [i for i in range(n) if i not in self._leader and i not in self.motions]
        if missing:
            raise ValueError(f"robots {missing} are neither followers nor driven leaders")
        self._reset_leaders(n, observation)

    def compute(self, observation: Observation) -> ControlOutput:
        poses = checked_poses(observation, self._n)
        n, c = len(poses), self.p.c
        cmd, target = self._leader_rows(float(observation.t), poses)  # leaders: (v_r(t), ω_r(t))
        info = {k: np.zeros(n) for k in ("l", "psi", "e_l", "e_psi", "gamma")}
        for f, j, l_d, psi_d in self.pairs:
            xj, yj, phj, vj, wj = (float(x) for x in observation.known(f, j))
            own = poses[f]
            l, psi = l_psi((xj, yj, phj), own, c)
            gamma = phj + psi - own[2]
            cmd[f] = lpsi_law(l, psi, gamma, vj, wj, l_d, psi_d, self.p.alpha1, self.p.alpha2, c)
            place = np.array([xj, yj]) + l_d * np.array([math.cos(phj + psi_d), math.sin(phj + psi_d)])
            target[f] = place - c * np.array([math.cos(own[2]), math.sin(own[2])])
            info["l"][f], info["psi"][f] = l, psi
            info["e_l"][f], info["e_psi"][f] = l_d - l, float(wrap_angle(psi_d - psi))
            info["gamma"][f] = float(wrap_angle(gamma))
        return ControlOutput(cmd=cmd, target=target, info=info)

    # --- theory ----------------------------------------------------------------------
    def steady_heading_offsets(self, K1: float, K2: float, l_d: float, psi_d: float) -> tuple[float, ...]:
        """φ_i − φ_j [rad, wrapped] at the follower's steady states for a leader on v = K1,
        ω = K2 ≠ 0 (Theorem 2, both branches of the arccos; () if |K2/β1| > 1: none)."""
        b1, b2 = theorem2(K1, K2, l_d, psi_d, self.p.c)
        if not abs(K2) <= b1:
            return ()
        a = math.acos(K2 / b1)
        return tuple(float(wrap_angle(psi_d - b2 + s * a)) for s in (-1.0, 1.0))

    def feasibility(self) -> FeasibilityReport:
        """α1, α2 > 0, l^d > c (4.8), and for each pair led by a leader robot and each
        constant piece (K1, K2 ≠ 0) of its motion, Theorem 2's |K2/β1| ≤ 1 (4.14) with the
        follower's steady heading offsets in the note (a straight piece, K2 = 0, is Theorem 3:
        no condition)."""
        conds = [Condition.check("alpha1 > 0", "seed 001 (4.11) alpha1", self.p.alpha1, ">", 0.0, "1/s"),
                 Condition.check("alpha2 > 0", "seed 001 (4.11) alpha2", self.p.alpha2, ">", 0.0, "1/s")]
        for f, j, l_d, psi_d in self.pairs:
            conds.append(Condition.check(
                f"robot {f} (leader {j}): l_d > c", f"seed 001 (4.8) pair {f}", l_d, ">", self.p.c,
                "m; the controlled point must stay off the leader"))
            motion = self.motions.get(j)
            if motion is None:
                continue  # the leader is itself a follower: its steady motion is not a given
            seen = set()
            for start, _end, K1, K2 in motion.constant_pieces():
                if (K1, K2) in seen or (K1 == 0.0 and K2 == 0.0):
                    continue
                seen.add((K1, K2))
                if K2 == 0.0:
                    continue  # Theorem 3: φ_i → φ_j0, no condition
                b1, b2 = theorem2(K1, K2, l_d, psi_d, self.p.c)
                offs = self.steady_heading_offsets(K1, K2, l_d, psi_d)
                note = (f"beta1 = {b1:.6g} rad/s, beta2 = {math.degrees(b2):.6g} deg; "
                        + (f"phi_i - phi_j -> {', '.join(f'{math.degrees(o):.4g}' for o in offs)} deg "
                           "(the two arccos branches)" if offs else "no steady heading exists"))
                conds.append(Condition.check(
                    f"robot {f}: circular leader K1 = {K1:g} m/s, K2 = {K2:g} rad/s from t = {start:g} s: "
                    "|K2/beta1| <= 1", f"seed 001 (4.14) pair {f}", abs(K2) / b1 if b1 > 0 else math.inf,
                    "<=", 1.0, note))
        title = (f"seed 001 l-psi (c = {self.p.c:g} m, alpha1 = {self.p.alpha1:g} 1/s, alpha2 = "
                 f"{self.p.alpha2:g} 1/s, {len(self.pairs)} pair(s))")
        return FeasibilityReport(title, conds)
