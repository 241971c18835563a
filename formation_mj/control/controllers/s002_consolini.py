"""Leader–follower (d, φ)-formation with input constraints of seed 002 (Consolini, Morbidi,
Prattichizzo, Tosques).

Implements seed 002 (2)-(13), Theorem 1's feasibility conditions (4)-(7) and control (8), and
Theorem 2's stabilizer (18)-(29). Robot 0 is the leader R_0, driven by (v_0(t), ω_0(t))
(constant by default, Sect. 5); robot 1 the follower R_1. The leader is seen from the
follower at distance d [m] and angle φ [rad] (|φ| < π/2, in the FOLLOWER's frame):
P_0 = P_1 + d τ(θ_1 + φ) (2), with the error vector E [m] (3). β = θ_0 − θ_1 [rad];
κ = ω/v [rad/m] a path's curvature. The leader satisfies the constraint (V_0, K_0⁻, K_0⁺)
(10), every robot (V_p, K_p⁻, K_p⁺) (11): speed in (0, V] [m/s], curvature in [K⁻, K⁺]. (8)
keeps the formation, v_1 = v_0 cos(β − φ)/cos φ, ω_1 = v_0 sin β/(d cos φ); (27)-(28) reach
it from any pose: phase 1 (β outside the arc Γ_ε) turns at full speed and extreme curvature,
phase 2 adds η E to (8) with the time-varying gain η [1/s] of (29), capped at M [1/s], under
(18) 0 < W_0 ≤ v_0 [m/s] and the margin ε [rad/m] of (24)-(26).

Readings the extraction forced (it lost every "−", "+", "2", "²", fraction bar and most
superscripts; one line each, the derivations are on the seed 002 page of the docs,
docs/gen/papers/s002_consolini.md):

- (2) is read with "+φ" (the proofs of (4) and (17) need it), which fixes the bounds of (4).
- (7) is read with the squares and the exponent −1/2; where it is the spurious root, (5) is
  evaluated with the bound it really imposes, sign(K_p^±)·∞ (`k_bar_exact`).
- (27)-(28) get the denominators cos φ and d cos φ; (28) phase 1 turns at V_p K_p⁺ if
  K_p⁺ ≥ 0, else V_p K_p⁻.
- (29): the Γ_ε term is completed with v_0 cos φ and the curvature terms with K_p^± d E_τ.
- Sect. 5's numbers are rebuilt from the lost 2s and minus signs (V_0 = 2 m/s, K_0⁻ = −1,
  K_p⁻ = −2 rad/m, M = 1 1/s, R_0 = (5, 2, π/2), ...).
- φ = −π/3 (printed "π/3"): +π/3 breaks (5) and (24) with Sect. 5's numbers.
- Γ_ε is the arc around 0 only; a leader reading outside (10), (18) is projected onto them;
  η is floored at 0; the phase is decided afresh at every step.

Table (``[controller]``, as envs/s002_consolini.toml, Sect. 5): ``name = "s002_consolini"``,
``v0`` [m/s], ``omega0`` [rad/s], ``d`` [m], ``phi`` [rad], ``W0``, ``V0``, ``V_p`` [m/s],
``K0_minus``, ``K0_plus``, ``Kp_minus``, ``Kp_plus``, ``epsilon`` [rad/m], ``M`` [1/s],
``stabilize`` (true: Theorem 2 (27)-(29); false: Theorem 1's (8) only).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from formation_mj.control.controllers.base import (
    Controller,
    ControllerParams,
    ControlOutput,
    FollowPart,
    FollowSetup,
    Observation,
    checked_poses,
    param,
)
from formation_mj.control.feasibility import Condition, FeasibilityReport
from formation_mj.errors import ConfigError
from formation_mj.maths import wrap_angle
from formation_mj.physics.robots import RobotSpec

_HALF_PI = 0.5 * math.pi
_BIG = 1.0e6  # |value| accepted for bounds and speeds in tables (typo guard)


def _signed(default: float, unit: str, meaning: str) -> float:
    """A `param` with the signed range [-_BIG, _BIG]."""
    return param(default, unit, meaning, low=-_BIG, high=_BIG, low_inclusive=True)


def _sign(x: float) -> float:
    """sign of the paper's notation: 1, 0 or −1."""
    return (x > 0) - (x < 0)


def _ratio(num: float, den: float) -> float:
    """num / |den| with the paper's convention 1/0 = ∞."""
    den = abs(den)
    return math.inf if den == 0.0 else num / den


