"""Physics of the robot models on the MuJoCo backend, measured from real runs.

Numbers asserted come from the Burger's motor datasheet (robots.py) and the issue's bars.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from formation_mj.errors import SimulationDiverged
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.mujoco_backend import MujocoSimulator
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.scene import FLOOR_XML
from formation_mj.physics.world import PayloadSpec, RobotPlacement

BURGER = ROBOTS["burger"]
FULL = BURGER.motor.voltage


def single_burger(dt=0.01, **conditions) -> MujocoSimulator:
    return MujocoSimulator([RobotPlacement(BURGER)], dt, Conditions(**conditions))


def drive(sim, command, mode, seconds):
    """Hold ``command`` for ``seconds``; return per-step (v, ω), wheel speeds, torques, slip."""
    rows = []
    for _ in range(int(round(seconds / sim.control_dt))):
        sim.step(np.asarray(command, dtype=float).reshape(sim.n_robots, 2), mode)
        rows.append(np.concatenate([sim.body_velocities()[0], sim.wheel_speeds()[0],
                                    sim.motor_torques()[0], sim.slip_ratios()[0]]))
    return np.array(rows)


def test_full_voltage_reaches_motor_speed_and_wheels_match_body():
    sim = single_burger(floor_friction=1.5)
    rows = drive(sim, [FULL, FULL], "voltage", 3.0)
    v, wheel = rows[-1, 0], rows[-1, 2:4]
    # Steady state of τ = (K/R)(u − Kω) against the small castor drag: within 2% of no-load.
    assert v == pytest.approx(BURGER.motor_speed_limit, rel=0.02)
    assert wheel.mean() * BURGER.wheel_radius == pytest.approx(v, rel=0.02)
    assert v < BURGER.v_max  # the datasheet motor cannot reach the advertised 0.22 m/s


def test_spin_in_place():
    sim = single_burger()
    rows = drive(sim, [0.0, 2.0], "unicycle", 3.0)
    v, omega = rows[-50:, 0], rows[-50:, 1]
    assert np.abs(v).max() < 0.005
    assert omega.mean() == pytest.approx(2.0, rel=0.03)
    assert np.linalg.norm(sim.robot_poses()[0, :2]) < 0.01  # stayed on the spot


def test_torque_speed_points_lie_on_datasheet_line():
    """Loaded by castor drag and battery voltage, the (speed, torque) operating points must lie
    on τ = τ_stall (u/V_nom − ω/ω_0) within 5% of the stall torque."""
    motor = BURGER.motor
    checked = 0
    for castor in (0.05, 0.3, 0.6):
        for scale in (0.5, 1.0):
            sim = single_burger(castor_friction=castor, voltage_scale=scale)
            u = FULL * scale
            rows = drive(sim, [u, u], "voltage", 1.5)
            speeds, torques = rows[-20:, 2:4].ravel(), rows[-20:, 4:6].ravel()
            line = motor.stall_torque * (u / motor.voltage - speeds / motor.no_load_speed)
            assert np.max(np.abs(torques - line)) < 0.05 * motor.stall_torque
            checked += 1
    assert checked == 6


@pytest.mark.parametrize("mu, low, high", [(0.05, 0.2, 1.0), (1.0, 0.0, 0.02)])
def test_slip_ratio_depends_on_floor_friction(mu, low, high):
    """The same step command (0.15 m/s through the speed loop): mean slip ratio over the
    first second is large on a slippery floor and small on a grippy one."""
    sim = single_burger(floor_friction=mu)
    rows = drive(sim, [0.15, 0.0], "unicycle", 1.0)
    slip = rows[:, 6:8].mean()
    assert low < slip < high


def test_castor_friction_slows_a_coasting_robot():
    distances = {}
    for castor in (0.0, 0.3):
        sim = single_burger(castor_friction=castor)
        drive(sim, [0.15, 0.0], "unicycle", 2.0)
        start = sim.robot_poses()[0, 0]
        speed_at_release = sim.body_velocities()[0, 0]
        # Coast with the motors' torque off: the terminal voltage follows the back-EMF K·ω,
        # so no current flows (zero volts would short the motors and brake them).
        for _ in range(int(round(1.5 / sim.control_dt))):
            sim.step(BURGER.motor.motor_constant * sim.wheel_speeds(), "voltage")
        distances[castor] = sim.robot_poses()[0, 0] - start
        assert speed_at_release > 0.1
    assert distances[0.3] < 0.85 * distances[0.0]


def four_burgers_with_box(mass, **conditions):
    offsets = [(0.2, 0.2), (-0.2, 0.2), (-0.2, -0.2), (0.2, -0.2)]
    placements = [RobotPlacement(BURGER, x, y, 0.0) for x, y in offsets]
    return MujocoSimulator(placements, 0.02, Conditions(payload_mass=mass, **conditions),
                           payload=PayloadSpec((0.6, 0.6, 0.1)))


def test_box_at_rest_on_four_burgers():
    sim = four_burgers_with_box(5.0)
    zero = np.zeros((4, 2))
    # Let the box come to rest first: it starts 0.5 mm above the plates and the soft contacts
    # compress about 1.5 mm under 5 kg; drift is what happens after that.
    for _ in range(10):
        sim.step(zero)
    start = sim.payload_pose()[:3]
    for _ in range(int(10.0 / sim.control_dt)):
        sim.step(zero)
    drift = np.linalg.norm(sim.payload_pose()[:3] - start)
    assert drift < 1e-3
    assert sim.payload_contact_forces().sum() == pytest.approx(5.0 * 9.81, rel=0.01)
    assert sim.payload_tilt() < 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("mu", [0.02, 1.0])
def test_random_commands_with_heavy_payload_stay_finite(mu):
    sim = four_burgers_with_box(15.0, floor_friction=mu)
    rng = np.random.default_rng(7)
    limits = np.array([BURGER.v_max, BURGER.omega_max])
    for _ in range(int(60.0 / sim.control_dt)):
        sim.step(rng.uniform(-1, 1, size=(4, 2)) * limits)
        assert np.all(np.isfinite(sim.data.qpos)) and np.all(np.isfinite(sim.data.qvel))
    assert not sim.data.warning.number.any()
    assert sim.time == pytest.approx(60.0)


def test_wheel_speed_loop_tracks_and_saturates():
    sim = single_burger()
    rows = drive(sim, [0.15, 0.0], "unicycle", 1.0)
    target = 0.15 / BURGER.wheel_radius
    assert rows[-1, 2:4] == pytest.approx([target, target], rel=0.005)
    assert not sim.motor_saturated().any()
    # The advertised 0.22 m/s is beyond what 11.1 V allows: the loop saturates at the battery.
    drive(sim, [0.22, 0.0], "unicycle", 1.0)
    assert sim.motor_saturated().all()
    assert np.abs(sim.motor_voltages()) == pytest.approx(np.full((1, 2), FULL))
    assert sim.body_velocities()[0, 0] < 0.2


def test_light_wheel_does_not_run_away():
    """The pitfall of a clamped <velocity> actuator (a light wheel ran away to −85 rad/s): our
    dcmotor + implicitfast wheels, lifted off the floor and hit with full reverse voltage,
    settle at the no-load speed and never exceed it."""
    sim = single_burger()
    held = sim.data.qpos[:7].copy()
    held[2] = 0.5  # the chassis is held 0.5 m above the floor: the wheels spin freely
    peak = 0.0
    for _ in range(100):
        sim.data.qpos[:7], sim.data.qvel[:6] = held, 0.0
        sim.step(np.array([[-FULL, -FULL]]), "voltage")
        peak = max(peak, np.abs(sim.wheel_speeds()).max())
    assert peak <= BURGER.motor.no_load_speed * 1.001
    assert np.abs(sim.wheel_speeds()).min() > 0.95 * BURGER.motor.no_load_speed


def burger_with_wheel_shape(shape: str) -> mujoco.MjModel:
    """The Burger alone on the floor, its wheel collision geoms replaced by ``shape``."""
    spec = mujoco.MjSpec.from_file(str(FLOOR_XML))
    robot = mujoco.MjSpec.from_file(str(BURGER.xml_path))
    for side in ("left", "right"):
        geom = robot.geom(f"{side}_wheel")
        if shape == "cylinder":  # the tyre's real shape: radius r, 18 mm wide, axis along y
            geom.type = mujoco.mjtGeom.mjGEOM_CYLINDER
            geom.size = [BURGER.wheel_radius, 0.009, 0.0]
            geom.quat = [np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0]
    for key in list(robot.keys):
        robot.delete(key)
    spec.attach(robot, prefix="robot_0/", frame=spec.worldbody.add_frame())
    return spec.compile()


def spin_in_place(model: mujoco.MjModel):
    """Opposite voltages for 3 s; returns (contacts per wheel, yaw rates of the last 1.5 s)."""
    data = mujoco.MjData(model)
    wheel = model.geom("robot_0/left_wheel").id
    contacts, yaw_rates = [], []
    for k in range(600):
        data.ctrl[:] = [-6.0, 6.0]
        mujoco.mj_step(model, data)
        if k >= 300:
            contacts.append(sum(1 for c in data.contact[:data.ncon] if wheel in (c.geom1, c.geom2)))
            yaw_rates.append(data.qvel[5])
    return np.array(contacts), np.array(yaw_rates)


def test_sphere_wheels_one_contact_and_a_smooth_spin_where_cylinders_chatter():
    """Why the wheels collide as spheres: a sphere touches the floor at one point under the
    hub, always; the cylinder's rim contacts, 18 mm apart, scrub when the robot turns: their
    number jumps between 2, 1 and 0 (the wheel hops) and the yaw rate jitters."""
    sphere_contacts, sphere_yaw = spin_in_place(burger_with_wheel_shape("sphere"))
    cylinder_contacts, cylinder_yaw = spin_in_place(burger_with_wheel_shape("cylinder"))
    assert np.all(sphere_contacts == 1)
    assert np.mean(cylinder_contacts == 2) > 0.5 and np.mean(cylinder_contacts < 2) > 0.05
    assert sphere_yaw.std() < 1e-3
    assert cylinder_yaw.std() > 20 * sphere_yaw.std()
    # both turn at the kinematic rate r(ω_r − ω_l)/L of the wheel speeds they reach
    assert sphere_yaw.mean() == pytest.approx(cylinder_yaw.mean(), rel=0.03)


def test_divergence_is_reported_with_its_step():
    sim = single_burger(dt=0.04, physics_timestep=0.01)  # 4 physics steps per control step
    sim.step(np.zeros((1, 2)))
    sim.data.qvel[0] = 1e40  # a blown-up state, as after an unstable integration
    with pytest.raises(SimulationDiverged) as info:
        sim.step(np.zeros((1, 2)))
    # The first physics step of the second control step fails: step 5, starting at 0.04 s.
    assert info.value.step == 5
    assert info.value.time == pytest.approx(0.04)
    assert "BADQ" in info.value.reason


def test_nan_command_is_refused():
    sim = single_burger()
    with pytest.raises(ValueError, match="NaN"):
        sim.step(np.array([[np.nan, 0.0]]))
    assert np.all(np.isfinite(sim.data.qpos))


def test_same_seed_same_trajectory_bit_for_bit():
    def run():
        sim = four_burgers_with_box(3.0)
        rng = np.random.default_rng(3)
        poses = []
        for _ in range(100):
            sim.step(rng.uniform(-1, 1, size=(4, 2)) * [0.2, 1.0])
            poses.append(np.concatenate([sim.robot_poses().ravel(), sim.payload_pose()]))
        return np.array(poses)

    assert np.array_equal(run(), run())
