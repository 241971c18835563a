"""Seed 002 (Consolini et al.): the (d, φ)-formation, Theorem 1 (4)-(8), the Theorem 2
stabilizer (27)-(29) and the Sect. 5 simulation, on the ideal unicycle (`KinematicSimulator`,
RK4, command held over τ) with this file's own loop."""

import math
from pathlib import Path

import numpy as np
import pytest

from formation_mj.control.controllers import CONTROLLERS, Observation, make_controller
from formation_mj.control.controllers.s002_consolini import (
    ConsoliniLeaderFollower,
    follower_curvature,
    k_bar,
    k_bar_exact,
)
from formation_mj.errors import ConfigError
from formation_mj.physics.kinematic_backend import KinematicSimulator
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.world import RobotPlacement

SMALL = ROBOTS["s000_small"]
TAU = 0.01
R0 = (5.0, 2.0, math.pi / 2)  # Sect. 5 (reconstructed: "(5, , π/)")
R1 = (3.0, 1.5, math.pi / 8)
PHI = -math.pi / 3  # reconstructed sign, see the module docstring
ENV = Path(__file__).resolve().parent.parent / "envs" / "s002_consolini.toml"


def run(r1=R1, duration=15.0, dt=TAU, r0=R0, **params):
    """Closed loop; arrays over steps k (t_k = k τ) and the controller."""
    sim = KinematicSimulator([RobotPlacement(SMALL, *r0), RobotPlacement(SMALL, *r1)], dt)
    ctrl = ConsoliniLeaderFollower([SMALL, SMALL], **params)
    ctrl.reset(2, dt, Observation(0.0, sim.robot_poses(), sim.body_velocities()))
    n = int(round(duration / dt))
    keys = ("E", "v1", "curvature", "phase", "eta", "beta")
    rec = {k: np.empty(n) for k in keys}
    rec["t"] = np.arange(n) * dt
    rec["cmd"] = np.empty((n, 2, 2))
    for k in range(n):
        out = ctrl.compute(Observation(sim.time, sim.robot_poses(), sim.body_velocities()))
        for key in keys:
            rec[key][k] = out.info[key][1]
        rec["cmd"][k] = out.cmd
        sim.step(out.cmd)
    return rec, ctrl


def first_time_below(rec, level):
    """First t after which ‖E‖ stays below ``level`` [m]."""
    above = np.flatnonzero(rec["E"] >= level)
    return rec["t"][above[-1] + 1] if above.size else 0.0


@pytest.fixture(scope="module")
def sect5():
    return run()


# --- Sect. 5 ----------------------------------------------------------------------------

def test_sect5_follower_reaches_formation_within_bounds(sect5):
    rec, ctrl = sect5
    assert rec["E"][0] == pytest.approx(1.639, abs=1e-3)
    t05 = first_time_below(rec, 0.05)
    assert 4.3 < t05 < 4.8  # measured 4.52 s (within the "about 6-8 s")
    # paper: "in (1, π/3)-formation approximately at t = 6 s"
    assert rec["E"][int(round(6.0 / TAU))] < 0.015
    assert rec["E"][-1] < 1e-5
    # physical constraint (11) at every step: 0 < v_1 ≤ V_p, K_p⁻ ≤ κ_1 ≤ K_p⁺
    v1, kappa = rec["v1"], rec["curvature"]
    assert v1.min() > 0.86 and v1.max() <= 4.0 + 1e-12  # measured 0.868 .. 4.0
    assert kappa.min() >= -2.0 and kappa.max() <= 3.0 + 1e-12  # measured 0.29 .. 3.0
    # the leader's command is exactly (v_0, ω_0)
    np.testing.assert_array_equal(rec["cmd"][:, 0], np.tile([1.5, 0.4], (len(rec["t"]), 1)))


def test_sect5_two_phases_and_steady_state(sect5):
    rec, ctrl = sect5
    phase1 = rec["t"][rec["phase"] == 1]
    assert phase1.size > 0 and phase1.max() < 0.1  # β(0) = 3π/8 ∉ Γ_ε: one short turn
    p1 = rec["phase"] == 1
    assert np.all(rec["v1"][p1] == 4.0) and np.all(rec["curvature"][p1] == 3.0)  # V_p, K_p⁺
    assert np.all(rec["phase"][~p1][0:] == 2) and not np.any(p1[np.argmax(~p1):])  # (30)
    late = rec["t"] > 3.0
    assert np.all(rec["eta"][late] == 1.0)  # η = M once ‖E‖ is small (33)
    lo, hi = ctrl.gamma
    assert np.all((rec["beta"][~p1] >= lo) & (rec["beta"][~p1] <= hi))  # (23)
    # steady state of (8) on the circle κ_0 = ω_0/v_0: sin β = κ_0 d cos φ
    beta = math.asin(0.4 / 1.5 * math.cos(PHI))
    assert rec["beta"][-1] == pytest.approx(beta, abs=1e-4)
    assert rec["v1"][-1] == pytest.approx(1.5 * math.cos(beta - PHI) / math.cos(PHI), abs=1e-4)
    assert rec["curvature"][-1] == pytest.approx(follower_curvature(0.4 / 1.5, 1.0, PHI), abs=1e-3)


