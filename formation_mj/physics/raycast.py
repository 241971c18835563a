"""Range sensors without physics: 2-D ray casting against the obstacles and the other robots,
for the kinematic backend (the MuJoCo backend uses its own rangefinder sensors), and the
camera's exact geometric queries (`ObstacleShapes`: line of sight, nearest obstacle point in
a field of view).

Each robot type's three range sensors sit where its MJCF puts the sites ``range_front``,
``range_left`` and ``range_right`` (read once per robot type) and measure along the site's
+z axis projected on the floor. Obstacles are the scene's boxes and walls (rectangles),
cylinders (circles) and polygons; other robots are circles of their ``body_radius``. In the
plane every obstacle is as tall as needed: the MuJoCo backend's rays run at the sensor
sites' height (0.03-0.1 m above the floor for the shipped robots), below the top of any
obstacle of the shipped scenarios.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np

from formation_mj.maths import TWO_PI, wrap_angle
from formation_mj.physics.polygons import ray_edges
from formation_mj.physics.robots import RobotSpec
from formation_mj.physics.world import Obstacle

RANGE_SITES = ("range_front", "range_left", "range_right")
MAX_RANGE = 0.8  # [m]: a reading with nothing within range reports this


@functools.cache
def sensor_geometry(robot: RobotSpec) -> tuple[np.ndarray, np.ndarray]:
    """(origins [3, 2] in the robot frame [m], directions [3] [rad]) of the range sites."""
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(robot.xml_path))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    origins, angles = [], []
    for name in RANGE_SITES:
        site = data.site(name)
        origins.append(site.xpos[:2].copy())
        z_axis = site.xmat.reshape(3, 3)[:, 2]
        angles.append(math.atan2(z_axis[1], z_axis[0]))
    return np.array(origins), np.array(angles)


def range_readings(poses: np.ndarray, robots: Sequence[RobotSpec], obstacles: Sequence[Obstacle],
                   max_range: float = MAX_RANGE) -> np.ndarray:
    """[N, 3] (front, left, right) distances [m] from each robot's range sites: every ray
    against every obstacle edge and circle (`ObstacleShapes.rays`) and every other robot's
    disc at once; ``max_range`` where nothing is nearer."""
    poses = np.asarray(poses, dtype=float)
    n = len(poses)
    geometry = [sensor_geometry(robot) for robot in robots]
    local = np.stack([g[0] for g in geometry])  # [N, 3, 2] site positions in the robot frames
    angle = poses[:, 2:3] + np.stack([g[1] for g in geometry])  # [N, 3]
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    origin = poses[:, None, :2] + np.stack([c * local[..., 0] - s * local[..., 1],
                                            s * local[..., 0] + c * local[..., 1]], axis=-1)
    origin = origin.reshape(-1, 2)
    direction = np.stack([np.cos(angle), np.sin(angle)], axis=-1).reshape(-1, 2)
    best = np.full(3 * n, float(max_range))
    if obstacles:
        best = np.minimum(best, obstacle_shapes(tuple(obstacles)).rays(origin, direction))
    radius = np.array([robot.body_radius for robot in robots], dtype=float)
    hits = _rays_circles(origin, direction, poses[:, :2], radius)  # [3N, N]
    hits[np.arange(3 * n), np.repeat(np.arange(n), 3)] = math.inf  # a robot does not see itself
    best = np.minimum(best, hits.min(axis=1))
    return best.reshape(n, 3)


def _rays_circles(origin: np.ndarray, direction: np.ndarray, centre: np.ndarray,
                  radius: np.ndarray) -> np.ndarray:
    """[R, C] distances along the unit rays (``origin``, ``direction`` [R, 2]) to the circles
    (``centre`` [C, 2], ``radius`` [C]): the first crossing ahead, 0 from inside, inf if
    missed or behind."""
    oc = origin[:, None] - centre[None]  # [R, C, 2]
    b = np.einsum("rcj,rj->rc", oc, direction)
    cc = np.einsum("rcj,rcj->rc", oc, oc) - radius[None] ** 2
    disc = b * b - cc
    root = np.sqrt(np.maximum(disc, 0.0))
    near, far = -b - root, -b + root
    s = np.where(near >= 0.0, near, np.where(far >= 0.0, np.where(cc <= 0.0, 0.0, far), math.inf))
    return np.where(disc >= 0.0, s, math.inf)


@functools.lru_cache(maxsize=64)
def obstacle_shapes(obstacles: tuple[Obstacle, ...]) -> ObstacleShapes:
    """`ObstacleShapes` of a world's obstacles, built once (obstacles are frozen, hashable)."""
    return ObstacleShapes(obstacles)


