"""``escort_v0``: one robot escorts another that drives a scripted circle (the example task).

The whole task in one file on the env core (`formation_mj.envs.core`): its keywords, its
observation and state layouts, a `Task` class over B copies, and the entry points. Robot 0
(the *escorted*) drives a circle at constant (v, ω), not an agent; robot 1 (agent
``escort_0``) should keep ``distance`` [m] from it, at its left side. docs/tasks.md walks
through it as the template for a new task.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from formation_mj.envs.base import entry_points
from formation_mj.envs.common import (
    CONDITION_ARGUMENTS,
    RENDER_MODE,
    W_DIVERGED,
    Argument,
    ObservationField,
    ObservationLayout,
    condition_sampler,
    energy_argument,
    integer_in,
    number_in,
)
from formation_mj.envs.core import TaskParallelEnv, TaskVectorEnv
from formation_mj.maths import wrap_angle
from formation_mj.physics import make_simulator
from formation_mj.physics.robots import get_robot
from formation_mj.physics.world import RobotPlacement
from formation_mj.validation import check_choice

NAME = "escort_v0"

ARGUMENTS = [
    Argument("robot", "burger", "robot type of both robots", lambda f, v: get_robot(v, f).name),
    Argument("distance", 0.5, "desired distance [m] of the escort, at the escorted robot's left",
             number_in(0.2, 3.0)),
    Argument("v", 0.1, "the escorted robot's forward speed [m/s]", number_in(0.0, 0.2)),
    Argument("omega", 0.1, "the escorted robot's yaw rate [rad/s]", number_in(-1.0, 1.0)),
    Argument("control_dt", 0.1, "seconds per env step", number_in(0.0, 1.0, False)),
    Argument("max_cycles", 200, "steps before truncation", integer_in(1, 10**7)),
    Argument("backend", "mujoco", "'mujoco' or 'kinematic'",
             lambda f, v: check_choice(f, v, ("mujoco", "kinematic"))),
    *CONDITION_ARGUMENTS,
    Argument("w_alive", 1.0, "reward every step (shaping capped at it)", number_in(0.0, 1e6)),
    Argument("w_distance", 1.0, "weight of the place error [1/m]", number_in(0.0, 1e6)),
    energy_argument("the escort's motors"),
    Argument("w_collision", 10.0, "penalty when the robots touch", number_in(0.0, 1e6)),
    W_DIVERGED,
    RENDER_MODE,
]

OBSERVATION = ObservationLayout([
    ObservationField("place_error", 2, -5.0, 5.0, "m", "desired place minus own position, own frame"),
    ObservationField("heading_error", 1, -np.pi, np.pi, "rad", "escorted heading minus own heading"),
    ObservationField("v", 1, -1.0, 1.0, "m/s", "own forward speed"),
    ObservationField("omega", 1, -10.0, 10.0, "rad/s", "own yaw rate"),
])
STATE = ObservationLayout([
    ObservationField("robot_poses", 6, -1e3, 1e3, "m, rad", "x, y, θ of both robots (escorted first)"),
    ObservationField("time", 1, 0.0, 1e7, "s", "time since reset"),
])
REWARD_TERMS = [
    ("alive", "+w_alive every step"),
    ("distance", "−w_distance · ‖place − p‖"),
    ("energy", "−w_energy · E [J] drawn by the escort's motors"),
    ("cap", "+ whatever the shaping costs beyond w_alive"),
    ("collision", "−w_collision if the robots touch"),
    ("diverged", "−w_diverged if the physics diverged"),
]


class EscortTask:
    """The escort `formation_mj.envs.core.Task` over B copies."""

    NAME = NAME
    reward_terms = REWARD_TERMS
    observation_layout, state_layout = OBSERVATION, STATE
    possible_agents = ["escort_0"]
    agent_robots = slice(1, 2)

    def __init__(self, p: Mapping[str, Any]):
        self.params = p
        self.robot = get_robot(p["robot"])
        self.limits = np.array([self.robot.v_max, self.robot.omega_max])
        self.sampler = condition_sampler(p, NAME)

    def build_simulator(self):
        d = self.params["distance"]
        placements = [RobotPlacement(self.robot, 0.0, 0.0, 0.0), RobotPlacement(self.robot, 0.0, d, 0.0)]
        return make_simulator(self.params["backend"], placements, self.params["control_dt"],
                              self.sampler.fixed().physics)

    def allocate(self, n_envs: int) -> None:
        self.poses = np.zeros((n_envs, 2, 3))
        self.velocities = np.zeros((n_envs, 2, 2))

    def initialize_episode(self, copies, b: int, rng: np.random.Generator) -> np.ndarray:
        d = self.params["distance"]
        return np.array([[0.0, 0.0, 0.0], [rng.uniform(-0.1, 0.1), d + rng.uniform(-0.1, 0.1),
                                            rng.uniform(-0.3, 0.3)]])

    def begin_episodes(self, copies, env_ids: Sequence[int]) -> None:
        self.after_step(copies, env_ids, None)

    def commands(self, copies, executed: np.ndarray) -> np.ndarray:
        escorted = np.broadcast_to([self.params["v"], self.params["omega"]], (copies.n_envs, 1, 2))
        return np.concatenate([escorted, executed], axis=1)

    def after_step(self, copies, good: Sequence[int], sound) -> None:
        poses, velocities = copies.batch.robot_poses(), copies.batch.body_velocities()
        self.poses[good], self.velocities[good] = poses[good], velocities[good]

    def places(self, copies: slice = slice(None)) -> np.ndarray:
        """[k, 2] the escort's desired place in ``copies`` (default all B): ``distance`` to the
        escorted robot's left."""
        lead, d = self.poses[copies, 0], self.params["distance"]
        return lead[:, :2] + d * np.stack([-np.sin(lead[:, 2]), np.cos(lead[:, 2])], axis=-1)

    def observe(self, copies, b: int) -> np.ndarray:
        me, theta = self.poses[b, 1], self.poses[b, 1, 2]
        error = self.places(slice(b, b + 1))[0] - me[:2]  # copy b's alone: observe is per copy
        obs = np.empty((1, OBSERVATION.size))
        obs[0, OBSERVATION.slice("place_error")] = (math.cos(theta) * error[0] + math.sin(theta) * error[1],
                                                    -math.sin(theta) * error[0] + math.cos(theta) * error[1])
        obs[0, OBSERVATION.index("heading_error")] = wrap_angle(self.poses[b, 0, 2] - theta)
        obs[0, OBSERVATION.index("v")], obs[0, OBSERVATION.index("omega")] = self.velocities[b, 1]
        noise = copies.episodes[b].effects.sensor_noise
        if noise > 0:
            obs += copies.rngs[b].normal(0.0, noise, obs.shape)
        return np.clip(obs, OBSERVATION.low, OBSERVATION.high).astype(np.float32)

    def termination(self, copies, good: Sequence[int]) -> dict[str, np.ndarray]:
        touching = np.zeros(copies.n_envs, dtype=bool)
        if good:
            touching[good] = copies.batch.robot_contacts()[good].any(axis=1)
        return {"collision": touching}

    def reward(self, copies, clipped, sound, failures, energy, rate):
        p = self.params
        gap = self.places() - self.poses[:, 1, :2]
        error = np.hypot(gap[:, 0], gap[:, 1])
        shaping = {"distance": -p["w_distance"] * error, "energy": -p["w_energy"] * energy[:, 0]}
        alive = np.full(copies.n_envs, float(p["w_alive"]))
        parts = {"alive": alive, **shaping, "cap": np.maximum(-sum(shaping.values()) - alive, 0.0),
                 "collision": -p["w_collision"] * failures["collision"],
                 "diverged": -p["w_diverged"] * ~sound}
        return parts, {"place_error": error[:, None]}

    def state(self, copies, b: int) -> np.ndarray:
        state = np.concatenate([self.poses[b].ravel(), [copies.t[b]]])
        return np.clip(state, STATE.low, STATE.high).astype(np.float32)


class EscortEnv(TaskParallelEnv):
    """One robot escorts another along a circle (PettingZoo parallel env; docs/tasks.md)."""

    NAME, ARGUMENTS, TASK = NAME, ARGUMENTS, EscortTask


class EscortVectorEnv(TaskVectorEnv):
    """B copies of ``escort_v0``, arrays [B, 1, …] (the interface of the other vector envs)."""

    SINGLE = EscortEnv


parallel_env, raw_env, env = entry_points(EscortEnv, __name__)


def vector_env(num_envs: int = 8, threads: int = 1, **kwargs: Any) -> EscortVectorEnv:
    """B = ``num_envs`` copies stepped together (the keywords are ``parallel_env``'s)."""
    return EscortVectorEnv(num_envs=num_envs, threads=threads, **kwargs)
