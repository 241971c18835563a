"""Seed 004: the FOV leader–follower controller (`formation_mj.control.controllers.s004_fov`)
with synthetic observations: hand-built ``extras["camera"]`` rows, and a kinematic unicycle
loop integrated here with `formation_mj.maths.rk4_unicycle` (the camera of the loop is the
ideal one of the contract in `formation_mj.control.camera`, without obstacles or occlusion).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from formation_mj.control.camera import CameraSpec
from formation_mj.control.controllers import CONTROLLERS, Observation, make_controller
from formation_mj.control.controllers.s004_fov import (
    AVOIDING,
    R_SB,
    R_SF,
    R_TB,
    R_TF,
    RECOVERING,
    STOPPED,
    TRACKING,
    FOVFollower,
    barrier,
    barrier_gradient,
    obstacle_barrier,
    obstacle_barrier_gradient,
    path_following,
    region_of,
    tracking_bounds,
    tracking_omega,
    tracking_u,
)
from formation_mj.control.leaders import SmoothTurnMotion, integrate_unicycle, make_leader
from formation_mj.errors import ConfigError
from formation_mj.maths import rk4_unicycle, wrap_angle
from formation_mj.physics.robots import ROBOTS

A = FOVFollower.PARAMS
P = {k: p.default for k, p in A.items()}           # Study A, Tables 3-6
DEG = math.pi / 180
LEADER_A = {"kind": "sine_turn", "v": 0.2, "amplitude": 0.09, "frequency": 0.05}


def _ctrl(**kw) -> FOVFollower:
    motion = make_leader(LEADER_A, smooth=True).motion
    return FOVFollower([(1, 0)], {0: motion}, **kw)


def _camera(n=2, **rows) -> dict:
    """A camera dict of the contract: nothing seen unless ``rows`` sets robot 1's values."""
    cam = {"target": np.array([-1] + [i - 1 for i in range(1, n)]),
           "visible": np.zeros(n, dtype=bool), "rho": np.full(n, np.nan),
           "alpha": np.full(n, np.nan), "obstacle_seen": np.zeros(n, dtype=bool),
           "obstacle_distance": np.full(n, np.inf), "obstacle_bearing": np.full(n, np.nan)}
    for key, value in rows.items():
        cam[key][1] = value
    return cam


def _obs(t, poses, cam):
    poses = np.asarray(poses, dtype=float)
    return Observation(t, poses, np.zeros((len(poses), 2)), {"camera": cam})


def _sees(rho, alpha):
    return dict(visible=True, rho=rho, alpha=alpha)


def brentq(f, lo, hi, iters=200):
    """A root of f in [lo, hi] by bisection (f(lo) < 0 < f(hi), or f(lo) = 0)."""
    if f(lo) == 0.0:
        return lo
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


def _measure(leader, follower):
    """ρ, α of the leader in the follower's frame, seed 004 (2.5)-(2.7)."""
    dx, dy = leader[0] - follower[0], leader[1] - follower[1]
    c, s = math.cos(follower[2]), math.sin(follower[2])
    return math.hypot(dx, dy), math.atan2(-s * dx + c * dy, c * dx + s * dy)


# --- barriers (3.1)-(3.4), (3.19) -------------------------------------------------------------

@pytest.mark.parametrize("lo, d, hi, beta", [(0.6, 1.0, 2.5, 10.0), (-35 * DEG, 0.0, 35 * DEG, 1.0),
                                             (-0.4, 0.1, 0.4, 2.0)])
def test_barrier_is_zero_at_desired_beta_at_bounds_and_monotone(lo, d, hi, beta):
    assert barrier(d, d, lo, hi, beta) == 0.0
    assert barrier(hi, d, lo, hi, beta) == pytest.approx(beta)          # (3.3)-(3.4)
    assert barrier(lo, d, lo, hi, beta) == pytest.approx(beta)
    up = np.linspace(d, hi, 50)
    down = np.linspace(d, lo, 50)
    assert np.all(np.diff([barrier(x, d, lo, hi, beta) for x in up]) > 0)
    assert np.all(np.diff([barrier(x, d, lo, hi, beta) for x in down]) > 0)
    for x in np.linspace(lo + 1e-3, hi - 1e-3, 17):                     # ∇B by differences
        h = 1e-7
        fd = (barrier(x + h, d, lo, hi, beta) - barrier(x - h, d, lo, hi, beta)) / (2 * h)
        assert barrier_gradient(x, d, lo, hi, beta) == pytest.approx(fd, rel=1e-5, abs=1e-6)
    # |∇B| is largest at the bounds: 2β/span, the G of (3.10), (3.12)
    G = max(2 * beta / (hi - d), 2 * beta / (d - lo))
    assert max(abs(barrier_gradient(x, d, lo, hi, beta)) for x in np.linspace(lo, hi, 101)) \
        == pytest.approx(G)


