"""Seed 000 controller pieces: the law (7)-(8), θ_d memory (2)/(6), the formation (14)-(15),
the factories and the feasibility report."""

import math

import numpy as np
import pytest

from formation_mj.control.controllers import CONTROLLERS, Observation, SaturatedTracking, make_controller
from formation_mj.control.feasibility import Condition, FeasibilityReport
from formation_mj.control.formation import CircularFormation, make_formation
from formation_mj.control.trajectories import Circle, Ellipse
from formation_mj.errors import ConfigError
from formation_mj.physics.robots import ROBOTS

SMALL = ROBOTS["s000_small"]


def obs(t, poses):
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    return Observation(t, poses, np.zeros((len(poses), 2)))


# --- the law --------------------------------------------------------------------------

def test_law_matches_equations_7_8_and_6():
    ref = Ellipse((0, 0), (10, 6), 200.0)
    ctrl = SaturatedTracking(ref, None, [SMALL], v_max=0.5, omega_max=10.0, eta_v=3.0,
                             eta_omega=2.0, Omega_max=6.0, epsilon_theta=0.1)
    ctrl.reset(1, 0.05, None)
    pose1, pose2 = [1.0, -2.0, 0.3], [1.2, -1.9, 0.5]
    out1 = ctrl.compute(obs(0.0, pose1))
    out2 = ctrl.compute(obs(0.05, pose2))
    for t, pose, out in ((0.0, pose1, out1), (0.05, pose2, out2)):
        xd, yd = ref.position(t)
        ex, ey = xd - pose[0], yd - pose[1]
        d = math.hypot(ex, ey)
        np.testing.assert_allclose(out.target, [[xd, yd]])
        assert out.info["D"][0] == pytest.approx(d)
        e_th = math.atan2(ey, ex) - pose[2]
        assert out.info["e_theta"][0] == pytest.approx(e_th)
        assert out.cmd[0, 0] == pytest.approx(0.5 * math.cos(e_th) * 3 * d / (1 + 3 * d))
    th_d1 = math.atan2(*(ref.position(0.0) - np.array(pose1[:2]))[::-1])
    th_d2 = math.atan2(*(ref.position(0.05) - np.array(pose2[:2]))[::-1])
    rate = (th_d2 - th_d1) / 0.05  # seed 000 (6)
    assert out2.info["theta_d_dot_hat"][0] == pytest.approx(rate)
    assert out1.info["theta_d_dot_hat"][0] == 0.0  # first step: θ_d(−τ) := θ_d(0)
    assert out2.cmd[0, 1] == pytest.approx(4.0 * math.tanh(2.0 * out2.info["e_theta"][0]) + rate)


def test_output_is_not_clipped():
    """A target jumping around the robot makes |θ̂̇_d| ≫ Ω_max; ω is returned as computed."""
    ref = Circle((0, 0), 1.0, 0.4)  # 2.5 laps/s around a robot at the centre
    ctrl = SaturatedTracking(ref, None, [SMALL])
    ctrl.reset(1, 0.01, None)
    ctrl.compute(obs(0.0, [0.0, 0.0, 0.0]))
    out = ctrl.compute(obs(0.01, [0.0, 0.0, 0.0]))
    rate = 2 * math.pi / 0.4
    assert out.info["theta_d_dot_hat"][0] == pytest.approx(rate)
    assert out.cmd[0, 1] > 11.5  # 15.7 + (11.5 − 7.9) tanh(10 e_θ)


