"""Leader–follower chain with artificial-potential collision avoidance, seed 003 (1)-(22)
(Kiełczewski, Kowalczyk, Krysiak; MTracker robots).

A chain R0 → R1 → … → RN: R0 is a virtual leader (a unicycle whose inputs (v0, ω0) generate
the reference, seed 003 §2, (19) or (22)), R1 the physical leader tracking R0, and every robot
R_i (index i−1 in the scenario's robot list) tracks its predecessor at the displacement
(d_x, d_y) [m], GLOBAL frame, while avoiding all other robots. Implements the errors (5)-(6)
[m, m, rad] with their dynamics (8); the potentials (2)-(3) on the distance l_ij [m] between
r̄ < R̄ [m] and the corrected errors E_ix, E_iy [m] (9)-(13); the control (14)-(15),

    v_i = v_{i−1} cos e_iθ + k1 E_ix,   ω_i = ω_{i−1} + k2 sgn(v_{i−1}) E_iy + k3 e_iθ   (14)

with k1 [1/s], k2 [rad/(m·s)], k3 [1/s] > 0 (sgn is 1 when the v_{i−1} used is 0); the freeze
of Assumption 2 (inside R̄ of another robot: (18), desired coordinates held, refreshed every
t_u [s]); Assumption 4's minimum speed v_t [m/s] (16), (20); the software wheel limit (§5.2),
before ``cmd`` is recorded. A follower gets its predecessor's (v, ω) by message
(``leaders_of(i)``), every position from the localization.

Readings of the text extraction (one line each; the argument is on the seed 003 page of the
docs, docs/gen/papers/s003_apf_chain.md):

- (2)'s exponent lost its minus: read exp(−(l − r̄)/(R̄ − l)).
- (2)'s B = 0 for l < r̄ (a collision) is kept as printed; the runs check no pair gets there.
- (21) A_i = Σ_j |dV_aij/dl| ((11) is a rotation).
- t_u is not given: default 1 s (10 periods at the paper's 10 Hz).
- (5) for R1 uses its own pair d_x0, d_y0 (default 0).
- (19)'s x0(t) was lost with Figure 6: read as the straight x0 = x_start + x_speed·t.

Virtual leader (table ``leader``): ``{kind = "ellipse", A, B, omega, center = [0, 0]}``
(22), or ``{kind = "polynomial", coefficients = [a1, …, a7], time_scale = T_s, x_start,
x_speed}`` (19). ``info`` (per robot, as Figs. 6-7 l-o): freeze, assumption4 (Q_i (20)),
avoidance (A_i (21)), dmin [m], e_x, e_y, e_theta (6), E_x, E_y (13), wheel_demand [rad/s].
``target``: the live desired position (x_{i−1} − d_x, y_{i−1} − d_y).

Table (``[controller]``)::

    name = "s003_apf_chain"
    k1 = 0.25        # 1/s
    k2 = 1.0         # rad/(m s)
    k3 = 1.0         # 1/s
    d_x = 1.0        # m, d_x^{i-1,i} for i >= 2
    d_y = 0.0        # m
    r_bar = 0.2      # m
    R_bar = 0.6      # m
    v_t = 0.005      # m/s
    t_u = 1.0        # s
    wheel_limit = 16.0   # rad/s
    avoidance = true     # false: no APF and no freeze (the plain chain (14))
    leader = {kind = "ellipse", A = 0.5, B = 0.5, omega = 0.4}
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from formation_mj.control.controllers.base import (
    Controller,
    ControllerParams,
    ControlOutput,
    FollowSetup,
    Observation,
    checked_poses,
    param,
)
from formation_mj.control.feasibility import Condition, FeasibilityReport
from formation_mj.errors import ConfigError
from formation_mj.maths import wrap_angle
from formation_mj.validation import check_choice, check_keys, check_number

INFO_KEYS = ("freeze", "assumption4", "avoidance", "dmin", "e_x", "e_y", "e_theta", "E_x", "E_y",
             "wheel_demand")


# --- APF (2)-(3) -------------------------------------------------------------------------

def apf_B(l: float, r_bar: float, R_bar: float) -> float:
    """B_aij(l) of seed 003 (2) (with the lost minus sign, see the module docstring)."""
    if l < r_bar or l >= R_bar:
        return 0.0
    return math.exp(-(l - r_bar) / (R_bar - l))


def apf_V(l: float, r_bar: float, R_bar: float) -> float:
    """V_aij(l) = B/(1 − B) of seed 003 (3); +inf at l = r̄."""
    if l < r_bar or l >= R_bar:
        return 0.0
    u = (l - r_bar) / (R_bar - l)
    one_minus = -math.expm1(-u)
    return math.inf if one_minus == 0.0 else math.exp(-u) / one_minus


def apf_dV_dl(l: float, r_bar: float, R_bar: float) -> float:
    """dV_aij/dl [1/m] = −B (R̄ − r̄)/((R̄ − l)² (1 − B)²) ≤ 0 inside the avoidance region
    r̄ ≤ l < R̄, 0 outside. Finite: l − r̄ is held at ≥ 1e-9 m."""
    if l < r_bar or l >= R_bar:
        return 0.0
    u = max(l - r_bar, 1e-9) / (R_bar - l)
    B = math.exp(-u)
    one_minus = -math.expm1(-u)
    return -B * (R_bar - r_bar) / ((R_bar - l) ** 2 * one_minus ** 2)


def apf_gradient(i: int, xy: np.ndarray, r_bar: float, R_bar: float) -> tuple[float, float, float]:
    """(Σ_j ∂V_aij/∂x_i, Σ_j ∂V_aij/∂y_i, A_i) for robot ``i`` among positions ``xy`` [N, 2];
    A_i of seed 003 (21) = Σ_j |dV_aij/dl|."""
    gx = gy = a = 0.0
    xi, yi = float(xy[i, 0]), float(xy[i, 1])
    for j in range(len(xy)):
        if j == i:
            continue
        dx, dy = xi - float(xy[j, 0]), yi - float(xy[j, 1])
        l = math.hypot(dx, dy)
        g = apf_dV_dl(l, r_bar, R_bar)
        if g != 0.0 and l > 0.0:
            gx += g * dx / l
            gy += g * dy / l
            a += abs(g)
    return gx, gy, a


def chain_law(pred: Sequence[float], own: Sequence[float], d: Sequence[float],
              v_pred: float, w_pred: float, grad: Sequence[float], k1: float, k2: float,
              k3: float) -> tuple[float, float, dict]:
    """(v_i, ω_i, terms) of seed 003 (5)-(6), (11)-(14): ``pred`` the desired predecessor pose
    (x_{i−1}, y_{i−1}, θ_{i−1}), ``own`` (x_i, y_i, θ_i), ``d`` (d_x, d_y) [m], (v_{i−1},
    ω_{i−1}) as used (0 when frozen), ``grad`` (Σ ∂V/∂x_i, Σ ∂V/∂y_i) [1/m] global."""
    px = pred[0] - own[0] - d[0]
    py = pred[1] - own[1] - d[1]
    pth = wrap_angle(float(pred[2]) - float(own[2]))            # (5)
    c, s = math.cos(own[2]), math.sin(own[2])
    ex, ey = c * px + s * py, -s * px + c * py                  # (6)
    gex = -c * grad[0] - s * grad[1]                            # (11)
    gey = s * grad[0] - c * grad[1]
    Ex, Ey = ex + gex, ey + gey                                 # (13)
    sg = (1.0 if v_pred > 0 else -1.0) if v_pred != 0.0 else 1.0  # (15), deadlock rule
    v = v_pred * math.cos(pth) + k1 * Ex                        # (14)
    w = w_pred + k2 * sg * Ey + k3 * pth
    return v, w, {"e_x": ex, "e_y": ey, "e_theta": pth, "E_x": Ex, "E_y": Ey}


def minimum_speed(v: float, v_t: float) -> tuple[float, bool]:
    """Seed 003 Assumption 4, (16), (20): (v̄_i, Q_i)."""
    if abs(v) < v_t:
        return (-v_t if v < 0 else v_t), True
    return v, False


def wheel_limited(v: float, w: float, r: float, b: float, limit: float) -> tuple[float, float, float]:
    """(v, ω) after clipping each wheel speed (v ∓ ω b/2)/r to ±``limit`` [rad/s], and the
    largest |wheel speed| asked for before the clip."""
    wl, wr = (v - 0.5 * w * b) / r, (v + 0.5 * w * b) / r
    demand = max(abs(wl), abs(wr))
    if demand <= limit:
        return v, w, demand
    wl, wr = min(max(wl, -limit), limit), min(max(wr, -limit), limit)
    return 0.5 * r * (wl + wr), r * (wr - wl) / b, demand


# --- the virtual leader R0 --------------------------------------------------------------

class VirtualLeader:
    """R0 of seed 003: a closed-form trajectory (x0(t), y0(t)) [m] and the unicycle state that
    runs it, θ0 = atan2(ẏ0, ẋ0), v0 = ‖ṗ0‖ [m/s], ω0 = (ẋ0 ÿ0 − ẏ0 ẍ0)/v0² [rad/s]."""

    def __init__(self, kind: str, **p: Any):
        self.kind = kind
        self.p = dict(p)

    def derivatives(self, t: float) -> tuple[float, float, float, float, float, float]:
        """(x, ẋ, ẍ, y, ẏ, ÿ) at ``t`` [s]."""
        p = self.p
        if self.kind == "ellipse":  # seed 003 (22)
            A, B, w = p["A"], p["B"], p["omega"]
            cx, cy = p["center"]
            c, s = math.cos(w * t), math.sin(w * t)
            return (cx + A * c, -A * w * s, -A * w * w * c, cy + B * s, B * w * c, -B * w * w * s)
        # seed 003 (19): y0 = Σ a_k (T_s t)^(7−k); x0 = x_start + x_speed t (reading)
        a, Ts = p["coefficients"], p["time_scale"]
        poly = np.poly1d(a)
        tau = Ts * t
        y, yd, ydd = poly(tau), Ts * poly.deriv(1)(tau), Ts * Ts * poly.deriv(2)(tau)
        return (p["x_start"] + p["x_speed"] * t, p["x_speed"], 0.0, float(y), float(yd),
                float(ydd))

    def state(self, t: float) -> tuple[float, float, float, float, float]:
        """(x0, y0, θ0, v0, ω0) at ``t`` [s]."""
        x, xd, xdd, y, yd, ydd = self.derivatives(t)
        v2 = xd * xd + yd * yd
        v = math.sqrt(v2)
        w = (xd * ydd - yd * xdd) / v2 if v2 > 0 else 0.0
        return x, y, math.atan2(yd, xd), v, w

    def speed_sup(self, t_end: float = 60.0, samples: int = 2001) -> float:
        """max v0 [m/s] over [0, t_end] (sampled)."""
        return max(self.state(t)[3] for t in np.linspace(0.0, t_end, samples))


LEADER_KINDS = ("ellipse", "polynomial")


def make_virtual_leader(table: Any, field: str = "controller.leader") -> VirtualLeader:
    """R0 from its table (strict keys, `ConfigError` naming the field)."""
    if not isinstance(table, Mapping):
        raise ConfigError(field, f"expected a table, got {table!r}")
    table = dict(table)
    kind = check_choice(f"{field}.kind", table.get("kind"), LEADER_KINDS)
    if kind == "ellipse":
        check_keys(field, table, ("kind", "A", "B", "omega", "center"))
        out: dict[str, Any] = {k: check_number(f"{field}.{k}", table.get(k), 0.0, 1e3,
                                               low_inclusive=False) for k in ("A", "B")}
        out["omega"] = check_number(f"{field}.omega", table.get("omega"), -100.0, 100.0)
        if out["omega"] == 0.0:
            raise ConfigError(f"{field}.omega", "must not be 0 (R0 would not move)")
        center = table.get("center", [0.0, 0.0])
        if not isinstance(center, list) or len(center) != 2:
            raise ConfigError(f"{field}.center", f"expected [x, y] [m], got {center!r}")
        out["center"] = tuple(check_number(f"{field}.center[{k}]", c, -1e4, 1e4)
                              for k, c in enumerate(center))
        return VirtualLeader(kind, **out)
    check_keys(field, table, ("kind", "coefficients", "time_scale", "x_start", "x_speed"))
    coeffs = table.get("coefficients")
    if not isinstance(coeffs, list) or not coeffs:
        raise ConfigError(f"{field}.coefficients", f"expected a list of numbers, got {coeffs!r}")
    coeffs = [check_number(f"{field}.coefficients[{k}]", c, -1e6, 1e6) for k, c in enumerate(coeffs)]
    Ts = check_number(f"{field}.time_scale", table.get("time_scale", 1.0), 0.0, 1e3,
                      low_inclusive=False)
    x0 = check_number(f"{field}.x_start", table.get("x_start", 0.0), -1e4, 1e4)
    vx = check_number(f"{field}.x_speed", table.get("x_speed"), 0.0, 100.0, low_inclusive=False)
    return VirtualLeader(kind, coefficients=coeffs, time_scale=Ts, x_start=x0, x_speed=vx)


# --- the controller ---------------------------------------------------------------------

# --- in follow_v0 ---------------------------------------------------------------------------
def _follow_keywords() -> dict[str, Any]:
    # seed 003 EX2: four MTrackers, the env's leader robot is R1 on R0's circle (A = B = 0.5 m,
    # ω = 0.4 rad/s), the followers R2-R4 1 m apart in x (global frame), 10 Hz
    return {"family": "offset", "robot": "mtracker", "n_followers": 3, "d_x": 1.0,
            "d_y": 0.0, "control_dt": 0.1, "max_cycles": 400,
            "leader": {"kind": "unicycle", "v": 0.2, "omega": 0.4,
                       "pose": [0.5, 0.0, math.pi / 2]}}


def _follow_parts(env, params: dict[str, Any], field: str) -> list:
    """One APF chain over every robot with the env's displacement (the paper's d^{i−1,i}, the
    same for every follower)."""
    formation = env.formation
    n = formation.n + 1
    d_x, d_y = set(formation.first), set(formation.second)
    if len(d_x) != 1 or len(d_y) != 1:
        raise ConfigError(field, f"seed 003 keeps one displacement (d_x, d_y) for every follower; "
                                 f"the env has d_x {list(formation.first)}, d_y {list(formation.second)}")
    table = {"name": APFChain.name, **params, "d_x": d_x.pop(), "d_y": d_y.pop(),
             # R0 only drives row 0, the env's leader robot, whose row is discarded
             "leader": {"kind": "ellipse", "A": 1.0, "B": 1.0, "omega": 1.0}}
    controller = APFChain.from_table(table, None, None, [env.robot] * n, field=field)
    return [(controller, tuple(range(n)), {i + 1: i + 1 for i in range(formation.n)})]


@dataclass(frozen=True, kw_only=True)
class APFChainParams(ControllerParams):
    """The parameters of `APFChain` (see its docstring)."""

    k1: float = param(0.25, "1/s", "gain on E_ix, seed 003 (14)", high=1e3)
    k2: float = param(1.0, "rad/(m s)", "gain on E_iy, seed 003 (14)", high=1e3)
    k3: float = param(1.0, "1/s", "gain on e_itheta, seed 003 (14)", high=1e3)
    d_x: float = param(1.0, "m", "displacement d_x^{i-1,i} (i >= 2), global frame, seed 003 (5)",
                       low=-1e3, high=1e3, low_inclusive=True)
    d_y: float = param(0.0, "m", "displacement d_y^{i-1,i} (i >= 2), global frame, seed 003 (5)",
                       low=-1e3, high=1e3, low_inclusive=True)
    d_x0: float = param(0.0, "m", "displacement d_x^{0,1} of R1 from the virtual leader, seed 003 "
                                  "(5)", low=-1e3, high=1e3, low_inclusive=True)
    d_y0: float = param(0.0, "m", "displacement d_y^{0,1}, seed 003 (5)", low=-1e3, high=1e3,
                        low_inclusive=True)
    r_bar: float = param(0.2, "m", "APF radius where V -> inf (robot size), seed 003 (2)", high=1e3)
    R_bar: float = param(0.6, "m", "APF radius where V vanishes (avoidance region, freeze "
                                   "threshold), seed 003 (2), Assumption 2; > r_bar", high=1e3)
    v_t: float = param(0.005, "m/s", "minimum speed threshold, seed 003 Assumption 4 (16)", high=10.0)
    t_u: float = param(1.0, "s", "refresh period of frozen desired coordinates, seed 003 "
                                 "Assumption 2", high=1e4)
    wheel_limit: float = param(16.0, "rad/s", "software wheel-speed limit, seed 003 sec. 5.2")


class APFChain(Controller):
    """Seed 003 (14) with the APF (2)-(3), (9)-(13), Assumptions 2 and 4.

    Args:
        leader: the virtual leader R0 (`VirtualLeader`).
        robots: the robots' specs (wheel radius r, separation b for the wheel limit).
        avoidance: False drops the APF terms and the freeze (the plain chain (14)).
        **params: the `APFChainParams` fields by name.
    """

    name = "s003_apf_chain"
    equations = "seed 003 (2)-(3), (5)-(6), (9)-(16), (20)-(21), Assumptions 2 and 4"
    follow = FollowSetup("offset", _follow_keywords, _follow_parts, summary=(
        "one APF chain over every robot with the env's displacement"))
    params_type = APFChainParams
    p: APFChainParams
    TABLE_KEYS = ("leader", "avoidance")

    def __init__(self, leader: VirtualLeader, robots: Sequence = (), avoidance: bool = True,
                 **params: float):
        self.leader = leader
        self.robots = list(robots)
        self.avoidance = bool(avoidance)
        self.set_params(params)
        if not self.p.R_bar > self.p.r_bar:
            raise ValueError(f"R_bar = {self.p.R_bar:g} m must exceed r_bar = {self.p.r_bar:g} m "
                             "(seed 003 sec. 3)")
        self._n: int | None = None
        self._dt = 0.0

    @classmethod
    def build(cls, table, params, reference, formation, robots, field) -> Self:
        if not params["R_bar"] > params["r_bar"]:
            raise ConfigError(f"{field}.R_bar", f"{params['R_bar']:g} m must exceed r_bar = "
                                                f"{params['r_bar']:g} m (seed 003 sec. 3)")
        if "leader" not in table:
            raise ConfigError(f"{field}.leader", "missing required key (the virtual leader R0)")
        leader = make_virtual_leader(table["leader"], f"{field}.leader")
        avoidance = table.get("avoidance", True)
        if not isinstance(avoidance, bool):
            raise ConfigError(f"{field}.avoidance", f"expected true or false, got {avoidance!r}")
        return cls(leader, robots, avoidance, **params)

    # --- Controller interface --------------------------------------------------------
    def leaders_of(self, i: int) -> tuple[int, ...]:
        return (int(i) - 1,) if int(i) >= 1 else ()

    def displacement(self, i: int) -> tuple[float, float]:
        """(d_x^{i−1,i}, d_y^{i−1,i}) [m] of robot index ``i`` (0 = R1)."""
        return (self.p.d_x0, self.p.d_y0) if i == 0 else (self.p.d_x, self.p.d_y)

    def reset(self, n_robots: int, dt: float, observation: Observation | None = None) -> None:
        self._n = int(n_robots)
        self._dt = float(dt)
        self._frozen = [False] * self._n
        self._held: list[tuple[float, float, float] | None] = [None] * self._n
        self._refresh = [0.0] * self._n

    def _geometry(self, i: int) -> tuple[float, float]:
        if i < len(self.robots):
            spec = self.robots[i]
            return float(spec.wheel_radius), float(spec.wheel_separation)
        return 0.025, 0.145  # MTracker, seed 003 sec. 5.1

    def compute(self, observation: Observation) -> ControlOutput:
        poses = checked_poses(observation, self._n)
        n, t = len(poses), float(observation.t)
        cmd = np.zeros((n, 2))
        target = np.zeros((n, 2))
        info = {k: np.zeros(n) for k in INFO_KEYS}
        xy = poses[:, :2]
        r0 = self.leader.state(t)
        for i in range(n):
            if i == 0:
                pred, (v_p, w_p) = r0[:3], r0[3:5]
            else:
                known = np.asarray(observation.known(i, i - 1), dtype=float)
                pred, v_p, w_p = poses[i - 1], float(known[3]), float(known[4])
            dx, dy = self.displacement(i)
            target[i] = pred[0] - dx, pred[1] - dy
            others = np.delete(xy, i, axis=0)
            dmin = float(np.min(np.hypot(*(others - xy[i]).T))) if n > 1 else math.inf
            info["dmin"][i] = dmin if n > 1 else 0.0
            grad = (0.0, 0.0)
            if self.avoidance:
                gx, gy, a = apf_gradient(i, xy, self.p.r_bar, self.p.R_bar)
                grad = (gx, gy)
                info["avoidance"][i] = a
                inside = dmin < self.p.R_bar  # Assumption 2: in another robot's region
                live = (float(pred[0]), float(pred[1]), float(pred[2]))
                if inside:
                    if not self._frozen[i] or t - self._refresh[i] >= self.p.t_u - 1e-9:
                        self._held[i], self._refresh[i] = live, t
                    self._frozen[i] = True
                    held = self._held[i]
                    assert held is not None  # set when the freeze began
                    pred, v_p, w_p = held, 0.0, 0.0
                else:
                    self._frozen[i], self._held[i] = False, None
                info["freeze"][i] = float(inside)
            v, w, terms = chain_law(pred, poses[i], (dx, dy), v_p, w_p, grad, self.p.k1, self.p.k2,
                                    self.p.k3)
            for key, value in terms.items():
                info[key][i] = value
            v, fired = minimum_speed(v, self.p.v_t)
            info["assumption4"][i] = float(fired)
            r, b = self._geometry(i)
            v, w, demand = wheel_limited(v, w, r, b, self.p.wheel_limit)
            info["wheel_demand"][i] = demand
            cmd[i] = v, w
        return ControlOutput(cmd=cmd, target=target, info=info)

    # --- theory ----------------------------------------------------------------------
    def formation_offsets(self, n: int) -> np.ndarray:
        """[n, 2] place of each robot relative to R0 at zero error: −Σ_{k≤i} d^{k−1,k}."""
        d = np.array([self.displacement(i) for i in range(n)])
        return -np.cumsum(d, axis=0)

    def feasibility(self) -> FeasibilityReport:
        """Assumption 1 (every pair outside R̄ at zero error), R̄ > r̄, k1, k2, k3 > 0, v_t > 0
        and, once reset, t_u larger than the control period."""
        conds = [Condition.check("R_bar > r_bar", "seed 003 sec. 3 R_bar", self.p.R_bar, ">",
                                 self.p.r_bar, "m")]
        for k in ("k1", "k2", "k3"):
            conds.append(Condition.check(f"{k} > 0", f"seed 003 (14) {k}", getattr(self.p, k), ">",
                                         0.0, self.PARAMS[k].unit))
        conds.append(Condition.check("v_t > 0", "seed 003 Assumption 4", self.p.v_t, ">", 0.0, "m/s"))
        n = self._n if self._n is not None else max(len(self.robots), 2)
        off = self.formation_offsets(n)
        gaps = [float(np.hypot(*(off[i] - off[j]))) for i in range(n) for j in range(i)]
        conds.append(Condition.check(
            "min pair distance at zero error > R_bar", "seed 003 Assumption 1", min(gaps), ">",
            self.p.R_bar, f"m; {n} robots, d = ({self.p.d_x:g}, {self.p.d_y:g}) m"))
        if self._n is not None and self._dt > 0:
            conds.append(Condition.check("t_u > control period", "seed 003 Assumption 2 t_u",
                                         self.p.t_u, ">", self._dt, "s; 'relatively large'"))
        title = (f"seed 003 APF chain (k1 = {self.p.k1:g}, k2 = {self.p.k2:g}, k3 = {self.p.k3:g}, "
                 f"r_bar = {self.p.r_bar:g} m, R_bar = {self.p.R_bar:g} m, v_t = {self.p.v_t:g} m/s, "
                 f"t_u = {self.p.t_u:g} s, avoidance {'on' if self.avoidance else 'off'})")
        return FeasibilityReport(title, conds)
