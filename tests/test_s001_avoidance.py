"""Seed 001 §4.4 / §5.2.3: PSD collision avoidance (4.20)-(4.21) on top of l–ψ, with the
hysteresis and the emergency stop (`formation_mj.control.controllers.s001_psd_avoid`).

The law with synthetic readings (the four situations, the returns, the bands, the stop), the
scenarios on the kinematic backend (minimum distances measured, then asserted with a margin),
and the wall scenario on MuJoCo with its rangefinders (slow).
"""

from __future__ import annotations

import copy
import itertools
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from formation_mj.control.controllers import CONTROLLERS, Observation, make_controller
from formation_mj.control.controllers.s001_lpsi import l_psi, lpsi_law
from formation_mj.control.controllers.s001_psd_avoid import PSDAvoidance, emergency_stop, switches
from formation_mj.control.leaders import make_leader
from formation_mj.errors import ConfigError
from formation_mj.physics.robots import ROBOTS
from formation_mj.pipeline.runner import run
from formation_mj.pipeline.scenario import scenario_from_dict

ENVS = Path(__file__).resolve().parent.parent / "envs"
BURGER = ROBOTS["burger"]
RADIUS = BURGER.body_radius            # 0.125 m
COLLISION = 2 * RADIUS                 # two body circles touch at this centre distance
FAR = 0.8                              # max range: nothing seen
EPS = dict(eps_front=0.2, eps_left=0.17, eps_right=0.17)


def _toml(name: str) -> dict:
    with open(ENVS / f"{name}.toml", "rb") as fh:
        return tomllib.load(fh)


def _run(data: dict, backend: str = "kinematic", **controller):
    data = copy.deepcopy(data)
    data["controller"].update(controller)
    result = run(scenario_from_dict(data), backend=backend, progress=False, verbose=False)
    assert result.ok, result.diverged
    return result.records


def _rect_distance(points: np.ndarray, ob: dict) -> np.ndarray:
    """Distance [m] from points [K, 2] to the rectangle of an [[obstacles]] box/wall table."""
    c, s = math.cos(ob["yaw"]), math.sin(ob["yaw"])
    rel = points - np.asarray(ob["position"], dtype=float)
    local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)
    out = np.maximum(np.abs(local) - np.asarray(ob["size"][:2], dtype=float), 0.0)
    return np.hypot(out[:, 0], out[:, 1])


def _wall_clearance(rec, data: dict) -> np.ndarray:
    """Per robot: the smallest distance [m] between its body circle and any wall of the run."""
    pose = rec["pose"]
    return np.array([min(_rect_distance(pose[:, i, :2], ob).min() for ob in data["obstacles"])
                     for i in range(pose.shape[1])]) - RADIUS


def _min_gap(rec, i: int, j: int) -> float:
    """The smallest centre distance [m] between robots i and j over the run."""
    return float(np.min(np.linalg.norm(rec["pose"][:, i, :2] - rec["pose"][:, j, :2], axis=1)))


# --- the law (4.21) with synthetic readings ---------------------------------------------------

def _printed(front, left, right, l_d, l0, psi_d, psi0, eps_front, eps_left, eps_right):
    """(4.21) transcribed as printed, with the two extraction repairs of the module docstring
    (the duplicated u2 row dropped, ψ^d > l^d_0 read as ψ^d > ψ^d_0)."""
    Lb, Rb, Fb = left < eps_left, right < eps_right, front < eps_front
    Lc, Rc, Fc = left > eps_left, right > eps_right, front > eps_front
    if (Lb and Rb) or Fb or (Lc and Rc and Fc and l_d < l0):
        u1 = 1
    elif (Lc or Rc) and Fc and l_d > l0:
        u1 = -1
    else:
        u1 = 0
    if (Lb and Rc) or (Lc and Rc and psi_d < psi0):
        u2 = 1
    elif (Lc and Rb) or (Lc and Rc and psi_d > psi0):
        u2 = -1
    else:
        u2 = 0
    return u1, u2


