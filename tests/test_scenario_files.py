"""The shipped scenario files carry the seeds' numbers, and the loader is strict."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from formation_mj.control.controllers.base import Observation
from formation_mj.errors import ConfigError
from formation_mj.pipeline.scenario import load_scenario, scenario_from_dict

ENVS = Path(__file__).resolve().parent.parent / "envs"
TABLE1 = {"name": "s000_saturated_tracking", "v_max": 0.52, "omega_max": 11.5, "eta_v": 10.0,
          "eta_omega": 10.0, "Omega_max": 7.9, "epsilon_theta": 0.1}


def _poses(s):
    return np.array([[p.x, p.y, p.theta] for p in s.placements])


def test_ex1_numbers():
    s = load_scenario(ENVS / "s000_ex1_ellipse.toml")
    assert (s.duration, s.control_dt, s.backend, s.n_steps) == (200.0, 0.01, "kinematic", 20000)
    assert [r.name for r in s.robots] == ["s000_small"]
    np.testing.assert_array_equal(_poses(s), [[0.0, -1.0, 0.5]])
    assert dict(s.controller_table) == TABLE1
    assert s.formation is None and s.payload is None
    np.testing.assert_allclose(s.reference.position(50.0), [0.0, 6.0], atol=1e-12)
    assert s.reference.speed_sup() == pytest.approx(2 * math.pi * 10 / 200)


def test_ex2_numbers():
    s = load_scenario(ENVS / "s000_ex2_pentagon.toml")
    np.testing.assert_array_equal(_poses(s).T, [[2, 2, 0, 0, 4], [0, 2, 4, -4, 0],
                                                [1, -0.5, 0, -1, 0]])
    np.testing.assert_allclose(s.formation.angles, 2 * np.pi * np.arange(5) / 5, atol=1e-15)
    assert s.formation.radius == 2.0
    np.testing.assert_array_equal(s.formation.leader_pose, [10.0, 0.0, 1.57])
    assert s.reference.min_curvature_radius() == pytest.approx(10.0)
    assert s.reference.speed_sup() == pytest.approx(math.pi / 10)
    assert dict(s.controller_table) == TABLE1


def test_ex3_numbers():
    s = load_scenario(ENVS / "s000_ex3_square.toml")
    assert s.duration == 360.0
    np.testing.assert_array_equal(_poses(s).T, [[1, 1, 1, 0], [0, 1, -1, -0.5], [1, -1, 0, -1]])
    np.testing.assert_allclose(s.formation.angles, np.pi / 2 * np.arange(4), atol=1e-15)
    assert s.formation.radius == 4.0
    assert s.reference.min_curvature_radius() == pytest.approx(2.5)
    assert s.reference.speed_sup() == pytest.approx(math.pi / 18)
    report = s.make_controller().feasibility()
    assert not report["seed 000 (16)"].holds  # R_f = 4 > R_min = 2.5 on purpose


def test_transport_robots_start_at_their_slots_under_the_box():
    s = load_scenario(ENVS / "transport_pentagon.toml")
    assert s.backend == "mujoco" and s.control_dt == 0.02 and s.n_robots == 5
    assert all(r.name == "burger" for r in s.robots)
    assert s.payload.size == (0.6, 0.6, 0.1) and s.payload.carriers == (0, 1, 2, 3, 4)
    assert s.conditions.payload_mass == 3.0
    # control_dt is a whole multiple of the wheel-speed loop period
    ratio = s.control_dt / s.conditions.speed_loop_period
    assert abs(ratio - round(ratio)) < 1e-9
    ctrl = s.make_controller()
    poses = _poses(s)
    ctrl.reset(5, s.control_dt, Observation(0.0, poses, np.zeros((5, 2))))
    out = ctrl.compute(Observation(0.0, poses, np.zeros((5, 2))))
    # Every robot starts at its place shifted back by the same lag, the equilibrium distance
    # D* = v/(eta_v (v_max - v)) of seed 000 (13) at the reference speed (within 2 cm): the
    # formation's shape is exact, so the box rests on all plates, and no D starts at 0.
    shift = out.target - poses[:, :2]
    np.testing.assert_allclose(shift, shift[:1].repeat(5, axis=0), atol=1e-9)
    v_ref = s.reference.speed_sup()
    params = ctrl.params()
    lag = v_ref / (params["eta_v"] * (params["v_max"] - v_ref))
    assert np.linalg.norm(shift[0]) == pytest.approx(lag, abs=0.02)
    assert ctrl.feasibility().ok
    # the plates sit under the 0.6 m box; neighbours keep >= 0.25 m between centres
    centre = poses[:, :2].mean(axis=0)
    assert np.all(np.abs(poses[:, :2] - centre) + 0.0 < 0.3)
    gaps = [np.linalg.norm(poses[i, :2] - poses[j, :2]) for i in range(5) for j in range(i)]
    assert min(gaps) >= 0.25
    # every condition holds, the wheel-speed one included; |v_sup| far below the motor's 0.197
    assert s.reference.speed_sup() * (1 + 0.25 / s.reference.min_curvature_radius()) < 0.15


def test_make_controller_is_fresh_each_time():
    s = load_scenario(ENVS / "s000_ex1_ellipse.toml")
    a, b = s.make_controller(), s.make_controller()
    assert a is not b
    obs = Observation(0.0, np.array([[0.0, -1.0, 0.5]]), np.zeros((1, 2)))
    a.reset(1, 0.01, obs)
    for k in range(20):  # give a some memory (previous θ_d)
        a.compute(Observation(0.01 * k, obs.poses, obs.velocities))
    b.reset(1, 0.01, obs)
    c = s.make_controller()
    c.reset(1, 0.01, obs)
    np.testing.assert_array_equal(b.compute(obs).cmd, c.compute(obs).cmd)


def _base() -> dict:
    return {"name": "t", "duration": 1.0, "control_dt": 0.01,
            "robots": [{"type": "s000_small", "pose": [0.0, 0.0, 0.0]},
                       {"type": "s000_small", "pose": [1.0, 0.0, 0.0]}],
            "reference": {"kind": "circle", "radius": 5.0, "period": 100.0},
            "controller": dict(TABLE1)}


@pytest.mark.parametrize("change, field", [
    (lambda d: d.pop("duration"), "duration"),
    (lambda d: d.update(seed=-1), "seed"),
    (lambda d: d.update(seed=1.5), "seed"),
    (lambda d: d.update(name="a b/c"), "name"),
    (lambda d: d.update(backend="bullet"), "backend"),
    (lambda d: d.update(control_dt=2.0), "control_dt"),
    (lambda d: d.update(robots=[]), "robots"),
    (lambda d: d.update(robots={"type": "burger"}), "robots"),
    (lambda d: d["robots"][1].pop("pose"), "robots[1].pose"),
    (lambda d: d["robots"][1].update(pose=[0, 0, "x"]), "robots[1].pose[2]"),
    (lambda d: d.update(payload={"size": [0.6, 0.6, 0.0]}), "payload.size[2]"),
    (lambda d: d.update(payload={"size": [0.6, 0.6, 0.1], "carriers": [0, 2]}),
     "payload.carriers[1]"),
    (lambda d: d.update(payload={"size": [0.6, 0.6, 0.1], "carriers": [0, 0]}),
     "payload.carriers"),
    (lambda d: d.update(payload={"size": [0.6, 0.6, 0.1], "mass": 3}), "payload.mass"),
    (lambda d: d.update(obstacles=[{"kind": "sphere", "size": [1.0]}]), "obstacles[0].kind"),
    (lambda d: d.update(obstacles=[{"kind": "cylinder", "size": [1.0, 1.0, 1.0]}]),
     "obstacles[0].size"),
    (lambda d: d.update(conditions={"cone": "round"}), "conditions.cone"),
    (lambda d: d.update(conditions=3), "conditions"),
    (lambda d: d.update(formation={"kind": "circular", "radius": 1.0, "angles": [0.0]}),
     "formation.angles"),
    (lambda d: d["reference"].update(period=0.0), "reference.period"),
    (lambda d: d["controller"].update(eta_v=-1.0), "controller.eta_v"),
    # on mujoco: control_dt must be a multiple of the physics step (the wheel-speed loop in
    # the physics) or of the 100 Hz loop (speed_loop = "discrete"); robots must not overlap
    (lambda d: d.update(backend="mujoco", control_dt=0.0125), "control_dt"),
    (lambda d: d.update(backend="mujoco", control_dt=0.005, conditions={"speed_loop": "discrete"}),
     "control_dt"),
    (lambda d: (d.update(backend="mujoco"), d["robots"][1].update(pose=[0.05, 0.0, 0.0])),
     "robots[1].pose"),
])
def test_invalid_values_name_their_field(change, field):
    data = _base()
    scenario_from_dict(data, source="ok.toml")  # the base is valid
    change(data)
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(data, source="x.toml")
    assert info.value.field == field
    assert info.value.source == "x.toml"
    assert str(info.value).startswith(f"x.toml: {field}: ")


def test_check_backend_for_an_override():
    """A kinematic scenario run with --backend mujoco is checked for the mujoco rules."""
    data = _base()
    data["control_dt"] = 0.0125
    s = scenario_from_dict(data, source="k.toml")  # fine on kinematic
    s.check_backend("kinematic")
    with pytest.raises(ConfigError, match=r"^k.toml: control_dt: 0.0125 s must be a whole"):
        s.check_backend("mujoco")
