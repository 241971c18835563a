"""Seed 001 controllers and leaders: the cascade (4.1)-(4.5), l–ψ (4.8)-(4.14), l–l
(4.16)-(4.18), the leader references of §4-§5, and the papers' statements on the kinematic
backend (convergence, the triangle, 10 Hz close to continuous, 0.5 Hz / 1 Hz not converging).
"""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from formation_mj.control.controllers import CONTROLLERS, Observation, make_controller
from formation_mj.control.controllers.s001_cascade import CascadeFormation, slow_rate
from formation_mj.control.controllers.s001_ll import desired_point, ll_law, ll_law_paper
from formation_mj.control.controllers.s001_lpsi import l_psi, lpsi_law, lpsi_law_paper, offset_point, theorem2
from formation_mj.control.leaders import LeaderMotion, VirtualRobot, integrate_unicycle, make_leader
from formation_mj.errors import ConfigError
from formation_mj.maths import rk4_unicycle
from formation_mj.maths import wrap_angle as wrap
from formation_mj.physics.robots import ROBOTS
from formation_mj.pipeline.runner import run
from formation_mj.pipeline.scenario import load_scenario, scenario_from_dict

ENVS = Path(__file__).resolve().parent.parent / "envs"
BURGER = ROBOTS["burger"]


def _toml(name: str) -> dict:
    with open(ENVS / f"{name}.toml", "rb") as fh:
        return tomllib.load(fh)


def _run(data: dict, **changes):
    data = copy.deepcopy(data)
    data.update(changes)
    result = run(scenario_from_dict(data), progress=False, verbose=False)
    assert result.ok
    return result.records


def _angle_err_deg(a_rad, b_deg):
    return np.abs(np.degrees(wrap(np.asarray(a_rad) - math.radians(b_deg))))


# --- leaders ----------------------------------------------------------------------------

def test_exact_unicycle_step_matches_a_fine_rk4():
    pose = np.array([0.3, -0.2, 0.7])
    exact = integrate_unicycle(pose, 0.4, 1.3, 2.0)
    x, y, th = pose
    for _ in range(20000):
        x, y, th = rk4_unicycle(x, y, th, 0.4, 1.3, 1e-4)
    np.testing.assert_allclose(exact, [x, y, th], atol=1e-12)
    # ω = 0: a straight line
    np.testing.assert_allclose(integrate_unicycle(pose, 0.5, 0.0, 2.0),
                               [0.3 + math.cos(0.7), -0.2 + math.sin(0.7), 0.7], atol=1e-15)


