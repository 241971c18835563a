"""Scene composition and simulator interface: mixed robots, a payload on chosen carriers,
obstacles, command modes, conditions, and every shipped scenario stepping on both backends."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from formation_mj.errors import ConfigError
from formation_mj.physics import make_simulator
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.mujoco_backend import MujocoSimulator
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.scene import build_scene
from formation_mj.physics.world import Obstacle, PayloadSpec, RobotPlacement
from formation_mj.pipeline.runner import run
from formation_mj.pipeline.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted((ROOT / "envs").glob("*.toml"))


def test_mixed_robots_payload_on_chosen_carriers_and_obstacles():
    placements = [RobotPlacement(ROBOTS["burger"], 0.0, 0.0), RobotPlacement(ROBOTS["burger"], 0.0, 0.3),
                  RobotPlacement(ROBOTS["waffle_pi"], 2.0, 0.0),
                  RobotPlacement(ROBOTS["mtracker"], -2.0, 0.0)]
    obstacles = [Obstacle("box", (0.1, 0.1, 0.2), 1.0, 1.0), Obstacle("cylinder", (0.1, 0.3), -1.0, 1.0),
                 Obstacle("wall", (1.0, 0.02, 0.25), 0.0, -1.0, np.pi / 4)]
    scene = build_scene(placements, Conditions(floor_friction=0.7, payload_mass=2.0),
                        payload=PayloadSpec((0.3, 0.5, 0.05), carriers=(0, 1)), obstacles=obstacles)
    m = scene.model
    for i, _spec in enumerate(placements):
        assert m.actuator(f"robot_{i}/left_wheel_motor").id >= 0
        assert m.body(f"robot_{i}/top_plate").id >= 0
    assert m.geom("floor").friction[0] == pytest.approx(0.7)
    assert m.body("payload/box").mass[0] == pytest.approx(2.0)
    assert [m.geom(f"obstacle_{k}").type for k in range(3)] == [
        mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_BOX]
    # The box starts centred over its two carriers, not over all four robots.
    data = mujoco.MjData(m)
    mujoco.mj_forward(m, data)
    assert data.body("payload/box").xpos[:2] == pytest.approx([0.0, 0.15])
    # and it rests on exactly those two plates
    sim = MujocoSimulator(placements, 0.02, Conditions(payload_mass=2.0),
                          payload=PayloadSpec((0.3, 0.5, 0.05), carriers=(0, 1)), obstacles=obstacles)
    for _ in range(20):
        sim.step(np.zeros((4, 2)))
    forces = sim.payload_contact_forces()
    assert forces[:2].sum() == pytest.approx(2.0 * 9.81, rel=0.01) and np.all(forces[2:] == 0)


def test_wall_stops_a_robot_driving_into_it():
    wall = Obstacle("wall", (0.02, 1.0, 0.2), 0.6, 0.0)
    sim = MujocoSimulator([RobotPlacement(ROBOTS["burger"])], 0.02, obstacles=[wall])
    x = []
    for _ in range(350):  # it reaches the wall after about 4 s
        sim.step(np.array([[0.15, 0.0]]))
        x.append(sim.robot_poses()[0, 0])
    # The chassis front (x = +0.037 from the origin) stops at the wall face (x = 0.58) and
    # stays there for the last two seconds; the strong geared motors spin the wheels instead.
    assert 0.5 < x[-1] < 0.58 - 0.03
    assert np.ptp(x[-100:]) < 0.002
    assert sim.slip_ratios()[0].min() > 0.5


def test_wheel_speed_command_mode_turns_both_backends_alike():
    burger = ROBOTS["burger"]
    command = np.array([[2.0, 4.0]])  # left, right wheel speeds [rad/s]
    v, omega = burger.body_velocity(2.0, 4.0)
    for backend in ("kinematic", "mujoco"):
        sim = make_simulator(backend, [RobotPlacement(burger)], 0.02)
        for _ in range(100):
            sim.step(command, "wheels")
        assert sim.wheel_speeds()[0] == pytest.approx([2.0, 4.0], rel=0.02)
        assert sim.body_velocities()[0] == pytest.approx([v, omega], rel=0.03)


@pytest.mark.parametrize("field, changes", [
    ("conditions.floor_friction", dict(floor_friction=0.0)),
    ("conditions.voltage_scale", dict(voltage_scale=3.0)),
    ("conditions.cone", dict(cone="round")),
    ("conditions.speed_loop_rate", dict(speed_loop_rate=300.0)),  # 3.33 ms is not 5 ms steps
    ("conditions.physics_timestep", dict(physics_timestep=float("nan"))),
])
def test_invalid_conditions_name_the_field(field, changes):
    with pytest.raises(ConfigError) as info:
        Conditions(**changes)
    assert info.value.field == field
    assert "allowed" in str(info.value) or "whole multiple" in str(info.value)


def test_the_floor_is_the_arena():
    """floor.xml draws the plane as big as the arena the monitor enforces, and the built scene
    writes it from formation_mj.physics.world."""
    from formation_mj.physics.scene import FLOOR_XML
    from formation_mj.physics.world import ARENA_HALF_SIZE

    drawn = mujoco.MjModel.from_xml_path(str(FLOOR_XML)).geom("floor").size[:2]
    assert list(drawn) == [ARENA_HALF_SIZE, ARENA_HALF_SIZE] == [25.0, 25.0]
    model = build_scene([RobotPlacement(ROBOTS["burger"])]).model
    assert list(model.geom("floor").size[:2]) == [ARENA_HALF_SIZE, ARENA_HALF_SIZE]


@pytest.mark.parametrize("speed_loop", ["physics", "discrete"])
def test_voltage_and_torque_scale_reach_the_motors(speed_loop):
    burger = ROBOTS["burger"]
    sim = MujocoSimulator([RobotPlacement(burger)], 0.02, Conditions(voltage_scale=0.5, torque_scale=0.5,
                                                                      speed_loop=speed_loop))
    m = sim.model
    actuator = m.actuator("robot_0/left_wheel_motor")
    if speed_loop == "physics":  # the on-board controller's drive-voltage clamp Vmax
        assert actuator.gainprm[7] == pytest.approx(0.5 * burger.motor.voltage)
    else:  # the voltage input's range
        assert actuator.ctrlrange[1] == pytest.approx(0.5 * burger.motor.voltage)
    resistance, k = actuator.gainprm[0], actuator.gainprm[1]
    assert k == pytest.approx(burger.motor.motor_constant)
    assert resistance == pytest.approx(burger.motor.resistance / 0.5)


@pytest.mark.slow
@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_every_shipped_scenario_steps_on_both_backends(path, backend):
    scenario = replace(load_scenario(path), duration=3.0)
    result = run(scenario, backend=backend, progress=False, verbose=False)
    assert result.ok
    for key in ("pose", "vel", "cmd"):
        assert np.all(np.isfinite(result.records[key]))
    assert result.metrics["diverged"] is None


def test_same_seed_same_run_bit_for_bit():
    scenario = replace(load_scenario(ROOT / "envs" / "transport_pentagon.toml"), duration=2.0)
    first = run(scenario, progress=False, verbose=False).records
    second = run(scenario, progress=False, verbose=False).records
    assert first.keys() == second.keys()
    for key in first:
        assert np.array_equal(first[key], second[key]), key


def test_conditions_applied_in_place_match_a_fresh_build():
    """Per-episode randomization changes friction, payload mass and motor scales in place;
    the run must be the one a simulator built with those conditions gives."""
    burger = ROBOTS["burger"]
    placements = [RobotPlacement(burger, 0.2 * x, 0.2 * y) for x, y in [(1, 1), (-1, 1), (-1, -1), (1, -1)]]
    payload = PayloadSpec((0.6, 0.6, 0.1))
    changed = Conditions(floor_friction=0.3, castor_friction=0.2, payload_mass=7.0, payload_friction=0.5,
                         voltage_scale=0.7, torque_scale=0.6)
    fresh = MujocoSimulator(placements, 0.02, changed, payload=payload)
    in_place = MujocoSimulator(placements, 0.02, Conditions(), payload=payload)
    in_place.apply_conditions(changed)
    in_place.reset()
    rng = np.random.default_rng(0)
    for _ in range(200):
        command = rng.uniform(-1, 1, (4, 2)) * [0.2, 1.0]
        fresh.step(command)
        in_place.step(command)
    np.testing.assert_allclose(in_place.data.qpos, fresh.data.qpos, atol=1e-9)
    with pytest.raises(ConfigError, match="physics_timestep"):
        in_place.apply_conditions(changed.replace(physics_timestep=0.002))


def test_reset_to_given_poses_moves_robots_and_payload():
    burger = ROBOTS["burger"]
    placements = [RobotPlacement(burger, 0.2, 0.0), RobotPlacement(burger, -0.2, 0.0)]
    sim = MujocoSimulator(placements, 0.02, payload=PayloadSpec((0.6, 0.3, 0.05)))
    poses = np.array([[1.2, 1.0, 0.3], [0.8, 1.0, 0.3]])
    sim.reset(poses)
    np.testing.assert_allclose(sim.robot_poses(), poses, atol=1e-12)
    assert sim.payload_pose()[:2] == pytest.approx([1.0, 1.0])
    for _ in range(20):
        sim.step(np.zeros((2, 2)))
    assert sim.payload_contact_forces().sum() == pytest.approx(sim.conditions.payload_mass * 9.81, rel=0.01)
