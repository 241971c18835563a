"""Polygonal obstacles (convex and not) on both backends: validation with the field named,
the convex decomposition MuJoCo needs, collisions where the outline is, range sensors, line
of sight, the start check and the xy plot."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest

from formation_mj.errors import ConfigError
from formation_mj.physics import make_simulator
from formation_mj.physics.polygons import (
    check_polygon,
    convex_pieces,
    disc_polygon_gap,
    is_convex,
    point_in_polygon,
    signed_area,
)
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.scene import OBSTACLE_GROUP, build_scene
from formation_mj.physics.world import Obstacle, RobotPlacement, check_obstacle
from formation_mj.pipeline.scenario import scenario_from_dict

REPO = Path(__file__).resolve().parent.parent
BURGER = ROBOTS["burger"]
# A U open towards -x: outer 0.6 m deep, 1 m wide; its notch 0.4 m deep, 0.5 m wide (a
# Burger, body radius 0.125 m, fits in). Its convex hull would close the notch.
U = ((0.0, -0.5), (0.6, -0.5), (0.6, 0.5), (0.0, 0.5), (0.0, 0.25), (0.4, 0.25), (0.4, -0.25),
     (0.0, -0.25))
# A convex hexagon with a flat face on x = 0 (in its frame) between y = ±0.3.
HEX = ((0.0, -0.3), (0.3, -0.45), (0.6, -0.3), (0.6, 0.3), (0.3, 0.45), (0.0, 0.3))
L_SHAPE = ((0.0, 0.0), (1.0, 0.0), (1.0, 0.2), (0.2, 0.2), (0.2, 1.0), (0.0, 1.0))


def _wall_scenario() -> dict:
    return tomllib.loads((REPO / "envs" / "s001_avoid_wall.toml").read_text())


# --- validation ------------------------------------------------------------------------------
BAD_VERTICES = [
    ([[0, 0], [1, 1], [1, 0], [0, 1]], "intersects itself"),          # a bow tie
    ([[0, 0], [1, 0]], "2 vertices"),
    ([[0, 0], [1, 0], [1, 1], [0, 0]], "vertex 3 repeats vertex 0"),   # closed by hand
    ([[0, 0], [1, 0], [1, 0], [0, 1]], "vertex 2 repeats vertex 1"),
    ([[0, 0], [0.5, 0], [1, 0], [0, 1]], "vertex 1 (0.5, 0) is collinear"),
    ([[0, 0], [2, 0], [2, 2], [1, 0], [0, 2]], "touches"),            # a vertex on an edge
    ([[0, 0], [2, 0], [2, 2], [1, -1], [0, 2]], "intersects itself"),  # non-adjacent edges cross
    ([[0, 0], [1, 0], [0.5, 1e-7]], "collinear"),                     # a sliver
    ([[0, 0], [1e3, 0], [0, 1]], "beyond 100 m"),
    ([[0, 0], [1, 0], [0, 1, 2]], "[x, y] pair"),
    ([[0, 0], [1, 0], ["a", 1]], "[x, y] pair"),
    ([[0, 0], [1, 0], [0.5, math.nan]], "not finite"),
    ("square", "expected a list"),
]


@pytest.mark.parametrize("vertices, words", BAD_VERTICES)
def test_bad_polygons_are_refused_naming_the_field(vertices, words):
    with pytest.raises(ConfigError) as err:
        check_polygon("obstacles[2].vertices", vertices)
    assert err.value.field == "obstacles[2].vertices"
    assert words in err.value.message


def test_scenario_polygons_are_parsed_strictly():
    good = {"kind": "polygon", "size": [0.15], "vertices": [list(v) for v in L_SHAPE],
            "position": [2.5, 1.0], "yaw": 0.3}
    data = _wall_scenario()
    data["obstacles"].append(good)
    scenario = scenario_from_dict(data)
    polygon = scenario.obstacles[2]
    assert polygon.kind == "polygon" and polygon.size == (0.15,)
    assert polygon.vertices == L_SHAPE and (polygon.x, polygon.y, polygon.yaw) == (2.5, 1.0, 0.3)

    cases = [
        (dict(vertices=[[0, 0], [1, 1], [1, 0], [0, 1]]), "obstacles[2].vertices", "intersects itself"),
        ({"vertices": None}, "obstacles[2].vertices", "missing required key"),
        (dict(vertices="square"), "obstacles[2].vertices", "expected an array"),
        (dict(vertices=[[0, 0], [1, 0], [0.5]]), "obstacles[2].vertices[2]", "expected 2 numbers"),
        (dict(size=[0.1, 0.2]), "obstacles[2].size", "expected 1 numbers"),
        (dict(size=[-0.1]), "obstacles[2].size[0]", "outside the allowed range"),
        (dict(position=[9999.5, 0.0]), "obstacles[2].position", "beyond the world's edge"),
        (dict(verts=[[0, 0]]), "obstacles[2].verts", "unknown key"),
    ]
    for change, field, words in cases:
        table = dict(good, **change)
        if change.get("vertices", 0) is None:
            del table["vertices"]
        bad = _wall_scenario()
        bad["obstacles"].append(table)
        with pytest.raises(ConfigError) as err:
            scenario_from_dict(bad, source="x.toml")
        assert err.value.field == field, (change, err.value)
        assert words in err.value.message, (change, err.value)
    box_with_vertices = _wall_scenario()
    box_with_vertices["obstacles"][0]["vertices"] = [[0, 0], [1, 0], [0, 1]]
    with pytest.raises(ConfigError, match=r"obstacles\[0\]\.vertices: only kind = \"polygon\""):
        scenario_from_dict(box_with_vertices)


def test_obstacles_built_in_code_are_checked_by_both_backends():
    bow_tie = Obstacle("polygon", (0.1,), 2.0, 0.0, 0.0, ((0, 0), (1, 1), (1, 0), (0, 1)))
    for backend in ("kinematic", "mujoco"):
        with pytest.raises(ConfigError) as err:
            make_simulator(backend, [RobotPlacement(BURGER)], 0.02,
                           obstacles=[Obstacle("box", (0.1, 0.1, 0.1), 3.0), bow_tie])
        assert err.value.field == "obstacles[1].vertices"
    with pytest.raises(ConfigError, match=r"obstacles\[0\]\.size: a polygon needs 1 number"):
        check_obstacle("obstacles[0]", Obstacle("polygon", (0.1, 0.1), vertices=HEX))
    with pytest.raises(ConfigError, match="allowed: box, cylinder, wall, polygon"):
        check_obstacle("obstacles[0]", Obstacle("sphere", (0.1,)))


# --- geometry --------------------------------------------------------------------------------
@pytest.mark.parametrize("vertices, pieces", [(HEX, 1), (L_SHAPE, 2), (U, 3)])
def test_convex_pieces_tile_the_polygon(vertices, pieces):
    poly = check_polygon("v", vertices[::-1])  # given clockwise: returned counter-clockwise
    assert signed_area(poly) > 0
    parts = convex_pieces(poly)
    assert len(parts) == pieces
    assert all(is_convex(p) and signed_area(p) > 0 for p in parts)
    assert sum(signed_area(p) for p in parts) == pytest.approx(signed_area(poly), rel=1e-12)
    rng = np.random.default_rng(0)  # every point of the polygon is in exactly one piece
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    for x, y in rng.uniform(lo, hi, size=(400, 2)):
        inside = [point_in_polygon(x, y, p) for p in parts]
        assert sum(inside) <= 1 or min(abs(disc_polygon_gap(x, y, 0.0, p)) for p in parts) < 1e-9
        assert any(inside) == point_in_polygon(x, y, poly)


def test_a_star_is_decomposed_into_few_convex_pieces():
    angles = np.linspace(0.0, 2 * np.pi, 11)[:-1]
    star = [(math.cos(a) * (1.0 if k % 2 == 0 else 0.4), math.sin(a) * (1.0 if k % 2 == 0 else 0.4))
            for k, a in enumerate(angles)]
    parts = convex_pieces(check_polygon("v", star))
    assert len(parts) <= 8  # Hertel–Mehlhorn: at most 4x the minimum (5 here)
    assert sum(signed_area(p) for p in parts) == pytest.approx(signed_area(check_polygon("v", star)))


def test_scene_builds_a_mesh_prism_per_convex_piece_in_the_obstacle_group():
    obstacles = [Obstacle("polygon", (0.2,), 1.0, 0.0, 0.5, U),
                 Obstacle("polygon", (0.1,), -1.0, 1.0, 0.0, HEX),
                 Obstacle("box", (0.1, 0.1, 0.1), 3.0, 3.0)]
    scene = build_scene([RobotPlacement(BURGER)], obstacles=obstacles)
    m = scene.model
    assert scene.obstacle_geoms == (("obstacle_0_piece_0", "obstacle_0_piece_1", "obstacle_0_piece_2"),
                                    ("obstacle_1",), ("obstacle_2",))
    for names in scene.obstacle_geoms:
        for name in names:
            geom = m.geom(name)
            assert geom.group[0] == OBSTACLE_GROUP and m.geom_contype[geom.id] == 1
    assert m.geom("obstacle_1").type[0] == mujoco.mjtGeom.mjGEOM_MESH
    # nothing else is in the obstacle group (ray casts rely on it)
    obstacle_ids = {m.geom(n).id for names in scene.obstacle_geoms for n in names}
    assert {g for g in range(m.ngeom) if m.geom_group[g] == OBSTACLE_GROUP} == obstacle_ids
    # the prism stands on the floor, 0.4 m tall, where the vertices say: the pieces' bounding
    # boxes span the U's rotated outline
    data = mujoco.MjData(m)
    mujoco.mj_forward(m, data)
    outline = obstacles[0].outline()
    corners = []
    for name in scene.obstacle_geoms[0]:
        g = m.geom(name).id
        mesh = m.geom_dataid[g]
        verts = m.mesh_vert[m.mesh_vertadr[mesh]:m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
        corners.append(verts @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g])
    corners = np.concatenate(corners)
    assert corners[:, 2].min() == pytest.approx(0.0, abs=1e-6)
    assert corners[:, 2].max() == pytest.approx(0.4, abs=1e-6)
    np.testing.assert_allclose(corners[:, :2].min(axis=0), outline.min(axis=0), atol=1e-6)
    np.testing.assert_allclose(corners[:, :2].max(axis=0), outline.max(axis=0), atol=1e-6)


# --- contact ---------------------------------------------------------------------------------
def _drive_until_contact(backend: str, obstacle: Obstacle, steps: int = 1500):
    """Drive a Burger from the origin along +x at 0.15 m/s until it touches ``obstacle``:
    (its x [m] then, the x of MuJoCo's contact points with the obstacle, the geoms touched)."""
    sim = make_simulator(backend, [RobotPlacement(BURGER, 0.0, 0.0, 0.0)], 0.02, obstacles=[obstacle])
    sim.reset()
    for _ in range(steps):
        sim.step(np.array([[0.15, 0.0]]))
        if sim.collisions().obstacles:
            break
    else:
        raise AssertionError(f"no contact on {backend} in {steps} steps")
    assert sim.collisions().obstacles == ((0, 0),)
    x = float(sim.robot_poses()[0, 0])
    if backend != "mujoco":
        return x, None, None
    d, m = sim.data, sim.model
    hits = [q for q in range(d.ncon) if (sim._geom_obstacle[d.contact.geom[q]] >= 0).any()]
    names = {m.geom(int(g)).name for q in hits for g in d.contact.geom[q] if sim._geom_obstacle[g] >= 0}
    return x, np.array([d.contact.pos[q][0] for q in hits]), names


@pytest.mark.parametrize("vertices, face", [(HEX, 1.0), (U, 1.4)])
def test_a_robot_driven_into_a_polygon_collides_where_its_outline_is(vertices, face):
    """The hexagon's face is at x = 1.0; the U's notch bottom at x = 1.4, inside its convex
    hull: MuJoCo must not collide with the hull (it would stop the robot at x = 1.0)."""
    obstacle = Obstacle("polygon", (0.15,), 1.0, 0.0, 0.0, vertices)
    x_mj, contact_x, names = _drive_until_contact("mujoco", obstacle)
    assert np.all(np.abs(contact_x - face) < 0.003)  # MuJoCo's contact is on the face, within 3 mm
    assert names == ({"obstacle_0"} if vertices == HEX else {"obstacle_0_piece_2"})
    x_kin, _, _ = _drive_until_contact("kinematic", obstacle)
    # the kinematic robot is its body disc: first overlap within one step (3 mm) of touching
    assert face - BURGER.body_radius <= x_kin <= face - BURGER.body_radius + 0.15 * 0.02 + 1e-6
    # the MuJoCo Burger's chassis front (0.037 m ahead of its centre) is what touches
    assert x_mj + 0.037 == pytest.approx(face, abs=0.003)


# --- range sensors ---------------------------------------------------------------------------
@pytest.mark.parametrize("vertices, pose, expected", [
    (HEX, (0.5, 0.0, 0.0), 1.0 - 0.5 - 0.04),              # front site 0.04 m ahead: face at 0.46
    (U, (1.0, 0.0, 0.0), 1.4 - 1.0 - 0.04),                # inside the notch: its bottom
    (U, (1.2, 0.0, math.pi / 2), 0.25 - 0.0 - 0.04),       # facing the notch's side
    (L_SHAPE, (0.6, 0.6, -math.pi / 2), 0.6 - 0.2 - 0.04)  # above the L's foot, facing down
])
def test_range_sensors_see_polygons_at_the_same_distance_on_both_backends(vertices, pose, expected):
    obstacle = Obstacle("polygon", (0.15,), 1.0 if vertices != L_SHAPE else 0.0, 0.0, 0.0, vertices)
    readings = {}
    for backend in ("kinematic", "mujoco"):
        sim = make_simulator(backend, [RobotPlacement(BURGER, *pose)], 0.02, obstacles=[obstacle],
                             range_sensors=True)
        if backend == "mujoco":
            sim.step(np.zeros((1, 2)))  # rangefinders are evaluated in a physics step
        readings[backend] = sim.range_readings()[0]
    assert readings["kinematic"][0] == pytest.approx(expected, abs=1e-9)
    np.testing.assert_allclose(readings["mujoco"], readings["kinematic"], atol=1e-3)


# --- line of sight ---------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_line_of_sight_is_blocked_by_walls_and_polygons_but_not_by_robots(backend):
    robots = [RobotPlacement(BURGER, 0.0, 0.0, 0.0), RobotPlacement(BURGER, 3.0, 0.0, math.pi),
              RobotPlacement(BURGER, 1.5, 0.0, 0.0),             # a robot between 0 and 1
              RobotPlacement(BURGER, 0.0, 3.0, 0.0), RobotPlacement(BURGER, 3.0, 3.0, 0.0),
              RobotPlacement(BURGER, 0.0, -3.0, 0.0), RobotPlacement(BURGER, 3.0, -3.0, 0.0)]
    obstacles = [Obstacle("wall", (0.5, 0.02, 0.15), 1.5, 3.0, math.pi / 2),      # across 3-4
                 Obstacle("polygon", (0.15,), 1.2, -3.0, 0.0, U)]                  # U across 5-6
    sim = make_simulator(backend, robots, 0.02, obstacles=obstacles)
    sim.reset()
    assert sim.line_of_sight(0, 1) and sim.line_of_sight(1, 0)  # robot 2 does not block
    assert not sim.line_of_sight(3, 4) and not sim.line_of_sight(4, 3)
    assert not sim.line_of_sight(5, 6)  # the U's bottom (x 1.6-1.8) is in the way
    assert sim.line_of_sight(0, 3) and sim.line_of_sight(1, 4)
    # through the U's notch only, inside its convex hull: visible
    notch = [RobotPlacement(BURGER, 1.4, -3.0, 0.0), RobotPlacement(BURGER, -1.0, -3.1, 0.0),
             RobotPlacement(BURGER, 1.4, -2.0, 0.0)]
    sim = make_simulator(backend, notch, 0.02, obstacles=obstacles)
    sim.reset()
    assert sim.line_of_sight(0, 1)
    assert not sim.line_of_sight(0, 2)  # through the U's side


def test_line_of_sight_over_a_low_obstacle_differs_by_backend_as_documented():
    """The MuJoCo ray runs at the sensor height (0.1 m for a Burger); a 5 cm kerb does not
    block it. The kinematic backend's obstacles are infinitely tall."""
    robots = [RobotPlacement(BURGER, 0.0, 0.0, 0.0), RobotPlacement(BURGER, 2.0, 0.0, 0.0)]
    kerb = [Obstacle("polygon", (0.025,), 1.0, 0.0, 0.0, HEX)]
    assert make_simulator("mujoco", robots, 0.02, obstacles=kerb).line_of_sight(0, 1)
    assert not make_simulator("kinematic", robots, 0.02, obstacles=kerb).line_of_sight(0, 1)


# --- start check, plot -----------------------------------------------------------------------
def test_a_robot_may_start_in_the_notch_but_not_inside_the_polygon():
    data = _wall_scenario()
    data["obstacles"] = [{"kind": "polygon", "size": [0.15], "vertices": [list(v) for v in U],
                          "position": [0.0, 0.0]}]
    for i, pose in enumerate(([-1.0, 2.0, 0.0], [0.2, 0.0, 0.0], [-1.0, -2.0, 0.0])):
        data["robots"][i]["pose"] = pose  # robot 1 in the notch, 0.125 m from its sides
    scenario_from_dict(data)
    data["robots"][1]["pose"] = [0.5, 0.35, 0.0]  # in the U's arm
    with pytest.raises(ConfigError, match=r"robots\[1\]\.pose: robot 1 at \(0\.5, 0\.35\) starts inside "
                                          r"obstacles\[0\] \(a polygon at \(0, 0\)\)"):
        scenario_from_dict(data)
    data["robots"][1]["pose"] = [0.2, 0.2, 0.0]  # centre in the notch, body over its side
    with pytest.raises(ConfigError, match="starts inside obstacles"):
        scenario_from_dict(data)


def test_the_xy_plot_draws_polygons():
    from matplotlib.patches import Polygon

    from formation_mj.pipeline.plots import xy_figure

    obstacle = Obstacle("polygon", (0.15,), 1.0, 2.0, 0.4, U)
    pose = np.zeros((3, 1, 3))
    fig = xy_figure(np.arange(3.0), pose, pose[..., :2], obstacles=[obstacle])
    patches = [p for p in fig.axes[0].patches if isinstance(p, Polygon)]
    assert len(patches) == 1
    np.testing.assert_allclose(patches[0].get_xy()[:len(U)], obstacle.outline())


def test_kinematic_collisions_use_the_polygon_not_its_hull():
    from formation_mj.physics.footprints import Footprints

    obstacle = Obstacle("polygon", (0.15,), 1.0, 0.0, 0.0, U)
    footprints = Footprints([BURGER] * 3, [obstacle])
    poses = np.array([[1.2, 0.0, 0.0],    # in the notch, clear of its sides
                      [1.2, 0.15, 0.0],   # in the notch, touching its side
                      [0.9, -0.3, 0.0]])  # in front of the lower arm, overlapping it
    assert footprints.collisions(poses).obstacles == ((1, 0), (2, 0))
