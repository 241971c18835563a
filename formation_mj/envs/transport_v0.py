"""``transport_v0``: N robots carry a box along the reference of a virtual leader (PettingZoo).

The module follows PettingZoo's conventions: `parallel_env` (the native form), `env` (AEC,
order enforced) and `raw_env` (AEC without the order wrapper); it is also registered as
``formation_mj/Transport-v0`` in PettingZoo's registry (``pettingzoo.make("parallel", …)``).
The class docstring is generated from the same specs that build the spaces and parse the
keywords, so the tables cannot drift from the code.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils import OrderEnforcingWrapper
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from formation_mj.physics import make_simulator
from formation_mj.physics.world import PayloadSpec, RobotPlacement
from formation_mj.envs.common import (CONDITION_ARGUMENTS, RENDER_MODE, RENDER_MODES, W_DIVERGED,
                                      Argument, FormationEnvBase, ObservationField,
                                      ObservationLayout, a_table, action_array, arguments_table,
                                      draw_episode, integer_in, number_in, numbers_in, table)
from formation_mj.errors import ConfigError
from formation_mj.maths import wrap_angle, yaw_from_quat
from formation_mj.control.formation import CircularFormation
from formation_mj.physics.robots import get_robot
from formation_mj.control.trajectories import make_reference
from formation_mj.validation import check_choice

NAME = "transport_v0"
DROP_HEIGHT = 0.05  # [m] below its start height the box counts as dropped (as in metrics)
DROP_TILT = 0.5  # [rad]


def _scenario_path(field: str, value: Any) -> str | None:
    if value is not None and not isinstance(value, (str, Path)):
        raise ConfigError(field, f"expected a scenario file path, got {value!r}")
    return None if value is None else str(value)


ARGUMENTS = [
    Argument("scenario", None, "a scenario TOML file whose robots (type, number), formation "
             "(radius, angles), reference, payload size and conditions replace the defaults "
             "below; keywords given explicitly still win", _scenario_path),
    Argument("n_robots", 5, "number of robots N (agents robot_0 … robot_{N-1})", integer_in(2, 16)),
    Argument("robot", "burger", "robot type of every robot (formation_mj.physics.robots.ROBOTS)",
             lambda f, v: get_robot(v, f).name),
    Argument("formation_radius", 0.25, "R_f [m] of the circular formation, seed 000 (14)",
             number_in(0.0, 10.0, False)),
    Argument("reference", {"kind": "circle", "radius": 2.0, "period": 200.0},
             "the virtual leader's reference, a formation_mj.control.trajectories table", a_table),
    Argument("payload_size", (0.6, 0.6, 0.1), "full size of the box [m]",
             numbers_in(("x [m]", "y [m]", "z [m]"), 0.0, 5.0, low_inclusive=False)),
    Argument("control_dt", 0.1, "seconds per env step (commands held, zero-order hold)",
             number_in(0.0, 1.0, False)),
    Argument("max_cycles", 300, "steps before truncation", integer_in(1, 10**7)),
    Argument("backend", "mujoco", "'mujoco' (contact physics) or 'kinematic' (ideal unicycle, no box)",
             lambda f, v: check_choice(f, v, ("mujoco", "kinematic"))),
    *CONDITION_ARGUMENTS,
    Argument("start_lag", 0.15, "robots start this far behind their places [m] (law (7) needs D > 0)",
             number_in(0.0, 1.0)),
    Argument("start_noise", (0.02, 0.05), "uniform start perturbation (position [m], heading [rad])",
             numbers_in(("position [m]", "heading [rad]"), 0.0, 1.0)),
    Argument("k_neighbors", 2, "nearest robots in each observation", integer_in(1, 15)),
    Argument("w_formation", 1.0, "weight of the mean place error [1/m]", number_in(0.0, 1e6)),
    Argument("w_payload_slip", 1.0, "weight of the box's speed relative to its carriers [s/m]", number_in(0.0, 1e6)),
    Argument("w_tilt", 1.0, "weight of the box's tilt [1/rad]", number_in(0.0, 1e6)),
    Argument("w_control", 0.01, "weight of the mean squared action", number_in(0.0, 1e6)),
    Argument("w_collision", 10.0, "penalty when robots touch", number_in(0.0, 1e6)),
    Argument("w_drop", 10.0, "penalty when the box drops", number_in(0.0, 1e6)),
    W_DIVERGED,
    Argument("flip_angle", 1.0, "a robot tilted more than this [rad] has flipped", number_in(0.0, 3.2, False)),
    RENDER_MODE,
]


def observation_layout(k: int) -> ObservationLayout:
    """Per-agent observation, in the robot's own frame (x forward, y left)."""
    return ObservationLayout([
        ObservationField("place_error", 2, -3.0, 3.0, "m", "own formation place minus own position"),
        ObservationField("heading_error", 1, -np.pi, np.pi, "rad", "leader heading minus own heading"),
        ObservationField("v", 1, -1.0, 1.0, "m/s", "own measured forward speed"),
        ObservationField("omega", 1, -10.0, 10.0, "rad/s", "own measured yaw rate"),
        ObservationField("leader_velocity", 2, -1.0, 1.0, "m/s", "the leader's reference velocity"),
        ObservationField("payload_offset", 2, -3.0, 3.0, "m", "box centre minus own position"),
        ObservationField("payload_yaw", 1, -np.pi, np.pi, "rad", "box yaw minus own heading"),
        ObservationField("payload_tilt", 1, 0.0, np.pi, "rad", "angle of the box's z axis from vertical"),
        ObservationField("neighbours", 2 * k, -6.0, 6.0, "m",
                         f"positions of the {k} nearest robots, nearest first"),
    ])