def test_obstacle_barrier_3_19():
    od, beta = 120 * DEG, 1.0
    assert obstacle_barrier(0.0, od, beta) == pytest.approx(beta)       # dead ahead: largest
    assert obstacle_barrier(od, od, beta) == 0.0 and obstacle_barrier(-od, od, beta) == 0.0
    assert obstacle_barrier(2.5, od, beta) == 0.0
    # left (α_o > 0): ∇B < 0 → ω_F,a < 0, turn right, away; right: turn left
    assert obstacle_barrier_gradient(0.3, od, beta) < 0 < obstacle_barrier_gradient(-0.3, od, beta)
    assert abs(obstacle_barrier_gradient(1e-9, od, beta)) == pytest.approx(2 * beta / od)  # G_αo
    for a in (-1.5, -0.4, 0.4, 1.5):
        h = 1e-7
        fd = (obstacle_barrier(a + h, od, beta) - obstacle_barrier(a - h, od, beta)) / (2 * h)
        assert obstacle_barrier_gradient(a, od, beta) == pytest.approx(fd, rel=1e-5)


# --- the tracking law (3.5)-(3.6) -------------------------------------------------------------

def test_tracking_law_numbers():
    rho, alpha = 1.6, 0.2
    g = 2 * 10 * 0.6 / 1.5 ** 2
    u = (0.0068 * g + 0.3 * math.tanh(0.3 * g / 0.35)) / math.cos(alpha)
    assert tracking_u(rho, alpha, P) == pytest.approx(u)
    ga = 2 * 1 * 0.2 / (35 * DEG) ** 2
    w = (u / rho) * math.sin(alpha) + (0.3 / rho) * math.tanh(0.3 * ga / (rho * 0.1)) + 0.39 * ga
    assert tracking_omega(rho, alpha, u, P) == pytest.approx(w)
    assert tracking_u(1.0, 0.0, P) == 0.0 and tracking_omega(1.0, 0.0, 0.0, P) == 0.0
    assert tracking_u(0.8, 0.0, P) < 0          # too close: back off


def test_the_kinematics_2_8_2_9_with_the_derived_sign():
    """ρ̇, α̇ of the pair by finite differences of (2.5)-(2.7): (2.8) as printed, and (2.9)
    with +(u_F/ρ) sin α (the extraction prints −)."""
    L, F = np.array([1.0, 0.5, 0.3]), np.array([0.0, 0.0, 0.4])
    uL, wL, uF, wF, h = 0.25, 0.1, 0.4, -0.3, 1e-6
    rho, alpha = _measure(L, F)
    L2, F2 = integrate_unicycle(L, uL, wL, h), integrate_unicycle(F, uF, wF, h)
    rho2, alpha2 = _measure(L2, F2)
    d = L[2] - F[2] - alpha
    assert (rho2 - rho) / h == pytest.approx(-uF * math.cos(alpha) + uL * math.cos(d), rel=1e-4)
    assert (alpha2 - alpha) / h == pytest.approx(
        -wF + uF / rho * math.sin(alpha) + uL / rho * math.sin(d), rel=1e-4)


def _loop(ctrl, leader_cmd, L0, F0, T, dt=0.02):
    """Integrate leader (open loop) and follower (the controller, camera = the contract's ideal
    detection) with RK4; returns arrays of t, ρ, α, cmd and the infos."""
    L, F = np.array(L0, float), np.array(F0, float)
    spec = ctrl.camera_spec()
    ctrl.reset(2, dt, _obs(0.0, [L, F], _camera()))
    out_rho, out_alpha, cmds, modes = [], [], [], []
    for k in range(int(round(T / dt))):
        t = k * dt
        rho, alpha = _measure(L, F)
        vis = spec.rho_min <= rho <= spec.rho_max and spec.alpha_min <= alpha <= spec.alpha_max
        cam = _camera(**(_sees(rho, alpha) if vis else {}))
        out = ctrl.compute(_obs(t, [L, F], cam))
        u, w = out.cmd[1]
        uL, wL = leader_cmd(t)
        L = np.array(rk4_unicycle(*L, uL, wL, dt))
        F = np.array(rk4_unicycle(*F, u, w, dt))
        out_rho.append(rho), out_alpha.append(alpha), cmds.append((u, w))
        modes.append(out.info["mode"][1])
    return np.array(out_rho), np.array(out_alpha), np.array(cmds), np.array(modes)


