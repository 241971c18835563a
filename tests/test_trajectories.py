"""Reference trajectories: analytic derivatives, curvature, R_min and |v_sup| (seed 000)."""

import math

import numpy as np
import pytest

from formation_mj.control.trajectories import Circle, Ellipse, Trajectory, make_reference
from formation_mj.errors import ConfigError

TRAJECTORIES = [
    Ellipse((0.0, 0.0), (10.0, 6.0), 200.0),  # seed 000 Example 1
    Ellipse((0.0, 0.0), (10.0, 5.0), 360.0),  # Example 3
    Circle((0.0, 0.0), 10.0, 200.0),  # Example 2
    Ellipse((1.5, -2.0), (3.0, 7.0), 45.0, phase=0.7),  # b > a, offset centre, phase
]


@pytest.mark.parametrize("traj", TRAJECTORIES, ids=repr)
def test_derivatives_match_central_differences(traj):
    t = np.linspace(0.0, 2.0 * traj.period, 97)
    h = 1e-4 * traj.period
    fd_vel = (traj.position(t + h) - traj.position(t - h)) / (2 * h)
    fd_acc = (traj.velocity(t + h) - traj.velocity(t - h)) / (2 * h)
    scale_v = traj.speed_sup()
    np.testing.assert_allclose(traj.velocity(t), fd_vel, atol=1e-6 * scale_v)
    np.testing.assert_allclose(traj.acceleration(t), fd_acc, atol=1e-6 * scale_v * traj.rate)
    # and the position is the seed's parametrisation
    s = 2 * math.pi * t / traj.period + traj.phase
    np.testing.assert_allclose(traj.position(t)[:, 0], traj.center[0] + traj.a * np.cos(s), atol=1e-12)
    np.testing.assert_allclose(traj.position(t)[:, 1], traj.center[1] + traj.b * np.sin(s), atol=1e-12)


@pytest.mark.parametrize("traj", TRAJECTORIES, ids=repr)
def test_curvature_radius_matches_generic_formula_and_sampled_extremes(traj):
    t = np.linspace(0.0, traj.period, 200001)
    closed = traj.curvature_radius(t)
    generic = Trajectory.curvature_radius(traj, t)  # |(ẋ²+ẏ²)^1.5 / (ẋÿ − ẏẍ)|, seed 000 (16)
    np.testing.assert_allclose(closed, generic, rtol=1e-10)
    assert traj.min_curvature_radius() == pytest.approx(closed.min(), rel=1e-9)
    assert traj.speed_sup() == pytest.approx(traj.speed(t).max(), rel=1e-9)


def test_seed000_example_values():
    ex3 = Ellipse((0, 0), (10, 5), 360)
    assert ex3.min_curvature_radius() == pytest.approx(2.5, abs=1e-12)  # slides: R_min = 2.5 m
    assert ex3.speed_sup() == pytest.approx(math.pi / 18, abs=1e-12)  # π/18 m/s
    ex2 = Circle((0, 0), 10, 200)
    assert ex2.min_curvature_radius() == pytest.approx(10.0, abs=1e-12)
    assert ex2.speed_sup() == pytest.approx(math.pi / 10, abs=1e-12)  # π/10 m/s
    ex1 = Ellipse((0, 0), (10, 6), 200)
    assert ex1.min_curvature_radius() == pytest.approx(3.6, abs=1e-12)  # 6²/10
    assert ex1.speed_sup() == pytest.approx(math.pi / 10, abs=1e-12)
    # the slides' initial leader heading 1.57 is the reference's heading at t = 0
    assert float(ex2.heading(0.0)) == pytest.approx(math.pi / 2, abs=1e-12)
    assert float(ex3.heading(0.0)) == pytest.approx(math.pi / 2, abs=1e-12)


def test_shapes():
    traj = Ellipse((0, 0), (10, 6), 200)
    assert traj.position(3.0).shape == (2,)
    assert traj.velocity(np.zeros((3, 4))).shape == (3, 4, 2)
    assert traj.acceleration(np.zeros(5)).shape == (5, 2)
    assert traj.heading(np.zeros(5)).shape == (5,)
    # counter-clockwise at a constant angular rate
    np.testing.assert_allclose(traj.position(50.0), [0.0, 6.0], atol=1e-12)


def test_make_reference_builds_both_kinds():
    e = make_reference({"kind": "ellipse", "center": [1, 2], "semi_axes": [10.0, 6.0],
                        "period": 200.0, "phase": 0.5})
    assert isinstance(e, Ellipse) and (e.a, e.b, e.period, e.phase) == (10.0, 6.0, 200.0, 0.5)
    np.testing.assert_allclose(e.position(0.0), [1 + 10 * math.cos(0.5), 2 + 6 * math.sin(0.5)])
    c = make_reference({"kind": "circle", "radius": 10, "period": 200})
    assert isinstance(c, Circle) and c.radius == 10.0 and c.center.tolist() == [0.0, 0.0]


@pytest.mark.parametrize("table, field", [
    ({"kind": "ellipse", "semi_axes": [10, 6]}, "reference.period"),
    ({"kind": "ellipse", "semi_axes": [10, 6], "period": -1.0}, "reference.period"),
    ({"kind": "ellipse", "semi_axes": [10, 6], "period": 0.0}, "reference.period"),
    ({"kind": "ellipse", "semi_axes": [10, 6], "period": "200"}, "reference.period"),
    ({"kind": "ellipse", "semi_axes": [10, 6], "period": 200, "perid": 1}, "reference.perid"),
    ({"kind": "ellipse", "semi_axes": [10, -6], "period": 200}, "reference.semi_axes[1]"),
    ({"kind": "ellipse", "semi_axes": [10], "period": 200}, "reference.semi_axes"),
    ({"kind": "ellipse", "period": 200}, "reference.semi_axes"),
    ({"kind": "circle", "semi_axes": [10, 6], "period": 200}, "reference.semi_axes"),
    ({"kind": "circle", "radius": 0, "period": 200}, "reference.radius"),
    ({"kind": "circle", "radius": 10, "period": 200, "center": [0, float("nan")]}, "reference.center[1]"),
    ({"kind": "spiral", "radius": 10, "period": 200}, "reference.kind"),
    ({"radius": 10, "period": 200}, "reference.kind"),
])
def test_make_reference_rejects_bad_tables(table, field):
    with pytest.raises(ConfigError) as err:
        make_reference(table)
    assert err.value.field == field


def test_make_reference_names_the_allowed_kinds():
    with pytest.raises(ConfigError, match="ellipse, circle"):
        make_reference({"kind": "square", "period": 1.0})