def test_line_arc_is_one_metre_then_half_a_circle_of_radius_0_25():
    m = make_leader({"kind": "line_arc"}).motion  # seed 001 §5.2.1, v = 0.1 m/s
    assert m.breakpoints == pytest.approx((10.0, 10.0 + math.pi * 0.25 / 0.1))
    assert m.command(5.0) == (0.1, 0.0)
    assert m.command(12.0) == pytest.approx((0.1, 0.4))
    assert m.command(30.0) == (0.0, 0.0)  # after = "stop"
    np.testing.assert_allclose(m.pose(10.0, [0, 0, 0]), [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(m.pose(30.0, [0, 0, 0]), [1.0, 0.5, math.pi], atol=1e-12)
    right = make_leader({"kind": "line_arc", "turn": "right", "after": "line"}).motion
    np.testing.assert_allclose(right.pose(17.853981633974483 + 5, [0, 0, 0]), [0.5, -0.5, -math.pi],
                               atol=1e-12)
    # a virtual robot stepped at any step size lands on the same exact pose
    robot = VirtualRobot(m, [0.0, 0.0, 0.0])
    for _ in range(300):
        robot.advance(0.07)
    np.testing.assert_allclose(robot.pose, m.pose(21.0, [0, 0, 0]), atol=1e-12)


def test_excitation_level_of_4_4():
    assert make_leader({"kind": "unicycle", "v": 0.1, "omega": 0.05}).motion.excitation_level(10.0) \
        == pytest.approx(10 * 0.05 ** 2)
    assert make_leader({"kind": "line", "v": 0.1}).motion.excitation_level(10.0) == 0.0
    assert make_leader({"kind": "line_arc"}).motion.excitation_level(10.0) == 0.0  # it stops
    m = LeaderMotion([(5.0, 0.1, 0.0), (5.0, 0.1, 0.2)], after="hold")
    assert m.excitation_level(20.0) == pytest.approx(15 * 0.04)  # worst window: t = 0
    assert m.excitation_level(4.0) == 0.0  # [0, 4] sees no turning


@pytest.mark.parametrize("table, field", [
    ({"kind": "circle"}, "leader.kind"),
    ({"kind": "unicycle"}, "leader.v"),
    ({"kind": "unicycle", "v": 0.1, "radius": 1.0}, "leader.radius"),
    ({"kind": "line", "v": 0.1, "pose": [0, 0, 0]}, "leader.pose"),  # a real robot's pose is its own
    ({"kind": "line_arc", "radius": -0.25}, "leader.radius"),
    ({"kind": "line_arc", "turn": "up"}, "leader.turn"),
    ({"kind": "piecewise", "segments": [[1.0, 0.1]]}, "leader.segments[0]"),
])
def test_make_leader_is_strict(table, field):
    with pytest.raises(ConfigError) as err:
        make_leader(table)
    assert err.value.field == field


def test_virtual_leader_needs_its_pose():
    with pytest.raises(ConfigError) as err:
        make_leader({"kind": "line", "v": 0.1}, pose="required")
    assert err.value.field == "leader.pose"
    assert make_leader({"kind": "line", "v": 0.1, "pose": [0, -2, 0]}, pose="required").pose0 == (0, -2, 0)


# --- cascade (4.1)-(4.5) ----------------------------------------------------------------

CASCADE = {"name": "s001_cascade", "offsets": [[0, 0], [0.5, 0.5], [0.5, -0.5]],
           "leader": {"kind": "unicycle", "v": 0.1, "omega": 0.05, "pose": [0.0, -2.0, 0.0]}}


def test_cascade_law_is_4_3_on_the_errors_4_5():
    ctrl = make_controller(dict(CASCADE, c1=1.5, c2=0.3), None, None, [BURGER] * 3)
    ctrl.reset(3, 0.01, None)
    poses = np.array([[0.2, -0.1, 0.4], [-0.7, -0.3, -2.9], [1.0, 1.0, 3.0]])
    t = 7.0
    out = ctrl.compute(Observation(t, poses, np.zeros((3, 2))))
    xr, yr, pr = integrate_unicycle([0.0, -2.0, 0.0], 0.1, 0.05, t)
    for i, (d, p) in enumerate(zip(CASCADE["offsets"], poses)):
        ex, ey = xr - p[0] - d[0], yr - p[1] - d[1]
        xe = math.cos(p[2]) * ex + math.sin(p[2]) * ey
        ye = -math.sin(p[2]) * ex + math.cos(p[2]) * ey
        pe = math.remainder(pr - p[2], 2 * math.pi)
        assert out.info["x_e"][i] == pytest.approx(xe) and out.info["y_e"][i] == pytest.approx(ye)
        assert out.info["phi_e"][i] == pytest.approx(pe)
        assert out.cmd[i] == pytest.approx([0.1 + 0.3 * xe, 0.05 + 1.5 * pe])
        np.testing.assert_allclose(out.target[i], [xr - d[0], yr - d[1]])
    assert ctrl.leaders_of(1) == ()


@pytest.mark.slow
def test_cascade_triangle_errors_vanish_and_the_triangle_forms():
    rec = _run(_toml("s001_cascade_triangle"))
    t, pose = rec["t"], rec["pose"]
    e = rec["info_e_norm"]
    assert np.max(e[-1]) < 1e-3  # measured 6e-4 m at 400 s
    assert np.max(np.abs(rec["info_phi_e"])) < 1e-9  # φ_e(0) = 0 stays 0
    assert np.max(e[t >= 200.0]) < 0.05  # 5 cm reached at 189 s (robots 1, 2), 139 s (robot 3)
    # the triangle of (4.6) in global coordinates: p_i − p_1 = d_r1 − d_ri
    np.testing.assert_allclose(pose[-1, 1, :2] - pose[-1, 0, :2], [-0.5, -0.5], atol=2e-3)
    np.testing.assert_allclose(pose[-1, 2, :2] - pose[-1, 0, :2], [-0.5, 0.5], atol=2e-3)
    # the scenario's c2 keeps the Burgers apart (0.288 m minimum, bodies need 0.25 m)
    gaps = [np.linalg.norm(pose[:, i, :2] - pose[:, j, :2], axis=1).min()
            for i, j in ((0, 1), (0, 2), (1, 2))]
    assert min(gaps) > 2 * BURGER.body_radius


def test_cascade_feasibility_reports_4_4_and_fails_on_a_straight_line():
    report = make_controller(CASCADE, None, None, [BURGER] * 3).feasibility()
    assert report.ok
    assert report["seed 001 (4.4)"].lhs == pytest.approx(10 * 0.05 ** 2)
    line = dict(CASCADE, leader={"kind": "line", "v": 0.1, "pose": [0, -2, 0]})
    report = make_controller(line, None, None, [BURGER] * 3).feasibility()
    assert not report["seed 001 (4.4)"].holds and report["seed 001 (4.4)"].lhs == 0.0
    bad = CascadeFormation(make_leader(CASCADE["leader"], pose="required").motion, [0, -2, 0],
                           CASCADE["offsets"], c1=-1.0)
    assert not bad.feasibility()["seed 001 (4.3) c1"].holds
    assert (slow_rate(0.1, 0.05) == pytest.approx(0.05)
            and slow_rate(1.0, 0.05) == pytest.approx(0.0025, rel=0.01))


def test_cascade_table_is_strict():
    with pytest.raises(ConfigError) as err:
        make_controller(dict(CASCADE, offsets=[[0, 0]]), None, None, [BURGER] * 3)
    assert err.value.field == "controller.offsets"
    with pytest.raises(ConfigError) as err:
        make_controller(dict(CASCADE, c2=0.0), None, None, [BURGER] * 3)
    assert err.value.field == "controller.c2"
    with pytest.raises(ConfigError) as err:
        make_controller(dict(CASCADE, leader={"kind": "line", "v": 0.1}), None, None, [BURGER] * 3)
    assert err.value.field == "controller.leader.pose"


# --- l–ψ (4.8)-(4.14) -------------------------------------------------------------------

def _lpsi_rates(leader, follower, v_i, w_i, c, dt=1e-6):
    """(l̇, ψ̇) by central differences of the geometry (4.12) with both robots moving."""
    (l0, p0), (l1, p1) = (l_psi(integrate_unicycle(leader[:3], leader[3], leader[4], h),
                                integrate_unicycle(follower, v_i, w_i, h), c) for h in (-dt, dt))
    return (l1 - l0) / (2 * dt), math.remainder(p1 - p0, 2 * math.pi) / (2 * dt)


def test_psi_is_the_signed_bearing_of_the_offset_point():
    c = 0.1
    follower = np.array([-0.26 - c, -0.15, 0.0])  # P behind-right of a leader at the origin
    l, psi = l_psi([0.0, 0.0, 0.0], follower, c)
    assert l == pytest.approx(math.hypot(0.26, 0.15)) and math.degrees(psi) == pytest.approx(209.98, abs=0.01)
    np.testing.assert_allclose(offset_point(follower, c), [-0.26, -0.15])


def test_lpsi_law_equals_4_9_4_10_and_gives_4_11():
    rng = np.random.default_rng(1)
    for _ in range(50):
        leader = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3), rng.uniform(0, 0.3),
                           rng.uniform(-1, 1)])
        follower = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3)])
        c, l_d, psi_d = 0.1, 0.3, math.radians(rng.uniform(0, 360))
        l, psi = l_psi(leader[:3], follower, c)
        gamma = leader[2] + psi - follower[2]
        if abs(math.cos(gamma)) < 0.05:
            continue
        args = (l, psi, gamma, leader[3], leader[4], l_d, psi_d, 0.5, 0.7, c)
        v, w = lpsi_law(*args)
        assert (v, w) == pytest.approx(lpsi_law_paper(*args), rel=1e-9, abs=1e-12)
        # (4.8) with the law gives (4.11)
        dl = v * math.cos(gamma) - leader[3] * math.cos(psi) + c * w * math.sin(gamma)
        dpsi = (leader[3] * math.sin(psi) - v * math.sin(gamma) + c * w * math.cos(gamma) - l * leader[4]) / l
        assert dl == pytest.approx(0.5 * (l_d - l), abs=1e-12)
        assert dpsi == pytest.approx(0.7 * math.remainder(psi_d - psi, 2 * math.pi), abs=1e-10)
        # and the geometry agrees with (4.8): the signed-ψ reading is the right one
        fd_l, fd_psi = _lpsi_rates(leader, follower, v, w, c)
        assert fd_l == pytest.approx(dl, abs=1e-5) and fd_psi == pytest.approx(dpsi, abs=1e-4)