def state_layout(n: int) -> ObservationLayout:
    """Global state for centralized critics, in the world frame."""
    return ObservationLayout([
        ObservationField("robot_poses", 4 * n, -1e3, 1e3, "m, -", "x, y, cos θ, sin θ of every robot"),
        ObservationField("robot_velocities", 2 * n, -10.0, 10.0, "m/s, rad/s", "v, ω of every robot"),
        ObservationField("places", 2 * n, -1e3, 1e3, "m", "every robot's formation place"),
        ObservationField("leader", 4, -1e3, 1e3, "m, -", "x, y, cos θ, sin θ of the virtual leader"),
        ObservationField("leader_velocity", 2, -10.0, 10.0, "m/s", "the leader's reference velocity"),
        ObservationField("payload", 5, -1e3, 1e3, "m, rad", "box x, y, z, yaw, tilt"),
        ObservationField("time", 1, 0.0, 1e7, "s", "time since reset"),
    ])


REWARD_TERMS = [
    ("formation", "−w_formation · mean_i ‖place_i − p_i‖"),
    ("payload_slip", "−w_payload_slip · ‖Δ(box − carriers' centroid)‖ / control_dt"),
    ("tilt", "−w_tilt · box tilt"),
    ("control", "−w_control · mean_i ‖a_i‖²  (a_i after clipping to [-1, 1])"),
    ("collision", "−w_collision if any two robots touch"),
    ("drop", "−w_drop if the box dropped this step"),
    ("diverged", "−w_diverged if the physics diverged this step (formation and tilt are then "
                 "those of the last good state, slip, collision and drop 0)"),
]


@dataclass(frozen=True)
class Snapshot:
    """What the simulator reads at one instant; observations, rewards and state all use it,
    so each step reads the simulator once."""

    t: float  # [s]
    poses: np.ndarray  # [N, 3]
    velocities: np.ndarray  # [N, 2]
    leader: np.ndarray  # (x, y, θ)
    leader_velocity: np.ndarray  # (2,)
    places: np.ndarray  # [N, 2]
    box: np.ndarray  # (x, y, z, yaw, tilt)


