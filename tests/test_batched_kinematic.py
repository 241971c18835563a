"""The batched kinematic twin: B copies of seed 000 (1) with RK4 in numpy, bit-identical per
copy to `KinematicSimulator` (compared through `SimulatorBatch`)."""

import math
import warnings

import numpy as np
import pytest

from formation_mj.errors import ConfigError, SimulationDiverged
from formation_mj.physics.batched import SimulatorBatch
from formation_mj.physics.batched_kinematic import BatchedKinematicSimulator, rk4_unicycle_batch
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.kinematic_backend import KinematicSimulator, _rk4_unicycle_fast
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.world import WORLD_HALF_SIZE, RobotPlacement

BURGER, SMALL, WAFFLE, MTRACKER = (ROBOTS[k] for k in ("burger", "s000_small", "waffle_pi", "mtracker"))
PLACEMENTS = [RobotPlacement(BURGER, 0.0, 0.0, 0.3), RobotPlacement(SMALL, 1.0, -0.5, -2.0),
              RobotPlacement(WAFFLE, -1.5, 2.0, 3.1), RobotPlacement(MTRACKER, 0.5, 1.5, -3.1)]
N_PLACED = len(PLACEMENTS)
DT = 0.05
# command scales per mode that sometimes exceed the wheel-speed limits (burger 6.7 rad/s, s000_small 52)
SCALES = {"unicycle": np.array([0.6, 6.0]), "wheels": np.array([30.0, 30.0]), "voltage": np.array([9.0, 9.0])}


def make_pair(n_envs, saturate=False, conditions=None, placements=PLACEMENTS):
    batched = BatchedKinematicSimulator(placements, DT, n_envs, saturate=saturate)
    reference = SimulatorBatch([KinematicSimulator(placements, DT, saturate=saturate) for _ in range(n_envs)])
    for b, c in enumerate(conditions or ()):
        batched.apply_conditions(b, c)
        reference.apply_conditions(b, c)
    return batched, reference


def assert_same_state(batched, reference):
    np.testing.assert_array_equal(batched.times(), reference.times())
    np.testing.assert_array_equal(batched.robot_poses(), reference.robot_poses())
    np.testing.assert_array_equal(batched.body_velocities(), reference.body_velocities())
    np.testing.assert_array_equal(batched.wheel_speeds(), reference.wheel_speeds())
    np.testing.assert_array_equal(batched.motor_saturated(), reference.motor_saturated())
    np.testing.assert_array_equal(batched.robot_tilts(), reference.robot_tilts())
    np.testing.assert_array_equal(batched.robot_contacts(), reference.robot_contacts())
    np.testing.assert_array_equal(batched.wheel_angles(),
                                  np.stack([s.wheel_angles() for s in reference.sims]))
    np.testing.assert_array_equal(batched.motor_voltages(),
                                  np.stack([s.motor_voltages() for s in reference.sims]))
    assert batched.payload_poses() is None and batched.payload_tilts() is None


def random_commands(rng, mode, n_envs, n_robots=N_PLACED):
    return rng.uniform(-1.0, 1.0, (n_envs, n_robots, 2)) * SCALES[mode]


def test_rk4_closed_form_is_the_single_simulators_bit_for_bit():
    rng = np.random.default_rng(0)
    state = rng.uniform(-5.0, 5.0, (5, 7, 6))
    x, y, th, v, w = (state[..., k] for k in range(5))
    got = rk4_unicycle_batch(x, y, th, v, w, 0.1)
    for b in range(5):
        ref = _rk4_unicycle_fast(x[b], y[b], th[b], v[b], w[b], 0.1)
        for g, r in zip(got, ref):
            np.testing.assert_array_equal(g[b], r)
    # and the closed form itself: straight line exact, θ⁺ = θ + τω
    x1, y1, th1 = rk4_unicycle_batch(np.array([1.0]), np.array([2.0]), np.array([0.7]), np.array([0.3]),
                                     np.array([0.0]), 10.0)
    assert (x1[0], y1[0], th1[0]) == pytest.approx((1 + 3 * math.cos(0.7), 2 + 3 * math.sin(0.7), 0.7),
                                                   abs=1e-14)


