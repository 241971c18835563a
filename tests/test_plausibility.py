"""Physics that cannot be physical is refused or stopped: conditions that blew up are refused
with their allowed range, the plausibility monitor stops a run whose state no robot could
reach (with the robot, the quantity, its value and the bound in the reason), and violent
but legitimate runs pass. Real MuJoCo throughout; the implausible states are reached by
physics or written into a real MjData, as a blown-up integration would leave them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formation_mj.errors import ConfigError, SimulationDiverged
from formation_mj.physics import make_simulator
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.monitor import SPEED_MARGIN, speed_bound
from formation_mj.physics.mujoco_backend import MujocoSimulator
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.world import ARENA_HALF_SIZE, Collisions, Obstacle, PayloadSpec, RobotPlacement

REPO = Path(__file__).resolve().parent.parent

BURGER = ROBOTS["burger"]
FULL = BURGER.motor.voltage


def pentagon(conditions: Conditions | None = None) -> MujocoSimulator:
    """Five Burgers under a 3 kg box, as in envs/transport_pentagon.toml."""
    angles = np.linspace(0.0, 2 * np.pi, 6)[:-1]
    placements = [RobotPlacement(BURGER, 0.25 * np.cos(a), 0.25 * np.sin(a), a) for a in angles]
    return MujocoSimulator(placements, 0.02, conditions or Conditions(), payload=PayloadSpec((0.6, 0.6, 0.1)))


# --- conditions that cannot give valid physics are refused ----------------------------------
@pytest.mark.parametrize("changes, field, allowed", [
    # the example: a Burger at 1173 m/s with no divergence reported
    (dict(solver_iterations=5, physics_timestep=0.01, cone="pyramidal", floor_friction=5.0, impratio=1000.0),
     "conditions.solver_iterations", "[20, 1000]"),
    (dict(solver_iterations=1), "conditions.solver_iterations", "[20, 1000]"),  # transport_v0 died on step 2
    (dict(impratio=300.0), "conditions.impratio", "[1, 100]"),
    (dict(physics_timestep=0.02, speed_loop_rate=50.0), "conditions.physics_timestep", "[0.0001, 0.01]"),
    (dict(cone="pyramidal", impratio=1.0, floor_friction=1.5), "conditions.floor_friction", "[0.05, 1]"),
    (dict(cone="pyramidal", impratio=1.0, castor_friction=0.0), "conditions.castor_friction", "[0.05, 1]"),
    (dict(cone="pyramidal", impratio=1.0, payload_friction=0.001), "conditions.payload_friction",
     "[0.05, 1]"),
    (dict(cone="pyramidal", impratio=10.0), "conditions.impratio", "[1, 3]"),
])
def test_conditions_that_blew_up_are_refused_with_the_allowed_range(changes, field, allowed):
    with pytest.raises(ConfigError) as info:
        Conditions(**changes)
    assert info.value.field == field
    assert allowed in info.value.message and "\n" not in str(info.value)


def test_the_defaults_and_the_pyramidal_window_are_allowed():
    Conditions()
    Conditions(cone="pyramidal", impratio=1.0)  # the benchmark's "5 ms pyramidal"
    Conditions(solver_iterations=20, impratio=100.0, physics_timestep=0.01)


# --- the bounds -----------------------------------------------------------------------------
def test_speed_bound_follows_the_fastest_motor_and_the_battery():
    v0 = BURGER.wheel_radius * BURGER.motor.no_load_speed  # 0.197 m/s
    assert speed_bound([BURGER], Conditions()) == pytest.approx(SPEED_MARGIN * v0)
    assert speed_bound([BURGER], Conditions(voltage_scale=2.0)) == pytest.approx(2 * SPEED_MARGIN * v0)
    # a flat battery does not tighten it: transients do not scale down with the voltage
    assert speed_bound([BURGER], Conditions(voltage_scale=0.5)) == pytest.approx(SPEED_MARGIN * v0)
    # a Burger can be pushed by a faster MTracker (20 rad/s x 0.025 m = 0.5 m/s)
    assert speed_bound([BURGER, ROBOTS["mtracker"]], Conditions()) == pytest.approx(SPEED_MARGIN * 0.5)
    sim = MujocoSimulator([RobotPlacement(BURGER)], 0.02)
    sim.apply_conditions(Conditions(voltage_scale=2.0))
    assert sim.monitor.speed_bound == pytest.approx(2 * SPEED_MARGIN * v0)
    assert sim.monitor.wheel_bound[0] == pytest.approx(2 * SPEED_MARGIN * BURGER.motor.no_load_speed)


# --- implausible states stop the run ---------------------------------------------------------
def test_a_robot_flung_at_50_m_per_s_is_stopped_naming_it():
    """Finite and far below MuJoCo's 1e10 warning threshold: before the monitor this ran on."""
    sim = pentagon()
    sim.step(np.zeros((5, 2)))
    sim.data.qvel[sim.index.linvel[2]] = [50.0, 0.0, 0.0]  # as a non-converged solve leaves it
    with pytest.raises(SimulationDiverged) as info:
        sim.step(np.zeros((5, 2)))
    reason = info.value.reason
    assert reason.startswith("robot_2 body speed") and "exceeds the bound 0.591 m/s" in reason
    speed = float(reason.split("body speed ")[1].split(" m/s")[0])
    assert 5.0 < speed < 50.0  # what the step (a crash into its neighbours) left of it
    assert info.value.step == 8 and info.value.time == pytest.approx(0.04)  # 4 physics steps per control step


