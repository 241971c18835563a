"""B copies of one world, stepped together: the interface batched environments use.

Every copy has the same robots (types and number N) and control step; each has its own
state, its own conditions (friction, payload mass, battery … drawn per episode) and its own
episode clock. Arrays carry the copy first: ``[B, N, ...]``; units and conventions as in
`formation_mj.physics.simulator` (poses (x [m], y [m], θ [rad, wrapped]), body velocities
(v [m/s], ω [rad/s]), wheel quantities (left, right)).

A copy whose physics diverged is reported in ``step``'s result and left as it is (its
state means nothing) until it is reset; the other copies step on. Copies that are not
``active`` in a step are not advanced at all.

Implementations:

- `SimulatorBatch`: B single-world `Simulator` objects stepped one after the other — any
  backend, any condition (the discrete wheel-speed loop included). Copy b is exactly the
  single simulator b.
- `formation_mj.physics.batched_mujoco.ThreadedMujocoBatch`: the MuJoCo copies' physics in C
  threads without the GIL (one ``mj_step(model, data, nstep)`` per copy and control step).
- `formation_mj.physics.batched_kinematic.BatchedKinematicSimulator`: the papers' unicycle
  over B × N robots in numpy.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np

from formation_mj.errors import SimulationDiverged
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.robots import RobotSpec
from formation_mj.physics.simulator import CommandMode, Simulator


class BatchedSimulator(ABC):
    """B copies of one world, one control step at a time."""

    robots: Sequence[RobotSpec]  # the same in every copy
    control_dt: float

    @property
    @abstractmethod
    def n_envs(self) -> int:
        """B, the number of copies."""

    @property
    def n_robots(self) -> int:
        return len(self.robots)

    @abstractmethod
    def conditions(self, env_id: int) -> Conditions:
        """The conditions copy ``env_id`` runs under now."""

    @abstractmethod
    def apply_conditions(self, env_id: int, conditions: Conditions) -> None:
        """Copy ``env_id`` takes new conditions (per-episode randomization); what needs a new
        model raises `ConfigError` as `Simulator.apply_conditions` does."""

    @abstractmethod
    def reset(self, env_ids: Sequence[int], poses: np.ndarray) -> None:
        """Copies ``env_ids`` back to time 0, at rest, robots at ``poses`` [len(env_ids), N, 3]."""

    @abstractmethod
    def step(self, commands: np.ndarray, mode: CommandMode = "unicycle",
             active: np.ndarray | None = None) -> list[SimulationDiverged | None]:
        """Advance the ``active`` copies (bool [B]; all when None) one control step with
        ``commands`` [B, N, 2] held, as `Simulator.step` does for one world. Returns, per copy,
        the `SimulationDiverged` it raised this step or None; commands that are not finite
        or of the wrong shape raise ``ValueError`` before anything moves."""

    # --- readers: every copy at once --------------------------------------------------
    @abstractmethod
    def times(self) -> np.ndarray:
        """[B] simulation time [s] since each copy's last reset."""

    @abstractmethod
    def robot_poses(self) -> np.ndarray:
        """[B, N, 3]."""

    @abstractmethod
    def body_velocities(self) -> np.ndarray:
        """[B, N, 2] measured (v, ω)."""

    def robot_states(self) -> tuple[np.ndarray, np.ndarray]:
        """(`robot_poses`, `body_velocities`) read together (a backend may share the work)."""
        return self.robot_poses(), self.body_velocities()

    @abstractmethod
    def wheel_speeds(self) -> np.ndarray:
        """[B, N, 2] [rad/s]."""

    @abstractmethod
    def motor_voltages(self) -> np.ndarray:
        """[B, N, 2] terminal voltage of each motor after the last step [V]
        (`Simulator.motor_voltages`)."""

    @abstractmethod
    def motor_saturated(self) -> np.ndarray:
        """[B, N, 2] bool."""

    @abstractmethod
    def robot_tilts(self) -> np.ndarray:
        """[B, N] [rad]."""

    @abstractmethod
    def robot_contacts(self) -> np.ndarray:
        """[B, N] bool: the robot touches another robot."""

    def payload_poses(self) -> np.ndarray | None:
        """[B, 7] (x, y, z, qw, qx, qy, qz) of each copy's payload, or None without one."""
        return None

    def payload_tilts(self) -> np.ndarray | None:
        """[B] [rad], or None without a payload."""
        return None

    def close(self) -> None:  # noqa: B027 - an optional hook: a backend without resources keeps this no-op
        """Release threads or other resources (the batch cannot step afterwards)."""


