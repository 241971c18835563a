"""Cost and accuracy of the seed 004 camera queries on both backends (prints figures;
asserts nothing about time).

1. Time per call of `Simulator.nearest_obstacle` (fields of view of 45°, 90° and 180°, i.e.
   91, 181 and 361 MuJoCo rays at `FAN_SPACING`) and `Simulator.line_of_sight`, and per
   `Camera.sample` for five robots, in a scene of five Burgers and five obstacles (a box, a
   wall, a cylinder, a convex and a non-convex polygon).
2. Agreement of the MuJoCo ray fan with the exact kinematic query over random poses and
   sectors around each obstacle: the largest extra distance (relative to the distance) and
   the largest bearing difference.

Run: ``MUJOCO_GL=egl .venv/bin/python benchmarks/camera_speed.py``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from formation_mj.control.camera import Camera, CameraSpec
from formation_mj.physics import make_simulator
from formation_mj.physics.footprints import disc_obstacle_gap
from formation_mj.physics.mujoco_backend import FAN_SPACING
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.world import Obstacle, RobotPlacement

BURGER = ROBOTS["burger"]
U = ((0.0, -0.5), (0.6, -0.5), (0.6, 0.5), (0.0, 0.5), (0.0, 0.25), (0.4, 0.25), (0.4, -0.25),
     (0.0, -0.25))
HEX = ((0.0, -0.3), (0.3, -0.45), (0.6, -0.3), (0.6, 0.3), (0.3, 0.45), (0.0, 0.3))
SHAPES = {
    "box": Obstacle("box", (0.2, 0.3, 0.2), 0.3, 0.2, 0.4),
    "wall": Obstacle("wall", (0.6, 0.02, 0.2), 0.0, 0.0, -0.3),
    "cylinder": Obstacle("cylinder", (0.25, 0.2), 0.0, 0.0),
    "convex polygon": Obstacle("polygon", (0.2,), -0.3, 0.0, 1.0, HEX),
    "U polygon": Obstacle("polygon", (0.2,), -0.3, 0.0, 0.2, U),
}


def _per_call(fn, calls: int = 500) -> float:
    """Mean wall time [µs] of ``fn()``."""
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls * 1e6


def speed() -> None:
    obstacles = [Obstacle(o.kind, o.size, o.x + 3.0 * k, o.y + 2.0, o.yaw, o.vertices)
                 for k, o in enumerate(SHAPES.values())]
    robots = [RobotPlacement(BURGER, 3.0 * k, 0.0, math.pi / 2) for k in range(5)]
    print("time per call [µs], 5 Burgers and 5 obstacles:")
    for backend in ("mujoco", "kinematic"):
        sim = make_simulator(backend, robots, 0.02, obstacles=obstacles)
        sim.reset()
        row = [f"{backend:9s}"]
        for fov in (45, 90, 180):
            half = math.radians(fov) / 2
            us = _per_call(lambda sim=sim, half=half: sim.nearest_obstacle(2, -half, half, 3.0))
            row.append(f"nearest {fov}° {us:6.1f}")
        row.append(f"line of sight {_per_call(lambda sim=sim: sim.line_of_sight(0, 4)):5.1f}")
        camera = Camera(CameraSpec(alpha_min=-math.pi / 4, alpha_max=math.pi / 4, obstacle_range=3.0),
                        sim, 0.02, np.random.default_rng(0), [-1, 0, 1, 2, 3])
        clock = iter(range(10**9))
        us = _per_call(lambda camera=camera, clock=clock: camera.sample(0.02 * next(clock)), 200)
        row.append(f"camera sample {us:6.1f}")
        print("  " + ", ".join(row))


def agreement(trials: int = 100) -> None:
    print(f"MuJoCo fan (δ = {FAN_SPACING:.5f} rad) against the exact query, {trials} random poses each:")
    rng = np.random.default_rng(0)
    for name, obstacle in SHAPES.items():
        extra, bearing, compared = 0.0, 0.0, 0
        for _ in range(trials):
            while True:
                x, y = rng.uniform(-1.5, 1.5, size=2)
                if disc_obstacle_gap(x, y, BURGER.body_radius, obstacle) > 0.0:
                    break
            pose = (x, y, math.atan2(obstacle.y - y, obstacle.x - x) + rng.uniform(-1.5, 1.5))
            half, reach = rng.uniform(0.2, 1.6), rng.uniform(1.0, 3.0)
            (dk, bk), (dm, bm) = (make_simulator(b, [RobotPlacement(BURGER, *pose)], 0.02,
                                                 obstacles=[obstacle])
                                  .nearest_obstacle(0, -half, half, reach) for b in ("kinematic", "mujoco"))
            if math.isfinite(dk) and math.isfinite(dm):
                compared += 1
                extra, bearing = max(extra, (dm - dk) / dk), max(bearing, abs(bm - bk))
        print(f"  {name:15s} {compared:3d} compared: distance up to {100 * extra:.3f} % farther, "
              f"bearing within {bearing:.4f} rad")


if __name__ == "__main__":
    speed()
    agreement()