def test_a_robot_driving_off_the_floor_is_stopped():
    sim = MujocoSimulator([RobotPlacement(BURGER, ARENA_HALF_SIZE - 0.05, 0.0, 0.0)], 0.02)
    with pytest.raises(SimulationDiverged,
                       match=r"robot_0 left the arena: \(x, y\) = \(25\.00\d, 0\.000\) m"):
        for _ in range(100):  # at 0.197 m/s it needs about 0.3 s
            sim.step(np.full((1, 2), FULL), "voltage")
    assert sim.time < 0.6


def test_a_sunken_robot_and_a_spinning_wheel_are_named():
    sim = pentagon()
    sim.step(np.zeros((5, 2)))
    qpos, qvel = sim.data.qpos.copy(), sim.data.qvel.copy()
    sim.data.qpos[sim.index.pos[3, 2]] = -0.03  # robot 3's origin 3 cm into the floor
    reason = sim.monitor.check(sim.data.qpos, sim.data.qvel)
    assert reason == "robot_3 sank through the floor: z = -0.03 m, below -0.0165 m (half its wheel radius)"
    sim.data.qpos[:] = qpos
    sim.data.qvel[sim.index.wheel_dof[1, 1]] = 40.0  # rad/s; the bound is 3 x 0.591 / 0.033 = 17.9
    reason = sim.monitor.check(sim.data.qpos, sim.data.qvel)
    assert reason.startswith("robot_1 right wheel speed 40 rad/s exceeds the bound 17.9 rad/s")
    sim.data.qvel[:] = qvel
    assert sim.monitor.check(sim.data.qpos, sim.data.qvel) is None


def test_a_payload_thrown_upward_is_stopped():
    sim = pentagon()
    sim.step(np.zeros((5, 2)))
    payload_dof = sim.model.joint("payload/root").dofadr[0]
    sim.data.qvel[payload_dof + 2] = 3.0  # m/s upward
    with pytest.raises(SimulationDiverged, match="payload launched upward"):
        sim.step(np.zeros((5, 2)))


def test_a_diagonal_speed_just_under_the_bound_passes_the_component_pre_test():
    """The hot path tests components against bound/sqrt(3); the exact speed decides."""
    sim = MujocoSimulator([RobotPlacement(BURGER)], 0.02)
    bound = sim.monitor.speed_bound
    sim.data.qvel[sim.index.linvel[0]] = np.array([1.0, 1.0, 0.0]) * 0.99 * bound / np.sqrt(2)
    assert sim.monitor.check(sim.data.qpos, sim.data.qvel) is None
    sim.data.qvel[sim.index.linvel[0]] *= 1.02 / 0.99
    assert "robot_0 body speed" in sim.monitor.check(sim.data.qpos, sim.data.qvel)


