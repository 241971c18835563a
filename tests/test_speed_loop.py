"""The wheel-speed loop, seed 001 (3.10), in the physics (default) and as the discrete loop.

``Conditions.speed_loop = "physics"`` closes the PI inside MuJoCo's dcmotor actuator so that
a control step is one ``mj_step(model, data, nstep)`` call; ``"discrete"`` keeps seed 001
sec. 3.2.4's loop at ``speed_loop_rate`` in Python. Figures asserted were measured with
mujoco 4.1 (benchmarks/speed_loop_fidelity.py prints them); the bounds leave a margin.
"""

from __future__ import annotations

import pickle

import mujoco
import numpy as np
import pytest
from conftest import load_benchmark

from formation_mj.errors import ConfigError
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.mujoco_backend import MujocoSimulator
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.world import RobotPlacement

BURGER = ROBOTS["burger"]


def lifted_wheel_step(robot, conditions: Conditions, target: float, seconds: float = 1.0,
                      control_dt: float = 0.01):
    """Times [s] and left-wheel speeds [rad/s] of a wheel-speed step to ``target``, the chassis
    held up (benchmarks/speed_loop_fidelity.py's probe, so the table and the bounds agree)."""
    t, w, _ = load_benchmark("speed_loop_fidelity").lifted_wheel_step(robot, conditions, seconds, control_dt,
                                                                    target)
    return t, w


def step_target(robot) -> float:
    """Half the speed the wheel can reach (the firmware limit or the no-load speed) [rad/s]."""
    return 0.5 * min(robot.wheel_speed_limit, robot.motor.no_load_speed)


# --- tracking and stability --------------------------------------------------------------
@pytest.mark.parametrize("name", list(ROBOTS))
def test_physics_loop_tracks_a_wheel_speed_step_on_a_lifted_wheel(name):
    """Measured at the 5 ms default: within 2.5 % of the step from 0.3 s on (Burger, the
    slowest: 1.6 % at 0.3 s), within 0.3 % at 1 s, overshoot 2-9 %."""
    robot = ROBOTS[name]
    target = step_target(robot)
    t, w = lifted_wheel_step(robot, Conditions(), target)
    error = np.abs(w - target) / target
    assert error[t >= 0.3 - 1e-9].max() < 0.025
    assert error[-1] < 0.003
    assert w.max() < 1.12 * target


@pytest.mark.slow
@pytest.mark.parametrize("timestep", [0.0001, 0.01])
@pytest.mark.parametrize("name", list(ROBOTS))
def test_physics_loop_is_stable_and_tracks_over_the_allowed_timesteps(name, timestep):
    robot = ROBOTS[name]
    target = step_target(robot)
    control_dt = 0.01 if timestep < 0.01 else 0.02
    t, w = lifted_wheel_step(robot, Conditions(physics_timestep=timestep), target, control_dt=control_dt)
    error = np.abs(w - target) / target
    assert error[t >= 0.5].max() < 0.02
    assert w.max() < 1.15 * target


@pytest.mark.slow
@pytest.mark.parametrize("timestep", [0.0001, 0.005, 0.01])
def test_all_robot_types_on_the_floor_under_random_commands_stay_plausible(timestep):
    """Every robot type in one scene, random (v, ω) within their limits every 0.1 s for 4 s:
    no divergence (the plausibility monitor runs every control step), wheels near their
    setpoints at the end of each held command (measured: within 4.5 % of the wheel-speed
    limit, s000_small the worst)."""
    placements = [RobotPlacement(robot, x=1.0 * i) for i, robot in enumerate(ROBOTS.values())]
    sim = MujocoSimulator(placements, 0.02, Conditions(physics_timestep=timestep))
    rng = np.random.default_rng(3)
    limits = np.array([[r.v_max, r.omega_max] for r in sim.robots])
    limit_rad = np.array([r.wheel_speed_limit for r in sim.robots])
    worst = []
    for _ in range(40):
        command = rng.uniform(-0.5, 0.5, size=limits.shape) * limits
        for _ in range(5):
            sim.step(command)
        wheel_error = np.abs(sim.wheel_speeds() - sim.wheel_references(command, "unicycle"))
        worst.append((wheel_error / limit_rad[:, None]).max())
    assert max(worst) < 0.1  # of each robot's wheel-speed limit, 0.1 s after a new command
    assert not sim.data.warning.number.any()