def _asin(x: float) -> float:
    """arcsin, NaN outside [−1, 1] (the condition using it then fails)."""
    return math.asin(x) if -1.0 <= x <= 1.0 else math.nan


def k_bar(kp: float, d: float, phi: float) -> float:
    """K̄_0^± of seed 002 (7)/(22) [rad/m] for the follower's curvature bound ``kp`` = K_p^±.

    (sign K_p) (((K_p)⁻¹ − d sin φ)² + d² cos² φ)^(−1/2); 0 for K_p = 0 (sign 0 = 0).
    """
    if kp == 0.0:
        return 0.0
    return _sign(kp) * ((1.0 / kp - d * math.sin(phi)) ** 2 + (d * math.cos(phi)) ** 2) ** -0.5


def k_bar_exact(kp: float, d: float, phi: float) -> float:
    """The bound (5) really imposes [rad/m]: `k_bar` where (7) is the root of the follower's
    steady curvature κ_1(K) = {sign(K) √(K⁻² − d² cos² φ) + d sin φ}⁻¹ = K_p, else sign(K_p)·∞.

    (7) solves the squared equation; the proof of (5) ((16) ⇒ K_p⁺ < {…}⁻¹) needs
    (K_p)⁻¹ − d sin φ to have the sign of K_p. Otherwise K_p lies outside the range of κ_1 over
    the leader curvatures allowed by (4) (κ_1 is increasing in K, with range (−∞, 1/(d sin φ)]
    for φ > 0 and [1/(d sin φ), ∞) for φ < 0), so (5) is void on that side (K_p⁺ > 0 above the
    range, K_p⁻ < 0 below it: ±∞, only (4) binds) or unsatisfiable (the other two cases, which
    the same sign·∞ also encodes: no K_0⁻ ≥ +∞, no K_0⁺ ≤ −∞).
    """
    if kp == 0.0:
        return 0.0
    if _sign(1.0 / kp - d * math.sin(phi)) != _sign(kp):
        return math.copysign(math.inf, kp)
    return k_bar(kp, d, phi)


def follower_curvature(k0: float, d: float, phi: float) -> float:
    """The follower's curvature [rad/m] in (d, φ)-formation behind a leader on a circle of
    curvature ``k0``, at the stable β = arcsin(k0 d cos φ) of (15): κ_1 = sin β/(d cos(β − φ))
    (proof of Theorem 1). NaN if |k0 d cos φ| > 1 (no steady formation); ±∞ where v_1 = 0."""
    s = k0 * d * math.cos(phi)
    if not -1.0 <= s <= 1.0:
        return math.nan
    beta = math.asin(s)
    den = d * math.cos(beta - phi)
    if den == 0.0:
        return math.copysign(math.inf, s) if s != 0 else 0.0
    return s / den


# --- in follow_v0 ---------------------------------------------------------------------------
def s002_follow_gains(env, d: float) -> dict[str, float]:
    """Seed 002's bounds for a follow_v0 env, as Sect. 5 relates them to its set-up (v_0 = 1.5,
    ω_0 = 0.4, d = 1: W_0 = 1, V_0 = 2, K_0⁻ = −1, K_0⁺ = 0.5, V_p = 4, K_p⁻ = −2, K_p⁺ = 3,
    ε = 0.05, M = 1), in the env's own lengths and speeds:

        W_0 = 2/3 min v_0,  V_0 = 4/3 max v_0                         [m/s]  (18), (10)
        K_0⁻ = min(κ_0, 0) − 1/d,  K_0⁺ = max κ_0 + 1/(4d)             [rad/m] (10)
        V_p = the robot's v_max;  K_p⁻ = −2/d,  K_p⁺ = 3/d            (11)
        ε = 0.05/d [rad/m],  M = V_p/(4d) [1/s]                        (24)-(26), (29)

    with v_0, κ_0 = ω_0/v_0 over the leader's reference (a fixed motion's segments, or the
    random path's ranges). Whether they meet Theorems 1-2 is the policy's ``feasibility``."""
    p = env.params
    if p["leader"] == "random":
        v_lo, v_hi = p["path_speed"]
        k_hi = p["path_turn"] / max(v_lo, 1e-6)
        k_lo = -k_hi
    else:
        pieces = env.motion.constant_pieces()
        speeds = [v for _, _, v, _ in pieces]
        curv = [w / v for _, _, v, w in pieces if v > 0]
        v_lo, v_hi = min(speeds), max(speeds)
        k_lo, k_hi = (min(curv), max(curv)) if curv else (0.0, 0.0)
    v_p = float(env.robot.v_max)
    return {"W0": max(2.0 / 3.0 * v_lo, 1e-6), "V0": max(4.0 / 3.0 * v_hi, 1e-6),
            "K0_minus": min(k_lo, 0.0) - 1.0 / d, "K0_plus": k_hi + 0.25 / d,
            "V_p": v_p, "Kp_minus": -2.0 / d, "Kp_plus": 3.0 / d,
            "epsilon": 0.05 / d, "M": v_p / (4.0 * d)}