@pytest.mark.parametrize("uL, wL", [(0.2, 0.0), (0.25, 0.05), (0.0, 0.0)])
def test_tracking_reduces_rho_and_alpha_errors_on_a_unicycle_loop(uL, wL):
    ctrl = _ctrl()
    # F 1.9 m behind-right of L, L at bearing 0.45 rad (inside the ±35° field of view)
    F0 = (0.0, 0.0, 0.0)
    L0 = (1.9 * math.cos(0.45), 1.9 * math.sin(0.45), 0.3)
    rho, alpha, cmd, modes = _loop(ctrl, lambda t: (uL, wL), L0, F0, 60.0)
    assert np.all(modes == TRACKING)                  # never lost, no obstacle
    assert np.all((rho >= 0.6) & (rho <= 2.5)) and np.all(np.abs(alpha) <= 35 * DEG)
    e_rho, e_alpha = np.abs(rho - 1.0), np.abs(alpha)
    # a moving L is followed with the lag where (3.5) balances its speed: u_F cos α = u_L, i.e.
    # k_ρ ∇B_ρ + ū_L tanh(ū_L ∇B_ρ/δ_ρ) = u_L ("converges to the neighbourhood", §3.1)
    g = brentq(lambda g: 0.0068 * g + 0.3 * math.tanh(0.3 * g / 0.35) - uL, 0.0, 100.0)
    lag = g * 1.5 ** 2 / (2 * 10)
    assert e_rho[-1] < 0.25 * e_rho[0] and e_alpha[-1] < 0.1 * e_alpha[0]
    if wL == 0.0:
        assert rho[-1] - 1.0 == pytest.approx(lag, abs=2e-3)
        assert abs(alpha[-1]) < 1e-3
    else:
        assert abs(rho[-1] - 1.0 - lag) < 0.05 and abs(alpha[-1]) < 0.05
    # the errors shrink: each 10 s window's max below the previous one's (or already near)
    for e, near in ((np.abs(rho - 1.0 - lag), 0.05), (e_alpha, 0.05)):
        w = e.reshape(6, -1).max(axis=1)
        assert np.all((np.diff(w) < 0) | (w[1:] < near))
    assert np.max(np.abs(cmd[:, 0])) <= 0.8 + 1e-12 and np.max(np.abs(cmd[:, 1])) <= 2.0 + 1e-12


def test_the_sine_leader_of_study_a_is_tracked():
    ctrl = _ctrl()
    motion = ctrl.motions[0]
    L0, F0 = (0.0, 0.0, math.pi / 4), (-1.0, -1.0, math.pi / 6)   # Study A initial states
    rho0, alpha0 = _measure(L0, F0)
    assert 0.6 <= rho0 <= 2.5 and abs(alpha0) <= 35 * DEG           # L in the FOV at t = 0
    rho, alpha, cmd, modes = _loop(ctrl, motion.command, L0, F0, 100.0, dt=0.05)
    assert np.all(modes == TRACKING)
    assert np.max(np.abs(rho[-400:] - 1.0)) < 0.2 and np.max(np.abs(alpha[-400:])) < 0.1