def test_the_four_situations_and_the_returns():
    l0, p0 = 0.4, math.radians(210.0)
    at = dict(l_d=l0, l_d0=l0, psi_d=p0, psi_d0=p0, **EPS)
    # 1: obstacle on the left only -> ψ^d grows (the follower moves right), l^d holds
    assert switches(FAR, 0.1, FAR, **at) == (0, 1)
    # 2: obstacle on the right only -> ψ^d decreases (the follower moves left)
    assert switches(FAR, FAR, 0.1, **at) == (0, -1)
    # 3: both sides blocked, front clear -> l^d grows, ψ^d holds
    assert switches(FAR, 0.1, 0.1, **at) == (1, 0)
    # 4: front blocked -> l^d grows (whatever the sides)
    assert switches(0.1, FAR, FAR, **at) == (1, 0)
    assert switches(0.1, 0.1, FAR, **at)[0] == 1
    # the hazard gone: back to the initial values
    away = dict(at, l_d=0.6, psi_d=p0 - 0.3)
    assert switches(FAR, FAR, FAR, **away) == (-1, 1)
    assert switches(FAR, FAR, FAR, **dict(at, l_d=0.3, psi_d=p0 + 0.3)) == (1, -1)
    # at the initial values nothing moves
    assert switches(FAR, FAR, FAR, **at) == (0, 0)
    # one side blocked: the angle avoids while the length returns (u1 = -1, printed "or")
    assert switches(FAR, FAR, 0.1, **away) == (-1, -1)


def test_with_zero_bands_the_law_is_the_printed_4_21():
    rng = np.random.default_rng(1)
    values = [0.05, 0.1699, 0.1701, 0.1999, 0.2001, 0.5, FAR]
    l0, p0 = 0.4, math.radians(150.0)
    n = 0
    for front, left, right in itertools.product(values, repeat=3):
        for l_d, psi_d in ((l0, p0), (0.5, p0), (0.3, p0), (l0, p0 + 0.2), (l0, p0 - 0.2),
                           tuple(rng.uniform([0.3, p0 - 0.5], [0.6, p0 + 0.5]))):
            args = (front, left, right, l_d, l0, psi_d, p0, 0.2, 0.17, 0.17)
            assert switches(*args, band_l=0.0, band_psi=0.0, hyst=0.0) == _printed(*args), args
            n += 1
    assert n == 7 ** 3 * 6


def test_hysteresis_bands():
    l0, p0 = 0.4, math.radians(180.0)
    # around the initial values: inside the band no return
    assert switches(FAR, FAR, FAR, l0 + 0.009, l0, p0 - 0.019, p0, **EPS, band_l=0.01,
                    band_psi=0.02) == (0, 0)
    assert switches(FAR, FAR, FAR, l0 + 0.011, l0, p0 - 0.021, p0, **EPS, band_l=0.01,
                    band_psi=0.02) == (-1, 1)
    # on the thresholds: between ε and ε + h_ε the desired values hold, above they return
    for above, expected in ((0.01, (0, 0)), (0.04, (-1, 1))):  # ε + 0.01 holds, ε + 0.04 is far
        front, right = EPS["eps_front"] + above, EPS["eps_right"] + above
        assert switches(front, FAR, right, 0.5, l0, p0 - 0.3, p0, **EPS, hyst=0.03) == expected
    # a return toward the right needs the RIGHT sensor far; the left one only not blocked
    assert switches(FAR, 0.18, FAR, l0, l0, p0 - 0.3, p0, **EPS, hyst=0.03) == (0, 1)
    assert switches(FAR, FAR, 0.18, l0, l0, p0 - 0.3, p0, **EPS, hyst=0.03) == (0, 0)


def test_emergency_stop_below_the_critical_distance():
    assert emergency_stop([0.119, FAR, FAR], 0.12, 0.07)
    assert not emergency_stop([0.121, FAR, FAR], 0.12, 0.07)
    assert emergency_stop([FAR, 0.069, FAR], 0.12, 0.07)
    assert emergency_stop([FAR, FAR, 0.069], 0.12, 0.07)
    assert not emergency_stop([FAR, 0.071, 0.071], 0.12, 0.07)


def _controller(**kw) -> PSDAvoidance:
    motion = make_leader({"kind": "line", "v": 0.1}).motion
    return PSDAvoidance([(1, 0, 0.5, math.pi)], {0: motion}, [BURGER, BURGER], **kw)


def _observation(t, ranges, poses=((0.0, 0.0, 0.0), (-0.55, 0.02, 0.05))):
    poses = np.array(poses, dtype=float)
    vels = np.array([[0.1, 0.0], [0.1, 0.0]])
    return Observation(t, poses, vels, {"ranges": np.array(ranges, dtype=float)})