@pytest.mark.slow
@pytest.mark.parametrize("cone", ["elliptic", "pyramidal"])
def test_the_corners_of_the_allowed_solver_settings_give_physics_or_a_flag(cone):
    """Every corner of physics_timestep x solver_iterations x impratio x floor_friction (the
    pyramidal cone's own ranges for it) carrying the box for 1 s: either the state stays
    physical — no robot faster than twice its no-load speed, none 1 cm into the floor, the
    box not lifted 1 cm — or the run stops with SimulationDiverged. (The full sweep over all
    fields is benchmarks/conditions_sweep.py.)"""
    from formation_mj.physics.conditions import NUMERIC_FIELDS, PYRAMIDAL_RANGES

    def corners(name):
        low, high, low_inclusive, _, _, _ = NUMERIC_FIELDS[name]
        if cone == "pyramidal" and name in PYRAMIDAL_RANGES:
            low, high, _ = PYRAMIDAL_RANGES[name]
        return (low if low_inclusive or cone == "pyramidal" else 0.01 * high), high

    v0 = BURGER.wheel_radius * BURGER.motor.no_load_speed
    checked = 0
    for dt in corners("physics_timestep"):
        for iterations in corners("solver_iterations"):
            for impratio in corners("impratio"):
                for mu in corners("floor_friction"):
                    conditions = Conditions(physics_timestep=dt, solver_iterations=int(iterations),
                                            impratio=impratio, floor_friction=mu, cone=cone,
                                            speed_loop_rate=min(5000.0, 1.0 / dt))
                    sim = pentagon(conditions)
                    start = sim.payload_start_height
                    try:
                        for k in range(50):
                            sim.step(np.tile([0.1, 0.3 * (k % 10 < 5)], (5, 1)))
                            speed = np.linalg.norm(sim.data.qvel[sim.index.linvel], axis=1).max()
                            lowest = sim.data.qpos[sim.index.pos[:, 2]].min()
                            assert speed < 2 * v0 and lowest > -0.01, (conditions, speed, lowest)
                            assert sim.payload_pose()[2] < start + 0.01, conditions
                    except SimulationDiverged:
                        pass
                    checked += 1
    assert checked == 16


# --- legitimate violence passes ---------------------------------------------------------------
def peak_speed_ratio(sim, command, seconds, mode="voltage") -> float:
    """Peak body speed over the run / the monitor's bound; raises if the monitor objects."""
    peak = 0.0
    for k in range(int(round(seconds / sim.control_dt))):
        sim.step(command(k, sim) if callable(command) else command, mode)
        peak = max(peak, np.linalg.norm(sim.data.qvel[sim.index.linvel], axis=1).max())
    return peak / sim.monitor.speed_bound


@pytest.mark.slow
@pytest.mark.parametrize("voltage_scale, timestep", [(1.0, 0.005), (2.0, 0.005), (2.0, 0.01)])
def test_collisions_pushes_and_ice_stay_within_the_bounds(voltage_scale, timestep):
    conditions = Conditions(voltage_scale=voltage_scale, torque_scale=voltage_scale,
                            physics_timestep=timestep)
    full = FULL * voltage_scale
    head_on = MujocoSimulator([RobotPlacement(BURGER, -0.5, 0, 0), RobotPlacement(BURGER, 0.5, 0, np.pi)],
                              0.02, conditions)
    ratios = [peak_speed_ratio(head_on, np.full((2, 2), full), 3.0)]
    pushers = [RobotPlacement(BURGER)] + [RobotPlacement(BURGER, -0.3 - 0.27 * k) for k in range(4)]
    pushed = MujocoSimulator(pushers, 0.02, conditions)

    def push(k, sim):  # four at full voltage ram one whose motors coast (volts = back-EMF)
        command = np.full((5, 2), full)
        command[0] = BURGER.motor.motor_constant * sim.wheel_speeds()[0]
        return command

    ratios.append(peak_speed_ratio(pushed, push, 3.0))
    rng = np.random.default_rng(1)
    ice = MujocoSimulator([RobotPlacement(BURGER, 0.3 * k) for k in range(3)], 0.02,
                          conditions.replace(floor_friction=0.01))
    ratios.append(peak_speed_ratio(ice, lambda k, s: rng.choice([-full, full], size=(3, 2)), 3.0))
    # measured peaks / bound: about 0.34 (1.0x the no-load speed) to 0.46 (1.37x, head-on at 2x voltage)
    assert max(ratios) < 0.6
    assert min(ratios[:2]) > 0.3  # the runs were violent: at full no-load speed