def test_lpsi_two_followers_reach_0_3_m_at_210_and_150_degrees():
    rec = _run(_toml("s001_lpsi"))
    t, l, psi = rec["t"], rec["info_l"], rec["info_psi"]
    late = t >= 20.0
    assert np.max(np.abs(l[late, 1:] - 0.3)) < 1e-3
    assert np.max(_angle_err_deg(psi[late, 1], 210.0)) < 0.1
    assert np.max(_angle_err_deg(psi[late, 2], 150.0)) < 0.1
    assert np.all(l[:, 0] == 0) and np.all(psi[:, 0] == 0)  # the leader's diagnostics
    np.testing.assert_array_equal(rec["cmd"][:, 0], np.tile([0.1, 0.1], (len(t), 1)))
    # Theorem 2: the follower's heading settles at φ_1 + ψ^d − β2 + arccos(K2/β1) (β's read
    # from (4.9); the "+" branch; measured −17.596° and −23.456°)
    ctrl = load_scenario(ENVS / "s001_lpsi.toml").make_controller()
    for f, psi_d in ((1, 210.0), (2, 150.0)):
        b1, b2 = theorem2(0.1, 0.1, 0.3, math.radians(psi_d), 0.1)
        expected = math.radians(psi_d) - b2 + math.acos(0.1 / b1)
        assert expected == pytest.approx(ctrl.steady_heading_offsets(0.1, 0.1, 0.3, math.radians(psi_d))[1]
                                         % (2 * math.pi))
        got = rec["pose"][-1, f, 2] - rec["pose"][-1, 0, 2]
        assert abs(math.remainder(got - expected, 2 * math.pi)) < 1e-6


