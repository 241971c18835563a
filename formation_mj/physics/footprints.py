"""Planar footprints: robots as discs of their ``body_radius``, obstacles as rectangles
(boxes, walls) or discs (cylinders), seen from above. What the kinematic backend, which has
no contact model, counts as a collision, and what the scenario check uses to refuse robots
placed inside an obstacle."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from formation_mj.physics.robots import RobotSpec
from formation_mj.physics.world import Collisions, Obstacle


def disc_obstacle_gap(x: float, y: float, radius: float, obstacle: Obstacle) -> float:
    """Distance [m] between a disc (centre (x, y), ``radius``) and an obstacle's footprint;
    negative when they overlap (then only its sign is meaningful for rectangles)."""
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


def footprint_collisions(poses: np.ndarray, robots: Sequence[RobotSpec],
                         obstacles: Sequence[Obstacle] = ()) -> Collisions:
    """Robot pairs whose discs overlap and robot–obstacle pairs whose footprints overlap."""
    xy = np.asarray(poses, dtype=float)[:, :2]
    radius = np.array([r.body_radius for r in robots])
    gap = np.linalg.norm(xy[:, None] - xy[None], axis=-1) - (radius[:, None] + radius[None])
    i, j = np.nonzero(np.triu(gap < 0.0, k=1))
    robot_pairs = tuple((int(a), int(b)) for a, b in zip(i, j))
    obstacle_pairs = tuple((r, k) for r in range(len(xy)) for k, obstacle in enumerate(obstacles)
                           if disc_obstacle_gap(xy[r, 0], xy[r, 1], radius[r], obstacle) < 0.0)
    return Collisions(robot_pairs, obstacle_pairs)