# --- one control step, one mj_step -------------------------------------------------------
class CountingStep:
    """Stands in for mujoco.mj_step: counts the calls and checks that ctrl is the same
    before and after each (nothing can change it between the physics steps of one call)."""

    def __init__(self):
        self.calls: list[int] = []
        self._real = mujoco.mj_step

    def __call__(self, model, data, nstep=1):
        ctrl = data.ctrl.copy()
        self._real(model, data, nstep)
        assert np.array_equal(ctrl, data.ctrl)
        self.calls.append(nstep)


@pytest.mark.parametrize("timestep, control_dt", [(0.005, 0.01), (0.001, 0.05), (0.0001, 0.01)])
def test_one_control_step_is_one_mj_step_call(monkeypatch, timestep, control_dt):
    sim = MujocoSimulator([RobotPlacement(BURGER)], control_dt, Conditions(physics_timestep=timestep))
    counter = CountingStep()
    monkeypatch.setattr(mujoco, "mj_step", counter)
    assert sim.single_call
    n = sim.physics_steps_per_control
    assert n == round(control_dt / timestep)
    for command, mode in [([0.1, 0.5], "unicycle"), ([2.0, -1.0], "wheels"), ([5.0, 6.0], "voltage"),
                          ([0.1, 0.0], "unicycle")]:
        sim.step(np.array([command]), mode)
    assert counter.calls == [n] * 4
    assert sim._physics_steps == 4 * n


def test_the_position_setpoint_ramps_at_the_commanded_wheel_speed_inside_mujoco():
    """The slewed position setpoint (the actuator's activation) ends one control step ahead
    by exactly ω_ref·control_dt, having moved ω_ref·dt per physics step."""
    sim = MujocoSimulator([RobotPlacement(BURGER)], 0.05, Conditions(physics_timestep=0.001))
    wheels = np.array([[1.5, -2.5]])
    sim.step(wheels, "wheels")  # from rest: not saturated, so no anti-windup correction
    start = sim.data.act[sim.index.slew_act].copy()
    sim.begin_step(wheels, "wheels")
    ramp = []
    for _ in range(sim.physics_steps_per_control):
        mujoco.mj_step(sim.model, sim.data)
        ramp.append(sim.data.act[sim.index.slew_act].copy())
    sim.count_physics_steps(sim.physics_steps_per_control)
    sim.end_step()
    increments = np.diff(np.concatenate([start[None], np.array(ramp)]), axis=0)
    np.testing.assert_allclose(increments, np.broadcast_to(wheels * 0.001, increments.shape), rtol=1e-6)
    np.testing.assert_allclose(ramp[-1], start + wheels[0] * 0.05, rtol=0, atol=1e-12)


def test_begin_step_mj_step_end_step_is_step_bit_for_bit():
    """The batch stepper's protocol gives exactly what step() gives."""
    placements = [RobotPlacement(BURGER), RobotPlacement(ROBOTS["mtracker"], x=1.0)]
    a = MujocoSimulator(placements, 0.02, Conditions())
    b = MujocoSimulator(placements, 0.02, Conditions())
    rng = np.random.default_rng(0)
    for k in range(60):
        command = rng.uniform(-1, 1, size=(2, 2)) * [0.2, 2.0]
        mode = "voltage" if 20 <= k < 25 else "unicycle"
        if mode == "voltage":
            command = command * 50.0
        a.step(command, mode)
        b.begin_step(command, mode)
        mujoco.mj_step(b.model, b.data, b.physics_steps_per_control)
        b.count_physics_steps(b.physics_steps_per_control)
        b.end_step()
    assert np.array_equal(a.data.qpos, b.data.qpos) and np.array_equal(a.data.act, b.data.act)
    assert np.array_equal(a.motor_voltages(), b.motor_voltages())
    assert a._physics_steps == b._physics_steps == 60 * a.physics_steps_per_control