def test_theta_d_and_theta_are_unwrapped_across_pi():
    """Target circling a fixed robot through θ = ±π: θ_d keeps increasing (2), and a robot
    whose measured (wrapped) heading follows 0.1 rad behind keeps e_θ = 0.1."""
    ref = Circle((0, 0), 1.0, 20.0, phase=2.5)
    ctrl = SaturatedTracking(ref, None, [SMALL])
    ctrl.reset(2, 0.1, None)
    theta_d, e_theta, rates = [], [], []
    for k in range(40):  # phase 2.5 -> 2.5 + 2π·4/20 = 3.76 rad
        t = 0.1 * k
        phi = 2.5 + 2 * math.pi * t / 20.0
        wrapped = math.atan2(math.sin(phi - 0.1), math.cos(phi - 0.1))
        out = ctrl.compute(obs(t, [[0.0, 0.0, 3.0], [0.0, 0.0, wrapped]]))
        theta_d.append(out.info["theta_d"])
        e_theta.append(out.info["e_theta"])
        rates.append(out.info["theta_d_dot_hat"])
    theta_d, e_theta, rates = map(np.array, (theta_d, e_theta, rates))
    assert theta_d[-1, 0] > math.pi + 0.5  # beyond π, not wrapped to −π
    np.testing.assert_allclose(np.diff(theta_d[:, 0]), 2 * math.pi * 0.1 / 20, atol=1e-12)
    np.testing.assert_allclose(rates[1:], 2 * math.pi / 20, atol=1e-9)
    np.testing.assert_allclose(e_theta[:, 1], 0.1, atol=1e-12)
    np.testing.assert_allclose(e_theta[:, 0], theta_d[:, 0] - 3.0, atol=1e-12)


def test_initial_branch_is_nearest_to_the_heading():
    ref = Circle((0, 0), 1.0, 20.0, phase=math.pi - 0.05)  # target at bearing ≈ +π
    ctrl = SaturatedTracking(ref, None, [SMALL])
    ctrl.reset(1, 0.01, None)
    out = ctrl.compute(obs(0.0, [0.0, 0.0, -3.1]))  # heading ≈ −π
    assert out.info["e_theta"][0] == pytest.approx((math.pi - 0.05) - (-3.1) - 2 * math.pi)


def test_zero_distance_keeps_heading():
    ref = Ellipse((0, 0), (10, 6), 200.0)
    ctrl = SaturatedTracking(ref, None, [SMALL])
    ctrl.reset(1, 0.01, None)
    out = ctrl.compute(obs(0.0, [10.0, 0.0, 1.0]))
    np.testing.assert_array_equal(out.cmd, [[0.0, 0.0]])
    assert out.info["theta_d"][0] == 1.0 and out.info["e_theta"][0] == 0.0


def test_reset_is_required_and_checks_sizes():
    ref = Ellipse((0, 0), (10, 6), 200.0)
    ctrl = SaturatedTracking(ref, CircularFormation(1.0, [0.0, 1.0]), [SMALL, SMALL])
    with pytest.raises(RuntimeError):
        ctrl.compute(obs(0.0, [[0, 0, 0], [1, 1, 0]]))
    with pytest.raises(ValueError):
        ctrl.reset(3, 0.01, None)


# --- the formation -------------------------------------------------------------------

