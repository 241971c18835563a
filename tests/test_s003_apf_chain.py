"""Seed 003: the APF leader–follower chain (`formation_mj.control.controllers.s003_apf_chain`).

The equations with synthetic inputs (APF (2)-(3), the frame change (11), (14), Assumptions 2
and 4), then the paper's claims computed from runs of envs/s003_ex1_polynomial.toml and
envs/s003_ex2_circle.toml on the kinematic backend (numbers measured, asserted with a margin).
"""

from __future__ import annotations

import copy
import itertools
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from formation_mj.control.controllers import CONTROLLERS, Observation
from formation_mj.control.controllers.s003_apf_chain import (
    APFChain,
    apf_B,
    apf_dV_dl,
    apf_gradient,
    apf_V,
    chain_law,
    make_virtual_leader,
    minimum_speed,
    wheel_limited,
)
from formation_mj.errors import ConfigError
from formation_mj.pipeline.runner import run
from formation_mj.pipeline.scenario import load_scenario, scenario_from_dict

ENVS = Path(__file__).resolve().parent.parent / "envs"
R_SMALL, R_BIG = 0.2, 0.6
LIMIT = 16.0


def _toml(name: str) -> dict:
    with open(ENVS / f"{name}.toml", "rb") as fh:
        return tomllib.load(fh)


_CACHE: dict = {}


def _records(name: str, backend: str = "kinematic", effects: dict | None = None, seed: int = 0,
             **controller):
    key = (name, backend, repr(effects), seed, tuple(sorted(controller.items())))
    if key not in _CACHE:
        data = copy.deepcopy(_toml(name))
        data["controller"].update(controller)
        data["seed"] = seed
        if effects is not None:
            data["effects"] = effects
        result = run(scenario_from_dict(data), backend=backend, progress=False, verbose=False)
        assert result.ok and not result.metrics["collisions"]
        _CACHE[key] = result.records
    return _CACHE[key]


def _commanded_wheels(rec) -> np.ndarray:
    """[T, N, 2] |wheel speeds| [rad/s] the commands ask for (MTracker r = 25 mm, b = 145 mm)."""
    v, w = rec["cmd"][..., 0], rec["cmd"][..., 1]
    return np.abs(np.stack([v - w * 0.145 / 2, v + w * 0.145 / 2], axis=-1)) / 0.025


def _pair_distances(rec) -> np.ndarray:
    P = rec["pose"][:, :, :2]
    n = P.shape[1]
    return np.stack([np.linalg.norm(P[:, i] - P[:, j], axis=1)
                     for i, j in itertools.combinations(range(n), 2)], axis=1)  # [T, pairs]


def _episodes(flag: np.ndarray) -> int:
    flag = np.asarray(flag, dtype=bool).astype(int)
    return int(np.sum(np.diff(np.concatenate([[0], flag])) == 1))


def _error(rec) -> np.ndarray:
    return np.linalg.norm(rec["target"] - rec["pose"][:, :, :2], axis=2)


# --- the equations ------------------------------------------------------------------------

def test_apf_2_3_shape_and_gradient():
    assert apf_B(R_SMALL, R_SMALL, R_BIG) == 1.0          # V -> inf at r_bar, (4)
    assert apf_V(R_SMALL, R_SMALL, R_BIG) == math.inf
    assert apf_B(R_BIG, R_SMALL, R_BIG) == 0.0 and apf_B(0.1, R_SMALL, R_BIG) == 0.0
    ls = np.linspace(0.201, 0.599, 200)
    B = np.array([apf_B(l, R_SMALL, R_BIG) for l in ls])
    assert np.all((B > 0) & (B < 1)) and np.all(np.diff(B) < 0)   # range <0, 1>, decreasing
    assert apf_B(0.5999, R_SMALL, R_BIG) < 1e-100                  # vanishes at R_bar
    for l in (0.25, 0.35, 0.5, 0.58):                              # dV/dl by finite differences
        h = 1e-7
        fd = (apf_V(l + h, R_SMALL, R_BIG) - apf_V(l - h, R_SMALL, R_BIG)) / (2 * h)
        assert apf_dV_dl(l, R_SMALL, R_BIG) == pytest.approx(fd, rel=1e-5)
        assert apf_dV_dl(l, R_SMALL, R_BIG) < 0
    # gradient wrt x_i points towards the other robot (V grows as they approach)
    xy = np.array([[0.0, 0.0], [0.4, 0.0], [5.0, 5.0]])
    gx, gy, a = apf_gradient(0, xy, R_SMALL, R_BIG)
    assert gx > 0 and gy == 0.0 and a == pytest.approx(abs(apf_dV_dl(0.4, R_SMALL, R_BIG)))


