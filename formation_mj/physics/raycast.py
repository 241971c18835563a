"""Range sensors without physics: 2-D ray casting against the obstacles and the other robots,
for the kinematic backend (the MuJoCo backend uses its own rangefinder sensors).

Each robot type's three range sensors sit where its MJCF puts the sites ``range_front``,
``range_left`` and ``range_right`` (read once per robot type) and measure along the site's
+z axis projected on the floor. Obstacles are the scene's boxes and walls (rectangles) and
cylinders (circles); other robots are circles of their ``body_radius``.
"""

from __future__ import annotations

import functools
import math
from typing import Sequence

import numpy as np

from formation_mj.physics.world import Obstacle
from formation_mj.physics.robots import RobotSpec

RANGE_SITES = ("range_front", "range_left", "range_right")
MAX_RANGE = 0.8  # [m]: a reading with nothing within range reports this


@functools.lru_cache(maxsize=None)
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


def _ray_circle(origin, direction, centre, radius) -> float:
    """Distance along the unit ``direction`` to the circle, inf if missed or behind."""
    oc = origin - centre
    b = float(oc @ direction)
    c = float(oc @ oc) - radius * radius
    disc = b * b - c
    if disc < 0.0:
        return math.inf
    root = math.sqrt(disc)
    for s in (-b - root, -b + root):
        if s >= 0.0:
            return s
    return math.inf


def _ray_rectangle(origin, direction, centre, half, yaw) -> float:
    """Distance to a rectangle (half sizes ``half``, rotated by ``yaw``): slab method in its frame."""
    c, s = math.cos(yaw), math.sin(yaw)
    rel = origin - centre
    o = np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])
    d = np.array([c * direction[0] + s * direction[1], -s * direction[0] + c * direction[1]])
    near, far = -math.inf, math.inf
    for k in range(2):
        if abs(d[k]) < 1e-12:
            if abs(o[k]) > half[k]:
                return math.inf
            continue
        t1, t2 = (-half[k] - o[k]) / d[k], (half[k] - o[k]) / d[k]
        near, far = max(near, min(t1, t2)), min(far, max(t1, t2))
    if near > far or far < 0.0:
        return math.inf
    return max(near, 0.0)


def range_readings(poses: np.ndarray, robots: Sequence[RobotSpec], obstacles: Sequence[Obstacle],
                   max_range: float = MAX_RANGE) -> np.ndarray:
    """[N, 3] (front, left, right) distances [m] from each robot's range sites."""
    out = np.full((len(poses), 3), max_range)
    for i, (pose, robot) in enumerate(zip(poses, robots)):
        origins, angles = sensor_geometry(robot)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        for k in range(3):
            origin = pose[:2] + np.array([c * origins[k, 0] - s * origins[k, 1], s * origins[k, 0] + c * origins[k, 1]])
            a = pose[2] + angles[k]
            direction = np.array([math.cos(a), math.sin(a)])
            best = max_range
            for obstacle in obstacles:
                centre = np.array([obstacle.x, obstacle.y])
                if obstacle.kind == "cylinder":
                    hit = _ray_circle(origin, direction, centre, obstacle.size[0])
                else:
                    hit = _ray_rectangle(origin, direction, centre, obstacle.size[:2], obstacle.yaw)
                best = min(best, hit)
            for j, (other, other_robot) in enumerate(zip(poses, robots)):
                if j != i:
                    best = min(best, _ray_circle(origin, direction, other[:2], other_robot.body_radius))
            out[i, k] = best
    return out