def test_saturation_is_applied_and_reported():
    """The printed (3.8) admits k_α = 0.6 (≤ 0.692), with which (3.6) asks more than
    ω̄_F = 2 rad/s at the edge of the field of view: clipped, and recorded."""
    ctrl = _ctrl(k_alpha=0.6)
    assert ctrl.feasibility()["seed 004 (3.8)"].holds
    assert "the law exceeds it there" in ctrl.feasibility()["seed 004 (3.8)"].note
    poses = [[5, 5, 0], [0, 0, 0]]
    ctrl.reset(2, 0.05, _obs(0.0, poses, _camera()))
    out = ctrl.compute(_obs(0.0, poses, _camera(**_sees(1.1, 35 * DEG))))
    assert out.info["omega_law"][1] > 2.0 and out.cmd[1, 1] == pytest.approx(2.0)
    assert out.info["saturated"][1] == 1.0
    b = tracking_bounds(dict(P, k_alpha=0.6))
    assert b["omega_max"] > 2.0 and b["k_alpha_max"] == pytest.approx(0.6917, abs=1e-4)
    # Study A's gains: the law stays inside the bounds over the whole field of view
    a = tracking_bounds(P)
    assert a["omega_max"] == pytest.approx(1.694, abs=0.01) and a["u_max"] < 0.8
    assert a["omega_bound"] > 2.0 and a["k_alpha_max_abs_sin"] < 0.39   # the stricter reading
    out = ctrl.compute(_obs(0.05, poses, _camera(**_sees(1.2, 0.1))))
    assert out.info["saturated"][1] == 0.0
    assert out.cmd[1, 0] == pytest.approx(out.info["u_law"][1])


# --- obstacle regions, Table 1 ----------------------------------------------------------------

@pytest.mark.parametrize("rho_o, alpha_o, region", [
    (0.45, 0.3, R_TF), (0.45, -2.5, R_TB), (0.2, -0.3, R_SF), (0.2, 2.0, R_SB),
    (0.3, 0.0, R_SF), (0.5, 0.0, R_TF), (0.51, 0.0, 0), (0.45, math.pi / 2, R_TF)])
def test_regions_3_13(rho_o, alpha_o, region):
    assert region_of(rho_o, alpha_o, P) == region


def test_table_1_switch_for_obstacles_in_each_region():
    ctrl = _ctrl()
    poses = [[5, 5, 0], [0, 0, 0]]
    ctrl.reset(2, 0.05, _obs(0.0, poses, _camera()))
    lead = _sees(1.4, 0.1)
    u_t = tracking_u(1.4, 0.1, P)
    w_t = tracking_omega(1.4, 0.1, u_t, P)
    cases = {R_TF: (0.4, 0.3), R_TB: (0.4, -2.8), R_SF: (0.25, 0.3), R_SB: (0.25, 2.8)}
    for region, (d, a) in cases.items():
        ctrl.reset(2, 0.05, _obs(0.0, poses, _camera()))     # no remembered points
        out = ctrl.compute(_obs(0.0, poses, _camera(**lead, obstacle_seen=True,
                                                    obstacle_distance=d, obstacle_bearing=a)))
        w_a = 1.0 * obstacle_barrier_gradient(a, 120 * DEG, 1.0)
        expect = {R_TF: (u_t, min(w_t + w_a, 2.0)), R_TB: (u_t, w_t), R_SF: (0.0, w_a),
                  R_SB: (0.3, 0.0)}[region]
        np.testing.assert_allclose(out.cmd[1], expect, rtol=1e-12, atol=1e-12)
        assert out.info["region"][1] == region
        assert out.info["mode"][1] == (TRACKING if region == R_TB else AVOIDING)
        assert out.info["obstacle_distance"][1] == pytest.approx(d)
        assert out.info["obstacle_bearing"][1] == pytest.approx(a)
    # R_TF with an obstacle on the left turns F right of the tracking command
    ctrl.reset(2, 0.05, _obs(0.0, poses, _camera()))
    out = ctrl.compute(_obs(0.0, poses, _camera(**lead, obstacle_seen=True, obstacle_distance=0.4,
                                                obstacle_bearing=0.3)))
    assert out.cmd[1, 1] < w_t
    # default: no obstacle, or beyond ρ_o,sen → pure tracking
    for cam in (_camera(**lead), _camera(**lead, obstacle_seen=True, obstacle_distance=0.7,
                                         obstacle_bearing=0.0)):
        ctrl.reset(2, 0.05, _obs(0.0, poses, _camera()))
        out = ctrl.compute(_obs(0.0, poses, cam))
        np.testing.assert_allclose(out.cmd[1], (u_t, w_t))
        assert out.info["region"][1] == 0 and out.info["mode"][1] == TRACKING
    assert out.info["obstacle_distance"][1] == 0.5 or out.info["obstacle_seen"][1] == 1