def _one_follower(rate: float | None) -> dict:
    data = _toml("s001_lpsi")  # Fig. 4.5: one leader, one follower, l = 0.3 m, ψ = 210°
    data["robots"] = data["robots"][:2]
    data["controller"]["pairs"] = data["controller"]["pairs"][:1]
    if rate is not None:
        data["effects"] = {"controller_rate": rate}
    return data


def test_lpsi_sampled_at_10_hz_stays_near_continuous_and_at_0_5_hz_does_not_converge():
    cont, fast, slow = (_run(_one_follower(r)) for r in (None, 10.0, 0.5))
    t = cont["t"]
    late = t >= 40.0
    dl = np.abs(fast["info_l"][:, 1] - cont["info_l"][:, 1])
    dpsi = np.degrees(np.abs(wrap(fast["info_psi"][:, 1] - cont["info_psi"][:, 1])))
    assert dl.max() < 0.03 and dpsi.max() < 2.0  # measured 0.025 m, 1.6°
    assert np.max(np.abs(fast["info_l"][late, 1] - 0.3)) < 1e-3
    # 0.5 Hz: measured |l − 0.3| up to 3.1 m and ψ off by up to 178° over 40-60 s
    assert np.max(np.abs(slow["info_l"][late, 1] - 0.3)) > 0.5
    assert np.max(_angle_err_deg(slow["info_psi"][late, 1], 210.0)) > 45.0