def test_gain_M_sets_the_final_rate():
    """M = 1 (the reading kept) gives ‖E‖ < 0.01 m at ≈ 6 s as the paper says; larger M is
    faster."""
    t1 = first_time_below(run(duration=8.0)[0], 0.01)
    t12 = first_time_below(run(duration=8.0, M=12.0)[0], 0.01)
    assert 5.8 < t1 < 6.4 and t12 < 4.0


def test_positive_phi_reading_is_slower_and_infeasible():
    rec, ctrl = run(phi=math.pi / 3)
    assert first_time_below(rec, 0.05) > 7.0  # E_x reaches 2.5 m: not the 0..1 m of Fig. 5
    report = ctrl.feasibility()
    assert not report.ok
    assert {c.equation for c in report.failed} == {
        "seed 002 (5) lower", "seed 002 (24) lower", "seed 002 (25) lower"}


# --- Theorem 2 from any initial condition -------------------------------------------------

def test_theorem2_any_initial_pose_converges_within_bounds():
    """24 follower poses up to 6 m from the leader, any heading (300 poses up to 8 m all
    converged in < 25 s when this was written, none re-entering phase 1)."""
    rng = np.random.default_rng(2)
    for _ in range(24):
        r, a = rng.uniform(0.0, 6.0), rng.uniform(-math.pi, math.pi)
        r1 = (R0[0] + r * math.cos(a), R0[1] + r * math.sin(a), rng.uniform(-math.pi, math.pi))
        rec, _ = run(r1, duration=30.0, dt=0.02)
        assert rec["E"][-1] < 1e-3, r1
        p1 = rec["phase"] == 1
        assert not np.any(p1[np.argmax(~p1):]), r1  # one phase 1, then phase 2 for good (30)
        assert rec["v1"].min() > 0.0 and rec["v1"].max() <= 4.0 + 1e-12, r1
        assert rec["curvature"].min() >= -2.0 - 1e-12 and rec["curvature"].max() <= 3.0 + 1e-12, r1
        # d‖E‖/dt = −η‖E‖ ≤ 0 in phase 2 (up to the step's discretization)
        p2 = rec["phase"][1:] == 2
        assert np.all(np.diff(rec["E"])[p2 & (rec["phase"][:-1] == 2)] <= 1e-6), r1


# --- the law ------------------------------------------------------------------------------

def test_phase2_law_gives_E_dot_equal_minus_eta_E():
    ctrl = ConsoliniLeaderFollower([SMALL, SMALL])
    leader = np.array([1.0, 2.0, 0.3, 1.5, 0.4])
    follower = np.array([0.6, 2.2, 0.25, 0.0, 0.0])
    law = ctrl.follower_law(leader, follower)
    assert law["phase"] == 2 and 0 < law["eta"] <= 1.0
    h = 1e-6
    # one exact Euler-size step of both unicycles
    def step(x, y, th, v, w):
        return x + h * v * math.cos(th), y + h * v * math.sin(th), th + h * w
    l2 = step(*leader[:3], 1.5, 0.4)
    f2 = step(*follower[:3], law["v1"], law["omega1"])
    law2 = ctrl.follower_law(np.array([*l2, 1.5, 0.4]), np.array(f2))
    e1 = np.array([law["E_x"], law["E_y"]])
    e2 = np.array([law2["E_x"], law2["E_y"]])
    np.testing.assert_allclose((e2 - e1) / h, -law["eta"] * e1, atol=1e-5)
    # (27)-(28) with the decomposition of Fig. 3
    d, phi, beta = 1.0, PHI, 0.3 - 0.25
    eta = law["eta"]
    assert law["v1"] == pytest.approx((1.5 * math.cos(beta - phi) + eta * law["E_tau"])
                                      / math.cos(phi))
    assert law["omega1"] == pytest.approx((1.5 * math.sin(beta) + eta * law["E_nu"])
                                          / (d * math.cos(phi)))