@pytest.mark.parametrize("memory", [10.0, 0.0])
def test_r_sf_rotates_the_obstacle_out_of_the_front(memory):
    """R_SF: F stops and turns away until the obstacle point is behind it (R_SB), then drives
    off at u_avoid (Table 1): a static point 0.25 m ahead-left, seen by a camera that measures
    obstacles only within the ±35° field of view. With the obstacle memory the point stays
    known after it leaves the view; with the bare in-view point (memory 0) the obstacle is
    forgotten at 35° and R_SB never comes (the module docstring's reason for the memory)."""
    ctrl = _ctrl(obstacle_memory=memory)
    F = np.array([0.0, 0.0, 0.0])
    obstacle = np.array([0.25 * math.cos(0.2), 0.25 * math.sin(0.2)])
    ctrl.reset(2, 0.02, _obs(0.0, [[9, 9, 0], F], _camera()))
    regions, remembered = [], []
    for k in range(600):
        d, a = _measure((*obstacle, 0.0), F)
        in_view = d <= 0.5 and abs(a) <= 35 * DEG
        cam = _camera(**_sees(1.0, 0.0), obstacle_seen=in_view,
                      obstacle_distance=d if in_view else math.inf,
                      obstacle_bearing=a if in_view else math.nan)
        out = ctrl.compute(_obs(k * 0.02, [[9, 9, 0], F], cam))
        regions.append(out.info["region"][1])
        remembered.append(out.info["obstacle_remembered"][1])
        if out.info["region"][1] != 0:
            assert out.info["obstacle_distance"][1] == pytest.approx(min(d, 0.5), abs=1e-9)
            assert out.info["obstacle_bearing"][1] == pytest.approx(a, abs=1e-9)
        F = np.array(rk4_unicycle(*F, *out.cmd[1], 0.02))
    if memory == 0.0:
        assert R_SB not in regions and max(remembered) == 0.0
        return
    first_sb = regions.index(R_SB)
    assert set(regions[:first_sb]) == {R_SF}                        # stopped and rotated
    assert set(regions[first_sb:]) <= {R_SB, R_TB, 0}               # drove off: behind it
    assert R_TB in regions[first_sb:]                               # (forgotten after 10 s)
    assert max(remembered) == 1.0
    assert 0.3 < np.hypot(*(F[:2] - obstacle)) < 0.32               # out of the safe radius


# --- leader loss (3.24)-(3.36), Table 2 -------------------------------------------------------

def test_leader_loss_builds_T_and_drives_to_the_last_detected_position():
    ctrl = _ctrl()
    F = np.array([1.0, 2.0, 0.5])
    dt = 0.02
    ctrl.reset(2, dt, _obs(0.0, [[9, 9, 0], F], _camera()))
    rho, alpha = 1.5, 0.3
    goal = F[:2] + rho * np.array([math.cos(F[2] + alpha), math.sin(F[2] + alpha)])
    out = ctrl.compute(_obs(0.0, [[9, 9, 0], F], _camera(**_sees(rho, alpha))))
    assert out.info["mode"][1] == TRACKING
    F = np.array(rk4_unicycle(*F, *out.cmd[1], dt))
    modes, lat = [], []
    for k in range(1, 1500):
        out = ctrl.compute(_obs(k * dt, [[9, 9, 0], F], _camera()))
        if k == 1:                                  # {T} = F's frame at the last detection
            path = ctrl._path[1]
            np.testing.assert_allclose([path.x_T, path.y_T, path.theta_T], [1.0, 2.0, 0.5])
            np.testing.assert_allclose([path.goal_x, path.goal_y],
                                       [rho * math.cos(alpha), rho * math.sin(alpha)])
            np.testing.assert_allclose(out.target[1], goal, atol=1e-12)
            assert ctrl.losses[1] == [pytest.approx(dt)]
        modes.append(out.info["mode"][1])
        if out.info["mode"][1] == RECOVERING:
            assert out.cmd[1, 0] == pytest.approx(0.3)                 # u_follow (3.31)
            assert abs(out.cmd[1, 1]) <= 1 + math.pi / 2 * 0.3 + 2 * math.sqrt(3) / 9 * 0.3
            assert out.info["recovering"][1] == 1.0 and out.info["visible"][1] == 0.0
            # lateral distance from the straight path, in the world
            d = (goal - np.array([1.0, 2.0])) / rho
            r = F[:2] - np.array([1.0, 2.0])
            lat.append(abs(d[0] * r[1] - d[1] * r[0]))
        F = np.array(rk4_unicycle(*F, *out.cmd[1], dt))
    assert modes[0] == RECOVERING and modes[-1] == STOPPED
    assert np.hypot(*(F[:2] - goal)) < 0.06                           # reached the goal, stopped
    assert max(lat) < 0.15 and lat[-1] < 0.02
    stop = modes.index(STOPPED)
    assert 0.9 * rho / 0.3 < stop * dt < 1.6 * rho / 0.3                # about ρ/u_follow
    assert out.info["rho"][1] == rho and out.info["alpha"][1] == alpha  # last detection held
    # found again: tracking resumes at once
    out = ctrl.compute(_obs(1500 * dt, [[9, 9, 0], F], _camera(**_sees(1.1, -0.1))))
    assert out.info["mode"][1] == TRACKING and ctrl.regains[1] == [pytest.approx(1500 * dt)]
    assert ctrl._path[1] is None