@pytest.mark.slow
def test_a_200_kg_box_on_five_burgers_sinks_but_passes():
    sim = pentagon(Conditions(payload_mass=200.0))
    rng = np.random.default_rng(2)
    lowest = 0.0
    for _ in range(150):
        sim.step(rng.choice([-FULL, FULL], size=(5, 2)), "voltage")
        lowest = min(lowest, sim.data.qpos[sim.index.pos[:, 2]].min())
    assert -0.5 * BURGER.wheel_radius < lowest < -0.004  # 6.7 mm measured: soft contacts, loaded


# --- collisions --------------------------------------------------------------------------------
def test_mujoco_collisions_come_from_contacts_not_footprints():
    """Two Burgers 0.2 m apart in a line: their 0.125 m footprint circles overlap, their bodies
    do not touch; driven together they do. Same for a wall 6 cm ahead of the chassis."""
    sim = MujocoSimulator([RobotPlacement(BURGER, 0.0, 0.0, 0.0), RobotPlacement(BURGER, 0.2, 0.0, 0.0)],
                          0.02)
    sim.step(np.zeros((2, 2)))
    assert sim.collisions().robots == ()
    seen = []
    for _ in range(100):  # the rear one drives into the front one and pitches up against it
        sim.step(np.array([[FULL, FULL], [0.0, 0.0]]), "voltage")
        seen.append(sim.collisions())
    assert set(seen) == {Collisions(), Collisions(robots=((0, 1),))}
    assert sum(map(bool, seen)) > 50  # touching most of the time, chassis or plates

    walls = [Obstacle("box", (0.1, 0.1, 0.2), 0.0, 2.0), Obstacle("wall", (0.02, 1.0, 0.2), 0.12, 0.0)]
    sim = MujocoSimulator([RobotPlacement(BURGER)], 0.02, obstacles=walls)
    sim.step(np.zeros((1, 2)))
    assert sim.collisions().obstacles == ()  # chassis front at 0.037 m, wall face at 0.10 m
    for _ in range(50):
        sim.step(np.full((1, 2), FULL), "voltage")
    assert sim.collisions() == ((), ((0, 1),))


def test_carriers_under_one_box_do_not_collide():
    sim = pentagon()
    for _ in range(20):
        sim.step(np.zeros((5, 2)))
    assert sim.data.ncon > 10 and not sim.collisions()  # plates touch the box, not each other


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_two_robots_driven_into_each_other_collide_on_both_backends(backend):
    sim = make_simulator(backend, [RobotPlacement(BURGER, -0.4, 0.0, 0.0),
                                   RobotPlacement(BURGER, 0.4, 0.0, np.pi)], 0.02)
    assert not sim.collisions()
    for _ in range(150):
        sim.step(np.array([[0.15, 0.0], [0.15, 0.0]]))
    assert sim.collisions().robots == ((0, 1),)


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_a_robot_driven_into_a_wall_collides_on_both_backends(backend):
    wall = Obstacle("wall", (0.02, 1.0, 0.2), 0.5, 0.0)
    sim = make_simulator(backend, [RobotPlacement(BURGER)], 0.02, obstacles=[wall])
    assert not sim.collisions()
    for _ in range(200):
        sim.step(np.array([[0.15, 0.0]]))
    assert sim.collisions() == ((), ((0, 0),))


# --- the arena on both backends -----------------------------------------------------------------
def test_robots_placed_off_the_floor_are_refused_on_mujoco():
    with pytest.raises(ConfigError, match=r"robots\[1\].pose: \(30, 0\) m is off the floor; "
                                          r"allowed \|x\|, \|y\| <= 25 m"):
        make_simulator("mujoco", [RobotPlacement(BURGER), RobotPlacement(BURGER, 30.0, 0.0)], 0.02)


def test_the_ideal_unicycle_needs_no_floor_but_stays_in_the_world():
    # open plane
    make_simulator("kinematic", [RobotPlacement(BURGER), RobotPlacement(BURGER, 30.0, 0.0)], 0.02)
    with pytest.raises(ConfigError, match=r"robots\[1\].pose: \(20000, 0\) m is outside the world; "
                                          r"allowed \|x\|, \|y\| <= 10000 m"):
        make_simulator("kinematic", [RobotPlacement(BURGER), RobotPlacement(BURGER, 2.0e4, 0.0)], 0.02)