def test_lpsi_line_arc_keeps_the_formation_through_the_arc():
    rec = _run(_toml("s001_lpsi_line_arc"))  # controller_rate 20 Hz
    t, l, psi = rec["t"], rec["info_l"], rec["info_psi"]
    arc = (t >= 10.0) & (t < 17.85)
    end = t >= 25.0
    assert np.max(np.abs(l[(t >= 8.0) & (t < 10.0), 1:] - 0.3)) < 5e-3
    assert np.max(np.abs(l[arc, 1:] - 0.3)) < 3e-3  # measured 2.4 mm
    assert (np.max(_angle_err_deg(psi[arc, 1], 150.0)) < 1.5
            and np.max(_angle_err_deg(psi[arc, 2], 210.0)) < 1.5)
    assert np.max(np.abs(l[end, 1:] - 0.3)) < 5e-4
    # the leader ends 1 m along and 0.5 m to the left, turned by 180°
    np.testing.assert_allclose(rec["pose"][-1, 0, :2], [1.0, 0.5], atol=6e-3)
    assert abs(math.remainder(rec["pose"][-1, 0, 2] - math.pi, 2 * math.pi)) < 0.03


def test_lpsi_leaders_of_and_a_lost_message_holds_only_the_follower():
    data = _toml("s001_lpsi")
    ctrl = load_scenario(ENVS / "s001_lpsi.toml").make_controller()
    assert [ctrl.leaders_of(i) for i in range(3)] == [(), (0,), (0,)]
    data["effects"] = {"controller_rate": 10.0, "message_loss": 0.5}
    rec = _run(data, duration=10.0)
    np.testing.assert_array_equal(rec["cmd"][:, 0], np.tile([0.1, 0.1], (len(rec["t"]), 1)))
    samples = rec["cmd"][::10, 1]  # one row per controller sample
    held = np.all(samples[1:] == samples[:-1], axis=1)
    assert 0.3 < held.mean() < 0.7  # about half the follower's updates were skipped


def test_lpsi_chain_and_theorem2_report():
    table = {"name": "s001_lpsi", "leader": {"kind": "unicycle", "v": 0.1, "omega": 0.1},
             "pairs": [{"follower": 1, "leader": 0, "l_d": 0.3, "psi_d_deg": 180},
                       {"follower": 2, "leader": 1, "l_d": 0.3, "psi_d": math.pi}]}
    ctrl = make_controller(table, None, None, [BURGER] * 3)
    assert ctrl.leaders_of(2) == (1,) and ctrl.feasibility().ok
    b1, b2 = theorem2(0.1, 0.1, 0.3, math.radians(210.0), 0.1)
    assert b1 == pytest.approx(math.hypot(0.03 + 0.05, 0.1 * math.cos(math.radians(210))) / 0.1)
    # no steady heading: K2 l − K1 sin ψ^d = 0 = K1 cos ψ^d (ψ^d = 90°, K1 = K2 l)
    table = {"name": "s001_lpsi", "leader": {"kind": "unicycle", "v": 0.03, "omega": 0.1},
             "pairs": [{"follower": 1, "leader": 0, "l_d": 0.3, "psi_d_deg": 90}]}
    report = make_controller(table, None, None, [BURGER] * 2).feasibility()
    assert not report["seed 001 (4.14) pair 1"].holds


@pytest.mark.parametrize("pairs, field", [
    ([{"follower": 1, "leader": 0, "l_d": 0.3}], "controller.pairs[0].psi_d_deg"),
    ([{"follower": 1, "leader": 0, "l_d": 0.3, "psi_d_deg": 1, "psi_d": 1}], "controller.pairs[0].psi_d_deg"),
    ([{"follower": 1, "leader": 0, "l_d": 0.05, "psi_d_deg": 180}], "controller.pairs[0].l_d"),
    ([{"follower": 1, "leader": 1, "l_d": 0.3, "psi_d_deg": 180}], "controller.pairs[0].leader"),
    ([{"follower": 3, "leader": 0, "l_d": 0.3, "psi_d_deg": 180}], "controller.pairs[0].follower"),
    ([{"follower": 1, "leader": 0, "l_d": 0.3, "psi_d_deg": 180, "gain": 1}], "controller.pairs[0].gain"),
    ([{"follower": 1, "leader": 2, "l_d": 0.3, "psi_d_deg": 180},
      {"follower": 2, "leader": 1, "l_d": 0.3, "psi_d_deg": 180}], "controller.pairs"),
])
def test_lpsi_table_is_strict(pairs, field):
    table = {"name": "s001_lpsi", "leader": {"kind": "line", "v": 0.1}, "pairs": pairs}
    with pytest.raises(ConfigError) as err:
        make_controller(table, None, None, [BURGER] * 3)
    assert err.value.field == field