def test_leader_loss_path_following_converges_from_a_bad_heading():
    """F lost L while turned away from it (heading 2 rad off the path): (3.32) turns it onto
    the segment and it reaches the goal."""
    ctrl = _ctrl()
    F = np.array([0.0, 0.0, 0.0])
    dt = 0.02
    ctrl.reset(2, dt, _obs(0.0, [[9, 9, 0], F], _camera()))
    ctrl.compute(_obs(0.0, [[9, 9, 0], F], _camera(**_sees(2.0, 0.5))))
    F = np.array([0.0, 0.0, -1.5])                # turned away after the detection
    for k in range(1, 3000):
        out = ctrl.compute(_obs(k * dt, [[9, 9, 0], F], _camera()))
        F = np.array(rk4_unicycle(*F, *out.cmd[1], dt))
    goal = 2.0 * np.array([math.cos(0.5), math.sin(0.5)])
    assert out.info["mode"][1] == STOPPED and np.hypot(*(F[:2] - goal)) < 0.06


def test_path_following_3_32_is_bounded_by_3_36():
    p = dict(P, u_follow=0.5)
    bound = p["k2"] + p["theta_delta"] * p["beta_delta"] * 0.5 + 2 * math.sqrt(3) / 9 * 0.5
    rng = np.random.default_rng(0)
    ws = [abs(path_following(y, th, p)) for y, th in zip(rng.normal(0, 2, 4000),
                                                           rng.uniform(-math.pi, math.pi, 4000))]
    assert max(ws) <= bound + 1e-12
    assert path_following(0.0, 0.0, p) == 0.0            # on the path, aligned: no turn
    assert path_following(0.5, 0.0, p) < 0               # left of the path: turn right


def test_lost_before_any_detection_stops_and_obstacles_still_act():
    ctrl = _ctrl()
    poses = [[9, 9, 0], [0, 0, 0]]
    ctrl.reset(2, 0.05, _obs(0.0, poses, _camera()))
    out = ctrl.compute(_obs(0.0, poses, _camera()))
    assert out.info["mode"][1] == STOPPED and tuple(out.cmd[1]) == (0.0, 0.0)
    out = ctrl.compute(_obs(0.05, poses, _camera(obstacle_seen=True, obstacle_distance=0.2,
                                                 obstacle_bearing=0.1)))
    assert out.info["mode"][1] == AVOIDING and out.cmd[1, 0] == 0.0 and out.cmd[1, 1] < 0


def test_decentralized_uses_only_own_pose_and_camera():
    ctrl = _ctrl()
    cam = _camera(3, **_sees(1.3, 0.2))
    cam["visible"][2], cam["rho"][2], cam["alpha"][2] = True, 1.1, -0.1
    ctrl3 = FOVFollower([(1, 0), (2, 1)], {0: ctrl.motions[0]})
    poses = np.array([[0.0, 0.0, 0.0], [-1.0, 0.2, 0.1], [-2.0, 0.0, 0.0]])
    ctrl3.reset(3, 0.05, _obs(0.0, poses, cam))
    a = ctrl3.compute(_obs(0.0, poses, cam)).cmd
    moved = poses.copy()
    moved[0] = [50.0, -3.0, 2.0]                       # the leader's true pose is never read
    ctrl3.reset(3, 0.05, _obs(0.0, moved, cam))
    b = ctrl3.compute(_obs(0.0, moved, cam)).cmd
    np.testing.assert_array_equal(a[1:], b[1:])
    assert ctrl3.leaders_of(2) == (1,) and ctrl3.leaders_of(1) == (0,) and ctrl3.leaders_of(0) == ()
    np.testing.assert_allclose(a[0], ctrl.motions[0].command(0.0))   # the leader: open loop