def test_controller_stops_and_keeps_raising_l_d_while_stopped():
    ctrl = _controller()
    T = 0.05
    ctrl.reset(2, T, _observation(0.0, [[FAR] * 3, [FAR] * 3]))
    free = ctrl.compute(_observation(0.0, [[FAR] * 3, [FAR] * 3]))
    assert np.abs(free.cmd[1]).sum() > 1e-3 and free.info["stop"][1] == 0.0
    # front reading below d_crit_front = 0.12 m: (0, 0); l^d grows by k1 T per sample
    for k in range(5):
        out = ctrl.compute(_observation(0.05 * (k + 1), [[FAR] * 3, [0.11, FAR, FAR]]))
        np.testing.assert_array_equal(out.cmd[1], [0.0, 0.0])
        assert out.info["stop"][1] == 1.0 and out.info["u1"][1] == 1.0
        assert out.info["l_d"][1] == pytest.approx(0.5 + k * T * ctrl.p.k1, abs=1e-12)
    np.testing.assert_allclose(out.cmd[0], [0.1, 0.0])  # the leader drives on
    # between d_crit_front and ε_F: moving, l^d still growing; the command is the l–ψ law
    # with the raised l^d
    obs = _observation(0.3, [[FAR] * 3, [0.15, FAR, FAR]])
    out = ctrl.compute(obs)
    assert out.info["stop"][1] == 0.0
    l_d = 0.5 + 5 * T * ctrl.p.k1
    assert out.info["l_d"][1] == pytest.approx(l_d, abs=1e-12)
    l, psi = l_psi(obs.poses[0], obs.poses[1], ctrl.p.c)
    expected = lpsi_law(l, psi, 0.0 + psi - obs.poses[1, 2], 0.1, 0.0, l_d, math.pi,
                        ctrl.p.alpha1, ctrl.p.alpha2, ctrl.p.c)
    np.testing.assert_allclose(out.cmd[1], expected, atol=1e-12)
    # a side reading below d_crit_side = 0.07 m stops too; 0.08 m does not
    assert ctrl.compute(_observation(0.35, [[FAR] * 3, [FAR, 0.065, FAR]])).info["stop"][1] == 1.0
    assert ctrl.compute(_observation(0.4, [[FAR] * 3, [FAR, 0.08, FAR]])).info["stop"][1] == 0.0
    # reset forgets the desired values
    ctrl.reset(2, T, _observation(0.0, [[FAR] * 3, [FAR] * 3]))
    assert ctrl.desired(1) == (0.5, math.pi)


def test_desired_values_return_exactly_to_the_initial_ones():
    ctrl = _controller()
    ctrl.reset(2, 0.1, _observation(0.0, [[FAR] * 3, [FAR] * 3]))
    for k in range(30):  # obstacle on the right for 3 s: ψ^d decreases by k2 T per sample
        ctrl.compute(_observation(0.1 * k, [[FAR] * 3, [FAR, FAR, 0.1]]))
    assert ctrl.desired(1)[1] == pytest.approx(math.pi - 30 * 0.1 * ctrl.p.k2, abs=1e-12)
    for k in range(40):
        ctrl.compute(_observation(3.0 + 0.1 * k, [[FAR] * 3, [FAR] * 3]))
    assert ctrl.desired(1) == (0.5, math.pi)  # exactly, and it stays
    for k in range(20):
        out = ctrl.compute(_observation(7.0 + 0.1 * k, [[FAR] * 3, [FAR] * 3]))
        assert out.info["u2"][1] == 0.0 and out.info["psi_d"][1] == math.pi


