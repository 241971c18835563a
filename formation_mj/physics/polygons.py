"""Planar polygons for polygonal obstacles: validation, convex decomposition and the exact
queries the kinematic backend needs (point inside, distance to a disc, ray and segment
crossings). numpy and `math` only; imports nothing of the package but its errors.

A polygon is an array [n, 2] of vertices (x [m], y [m]) in order, its last vertex joined to
the first. `check_polygon` accepts a simple polygon — convex or not, clockwise or
counter-clockwise — and returns it counter-clockwise; everything else here assumes that.
`convex_pieces` splits it into convex polygons (ear clipping into triangles, then merging
neighbours while the union stays convex: Hertel–Mehlhorn, at most four times the fewest
pieces), which is what the MuJoCo scene needs: MuJoCo collides with the convex hull of a
mesh, so a non-convex prism is built from convex prisms.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from formation_mj.errors import ConfigError

MIN_VERTICES = 3
# More vertices than any hand-written obstacle needs; validation is O(n²) and each convex
# piece becomes a MuJoCo mesh, so an unbounded count would only cost.
MAX_VERTICES = 64
# |vertex coordinate| [m] in the obstacle's own frame: the bound on the other kinds' sizes.
MAX_VERTEX_COORDINATE = 100.0
# The shortest edge [m]: shorter is a repeated vertex (1 mm is far below any robot's size).
MIN_EDGE = 1e-3
# |sin| of the corner angle below which a vertex counts as collinear with its neighbours
# (a straight corner adds nothing; a folded-back one makes the outline overlap itself).
MIN_CORNER_SINE = 1e-6
# The smallest area [m²]: 1 mm x 1 m; MuJoCo refuses meshes of (almost) no volume.
MIN_AREA = 1e-6


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def signed_area(poly: np.ndarray) -> float:
    """Area [m²] of the polygon, positive when its vertices run counter-clockwise."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _segments_touch(p1, p2, q1, q2, tol: float) -> bool:
    """Whether the closed segments p1p2 and q1q2 intersect or come within ``tol`` [m]."""
    d1, d2 = p2 - p1, q2 - q1
    denom = _cross(d1[0], d1[1], d2[0], d2[1])
    r = q1 - p1
    if abs(denom) > 1e-15:
        s = _cross(r[0], r[1], d2[0], d2[1]) / denom
        u = _cross(r[0], r[1], d1[0], d1[1]) / denom
        if 0.0 <= s <= 1.0 and 0.0 <= u <= 1.0:
            return True
    # no proper crossing (or parallel): the closest approach is at one of the four ends
    return min(_point_segment_distance(p1, q1, q2), _point_segment_distance(p2, q1, q2),
               _point_segment_distance(q1, p1, p2), _point_segment_distance(q2, p1, p2)) < tol


def _point_segment_distance(p, a, b) -> float:
    d = b - a
    t = float(np.clip(np.dot(p - a, d) / np.dot(d, d), 0.0, 1.0))
    return float(math.hypot(*(a + t * d - p)))