def test_a_camera_watching_the_wrong_robot_is_refused():
    ctrl = _ctrl()
    poses = [[9, 9, 0], [0, 0, 0]]
    ctrl.reset(2, 0.05, _obs(0.0, poses, _camera()))
    cam = _camera(**_sees(1.0, 0.0))
    cam["target"][1] = 1
    with pytest.raises(ValueError, match="watches robot 1"):
        ctrl.compute(_obs(0.0, poses, cam))
    with pytest.raises(RuntimeError, match="extras"):
        ctrl.compute(Observation(0.0, np.asarray(poses, float), np.zeros((2, 2))))


def test_info_keys_are_finite_and_complete():
    ctrl = _ctrl()
    poses = [[9, 9, 0], [0, 0, 0]]
    ctrl.reset(2, 0.05, _obs(0.0, poses, _camera()))
    for cam in (_camera(), _camera(**_sees(1.0, 0.0)), _camera(obstacle_seen=True,
                                                               obstacle_distance=0.2,
                                                               obstacle_bearing=0.1)):
        out = ctrl.compute(_obs(0.0, poses, cam))
        for key in ("visible", "mode", "rho", "alpha", "obstacle_distance", "region",
                    "obstacle_bearing", "recovering", "saturated"):
            assert out.info[key].shape == (2,) and np.all(np.isfinite(out.info[key])), key
        assert out.info["mode"][0] == -1


# --- feasibility (3.7)-(3.12), (3.18), (3.22)-(3.23), (3.35)-(3.36) ---------------------------

def test_feasibility_holds_for_study_a_and_names_the_bounds():
    rep = _ctrl().feasibility()
    assert rep.ok, rep.format()
    assert rep["seed 004 (3.7)"].rhs == pytest.approx((0.8 * math.cos(35 * DEG) - 0.3) / 50)
    assert rep["seed 004 (3.7)"].rhs == pytest.approx(0.0071064, rel=1e-4)
    G_a = 2 / (35 * DEG)
    assert rep["seed 004 (3.8)"].rhs == pytest.approx(
        (2 * 0.6 - 0.3 + 0.8 * math.sin(35 * DEG)) / (G_a * 0.6))
    assert "maximum over the field of view 1.69" in rep["seed 004 (3.8)"].note
    assert rep["seed 004 (3.23)"].rhs == pytest.approx(2 / (2 / (120 * DEG)))
    assert rep["seed 004 (3.36)"].lhs == pytest.approx(1 + math.pi / 2 * 0.3 + 2 * math.sqrt(3) / 9 * 0.3)
    assert rep["seed 004 (2.16) u_L"].lhs == pytest.approx(0.2)


@pytest.mark.parametrize("change, label", [
    ({"k_rho": 0.0072}, "seed 004 (3.7)"), ({"k_alpha": 0.7}, "seed 004 (3.8)"),
    ({"rho_o_sen": 0.3}, "seed 004 (3.18)"), ({"u_avoid": 0.9}, "seed 004 (3.22)"),
    ({"k_alpha_o": 2.2}, "seed 004 (3.23)"), ({"u_follow": 0.9, "k2": 0.2}, "seed 004 (3.35)"),
    ({"k2": 1.5}, "seed 004 (3.36)")])
def test_feasibility_fails_when_a_gain_violates(change, label):
    rep = _ctrl(**change).feasibility()
    assert not rep.ok and not rep[label].holds
    assert [c.equation for c in rep.failed] == [label]