# --- l–l (4.16)-(4.18) ------------------------------------------------------------------

def test_ll_law_equals_4_17_and_gives_4_18():
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(100):
        L1 = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3), rng.uniform(0, 0.3)])
        L2 = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3), rng.uniform(0, 0.3)])
        own = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-3, 3)])
        c, l_d = 0.1, (0.3, 0.4)
        P = offset_point(own, c)
        v, w, d = ll_law(P, own[2], L1, L2, l_d, 1.0, 0.8, c)
        if abs(d["sin_g12"]) < 0.05 or abs(math.cos(d["gamma1"])) < 0.05:
            continue
        checked += 1
        assert (v, w) == pytest.approx(ll_law_paper(P, own[2], L1, L2, l_d, 1.0, 0.8, c), rel=1e-9, abs=1e-12)
        for k, (L, ld, a) in enumerate(((L1, l_d[0], 1.0), (L2, l_d[1], 0.8)), start=1):
            g, psi, l = d[f"gamma{k}"], d[f"psi{k}3"], d[f"l{k}3"]
            dl = v * math.cos(g) - L[3] * math.cos(psi) + c * w * math.sin(g)  # (4.16)
            assert dl == pytest.approx(a * (ld - l), abs=1e-12)  # (4.18)
            # finite differences of the geometry (leaders on straight lines here)
            dist = [math.hypot(*(offset_point(integrate_unicycle(own, v, w, h), c)
                                 - integrate_unicycle(L[:3], L[3], 0.0, h)[:2]))
                    for h in (1e-6, -1e-6)]
            assert (dist[0] - dist[1]) / 2e-6 == pytest.approx(dl, abs=1e-5)
    assert checked > 30


def test_ll_reaches_0_3_and_0_4_m_and_theorem4_heading():
    rec = _run(_toml("s001_ll"))
    t = rec["t"]
    late = t >= 15.0
    assert np.max(np.abs(rec["info_l13"][late, 2] - 0.3)) < 1e-3
    assert np.max(np.abs(rec["info_l23"][late, 2] - 0.4)) < 1e-3
    assert abs(rec["pose"][-1, 2, 2]) < 1e-6  # φ_3 → φ_0 = 0 (Theorem 4)
    # the follower sits on the desired triangle's corner, on its starting side
    np.testing.assert_allclose(offset_point(rec["pose"][-1, 2], 0.1) - rec["pose"][-1, 0, :2],
                               [-math.sqrt(0.09 - 0.1125 ** 2), -0.1125], atol=1e-4)
    np.testing.assert_allclose(desired_point([0, 0], [0, -0.4], 0.3, 0.4, [-1, 0]),
                               [-math.sqrt(0.09 - 0.1125 ** 2), -0.1125])


def test_ll_sampled_at_10_hz_stays_near_continuous_and_is_unstable_at_1_hz():
    data = _toml("s001_ll")
    cont = _run(data)
    fast = _run(dict(data, effects={"controller_rate": 10.0}))
    slow = _run(dict(data, effects={"controller_rate": 1.0}))
    t = cont["t"]
    for key in ("info_l13", "info_l23"):
        assert np.max(np.abs(fast[key][:, 2] - cont[key][:, 2])) < 0.06  # measured 0.047, 0.050 m
    assert np.max(np.abs(fast["info_l13"][t >= 15.0, 2] - 0.3)) < 1e-3
    # 1 Hz: the lengths grow to metres (measured 4.6 m) instead of converging
    assert np.max(slow["info_l13"][t >= 20.0, 2]) > 1.0
    assert np.max(np.abs(slow["info_l23"][t >= 20.0, 2] - 0.4)) > 1.0


