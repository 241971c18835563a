"""The controller interface every formation controller shares.

A controller is built from its scenario parameters, ``reset`` once per run with the
number of robots and its control step, then called once per control step with what it
may observe. It keeps its own memory (e.g. the previous θ_d of seed 000 (6)) and returns
the unicycle command it wants, before any saturation by the robot.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np


@dataclass
class Observation:
    """What a controller sees at time ``t`` [s].

    Attributes:
        t: time [s].
        poses: [N, 3] (x, y, θ) each robot measures of itself — truth, or its odometry
            (seed 001 (2.1)-(2.2)) when the scenario's ``[effects.encoders]`` is on.
        velocities: [N, 2] measured (v, ω) of every robot.
        extras: ``received`` [N, N, 5] (row i: what robot i knows of every robot, from
            messages), ``fresh`` [N, N] bool (a message from j reached i at this update), and
            ``ranges`` [N, 3] (front, left, right) [m] for controllers with ``needs_ranges``.
    """

    t: float
    poses: np.ndarray
    velocities: np.ndarray
    extras: dict[str, Any] = field(default_factory=dict)

    def known(self, i: int, j: int) -> np.ndarray:
        """(x, y, θ, v, ω) of robot ``j`` as robot ``i`` knows it: from the last message of j
        that reached i (``extras["received"]``, with the real-robot channel of seed 001), else
        robot j's measured state now."""
        received = self.extras.get("received")
        if received is not None:
            return received[i, j]
        return np.concatenate([self.poses[j], self.velocities[j]])


@dataclass
class ControlOutput:
    """What a controller returns.

    Attributes:
        cmd: [N, 2] (v [m/s], ω [rad/s]) wanted by the controller (before saturation).
        target: [N, 2] each robot's desired position (x, y) at this step [m].
        info: named per-robot diagnostics, each an array of length N (e.g. ``e_theta``).
    """

    cmd: np.ndarray
    target: np.ndarray
    info: dict[str, np.ndarray] = field(default_factory=dict)


class Controller(ABC):
    """Base class. Subclasses set ``name`` and ``equations`` and implement the three hooks."""

    name: ClassVar[str]
    equations: ClassVar[str] = ""
    needs_ranges: ClassVar[bool] = False  # the runner then passes extras["ranges"]

    def leaders_of(self, i: int) -> tuple[int, ...]:
        """The robots whose messages robot ``i`` needs. When one of them is lost, the runner
        skips robot i's update and holds its previous command (seed 001 sec. 4.2.2)."""
        return ()

    @classmethod
    @abstractmethod
    def from_table(cls, table, reference, formation, robots, field: str = "controller") -> "Controller":
        """Build from a scenario's ``[controller]`` table (``name`` plus parameters, strict
        keys: an unknown or out-of-range parameter raises `ConfigError` naming
        ``<field>.<key>``), the reference trajectory, the formation (or None) and the robots'
        specs."""

    @abstractmethod
    def reset(self, n_robots: int, dt: float, observation: Observation) -> None:
        """Forget all memory; called before the first ``compute`` of a run."""

    @abstractmethod
    def compute(self, observation: Observation) -> ControlOutput:
        """One control step."""

    def feasibility(self):
        """The paper's theorem conditions for this controller's parameters, as a
        `formation_mj.control.feasibility.FeasibilityReport`, or None if it has none."""
        return None


def checked_poses(observation: Observation, n_robots: int | None) -> np.ndarray:
    """``observation.poses`` as a float array [n_robots, 3]; raises if the controller was not
    reset (``n_robots`` None) or the shape is wrong."""
    if n_robots is None:
        raise RuntimeError("call reset() before compute()")
    poses = np.asarray(observation.poses, dtype=float)
    if poses.shape != (n_robots, 3):
        raise ValueError(f"observation.poses must have shape ({n_robots}, 3), got {poses.shape}")
    return poses