def test_study_b_per_follower_tables_8_10():
    """Tables 8-10: F1 (robot 1) and F2 (robot 2, following F1, whose ū_L is ū_F1 = 0.8)."""
    table = {"name": "s004_fov", "alpha_min": -45 * DEG, "alpha_max": 45 * DEG,
             "rho_o_safe": 0.4, "rho_o_sen": 0.6, "k_alpha": 0.25,
             "leader": {"kind": "line", "v": 0.3},
             "followers": [{"follower": 1, "leader": 0, "k_rho": 0.0053, "k_alpha_o": 2.0},
                           {"follower": 2, "leader": 1, "u_F_bar": 1.3, "u_L_bar": 0.8,
                            "k_rho": 0.0024, "u_avoid": 0.5, "u_follow": 0.5}]}
    robots = [ROBOTS["burger"]] * 3
    ctrl = make_controller(table, None, None, robots)
    assert ctrl.follower_params(2)["u_F_bar"] == 1.3 and ctrl.follower_params(1)["u_F_bar"] == 0.8
    rep = ctrl.feasibility()
    assert rep["seed 004 (3.7) robot 1"].holds
    # the thesis rounds F2's bound (0.8 cos45° ... ) = 0.0023848 up to 0.0024: reported
    c = rep["seed 004 (3.7) robot 2"]
    assert not c.holds and c.rhs == pytest.approx((1.3 * math.cos(45 * DEG) - 0.8) / 50)
    assert [x.equation for x in rep.failed] == ["seed 004 (3.7) robot 2"]
    assert rep["seed 004 (3.36) robot 2"].lhs == pytest.approx(1 + math.pi / 4 + 2 * math.sqrt(3) / 9 * 0.5)


# --- tables and the camera --------------------------------------------------------------------

def test_camera_spec_from_params():
    spec = _ctrl(rho_min=0.4, rho_max=1.5, alpha_min=-0.4, alpha_max=0.4, rho_o_sen=0.4,
                 rho_o_safe=0.3).camera_spec()
    assert isinstance(spec, CameraSpec)
    assert (spec.rho_min, spec.rho_max, spec.alpha_min, spec.alpha_max, spec.obstacle_range) == \
        (0.4, 1.5, -0.4, 0.4, 0.4)
    assert FOVFollower.needs_camera is True and CONTROLLERS["s004_fov"] is FOVFollower


def test_table_reading_is_strict():
    robots = [ROBOTS["burger"]] * 3
    base = {"name": "s004_fov", "leader": LEADER_A}
    ctrl = make_controller(copy.deepcopy(base), None, None, robots)
    assert ctrl.pairs == [(1, 0), (2, 1)] and isinstance(ctrl.motions[0], SmoothTurnMotion)
    assert ctrl.params() == {k: p.default for k, p in A.items()}
    bad = [({"followers": [{"follower": 1, "leader": 0, "rho_max": 3.0}]}, "controller.followers[0].rho_max"),
           ({"followers": [{"follower": 1, "leader": 0, "k_rhoo": 3.0}]}, "controller.followers[0].k_rhoo"),
           ({"followers": [{"follower": 1, "leader": 1}]}, "controller.followers[0].leader"),
           ({"followers": [{"follower": 1, "leader": 0, "k_rho": -1.0}]}, "controller.followers[0].k_rho"),
           ({"followers": [{"follower": 1, "leader": 2}, {"follower": 2, "leader": 1}]},
            "controller.followers"),
           ({"followers": [{"follower": 5, "leader": 0}]}, "controller.followers[0].follower"),
           ({"rho_d": 3.0}, "controller.rho_d"), ({"alpha_d": 0.7}, "controller.alpha_d"),
           ({"leader": {"kind": "sine_turn", "v": 0.2, "amplitude": 0.09}}, "controller.leader.frequency"),
           ({"leader": None}, "controller.leader"), ({"k_rho": 0.0}, "controller.k_rho")]
    for change, field in bad:
        table = {**copy.deepcopy(base), **change}
        if table.get("leader") is None:
            del table["leader"]
        with pytest.raises(ConfigError) as info:
            make_controller(table, None, None, robots)
        assert info.value.field == field, (change, str(info.value))
    # the seed 001 controllers do not accept the smooth leader (they need its segments)
    with pytest.raises(ConfigError):
        make_leader(LEADER_A)


def test_sine_turn_leader_pose_is_its_integral():
    m = make_leader(LEADER_A, smooth=True).motion
    assert m.command(10.0) == (0.2, pytest.approx(0.09 * math.sin(0.5)))
    pose = np.array([0.0, 0.0, math.pi / 4])
    h = 0.005
    for k in range(int(60 / h)):
        pose = np.array(rk4_unicycle(*pose, 0.2, m.command(k * h + h / 2)[1], h))
    np.testing.assert_allclose(m.pose(60.0, (0.0, 0.0, math.pi / 4)), pose, atol=1e-5)
    assert m.pose(60.0, (0, 0, 0))[2] == pytest.approx(0.09 / 0.05 * (1 - math.cos(3.0)))
    assert float(wrap_angle(0.0)) == 0.0