def test_the_ideal_unicycle_leaving_the_world_is_stopped_with_its_state_kept():
    sim = make_simulator("kinematic", [RobotPlacement(BURGER, 10.0, 0.0),
                                       RobotPlacement(BURGER, 9999.0, 0.0)], 0.1)
    with pytest.raises(SimulationDiverged, match=r"robot_1 left the arena: \(x, y\) = "
                                                 r"\(10000\.050, 0\.000\) m, the world ends") as info:
        for _ in range(30):
            sim.step(np.array([[0.0, 0.0], [1.5, 0.0]]))
    assert info.value.step == 7 and sim.robot_poses()[1, 0] == pytest.approx(9999.9)  # the last step inside


def test_a_divergence_through_the_cli_exits_1_and_says_so(tmp_path):
    """The documented exit status of a diverged run: the ideal unicycle of seed 000 Example 1
    tracks its ellipse (10 m × 6 m) centred 5 m from the world's edge, so it leaves the world
    after about a quarter turn; what was valid is written, and metrics.json names the step,
    time and reason."""
    text = (REPO / "envs" / "s000_ex1_ellipse.toml").read_text()
    text = text.replace("pose = [0.0, -1.0, 0.5]", "pose = [9995.0, -1.0, 0.5]")
    text = text.replace("center = [0.0, 0.0]", "center = [9995.0, 0.0]")
    assert "9995.0, 0.0" in text and "9995.0, -1.0" in text
    scenario = tmp_path / "edge.toml"
    scenario.write_text(text)
    proc = subprocess.run([sys.executable, "-m", "formation_mj", "run", str(scenario), "--out",
                           str(tmp_path / "out"), "--no-progress"], capture_output=True,
                          text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 1, proc.stderr
    assert "DIVERGED: physics diverged at step" in proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {scenario}: simulation: ")
    assert "robot_0 left the arena" in lines[0] and "the world ends at |x|, |y| = 10000 m" in lines[0]
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    diverged = metrics["diverged"]
    assert diverged["reason"].startswith("robot_0 left the arena")
    assert 0.0 < diverged["time"] < 200.0 and diverged["step"] == round(diverged["time"] / 0.01)
    records = np.load(tmp_path / "out" / "trajectory.npz")
    assert np.isfinite(records["pose"]).all() and np.abs(records["pose"][:, 0, 0]).max() <= 1.0e4


def test_vectorised_footprints_agree_with_the_pairwise_geometry():
    """`Footprints.collisions` (prepared once, vectorised) reports exactly the pairs that the
    one-pair geometry (`disc_obstacle_gap`, centre distances) says overlap, over 2000 random
    layouts of six Burgers among a rotated box, a cylinder and a wall."""
    from formation_mj.physics.footprints import Footprints, disc_obstacle_gap

    obstacles = [Obstacle("box", (0.3, 0.2, 0.2), 0.5, 0.5, 0.7),
                 Obstacle("cylinder", (0.25, 0.2), -0.5, 0.3),
                 Obstacle("wall", (1.0, 0.02, 0.2), 0.0, -1.0, 0.2)]
    footprints = Footprints([BURGER] * 6, obstacles)
    rng = np.random.default_rng(3)
    seen_robot = seen_obstacle = 0
    for _ in range(2000):
        xy = rng.uniform(-1.5, 1.5, (6, 2))
        found = footprints.collisions(xy)
        robots = tuple((i, j) for i in range(6) for j in range(i + 1, 6)
                       if np.linalg.norm(xy[i] - xy[j]) < 2 * BURGER.body_radius)
        hits = tuple((r, k) for r in range(6) for k, o in enumerate(obstacles)
                     if disc_obstacle_gap(xy[r, 0], xy[r, 1], BURGER.body_radius, o) < 0.0)
        assert found == Collisions(robots, hits)
        seen_robot += bool(robots)
        seen_obstacle += bool(hits)
    assert seen_robot > 500 and seen_obstacle > 500  # both kinds were exercised