def test_11_13_equal_the_rotated_correction_variables_9_10():
    rng = np.random.default_rng(3)
    for _ in range(50):
        pred, own = rng.normal(size=3), rng.normal(size=3)
        d, grad = rng.normal(size=2), rng.normal(size=2)
        v, w, terms = chain_law(pred, own, d, 0.3, 0.1, grad, 0.25, 1.0, 1.0)
        P = np.array([pred[0] - own[0] - d[0] - grad[0], pred[1] - own[1] - d[1] - grad[1]])  # (9)
        c, s = math.cos(own[2]), math.sin(own[2])
        E = np.array([[c, s], [-s, c]]) @ P                                              # (10)
        np.testing.assert_allclose([terms["E_x"], terms["E_y"]], E, atol=1e-12)
        eth = math.remainder(pred[2] - own[2], 2 * math.pi)
        assert v == pytest.approx(0.3 * math.cos(eth) + 0.25 * E[0])                    # (14)
        assert w == pytest.approx(0.1 + 1.0 * E[1] + 1.0 * eth)


def test_sgn_15_and_the_deadlock_rule():
    pred, own, d, g = (1.0, 1.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0), (0.0, 0.0)
    _, w_fwd, _ = chain_law(pred, own, d, 0.2, 0.0, g, 0.25, 1.0, 1.0)
    _, w_back, _ = chain_law(pred, own, d, -0.2, 0.0, g, 0.25, 1.0, 1.0)
    _, w_zero, _ = chain_law(pred, own, d, 0.0, 0.0, g, 0.25, 1.0, 1.0)
    assert w_fwd == pytest.approx(1.0) and w_back == pytest.approx(-1.0)
    assert w_zero == pytest.approx(1.0)  # v_{i-1} replaced by 0: k2 E_iy kept


def test_assumption_4_and_the_wheel_limit():
    assert minimum_speed(0.001, 0.005) == (0.005, True)
    assert minimum_speed(-0.001, 0.005) == (-0.005, True)
    assert minimum_speed(0.0, 0.005) == (0.005, True)          # S(0) = +1, (16)
    assert minimum_speed(0.01, 0.005) == (0.01, False)
    v, w, demand = wheel_limited(0.5, 0.0, 0.025, 0.145, 16.0)
    assert demand == pytest.approx(20.0) and v == pytest.approx(0.4) and w == 0.0
    assert wheel_limited(0.1, 0.2, 0.025, 0.145, 16.0)[:2] == (0.1, 0.2)


def _chain(**kw) -> APFChain:
    leader = make_virtual_leader({"kind": "ellipse", "A": 0.5, "B": 0.5, "omega": 0.4})
    return APFChain(leader, **kw)