# Tolerance [rad] of the field-of-view test: a point computed on a bounding ray of the
# sector lies on it up to rounding.
_BEARING_TOLERANCE = 1e-9


class ObstacleShapes:
    """The footprints of a world's static obstacles prepared for exact planar queries:
    every box, wall and polygon as its edges (segments a→b [E, 2]), every cylinder as a
    circle. Obstacles are infinitely tall here (see the module docstring); other robots are
    not included (they neither block a line of sight nor count as obstacles)."""

    def __init__(self, obstacles: Sequence[Obstacle]):
        a: list[np.ndarray] = []
        b: list[np.ndarray] = []
        owner: list[np.ndarray] = []
        circles = []
        for obstacle in obstacles:
            outline = obstacle.outline()
            if outline is None:
                circles.append((obstacle.x, obstacle.y, obstacle.size[0]))
            else:
                owner.append(np.full(len(outline), len(a)))
                a.append(outline)
                b.append(np.roll(outline, -1, axis=0))
        self.n_outlines = len(a)
        self.a = np.concatenate(a) if a else np.zeros((0, 2))
        self.b = np.concatenate(b) if b else np.zeros((0, 2))
        self.owner = np.concatenate(owner) if owner else np.zeros(0, dtype=int)  # edge -> outline
        self.circles = np.array(circles, dtype=float).reshape(-1, 3)

    def _inside(self, x: float, y: float) -> bool:
        """Whether (x, y) is inside an obstacle: crossing numbers of all outlines at once."""
        if self.a.size:
            ay, by = self.a[:, 1], self.b[:, 1]
            straddles = (ay > y) != (by > y)
            with np.errstate(divide="ignore", invalid="ignore"):
                cross_x = self.a[:, 0] + (y - ay) * (self.b[:, 0] - self.a[:, 0]) / (by - ay)
            crossings = np.bincount(self.owner[straddles & (x < cross_x)], minlength=self.n_outlines)
            if np.any(crossings % 2):
                return True
        c = self.circles
        return bool(np.any(np.hypot(c[:, 0] - x, c[:, 1] - y) <= c[:, 2]))

    def rays(self, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """[R] distances [m] along the unit rays (``origin``, ``direction`` [R, 2]) to the
        nearest obstacle outline or circle: 0 from inside an outline, inf if none is hit."""
        out = np.full(len(origin), math.inf)
        if self.a.size:
            d = self.b - self.a  # [E, 2]
            rel = self.a[None] - origin[:, None]  # [R, E, 2]
            denom = direction[:, 0:1] * d[None, :, 1] - direction[:, 1:2] * d[None, :, 0]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (rel[..., 0] * d[None, :, 1] - rel[..., 1] * d[None, :, 0]) / denom
                u = (rel[..., 0] * direction[:, 1:2] - rel[..., 1] * direction[:, 0:1]) / denom
            hit = (np.abs(denom) > 1e-15) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
            out = np.where(hit, t, math.inf).min(axis=1)
            # crossing numbers of a horizontal ray from each origin: odd -> inside an outline
            ay, by = self.a[:, 1], self.b[:, 1]
            y = origin[:, 1:2]
            straddles = (ay[None] > y) != (by[None] > y)
            with np.errstate(divide="ignore", invalid="ignore"):
                cross_x = self.a[None, :, 0] + (y - ay[None]) * d[None, :, 0] / (by - ay)[None]
            right = straddles & (origin[:, 0:1] < cross_x)
            for k in range(self.n_outlines):
                inside = np.count_nonzero(right[:, self.owner == k], axis=1) % 2 == 1
                out[inside] = 0.0
        if self.circles.size:
            out = np.minimum(out, _rays_circles(origin, direction, self.circles[:, :2],
                                                self.circles[:, 2]).min(axis=1))
        return out

    def line_of_sight(self, p: np.ndarray, q: np.ndarray) -> bool:
        """True when the segment from ``p`` to ``q`` (x, y) [m] meets no obstacle (neither
        end inside one, no edge crossed, no circle cut)."""
        p, q = np.asarray(p, dtype=float)[:2], np.asarray(q, dtype=float)[:2]
        if self._inside(p[0], p[1]) or self._inside(q[0], q[1]):
            return False
        length = float(math.hypot(*(q - p)))
        if length == 0.0:
            return True
        u = (q - p) / length
        if self.a.size and np.any(ray_edges(p, u, self.a, self.b) <= length):
            return False
        if self.circles.size:  # the segment's closest point to each centre
            rel = self.circles[:, :2] - p
            t = np.clip(rel @ u, 0.0, length)
            gap = rel - t[:, None] * u
            if np.any(np.hypot(gap[:, 0], gap[:, 1]) <= self.circles[:, 2]):
                return False
        return True

    def _all_beyond(self, p: np.ndarray, max_range: float, foot_distance: np.ndarray | None) -> bool:
        """Whether every obstacle's nearest point, whatever its bearing, is beyond
        ``max_range`` from ``p`` (``foot_distance``: the edges' closest-point distances)."""
        if foot_distance is not None and foot_distance.min() <= max_range:
            return False
        if self.circles.size:
            c = self.circles
            return bool(np.min(np.hypot(c[:, 0] - p[0], c[:, 1] - p[1]) - c[:, 2]) > max_range)
        return True

    def nearest(self, p: np.ndarray, heading: float, bearing_min: float, bearing_max: float,
                max_range: float) -> tuple[float, float]:
        """(distance [m] from ``p``, bearing [rad] relative to ``heading``, wrapped to
        (-π, π]) of the nearest obstacle point inside the circular sector of radius
        ``max_range`` [m] and bearings [bearing_min, bearing_max] [rad] about ``heading``;
        (inf, nan) when there is none.

        Exact: the nearest point of (outline ∩ sector) is, on each edge, the edge's closest
        point to ``p`` if it lies in the sector, else an end of the edge's part inside the
        sector — a vertex or where the edge crosses a bounding ray; on a circle, the point
        towards its centre, else where a bounding ray cuts it. Those candidates are
        computed for all edges and circles at once and the nearest one in the sector kept.
        ``p`` is assumed outside every obstacle (the robots' centres are)."""
        p = np.asarray(p, dtype=float)[:2]
        width = bearing_max - bearing_min
        full = width >= TWO_PI
        dist, bearing, on_bound = [], [], []
        bounds = () if full else ((bearing_min, heading + bearing_min), (bearing_max, heading + bearing_max))
        if self.a.size:
            a, d = self.a, self.b - self.a
            rel = p - a
            t = np.clip(np.einsum("ij,ij->i", rel, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
            foot = a + t[:, None] * d - p  # the edges' closest points, from p
            foot_distance = np.hypot(foot[:, 0], foot[:, 1])
        if self._all_beyond(p, max_range, foot_distance if self.a.size else None):
            return math.inf, math.nan  # the usual case in open space: nothing near at all
        if self.a.size:
            for off, distance in ((foot, foot_distance), (-rel, None)):  # closest points, vertices
                dist.append(np.hypot(off[:, 0], off[:, 1]) if distance is None else distance)
                bearing.append(np.arctan2(off[:, 1], off[:, 0]) - heading)
                on_bound.append(np.zeros(len(off), dtype=bool))
            for relative, absolute in bounds:
                s = ray_edges(p, np.array([math.cos(absolute), math.sin(absolute)]), self.a, self.b)
                dist.append(s)
                bearing.append(np.full(len(s), relative))
                on_bound.append(np.ones(len(s), dtype=bool))
        if self.circles.size:
            c, r = self.circles[:, :2], self.circles[:, 2]
            off = c - p
            centre_distance = np.hypot(off[:, 0], off[:, 1])
            dist.append(centre_distance - r)
            bearing.append(np.arctan2(off[:, 1], off[:, 0]) - heading)
            on_bound.append(np.zeros(len(r), dtype=bool))
            for relative, absolute in bounds:
                u = np.array([math.cos(absolute), math.sin(absolute)])
                along = off @ u
                disc = along ** 2 - (centre_distance ** 2 - r ** 2)
                root = np.sqrt(np.maximum(disc, 0.0))
                for s in (along - root, along + root):
                    dist.append(np.where((disc >= 0.0) & (s >= 0.0), s, math.inf))
                    bearing.append(np.full(len(r), relative))
                    on_bound.append(np.ones(len(r), dtype=bool))
        if not dist:
            return math.inf, math.nan
        d, brg, edge = np.concatenate(dist), np.concatenate(bearing), np.concatenate(on_bound)
        if full:
            inside = np.ones(len(d), dtype=bool)
        else:
            offset = np.mod(brg - bearing_min + _BEARING_TOLERANCE, TWO_PI)
            inside = edge | (offset <= width + 2.0 * _BEARING_TOLERANCE)
        ok = inside & (d <= max_range)
        if not ok.any():
            return math.inf, math.nan
        k = int(np.flatnonzero(ok)[np.argmin(d[ok])])
        return float(d[k]), float(wrap_angle(float(brg[k])))
