"""What a simulated world holds: the arena's size, robots at their initial poses, a payload,
static obstacles, and what touches what (`Collisions`).

Plain frozen dataclasses below every backend, the scene composition and the scenario loader,
so that each of them can describe a world without importing another.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np

from formation_mj.errors import ConfigError
from formation_mj.physics.polygons import check_polygon
from formation_mj.physics.robots import RobotSpec
from formation_mj.validation import (
    check_array_of_tables,
    check_choice,
    check_keys,
    check_number,
    check_vector,
    type_name,
)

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


OBSTACLE_KINDS: tuple[str, ...] = ("box", "cylinder", "wall", "polygon")
# How many half sizes each kind takes (`Obstacle.size`).
OBSTACLE_SIZES = {"box": 3, "cylinder": 2, "wall": 3, "polygon": 1}
# The largest half size [m] of an obstacle: far beyond any arena, far below float trouble.
MAX_OBSTACLE_SIZE = 100.0


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle, posed by (x [m], y [m], yaw [rad]) like a robot. ``kind`` is

    - ``box``: ``size`` = half sizes (x, y, z) [m];
    - ``cylinder``: ``size`` = (radius, half height) [m];
    - ``wall``: a thin box, ``size`` = (half length, half thickness, half height) [m];
    - ``polygon``: a vertical prism over a simple polygon, convex or not: ``vertices`` =
      ((x, y), ...) [m] in the obstacle's own frame (rotated by ``yaw``, then moved to
      (x, y)), in either direction, the first not repeated at the end; ``size`` =
      (half height,) [m]. `formation_mj.physics.polygons.check_polygon` says what is
      allowed.

    Every obstacle stands on the floor (its bottom at z = 0). `check_obstacle` validates
    one; the backends and the scene builder call it."""

    kind: Literal["box", "cylinder", "wall", "polygon"]
    size: tuple[float, ...]
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    vertices: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        # vertices given as lists or an array become tuples, so that an obstacle stays
        # hashable (the kinematic ray casts cache outlines by obstacle); what cannot be
        # read as pairs is left as given for `check_obstacle` to refuse by name
        try:
            vertices = tuple((float(x), float(y)) for x, y in self.vertices)
        except (TypeError, ValueError):
            return
        object.__setattr__(self, "vertices", vertices)

    @property
    def half_height(self) -> float:
        """Half its height [m] (the last size)."""
        return float(self.size[-1])

    def outline(self) -> np.ndarray | None:
        """Its footprint's vertices [n, 2] (x, y) [m] in the world frame, counter-clockwise:
        the rectangle of a box or wall, the polygon of a polygon; None for a cylinder."""
        if self.kind == "cylinder":
            return None
        if self.kind == "polygon":
            local = check_polygon("vertices", self.vertices)
        else:
            hx, hy = self.size[0], self.size[1]
            local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]], dtype=float)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.column_stack([self.x + c * local[:, 0] - s * local[:, 1],
                                self.y + s * local[:, 0] + c * local[:, 1]])


def check_obstacle(field: str, obstacle: Obstacle) -> None:
    """`ConfigError` on ``<field>.kind``, ``.size`` or ``.vertices`` unless ``obstacle`` is
    one of `OBSTACLE_KINDS` with `OBSTACLE_SIZES` finite half sizes in (0, 100] m and, for a
    polygon (only), valid ``vertices`` (`check_polygon`); its pose must be finite."""
    if obstacle.kind not in OBSTACLE_SIZES:
        raise ConfigError(f"{field}.kind", f"unknown kind {obstacle.kind!r}; allowed: "
                                           f"{', '.join(OBSTACLE_KINDS)}")
    nsize = OBSTACLE_SIZES[obstacle.kind]
    size = list(obstacle.size)
    if (len(size) != nsize or not all(isinstance(s, (int, float)) and math.isfinite(s)
                                      and 0 < s <= MAX_OBSTACLE_SIZE for s in size)):
        what = {"box": "half sizes x, y, z", "cylinder": "radius, half height",
                "wall": "half length, half thickness, half height",
                "polygon": "the half height"}[obstacle.kind]
        raise ConfigError(f"{field}.size", f"a {obstacle.kind} needs {nsize} number(s) in "
                                           f"(0, {MAX_OBSTACLE_SIZE:g}] m ({what}), got {size}")
    for name in ("x", "y", "yaw"):
        if not math.isfinite(getattr(obstacle, name)):
            raise ConfigError(f"{field}.{name}", f"{getattr(obstacle, name)!r} is not finite")
    if obstacle.kind == "polygon":
        check_polygon(f"{field}.vertices", obstacle.vertices)
    elif obstacle.vertices:
        raise ConfigError(f"{field}.vertices", f"only a polygon has vertices; a {obstacle.kind} "
                                               "is given by its size")


def check_obstacles(obstacles: Sequence[Obstacle], field: str = "obstacles") -> None:
    """`check_obstacle` on each, naming ``obstacles[k]``."""
    for k, obstacle in enumerate(obstacles):
        check_obstacle(f"{field}[{k}]", obstacle)