def test_registry_table_and_missing_ranges():
    assert CONTROLLERS["s001_psd_avoid"] is PSDAvoidance and PSDAvoidance.needs_ranges
    table = copy.deepcopy(_toml("s001_avoid_robot")["controller"])
    robots = [BURGER] * 3
    ctrl = make_controller(table, None, None, robots)
    assert isinstance(ctrl, PSDAvoidance) and ctrl.p.d_crit_front == 0.12 and ctrl.p.k2 == 0.1
    assert set(PSDAvoidance.PARAMS) >= {"c", "alpha1", "alpha2", "k1", "k2", "eps_front",
                                        "eps_left", "eps_right", "eps_hyst", "d_crit_front",
                                        "d_crit_side", "band_l", "band_psi"}
    for key, value, field in (("bogus", 1.0, "controller"), ("d_crit_front", 0.2, "controller.d_crit_front"),
                              ("d_crit_side", 0.17, "controller.d_crit_side"),
                              ("eps_left", 0.9, "controller.eps_left"), ("k1", 0.0, "controller.k1"),
                              ("alpha1", -1.0, "controller.alpha1")):
        bad = dict(table, **{key: value})
        with pytest.raises(ConfigError) as err:
            make_controller(bad, None, None, robots)
        assert field in str(err.value), (key, str(err.value))
    report = ctrl.feasibility()
    assert report.ok and len(report.conditions) == 4 + 3
    ctrl.reset(3, 0.01, None)
    obs = Observation(0.0, np.zeros((3, 3)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="ranges"):
        ctrl.compute(obs)


# --- scenarios, kinematic backend -------------------------------------------------------------

@pytest.mark.slow
def test_wall_keeps_the_minimum_distance_and_the_formation_returns():
    data = _toml("s001_avoid_wall")
    rec = _run(data)
    clear = _wall_clearance(rec, data)
    # measured: leader 0.175 m (it passes 0.3 m from the wall), follower 1 0.434 m, follower 2
    # 0.083 m (nominally its body circle would cut the wall by 0.025 m)
    assert clear.min() > 0.06 and clear[2] == clear.min()
    assert _min_gap(rec, 1, 2) > COLLISION + 0.04          # measured 0.319 m
    assert not rec["info_stop"].any()
    psi_d = np.degrees(rec["info_psi_d"])
    assert psi_d[:, 2].min() < 190.0                        # measured 175.7°: it moved left
    assert psi_d[:, 1].min() < 140.0                        # measured 127.3°: follower 1 made room
    # after the wall: back to l^d_0, ψ^d_0 exactly, and the formation there
    np.testing.assert_array_equal(rec["info_l_d"][-1, 1:], [0.4, 0.4])
    np.testing.assert_allclose(psi_d[-1, 1:], [150.0, 210.0], atol=1e-9)
    late = rec["t"] > 65.0
    assert np.all(np.abs(rec["info_l"][late, 1:] - 0.4) < 0.005)
    assert np.all(np.abs(np.degrees(rec["info_psi"][late, 1:]) - [150.0, 210.0]) < 0.5)
    # without the avoidance (plain l–ψ) follower 2 drives into the wall
    plain = copy.deepcopy(data)
    plain["controller"] = {k: v for k, v in data["controller"].items()
                           if k in ("c", "alpha1", "alpha2", "leader", "pairs")}
    plain["controller"]["name"] = "s001_lpsi"
    assert _wall_clearance(_run(plain), data)[2] < -0.02      # measured -0.025 m


def test_wall_real_variant_5_4():
    data = _toml("s001_avoid_wall_real")
    rec = _run(data)
    clear = _wall_clearance(rec, data)
    assert clear[1] > 0.06                                  # measured 0.084 m (leader 0.075 m)
    psi_d = np.degrees(rec["info_psi_d"][:, 1])
    assert psi_d.min() < 165.0                              # measured 158.2°: the angle decreases
    assert psi_d[-1] == pytest.approx(180.0, abs=1e-9)      # ... and increases back to ψ^d_120
    assert not rec["info_stop"].any()


@pytest.mark.parametrize("name, l0, measured_gap", [("s001_avoid_robot", 0.5, 0.2837),
                                                    ("s001_avoid_robot_real", 0.3, 0.2808)])
def test_robot_followers_keep_apart_and_l_d_increases(name, l0, measured_gap):
    data = _toml(name)
    rec = _run(data)
    gap = _min_gap(rec, 1, 2)
    assert gap > COLLISION + 0.025 and gap == pytest.approx(measured_gap, abs=0.01)
    l_d = rec["info_l_d"]
    assert np.all(l_d[:, 1] == l0)                          # the first follower keeps its place
    assert l_d[-1, 2] > l0 + 0.3 and l_d[:, 2].max() > l0 + 0.45   # measured +0.38 / +0.50 m
    # the emergency stop acts at the beginning only (§5.2.3: "necessary at the beginning")
    stopped = rec["t"][rec["info_stop"][:, 2] > 0]
    assert stopped.size > 0 and stopped.max() < 5.0
    # the steady second follower: front reading between ε_F and ε_F + h_ε
    front_gap = rec["pose"][-1, 1, 0] - rec["pose"][-1, 2, 0]
    front_reading = front_gap - 0.04 - RADIUS    # the front ray hits its body circle
    assert 0.2 <= front_reading <= 0.23 + 1e-3
    # the avoidance alone, without the stop, does not prevent the collision
    no_stop = _run(data, d_crit_front=0.001)
    assert _min_gap(no_stop, 1, 2) < COLLISION              # measured 0.183 / 0.203 m


# --- MuJoCo with its rangefinders -------------------------------------------------------------

@pytest.mark.slow
def test_wall_on_mujoco_keeps_the_minimum_distance():
    data = _toml("s001_avoid_wall")
    rec = _run(data, backend="mujoco")
    clear = _wall_clearance(rec, data)
    assert clear.min() > 0.045 and clear[2] == clear.min()  # measured 0.059 m
    assert not rec["info_stop"].any()
    assert np.degrees(rec["info_psi_d"][:, 2]).min() < 190.0
    np.testing.assert_array_equal(rec["info_l_d"][-1, 1:], [0.4, 0.4])
    np.testing.assert_allclose(np.degrees(rec["info_psi_d"][-1, 1:]), [150.0, 210.0], atol=1e-9)