def test_formation_geometry_14_15():
    f = CircularFormation(2.0, [0.0, math.pi / 2, 2.0])
    np.testing.assert_allclose(f.local_offsets(), [[2, 0], [0, 2], [2 * math.cos(2), 2 * math.sin(2)]],
                               atol=1e-15)
    tgt = f.targets([10.0, -1.0, 0.7])
    expect = [[10 + 2 * math.cos(0.7 + a), -1 + 2 * math.sin(0.7 + a)] for a in (0.0, math.pi / 2, 2.0)]
    np.testing.assert_allclose(tgt, expect, atol=1e-12)
    ref = Circle((0, 0), 10.0, 200.0)
    np.testing.assert_allclose(f.initial_leader_pose(ref), [10.0, 0.0, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(CircularFormation(2.0, [0.0], [1, 2, 3]).initial_leader_pose(ref), [1, 2, 3])


def test_reference_leader_rides_on_the_reference():
    ref = Ellipse((0, 0), (10, 5), 360.0)
    f = CircularFormation(4.0, [0.0, math.pi / 2], leader="reference")
    ctrl = SaturatedTracking(ref, f, [SMALL, SMALL])
    ctrl.reset(2, 0.01, None)
    ctrl.compute(obs(0.0, [[0, 0, 0], [1, 0, 0]]))
    out = ctrl.compute(obs(37.0, [[0, 0, 0], [1, 0, 0]]))
    x0, y0 = ref.position(37.0)
    h = float(ref.heading(37.0))
    np.testing.assert_allclose(ctrl.leader_pose, [x0, y0, h])
    np.testing.assert_allclose(out.target, f.targets([x0, y0, h]))


def test_unicycle_leader_holds_its_command_over_the_step():
    ref = Circle((0, 0), 10.0, 200.0)
    f = CircularFormation(2.0, [0.0], leader_pose=[9.0, 0.0, 1.0])
    ctrl = SaturatedTracking(ref, f, [SMALL])
    ctrl.reset(1, 0.01, None)
    ctrl.compute(obs(0.0, [[0, 0, 0]]))
    v0, w0 = ctrl.leader_command
    d = math.hypot(1.0, 0.0)
    assert v0 == pytest.approx(0.52 * math.cos(0.0 - 1.0) * 10 * d / (1 + 10 * d))
    assert w0 == pytest.approx(3.6 * math.tanh(10 * (0.0 - 1.0)))
    ctrl.compute(obs(0.01, [[0, 0, 0]]))
    th = 1.0 + 0.01 * w0
    x = 9.0 + v0 / w0 * (math.sin(th) - math.sin(1.0))
    y = -v0 / w0 * (math.cos(th) - math.cos(1.0))
    np.testing.assert_allclose(ctrl.leader_pose, [x, y, th], atol=1e-12)


def test_make_formation():
    f = make_formation({"kind": "circular", "radius": 2.0, "angles": [0.0, 1.0, 2.0]}, 3)
    assert f.radius == 2.0 and f.angles.tolist() == [0.0, 1.0, 2.0] and f.leader == "unicycle"
    f = make_formation({"kind": "circular", "radius": 1.5, "leader": "reference",
                        "leader_pose": [10, 0, 1.57]}, 4)
    np.testing.assert_allclose(f.angles, [0, math.pi / 2, math.pi, 3 * math.pi / 2])
    assert f.leader == "reference" and f.leader_pose.tolist() == [10.0, 0.0, 1.57]


@pytest.mark.parametrize("table, field", [
    ({"kind": "circular", "radius": 2.0, "angles": [0.0, 1.0]}, "formation.angles"),
    ({"kind": "circular", "radius": 0.0, "angles": [0.0, 1.0, 2.0]}, "formation.radius"),
    ({"kind": "circular", "radius": -1.0}, "formation.radius"),
    ({"kind": "circular"}, "formation.radius"),
    ({"kind": "line", "radius": 1.0}, "formation.kind"),
    ({"radius": 1.0}, "formation.kind"),
    ({"kind": "circular", "radius": 1.0, "radus": 2}, "formation.radus"),
    ({"kind": "circular", "radius": 1.0, "angles": [0, "x", 1]}, "formation.angles[1]"),
    ({"kind": "circular", "radius": 1.0, "leader_pose": [1, 2]}, "formation.leader_pose"),
    ({"kind": "circular", "radius": 1.0, "leader": "ghost"}, "formation.leader"),
])
def test_make_formation_rejects(table, field):
    with pytest.raises(ConfigError) as err:
        make_formation(table, 3)
    assert err.value.field == field


# --- the registry -------------------------------------------------------------------

def test_registry_and_defaults_are_table_1():
    assert CONTROLLERS["s000_saturated_tracking"] is SaturatedTracking
    ref = Ellipse((0, 0), (10, 6), 200.0)
    ctrl = make_controller({"name": "s000_saturated_tracking"}, ref, None, [SMALL])
    assert ctrl.params() == {"v_max": 0.52, "omega_max": 11.5, "eta_v": 10.0, "eta_omega": 10.0,
                             "Omega_max": 7.9, "epsilon_theta": 0.1}
    ctrl = make_controller({"name": "s000_saturated_tracking", "eta_v": 5, "v_max": 0.4}, ref, None, [SMALL])
    assert (ctrl.p.eta_v, ctrl.p.v_max, ctrl.p.omega_max) == (5.0, 0.4, 11.5)


@pytest.mark.parametrize("table, field, text", [
    ({"name": "pid"}, "controller.name", "allowed: s000_saturated_tracking"),
    ({}, "controller.name", "allowed: s000_saturated_tracking"),
    ({"name": "s000_saturated_tracking", "eta_vv": 1.0}, "controller.eta_vv", "eta_v"),
    ({"name": "s000_saturated_tracking", "eta_v": -1.0}, "controller.eta_v", "outside"),
    ({"name": "s000_saturated_tracking", "omega_max": "fast"}, "controller.omega_max", "number"),
    ({"name": "s000_saturated_tracking", "Omega_max": True}, "controller.Omega_max", "number"),
])
def test_make_controller_rejects(table, field, text):
    with pytest.raises(ConfigError) as err:
        make_controller(table, Ellipse((0, 0), (10, 6), 200.0), None, [SMALL])
    assert err.value.field == field and text in str(err.value)


def test_make_controller_checks_formation_size():
    with pytest.raises(ConfigError) as err:
        make_controller({"name": "s000_saturated_tracking"}, Circle((0, 0), 10, 200),
                        CircularFormation(2.0, [0.0, 1.0]), [SMALL] * 3)
    assert err.value.field == "formation.angles"


# --- feasibility -------------------------------------------------------------------

def test_feasibility_reports_each_condition_with_numbers():
    ref = Ellipse((0, 0), (10, 6), 200.0)
    ok = SaturatedTracking(ref, None, [SMALL]).feasibility()
    assert ok.ok and ok.failed == []
    assert [c.equation for c in ok.conditions] == [
        "seed 000 (9)", "seed 000 (10)", "seed 000 Assumption 3", "seed 000 (1), Table 1"]
    c9 = ok["seed 000 (9)"]
    assert c9.lhs == 10.0 and c9.rhs == pytest.approx(2 * (11.5 - 0.2) / (3 * 0.52))
    assert ok["seed 000 (10)"].rhs == pytest.approx(11.4)
    assert ok["seed 000 Assumption 3"].rhs == pytest.approx(math.pi / 10)
    assert ok["seed 000 (1), Table 1"].lhs == pytest.approx((0.52 + 11.5 * 0.045) / 0.02)
    assert "WARNING" not in ok.format() and "14.4872" in ok.format()

    bad = SaturatedTracking(ref, None, [SMALL, ROBOTS["burger"]], v_max=0.3, eta_v=30.0,
                            Omega_max=11.45).feasibility()
    assert not bad.ok
    failed = {c.equation for c in bad.failed}
    assert failed == {"seed 000 (9)", "seed 000 (10)", "seed 000 Assumption 3", "seed 000 (1), Table 1"}
    text = bad.format()
    assert text.count("WARNING") == 4
    assert "WARNING: seed 000 (9)" in text and "30 < 25.1111" in text
    assert "WARNING: seed 000 (10)" in text and "11.45 < 11.4" in text
    assert "burger" in text  # the wheel-speed check fails for the burger only
    assert sum(c.equation == "seed 000 (1), Table 1" for c in bad.failed) == 1

    formation = SaturatedTracking(Circle((0, 0), 10, 200), CircularFormation(2.0, [0.0] * 5),
                                  [SMALL] * 5).feasibility()
    assert formation.ok
    assert formation["seed 000 (16)"].rhs == pytest.approx(10.0)
    assert formation["seed 000 (17)"].lhs == pytest.approx(math.pi / 10 * 1.2)


def test_condition_and_report_objects():
    c = Condition.check("x", "eq (1)", 1.0, "<", 2.0, "m")
    assert c.holds and "[ok" in c.format()
    assert not Condition.check("x", "eq (1)", math.nan, "<", 2.0).holds
    assert Condition.check("x", "eq (1)", 2.0, "<=", 2.0).holds
    with pytest.raises(ValueError):
        Condition.check("x", "eq", 1.0, "~", 2.0)
    r = FeasibilityReport("t", [c, Condition.check("y", "eq (2)", 3.0, ">", 4.0)])
    assert not r.ok and [f.name for f in r.failed] == ["y"]
    assert r.as_dict()["conditions"][1]["holds"] is False
    assert "WARNING: eq (2) y fails: 3 > 4 does not hold" in r.format()