def check_commands(commands: np.ndarray, n_envs: int, n_robots: int) -> np.ndarray:
    """``commands`` as float [B, N, 2]; ``ValueError`` for another shape or a value that is
    not finite (one reduction first: NaN and ±inf both propagate into the sum)."""
    commands = np.asarray(commands, dtype=float)
    if commands.shape != (n_envs, n_robots, 2):
        raise ValueError(f"commands must have shape ({n_envs}, {n_robots}, 2), got {commands.shape}")
    if not math.isfinite(np.add.reduce(commands, axis=None)):  # (a huge finite sum can overflow too)
        bad = np.flatnonzero(~np.isfinite(commands).all(axis=(1, 2)))
        if bad.size:
            raise ValueError(f"commands of copies {bad.tolist()} contain NaN or infinite values")
    return commands


class SimulatorBatch(BatchedSimulator):
    """B single-world simulators stepped one after the other (any backend, any condition).

    Args:
        simulators: the copies; the same robot types in the same order and the same
            control step in each.
    """

    def __init__(self, simulators: Sequence[Simulator]):
        self.sims = list(simulators)
        if not self.sims:
            raise ValueError("a batch needs at least one simulator")
        first = self.sims[0]
        for b, sim in enumerate(self.sims):
            if ([r.name for r in sim.robots] != [r.name for r in first.robots]
                    or sim.control_dt != first.control_dt):
                raise ValueError(f"copy {b} has other robots or another control step than copy 0")
        self.robots = tuple(first.robots)
        self.control_dt = first.control_dt

    @property
    def n_envs(self) -> int:
        return len(self.sims)

    def conditions(self, env_id: int) -> Conditions:
        return self.sims[env_id].conditions

    def apply_conditions(self, env_id: int, conditions: Conditions) -> None:
        if conditions != self.sims[env_id].conditions:
            self.sims[env_id].apply_conditions(conditions)

    def reset(self, env_ids: Sequence[int], poses: np.ndarray) -> None:
        poses = np.asarray(poses, dtype=float)
        for k, b in enumerate(env_ids):
            self.sims[b].reset(poses[k])

    def step(self, commands, mode="unicycle", active=None):
        commands = check_commands(commands, self.n_envs, self.n_robots)
        diverged: list[SimulationDiverged | None] = [None] * self.n_envs
        for b, sim in enumerate(self.sims):
            if active is not None and not active[b]:
                continue
            try:
                sim.step(commands[b], mode)
            except SimulationDiverged as err:
                diverged[b] = err
        return diverged

    def _stack(self, reader: str) -> np.ndarray:
        if len(self.sims) == 1:  # a single env's batch: a copy with the copy axis, no np.stack
            return getattr(self.sims[0], reader)()[None].copy()
        return np.stack([getattr(sim, reader)() for sim in self.sims])

    def times(self):
        return np.array([sim.time for sim in self.sims])

    def robot_poses(self):
        return self._stack("robot_poses")

    def body_velocities(self):
        return self._stack("body_velocities")

    def robot_states(self):
        together = getattr(self.sims[0], "robot_states", None)
        if len(self.sims) == 1 and together is not None:
            poses, velocities = together()
            return poses[None].copy(), velocities[None].copy()
        return self.robot_poses(), self.body_velocities()

    def wheel_speeds(self):
        return self._stack("wheel_speeds")

    def motor_voltages(self):
        return self._stack("motor_voltages")

    def motor_saturated(self):
        return self._stack("motor_saturated")

    def robot_tilts(self):
        return self._stack("robot_tilts")

    def robot_contacts(self):
        return self._stack("robot_contacts")

    def payload_poses(self):
        poses = [sim.payload_pose() for sim in self.sims]
        return None if poses[0] is None else np.stack(poses)

    def payload_tilts(self):
        tilts = [sim.payload_tilt() for sim in self.sims]
        return None if tilts[0] is None else np.array(tilts)
