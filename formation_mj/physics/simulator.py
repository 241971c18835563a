"""The interface every simulator backend offers to controllers, environments and runners.

Two backends implement it: `formation_mj.physics.mujoco_backend.MujocoSimulator` (contact
physics, DC motors, wheel-speed loop) and `formation_mj.physics.kinematic_backend.KinematicSimulator`
(the papers' ideal unicycle, seed 000 (1), RK4 at the control step). Switching backend is one
argument to `formation_mj.physics.make_simulator`. What a simulator is built from (robots,
payload, obstacles) is described in `formation_mj.physics.world`.

Arrays are per robot in the order the robots were given: ``[N, ...]``. Poses are
(x [m], y [m], θ [rad, wrapped to (-π, π]]); body velocities (v [m/s], ω [rad/s]); wheel
quantities (left, right).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Literal

import numpy as np

from formation_mj.physics.conditions import Conditions
from formation_mj.physics.footprints import Footprints
from formation_mj.physics.robots import RobotSpec
from formation_mj.physics.world import Collisions, RobotPlacement

CommandMode = Literal["unicycle", "wheels", "voltage"]

COMMAND_MODES: tuple[str, ...] = ("unicycle", "wheels", "voltage")
BACKENDS: tuple[str, ...] = ("kinematic", "mujoco")


class Simulator(ABC):
    """One control step at a time: ``step(command, mode)`` holds the command for
    ``control_dt`` seconds (zero-order hold), then the readers report the new state."""

    placements: Sequence[RobotPlacement]
    robots: Sequence[RobotSpec]
    conditions: Conditions
    control_dt: float

    @property
    def n_robots(self) -> int:
        return len(self.robots)

    @property
    @abstractmethod
    def time(self) -> float:
        """Simulation time [s] since the last reset."""

    @abstractmethod
    def reset(self, poses: np.ndarray | None = None) -> None:
        """Back to the initial poses (or to ``poses`` [N, 3]), at rest, time 0."""

    @abstractmethod
    def step(self, command: np.ndarray, mode: CommandMode = "unicycle") -> None:
        """Advance one control step with ``command`` [N, 2] held constant.

        ``mode``: ``unicycle`` (v [m/s], ω [rad/s]) or ``wheels`` (ω_left, ω_right [rad/s]) go
        through the wheel-speed loop; ``voltage`` (u_left, u_right [V]) drives the motors
        directly. The MuJoCo backend clips commands to the hardware (wheel-speed limit,
        battery voltage); the kinematic backend is the papers' ideal model and applies them
        as given unless built with ``saturate=True``. The caller records its own command, so
        the recorded controller output is never the clipped one.
        Raises `SimulationDiverged` if the physics produced NaN or a MuJoCo warning, or a
        state no robot could reach (`formation_mj.physics.monitor`: speeds beyond what the
        motors allow, a robot off or through the floor, the payload thrown).
        """

    def apply_conditions(self, conditions: Conditions) -> None:
        """Take new conditions for the next episode. The ideal unicycle has no friction or
        motors, so this default only records them; the MuJoCo backend writes them into its
        model."""
        self.conditions = conditions

    # --- state readers --------------------------------------------------------------
    @abstractmethod
    def robot_poses(self) -> np.ndarray:
        """[N, 3] (x, y, θ)."""

    def robot_pose(self, i: int) -> np.ndarray:
        return self.robot_poses()[i]

    @abstractmethod
    def body_velocities(self) -> np.ndarray:
        """[N, 2] measured (v, ω) in each robot's frame."""

    @abstractmethod
    def wheel_speeds(self) -> np.ndarray:
        """[N, 2] wheel angular velocities (left, right) [rad/s]."""

    @abstractmethod
    def wheel_angles(self) -> np.ndarray:
        """[N, 2] wheel angles (left, right) [rad] turned since the reset (what encoders see)."""

    @abstractmethod
    def motor_voltages(self) -> np.ndarray:
        """[N, 2] applied terminal voltage [V] (after saturation)."""

    @abstractmethod
    def motor_torques(self) -> np.ndarray:
        """[N, 2] motor output torque at the wheel [N·m]."""

    @abstractmethod
    def motor_saturated(self) -> np.ndarray:
        """[N, 2] bool: the motor's command hit its limit during the last control step."""

    @abstractmethod
    def slip_ratios(self) -> np.ndarray:
        """[N, 2] longitudinal slip (r·ω_w − v_w)/max(|r·ω_w|, |v_w|) per wheel; 0 when both
        speeds are below 1 mm/s. v_w is the wheel centre's forward speed."""

    @abstractmethod
    def range_readings(self) -> np.ndarray:
        """[N, 3] (front, left, right) range-sensor distances [m] along the robots'
        range_front|left|right sites, `formation_mj.physics.raycast.MAX_RANGE` when nothing is hit."""

    # --- what a camera sees (seed 004) ----------------------------------------------
    @abstractmethod
    def line_of_sight(self, i: int, j: int) -> bool:
        """True when the straight segment from robot ``i``'s centre to robot ``j``'s centre
        crosses no static obstacle (other robots do not block it). The MuJoCo backend casts
        one ray (`mujoco.mj_ray`) at robot i's sensor height against the obstacle geoms; the
        kinematic backend tests the segment against the obstacles' footprints exactly."""

    @abstractmethod
    def nearest_obstacle(self, i: int, bearing_min: float, bearing_max: float,
                         max_range: float) -> tuple[float, float]:
        """(distance [m] from robot ``i``'s centre, bearing [rad] in robot i's frame, in
        (-π, π]) of the nearest static-obstacle point inside the circular sector of radius
        ``max_range`` [m] and bearings from ``bearing_min`` to ``bearing_max`` [rad]; (inf, nan)
        when there is none. The kinematic backend is exact (closest points of the
        footprints' outlines clipped to the sector); the MuJoCo backend casts a fan of rays
        (`mujoco.mj_multiRay`) every `formation_mj.physics.mujoco_backend.FAN_SPACING` rad
        at robot i's sensor height, so it finds the nearest point of the sampled bearings."""

    def robot_tilts(self) -> np.ndarray:
        """[N] angle [rad] between each robot's z axis and the world's (0 on a flat floor)."""
        return np.zeros(self.n_robots)

    def robot_contacts(self) -> np.ndarray:
        """[N] bool: the robot touches another robot (a robot pair of `collisions`)."""
        touching = np.zeros(self.n_robots, dtype=bool)
        for i, j in self.collisions().robots:
            touching[i] = touching[j] = True
        return touching

    def collisions(self) -> Collisions:
        """What touches now: robot–robot pairs (i, j), i < j, and robot–obstacle pairs
        (i, k) with k the index in the scenario's obstacles. The MuJoCo backend reads its
        contacts (any geom of robot i against any geom of robot j or obstacle k); the
        kinematic backend overlaps footprints (`formation_mj.physics.footprints`)."""
        footprints = getattr(self, "_footprints", None)
        if footprints is None:  # built on first use: the robots and obstacles never change
            footprints = self._footprints = Footprints(self.robots, getattr(self, "obstacles", ()))
        return footprints.collisions(self.robot_poses())

    def payload_pose(self) -> np.ndarray | None:
        """(x, y, z, qw, qx, qy, qz) of the payload, or None without one."""
        return None

    def payload_tilt(self) -> float | None:
        """Angle [rad] between the payload's z axis and the world's, or None."""
        return None

    def payload_contact_forces(self) -> np.ndarray | None:
        """[N] normal force [N] each robot's top plate exerts on the payload, or None."""
        return None