@pytest.mark.parametrize("saturate", [False, True])
@pytest.mark.parametrize("mode", ["unicycle", "wheels", "voltage"])
def test_bit_identical_to_simulator_batch(mode, saturate):
    # copies 1 and 3 with wheel stiction (the dead band matters at these command sizes:
    # burger ω_s = 4.3 τ_s, s000_small 750 τ_s rad/s)
    conditions = [Conditions(), Conditions(wheel_stiction=0.01), Conditions(), Conditions(wheel_stiction=0.5),
                  Conditions(floor_friction=0.5)]
    batched, reference = make_pair(5, saturate, conditions)
    rng = np.random.default_rng(2 * ["unicycle", "wheels", "voltage"].index(mode) + saturate)
    saturated = stuck = 0
    for _ in range(60):
        cmd = random_commands(rng, mode, 5)
        assert batched.step(cmd, mode) == [None] * 5
        assert reference.step(cmd, mode) == [None] * 5
        assert_same_state(batched, reference)
        saturated += int(batched.motor_saturated().sum())
        stuck += int((batched.wheel_speeds()[[1, 3]] == 0.0).sum())
    assert saturated > 0  # the limits were hit, clipped or not
    assert stuck > 0  # and the dead band held some wheels
    np.testing.assert_allclose(batched.times(), 60 * DT, rtol=0, atol=1e-12)
    assert [batched.conditions(b) for b in range(5)] == conditions


def test_modes_mixed_with_an_active_mask_match_and_inactive_copies_stand_still():
    batched, reference = make_pair(6, saturate=False, conditions=[Conditions(wheel_stiction=0.2)] * 2)
    rng = np.random.default_rng(7)
    modes = ["unicycle", "wheels", "voltage"]
    for _ in range(80):
        mode = modes[int(rng.integers(3))]
        cmd = random_commands(rng, mode, 6)
        active = rng.random(6) < 0.6
        before = batched.robot_poses()
        times = batched.times()
        assert batched.step(cmd, mode, active) == [None] * 6
        reference.step(cmd, mode, active)
        assert_same_state(batched, reference)
        after = batched.robot_poses()
        np.testing.assert_array_equal(after[~active], before[~active])
        np.testing.assert_array_equal(batched.times()[~active], times[~active])
        np.testing.assert_allclose(batched.times()[active], times[active] + DT, atol=1e-12)
    assert batched.steps().sum() == pytest.approx(0.6 * 6 * 80, rel=0.15)