def test_theorem1_control_8_keeps_the_formation():
    """Started in (d, φ)-formation with α⁻ ≤ β(0) ≤ α⁺, (8) keeps E = 0 (up to the ZOH step)
    and β inside (9)."""
    th1 = 0.2
    p1 = (R0[0] - math.cos(th1 + PHI), R0[1] - math.sin(th1 + PHI), th1)
    r0 = (R0[0], R0[1], th1 + 0.1)  # β(0) = 0.1 ∈ [α⁻, α⁺] = [−0.52, 0.25]
    rec, _ = run(p1, duration=10.0, dt=0.001, r0=r0, stabilize=False)
    assert rec["E"][0] < 1e-12 and rec["E"].max() < 1e-3
    assert np.all((rec["beta"] >= math.asin(-0.5)) & (rec["beta"] <= math.asin(0.25)))
    assert rec["v1"].min() > 0 and rec["v1"].max() <= 4.0


def test_follower_uses_what_it_knows_of_the_leader():
    ctrl = ConsoliniLeaderFollower([SMALL, SMALL])
    ctrl.reset(2, TAU)
    poses = np.array([[1.0, 2.0, 0.3], [0.6, 2.2, 0.25]])
    vel = np.array([[1.5, 0.4], [0.0, 0.0]])
    now = ctrl.compute(Observation(0.0, poses, vel))
    received = np.zeros((2, 2, 5))
    received[1, 0] = [0.9, 2.0, 0.3, 1.5, 0.4]  # a stale message: the leader 0.1 m back
    stale = ctrl.compute(Observation(0.0, poses, vel, {"received": received}))
    assert stale.info["E"][1] != pytest.approx(now.info["E"][1])
    law = ctrl.follower_law(received[1, 0], poses[1])
    assert stale.cmd[1] == pytest.approx([law["v1"], law["omega1"]])
    assert ctrl.leaders_of(1) == (0,) and ctrl.leaders_of(0) == ()
    # no velocity measured yet (simulators report zeros before their first step): v̂_0 = W_0
    assert ctrl.follower_law(np.array([1.0, 2.0, 0.3, 0.0, 0.0]), poses[1])["v0_hat"] == 1.0


# --- Theorem 1 / 2 conditions -------------------------------------------------------------

def test_feasibility_passes_for_the_paper_numbers():
    report = ConsoliniLeaderFollower([SMALL, SMALL]).feasibility()
    assert report.ok, report.format()
    # (6): V_0 cos(α⁻ − φ) with α⁻ − φ = −π/6 + π/3
    assert report["seed 002 (6)"].lhs == pytest.approx(2.0 * math.cos(math.pi / 6))
    assert report["seed 002 (6)"].rhs == pytest.approx(2.0)  # V_p cos φ
    assert report["seed 002 (5) upper"].rhs == pytest.approx(k_bar(3.0, 1.0, PHI))
    assert k_bar(3.0, 1.0, PHI) == pytest.approx(0.7696, abs=1e-4)
    # (7) on the lower side is the spurious root: the real bound is void (−∞)
    assert k_bar(-2.0, 1.0, PHI) == pytest.approx(-1.6138, abs=1e-4)
    assert report["seed 002 (5) lower"].rhs == -math.inf == k_bar_exact(-2.0, 1.0, PHI)
    assert k_bar_exact(3.0, 1.0, PHI) == k_bar(3.0, 1.0, PHI)
    assert k_bar_exact(3.0, 1.0, -PHI) == math.inf  # φ = +π/3: K_p⁺ > 1/(d sin φ), void
    assert follower_curvature(-1.0, 1.0, PHI) == pytest.approx(-1 / math.sqrt(3))
    assert report["seed 002 (4) lower"].rhs == pytest.approx(-2.0)  # −1/(d cos φ), φ < 0


