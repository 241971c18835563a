"""The ideal unicycle backend: seed 000 (1) integrated with RK4, command held over τ."""

import math

import numpy as np
import pytest

from formation_mj.errors import ConfigError, SimulationDiverged
from formation_mj.maths import rk4_unicycle, wrap_angle
from formation_mj.physics import make_simulator
from formation_mj.physics.kinematic_backend import KinematicSimulator
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.world import RobotPlacement

SMALL = ROBOTS["s000_small"]
BURGER = ROBOTS["burger"]


def exact_arc(x0, y0, th0, v, w, t):
    """Closed-form solution of (1) for constant (v, ω)."""
    if w == 0.0:
        return x0 + v * t * math.cos(th0), y0 + v * t * math.sin(th0), th0
    th = th0 + w * t
    return x0 + v / w * (math.sin(th) - math.sin(th0)), y0 - v / w * (math.cos(th) - math.cos(th0)), th


def run_constant(sim, cmd, steps, mode="unicycle"):
    cmd = np.asarray(cmd, dtype=float)
    for _ in range(steps):
        sim.step(cmd, mode)
    return sim.robot_poses()


def test_straight_line_is_exact():
    sim = KinematicSimulator([RobotPlacement(SMALL, 1.0, 2.0, 0.7)], 0.01)
    pose = run_constant(sim, [[0.3, 0.0]], 1000)  # 10 s
    np.testing.assert_allclose(pose[0], [1 + 3 * math.cos(0.7), 2 + 3 * math.sin(0.7), 0.7], atol=1e-12)
    assert sim.time == pytest.approx(10.0, abs=1e-12)
    np.testing.assert_array_equal(sim.body_velocities(), [[0.3, 0.0]])


def test_circle_matches_closed_form_for_several_robots():
    placements = [RobotPlacement(SMALL, 0.0, 0.0, 0.0), RobotPlacement(BURGER, -1.0, 3.0, 2.5),
                  RobotPlacement(SMALL, 5.0, -2.0, -3.0)]
    cmd = np.array([[0.4, 0.5], [0.2, -1.3], [0.5, 11.0]])
    sim = KinematicSimulator(placements, 0.01)
    poses = run_constant(sim, cmd, 2000)  # 20 s, robot 0 goes round 1.6 times
    for p, (v, w), got in zip(placements, cmd, poses):
        x, y, th = exact_arc(p.x, p.y, p.theta, v, w, 20.0)
        np.testing.assert_allclose(got[:2], [x, y], atol=1e-9)
        assert got[2] == pytest.approx(float(wrap_angle(th)), abs=1e-9)
        assert -math.pi < got[2] <= math.pi
    # a full circle of radius v/ω closes on itself
    sim = KinematicSimulator([RobotPlacement(SMALL, 0.0, 0.0, 0.0)], 0.01)
    pose = run_constant(sim, [[0.5, 2 * math.pi / 10.0]], 1000)
    np.testing.assert_allclose(pose[0], [0.0, 0.0, 0.0], atol=1e-10)