def test_assumption_2_freeze_holds_and_refreshes_every_t_u():
    ctrl = _chain(t_u=1.0)
    dt = 0.1
    # R1 far away; R2 inside R3's region (0.5 m < R_bar)
    poses = np.array([[3.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.5, 0.0]])
    vel = np.array([[0.2, 0.1], [0.0, 0.0], [0.0, 0.0]])
    ctrl.reset(3, dt, Observation(0.0, poses, vel))
    for k in range(25):
        p = poses.copy()
        p[0, 0] = 3.0 + 0.02 * k                      # the predecessor moves on
        out = ctrl.compute(Observation(k * dt, p, vel))
        assert out.info["freeze"][1] == 1.0 and out.info["freeze"][0] == 0.0
        # v_{i-1} = w_{i-1} = 0 and the held desired x: E_x only changes at refreshes
        Ex = out.info["e_x"][1]
        held = 3.0 + 0.02 * (10 * (k // 10)) - 1.0   # refreshed at t = 0, 1, 2 s
        assert Ex == pytest.approx(held, abs=1e-9), k
        np.testing.assert_allclose(out.target[1], [p[0, 0] - 1.0, 0.0])  # target is live
    # leaving the region: live at once
    p = poses.copy()
    p[2] = [0.0, 2.0, 0.0]
    p[0, 0] = 4.0
    out = ctrl.compute(Observation(2.5, p, vel))
    assert out.info["freeze"][1] == 0.0 and out.info["e_x"][1] == pytest.approx(3.0)


def test_followers_listen_to_their_predecessor_only():
    ctrl = _chain()
    assert [ctrl.leaders_of(i) for i in range(4)] == [(), (0,), (1,), (2,)]


def test_feasibility_report_and_checks():
    s = load_scenario(ENVS / "s003_ex2_circle.toml")
    ctrl = s.make_controller()
    assert ctrl.feasibility().ok
    names = [c.equation for c in ctrl.feasibility().conditions]
    assert "seed 003 Assumption 1" in names and "seed 003 sec. 3 R_bar" in names
    ctrl.reset(4, 0.1, None)
    rep = ctrl.feasibility()
    assert rep["seed 003 Assumption 1"].lhs == pytest.approx(1.0)
    assert rep["seed 003 Assumption 2 t_u"].holds
    tight = APFChain(ctrl.leader, s.robots, d_x=0.5)
    tight.reset(4, 0.1, None)
    assert not tight.feasibility()["seed 003 Assumption 1"].holds  # 0.5 m < R_bar
    table = dict(s.controller_table, R_bar=0.2)
    with pytest.raises(ConfigError) as info:
        CONTROLLERS["s003_apf_chain"].from_table(table, None, None, s.robots)
    assert info.value.field == "controller.R_bar"
    with pytest.raises(ConfigError) as info:
        CONTROLLERS["s003_apf_chain"].from_table(dict(s.controller_table, leader={"kind": "x"}),
                                                 None, None, s.robots)
    assert info.value.field == "controller.leader.kind"


def test_virtual_leaders_19_and_22():
    circle = make_virtual_leader({"kind": "ellipse", "A": 0.5, "B": 0.5, "omega": 0.4})
    x, y, th, v, w = circle.state(0.0)
    assert (x, y) == pytest.approx((0.5, 0.0)) and th == pytest.approx(math.pi / 2)
    assert v == pytest.approx(0.2) and w == pytest.approx(0.4)
    s = load_scenario(ENVS / "s003_ex1_polynomial.toml")
    poly = s.make_controller().leader
    a = [-0.0019, 0.0492, -0.4806, 2.1653, -4.2752, 2.6646, -0.0005]
    for t in (0.0, 7.0, 20.0):
        tau = 0.1 * t
        y = sum(ak * tau ** (6 - k) for k, ak in enumerate(a))
        assert poly.state(t)[1] == pytest.approx(y)
    # the laboratory: R0 stays within 8 x 3 m, below the 0.4 m/s the wheels allow
    ys = [poly.state(t)[1] for t in np.linspace(0, 27, 271)]
    assert max(ys) - min(ys) < 1.3 and poly.speed_sup(27.0) < 0.32


# --- the paper's claims from runs ------------------------------------------------------------

def test_ex2_circle_no_avoidance_transient_about_10_s():
    """Seed 003 sec. 5.2.2 / Fig. 7: no freeze, no Assumption 4, no avoidance at all, every pair
    beyond R_bar, transient over after about 10 s, wheels at their limit in the transient."""
    rec = _records("s003_ex2_circle")
    t = rec["t"]
    for key in ("info_freeze", "info_assumption4", "info_avoidance"):
        assert np.all(rec[key] == 0.0), key
    assert _pair_distances(rec).min() > R_BIG + 0.25            # measured 0.895 m
    err = _error(rec)
    # transient end: every robot within 0.15 m of its place for good (measured 8.3-9.9 s)
    ends = [t[np.nonzero(err[:, i] > 0.15)[0][-1] + 1] for i in range(4)]
    assert all(6.0 < e < 13.0 for e in ends), ends
    assert err[t > 30.0].max() < 5e-3                         # errors close to zero
    wheels = np.abs(rec["wheel_speed"]).max(axis=2)
    assert wheels[t < 5.0].max() == pytest.approx(LIMIT, abs=1e-6)   # limit in the transient
    assert wheels[t > 15.0].max() < LIMIT - 4
    # the formation's offsets preserved: consecutive robots 1 m apart at the end
    P = rec["pose"][-1, :, :2]
    np.testing.assert_allclose(np.linalg.norm(np.diff(P, axis=0), axis=1), 1.0, atol=5e-3)


def test_ex1_polynomial_freeze_assumption4_and_no_collision():
    """Seed 003 sec. 5.2.1 / Fig. 6: the freeze is active in the transient, Assumption 4 fires
    briefly, no pair closer than r_bar (the paper: none closer than 0.5 m), the errors converge
    close to zero, the wheels reach their limit; freeze and avoidance only below R_bar."""
    rec = _records("s003_ex1_polynomial")
    t = rec["t"]
    dist = _pair_distances(rec)
    assert dist[0].min() > R_BIG                               # started outside every region
    assert R_SMALL < dist.min() < R_BIG                         # measured 0.542 m
    assert dist.min() > 0.5
    freeze = rec["info_freeze"].max(axis=1) > 0
    assert freeze.any() and t[freeze].max() < 10.0             # measured 1.9-6.7 s
    q = rec["info_assumption4"].max(axis=1) > 0
    assert 1 <= _episodes(q) <= 5 and q.sum() * 0.1 <= 1.0      # measured 4 episodes, 0.6 s
    # freeze and avoidance signals only when the robot has a neighbour closer than R_bar
    near = rec["info_dmin"] < R_BIG
    assert np.array_equal(rec["info_freeze"] > 0, near)
    assert np.all(rec["info_avoidance"][~near] == 0.0) and np.all(rec["info_avoidance"][near] > 0)
    err = _error(rec)
    assert err[t > 22.0].max() < 0.03                          # measured 0.015 m
    assert np.abs(rec["wheel_speed"]).max() == pytest.approx(LIMIT, abs=1e-6)
    assert rec["info_wheel_demand"].max() > LIMIT


def test_ex1_without_the_apf_the_freeze_is_gone():
    """The same start with avoidance = false: no freeze, no avoidance term. (Measured: the
    plain chain keeps 0.566 m here, the APF run 0.542 m: the freeze, which stops the
    followers' feed-forward, is what lets the pair close in during EX1's transient.)"""
    rec = _records("s003_ex1_polynomial", avoidance=False)
    assert np.all(rec["info_freeze"] == 0) and np.all(rec["info_avoidance"] == 0)
    assert _pair_distances(rec).min() > 0.5


def _collisions(name: str, backend: str = "kinematic", **controller):
    data = copy.deepcopy(_toml(name))
    data["controller"].update(controller)
    result = run(scenario_from_dict(data), backend=backend, progress=False, verbose=False)
    assert result.ok
    return result.records, result.metrics["collisions"]


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_crossing_collides_without_the_apf_only(backend):
    """envs/s003_crossing.toml: R2 must pass R1. With the APF no pair comes within r_bar and
    nothing touches (measured min 0.481 m kinematic, 0.504 m MuJoCo); without it they collide
    (kinematic: 0.038 m between centres; MuJoCo: contact 4.6-8.7 s at 0.160 m)."""
    rec, hits = _collisions("s003_crossing", backend)
    assert not hits
    assert R_SMALL < _pair_distances(rec).min() < R_BIG
    assert (rec["info_freeze"].max(axis=1) > 0).any()
    assert _error(rec)[-1].max() < 0.08                        # measured 0.051 m (R1)
    rec, hits = _collisions("s003_crossing", backend, avoidance=False)
    assert hits and hits[0]["robots"] == [0, 1]
    assert _pair_distances(rec).min() < R_SMALL


# --- the same experiments on contact physics -------------------------------------------------

def test_ex2_on_mujoco_keeps_the_paper_claims():
    """EX2 on four MuJoCo MTrackers: still no freeze, no Assumption 4, no avoidance, every pair
    beyond R_bar (measured 0.896 m), transient over in 7.5-10.7 s, errors close to zero, the
    commanded wheels at the 16 rad/s limit in the transient. The measured wheel speeds
    overshoot the limit (17.2 rad/s): the motors' speed loop, which the ideal twin lacks."""
    rec = _records("s003_ex2_circle", "mujoco")
    t = rec["t"]
    for key in ("info_freeze", "info_assumption4", "info_avoidance"):
        assert np.all(rec[key] == 0.0), key
    assert _pair_distances(rec).min() > R_BIG + 0.25
    err = _error(rec)
    ends = [t[np.nonzero(err[:, i] > 0.15)[0][-1] + 1] for i in range(4)]
    assert all(6.0 < e < 13.0 for e in ends), ends
    assert err[t > 30.0].max() < 0.01                          # measured 5.4 mm
    commanded = _commanded_wheels(rec)
    assert commanded[t < 5.0].max() == pytest.approx(LIMIT, abs=1e-6)
    measured = np.abs(rec["wheel_speed"])
    assert LIMIT - 1.0 < measured[t < 5.0].max() < LIMIT * 1.15
    assert measured[t > 15.0].max() < LIMIT - 4


def test_ex1_on_mujoco_keeps_the_paper_claims():
    """EX1 on MuJoCo: the freeze in the transient (measured 2.0-6.7 s), Assumption 4 briefly (3
    bursts, 7 steps), no pair closer than 0.5 m (0.542 m), nothing touches, errors below
    3 cm after 22 s (1.5 cm), the commanded wheels at their limit."""
    rec = _records("s003_ex1_polynomial", "mujoco")
    t = rec["t"]
    dist = _pair_distances(rec)
    assert dist[0].min() > R_BIG and 0.5 < dist.min() < R_BIG
    freeze = rec["info_freeze"].max(axis=1) > 0
    assert freeze.any() and t[freeze].max() < 10.0
    q = rec["info_assumption4"].max(axis=1) > 0
    assert 1 <= _episodes(q) <= 5 and q.sum() * 0.1 <= 1.0
    near = rec["info_dmin"] < R_BIG
    assert np.array_equal(rec["info_freeze"] > 0, near)
    assert _error(rec)[t > 22.0].max() < 0.03
    assert _commanded_wheels(rec).max() == pytest.approx(LIMIT, abs=1e-6)
    assert rec["info_wheel_demand"].max() > LIMIT


# --- the seed 001 channel on the chain ----------------------------------------------------------

@pytest.mark.parametrize("effects, late_rms", [
    ({"message_delay": 0.3}, 0.003),       # measured 1.2 mm
    ({"message_delay": 1.0}, 0.005),       # 2.2 mm
    ({"message_loss": 0.6}, 0.003),        # 0.8 mm
    ({"message_delay": 0.3, "message_loss": 0.3}, 0.003),
])
def test_ex2_tolerates_late_and_lost_velocities(effects, late_rms):
    """Each robot takes its predecessor's position from the localization and only (v, ω)
    from messages (seed 003 sec. 5.1), so a delayed or lost message costs only stale
    feed-forward (a lost one holds the follower's previous command, seed 001 sec. 4.2.2):
    EX2 still converges (ideal: late RMS 0.9 mm) and no pair enters R_bar."""
    ideal = _records("s003_ex2_circle")
    rec = _records("s003_ex2_circle", effects=effects)
    t = rec["t"]
    err = _error(rec)[t > 30.0]
    assert np.sqrt(np.mean(err ** 2)) < late_rms
    assert not np.array_equal(rec["cmd"], ideal["cmd"])         # the channel acted
    assert _pair_distances(rec).min() > R_BIG


def test_ex2_breaks_when_nine_messages_in_ten_are_lost():
    """At 90 % loss the followers hold stale commands for seconds: seed 0 ends 0.75 m off its
    place (late RMS 0.26 m), seed 1 lets a pair into R_bar (0.263 m) and freezes."""
    worst = []
    for seed in (0, 1):
        rec = _records("s003_ex2_circle", effects={"message_loss": 0.9}, seed=seed)
        err = _error(rec)[rec["t"] > 30.0]
        worst.append((float(np.sqrt(np.mean(err ** 2))), float(_pair_distances(rec).min()),
                      bool((rec["info_freeze"] > 0).any())))
    assert worst[0][0] > 0.1                                     # measured 0.263 m
    assert worst[1][1] < R_BIG and worst[1][2]                    # measured 0.263 m, frozen