class Collisions(NamedTuple):
    """Contacts at one instant: ``robots`` pairs (i, j) with i < j, ``obstacles`` pairs
    (robot i, obstacle k), both sorted."""

    robots: tuple[tuple[int, int], ...] = ()
    obstacles: tuple[tuple[int, int], ...] = ()

    def __bool__(self) -> bool:
        return bool(self.robots or self.obstacles)


# --- obstacles from tables (a scenario's [[obstacles]], an env's ``obstacles`` keyword) -------
OBSTACLE_KEYS = ("kind", "size", "position", "yaw", "vertices")
# |x|, |y| of robots and obstacles [m]: the world's edge (`WORLD_HALF_SIZE` says why 10 km).
# The MuJoCo backend also refuses robots off its 50 m floor when it is built.
MAX_COORDINATE = WORLD_HALF_SIZE
# |θ| and |yaw| [rad]: one turn either way. A larger heading is almost always degrees written
# as radians (90 for a quarter turn).
MAX_ANGLE = 2.0 * math.pi


def check_position(field: str, xy: tuple[float, ...]) -> None:
    """x, y [m] (finite) within `MAX_COORDINATE` of the origin (``field[0]``, ``field[1]``)."""
    for i, v in enumerate(xy):
        if abs(v) > MAX_COORDINATE:
            raise ConfigError(f"{field}[{i}]", f"{v:g} m is outside the allowed range "
                                               f"[-{MAX_COORDINATE:g}, {MAX_COORDINATE:g}] m")


def check_angle(field: str, value: float) -> float:
    """An angle [rad] (finite) within one turn either way (`MAX_ANGLE`)."""
    if abs(value) > MAX_ANGLE:
        raise ConfigError(field, f"{value:g} rad is more than one turn; allowed [-2π, 2π] rad "
                                 f"(degrees? {value:g}° is {math.radians(value):.6g} rad)")
    return value


def obstacles_from_tables(value: Any, where: str = "obstacles") -> tuple[Obstacle, ...]:
    """Obstacles from an array of tables (a scenario's ``[[obstacles]]``, or an env's
    ``obstacles`` keyword: keys `OBSTACLE_KEYS`); `ConfigError` naming ``<where>[k].<key>``."""
    obstacles = []
    for i, table in enumerate(check_array_of_tables(where, value)):
        field = f"{where}[{i}]"
        check_keys(field, table, OBSTACLE_KEYS)
        for key in ("kind", "size"):
            if key not in table:
                raise ConfigError(f"{field}.{key}", "missing required key")
        kind = check_choice(f"{field}.kind", table["kind"], OBSTACLE_SIZES)
        size = check_vector(f"{field}.size", table["size"], OBSTACLE_SIZES[kind], 0.0, MAX_OBSTACLE_SIZE,
                       low_inclusive=False)
        x, y = check_vector(f"{field}.position", table.get("position", [0.0, 0.0]), 2)
        check_position(f"{field}.position", (x, y))
        yaw = check_angle(f"{field}.yaw", check_number(f"{field}.yaw", table.get("yaw", 0.0)))
        vertices: tuple[tuple[float, float], ...] = ()
        if kind == "polygon":
            if "vertices" not in table:
                raise ConfigError(f"{field}.vertices", "missing required key (a polygon's "
                                                       "[[x, y], ...] in its own frame, m)")
            raw = table["vertices"]
            if not isinstance(raw, list):
                raise ConfigError(f"{field}.vertices", f"expected an array of [x, y] pairs, got "
                                                       f"{type_name(raw)} {raw!r}")
            vertices = tuple(check_vector(f"{field}.vertices[{k}]", v, 2) for k, v in enumerate(raw))
        elif "vertices" in table:
            raise ConfigError(f"{field}.vertices", f"only kind = \"polygon\" takes vertices; a "
                                                   f"{kind} is given by its size")
        obstacle = Obstacle(kind=kind, size=size, x=x, y=y, yaw=yaw, vertices=vertices)
        check_obstacle(field, obstacle)  # a polygon's outline: simple, not degenerate
        check_obstacle_extent(field, obstacle)
        obstacles.append(obstacle)
    return tuple(obstacles)


def check_obstacle_extent(field: str, obstacle: Obstacle) -> None:
    """Every point of the obstacle's footprint within `MAX_COORDINATE` of the origin, as
    robots are (a vertex far out would be a world beyond the world's edge)."""
    outline = obstacle.outline()
    if outline is None:
        reach = np.array([[abs(obstacle.x) + obstacle.size[0], abs(obstacle.y) + obstacle.size[0]]])
    else:
        reach = np.abs(outline)
    if np.any(reach > MAX_COORDINATE):
        raise ConfigError(f"{field}.position", f"the {obstacle.kind} reaches beyond the world's "
                                               f"edge (|x|, |y| <= {MAX_COORDINATE:g} m)")