def quiet_step(batched, *args):
    """``batched.step`` with warnings as errors: a diverging copy is reported, never warned about."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return batched.step(*args)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the single simulators' overflow warnings
def test_a_diverging_copy_is_reported_and_left_while_the_others_step_on():
    batched, reference = make_pair(4)
    rng = np.random.default_rng(3)
    for _ in range(5):
        cmd = random_commands(rng, "unicycle", 4)
        batched.step(cmd)
        reference.step(cmd)
    before = batched.robot_poses()
    cmd = random_commands(rng, "unicycle", 4)
    cmd[1, 2] = [1e6, 0.0]  # 1e6 m/s for 0.05 s: 50 km, past the 10 km world edge
    cmd[3, 0] = [1e307, 1e307]  # astronomically far, still finite
    result = quiet_step(batched, cmd)
    expected = reference.step(cmd)
    assert result[0] is None and result[2] is None
    for b in (1, 3):
        assert isinstance(result[b], SimulationDiverged)
        assert str(result[b]) == str(expected[b])
        assert (result[b].step, result[b].time) == (6, pytest.approx(6 * DT))
    assert "robot_2 left the arena" in result[1].reason and f"{WORLD_HALF_SIZE:g} m" in result[1].reason
    assert result[3].reason.startswith("robot_0 left the arena: (x, y) = (1.49e+305, -3.52e+305) m")
    after = batched.robot_poses()
    np.testing.assert_array_equal(after[[1, 3]], before[[1, 3]])  # not advanced
    assert not np.array_equal(after[[0, 2]], before[[0, 2]])
    np.testing.assert_allclose(batched.times(), [6 * DT, 5 * DT, 6 * DT, 5 * DT], atol=1e-12)
    assert_same_state(batched, reference)
    # non-finite through the voltage map u/K (s000_small: K = 0.1 V·s/rad): reported, not raised
    cmd = np.zeros((4, 4, 2))
    cmd[2, 1] = [1e308, 0.0]  # 1e309 rad/s: inf (one entry: the commands' sum must not overflow)
    result = quiet_step(batched, cmd, "voltage")
    assert [r is None for r in result] == [True, True, False, True]
    assert str(result[2]) == str(reference.step(cmd, "voltage")[2])
    assert "non-finite robot state (robots [1])" in result[2].reason
    # an inactive copy's command is never judged
    cmd[2, 1] = [1e6, 1e6]
    assert quiet_step(batched, cmd, "voltage", np.array([True, True, False, True])) == [None] * 4


def test_bad_commands_raise_before_anything_moves():
    batched = BatchedKinematicSimulator(PLACEMENTS, DT, 3)
    batched.step(np.full((3, 4, 2), 0.1))
    poses, times = batched.robot_poses(), batched.times()
    with pytest.raises(ValueError, match=r"commands must have shape \(3, 4, 2\), got \(3, 4\)"):
        batched.step(np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"commands must have shape \(3, 4, 2\), got \(2, 4, 2\)"):
        batched.step(np.zeros((2, 4, 2)))
    cmd = np.full((3, 4, 2), 0.1)
    cmd[2, 3, 1] = np.nan
    with pytest.raises(ValueError, match=r"copies \[2\] contain NaN or infinite"):
        batched.step(cmd)
    cmd[0, 0, 0] = np.inf
    with pytest.raises(ValueError, match=r"copies \[0, 2\] contain NaN or infinite"):
        batched.step(cmd, active=np.array([False, True, False]))  # inactive copies' commands too
    with pytest.raises(ValueError, match=r"active must be a bool mask of shape \(3,\), got \(2,\)"):
        batched.step(np.zeros((3, 4, 2)), active=[True, False])
    with pytest.raises(ConfigError, match="mode"):
        batched.step(np.zeros((3, 4, 2)), "torque")
    np.testing.assert_array_equal(batched.robot_poses(), poses)
    np.testing.assert_array_equal(batched.times(), times)


def test_reset_of_a_subset():
    batched, reference = make_pair(4, saturate=True)
    rng = np.random.default_rng(11)
    for _ in range(10):
        cmd = random_commands(rng, "wheels", 4)
        batched.step(cmd, "wheels")
        reference.step(cmd, "wheels")
    untouched = batched.robot_poses()[[1, 2]]
    poses = rng.uniform(-3.0, 3.0, (2, 4, 3))
    poses[0, 0, 2] = 4.0  # given unwrapped, read back wrapped
    batched.reset([3, 0], poses)
    reference.reset([3, 0], poses)
    assert_same_state(batched, reference)
    np.testing.assert_allclose(batched.times(), [0.0, 10 * DT, 10 * DT, 0.0], atol=1e-12)
    got = batched.robot_poses()
    np.testing.assert_array_equal(got[3, :, :2], poses[0, :, :2])
    assert got[3, 0, 2] == pytest.approx(4.0 - 2 * math.pi, abs=1e-15)
    np.testing.assert_array_equal(got[0], poses[1])
    np.testing.assert_array_equal(got[[1, 2]], untouched)
    np.testing.assert_array_equal(batched.body_velocities()[[0, 3]], 0.0)
    np.testing.assert_array_equal(batched.wheel_angles()[[0, 3]], 0.0)
    assert not batched.motor_saturated()[[0, 3]].any()
    for _ in range(10):  # and they go on identically
        cmd = random_commands(rng, "unicycle", 4)
        batched.step(cmd)
        reference.step(cmd)
    assert_same_state(batched, reference)
    batched.reset([1])  # no poses: the initial ones
    np.testing.assert_array_equal(batched.robot_poses()[1], [[p.x, p.y, p.theta] for p in PLACEMENTS])
    with pytest.raises(ValueError, match=r"poses must be finite with shape \(1, 4, 3\), got \(4, 3\)"):
        batched.reset([1], np.zeros((4, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        batched.reset([1], np.full((1, 4, 3), np.nan))
    with pytest.raises(ValueError, match=r"env_ids must be copy indices in \[0, 4\)"):
        batched.reset([4], np.zeros((1, 4, 3)))


def test_contacts_of_overlapping_body_discs():
    # burger body radius 0.125 m, s000_small 0.07 m: a burger–small pair touches below 0.195 m
    copies = [
        [RobotPlacement(BURGER, 0.0, 0.0), RobotPlacement(BURGER, 0.2, 0.1), RobotPlacement(SMALL, 3.0, 0.0)],
        [RobotPlacement(BURGER, 0.0, 0.0), RobotPlacement(BURGER, 0.3, 0.0),
         RobotPlacement(SMALL, 0.0, 0.19)],
        [RobotPlacement(BURGER, 0.0, 0.0), RobotPlacement(BURGER, 0.26, 0.0),
         RobotPlacement(SMALL, 0.0, -0.2)],
    ]
    batched = BatchedKinematicSimulator(copies, DT, 3)
    reference = SimulatorBatch([KinematicSimulator(c, DT) for c in copies])
    expected = [[True, True, False], [True, False, True], [False, False, False]]
    np.testing.assert_array_equal(batched.robot_contacts(), expected)
    np.testing.assert_array_equal(reference.robot_contacts(), expected)
    assert batched.robot_contacts().shape == (3, 3)
    # drive robot 1 of copy 2 into robot 0: 0.26 m apart, touching below 0.25 m
    cmd = np.zeros((3, 3, 2))
    cmd[2, 1] = [-0.2, 0.0]  # backwards along -x: 1 cm per step
    batched.step(cmd)
    assert not batched.robot_contacts()[2].any()  # 0.25 m: touching, not overlapping
    batched.step(cmd)
    np.testing.assert_array_equal(batched.robot_contacts()[2], [True, True, False])
    # crowds: the same pairs as the single simulators' footprints, over random poses
    crowd = [RobotPlacement(spec) for spec in (BURGER, SMALL, WAFFLE, MTRACKER, BURGER)]
    batched, reference = make_pair(200, placements=crowd)
    poses = np.random.default_rng(5).uniform(-0.8, 0.8, (200, 5, 3))
    batched.reset(range(200), poses)
    reference.reset(range(200), poses)
    contacts = batched.robot_contacts()
    np.testing.assert_array_equal(contacts, reference.robot_contacts())
    assert 0.2 < contacts.mean() < 0.8  # both kinds of answer, plenty of each


def test_per_copy_placements_and_conditions_and_argument_checks():
    copies = [[RobotPlacement(SMALL, float(b), 0.0, 0.1 * b)] for b in range(3)]
    conditions = [Conditions(wheel_stiction=0.001 * b) for b in range(3)]
    batched = BatchedKinematicSimulator(copies, 0.1, 3, conditions=conditions)
    np.testing.assert_array_equal(batched.robot_poses()[:, 0], [[0, 0, 0], [1, 0, 0.1], [2, 0, 0.2]])
    assert batched.conditions(2).wheel_stiction == 0.002
    # dead band 750·τ_s rad/s: 0 / 0.75 / 1.5 rad/s; wheels at 1 rad/s turn in copies 0 and 1 only
    batched.step(np.ones((3, 1, 2)), "wheels")
    np.testing.assert_array_equal(batched.wheel_speeds()[:, 0], [[1, 1], [1, 1], [0, 0]])
    assert batched.n_envs == 3 and batched.n_robots == 1
    np.testing.assert_array_equal(batched.robot_contacts(), np.zeros((3, 1), dtype=bool))  # no pair to touch
    with pytest.raises(ValueError, match="n_envs"):
        BatchedKinematicSimulator(PLACEMENTS, DT, 0)
    with pytest.raises(ValueError, match="copy 1 have other robots"):
        BatchedKinematicSimulator([[RobotPlacement(SMALL)], [RobotPlacement(BURGER)]], DT, 2)
    with pytest.raises(ValueError, match="2 copies' placements for n_envs = 3"):
        BatchedKinematicSimulator([[RobotPlacement(SMALL)]] * 2, DT, 3)
    with pytest.raises(ConfigError, match="outside the world"):
        BatchedKinematicSimulator([RobotPlacement(SMALL, 2e4, 0.0)], DT, 2)
    with pytest.raises(ValueError, match=r"env_id must be a copy index in \[0, 3\)"):
        batched.apply_conditions(3, Conditions())
