"""The formations of ``follow_v0``, each in the terms of one leader–follower controller family.

Robot 0 is the leader, robots 1 … N the followers. Each follower's desired place is a function
of the robots' *actual* poses (x [m], y [m], θ [rad]), in one of four families:

- ``lpsi`` (seed 001 (4.12)-(4.13), with the offset c = 0): follower i at distance l_i and
  bearing ψ_i in the frame of the robot it follows, j:
  place_i = p_j + l_i (cos(θ_j + ψ_i), sin(θ_j + ψ_i)).
- ``dphi`` (seed 002 Definition 3, (2)): the robot it follows seen at distance d_i and angle
  φ_i in the follower's OWN frame: place_i = p_j − d_i (cos(θ_i + φ_i), sin(θ_i + φ_i)).
- ``offset`` (seed 003 (5)): a fixed displacement (d_x, d_y) in the GLOBAL frame behind the
  robot it follows: place_i = p_j − (d_x, d_y).
- ``ll`` (seed 001 (4.16)-(4.18)): the first follower keeps l–ψ to the leader (it has only one
  robot ahead of it); follower k ≥ 1 (robot k + 1) keeps the distances l13_k from robot k − 1
  and l23_k from robot k, its two leaders: the intersection of the two circles that lies
  behind them (the smaller projection on their mean heading); where the circles do not meet,
  the point on the line through the two leaders that splits the gap in proportion.

`FollowFormation.places` computes them; `FollowFormation.nominal` lays out the formation at
zero error behind a leader pose (every robot with the leader's heading).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from formation_mj.errors import ConfigError

__all__ = ["FAMILIES", "FollowFormation", "circle_intersection_behind"]

FAMILIES = ("lpsi", "ll", "dphi", "offset")


def circle_intersection_behind(p1: np.ndarray, r1: float, p2: np.ndarray, r2: float,
                               heading: float) -> np.ndarray:
    """The point at distance r1 [m] from p1 and r2 [m] from p2 that lies behind them along
    ``heading`` [rad] (the smaller projection on (cos, sin) of it); where the circles do not
    meet, the point on the line p1–p2 that splits the gap in proportion to r1 : r2."""
    gap = p2 - p1
    dist = math.hypot(gap[0], gap[1])
    if dist < 1e-12:
        return p1 - r1 * np.array([math.cos(heading), math.sin(heading)])
    u = gap / dist
    a = (r1 * r1 - r2 * r2 + dist * dist) / (2.0 * dist)
    h2 = r1 * r1 - a * a
    if h2 < 0.0:
        return p1 + u * (dist * r1 / (r1 + r2))
    normal = np.array([-u[1], u[0]])
    back = np.array([math.cos(heading), math.sin(heading)])
    side = -1.0 if normal @ back > 0.0 else 1.0
    return p1 + a * u + side * math.sqrt(h2) * normal


@dataclass(frozen=True)
class FollowFormation:
    """One family's formation for N followers.

    Attributes:
        family: one of `FAMILIES`.
        follows: [N] robot index each follower follows; below its own index (ll: the chain,
            robot i for follower i, its second leader).
        first: [N] the family's first parameter per follower: l [m] (lpsi), d [m] (dphi),
            d_x [m] (offset); for ll follower 0's l and then l13 [m].
        second: [N] ψ [rad] (lpsi), φ [rad] (dphi), d_y [m] (offset); for ll follower 0's ψ
            and then l23 [m].
    """

    family: str
    follows: tuple[int, ...]
    first: tuple[float, ...]
    second: tuple[float, ...]

    @property
    def n(self) -> int:
        return len(self.follows)

    def second_leader(self, i: int) -> int:
        """ll, follower ``i`` ≥ 1 (robot i + 1): robot i − 1, its first leader (l13) besides
        the robot it follows, robot i (l23); else −1."""
        return i - 1 if self.family == "ll" and i >= 1 else -1

    def law(self, i: int) -> str:
        """The law follower ``i`` keeps: the family's, except ll's first follower (lpsi)."""
        return "lpsi" if self.family == "ll" and i == 0 else self.family

    def place(self, i: int, poses: np.ndarray) -> np.ndarray:
        """Follower ``i``'s (robot i + 1) desired place [2] from ``poses`` [N+1, 3]."""
        j, a, b = self.follows[i], self.first[i], self.second[i]
        lead = poses[j]
        law = self.law(i)
        if law == "lpsi":
            angle = lead[2] + b
            return lead[:2] + a * np.array([math.cos(angle), math.sin(angle)])
        if law == "dphi":
            angle = poses[i + 1, 2] + b
            return lead[:2] - a * np.array([math.cos(angle), math.sin(angle)])
        if law == "offset":
            return lead[:2] - np.array([a, b])
        first = poses[self.second_leader(i)]  # robot i − 1, at l13 = a; lead: robot i, at l23 = b
        mean = math.atan2(math.sin(lead[2]) + math.sin(first[2]),
                          math.cos(lead[2]) + math.cos(first[2]))
        return circle_intersection_behind(first[:2], a, lead[:2], b, mean)

    def places(self, poses: np.ndarray) -> np.ndarray:
        """[N, 2] every follower's desired place from the robots' actual poses [N+1, 3]."""
        return np.array([self.place(i, poses) for i in range(self.n)])

    def nominal(self, leader_pose) -> np.ndarray:
        """[N+1, 3]: the formation at zero error, every robot with the leader's heading."""
        poses = np.empty((self.n + 1, 3))
        poses[0] = leader_pose
        for i in range(self.n):
            poses[i + 1, 2] = leader_pose[2]
            poses[i + 1, :2] = self.place(i, poses)
        return poses

    def check(self, robot_radius: float, field: str) -> None:
        """`ConfigError` when two robots of the nominal formation would overlap (centres
        closer than 2.2 robot radii)."""
        poses = self.nominal((0.0, 0.0, 0.0))
        xy = poses[:, :2]
        for a in range(len(xy)):
            for b in range(a):
                gap = float(np.hypot(*(xy[a] - xy[b])))
                if gap < 2.2 * robot_radius:
                    name = lambda r: "the leader" if r == 0 else f"follower_{r - 1}"  # noqa: E731
                    raise ConfigError(field, f"{name(b)} and {name(a)} would be {gap:.3g} m apart "
                                             f"in the {self.family} formation, closer than 2.2 "
                                             f"robot radii ({2.2 * robot_radius:.3g} m)")
