"""What a simulated world holds: the arena's size, robots at their initial poses, a payload,
static obstacles, and what touches what (`Collisions`).

Plain frozen dataclasses below every backend, the scene composition and the scenario loader,
so that each of them can describe a world without importing another.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

from formation_mj.physics.robots import RobotSpec

# Half the side of the square floor [m], centred on the origin: the plane's size in
# assets/arenas/floor.xml (the scene builder writes it from here). MuJoCo collides with a
# plane as if it were infinite; a robot past this edge has left the arena
# (formation_mj.physics.monitor). The shipped scenarios stay within 14 m.
ARENA_HALF_SIZE = 25.0
# Half the side of the world [m]: how far from the origin anything may be placed in a
# scenario, and where the kinematic backend's ideal unicycles (which need no floor: the
# papers simulate them in the open plane) count as gone. 10 km is hundreds of times the
# extent of any shipped scenario, still resolved to 2e-12 m in float64, and far below where
# squares of errors overflow (a pose of 1e300 did) or MuJoCo calls a position bad (1e10).
WORLD_HALF_SIZE = 1.0e4


@dataclass(frozen=True)
class RobotPlacement:
    """A robot of a given type at an initial pose (x [m], y [m], θ [rad])."""

    spec: RobotSpec
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0


@dataclass(frozen=True)
class PayloadSpec:
    """A box carried on the top plates of ``carriers`` (robot indices).

    ``size`` is the full box size (x, y, z) [m]; mass and friction come from `Conditions`.
    The box starts centred over the carriers' mean position at rest on their plates.
    """

    size: tuple[float, float, float] = (0.6, 0.6, 0.1)
    carriers: tuple[int, ...] = ()


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle. ``kind`` is ``box`` (size = half sizes x, y, z), ``cylinder``
    (size = radius, half height) or ``wall`` (a thin box: size = half length, half
    thickness, half height). Pose (x, y, yaw)."""

    kind: Literal["box", "cylinder", "wall"]
    size: tuple[float, ...]
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0


class Collisions(NamedTuple):
    """Contacts at one instant: ``robots`` pairs (i, j) with i < j, ``obstacles`` pairs
    (robot i, obstacle k), both sorted."""

    robots: tuple[tuple[int, int], ...] = ()
    obstacles: tuple[tuple[int, int], ...] = ()

    def __bool__(self) -> bool:
        return bool(self.robots or self.obstacles)
