"""Planar footprints: robots as discs of their ``body_radius``, obstacles as rectangles
(boxes, walls), discs (cylinders) or polygons (polygons, convex or not), seen from above.
What the kinematic backend, which has no contact model, counts as a collision, and what the
scenario check uses to refuse robots placed inside an obstacle."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from formation_mj.physics.polygons import disc_polygon_gap
from formation_mj.physics.robots import RobotSpec
from formation_mj.physics.world import Collisions, Obstacle


def _outline(obstacle: Obstacle) -> np.ndarray:
    """The footprint of a box, wall or polygon (`Obstacle.outline`, None only for a cylinder)."""
    outline = obstacle.outline()
    if outline is None:
        raise ValueError(f"a {obstacle.kind} has no outline")
    return outline


def disc_obstacle_gap(x: float, y: float, radius: float, obstacle: Obstacle) -> float:
    """Distance [m] between a disc (centre (x, y), ``radius``) and an obstacle's footprint;
    negative when they overlap (then only its sign is meaningful for rectangles)."""
    if obstacle.kind == "polygon":
        return disc_polygon_gap(x, y, radius, _outline(obstacle))
    dx, dy = x - obstacle.x, y - obstacle.y
    if obstacle.kind == "cylinder":
        return math.hypot(dx, dy) - obstacle.size[0] - radius
    c, s = math.cos(obstacle.yaw), math.sin(obstacle.yaw)
    lx, ly = c * dx + s * dy, -s * dx + c * dy  # disc centre in the obstacle's frame
    hx, hy = obstacle.size[0], obstacle.size[1]
    qx, qy = abs(lx) - hx, abs(ly) - hy
    outside = math.hypot(max(qx, 0.0), max(qy, 0.0))
    inside = min(max(qx, qy), 0.0)
    return outside + inside - radius


class Footprints:
    """The footprints of one world's robots and obstacles, prepared once so that
    `collisions` (called every control step by a run) is a few vectorised operations.

    A pair is reported only if its footprints overlap; when nothing overlaps (the usual
    case) no Python loop over robots runs. Obstacles are checked against every robot's disc
    with `disc_obstacle_gap`'s geometry, vectorised: rectangles in their own frames, discs by
    centre distance, polygons through all their edges at once."""

    def __init__(self, robots: Sequence[RobotSpec], obstacles: Sequence[Obstacle] = ()):
        self.radius = np.array([r.body_radius for r in robots], dtype=float)
        touch = self.radius[:, None] + self.radius[None]
        # pairs i < j only: the lower triangle and the diagonal can never count
        self._touch_squared = np.where(np.triu(np.ones_like(touch, dtype=bool), k=1), touch ** 2, -1.0)
        self.obstacles = tuple(obstacles)
        rects = [k for k, o in enumerate(self.obstacles) if o.kind in ("box", "wall")]
        discs = [k for k, o in enumerate(self.obstacles) if o.kind == "cylinder"]
        self._rect_index = np.array(rects, dtype=int)
        self._rect_centre = np.array([[self.obstacles[k].x, self.obstacles[k].y]
                                      for k in rects]).reshape(-1, 2)
        yaw = np.array([self.obstacles[k].yaw for k in rects])
        self._rect_cos, self._rect_sin = np.cos(yaw), np.sin(yaw)
        self._rect_half = np.array([self.obstacles[k].size[:2] for k in rects]).reshape(-1, 2)
        self._disc_index = np.array(discs, dtype=int)
        self._disc_centre = np.array([[self.obstacles[k].x, self.obstacles[k].y]
                                      for k in discs]).reshape(-1, 2)
        self._disc_radius = np.array([self.obstacles[k].size[0] for k in discs])
        # polygons: every edge a→b of every outline, with the polygon it belongs to, so that
        # all robots meet all edges in one vectorised pass
        polygons = [k for k, o in enumerate(self.obstacles) if o.kind == "polygon"]
        outlines = [_outline(self.obstacles[k]) for k in polygons]
        self._poly_index = np.array(polygons, dtype=int)
        self._edge_a = np.concatenate(outlines) if outlines else np.zeros((0, 2))
        self._edge_b = np.concatenate([np.roll(o, -1, axis=0) for o in outlines]) \
            if outlines else np.zeros((0, 2))
        self._edge_owner = np.concatenate([np.full(len(o), p) for p, o in enumerate(outlines)]) \
            if outlines else np.zeros(0, dtype=int)

    def collisions(self, poses: np.ndarray) -> Collisions:
        """Robot pairs whose discs overlap and robot–obstacle pairs whose footprints overlap,
        for robot poses [N, 3] (or positions [N, 2])."""
        xy = np.asarray(poses, dtype=float)[:, :2]
        offset = xy[:, None] - xy[None]
        overlap = np.einsum("ijk,ijk->ij", offset, offset) < self._touch_squared
        robot_pairs: tuple[tuple[int, int], ...] = ()
        if overlap.any():
            robot_pairs = tuple((int(a), int(b)) for a, b in zip(*np.nonzero(overlap)))
        if not self.obstacles:
            return Collisions(robot_pairs, ())
        hits = []  # (robot, obstacle)
        if self._rect_index.size:
            d = xy[:, None] - self._rect_centre[None]  # [N, R, 2]
            lx = np.abs(self._rect_cos * d[..., 0] + self._rect_sin * d[..., 1]) - self._rect_half[:, 0]
            ly = np.abs(-self._rect_sin * d[..., 0] + self._rect_cos * d[..., 1]) - self._rect_half[:, 1]
            gap = (np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0)) + np.minimum(np.maximum(lx, ly), 0.0)
                   - self.radius[:, None])
            hits += [(int(r), int(self._rect_index[k])) for r, k in zip(*np.nonzero(gap < 0.0))]
        if self._disc_index.size:
            d = xy[:, None] - self._disc_centre[None]
            gap = np.hypot(d[..., 0], d[..., 1]) - self._disc_radius - self.radius[:, None]
            hits += [(int(r), int(self._disc_index[k])) for r, k in zip(*np.nonzero(gap < 0.0))]
        if self._poly_index.size:
            gap = self._polygon_gaps(xy)
            hits += [(int(r), int(self._poly_index[p])) for r, p in zip(*np.nonzero(gap < 0.0))]
        return Collisions(robot_pairs, tuple(sorted(hits)))

    def _polygon_gaps(self, xy: np.ndarray) -> np.ndarray:
        """[N, P] `disc_polygon_gap` of every robot's disc and every polygon, at once: the
        distance to the nearest edge, negated when the centre is inside (crossing number of
        a ray towards +x), less the radius."""
        a, d = self._edge_a, self._edge_b - self._edge_a  # [E, 2]
        rel = xy[:, None] - a[None]  # [N, E, 2]
        t = np.clip(np.einsum("nej,ej->ne", rel, d) / np.einsum("ej,ej->e", d, d), 0.0, 1.0)
        gap = rel - t[..., None] * d[None]
        edge_distance = np.sqrt(np.einsum("nej,nej->ne", gap, gap))
        n_poly = len(self._poly_index)
        distance = np.full((len(xy), n_poly), np.inf)
        for p in range(n_poly):  # few polygons: the per-polygon minimum over its edges
            distance[:, p] = edge_distance[:, self._edge_owner == p].min(axis=1)
        ay, by = a[:, 1], self._edge_b[:, 1]
        y = xy[:, 1:2]
        straddles = (ay[None] > y) != (by[None] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            cross_x = a[None, :, 0] + (y - ay[None]) * d[None, :, 0] / (by - ay)[None]
        right = (straddles & (xy[:, 0:1] < cross_x)).astype(int)
        crossings = np.stack([right[:, self._edge_owner == p].sum(axis=1) for p in range(n_poly)], axis=1)
        return np.where(crossings % 2 == 1, -distance, distance) - self.radius[:, None]