def check_polygon(field: str, vertices: Any) -> np.ndarray:
    """The vertices [n, 2] (m) of a simple polygon, counter-clockwise; `ConfigError` on
    ``field`` unless ``vertices`` is a sequence of `MIN_VERTICES` to `MAX_VERTICES` finite
    (x, y) pairs within `MAX_VERTEX_COORDINATE` whose outline does not cross or touch itself,
    without repeated (edges shorter than `MIN_EDGE`) or collinear vertices, enclosing at
    least `MIN_AREA`. The first vertex is not repeated at the end."""
    allowed = (f"a list of {MIN_VERTICES} to {MAX_VERTICES} [x, y] pairs (m, |x|, |y| <= "
               f"{MAX_VERTEX_COORDINATE:g}) tracing a simple polygon (convex or not, either "
               "direction) whose edges do not cross or touch")
    if isinstance(vertices, (str, bytes)) or not isinstance(vertices, Sequence):
        raise ConfigError(field, f"expected {allowed}, got {vertices!r}")
    if not MIN_VERTICES <= len(vertices) <= MAX_VERTICES:
        raise ConfigError(field, f"{len(vertices)} vertices; expected {allowed}")
    points = []
    for k, v in enumerate(vertices):
        if (isinstance(v, (str, bytes)) or not isinstance(v, Sequence) or len(v) != 2
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in v)):
            raise ConfigError(field, f"vertex {k} is {v!r}; expected an [x, y] pair of numbers")
        x, y = float(v[0]), float(v[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ConfigError(field, f"vertex {k} ({v[0]!r}, {v[1]!r}) is not finite")
        if max(abs(x), abs(y)) > MAX_VERTEX_COORDINATE:
            raise ConfigError(field, f"vertex {k} ({x:g}, {y:g}) is beyond "
                                     f"{MAX_VERTEX_COORDINATE:g} m of the obstacle's position")
        points.append((x, y))
    poly = np.array(points, dtype=float)
    n = len(poly)
    for k in range(n):
        if math.hypot(*(poly[(k + 1) % n] - poly[k])) < MIN_EDGE:
            what = (f"vertex {k} repeats vertex 0 (the outline closes by itself)" if k + 1 == n
                    else f"vertex {k + 1} repeats vertex {k}")
            raise ConfigError(field, f"{what}: edges must be at least {MIN_EDGE * 1e3:g} mm long")
    for k in range(n):
        a, b, c = poly[k - 1], poly[k], poly[(k + 1) % n]
        e1, e2 = b - a, c - b
        sine = _cross(e1[0], e1[1], e2[0], e2[1]) / (math.hypot(*e1) * math.hypot(*e2))
        if abs(sine) < MIN_CORNER_SINE:
            raise ConfigError(field, f"vertex {k} ({b[0]:g}, {b[1]:g}) is collinear with its "
                                     "neighbours (a straight or folded-back corner): remove it")
    for k in range(n):
        for j in range(k + 2, n):
            if k == 0 and j == n - 1:
                continue  # adjacent through the closing edge
            if _segments_touch(poly[k], poly[k + 1], poly[j], poly[(j + 1) % n], 1e-9):
                raise ConfigError(field, f"edge {k}-{k + 1} crosses or touches edge "
                                         f"{j}-{(j + 1) % n}: the polygon intersects itself; "
                                         f"expected {allowed}")
    area = signed_area(poly)
    if abs(area) < MIN_AREA:
        raise ConfigError(field, f"area {abs(area):.3g} m² is below {MIN_AREA:g} m²")
    return poly if area > 0 else poly[::-1].copy()


def is_convex(poly: np.ndarray, tol: float = 1e-12) -> bool:
    """Whether the counter-clockwise polygon turns left (or goes straight) at every vertex."""
    e = np.roll(poly, -1, axis=0) - poly
    turn = _cross(e[:, 0], e[:, 1], np.roll(e[:, 0], -1), np.roll(e[:, 1], -1))
    return bool(np.all(turn >= -tol))


def _in_triangle(p, a, b, c) -> bool:
    """p inside or on the counter-clockwise triangle abc."""
    eps = -1e-12
    return (_cross(*(b - a), *(p - a)) >= eps and _cross(*(c - b), *(p - b)) >= eps
            and _cross(*(a - c), *(p - c)) >= eps)


def triangulate(poly: np.ndarray) -> list[tuple[int, int, int]]:
    """Ear clipping of a simple counter-clockwise polygon: n − 2 triangles (vertex indices,
    counter-clockwise)."""
    remaining = list(range(len(poly)))
    triangles: list[tuple[int, int, int]] = []
    while len(remaining) > 3:
        m = len(remaining)
        for k in range(m):
            i, j, l = remaining[k - 1], remaining[k], remaining[(k + 1) % m]
            a, b, c = poly[i], poly[j], poly[l]
            if _cross(*(b - a), *(c - b)) <= 0.0:
                continue  # a reflex (or straight) corner is no ear
            if any(_in_triangle(poly[q], a, b, c) for q in remaining if q not in (i, j, l)):
                continue
            triangles.append((i, j, l))
            del remaining[k]
            break
        else:  # cannot happen for a simple polygon (two-ears theorem); rounding guard
            raise ValueError("ear clipping found no ear: the polygon is not simple")
    i, j, l = remaining  # the last three
    triangles.append((i, j, l))
    return triangles


def convex_pieces(poly: np.ndarray) -> list[np.ndarray]:
    """Convex polygons (each [k, 2], counter-clockwise) whose union is the simple
    counter-clockwise polygon ``poly``: the polygon itself when it is convex, else its
    ear-clipping triangles merged across shared diagonals while the merged piece stays
    convex (Hertel–Mehlhorn)."""
    if is_convex(poly):
        return [poly.copy()]
    pieces = [list(t) for t in triangulate(poly)]
    merged = True
    while merged:
        merged = False
        for a in range(len(pieces)):
            for b in range(a + 1, len(pieces)):
                union = _merge(pieces[a], pieces[b])
                if union is not None and is_convex(poly[union]):
                    pieces[a] = union
                    del pieces[b]
                    merged = True
                    break
            if merged:
                break
    return [poly[p] for p in pieces]


def _merge(p: list[int], q: list[int]) -> list[int] | None:
    """The piece p ∪ q (vertex indices, counter-clockwise) if they share an edge, else None."""
    for k in range(len(p)):
        u, v = p[k], p[(k + 1) % len(p)]  # edge u→v of p is v→u in q
        if v in q:
            j = q.index(v)
            if q[(j + 1) % len(q)] == u:
                # p from v round to u, then q's vertices strictly between u and v
                p_part = p[k + 1:] + p[:k + 1]  # starts at v, ends at u
                qi = q.index(u)
                q_part = []
                step = (qi + 1) % len(q)
                while q[step] != v:
                    q_part.append(q[step])
                    step = (step + 1) % len(q)
                return p_part + q_part
    return None


def point_in_polygon(x: float, y: float, poly: np.ndarray) -> bool:
    """Whether (x, y) lies inside the polygon (crossing number; the boundary may go either
    way)."""
    px, py = poly[:, 0], poly[:, 1]
    qx, qy = np.roll(px, -1), np.roll(py, -1)
    straddles = (py > y) != (qy > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        cross_x = px + (y - py) * (qx - px) / (qy - py)
    return bool(np.count_nonzero(straddles & (x < cross_x)) % 2)


def boundary_distance(x: float, y: float, poly: np.ndarray) -> float:
    """Distance [m] from (x, y) to the polygon's outline."""
    a = poly
    d = np.roll(poly, -1, axis=0) - a
    rel = np.array([x, y]) - a
    t = np.clip(np.einsum("ij,ij->i", rel, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    gap = rel - t[:, None] * d
    return float(np.sqrt(np.min(np.einsum("ij,ij->i", gap, gap))))


def disc_polygon_gap(x: float, y: float, radius: float, poly: np.ndarray) -> float:
    """Distance [m] between a disc (centre (x, y), ``radius``) and the polygon's area,
    negative when they overlap (minus the depth of the centre inside, less the radius)."""
    d = boundary_distance(x, y, poly)
    return (-d if point_in_polygon(x, y, poly) else d) - radius


def ray_edges(origin: np.ndarray, direction: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances [m] (>= 0) along the unit ``direction`` at which the ray from ``origin``
    crosses the segments a→b ([E, 2] each); inf where it misses one."""
    d = b - a
    rel = a - origin
    denom = _cross(direction[0], direction[1], d[:, 0], d[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        s = _cross(rel[:, 0], rel[:, 1], d[:, 0], d[:, 1]) / denom
        u = _cross(rel[:, 0], rel[:, 1], direction[0], direction[1]) / denom
    hit = (np.abs(denom) > 1e-15) & (s >= 0.0) & (u >= 0.0) & (u <= 1.0)
    return np.where(hit, s, math.inf)


def segment_crosses_polygon(p: np.ndarray, q: np.ndarray, poly: np.ndarray) -> bool:
    """Whether the segment p→q meets the polygon's area (crosses an edge, or starts or ends
    inside)."""
    if point_in_polygon(p[0], p[1], poly) or point_in_polygon(q[0], q[1], poly):
        return True
    length = float(math.hypot(*(q - p)))
    if length == 0.0:
        return False
    s = ray_edges(p, (q - p) / length, poly, np.roll(poly, -1, axis=0))
    return bool(np.any(s <= length))