# --- the discrete loop -------------------------------------------------------------------
def test_discrete_loop_still_runs_at_its_rate(monkeypatch):
    sim = MujocoSimulator([RobotPlacement(BURGER)], 0.01,
                          Conditions(speed_loop="discrete", speed_loop_rate=500.0, physics_timestep=0.001))
    counter = CountingStep()
    monkeypatch.setattr(mujoco, "mj_step", counter)
    assert not sim.single_call
    sim.step(np.array([[0.1, 0.0]]))
    assert counter.calls == [2] * 5  # five updates of the loop, 2 ms (two physics steps) apart
    sim.step(np.array([[11.1, 11.1]]), "voltage")  # voltage needs no loop: one call
    assert counter.calls[5:] == [10]
    with pytest.raises(RuntimeError, match="use step"):
        sim.begin_step(np.array([[0.1, 0.0]]))


def test_discrete_loop_tracks_and_saturates():
    sim = MujocoSimulator([RobotPlacement(BURGER)], 0.01, Conditions(speed_loop="discrete"))
    assert sim.single_call  # 100 Hz = the control rate: one update, one mj_step call
    for _ in range(100):
        sim.step(np.array([[0.15, 0.0]]))
    assert sim.wheel_speeds()[0] == pytest.approx([0.15 / BURGER.wheel_radius] * 2, rel=0.005)
    assert not sim.motor_saturated().any()
    for _ in range(100):
        sim.step(np.array([[0.22, 0.0]]))
    assert sim.motor_saturated().all()
    assert np.abs(sim.motor_voltages()) == pytest.approx(np.full((1, 2), BURGER.motor.voltage))


@pytest.mark.parametrize("speed_loop", ["physics", "discrete"])
def test_saturation_and_voltages_are_reported(speed_loop):
    sim = MujocoSimulator([RobotPlacement(BURGER)], 0.01, Conditions(speed_loop=speed_loop))
    for _ in range(100):
        sim.step(np.array([[0.15, 0.0]]))
    assert not sim.motor_saturated().any()
    # at steady speed the voltage is about the back-EMF K·ω plus the little torque the drag needs
    assert sim.motor_voltages()[0] == pytest.approx(
        [BURGER.motor.motor_constant * 0.15 / BURGER.wheel_radius] * 2, rel=0.03)
    for _ in range(100):  # 0.22 m/s is beyond what 11.1 V allows
        sim.step(np.array([[0.22, 0.0]]))
    assert sim.motor_saturated().all()
    assert np.abs(sim.motor_voltages()) == pytest.approx(np.full((1, 2), BURGER.motor.voltage))
    sim.step(np.array([[20.0, -3.0]]), "voltage")
    assert sim.motor_saturated().tolist() == [[True, False]]
    assert sim.motor_voltages().tolist() == [[BURGER.motor.voltage, -3.0]]


@pytest.mark.slow
def test_both_loops_give_close_straight_line_speeds():
    """Burger on μ = 1: at 0.15 m/s the two loops' mean speeds over the last second of 3 s
    agree within 0.3 % (measured 0.05 %); at full voltage they are the same motor."""
    speeds = {}
    for loop in ("physics", "discrete"):
        sim = MujocoSimulator([RobotPlacement(BURGER)], 0.01, Conditions(speed_loop=loop))
        v = []
        for _ in range(300):
            sim.step(np.array([[0.15, 0.0]]))
            v.append(sim.body_velocities()[0, 0])
        full = []
        for _ in range(300):
            sim.step(np.full((1, 2), BURGER.motor.voltage), "voltage")
            full.append(sim.body_velocities()[0, 0])
        speeds[loop] = (np.mean(v[-100:]), np.mean(full[-100:]))
    assert speeds["physics"][0] == pytest.approx(speeds["discrete"][0], rel=0.003)
    assert speeds["physics"][0] == pytest.approx(0.15, rel=0.01)
    assert speeds["physics"][1] == pytest.approx(speeds["discrete"][1], rel=0.002)