def test_rk4_is_fourth_order():
    """Global error of one long step sequence shrinks 2⁴ = 16× when τ halves."""
    v, w, total = 1.0, 1.0, 4.0
    errors = []
    for h in (0.4, 0.2, 0.1):
        sim = KinematicSimulator([RobotPlacement(SMALL, 0.0, 0.0, 0.3)], h)
        x, y, _ = run_constant(sim, [[v, w]], int(round(total / h)))[0]
        ex, ey, _ = exact_arc(0.0, 0.0, 0.3, v, w, total)
        errors.append(math.hypot(x - ex, y - ey))
        # the textbook RK4 (k1..k4 on the full state) gives the same numbers
        def f(s):
            return np.array([v * math.cos(s[2]), v * math.sin(s[2]), w])
        s = np.array([0.0, 0.0, 0.3])
        for _ in range(int(round(total / h))):
            k1 = f(s)
            k2 = f(s + h / 2 * k1)
            k3 = f(s + h / 2 * k2)
            k4 = f(s + h * k3)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        assert (x, y) == (pytest.approx(s[0], abs=1e-13), pytest.approx(s[1], abs=1e-13))
        xr, yr, _ = rk4_unicycle(0.0, 0.0, 0.3, v, w, h)  # the scalar helper, one step
        k = h / 6 * (f([0, 0, 0.3]) + 4 * f([0, 0, 0.3 + h / 2 * w]) + f([0, 0, 0.3 + h * w]))
        assert (xr, yr) == (pytest.approx(k[0], abs=1e-15), pytest.approx(k[1], abs=1e-15))
    assert errors[0] / errors[1] == pytest.approx(16.0, rel=0.1)
    assert errors[1] / errors[2] == pytest.approx(16.0, rel=0.05)
    assert errors[2] < 1e-5
    # explicit Euler-size error would be ~h; RK4 with τ = 0.01 is ~1e-12 over a lap
    sim = KinematicSimulator([RobotPlacement(SMALL, 0.0, 0.0, 0.3)], 0.01)
    pose = run_constant(sim, [[v, w]], 400)
    ex, ey, _ = exact_arc(0.0, 0.0, 0.3, v, w, 4.0)
    assert math.hypot(pose[0, 0] - ex, pose[0, 1] - ey) < 1e-11


def test_wheel_and_voltage_modes_convert_through_the_robot_geometry():
    r, half = SMALL.wheel_radius, SMALL.wheel_separation / 2
    v, w = 0.3, 2.0
    wheels = np.array([[(v - w * half) / r, (v + w * half) / r]])
    k = SMALL.motor.motor_constant
    sims = {mode: KinematicSimulator([RobotPlacement(SMALL, 0.0, 0.0, 0.2)], 0.01)
            for mode in ("unicycle", "wheels", "voltage")}
    cmds = {"unicycle": [[v, w]], "wheels": wheels, "voltage": wheels * k}
    for mode, sim in sims.items():
        run_constant(sim, cmds[mode], 300, mode)
        np.testing.assert_allclose(sim.body_velocities(), [[v, w]], atol=1e-12)
        np.testing.assert_allclose(sim.wheel_speeds(), wheels, atol=1e-12)
        np.testing.assert_allclose(sim.motor_voltages(), wheels * k, atol=1e-12)
    ref = sims["unicycle"].robot_poses()
    np.testing.assert_allclose(sims["wheels"].robot_poses(), ref, atol=1e-12)
    np.testing.assert_allclose(sims["voltage"].robot_poses(), ref, atol=1e-12)
    x, y, th = exact_arc(0.0, 0.0, 0.2, v, w, 3.0)
    np.testing.assert_allclose(ref[0], [x, y, wrap_angle(th)], atol=1e-9)


def test_no_saturation_by_default_and_clipping_on_request():
    cmd = [[2.0, 0.0]]  # 2 m/s -> 100 rad/s per wheel > 52 rad/s limit
    ideal = KinematicSimulator([RobotPlacement(SMALL)], 0.01)
    clipped = KinematicSimulator([RobotPlacement(SMALL)], 0.01, saturate=True)
    run_constant(ideal, cmd, 100)
    run_constant(clipped, cmd, 100)
    assert ideal.robot_poses()[0, 0] == pytest.approx(2.0, abs=1e-12)
    np.testing.assert_array_equal(ideal.motor_saturated(), [[True, True]])
    limit = SMALL.wheel_speed_limit
    assert clipped.robot_poses()[0, 0] == pytest.approx(limit * SMALL.wheel_radius, abs=1e-12)
    np.testing.assert_allclose(clipped.wheel_speeds(), [[limit, limit]])
    np.testing.assert_array_equal(clipped.motor_saturated(), [[True, True]])
    ideal.step(np.array([[0.1, 0.0]]))
    np.testing.assert_array_equal(ideal.motor_saturated(), [[False, False]])
    np.testing.assert_array_equal(ideal.motor_torques(), np.zeros((1, 2)))
    np.testing.assert_array_equal(ideal.slip_ratios(), np.zeros((1, 2)))
    assert ideal.payload_pose() is None and ideal.payload_tilt() is None
    assert ideal.payload_contact_forces() is None