@pytest.mark.parametrize("change, failing", [
    # (6): V_0 cos(π/6) = 1.732 ≤ V_p cos φ needs V_p ≥ 3.464 m/s
    ({"V_p": 3.4}, {"seed 002 (6)", "seed 002 (26)"}),
    # (26) is stricter (ε widens the β range): 1.760 < V_p/2 needs V_p > 3.521 m/s
    ({"V_p": 3.5}, {"seed 002 (26)"}),
    # (5): the follower's steady curvature behind κ_0 = K_0⁺ = 0.5 is 0.934 rad/m
    ({"Kp_plus": 0.9}, {"seed 002 (5) upper", "seed 002 (25) upper"}),
    # (5) lower: at κ_0 = K_0⁻ = −1 it is −0.577 rad/m
    ({"Kp_minus": -0.5}, {"seed 002 (5) lower", "seed 002 (25) lower"}),
    # (4): −1/(d cos φ) = −2 rad/m ((5) lower is void here: K̄_0⁻ = −∞, see k_bar_exact)
    # ((6) is then undefined, arcsin(K_0⁻ d cos φ) of a value < −1, and reported failing)
    ({"K0_minus": -2.5}, {"seed 002 (4) lower", "seed 002 (24) lower", "seed 002 (6)",
                          "seed 002 (26)"}),
    ({"K0_minus": -1.98}, {"seed 002 (24) lower", "seed 002 (26)"}),  # −1.98 − ε < −2
    # (4) upper: 1/d = 1 rad/m; v_1 → 0 there, so every finite K_p⁺ also breaks (5) upper
    ({"K0_plus": 1.2, "Kp_plus": 30.0}, {"seed 002 (4) upper", "seed 002 (24) upper",
                                         "seed 002 (5) upper", "seed 002 (25) upper"}),
    # the leader outside its own constraint (10), (18)
    ({"omega0": 1.0}, {"seed 002 (10) curvature upper"}),
    ({"v0": 0.9}, {"seed 002 (18)"}),
])
def test_feasibility_fails_when_a_bound_is_tightened(change, failing):
    report = ConsoliniLeaderFollower([SMALL, SMALL], **change).feasibility()
    assert not report.ok
    assert {c.equation for c in report.failed} == failing
    assert "WARNING" in report.format()


# --- tables -------------------------------------------------------------------------------

def test_registry_and_strict_table():
    assert CONTROLLERS["s002_consolini"] is ConsoliniLeaderFollower
    ctrl = make_controller({"name": "s002_consolini", "M": 2.0}, None, None, [SMALL, SMALL])
    assert ctrl.p.M == 2.0 and ctrl.p.phi == PHI
    for table, field in [({"Mm": 1.0}, "controller.Mm"), ({"phi": 1.6}, "controller.phi"),
                         ({"d": 0.0}, "controller.d"), ({"V0": 0.5}, "controller.V0"),
                         ({"Kp_minus": 4.0}, "controller.Kp_minus"),
                         ({"stabilize": 1}, "controller.stabilize")]:
        with pytest.raises(ConfigError) as err:
            make_controller({"name": "s002_consolini", **table}, None, None, [SMALL, SMALL])
        assert err.value.field == field
    with pytest.raises(ConfigError) as err:
        make_controller({"name": "s002_consolini"}, None, None, [SMALL] * 3)
    assert err.value.field == "robots"


def test_time_varying_leader_from_a_leader_table():
    table = {"name": "s002_consolini", "leader": {
        "kind": "piecewise", "segments": [[3.0, 1.5, 0.4], [3.0, 1.2, -0.6], [1.0, 1.8, 0.5]],
        "after": "hold"}}
    ctrl = make_controller(table, None, None, [SMALL, SMALL])
    assert ctrl.leader_command(4.0) == (1.2, -0.6)
    assert ctrl.feasibility().ok, ctrl.feasibility().format()
    with pytest.raises(ConfigError):
        make_controller({**table, "v0": 1.0}, None, None, [SMALL, SMALL])
    # the default "stop" after the last segment breaks (18): v_0 = 0 < W_0
    stop = {**table, "leader": {**table["leader"], "after": "stop"}}
    report = make_controller(stop, None, None, [SMALL, SMALL]).feasibility()
    assert {c.equation for c in report.failed} == {"seed 002 (18)"}
    # and the loop follows the changing leader within the bounds
    sim = KinematicSimulator([RobotPlacement(SMALL, *R0), RobotPlacement(SMALL, *R1)], TAU)
    ctrl.reset(2, TAU)
    worst = 0.0
    for _ in range(1500):
        out = ctrl.compute(Observation(sim.time, sim.robot_poses(), sim.body_velocities()))
        assert 0 < out.cmd[1, 0] <= 4.0 and -2.0 <= out.info["curvature"][1] <= 3.0
        if sim.time > 8.0:
            worst = max(worst, out.info["E"][1])
        sim.step(out.cmd)
    assert worst < 0.05


def test_scenario_file_numbers():
    from formation_mj.pipeline.scenario import load_scenario
    s = load_scenario(ENV)
    assert s.backend == "kinematic" and s.n_robots == 2
    assert [(p.x, p.y, p.theta) for p in s.placements] == [R0, R1]
    ctrl = s.make_controller()
    assert ctrl.params() == {"v0": 1.5, "omega0": 0.4, "d": 1.0, "phi": PHI, "W0": 1.0, "V0": 2.0,
                             "K0_minus": -1.0, "K0_plus": 0.5, "V_p": 4.0, "Kp_minus": -2.0,
                             "Kp_plus": 3.0, "epsilon": 0.05, "M": 1.0}
    assert ctrl.feasibility().ok
