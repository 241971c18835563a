"""Decentralized leader–follower control under field-of-view constraints, with unknown-obstacle
avoidance and leader-loss recovery: seed 004 (diploma thesis, after its reference [1]).

Each follower F sees the robot it follows, L (its ``leaders_of(i)[0]``: the leader robot or
another follower, e.g. Study B's snake F2 → F1 → L), only through its on-board camera
(`formation_mj.control.camera`): range ρ [m] and bearing α [rad] of L in F's frame, and the
nearest obstacle point in view out to ρ_o,sen (ρ_o [m], α_o [rad]); besides, only its own
pose and velocity, never L's true pose, never a message. Implements:

- §3.1 tracking: the barriers B_ρ, B_α (3.1)-(3.4) on [ρ_min, ρ_max] × [α_min, α_max], the law
  (3.5)-(3.6) (δ_ρ, δ_α, k_ρ, k_α > 0; ū_L [m/s] the bound of L's speed) with the pair's
  kinematics (2.8)-(2.9), the gain conditions (3.7)-(3.12); saturation at ±ū_F, ±ω̄_F.
- §3.2 avoidance: the regions R_TF, R_TB, R_SF, R_SB (3.13)-(3.18), the bearing barrier (3.19)
  with critical angle α_od [rad], the avoidance velocities (3.20)-(3.23), Tables 1 and 2.
- §3.3 leader loss: the frame {T} of the last detection (3.24), the straight path to L's last
  detected position and virtual-target path following (3.25)-(3.36); F stops at the goal.

Readings the extraction forced (one line each; the argument and the numbers are on the seed
004 page of the docs, docs/gen/papers/s004_fov.md):

- (3.1)-(3.2), garbled: read as quadratic barriers normalized by each side's span.
- (2.9)'s −(u_F/ρ) sin α: read +, as derived from (2.7) and cancelled by (3.6).
- (3.8) as printed (the tables satisfy it); the report's note gives the stricter bound.
- (3.30)'s cos ᵀθ_F: read cos ᵛθ_F, the heading relative to the path.
- Beyond the thesis: F remembers the obstacle points it saw for ``obstacle_memory`` [s]
  (Table 1 needs the regions behind F; 0 is the bare camera contract).

``info`` (one number per robot, finite): visible, rho, alpha, mode (0 tracking, 1 avoiding,
2 recovering, 3 stopped; −1 leader robots), recovering, region (0 none, 1-4 R_TF, R_TB, R_SF,
R_SB), obstacle_seen, obstacle_remembered, obstacle_distance, obstacle_bearing, u_law,
omega_law, saturated, B_rho, B_alpha, path_l. The law is homogeneous in time
(`formation_mj.pipeline.time_scale`).

Table (``[controller]``), defaults = seed 004 Study A (Tables 3-6)::

    name = "s004_fov"
    rho_min = 0.6            # m; every PARAMS key may be given here (angles in rad)
    ...
    leader = {kind = "sine_turn", v = 0.2, amplitude = 0.09, frequency = 0.05}
    followers = [{follower = 1, leader = 0},
                 {follower = 2, leader = 1, u_F_bar = 1.3, u_L_bar = 0.8, k_rho = 0.0024}]

``followers`` (optional; default: robot i ≥ 1 follows robot i − 1) gives each follower its
predecessor and per-follower values of the non-camera parameters (Tables 8-10); the camera
parameters are common (`CameraSpec`); a follower led by a follower takes that one's ū_F as ū_L.
Studies A-C: envs/s004_study_{a,b,c}.toml (docs/gen/papers/s004_fov.md).
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from formation_mj.control.camera import CameraSpec
from formation_mj.control.controllers.base import (
    IDLE_LEADER,
    ControllerParams,
    ControlOutput,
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
from formation_mj.errors import ConfigError
from formation_mj.maths import wrap_angle
from formation_mj.validation import check_keys

# region codes (3.13)
NONE, R_TF, R_TB, R_SF, R_SB = 0, 1, 2, 3, 4
REGION_NAMES = {NONE: "none", R_TF: "R_TF", R_TB: "R_TB", R_SF: "R_SF", R_SB: "R_SB"}
# mode codes
IDLE, TRACKING, AVOIDING, RECOVERING, STOPPED = -1, 0, 1, 2, 3
MODE_NAMES = {IDLE: "idle", TRACKING: "tracking", AVOIDING: "avoiding",
              RECOVERING: "recovering", STOPPED: "stopped"}
INFO_KEYS = ("visible", "rho", "alpha", "mode", "recovering", "region", "obstacle_seen",
             "obstacle_distance", "obstacle_bearing", "obstacle_remembered", "u_law", "omega_law",
             "saturated", "B_rho", "B_alpha", "path_l")
CAMERA_KEYS = ("rho_min", "rho_max", "alpha_min", "alpha_max", "rho_o_sen")
FOLLOWER_KEYS = ("follower", "leader")
_SQRT3_2_9 = 2.0 * math.sqrt(3.0) / 9.0  # max of tanh(y)(1 - tanh²y), (3.36)


# --- barrier functions (3.1)-(3.4), (3.19) -------------------------------------------------

def barrier(x: float, x_d: float, x_min: float, x_max: float, beta: float) -> float:
    """B(x) of seed 004 (3.1)/(3.2) (read as the quadratic about x_d normalized by each side's
    span): β (x − x_d)²/(x_max − x_d)² above x_d, β (x − x_d)²/(x_d − x_min)² below."""
    span = (x_max - x_d) if x > x_d else (x_d - x_min)
    return beta * (x - x_d) ** 2 / span ** 2


def barrier_gradient(x: float, x_d: float, x_min: float, x_max: float, beta: float) -> float:
    """∇B = dB/dx of (3.1)/(3.2): 2β (x − x_d)/span² (span of the side x is on)."""
    span = (x_max - x_d) if x > x_d else (x_d - x_min)
    return 2.0 * beta * (x - x_d) / span ** 2


def obstacle_barrier(alpha_o: float, alpha_od: float, beta: float) -> float:
    """B_αo(α_o) of seed 004 (3.19); 0 outside [−α_od, α_od]."""
    if alpha_o > alpha_od or alpha_o < -alpha_od:
        return 0.0
    if alpha_o > 0.0:
        return beta * (alpha_o - alpha_od) ** 2 / alpha_od ** 2
    return beta * (alpha_o + alpha_od) ** 2 / alpha_od ** 2


def obstacle_barrier_gradient(alpha_o: float, alpha_od: float, beta: float) -> float:
    """∇B_αo = dB_αo/dα_o of (3.19) [1/rad]: 2β(α_o − α_od)/α_od² for 0 < α_o ≤ α_od (≤ 0),
    2β(α_o + α_od)/α_od² for −α_od ≤ α_o ≤ 0 (≥ 0), 0 beyond α_od."""
    if alpha_o > alpha_od or alpha_o < -alpha_od:
        return 0.0
    if alpha_o > 0.0:
        return 2.0 * beta * (alpha_o - alpha_od) / alpha_od ** 2
    return 2.0 * beta * (alpha_o + alpha_od) / alpha_od ** 2


# --- the laws -----------------------------------------------------------------------------

def tracking_u(rho: float, alpha: float, p: Mapping[str, float]) -> float:
    """u_F,t [m/s] of seed 004 (3.5)."""
    g = barrier_gradient(rho, p["rho_d"], p["rho_min"], p["rho_max"], p["beta_rho"])
    return (p["k_rho"] * g + p["u_L_bar"] * math.tanh(p["u_L_bar"] * g / p["delta_rho"])) \
        / math.cos(alpha)


def tracking_omega(rho: float, alpha: float, u_F: float, p: Mapping[str, float]) -> float:
    """ω_F,t [rad/s] of seed 004 (3.6), u_F [m/s] the linear command applied."""
    g = barrier_gradient(alpha, p["alpha_d"], p["alpha_min"], p["alpha_max"], p["beta_alpha"])
    return (u_F / rho) * math.sin(alpha) \
        + (p["u_L_bar"] / rho) * math.tanh(p["u_L_bar"] * g / (rho * p["delta_alpha"])) \
        + p["k_alpha"] * g


def region_of(rho_o: float, alpha_o: float, p: Mapping[str, float]) -> int:
    """The region (3.13) of an obstacle point at distance ρ_o [m], bearing α_o [rad] in {F}."""
    if not rho_o <= p["rho_o_sen"]:
        return NONE
    front = abs(alpha_o) <= 0.5 * math.pi
    if rho_o <= p["rho_o_safe"]:
        return R_SF if front else R_SB
    return R_TF if front else R_TB


def avoidance_omega(alpha_o: float, p: Mapping[str, float]) -> float:
    """ω_F,a [rad/s] = k_αo ∇B_αo, seed 004 (3.21)."""
    return p["k_alpha_o"] * obstacle_barrier_gradient(alpha_o, p["alpha_od"], p["beta_alpha_o"])


def switch(region: int, u_b: float, w_b: float, alpha_o: float,
           p: Mapping[str, float]) -> tuple[float, float]:
    """(u_F, ω_F) of seed 004 Table 1 (Table 2 with the path-following part as (u_b, ω_b))."""
    if region == R_TF:
        return u_b, min(w_b + avoidance_omega(alpha_o, p), p["omega_F_bar"])
    if region == R_SF:
        return 0.0, avoidance_omega(alpha_o, p)
    if region == R_SB:
        return p["u_avoid"], 0.0                                    # (3.20)
    return u_b, w_b                                                 # R_TB, none


def path_following(y: float, v_theta: float, p: Mapping[str, float]) -> float:
    """ω_F,p [rad/s] of seed 004 (3.32)-(3.34) at lateral error ᵛy_F [m] and heading error
    ᵛθ_F [rad], with u_F,p = u_follow (3.31)."""
    u = p["u_follow"]
    th = math.tanh(p["beta_delta"] * y)
    delta = -p["theta_delta"] * th                                  # (3.33)
    y_dot = u * math.sin(v_theta)                                   # (3.28)
    delta_dot = -p["theta_delta"] * (1.0 - th * th) * p["beta_delta"] * y_dot   # (3.34)
    e = v_theta - delta
    ratio = (math.sin(v_theta) - math.sin(delta)) / e if abs(e) > 1e-9 else math.cos(delta)
    ty = math.tanh(y)
    return delta_dot - p["gamma"] * ty * (1.0 - ty * ty) * u * ratio - p["k2"] * math.tanh(e)


def saturate(u: float, w: float, p: Mapping[str, float]) -> tuple[float, float, bool]:
    """(u, ω) clipped to |u| ≤ ū_F, |ω| ≤ ω̄_F (2.16), and whether the clip acted."""
    uc = min(max(u, -p["u_F_bar"]), p["u_F_bar"])
    wc = min(max(w, -p["omega_F_bar"]), p["omega_F_bar"])
    return uc, wc, (uc != u or wc != w)


# --- leader-loss memory -------------------------------------------------------------------

@dataclass
class LossPath:
    """The straight path of the leader-loss strategy in {T} (3.24): origin pose of {T} in the
    world as F measured itself (x, y [m], θ [rad]), the goal ᵀp_L [m] and the arc length l."""

    x_T: float
    y_T: float
    theta_T: float
    goal_x: float
    goal_y: float
    l: float = 0.0
    reached: bool = False

    @property
    def length(self) -> float:
        return math.hypot(self.goal_x, self.goal_y)

    @property
    def psi(self) -> float:
        """ᵀθ_V [rad]: the direction of the straight path."""
        return math.atan2(self.goal_y, self.goal_x)

    def in_T(self, pose: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
        """(ᵀx_F, ᵀy_F, ᵀθ_F) of F's measured world pose (3.25)."""
        dx, dy = pose[0] - self.x_T, pose[1] - self.y_T
        c, s = math.cos(self.theta_T), math.sin(self.theta_T)
        return c * dx + s * dy, -s * dx + c * dy, float(pose[2]) - self.theta_T

    def goal_world(self) -> tuple[float, float]:
        c, s = math.cos(self.theta_T), math.sin(self.theta_T)
        return (self.x_T + c * self.goal_x - s * self.goal_y,
                self.y_T + s * self.goal_x + c * self.goal_y)

    def errors(self, pose: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
        """(ᵛx_F, ᵛy_F [m], ᵛθ_F [rad, wrapped]) of (3.27), (3.29)."""
        tx, ty, tth = self.in_T(pose)
        psi = self.psi
        c, s = math.cos(psi), math.sin(psi)
        dx, dy = tx - self.l * c, ty - self.l * s
        return c * dx + s * dy, -s * dx + c * dy, float(wrap_angle(tth - psi))


# --- the controller -----------------------------------------------------------------------

_DEG = math.pi / 180.0


# --- in follow_v0: seed 004 Study C -------------------------------------------------------
@functools.lru_cache(maxsize=1)
def _study_c_file() -> dict[str, Any]:
    import tomllib

    from formation_mj.resources import shipped_scenario

    path = shipped_scenario("s004_study_c")
    assert path is not None  # a shipped file (tests/test_scenario_files.py)
    with open(path, "rb") as fh:
        return tomllib.load(fh)


def study_c_data() -> dict[str, Any]:
    """envs/s004_study_c.toml as a dict (read once; a fresh copy each call)."""
    return copy.deepcopy(_study_c_file())


def study_c_setup() -> dict[str, Any]:
    """follow_v0's keywords for seed 004 Study C, read from envs/s004_study_c.toml (the one
    definition of its corridor, leader path and camera): one Burger follower at ρ_d, α_d
    (the dphi family: the leader seen at (ρ_d, α_d) in the follower's frame) behind a leader
    Burger, the field-of-view camera of Table 11, the corridor's non-convex obstacles;
    kinematic (the thesis's 0.25 m/s leader is beyond a MuJoCo Burger)."""
    data = study_c_data()
    ctrl = data["controller"]
    leader = data["robots"][0]["pose"]
    return {"family": "dphi", "robot": data["robots"][1]["type"], "n_followers": 1,
            "d_d": ctrl["rho_d"], "phi_d": ctrl["alpha_d"], "backend": data["backend"],
            "control_dt": data["control_dt"],
            "max_cycles": int(round(data["duration"] / data["control_dt"])),
            "leader": {**ctrl["leader"], "pose": list(leader)},
            "camera": {"rho_min": ctrl["rho_min"], "rho_max": ctrl["rho_max"],
                       "alpha_min": ctrl["alpha_min"], "alpha_max": ctrl["alpha_max"],
                       "obstacle_range": ctrl["rho_o_sen"]},
            "obstacles": data["obstacles"], "start_lag": 0.0}


def s004_follow_gains() -> dict[str, float]:
    """Seed 004 Study C's gains (Tables 12-14, from envs/s004_study_c.toml): every numeric
    parameter of its ``[controller]`` but the camera's limits and ρ_d, α_d, which the env
    gives."""
    table = study_c_data()["controller"]
    skip = {"name", "leader", "followers", "rho_min", "rho_max", "alpha_min", "alpha_max",
            "rho_o_sen", "rho_d", "alpha_d"}
    return {k: float(v) for k, v in table.items() if k not in skip}


def _follow_parts(env, params: dict[str, Any], field: str) -> list:
    """One seed 004 controller over every robot: the env's camera limits (ρ, α, ρ_o,sen),
    each follower's (ρ_d, α_d) = the env's (d_i, φ_i) (the dphi family), Study C's gains
    under ``params``; the feasibility report checks the env's leader motion."""
    spec = env.params["camera"]
    if spec is None:
        raise ConfigError(field, "s004_fov sees its leader through the env's camera: build the "
                                 "env with camera={...} (controller='s004_fov' sets Study C's)")
    formation = env.formation
    limits = {"rho_min": spec.rho_min, "rho_max": spec.rho_max, "alpha_min": spec.alpha_min,
              "alpha_max": spec.alpha_max, "rho_o_sen": spec.obstacle_range}
    followers = [{"follower": i + 1, "leader": int(j), "rho_d": formation.first[i],
                  "alpha_d": formation.second[i]} for i, j in enumerate(formation.follows)]
    table = {"name": FOVFollower.name, **s004_follow_gains(), **params, **limits,
             "leader": IDLE_LEADER, "followers": followers}
    n = formation.n + 1
    controller = FOVFollower.from_table(table, None, None, [env.robot] * n, field=field)
    controller.motions = {0: env.motion}  # the env's leader: checked against u_L_bar
    return [(controller, tuple(range(n)), {i + 1: i + 1 for i in range(formation.n)})]


@dataclass(frozen=True, kw_only=True)
class FOVParams(ControllerParams):
    """The parameters of `FOVFollower` (see its docstring)."""

    # Table 3: specifications (2.10)-(2.14)
    rho_min: float = param(0.6, "m", "lower bound of rho = max{d_min, d_safe}, seed 004 (2.10), "
                                     "(2.12), (3.1)", high=1e3)
    rho_max: float = param(2.5, "m", "upper bound of rho = d_max, seed 004 (2.10), (2.13), (3.1)",
                           high=1e3)
    alpha_min: float = param(-35.0 * _DEG, "rad", "lower bound of the bearing alpha (field of view), "
                                                  "seed 004 (2.11), (3.2)", low=-math.pi / 2,
                             high=0.0, high_inclusive=False)
    alpha_max: float = param(35.0 * _DEG, "rad", "upper bound of the bearing alpha (field of view), "
                                                 "seed 004 (2.11), (3.2)", high=math.pi / 2,
                             high_inclusive=False)
    rho_d: float = param(1.0, "m", "desired distance rho_d, seed 004 (3.1)", high=1e3)
    alpha_d: float = param(0.0, "rad", "desired bearing alpha_d, seed 004 (3.2)", low=-math.pi / 2,
                           high=math.pi / 2, low_inclusive=False, high_inclusive=False)
    rho_o_safe: float = param(0.3, "m", "safe distance to obstacles rho_o,safe, seed 004 (2.14), "
                                        "(3.13)", high=1e3)
    # Table 4: leader tracking
    u_L_bar: float = param(0.3, "m/s", "bound of the followed robot's speed u_L known to F, seed "
                                       "004 (2.16), (3.5)-(3.8)", high=100.0)
    u_F_bar: float = param(0.8, "m/s", "bound of F's speed, seed 004 (2.16), (3.7)", high=100.0)
    omega_L_bar: float = param(2.0, "rad/s", "bound of the followed robot's yaw rate, seed 004 "
                                             "(2.16) (not used by the law)", high=100.0)
    omega_F_bar: float = param(2.0, "rad/s", "bound of F's yaw rate, seed 004 (2.16), (3.8), (3.23), "
                                             "(3.36)", high=100.0)
    beta_rho: float = param(10.0, "-", "barrier height beta_rho = B_rho(rho_min) = B_rho(rho_max), "
                                       "seed 004 (3.1), (3.3)", high=1e6)
    beta_alpha: float = param(1.0, "-", "barrier height beta_alpha, seed 004 (3.2), (3.4)", high=1e6)
    k_rho: float = param(0.0068, "m^2/s", "distance gain k_rho, seed 004 (3.5), bound (3.7)",
                         high=1e3)
    k_alpha: float = param(0.39, "rad^2/s", "bearing gain k_alpha, seed 004 (3.6), bound (3.8)",
                           high=1e3)
    delta_rho: float = param(0.35, "m^2/s", "smoothing delta_rho of the tanh in seed 004 (3.5)",
                             high=1e3)
    delta_alpha: float = param(0.1, "m rad/s", "smoothing delta_alpha of the tanh in seed 004 (3.6)",
                               high=1e3)
    # Table 5: unknown-obstacle avoidance
    rho_o_sen: float = param(0.5, "m", "sensitive range rho_o,sen for obstacles (also the camera's "
                                       "obstacle range), seed 004 (3.13), (3.18)", high=1e3)
    beta_alpha_o: float = param(1.0, "-", "obstacle barrier height beta_alpha_o, seed 004 (3.19)",
                                high=1e6)
    k_alpha_o: float = param(1.0, "rad^2/s", "obstacle bearing gain k_alpha_o, seed 004 (3.21), "
                                             "bound (3.23)", high=1e3)
    alpha_od: float = param(120.0 * _DEG, "rad", "critical bearing alpha_od, seed 004 (3.19)",
                            high=math.pi)
    u_avoid: float = param(0.3, "m/s", "escape speed u_avoid in R_SB, seed 004 (3.20), bound (3.22)",
                           high=100.0)
    # Table 6: leader-loss reaction
    k1: float = param(1.0, "1/s", "virtual-target progression gain k_1, seed 004 (3.30)", high=1e3)
    k2: float = param(1.0, "rad/s", "heading gain k_2, seed 004 (3.32), (3.36)", high=1e3)
    gamma: float = param(1.0, "rad/m", "lateral gain gamma, seed 004 (3.32), (3.36)", high=1e3)
    u_follow: float = param(0.3, "m/s", "path-following speed u_follow = u_F,p, seed 004 (3.31), "
                                        "bound (3.35)", high=100.0)
    theta_delta: float = param(math.pi / 2, "rad", "approach-angle bound theta_delta, seed 004 "
                                                   "(3.33)",
                               high=math.pi)
    beta_delta: float = param(1.0, "1/m", "approach-angle slope beta_delta, seed 004 (3.33) (lost "
                                          "from Table 6; Tables 10, 14 give 1)", high=1e3)
    obstacle_memory: float = param(10.0, "s", "how long F remembers the obstacle points it saw "
                                              "(in its own odometry frame) so that Table 1's "
                                              "regions behind it exist; 0: only the current "
                                              "in-view point (not in seed 004, see the docstring)",
                                   low=0.0, low_inclusive=True, high=1e4)
    goal_tolerance: float = param(0.05, "m", "F has reached the last detected leader position "
                                             "within this distance (not in seed 004)", high=10.0)


class FOVFollower(LeaderRobots):
    """Seed 004 §3: followers under field-of-view constraints (3.1)-(3.12), multiregional
    avoidance of unknown obstacles (Table 1, (3.13)-(3.23)), leader-loss path following
    (Table 2, (3.24)-(3.36)); leader robots on an open-loop motion.

    Args:
        pairs: (follower, the robot it follows) per follower, 0-based robot indices.
        motions: {leader robot index: its motion (`formation_mj.control.leaders`)}.
        per_follower: {follower: {parameter: value}} overrides of the non-camera `PARAMS`.
        **params: the `FOVParams` fields by name (defaults: seed 004 Study A, Tables 3-6).
    """

    name = "s004_fov"
    equations = "seed 004 (3.1)-(3.36), Tables 1-2"
    follow = FollowSetup("dphi", study_c_setup, _follow_parts, summary=(
        "one field-of-view controller over every robot, seeing through the env's camera "
        "(``env.camera_sample``), its (ρ_d, α_d) the env's (d, φ), Study C's gains "
        "(`s004_follow_gains`)"), source="envs/s004_study_c.toml")
    needs_camera = True
    params_type = FOVParams
    p: FOVParams
    TABLE_KEYS = ("leader", "followers")

    def __init__(self, pairs: Sequence[tuple[int, int]], motions: Mapping[int, Any],
                 per_follower: Mapping[int, Mapping[str, float]] | None = None, **params: float):
        self.pairs = [(int(f), int(j)) for f, j in pairs]
        self.motions = dict(motions)
        self.set_params(params)
        self._leader = {f: j for f, j in self.pairs}
        per_follower = {int(f): dict(v) for f, v in (per_follower or {}).items()}
        for f, values in per_follower.items():
            if f not in self._leader:
                raise ValueError(f"per-follower values for robot {f}, which is no follower")
            bad = sorted(set(values) - (set(self.PARAMS) - set(CAMERA_KEYS)))
            if bad:
                raise TypeError(f"per-follower parameter(s) {bad} not allowed (camera parameters "
                                f"are common: {', '.join(CAMERA_KEYS)})")
        self.per_follower = per_follower
        self._n = None
        self._pose0 = None

    # --- building ---------------------------------------------------------------------
    @classmethod
    def build(cls, table, params, reference, formation, robots, field) -> Self:
        n = len(robots)
        raw = table.get("followers")
        overrides: dict[int, dict[str, float]] = {}
        if raw is None:
            pairs = [(i, i - 1) for i in range(1, n)]
        else:
            if not isinstance(raw, list) or not raw or not all(isinstance(p, dict) for p in raw):
                raise ConfigError(f"{field}.followers", "expected a non-empty array of tables "
                                                        "{follower, leader, ...parameters}")
            allowed = FOLLOWER_KEYS + tuple(k for k in cls.PARAMS if k not in CAMERA_KEYS)
            pairs = []
            seen: dict[int, int] = {}  # follower -> the robot it follows
            for k, p in enumerate(raw):
                where = f"{field}.followers[{k}]"
                check_keys(where, p, allowed)
                f, j = follower_pair(where, p, FOLLOWER_KEYS, n, seen)
                seen[f] = j
                pairs.append((f, j))
                overrides[f] = {key: cls.PARAMS[key].read(f"{where}.{key}", value)
                                for key, value in p.items() if key not in FOLLOWER_KEYS}
            check_chains(f"{field}.followers", seen)
        followers = {f for f, _ in pairs}
        roots = [i for i in range(n) if i not in followers]
        _check_ordering(field, params)
        for k, (f, _) in enumerate(pairs):
            if overrides.get(f):
                _check_ordering(f"{field}.followers[{k}]", {**params, **overrides[f]})
        motions = leader_motions(table, field, roots, smooth=True)
        return cls(pairs, motions, overrides, **params)

    # --- camera and graph -------------------------------------------------------------
    def camera_spec(self) -> CameraSpec:
        """The followers' camera from the parameters: ρ_min, ρ_max, α_min, α_max (2.10)-(2.11)
        and the obstacle range ρ_o,sen (3.13)."""
        return CameraSpec(rho_min=self.p.rho_min, rho_max=self.p.rho_max, alpha_min=self.p.alpha_min,
                          alpha_max=self.p.alpha_max, obstacle_range=self.p.rho_o_sen)

    def leaders_of(self, i: int) -> tuple[int, ...]:
        j = self._leader.get(int(i))
        return () if j is None else (j,)

    def follower_params(self, f: int) -> dict[str, float]:
        """Every parameter as follower ``f`` uses it (the common values and its own)."""
        return {**self.params(), **self.per_follower.get(int(f), {})}

    # --- run ----------------------------------------------------------------------------
    def reset(self, n_robots: int, dt: float, observation: Observation | None = None) -> None:
        n = int(n_robots)
        used = set(self._leader) | set(self._leader.values()) | set(self.motions)
        if used and max(used) >= n:
            raise ValueError(f"robot index {max(used)} for {n} robots")
        self._reset_leaders(n, observation)
        self._dt = float(dt)
        self._p = {f: self.follower_params(f) for f, _ in self.pairs}
        self._last: dict[int, tuple[float, float, np.ndarray]] = {}  # f -> (ρ, α, own pose)
        self._path: dict[int, LossPath | None] = {f: None for f, _ in self.pairs}
        self._was_visible = {f: False for f, _ in self.pairs}
        self._memory: dict[int, list[tuple[float, float, float]]] = {f: [] for f, _ in self.pairs}
        self.losses: dict[int, list[float]] = {f: [] for f, _ in self.pairs}   # times [s] L was lost
        self.regains: dict[int, list[float]] = {f: [] for f, _ in self.pairs}  # ... found again

    def compute(self, observation: Observation) -> ControlOutput:
        poses = checked_poses(observation, self._n)
        t = float(observation.t)
        cmd, target = self._leader_rows(t, poses)
        info = {k: np.zeros(len(poses)) for k in INFO_KEYS}
        info["mode"][:] = IDLE
        cam = observation.extras.get("camera")
        if cam is None:
            if self.pairs:
                raise RuntimeError("s004_fov needs observation.extras['camera'] (the runner passes "
                                   "it to controllers with needs_camera)")
            cam = {}
        targets = cam.get("target")
        for f, j in self.pairs:
            if targets is not None and int(targets[f]) != j:
                raise ValueError(f"robot {f}'s camera watches robot {int(targets[f])}, but it "
                                 f"follows robot {j} (leaders_of)")
            p = self._p[f]
            row = {k: cam[k][f] for k in ("visible", "rho", "alpha", "obstacle_seen",
                                          "obstacle_distance", "obstacle_bearing")}
            out = self._follower(f, p, poses[f], row, t)
            cmd[f] = out.pop("cmd")
            target[f] = out.pop("target")
            for key, value in out.items():
                info[key][f] = value
        return ControlOutput(cmd=cmd, target=target, info=info)

    def _follower(self, f: int, p: Mapping[str, float], pose: np.ndarray, row: Mapping[str, Any],
                  t: float) -> dict[str, Any]:
        visible = bool(row["visible"])
        rec: dict[str, Any] = {"visible": float(visible)}
        # obstacle (3.13)-(3.17): the camera's in-view point, or a nearer remembered one
        x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
        seen = bool(row["obstacle_seen"]) and math.isfinite(float(row["obstacle_distance"]))
        rho_o = float(row["obstacle_distance"]) if seen else math.inf
        alpha_o = float(row["obstacle_bearing"]) if seen else 0.0
        remembered = False
        if p["obstacle_memory"] > 0.0:
            rho_m, alpha_m = self._remember(f, t, x, y, th, rho_o if seen else None, alpha_o,
                                            p["obstacle_memory"])
            if rho_m < rho_o:
                rho_o, alpha_o, remembered = rho_m, alpha_m, True
        known = seen or remembered
        region = region_of(rho_o, alpha_o, p) if known else NONE
        rec.update(obstacle_seen=float(seen), region=float(region),
                   obstacle_distance=min(rho_o, p["rho_o_sen"]) if known else p["rho_o_sen"],
                   obstacle_bearing=alpha_o if known else 0.0,
                   obstacle_remembered=float(remembered))
        if visible:
            rho, alpha = float(row["rho"]), float(row["alpha"])
            if not self._was_visible[f] and f in self._last:  # found again
                self.regains[f].append(t)
            self._path[f] = None
            self._last[f] = (rho, alpha, np.array([x, y, th]))
            self._was_visible[f] = True
            # (3.5)-(3.6), with u_F the applied (saturated) u_F,t in (3.6)
            u_t = tracking_u(rho, alpha, p)
            u_applied = min(max(u_t, -p["u_F_bar"]), p["u_F_bar"])
            w_t = tracking_omega(rho, alpha, u_applied, p)
            u_b, w_b, base_mode = u_t, w_t, TRACKING
            g = rho - p["rho_d"]
            target = (x + g * math.cos(th + alpha), y + g * math.sin(th + alpha))
            recovering = False
        else:
            if self._was_visible[f]:  # L lost now: {T} at the last detection (3.24)
                rho_l, alpha_l, pose_l = self._last[f]
                self._path[f] = LossPath(float(pose_l[0]), float(pose_l[1]), float(pose_l[2]),
                                         rho_l * math.cos(alpha_l), rho_l * math.sin(alpha_l))
                self.losses[f].append(t)
            self._was_visible[f] = False
            rho, alpha = self._last[f][:2] if f in self._last else (0.0, 0.0)
            path = self._path[f]
            recovering = False
            if path is not None and not path.reached:
                u_b, w_b = self._path_step(path, pose, p)
                recovering = not path.reached
            if path is None or not recovering:
                u_b, w_b, base_mode = 0.0, 0.0, STOPPED
                target = (x, y)
            else:
                base_mode = RECOVERING
                target = path.goal_world()
        u, w = switch(region, u_b, w_b, alpha_o, p)
        mode = AVOIDING if region in (R_TF, R_SF, R_SB) else base_mode
        uc, wc, sat = saturate(u, w, p)
        current = self._path[f]
        rec.update(rho=rho, alpha=alpha, mode=float(mode), recovering=float(recovering),
                   u_law=u, omega_law=w, saturated=float(sat), cmd=(uc, wc), target=target,
                   path_l=current.l if current is not None else 0.0)
        if f in self._last:
            rec["B_rho"] = barrier(rho, p["rho_d"], p["rho_min"], p["rho_max"], p["beta_rho"])
            rec["B_alpha"] = barrier(alpha, p["alpha_d"], p["alpha_min"], p["alpha_max"],
                                     p["beta_alpha"])
        return rec

    def _remember(self, f: int, t: float, x: float, y: float, th: float, rho_o: float | None,
                  alpha_o: float, horizon: float) -> tuple[float, float]:
        """Add the camera's obstacle point (if any) to follower ``f``'s memory (world frame
        of its own pose measurement), forget points older than ``horizon`` [s], and return
        (distance [m], bearing [rad] in {F}) of the nearest remembered point (inf, 0 if none)."""
        mem = self._memory[f]
        if rho_o is not None:
            mem.append((t, x + rho_o * math.cos(th + alpha_o), y + rho_o * math.sin(th + alpha_o)))
        while mem and t - mem[0][0] > horizon + 1e-9:
            mem.pop(0)
        if not mem:
            return math.inf, 0.0
        pts = np.asarray(mem)[:, 1:]
        d = np.hypot(pts[:, 0] - x, pts[:, 1] - y)
        k = int(np.argmin(d))
        bearing = float(wrap_angle(math.atan2(pts[k, 1] - y, pts[k, 0] - x) - th))
        return float(d[k]), bearing

    def _path_step(self, path: LossPath, pose: np.ndarray, p: Mapping[str, float]
                   ) -> tuple[float, float]:
        """(u_F,p, ω_F,p) of (3.31)-(3.32) on ``path``; advances l by (3.30) over one control
        period; marks the path reached at the goal."""
        tx, ty, _ = path.in_T(pose)
        along = tx * math.cos(path.psi) + ty * math.sin(path.psi)
        if math.hypot(tx - path.goal_x, ty - path.goal_y) <= p["goal_tolerance"] \
                or along >= path.length:
            path.reached = True
            return 0.0, 0.0
        vx, vy, vth = path.errors(pose)
        u = p["u_follow"]                                            # (3.31)
        w = path_following(vy, vth, p)                               # (3.32)
        l_dot = u * math.cos(vth) + p["k1"] * vx                     # (3.30)
        path.l = min(max(path.l + l_dot * self._dt, 0.0), path.length)
        return u, w

    # --- theory ----------------------------------------------------------------------
    def feasibility(self) -> FeasibilityReport:
        """Per follower: the ordering of the limits (2.10)-(2.11), ū_F > ū_L, the gain bounds
        (3.7)-(3.8) with (3.9)-(3.12) as printed (the true supremum of |ω_F,t| in the note of
        (3.8)), (3.18), (3.22), (3.23), (3.35), (3.36); and for a follower of a leader robot,
        the leader motion's speed within ū_L. With several followers every label ends in
        `` robot <i>`` (e.g. ``report["seed 004 (3.7) robot 2"]``)."""
        conds: list[Condition] = []
        for f, j in self.pairs:
            suffix = f" robot {f}" if len(self.pairs) > 1 else ""
            who = f"(follows {j})" if suffix else f"robot {f} (follows {j})"
            conds += fov_conditions(self.follower_params(f), who, suffix)
            motion = self.motions.get(j)
            if motion is not None and hasattr(motion, "speed_sup"):
                conds.append(Condition.check(
                    f"{who}: sup |u_L| of leader robot {j} <= u_L_bar",
                    "seed 004 (2.16) u_L" + suffix,
                    motion.speed_sup(), "<=", self.follower_params(f)["u_L_bar"], "m/s"))
        title = (f"seed 004 FOV follower ({len(self.pairs)} follower(s); rho in [{self.p.rho_min:g}, "
                 f"{self.p.rho_max:g}] m, alpha in [{math.degrees(self.p.alpha_min):.4g}, "
                 f"{math.degrees(self.p.alpha_max):.4g}] deg)")
        return FeasibilityReport(title, conds)


def tracking_bounds(p: Mapping[str, float], grid: int = 201) -> dict[str, float]:
    """The quantities of (3.7)-(3.12): ξ_ρ, G_ρ, ξ_α (signed, as printed), G_α, the bounds on
    k_ρ and k_α; the k_α bound with max|sin α| in place of ξ_α (``k_alpha_max_abs_sin``);
    the term-by-term bounds of |u_F,t| (``u_sup``) and |ω_F,t| (``omega_bound``); and the
    maxima of |u_F,t| and |ω_F,t| (with u_F,t saturated in (3.6)) over a ``grid`` × ``grid``
    sampling of the field of view [ρ_min, ρ_max] × [α_min, α_max] (``u_max``, ``omega_max``)."""
    a_min, a_max = p["alpha_min"], p["alpha_max"]
    xi_rho = min(math.cos(a_min), math.cos(a_max))                                  # (3.9)
    G_rho = max(2 * p["beta_rho"] / (p["rho_max"] - p["rho_d"]),
                2 * p["beta_rho"] / (p["rho_d"] - p["rho_min"]))                     # (3.10)
    xi_alpha = min(math.sin(a_min), math.sin(a_max))                                # (3.11)
    G_alpha = max(2 * p["beta_alpha"] / (a_max - p["alpha_d"]),
                  2 * p["beta_alpha"] / (p["alpha_d"] - a_min))                      # (3.12)
    k_rho_max = (p["u_F_bar"] * xi_rho - p["u_L_bar"]) / G_rho                       # (3.7)
    k_alpha_max = (p["omega_F_bar"] * p["rho_min"] - p["u_L_bar"] - p["u_F_bar"] * xi_alpha) \
        / (G_alpha * p["rho_min"])                                                  # (3.8)
    sin_abs = max(abs(math.sin(a_min)), abs(math.sin(a_max)))
    u_sup = (p["k_rho"] * G_rho + p["u_L_bar"]) / xi_rho
    w_bound = (min(u_sup, p["u_F_bar"]) * sin_abs + p["u_L_bar"]) / p["rho_min"] \
        + p["k_alpha"] * G_alpha
    k_alpha_abs = (p["omega_F_bar"] * p["rho_min"] - p["u_L_bar"] - p["u_F_bar"] * sin_abs) \
        / (G_alpha * p["rho_min"])
    rho = np.linspace(p["rho_min"], p["rho_max"], grid)[:, None]
    alpha = np.linspace(a_min, a_max, grid)[None, :]
    span_r = np.where(rho > p["rho_d"], p["rho_max"] - p["rho_d"], p["rho_d"] - p["rho_min"])
    span_a = np.where(alpha > p["alpha_d"], a_max - p["alpha_d"], p["alpha_d"] - a_min)
    g_r = 2 * p["beta_rho"] * (rho - p["rho_d"]) / span_r ** 2
    g_a = 2 * p["beta_alpha"] * (alpha - p["alpha_d"]) / span_a ** 2
    u = (p["k_rho"] * g_r + p["u_L_bar"] * np.tanh(p["u_L_bar"] * g_r / p["delta_rho"])) \
        / np.cos(alpha)
    us = np.clip(u, -p["u_F_bar"], p["u_F_bar"])
    w = us / rho * np.sin(alpha) + p["u_L_bar"] / rho * np.tanh(
        p["u_L_bar"] * g_a / (rho * p["delta_alpha"])) + p["k_alpha"] * g_a
    return {"xi_rho": xi_rho, "G_rho": G_rho, "xi_alpha": xi_alpha, "G_alpha": G_alpha,
            "k_rho_max": k_rho_max, "k_alpha_max": k_alpha_max, "u_sup": u_sup,
            "omega_bound": w_bound, "k_alpha_max_abs_sin": k_alpha_abs,
            "u_max": float(np.max(np.abs(u))), "omega_max": float(np.max(np.abs(w)))}


def fov_conditions(p: Mapping[str, float], who: str = "F", suffix: str = "") -> list[Condition]:
    """The conditions of seed 004 for one follower's parameters ``p`` (see `feasibility`);
    ``suffix`` is appended to every equation label (e.g. `` robot 2``)."""
    return [Condition(c.name, c.equation + suffix, c.lhs, c.relation, c.rhs, c.holds, c.note)
            for c in _fov_conditions(p, who)]


def _fov_conditions(p: Mapping[str, float], who: str) -> list[Condition]:
    b = tracking_bounds(p)
    G_ao = 2 * p["beta_alpha_o"] / p["alpha_od"]
    u_p = p["u_follow"]
    return [
        Condition.check(f"{who}: rho_min < rho_d", "seed 004 (2.10) rho_d", p["rho_min"], "<",
                        p["rho_d"], "m"),
        Condition.check(f"{who}: rho_d < rho_max", "seed 004 (2.10) rho_max", p["rho_d"], "<",
                        p["rho_max"], "m"),
        Condition.check(f"{who}: alpha_min < alpha_d", "seed 004 (2.11) alpha_d", p["alpha_min"],
                        "<",
                        p["alpha_d"], "rad"),
        Condition.check(f"{who}: alpha_d < alpha_max", "seed 004 (2.11) alpha_max", p["alpha_d"],
                        "<",
                        p["alpha_max"], "rad"),
        Condition.check(f"{who}: u_F_bar > u_L_bar (F can catch up)", "seed 004 sec. 2.4",
                        p["u_F_bar"], ">", p["u_L_bar"], "m/s"),
        Condition.check(
            f"{who}: k_rho <= (u_F_bar xi_rho - u_L_bar)/G_rho", "seed 004 (3.7)", p["k_rho"], "<=",
            b["k_rho_max"], f"m^2/s; xi_rho = {b['xi_rho']:.6g}, G_rho = {b['G_rho']:.6g}; "
                            f"sup |u_F,t| <= {b['u_sup']:.4g} m/s "
                            + ("<=" if b["u_sup"] <= p["u_F_bar"] else ">")
                            + f" u_F_bar = {p['u_F_bar']:g}"),
        Condition.check(
            f"{who}: k_alpha <= (omega_F_bar rho_min - u_L_bar - u_F_bar xi_alpha)"
            "/(G_alpha rho_min)",
            "seed 004 (3.8)", p["k_alpha"], "<=", b["k_alpha_max"],
            f"rad^2/s; xi_alpha = {b['xi_alpha']:.6g} (signed min, as printed), G_alpha = "
            f"{b['G_alpha']:.6g}. With max|sin alpha| for xi_alpha the bound would be "
            f"{b['k_alpha_max_abs_sin']:.4g}; the term-by-term bound of |omega_F,t| is "
            f"{b['omega_bound']:.4g} rad/s, its maximum over the field of view "
            f"{b['omega_max']:.4g} rad/s "
            + ("<= " if b["omega_max"] <= p["omega_F_bar"] else "> ")
            + f"omega_F_bar = {p['omega_F_bar']:g}"
            + ("" if b["omega_max"] <= p["omega_F_bar"] else ": the law exceeds it there and "
               "the command is saturated (info saturated)")
            + f"; max |u_F,t| = {b['u_max']:.4g} m/s"),
        Condition.check(f"{who}: rho_o,sen > rho_o,safe", "seed 004 (3.18)", p["rho_o_sen"], ">",
                        p["rho_o_safe"], "m"),
        Condition.check(f"{who}: |u_avoid| <= u_F_bar", "seed 004 (3.22)", abs(p["u_avoid"]), "<=",
                        p["u_F_bar"], "m/s"),
        Condition.check(f"{who}: k_alpha_o <= omega_F_bar/G_alpha_o", "seed 004 (3.23)",
                        p["k_alpha_o"], "<=", p["omega_F_bar"] / G_ao,
                        f"rad^2/s; G_alpha_o = 2 beta_alpha_o/alpha_od = {G_ao:.6g}"),
        Condition.check(f"{who}: alpha_od >= pi/2", "seed 004 (3.19) alpha_od", p["alpha_od"], ">=",
                        0.5 * math.pi, "rad; 'should be larger than pi/2'"),
        Condition.check(f"{who}: u_follow <= u_F_bar", "seed 004 (3.35)", u_p, "<=", p["u_F_bar"],
                        "m/s"),
        Condition.check(
            f"{who}: k2 + theta_delta beta_delta u_F,p + (2 sqrt3/9) gamma u_F,p <= omega_F_bar",
            "seed 004 (3.36)", p["k2"] + p["theta_delta"] * p["beta_delta"] * u_p
            + _SQRT3_2_9 * p["gamma"] * u_p, "<=", p["omega_F_bar"], "rad/s"),
    ]


# --- helpers ------------------------------------------------------------------------------

def _check_ordering(field: str, p: Mapping[str, float]) -> None:
    """The limits must bracket the desired values (else (3.1)-(3.2) divide by zero)."""
    if not p["rho_min"] < p["rho_d"] < p["rho_max"]:
        raise ConfigError(f"{field}.rho_d", f"need rho_min < rho_d < rho_max, got "
                                            f"{p['rho_min']:g}, {p['rho_d']:g}, "
                          f"{p['rho_max']:g} m (seed 004 (3.1))")
    if not p["alpha_min"] < p["alpha_d"] < p["alpha_max"]:
        raise ConfigError(f"{field}.alpha_d",
                          "need alpha_min < alpha_d < alpha_max (seed 004 (3.2))")