def test_voltage_commands_in_between_keep_the_speed_loop_going():
    """Physics loop: a voltage command switches the controller off and back; the robot then
    tracks the speed command again."""
    sim = MujocoSimulator([RobotPlacement(BURGER)], 0.01, Conditions())
    for _ in range(50):
        sim.step(np.array([[0.1, 0.0]]))
    for _ in range(20):
        sim.step(np.array([[3.0, 3.0]]), "voltage")
    assert sim.wheel_speeds()[0] == pytest.approx([3.0 / BURGER.motor.motor_constant] * 2, rel=0.05)
    for _ in range(150):
        sim.step(np.array([[0.1, 0.0]]))
    assert sim.wheel_speeds()[0] == pytest.approx([0.1 / BURGER.wheel_radius] * 2, rel=0.01)


# --- configuration -----------------------------------------------------------------------
def test_bad_speed_loop_is_refused_with_the_field_named():
    with pytest.raises(ConfigError) as raised:
        Conditions(speed_loop="python")
    assert raised.value.field == "conditions.speed_loop"
    assert "physics" in raised.value.message and "discrete" in raised.value.message
    with pytest.raises(ConfigError, match="conditions.speed_loop"):
        Conditions.from_mapping({"speed_loop": 1})
    assert Conditions.from_mapping({"speed_loop": "discrete"}).speed_loop == "discrete"
    assert Conditions().speed_loop == "physics"


def test_speed_loop_cannot_change_on_a_built_simulator():
    sim = MujocoSimulator([RobotPlacement(BURGER)], 0.01, Conditions())
    with pytest.raises(ConfigError, match="conditions.speed_loop"):
        sim.apply_conditions(Conditions(speed_loop="discrete"))


@pytest.mark.parametrize("speed_loop", ["physics", "discrete"])
def test_conditions_applied_in_place_step_like_a_fresh_build(speed_loop):
    """Per-episode randomization (voltage and torque scale, friction, payload) in place gives
    the trajectory of a simulator built with those conditions, bit for bit."""
    placements = [RobotPlacement(BURGER), RobotPlacement(BURGER, x=0.5)]
    base = Conditions(speed_loop=speed_loop)
    drawn = base.replace(voltage_scale=0.8, torque_scale=1.3, floor_friction=0.4, castor_friction=0.1)
    changed = MujocoSimulator(placements, 0.01, base)
    changed.apply_conditions(drawn)
    changed.reset()
    fresh = MujocoSimulator(placements, 0.01, drawn)
    command = np.array([[0.2, 1.0], [0.15, -0.5]])
    for _ in range(100):
        changed.step(command)
        fresh.step(command)
    assert np.array_equal(changed.data.qpos, fresh.data.qpos)
    assert np.array_equal(changed.motor_saturated(), fresh.motor_saturated())


@pytest.mark.parametrize("speed_loop", ["physics", "discrete"])
def test_same_seed_same_trajectory_bit_for_bit_and_copies_step_on(speed_loop):
    placements = [RobotPlacement(BURGER), RobotPlacement(ROBOTS["waffle_pi"], x=0.8)]
    runs = []
    for _ in range(2):
        sim = MujocoSimulator(placements, 0.01, Conditions(speed_loop=speed_loop), seed=5)
        rng = np.random.default_rng(5)
        poses = []
        for _ in range(100):
            sim.step(rng.uniform(-1, 1, size=(2, 2)) * [0.2, 1.5])
            poses.append(sim.robot_poses())
        runs.append((np.array(poses), sim))
    assert np.array_equal(runs[0][0], runs[1][0])
    original, copy = runs[0][1], pickle.loads(pickle.dumps(runs[0][1]))
    for sim in (original, copy):
        for _ in range(20):
            sim.step(np.array([[0.1, 0.3], [-0.1, 0.2]]))
    assert np.array_equal(original.data.qpos, copy.data.qpos)