def _follow_keywords() -> dict[str, Any]:
    # seed 002 Sect. 5 scaled to the s000_small robot (lengths × 0.4, speeds × 0.125, so time
    # × 3.2): d = 0.4 m, φ = −π/3, the leader on a circle of 1.5 m at 0.1875 m/s
    return {"family": "dphi", "robot": "s000_small", "n_followers": 1, "d_d": 0.4,
            "phi_d": -math.pi / 3, "control_dt": 0.05, "max_cycles": 1200,
            "leader": {"kind": "unicycle", "v": 0.1875, "omega": 0.125,
                       "pose": [2.0, 0.8, math.pi / 2]}}


def _follow_parts(env, params: dict[str, Any], field: str) -> list[FollowPart]:
    """One (d, φ) controller per follower and the robot it follows."""
    formation = env.formation
    parts: list[FollowPart] = []
    for i in range(formation.n):
        d, phi = formation.first[i], formation.second[i]
        gains = {**s002_follow_gains(env, d), **params, "d": d, "phi": phi}
        table = {"name": ConsoliniLeaderFollower.name, **gains}
        pair = (int(formation.follows[i]), i + 1)
        controller = ConsoliniLeaderFollower.from_table(table, None, None, [env.robot] * 2, field=field)
        # the feasibility report checks the env's leader motion (this episode's path, for
        # a random one); the leader's row is discarded
        controller.leader = env.motion
        parts.append((controller, pair, {i + 1: 1}))
    return parts


@dataclass(frozen=True, kw_only=True)
class ConsoliniParams(ControllerParams):
    """The parameters of `ConsoliniLeaderFollower` (see its docstring)."""

    v0: float = param(1.5, "m/s", "leader speed v_0, Sect. 5", high=_BIG)
    omega0: float = _signed(0.4, "rad/s", "leader yaw rate omega_0, Sect. 5")
    d: float = param(1.0, "m", "formation distance d, Definition 3", high=_BIG)
    phi: float = param(-math.pi / 3.0, "rad", "formation angle phi in the follower frame, "
                                              "|phi| < pi/2 (Sect. 5 prints pi/3; the minus is "
                                              "reconstructed)",
                       low=-_HALF_PI, high=_HALF_PI, high_inclusive=False)
    W0: float = param(1.0, "m/s", "lower bound W_0 on v_0, (18)", high=_BIG)
    V0: float = param(2.0, "m/s", "upper bound V_0 on v_0, (10)", high=_BIG)
    K0_minus: float = _signed(-1.0, "rad/m", "lower bound K_0^- on the leader's curvature, (10)")
    K0_plus: float = _signed(0.5, "rad/m", "upper bound K_0^+ on the leader's curvature, (10)")
    V_p: float = param(4.0, "m/s", "physical speed bound V_p, (11)", high=_BIG)
    Kp_minus: float = _signed(-2.0, "rad/m", "physical curvature bound K_p^-, (11)")
    Kp_plus: float = _signed(3.0, "rad/m", "physical curvature bound K_p^+, (11)")
    epsilon: float = param(0.05, "rad/m", "epsilon of Gamma_eps and (24)-(26)", high=_BIG)
    M: float = param(1.0, "1/s", "gain constant M of (29)", high=_BIG)


