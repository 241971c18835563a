"""Circular virtual-structure formation, seed 000 (14)-(15).

Every robot i ∈ {1..N} knows the pose (x_0 [m], y_0 [m], θ_0 [rad]) of a virtual leader and
its own place in the formation, given in polar coordinates (R_f [m], α_i [rad]) in the
leader's frame:

    b_i^des = R_f (cos α_i, sin α_i)                                     seed 000 (14)
    B_i^des = (x_0, y_0) + R_f (cos(θ_0 + α_i), sin(θ_0 + α_i))          seed 000 (15)

b_i^des is the desired local position [m] relative to the leader, B_i^des the desired
global position [m]. The leader sits at the centre of the formation circle.

How the virtual leader moves (a modelling choice; the slides say only that "the virtual
leader is modelled using (1)", starts at [x_d(0), y_d(0), 1.57], and that the controller
(18)-(19) is applied "∀i ∈ {0, 1, 2, …, N}", i.e. including i = 0):

- ``leader = "unicycle"`` (default, the faithful reading): the leader is a unicycle of
  seed 000 (1) driven by the same saturated tracking law (7)-(8) toward the reference
  (x_d(t), y_d(t)), with the same gains as the robots, integrated like the robots (RK4,
  command held over τ). It therefore lags the reference by about the equilibrium distance
  D* of (13), ≈ |v|/(η_v(v_max − |v|)) (≈ 0.15 m in Example 2). The controller
  (`formation_mj.control.controllers.s000_saturated`) runs this law; this module keeps the state.
- ``leader = "reference"``: the leader rides exactly on the reference, (x_0, y_0) =
  (x_d(t), y_d(t)) and θ_0 = atan2(ẏ_d, ẋ_d), the reference's heading (π/2 at t = 0 for
  the seeds' ellipses, which is the slides' 1.57).

``leader_pose`` defaults to (x_d(0), y_d(0), heading of the reference at t = 0).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from formation_mj.errors import ConfigError
from formation_mj.maths import rk4_unicycle
from formation_mj.validation import check_choice, check_keys, check_number

LEADER_MODELS = ("unicycle", "reference")


class CircularFormation:
    """N robots on a circle of radius R_f [m] around the virtual leader, at angles α_i [rad]
    measured in the leader's frame from its heading (seed 000 (14)-(15)).

    Args:
        radius: R_f [m] (> 0).
        angles: α_i [rad], one per robot, in robot order.
        leader_pose: initial (x_0, y_0, θ_0) of the virtual leader, or None for the
            reference's position and heading at t = 0.
        leader: ``"unicycle"`` or ``"reference"`` (see the module docstring).
    """

    kind = "circular"

    def __init__(self, radius: float, angles: Sequence[float],
                 leader_pose: Sequence[float] | None = None, leader: str = "unicycle"):
        self.radius = float(radius)
        self.angles = np.array([float(a) for a in angles])
        if not self.radius > 0 or self.angles.ndim != 1 or self.angles.size == 0:
            raise ValueError("CircularFormation needs radius > 0 and at least one angle")
        self.leader_pose = None if leader_pose is None else np.array([float(v) for v in leader_pose])
        if self.leader_pose is not None and self.leader_pose.shape != (3,):
            raise ValueError("leader_pose must be (x, y, theta)")
        if leader not in LEADER_MODELS:
            raise ValueError(f"leader must be one of {LEADER_MODELS}")
        self.leader = leader
        self._cos = np.cos(self.angles)
        self._sin = np.sin(self.angles)

    @property
    def n_robots(self) -> int:
        return int(self.angles.size)

    def local_offsets(self) -> np.ndarray:
        """b_i^des = R_f (cos α_i, sin α_i) [m], seed 000 (14); shape [N, 2]."""
        return self.radius * np.stack([self._cos, self._sin], axis=1)

    def targets(self, leader_pose) -> np.ndarray:
        """B_i^des = (x_0, y_0) + R_f (cos(θ_0 + α_i), sin(θ_0 + α_i)) [m], seed 000 (15);
        shape [N, 2]. ``leader_pose`` is (x_0, y_0, θ_0)."""
        x0, y0, th0 = float(leader_pose[0]), float(leader_pose[1]), float(leader_pose[2])
        c, s = math.cos(th0), math.sin(th0)
        out = np.empty((self.angles.size, 2))
        # cos(θ0 + α) = cos θ0 cos α − sin θ0 sin α, sin(θ0 + α) = sin θ0 cos α + cos θ0 sin α
        out[:, 0] = x0 + self.radius * (c * self._cos - s * self._sin)
        out[:, 1] = y0 + self.radius * (s * self._cos + c * self._sin)
        return out

    def targets_batch(self, leader_poses: np.ndarray) -> np.ndarray:
        """`targets` of B leader poses [B, 3] at once: [B, N, 2] (in m), seed 000 (15), with
        numpy's cos/sin (the batched environments compute every copy with this one
        function, so a copy equals the single environment bit for bit)."""
        leader = np.asarray(leader_poses, dtype=float)
        c, s = np.cos(leader[:, 2:3]), np.sin(leader[:, 2:3])
        out = np.empty((leader.shape[0], self.angles.size, 2))
        out[..., 0] = leader[:, 0:1] + self.radius * (c * self._cos - s * self._sin)
        out[..., 1] = leader[:, 1:2] + self.radius * (s * self._cos + c * self._sin)
        return out

    def initial_leader_pose(self, reference) -> np.ndarray:
        """``leader_pose`` if given, else (x_d(0), y_d(0), heading of the reference at 0)."""
        if self.leader_pose is not None:
            return self.leader_pose.copy()
        p = reference.position(0.0)
        return np.array([p[0], p[1], float(reference.heading(0.0))])

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "radius": self.radius, "angles": self.angles.tolist(),
                "leader_pose": None if self.leader_pose is None else self.leader_pose.tolist(),
                "leader": self.leader}

    def __repr__(self) -> str:
        return (f"CircularFormation(radius={self.radius:g}, angles={self.angles.tolist()}, "
                f"leader={self.leader!r})")


class VirtualLeader:
    """State of the virtual leader (x_0 [m], y_0 [m], θ_0 [rad], θ_0 not wrapped).

    ``model = "unicycle"``: `advance` integrates seed 000 (1) over ``dt`` with the given
    (v, ω) held (RK4, as `formation_mj.physics.kinematic_backend`). ``model = "reference"``: `track` puts
    it on the reference at time t with θ_0 = the reference's heading.
    """

    def __init__(self, reference, initial_pose, model: str = "unicycle"):
        self.reference = reference
        self.model = check_choice("formation.leader", model, LEADER_MODELS)
        self.initial_pose = np.array(initial_pose, dtype=float)
        self.reset()

    def reset(self) -> None:
        self.pose = self.initial_pose.copy()
        self.time = 0.0

    def advance(self, v: float, omega: float, dt: float) -> None:
        x, y, th = rk4_unicycle(self.pose[0], self.pose[1], self.pose[2], v, omega, dt)
        self.pose = np.array([x, y, th], dtype=float)
        self.time += dt

    def track(self, t: float) -> None:
        p = self.reference.position(t)
        self.pose = np.array([p[0], p[1], float(self.reference.heading(t))])
        self.time = t


def _numbers(field: str, value: Any, length: int | None = None) -> list[float]:
    if not isinstance(value, (list, tuple)) or (length is not None and len(value) != length):
        what = f"a list of {length} numbers" if length is not None else "a list of numbers"
        raise ConfigError(field, f"expected {what}, got {value!r}")
    return [check_number(f"{field}[{i}]", v, -math.inf, math.inf) for i, v in enumerate(value)]


def make_formation(table: Mapping[str, Any], n_robots: int, field: str = "formation") -> CircularFormation:
    """Build the formation from its scenario table (strict keys).

    Keys: ``kind = "circular"`` (required), ``radius`` R_f [m] (> 0, required), ``angles``
    α_i [rad] (one per robot; default evenly spaced 2π i/N, as in seed 000 Examples 2, 3),
    ``leader_pose`` [x, y, θ] (optional), ``leader`` (``"unicycle"`` default or
    ``"reference"``). Raises `ConfigError` naming e.g. ``formation.angles``.
    """
    if not isinstance(table, Mapping):
        raise ConfigError(field, f"expected a table, got {table!r}")
    table = dict(table)
    check_keys(field, table, ("kind", "radius", "angles", "leader_pose", "leader"))
    if "kind" not in table:
        raise ConfigError(f"{field}.kind", "missing required key; allowed: circular")
    check_choice(f"{field}.kind", table["kind"], ("circular",))
    if "radius" not in table:
        raise ConfigError(f"{field}.radius", "missing required key")
    radius = check_number(f"{field}.radius", table["radius"], 0.0, math.inf, low_inclusive=False)
    if "angles" in table:
        angles = _numbers(f"{field}.angles", table["angles"])
        if len(angles) != n_robots:
            raise ConfigError(f"{field}.angles",
                              f"{len(angles)} angles given for {n_robots} robots; need one per robot")
    else:
        angles = [2.0 * math.pi * i / n_robots for i in range(n_robots)]
    leader_pose = table.get("leader_pose")
    if leader_pose is not None:
        leader_pose = _numbers(f"{field}.leader_pose", leader_pose, 3)
    leader = check_choice(f"{field}.leader", table.get("leader", "unicycle"), LEADER_MODELS)
    return CircularFormation(radius, angles, leader_pose, leader)
