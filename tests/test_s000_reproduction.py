"""Seed 000 Examples 1-3 on the ideal unicycle (RK4, τ = 0.01 s, command held over τ).

Each test runs its own loop: controller (7)-(8) / (18)-(19) + `KinematicSimulator`.
"""

import math

import numpy as np
import pytest

from formation_mj.control.controllers import Observation, SaturatedTracking
from formation_mj.control.formation import CircularFormation
from formation_mj.control.trajectories import Circle, Ellipse
from formation_mj.physics.kinematic_backend import KinematicSimulator
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.world import RobotPlacement

SMALL = ROBOTS["s000_small"]
TAU = 0.01
OMEGA_MAX = 11.5
V_MAX = 0.52


def run(reference, poses, formation, duration, dt=TAU):
    """Closed loop; returns arrays over steps k (t_k = k τ) and the controller."""
    sim = KinematicSimulator([RobotPlacement(SMALL, *p) for p in poses], dt)
    ctrl = SaturatedTracking(reference, formation, [SMALL] * len(poses))  # Table 1 defaults
    obs = Observation(0.0, sim.robot_poses(), sim.body_velocities())
    ctrl.reset(len(poses), dt, obs)
    n, m = int(round(duration / dt)), len(poses)
    rec = {"t": np.arange(n) * dt, "cmd": np.empty((n, m, 2)), "D": np.empty((n, m)),
           "e_theta": np.empty((n, m)), "pose": np.empty((n, m, 3)), "target": np.empty((n, m, 2)),
           "leader": np.empty((n, 3))}
    for k in range(n):
        obs = Observation(sim.time, sim.robot_poses(), sim.body_velocities())
        out = ctrl.compute(obs)
        rec["cmd"][k], rec["D"][k], rec["e_theta"][k] = out.cmd, out.info["D"], out.info["e_theta"]
        rec["pose"][k], rec["target"][k] = obs.poses, out.target
        if ctrl.leader is not None:
            rec["leader"][k] = ctrl.leader_pose
        sim.step(out.cmd)
    rec["final_pose"] = sim.robot_poses()
    return rec, ctrl


# --- Example 1: one robot on the ellipse (10 cos, 6 sin), T = 200 s ------------------------

@pytest.fixture(scope="module")
def example1():
    return run(Ellipse((0, 0), (10, 6), 200.0), [(0.0, -1.0, 0.5)], None, 200.0)


def test_example1_ultimate_bounds_after_22s(example1):
    rec, ctrl = example1
    late = rec["t"] > 22.0
    assert rec["D"][late].max() <= 0.163  # slides: b_D = 0.163 m for t > 22 s
    assert np.abs(rec["e_theta"][late]).max() <= 2.8e-3  # b_eθ = 2.8e-3 rad
    # the robot did have to converge: it starts 10.05 m away
    assert rec["D"][0, 0] == pytest.approx(math.hypot(10.0, 1.0))
    assert rec["D"][rec["t"] < 10.0].max() > 5.0
    # and the bound is the theory's: b_eθ of the proof sketch at ζ = 0 is 2.78e-3 rad
    b_d, b_e = ctrl.ultimate_bounds(0.0)
    assert b_e == pytest.approx(2.78e-3, abs=5e-6)
    assert rec["D"][late].max() <= b_d * 1.01


def test_example1_commands_stay_inside_the_limits(example1):
    rec, ctrl = example1
    v, w = rec["cmd"][..., 0], rec["cmd"][..., 1]
    assert np.abs(v).max() <= V_MAX
    assert np.abs(w).max() <= OMEGA_MAX
    assert np.abs(v).max() > 0.5  # it does run near v_max while catching up
    assert ctrl.feasibility().ok


def test_example1_first_step(example1):
    """θ̂̇_d(0) = 0 (θ_d(−τ) := θ_d(0)): ω(0) = (ω_max − Ω_max) tanh(η_ω e_θ(0))."""
    rec, _ = example1
    e0 = math.atan2(1.0, 10.0) - 0.5
    assert rec["e_theta"][0, 0] == pytest.approx(e0)
    assert rec["cmd"][0, 0, 1] == pytest.approx(3.6 * math.tanh(10 * e0))
    d0 = math.hypot(10.0, 1.0)
    assert rec["cmd"][0, 0, 0] == pytest.approx(0.52 * math.cos(e0) * 10 * d0 / (1 + 10 * d0))


# --- Example 2: pentagon, circle R = 10, T = 200 s, R_f = 2 --------------------------------

EX2_POSES = [(2, 0, 1), (2, 2, -0.5), (0, 4, 0), (0, -4, -1), (4, 0, 0)]
EX2_ANGLES = [0.0, 2 * math.pi / 5, 4 * math.pi / 5, 6 * math.pi / 5, 8 * math.pi / 5]


@pytest.fixture(scope="module")
def example2():
    formation = CircularFormation(2.0, EX2_ANGLES, leader_pose=[10.0, 0.0, 1.57])
    return run(Circle((0, 0), 10.0, 200.0), EX2_POSES, formation, 200.0)