def test_nan_command_raises_and_leaves_state_untouched():
    sim = KinematicSimulator([RobotPlacement(SMALL, 1.0, 0.0, 0.0), RobotPlacement(SMALL, 0.0, 1.0, 0.0)],
                             0.01)
    run_constant(sim, [[0.1, 0.1], [0.1, 0.1]], 5)
    before = sim.robot_poses()
    with pytest.raises(SimulationDiverged) as err:
        sim.step(np.array([[0.1, 0.1], [math.nan, 0.0]]))
    assert err.value.step == 6 and err.value.time == pytest.approx(0.06)
    assert "robots [1]" in err.value.reason
    np.testing.assert_array_equal(sim.robot_poses(), before)
    assert sim.steps == 5
    with pytest.raises(SimulationDiverged):
        sim.step(np.array([[0.1, math.inf], [0.1, 0.1]]), "wheels")


def test_bad_command_shape_and_mode():
    sim = KinematicSimulator([RobotPlacement(SMALL)], 0.01)
    with pytest.raises(ValueError, match="shape"):
        sim.step(np.zeros((2, 2)))
    with pytest.raises(ConfigError, match="unicycle, wheels, voltage"):
        sim.step(np.zeros((1, 2)), "torque")
    with pytest.raises(ConfigError):
        KinematicSimulator([RobotPlacement(SMALL)], 0.0)


def test_same_inputs_give_bit_identical_runs_and_reset_restarts():
    rng = np.random.default_rng(7)
    cmds = rng.uniform([-0.5, -11.0], [0.5, 11.0], size=(500, 5, 2))
    placements = [RobotPlacement(SMALL, i, -i, 0.3 * i) for i in range(5)]
    runs = []
    for _ in range(2):
        sim = make_simulator("kinematic", placements, 0.01)
        assert isinstance(sim, KinematicSimulator)
        traj = []
        for c in cmds:
            sim.step(c)
            traj.append(sim.robot_poses())
        runs.append(np.array(traj))
    assert np.array_equal(runs[0], runs[1])
    assert not np.allclose(runs[0][0], runs[0][-1])
    sim.reset()
    assert sim.time == 0.0
    np.testing.assert_array_equal(sim.robot_poses(), [[p.x, p.y, p.theta] for p in placements])
    np.testing.assert_array_equal(sim.body_velocities(), np.zeros((5, 2)))
    for c in cmds:
        sim.step(c)
    assert np.array_equal(sim.robot_poses(), runs[0][-1])


def test_command_array_is_copied():
    sim = KinematicSimulator([RobotPlacement(SMALL)], 0.01)
    cmd = np.array([[0.2, 0.1]])
    sim.step(cmd)
    cmd[:] = 99.0
    np.testing.assert_array_equal(sim.body_velocities(), [[0.2, 0.1]])


def test_wrap_angle_range():
    a = np.array([-3 * math.pi, -math.pi, -0.1, 0.0, math.pi, 3 * math.pi + 0.2, 100.0])
    w = wrap_angle(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    assert w[1] == pytest.approx(math.pi) and w[4] == pytest.approx(math.pi)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_overflowing_state_raises():
    # a finite command whose displacement over a (long) step overflows to inf
    sim = KinematicSimulator([RobotPlacement(SMALL, 1.0, 0.0, 0.0)], 10.0)
    with pytest.raises(SimulationDiverged, match="non-finite robot state"):
        sim.step(np.array([[1.79e308, 0.0]]))
    assert sim.robot_poses()[0, 0] == 1.0