class ConsoliniLeaderFollower(Controller):
    """Seed 002: leader R_0 on (v_0, ω_0), follower R_1 with (8) / the stabilizer (27)-(29).

    Args:
        robots: the two robots' specs (robot 0 leader, robot 1 follower).
        leader: optional `formation_mj.control.leaders.LeaderMotion` giving (v_0(t), ω_0(t))
            instead of the constant v0, omega0.
        stabilize: True (default): Theorem 2 (27)-(29); False: Theorem 1's (8) only.
        **params: the `ConsoliniParams` fields by name —
            v0, omega0: the leader's command v_0 [m/s], ω_0 [rad/s] (Sect. 5: 1.5, 0.4);
            d: distance d [m]; phi: angle φ [rad], |φ| < π/2, in the follower's frame;
            W0, V0: leader speed bounds W_0 ≤ v_0 ≤ V_0 [m/s] (18), (10);
            K0_minus, K0_plus: leader curvature bounds K_0⁻ ≤ κ_0 ≤ K_0⁺ [rad/m] (10);
            V_p, Kp_minus, Kp_plus: physical constraint 0 < v ≤ V_p, K_p⁻ ≤ κ ≤ K_p⁺ (11);
            epsilon: ε [rad/m] of Γ_ε and (24)-(26); M: gain constant M [1/s] of (29).
    """

    name = "s002_consolini"
    equations = "seed 002 (2)-(8), (18)-(29)"
    follow = FollowSetup("dphi", _follow_keywords, _follow_parts, on_observations=True, summary=(
        "one (d, φ) controller per follower and the robot it follows (Theorem 2's stabilizer), "
        "its bounds `s002_follow_gains`"))
    params_type = ConsoliniParams
    p: ConsoliniParams
    TABLE_KEYS = ("stabilize", "leader")

    def __init__(self, robots: Sequence[RobotSpec] = (), *, leader=None, stabilize: bool = True,
                 **params: float):
        self.robots = list(robots)
        self.leader = leader
        self.set_params(params)
        self.stabilize = bool(stabilize)
        if not self.p.d > 0:
            raise ValueError("d must be positive")
        if not abs(self.p.phi) < _HALF_PI:
            raise ValueError("|phi| must be below pi/2")
        if not (self.p.W0 > 0 and self.p.V0 >= self.p.W0 and self.p.V_p > 0 and self.p.epsilon > 0
                and self.p.M > 0):
            raise ValueError("need W0 > 0, V0 >= W0, V_p > 0, epsilon > 0, M > 0")
        if self.p.K0_minus > self.p.K0_plus or self.p.Kp_minus > self.p.Kp_plus:
            raise ValueError("need K0_minus <= K0_plus and Kp_minus <= Kp_plus")
        cphi = self.p.d * math.cos(self.p.phi)
        # Γ_ε as an interval of β (NaN ends if (24) fails: then the arc is clipped to ±π/2).
        lo = (self.p.K0_minus - self.p.epsilon) * cphi
        hi = (self.p.K0_plus + self.p.epsilon) * cphi
        self.gamma = (math.asin(max(-1.0, min(1.0, lo))), math.asin(max(-1.0, min(1.0, hi))))
        self._dt: float | None = None

    # --- construction from a scenario table -----------------------------------------
    @classmethod
    def build(cls, table, params, reference, formation, robots, field) -> Self:
        """Besides the `PARAMS`: ``stabilize`` (bool) and ``leader`` (a
        `formation_mj.control.leaders.make_leader` table, instead of ``v0``/``omega0``). The
        reference trajectory is not used; a formation table is refused (d, φ are here)."""
        if len(robots) != 2:
            raise ConfigError("robots", f"{cls.name} needs exactly 2 robots (0: leader, 1: "
                                        f"follower), got {len(robots)}")
        if formation is not None:
            raise ConfigError("formation", f"{cls.name} takes no [formation] table: the (d, phi)-"
                                           "formation is set by controller.d, controller.phi")
        p = params
        if p["V0"] < p["W0"]:
            raise ConfigError(f"{field}.V0",
                              f"{p['V0']:g} is below W0 = {p['W0']:g} (W0 <= v0 <= V0)")
        if p["K0_minus"] > p["K0_plus"]:
            raise ConfigError(f"{field}.K0_minus",
                              f"{p['K0_minus']:g} is above K0_plus = {p['K0_plus']:g}")
        if p["Kp_minus"] > p["Kp_plus"]:
            raise ConfigError(f"{field}.Kp_minus",
                              f"{p['Kp_minus']:g} is above Kp_plus = {p['Kp_plus']:g}")
        stabilize = table.get("stabilize", True)
        if not isinstance(stabilize, bool):
            raise ConfigError(f"{field}.stabilize", f"expected true or false, got {stabilize!r}")
        leader = None
        if "leader" in table:
            if "v0" in table or "omega0" in table:
                raise ConfigError(f"{field}.leader", "give either leader or v0/omega0, not both")
            from formation_mj.control.leaders import make_leader
            leader = make_leader(table["leader"], field=f"{field}.leader", pose="forbidden").motion
        return cls(robots, leader=leader, stabilize=stabilize, **params)

    # --- Controller interface --------------------------------------------------------
    def leaders_of(self, i: int) -> tuple[int, ...]:
        """The follower (robot 1) needs the leader's (robot 0) messages."""
        return (0,) if i == 1 else ()

    def leader_command(self, t: float) -> tuple[float, float]:
        """(v_0(t) [m/s], ω_0(t) [rad/s]), the leader's command."""
        if self.leader is not None:
            v, w = self.leader.command(t)
            return float(v), float(w)
        return self.p.v0, self.p.omega0

    def reset(self, n_robots: int, dt: float, observation: Observation | None = None) -> None:
        if n_robots != 2:
            raise ValueError(f"{self.name} needs exactly 2 robots, got {n_robots}")
        if not dt > 0:
            raise ValueError("dt must be positive")
        self._dt = float(dt)

    @staticmethod
    def _known(observation: Observation, i: int, j: int) -> np.ndarray:
        known = getattr(observation, "known", None)
        if known is not None:
            return np.asarray(known(i, j), dtype=float)
        return np.concatenate([np.asarray(observation.poses[j], dtype=float),
                               np.asarray(observation.velocities[j], dtype=float)])

    def in_gamma(self, beta: float) -> bool:
        """β ∈ Γ_ε (the arc around 0, see the module docstring)."""
        return self.gamma[0] <= beta <= self.gamma[1]

    def follower_law(self, leader_state, follower_pose) -> dict[str, float]:
        """(27)-(29) (or (8) with ``stabilize=False``) for the leader's (x, y, θ, v, ω) as the
        follower knows it and the follower's own (x, y, θ). Returns v1, omega1, E (vector
        components and norm), beta, eta, phase (1 or 2), v0_hat, kappa0_hat."""
        x0, y0, th0, v0_m, w0_m = (float(a) for a in leader_state[:5])
        x1, y1, th1 = (float(a) for a in follower_pose[:3])
        d, phi = self.p.d, self.p.phi
        cos_phi = math.cos(phi)
        # E = P_0 − (P_1 + d τ(θ_1 + φ))  (3)
        ex = x0 - (x1 + d * math.cos(th1 + phi))
        ey = y0 - (y1 + d * math.sin(th1 + phi))
        beta = float(wrap_angle(th0 - th1))
        v0 = min(max(v0_m, self.p.W0), self.p.V0)  # v̂_0 (projection onto (10), (18))
        kappa0 = min(max(w0_m / v0, self.p.K0_minus), self.p.K0_plus)  # κ̂_0
        e_tau = ex * math.cos(th1 + phi) + ey * math.sin(th1 + phi)  # ⟨E, τ(θ_1 + φ)⟩
        e_nu = -ex * math.sin(th1) + ey * math.cos(th1)  # ⟨E, ν(θ_1)⟩
        c = math.cos(beta - phi)
        s = math.sin(beta)
        out = {"E_x": ex, "E_y": ey, "E": math.hypot(ex, ey), "beta": beta, "v0_hat": v0,
               "kappa0_hat": kappa0, "E_tau": e_tau, "E_nu": e_nu}
        if not self.stabilize:  # Theorem 1 (8)
            out.update(v1=v0 * c / cos_phi, omega1=v0 * s / (d * cos_phi), eta=0.0, phase=2.0)
            return out
        if not self.in_gamma(beta):  # phase 1, (27)-(28)
            k = self.p.Kp_plus if self.p.Kp_plus >= 0 else self.p.Kp_minus
            out.update(v1=self.p.V_p, omega1=self.p.V_p * k, eta=0.0, phase=1.0)
            return out
        eps = self.p.epsilon
        kp, km = self.p.Kp_plus, self.p.Kp_minus
        eta = min(
            _ratio((v0 - 0.5 * self.p.W0) * c, e_tau),
            _ratio(v0 * d * cos_phi * min(self.p.K0_plus + 0.5 * eps - kappa0,
                                          kappa0 - self.p.K0_minus + 0.5 * eps), e_nu),
            _ratio(self.p.V_p * cos_phi - v0 * c, e_tau),
            _ratio(v0 * (kp * d * c - s), e_nu - kp * d * e_tau),
            _ratio(v0 * (s - km * d * c), e_nu - km * d * e_tau),
            self.p.M,
        )  # (29)
        eta = max(eta, 0.0)
        out.update(v1=(v0 * c + eta * e_tau) / cos_phi,
                   omega1=(v0 * s + eta * e_nu) / (d * cos_phi), eta=eta, phase=2.0)
        return out

    def compute(self, observation: Observation) -> ControlOutput:
        poses = checked_poses(observation, 2 if self._dt is not None else None)
        v0_cmd, w0_cmd = self.leader_command(float(observation.t))
        leader = self._known(observation, 1, 0)
        law = self.follower_law(leader, poses[1])
        v1, w1 = law["v1"], law["omega1"]
        cmd = np.array([[v0_cmd, w0_cmd], [v1, w1]])
        th1 = poses[1, 2]
        # targets: the leader where it is; the follower where E = 0 for its heading, (2)
        target = np.array([poses[0, :2],
                           [leader[0] - self.p.d * math.cos(th1 + self.p.phi),
                            leader[1] - self.p.d * math.sin(th1 + self.p.phi)]])
        kappa1 = w1 / v1 if v1 != 0 else math.copysign(math.inf, w1) if w1 else 0.0
        info = {
            "E": np.array([0.0, law["E"]]),  # ‖E‖ [m] (follower quantity; 0 for the leader)
            "E_x": np.array([0.0, law["E_x"]]),
            "E_y": np.array([0.0, law["E_y"]]),
            "v1": np.array([0.0, v1]),  # follower speed [m/s]
            "curvature": np.array([0.0, kappa1]),  # ω_1/v_1 [rad/m]
            "beta": np.array([0.0, law["beta"]]),  # θ_0 − θ_1 [rad]
            "eta": np.array([0.0, law["eta"]]),  # η of (29) [1/s]
            "phase": np.array([0.0, law["phase"]]),  # 1 or 2 of (27)-(28)
        }
        return ControlOutput(cmd=cmd, target=target, info=info)

    # --- theory ----------------------------------------------------------------------
    def _leader_pieces(self) -> list[tuple[float, float]]:
        """(v_0, ω_0) of every constant piece of the leader's command."""
        if self.leader is None:
            return [(self.p.v0, self.p.omega0)]
        return [(v, w) for _, _, v, w in self.leader.constant_pieces()]

    @staticmethod
    def _kbar_note(literal: float, exact: float, kappa1: float, kp: float, side: str) -> str:
        text = f"rad/m; K0bar^{side} by (7) = {literal:.6g}"
        if math.isinf(exact):
            void = (exact > 0) == (side == "+")
            text += (f", the other root of its squared equation: (Kp^{side})^-1 - d sin phi has "
                     f"not the sign of Kp^{side}, so (5) is {'void' if void else 'unsatisfiable'} "
                     f"on this side")
        return text + (f"; the follower's steady curvature (8) at this leader curvature is "
                       f"{kappa1:.4g} rad/m vs Kp^{side} = {kp:g}")

    def _theorem_conditions(self, eps: float, strict: bool, label) -> list[Condition]:
        """(4)-(6) with K_0⁻ − eps, K_0⁺ + eps (eps = 0: Theorem 1; > 0: (24)-(26))."""
        d, phi = self.p.d, self.p.phi
        cos_phi = math.cos(phi)
        km, kp = self.p.K0_minus - eps, self.p.K0_plus + eps
        le = "<" if strict else "<="
        ge = ">" if strict else ">="
        if phi >= 0:
            low, high = -1.0 / d, 1.0 / (d * cos_phi)
            low_txt, high_txt = "-1/d", "1/(d cos phi)"
        else:
            low, high = -1.0 / (d * cos_phi), 1.0 / d
            low_txt, high_txt = "-1/(d cos phi)", "1/d"
        kb_m, kb_p = k_bar_exact(self.p.Kp_minus, d, phi), k_bar_exact(self.p.Kp_plus, d, phi)
        lit_m, lit_p = k_bar(self.p.Kp_minus, d, phi), k_bar(self.p.Kp_plus, d, phi)
        am, ap = _asin(km * d * cos_phi), _asin(kp * d * cos_phi)
        gap = max(0.0, am - phi, phi - ap) if am == am and ap == ap else math.nan  # NaN: (4) fails
        sfx = " - epsilon" if eps else ""
        sfx_p = " + epsilon" if eps else ""
        f_m, f_p = follower_curvature(km, d, phi), follower_curvature(kp, d, phi)
        return [
            Condition.check(f"K0^-{sfx} {ge} {low_txt}", label(4, "lower"), km, ge, low,
                            "rad/m; else the follower's speed (8) reaches 0 (or beta diverges) "
                            f"behind a leader on a circle of curvature K0^-{sfx}"),
            Condition.check(f"K0^+{sfx_p} {le} {high_txt}", label(4, "upper"), kp, le, high,
                            "rad/m; else |K d cos phi| > 1 and beta diverges, (15) a)"),
            Condition.check(f"K0^-{sfx} {ge} K0bar^- (Kp^- = {self.p.Kp_minus:g})", label(5, "lower"),
                            km, ge, kb_m, self._kbar_note(lit_m, kb_m, f_m, self.p.Kp_minus, "-")),
            Condition.check(f"K0^+{sfx_p} {le} K0bar^+ (Kp^+ = {self.p.Kp_plus:g})",
                            label(5, "upper"), kp, le, kb_p,
                            self._kbar_note(lit_p, kb_p, f_p, self.p.Kp_plus, "+")),
            Condition.check(f"V0 cos(0 v (alpha^- - phi) v (phi - alpha^+)) {le} V_p cos phi",
                            label(6, ""), self.p.V0 * math.cos(gap), le, self.p.V_p * cos_phi,
                            f"m/s; alpha^-+ = arcsin((K0^-+{'-+eps' if eps else ''}) d cos phi) = "
                            f"({am:.4g}, {ap:.4g}) rad; the follower's top speed (8) "
                            f"V0 cos(...)/cos phi = {self.p.V0 * math.cos(gap) / cos_phi:.4g} m/s "
                            f"must not exceed V_p"),
        ]

    def feasibility(self) -> FeasibilityReport:
        """Theorem 1 (4)-(7) for the bounds, Theorem 2 (18), (24)-(26) for ε, and the
        leader's command inside its trajectory constraint (10), (18)."""
        conds = self._theorem_conditions(
            0.0, False, lambda n, side: f"seed 002 ({n})" + (f" {side}" if side else ""))
        conds += self._theorem_conditions(
            self.p.epsilon, True,
            lambda n, side: f"seed 002 ({n + 20})" + (f" {side}" if side else ""))
        pieces = self._leader_pieces()
        v_min = min(v for v, _ in pieces)
        v_max = max(v for v, _ in pieces)
        kappas = [w / v for v, w in pieces if v > 0]  # a stop (v = 0) fails (18) instead
        conds += [
            Condition.check("W0 <= v0(t)", "seed 002 (18)", v_min, ">=", self.p.W0,
                            "m/s; the leader's slowest commanded speed"),
            Condition.check("v0(t) <= V0", "seed 002 (10) speed", v_max, "<=", self.p.V0,
                            "m/s; the leader's fastest commanded speed"),
            Condition.check("kappa0(t) >= K0^-", "seed 002 (10) curvature lower",
                            min(kappas, default=math.nan), ">=",
                            self.p.K0_minus, "rad/m; omega0/v0 of the leader's command"),
            Condition.check("kappa0(t) <= K0^+", "seed 002 (10) curvature upper",
                            max(kappas, default=math.nan), "<=",
                            self.p.K0_plus, "rad/m; omega0/v0 of the leader's command"),
        ]
        lead = (f"leader v0 = {self.p.v0:g} m/s, omega0 = {self.p.omega0:g} rad/s"
                if self.leader is None else f"leader {self.leader!r}")
        title = (f"seed 002 Consolini et al. (d = {self.p.d:g} m, phi = {self.p.phi:.6g} rad; "
                 f"V0 = {self.p.V0:g} m/s, K0 in [{self.p.K0_minus:g}, {self.p.K0_plus:g}] rad/m, "
                 f"W0 = {self.p.W0:g} m/s; V_p = {self.p.V_p:g} m/s, Kp in [{self.p.Kp_minus:g}, "
                 f"{self.p.Kp_plus:g}] rad/m; epsilon = {self.p.epsilon:g} rad/m, M = {self.p.M:g} 1/s; "
                 f"{lead})")
        return FeasibilityReport(title, conds)