def test_example2_converges_to_the_pentagon(example2):
    rec, ctrl = example2
    assert ctrl.feasibility().ok
    # formation errors: every robot within 0.3 m of its place B_i^des for the second half
    late = rec["t"] > 100.0
    assert rec["D"][late].max() < 0.3
    assert rec["D"][0].min() > 6.0  # they start 6.3 m to 11.4 m away
    # the equilibrium lag of (13) for the fastest place, |Ḃ| = |v_sup|(1 + R_f/R) = 0.377 m/s
    v_out = math.pi / 10 * 1.2
    assert rec["D"][-1].max() == pytest.approx(v_out / (10 * (V_MAX - v_out)), rel=0.05)
    p = rec["final_pose"][:, :2]
    dist = np.linalg.norm(p[:, None] - p[None], axis=-1)
    side, diagonal = 2 * 2.0 * math.sin(math.pi / 5), 2 * 2.0 * math.sin(2 * math.pi / 5)
    for i in range(5):
        assert dist[i, (i + 1) % 5] == pytest.approx(side, abs=0.06)
        assert dist[i, (i + 2) % 5] == pytest.approx(diagonal, abs=0.08)
    # the pentagon is centred on the virtual leader
    assert np.linalg.norm(p.mean(axis=0) - rec["leader"][-1, :2]) < 0.25
    # places themselves are exact (15)
    tgt = rec["target"][-1]
    tdist = np.linalg.norm(tgt - np.roll(tgt, -1, axis=0), axis=1)
    np.testing.assert_allclose(tdist, side, rtol=1e-12)
    assert np.abs(rec["cmd"][..., 1]).max() <= OMEGA_MAX
    assert np.abs(rec["cmd"][..., 0]).max() <= V_MAX


def test_example2_leader_is_a_lagging_unicycle(example2):
    """The leader (i = 0) runs (7)-(8) toward the reference: it lags by D* of (13)."""
    rec, ctrl = example2
    np.testing.assert_allclose(rec["leader"][0], [10.0, 0.0, 1.57])
    ref = ctrl.reference.position(rec["t"])
    lag = np.linalg.norm(rec["leader"][:, :2] - ref, axis=1)
    v_p = math.pi / 10
    assert lag[-1] == pytest.approx(v_p / (10 * (V_MAX - v_p)), rel=0.02)  # 0.153 m
    assert lag.max() < 0.16
    # and its heading follows the circle's tangent
    heading = ctrl.reference.heading(rec["t"][-1])
    assert math.cos(rec["leader"][-1, 2] - heading) > 0.999


# --- Example 3: square, ellipse (10, 5), T = 360 s, R_f = 4 > R_min = 2.5 ------------------

EX3_POSES = [(1, 0, 1), (1, 1, -1), (1, -1, 0), (0, -0.5, -1)]
EX3_ANGLES = [0.0, math.pi / 2, math.pi, 3 * math.pi / 2]


@pytest.fixture(scope="module")
def example3():
    formation = CircularFormation(4.0, EX3_ANGLES, leader_pose=[10.0, 0.0, 1.57])
    return run(Ellipse((0, 0), (10, 5), 360.0), EX3_POSES, formation, 360.0)


def test_example3_feasibility_flags_assumption_4(example3):
    _, ctrl = example3
    report = ctrl.feasibility()
    assert not report.ok
    assert [c.equation for c in report.failed] == ["seed 000 (16)"]
    c16 = report["seed 000 (16)"]
    assert (c16.lhs, c16.rhs) == (4.0, pytest.approx(2.5))
    c17 = report["seed 000 (17)"]
    assert c17.holds and c17.lhs == pytest.approx(math.pi / 18 * (1 + 4 / 2.5))
    text = report.format()
    assert "WARNING: seed 000 (16)" in text and "4 < 2.5" in text
    assert text.count("WARNING") == 1


def test_example3_follower2_alone_exceeds_omega_max(example3):
    """Follower 2 (α_2 = π/2, robot index 1: the inner place, on the left of the
    counter-clockwise leader) passes cusps of its path where the reference's radius of
    curvature equals R_f; there θ_d flips and |θ̂̇_d| ≫ Ω_max."""
    rec, ctrl = example3
    after = rec["t"] > 30.0  # the formation is reached by then
    assert rec["D"][after].max() < 0.3
    w = np.abs(rec["cmd"][..., 1])
    peak = w[after].max(axis=0)
    assert peak[1] > OMEGA_MAX and peak[1] > 10 * OMEGA_MAX
    for i in (0, 2, 3):
        assert peak[i] <= OMEGA_MAX
    assert w[:, [0, 2, 3]].max() <= OMEGA_MAX  # over the whole run too
    # the violations sit where ρ(t) of the leader's path crosses R_f = 4 m (t ≈ 20.5,
    # 159.5, 200.5, 339.5 s on the reference; the leader lags by about 0.4 s)
    t = rec["t"]
    rho = ctrl.reference.curvature_radius(t)
    crossings = t[1:][np.diff(np.sign(rho - 4.0)) != 0]
    np.testing.assert_allclose(crossings, [20.5, 159.5, 200.5, 339.5], atol=0.1)
    over = t[w[:, 1] > OMEGA_MAX]
    assert over.size > 0
    assert np.all(np.min(np.abs(over[:, None] - crossings[None]), axis=1) < 1.5)
    assert np.sum(after & (w[:, 1] > OMEGA_MAX)) >= 3  # at the three cusps after 30 s