def _task_from_scenario(path: str, explicit: Mapping[str, Any]) -> dict[str, Any]:
    """The task of a scenario file (robots, formation, reference, payload, conditions), minus
    what the caller gave explicitly as keywords."""
    from formation_mj.pipeline.scenario import load_scenario

    scenario = load_scenario(path)
    types = {r.name for r in scenario.robots}
    if len(types) != 1:
        raise ConfigError(f"{NAME}.scenario", f"{path}: robots of one type are needed, got {sorted(types)}")
    task: dict[str, Any] = {"robot": types.pop(), "n_robots": scenario.n_robots,
                            "base_conditions": scenario.conditions}
    if scenario.formation is not None and not {"n_robots", "formation_radius"} & set(explicit):
        task["formation_radius"] = scenario.formation.radius
        task["angles"] = scenario.formation.angles
    if scenario.reference is not None and "reference" not in explicit:
        task["reference_object"] = scenario.reference
    if scenario.payload is not None:
        task["payload_size"] = scenario.payload.size
    return {k: v for k, v in task.items() if k not in explicit}


class TransportEnv(FormationEnvBase, ParallelEnv):
    metadata = {"name": NAME, "render_modes": RENDER_MODES, "render_fps": 10,
                "is_parallelizable": True}
    NAME = NAME
    ARGUMENTS = ARGUMENTS

    def __init__(self, **kwargs: Any):
        p = self._configure(kwargs)
        task = _task_from_scenario(p["scenario"], kwargs) if p["scenario"] else {}
        p.update({k: v for k, v in task.items() if k in p})
        self.robot = get_robot(p["robot"])
        n = p["n_robots"]
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.reference = task.get("reference_object") or make_reference(p["reference"], field=f"{NAME}.reference")
        angles = task.get("angles", 2.0 * np.pi * np.arange(n) / n)
        self.formation = CircularFormation(p["formation_radius"], angles, leader="reference")
        self.sampler = self._condition_sampler(base=task.get("base_conditions"))
        self.k = min(p["k_neighbors"], n - 1)
        self.limits = np.array([self.robot.v_max, self.robot.omega_max])
        self.observation_layout = observation_layout(self.k)
        self.state_layout = state_layout(n)
        self._observation_space = self.observation_layout.space()
        self._action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.state_space = self.state_layout.space()
        self.episode = self.sampler.fixed()
        places = self.formation.targets(self.leader_pose(0.0))
        placements = [RobotPlacement(self.robot, x, y, float(self.reference.heading(0.0)))
                      for x, y in places]
        payload = PayloadSpec(p["payload_size"]) if p["backend"] == "mujoco" else None
        self.sim = make_simulator(p["backend"], placements, p["control_dt"], self.episode.physics,
                                  payload=payload)
        self.np_random = np.random.default_rng()

    # --- PettingZoo API ------------------------------------------------------------------
    # One space object per env, the same for every agent and every call (PettingZoo asks for
    # cached spaces). Not functools.lru_cache on the methods: its cache would keep every env
    # ever made alive, MuJoCo model and data included.
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._observation_space

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._action_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        rng = self.np_random
        self.episode = episode = draw_episode(self.sampler, self.sim, rng)
        n = len(self.possible_agents)
        leader = self.leader_pose(0.0)
        places = self.formation.targets(leader)
        heading = np.array([np.cos(leader[2]), np.sin(leader[2])])
        pos_noise, yaw_noise = self.params["start_noise"]
        poses = np.empty((n, 3))
        poses[:, :2] = places - self.params["start_lag"] * heading + rng.uniform(-pos_noise, pos_noise, (n, 2))
        poses[:, 2] = leader[2] + rng.uniform(-yaw_noise, yaw_noise, n)
        self._start_episode(episode, poses, rng)
        self.agents = list(self.possible_agents)
        self.now = self._read()
        self._box_start_height = self.now.box[2] if self.sim.payload_pose() is not None else None
        self._slip_anchor = self._box_offset(self.now)
        self._last_observations = self._observations()
        infos = {a: {"t": 0.0, "conditions": episode} for a in self.agents}
        self._render_human()
        return self._copy(self._last_observations), infos

    def step(self, actions: Mapping[str, Any]):
        self._require_reset("step")
        if not self.agents:
            raise RuntimeError(f"{NAME}: step() after the episode ended; call reset()")
        clipped, n_clipped, lost = self._step_physics(self._action_rows(actions), "unicycle")
        if self.diverged is None:
            self.now = self._read()
            self._last_observations = self._observations()
        # else the simulator's state means nothing: the last good snapshot and observations stand in
        parts, error, dropped, collided, flipped = self._reward_parts(clipped)
        reward = float(sum(parts.values()))
        terminated = dropped or collided or flipped or self.diverged is not None
        truncated = (not terminated) and self.steps >= self.params["max_cycles"]
        divergence = self.divergence_info()
        infos = {}
        for i, agent in enumerate(self.possible_agents):
            infos[agent] = {"t": self.t, "place_error": float(error[i]), "action_clipped": int(n_clipped[i]),
                            "packet_lost": bool(lost[i]), "payload_dropped": dropped,
                            "collision": collided, "flipped": flipped, **divergence,
                            **{f"reward_{name}": value for name, value in parts.items()}}
        rewards = {a: reward for a in self.possible_agents}
        terminations = {a: terminated for a in self.possible_agents}
        truncations = {a: truncated for a in self.possible_agents}
        if terminated or truncated:
            self.agents = []
        self._render_human()
        return self._copy(self._last_observations), rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        self._require_reset("state")
        now, layout = self.now, self.state_layout
        state = np.empty(layout.size)
        state[layout.slice("robot_poses")] = np.column_stack(
            [now.poses[:, :2], np.cos(now.poses[:, 2]), np.sin(now.poses[:, 2])]).ravel()
        state[layout.slice("robot_velocities")] = now.velocities.ravel()
        state[layout.slice("places")] = now.places.ravel()
        state[layout.slice("leader")] = [now.leader[0], now.leader[1], np.cos(now.leader[2]), np.sin(now.leader[2])]
        state[layout.slice("leader_velocity")] = now.leader_velocity
        state[layout.slice("payload")] = now.box
        state[layout.index("time")] = now.t
        return np.clip(state, layout.low, layout.high).astype(np.float32)

    # --- internals ---------------------------------------------------------------------
    def leader_pose(self, t: float) -> np.ndarray:
        """The virtual leader rides on the reference: (x_d(t), y_d(t), heading of ẋ_d)."""
        x, y = self.reference.position(t)
        return np.array([x, y, float(self.reference.heading(t))])

    def _action_rows(self, actions: Mapping[str, Any]) -> np.ndarray:
        """[N, 2] actions in ``possible_agents`` order; an action for an agent that is not
        in the episode, a missing one or a malformed one raises ``ValueError``."""
        if not isinstance(actions, Mapping):
            raise ValueError(f"{NAME}: actions must be a dict agent -> action, got {type(actions).__name__}")
        unknown = [a for a in actions if a not in self.agents]
        if unknown:
            raise ValueError(f"{NAME}: action for unknown agent {', '.join(map(repr, unknown))}; "
                             f"agents: {', '.join(self.agents)}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"{NAME}: no action for {', '.join(missing)}")
        return np.stack([action_array(actions[a], f"{NAME}: action of {a}") for a in self.possible_agents])

    @staticmethod
    def _copy(observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {agent: obs.copy() for agent, obs in observations.items()}

    def _read(self) -> Snapshot:
        poses = self.sim.robot_poses()
        leader = self.leader_pose(self.t)
        pose = self.sim.payload_pose()
        if pose is None:  # kinematic: a virtual box rides level on the centroid, leader's heading
            xy = poses[:, :2].mean(axis=0)
            box = np.array([xy[0], xy[1], 0.0, leader[2], 0.0])
        else:
            yaw = float(yaw_from_quat(pose[3:7]))
            box = np.array([pose[0], pose[1], pose[2], yaw, self.sim.payload_tilt()])
        return Snapshot(t=self.t, poses=poses, velocities=self.sim.body_velocities(), leader=leader,
                        leader_velocity=self.reference.velocity(self.t),
                        places=self.formation.targets(leader), box=box)

    @staticmethod
    def _box_offset(now: Snapshot) -> np.ndarray:
        """Box centre minus the robots' centroid [m] (zero on the kinematic backend)."""
        return now.box[:2] - now.poses[:, :2].mean(axis=0)

    def _observations(self) -> dict[str, np.ndarray]:
        now, layout = self.now, self.observation_layout
        xy, theta = now.poses[:, :2], now.poses[:, 2]
        n = len(xy)
        offsets = xy[None, :, :] - xy[:, None, :]  # [i, j] = p_j − p_i
        distance = np.einsum("ijk,ijk->ij", offsets, offsets)
        np.fill_diagonal(distance, np.inf)
        nearest = np.argsort(distance, axis=1)[:, :self.k]
        neighbours = offsets[np.arange(n)[:, None], nearest]  # [N, k, 2]
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        # every planar vector of robot i rotated into its frame at once: [N, m, 2]
        vectors = np.concatenate([(now.places - xy)[:, None], np.broadcast_to(now.leader_velocity, (n, 1, 2)),
                                  (now.box[None, :2] - xy)[:, None], neighbours], axis=1)
        body = np.stack([c * vectors[..., 0] + s * vectors[..., 1],
                         -s * vectors[..., 0] + c * vectors[..., 1]], axis=-1)
        obs = np.empty((n, layout.size))
        obs[:, layout.slice("place_error")] = body[:, 0]
        obs[:, layout.index("heading_error")] = wrap_angle(now.leader[2] - theta)
        obs[:, layout.index("v")] = now.velocities[:, 0]
        obs[:, layout.index("omega")] = now.velocities[:, 1]
        obs[:, layout.slice("leader_velocity")] = body[:, 1]
        obs[:, layout.slice("payload_offset")] = body[:, 2]
        obs[:, layout.index("payload_yaw")] = wrap_angle(now.box[3] - theta)
        obs[:, layout.index("payload_tilt")] = now.box[4]
        obs[:, layout.slice("neighbours")] = body[:, 3:].reshape(n, 2 * self.k)
        if self.episode.sensor_noise > 0:
            obs += self.np_random.normal(0.0, self.episode.sensor_noise, obs.shape)
        np.clip(obs, layout.low, layout.high, out=obs)
        obs = obs.astype(np.float32)
        return {agent: obs[i] for i, agent in enumerate(self.possible_agents)}

    def _reward_parts(self, actions: np.ndarray):
        p, now = self.params, self.now
        sound = self.diverged is None  # after a divergence only the last good snapshot is read
        error = np.linalg.norm(now.places - now.poses[:, :2], axis=1)
        offset = self._box_offset(now)
        slip = float(np.linalg.norm(offset - self._slip_anchor)) / p["control_dt"]
        self._slip_anchor = offset
        dropped = False
        if self._box_start_height is not None:
            dropped = bool(now.box[2] < self._box_start_height - DROP_HEIGHT or now.box[4] > DROP_TILT)
        collided = sound and bool(self.sim.robot_contacts().any())
        flipped = sound and bool((self.sim.robot_tilts() > p["flip_angle"]).any())
        parts = {
            "formation": -p["w_formation"] * float(error.mean()),
            "payload_slip": -p["w_payload_slip"] * slip,
            "tilt": -p["w_tilt"] * float(now.box[4]),
            "control": -p["w_control"] * float(np.mean(np.sum(actions ** 2, axis=1))),
            "collision": -p["w_collision"] * float(collided),
            "drop": -p["w_drop"] * float(dropped),
            "diverged": -p["w_diverged"] * float(not sound),
        }
        return parts, error, dropped, collided, flipped


TransportEnv.__doc__ = f"""Five (N) differential-drive robots carry a box along a virtual leader's reference.

    The leader rides on the reference trajectory (x_d(t), y_d(t)) with the reference's
    heading; robot i's formation place is B_i(t) of the circular virtual structure, seed 000
    (15), at angle α_i = 2πi/N and radius R_f around the leader. On the ``mujoco`` backend the
    box rests on every robot's top plate; on ``kinematic`` there is no box (a virtual one
    rides on the robots' centroid) and robots are ideal unicycles.

    **Action** (per agent): Box(-1, 1, (2,), float32) = (v, ω) as fractions of the robot's
    advertised limits (Burger: 0.22 m/s, 2.84 rad/s), through the same wheel-speed loop and
    motors as scenario runs. Values outside [-1, 1] (however large) are clipped and counted in
    ``infos[agent]["action_clipped"]``. ``ValueError`` for: NaN or infinite values, anything
    but two real numbers (shape (1, 2), strings, complex numbers), an action for an agent
    that is not in the episode, a missing one. With ``action_delay`` or ``packet_loss`` the
    command passes the `CommandChannel` first.

    **Observation** (per agent, float32, own frame; clipped to the ranges; plus Gaussian noise
    of std ``sensor_noise`` when set):

{observation_layout(2).table()}

    (with ``k_neighbors`` = 2). ``state()`` gives the global state (world frame):

{state_layout(1).table()}

    (per-robot fields repeat for every robot).

    **Reward**: one team reward, the same for every agent, the sum of the parts reported as
    ``infos[agent]["reward_<part>"]``:

{table(["part", "value"], REWARD_TERMS)}

    **Episode end**: all agents *terminate* together when the box drops (its centre 5 cm below
    its start height, or tilted more than 0.5 rad), two robots touch, a robot tilts more
    than ``flip_angle``, or the physics diverged (the simulator raised `SimulationDiverged`:
    ``infos[agent]["diverged"]`` says what it detected, with ``diverged_step`` and
    ``diverged_time``; the observations and ``state()`` are those of the last good state);
    they are *truncated* after ``max_cycles`` steps (never a termination). ``infos[agent]``
    also carries ``t`` [s], ``place_error`` [m], ``packet_lost``, ``payload_dropped``,
    ``collision``, ``flipped``, ``diverged`` (None while the physics is sound); after reset,
    the episode's drawn ``conditions``. ``step()`` and ``state()`` before the first
    ``reset()`` raise ``RuntimeError``.

    **Copies**: the env pickles (also with cloudpickle, as SuperSuit's vector wrappers do)
    and deep-copies mid-episode; the copy goes on exactly as the original would (see
    `formation_mj.envs.common.FormationEnvBase`). The layouts are ``env.observation_layout``
    and ``env.state_layout`` (`formation_mj.envs.common.ObservationLayout`).

    **Arguments** (keywords; an unknown one raises ``ConfigError``):

{arguments_table(ARGUMENTS)}
    """


def parallel_env(**kwargs: Any) -> TransportEnv:
    """The native parallel environment."""
    return TransportEnv(**kwargs)


def raw_env(**kwargs: Any):
    """AEC form without the order-enforcing wrapper."""
    return parallel_to_aec_wrapper(parallel_env(**kwargs))


def env(**kwargs: Any):
    """AEC form, order enforced (PettingZoo's usual ``env()``)."""
    return OrderEnforcingWrapper(raw_env(**kwargs))