def test_ll_real_robot_setup_converges_to_0_4_m():
    rec = _run(_toml("s001_ll_real"))  # controller_rate 1/0.06 s
    late = rec["t"] >= 10.0
    assert np.max(np.abs(rec["info_l13"][late, 2] - 0.4)) < 1e-3
    assert np.max(np.abs(rec["info_l23"][late, 2] - 0.4)) < 1e-3


def test_ll_leaders_feasibility_and_table():
    s = load_scenario(ENVS / "s001_ll.toml")
    ctrl = s.make_controller()
    assert [ctrl.leaders_of(i) for i in range(3)] == [(), (), (0, 1)]
    assert ctrl.feasibility().ok
    ctrl.reset(3, 0.01, Observation(0.0, np.array([[0, 0, 0], [0, -0.4, 0], [-0.5, 0.3, 0]], float),
                                    np.zeros((3, 2))))
    report = ctrl.feasibility()
    assert report.ok and report["seed 001 §4.3.1 triangle"].lhs == pytest.approx(-0.3)
    curve = dict(s.controller_table, leader={"kind": "unicycle", "v": 0.1, "omega": 0.1})
    assert not make_controller(curve, None, None, s.robots).feasibility()["seed 001 Theorem 4 omega"].holds
    for bad, field in (({"leaders": [0, 2]}, "controller.leaders"),
                       ({"l_d": [0.05, 0.4]}, "controller.l_d[0]"),
                       ({"extra": 1}, "controller.extra")):
        with pytest.raises(ConfigError) as err:
            make_controller(dict(s.controller_table, **bad), None, None, s.robots)
        assert err.value.field == field


# --- registry and scenario files ---------------------------------------------------------

def test_registry_and_scenario_numbers():
    assert {"s001_cascade", "s001_lpsi", "s001_ll"} <= set(CONTROLLERS)
    s = load_scenario(ENVS / "s001_cascade_triangle.toml")
    np.testing.assert_array_equal([[p.x, p.y, p.theta] for p in s.placements],
                                  [[0, 0, 0], [-0.5, -0.5, 0], [-1, -1, 0]])  # (4.7)
    ctrl = s.make_controller()
    np.testing.assert_array_equal(ctrl.offsets, [[0, 0], [0.5, 0.5], [0.5, -0.5]])  # (4.6)
    assert ctrl.motion.command(3.0) == (0.1, 0.05) and tuple(ctrl.pose0) == (0, -2, 0)
    s = load_scenario(ENVS / "s001_lpsi.toml")
    np.testing.assert_array_equal([[p.x, p.y] for p in s.placements], [[0, 0], [-0.5, -0.6], [-0.5, -0.3]])
    assert [(f, j, l, round(math.degrees(p), 9)) for f, j, l, p in s.make_controller().pairs] == [
        (1, 0, 0.3, 210.0), (2, 0, 0.3, 150.0)]
    s = load_scenario(ENVS / "s001_lpsi_line_arc.toml")
    np.testing.assert_array_equal([[p.x, p.y] for p in s.placements], [[0, 0], [-0.45, 0.35], [-0.45, 0]])
    assert s.effects.controller_rate == 20.0
    s = load_scenario(ENVS / "s001_ll.toml")
    np.testing.assert_array_equal([[p.x, p.y] for p in s.placements], [[0, 0], [0, -0.4], [-0.5, 0.3]])
    assert s.make_controller().l_d == (0.3, 0.4)
    s = load_scenario(ENVS / "s001_ll_real.toml")
    np.testing.assert_array_equal([[p.x, p.y] for p in s.placements], [[0, 0], [0, 0.4], [-0.45, 0.15]])
    assert s.make_controller().l_d == (0.4, 0.4)
    assert s.effects.controller_period_steps(s.control_dt) == 6  # 60 ms
