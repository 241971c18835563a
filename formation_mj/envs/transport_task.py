"""The transport task: N robots carry a box along the reference of a virtual leader.

The keywords (`ARGUMENTS`), the observation and state layouts, the reward terms, the
functions that compute observations, rewards and episode ends over a leading batch axis
``[B, …]``, and `TransportTask`, the `formation_mj.envs.core.Task` that calls them. The
PettingZoo env (`formation_mj.envs.transport_v0.TransportEnv`) is the env core at B = 1,
the vector env (`formation_mj.envs.transport_v0.TransportVectorEnv`) the core at B, so a
copy of the vector env equals the parallel env under the same seed bit for bit
(dm_control's physics/task split: the simulators read the physics, this module scores it).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, cast

import numpy as np

from formation_mj.control.formation import CircularFormation
from formation_mj.control.trajectories import Trajectory, make_reference
from formation_mj.envs.common import (
    CONDITION_ARGUMENTS,
    RENDER_MODE,
    W_DIVERGED,
    Argument,
    ObservationField,
    ObservationLayout,
    a_table,
    action_rate_argument,
    condition_sampler,
    energy_argument,
    integer_in,
    number_in,
    numbers_in,
)
from formation_mj.envs.presets import ENV_EFFECTS
from formation_mj.errors import ConfigError
from formation_mj.maths import clip, mean, wrap_angle, yaw_from_quat
from formation_mj.physics import make_simulator
from formation_mj.physics.robots import get_robot
from formation_mj.physics.world import PayloadSpec, RobotPlacement
from formation_mj.validation import check_choice

NAME = "transport_v0"
EFFECTS = ENV_EFFECTS  # the effects transport_v0 models (no messages between robots)
DROP_HEIGHT = 0.05  # [m] below its start height the box counts as dropped (as in metrics)
DROP_TILT = 0.5  # [rad]
LEADER_KEPT = 10_000  # times whose leader poses and places a single env keeps (`TransportTask.leader_at`)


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
    Argument("w_alive", 1.0, "reward for every step of the episode; the shaping costs of a step are "
             "capped at it, so a step is never worth less than 0 and ending an episode early never pays",
             number_in(0.0, 1e6)),
    Argument("w_formation", 1.0, "weight of the mean place error [1/m]", number_in(0.0, 1e6)),
    Argument("w_payload_slip", 1.0, "weight of the box's speed relative to its carriers [s/m]",
             number_in(0.0, 1e6)),
    Argument("w_tilt", 1.0, "weight of the box's tilt [1/rad]", number_in(0.0, 1e6)),
    Argument("w_control", 0.01, "weight of the mean squared action", number_in(0.0, 1e6)),
    energy_argument(),
    action_rate_argument(),
    Argument("w_collision", 10.0, "penalty when robots touch", number_in(0.0, 1e6)),
    Argument("w_drop", 10.0, "penalty when the box drops", number_in(0.0, 1e6)),
    W_DIVERGED,
    Argument("flip_angle", 1.0, "a robot tilted more than this [rad] has flipped",
             number_in(0.0, 3.2, False)),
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
    ("alive", "+w_alive every step"),
    ("formation", "−w_formation · mean_i ‖place_i − p_i‖"),
    ("payload_slip", "−w_payload_slip · ‖Δ(box − carriers' centroid)‖ / control_dt"),
    ("tilt", "−w_tilt · box tilt"),
    ("control", "−w_control · mean_i ‖a_i‖²  (a_i after clipping to [-1, 1])"),
    ("energy", "−w_energy · mean_i E_i, E_i [J] the electrical energy robot i's motors drew in "
               "the step (end-of-step power V·(V − Kω)/R' held over control_dt, braking counted 0)"),
    ("action_rate", "−w_action_rate · mean_i ‖a_i − a_i,prev‖²  (the first step's against 0)"),
    ("cap", "+ the amount by which formation + payload_slip + tilt + control + energy + action_rate "
            "cost more than w_alive (usually 0): the step's shaping never goes below −w_alive"),
    ("collision", "−w_collision if any two robots touch"),
    ("drop", "−w_drop if the box dropped this step"),
    ("diverged", "−w_diverged if the physics diverged this step (formation and tilt are then "
                 "those of the last good state, slip, collision and drop 0)"),
]


@dataclass(frozen=True)
class Snapshot:
    """What the simulators read at one instant, for B copies of the task (B = 1 in the
    parallel env); observations, rewards and state all use it, so each step reads the
    simulator once."""

    t: np.ndarray  # [B] [s]
    poses: np.ndarray  # [B, N, 3]
    velocities: np.ndarray  # [B, N, 2]
    leader: np.ndarray  # [B, 3] (x, y, θ)
    leader_velocity: np.ndarray  # [B, 2]
    places: np.ndarray  # [B, N, 2]
    box: np.ndarray  # [B, 5] (x, y, z, yaw, tilt)

    def where(self, keep: np.ndarray, other: Snapshot) -> Snapshot:
        """This snapshot for the copies ``keep`` (bool [B]), ``other``'s for the rest."""
        def pick(a, b):
            return np.where(keep.reshape(keep.shape + (1,) * (a.ndim - 1)), a, b)
        return Snapshot(*(pick(getattr(self, f.name), getattr(other, f.name)) for f in fields(self)))


# --- the task, over a leading batch axis -------------------------------------------------------
# The parallel env (B = 1) and the vector env (B copies) call the same functions, so copy b of
# the vector env equals a parallel env under the same seed bit for bit.
def leader_poses(reference, t: np.ndarray) -> np.ndarray:
    """The virtual leader rides on the reference: [B, 3] (x_d(t), y_d(t), heading of ẋ_d)
    at times ``t`` [B] [s]."""
    return leader_motion(reference, t)[0]


def leader_motion(reference, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`leader_poses` [B, 3] and the reference velocity (ẋ_d, ẏ_d) [B, 2] at times ``t`` [B]
    [s], the velocity computed once for both where the reference's heading is the
    direction of its velocity (`Trajectory.heading`, every shipped reference)."""
    t = np.asarray(t, dtype=float)
    out = np.empty((t.size, 3))
    out[:, :2] = reference.position(t)
    velocity = reference.velocity(t)
    if getattr(type(reference), "heading", None) is Trajectory.heading:
        out[:, 2] = np.arctan2(velocity[..., 1], velocity[..., 0])
    else:
        out[:, 2] = reference.heading(t)
    return out, velocity


def read_snapshot(t, poses, velocities, payload_poses, payload_tilts, reference, formation,
                  leader: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> Snapshot:
    """The snapshot of B copies from their simulator readings (``payload_poses`` [B, 7] and
    ``payload_tilts`` [B], or None on the kinematic backend); ``leader``: the leader's poses,
    its velocity and the places at ``t`` (`leader_motion` and the formation's targets) where
    the caller has them."""
    t = np.asarray(t, dtype=float)
    if leader is None:
        leader_pose, leader_velocity = leader_motion(reference, t)
        places = formation.targets_batch(leader_pose)
    else:
        leader_pose, leader_velocity, places = leader
    box = np.empty((len(leader_pose), 5))
    if payload_poses is None:  # kinematic: a virtual box rides level on the centroid, leader's heading
        box[:, :2] = poses[..., :2].mean(axis=1)
        box[:, 2] = 0.0
        box[:, 3] = leader_pose[:, 2]
        box[:, 4] = 0.0
    else:
        box[:, :3] = payload_poses[:, :3]
        box[:, 3] = yaw_from_quat(payload_poses[:, 3:7])
        box[:, 4] = payload_tilts
    return Snapshot(t=t, poses=poses, velocities=velocities, leader=leader_pose,
                    leader_velocity=leader_velocity, places=places, box=box)


def box_offsets(now: Snapshot) -> np.ndarray:
    """[B, 2] box centre minus the robots' centroid [m] (zero on the kinematic backend)."""
    return now.box[:, :2] - mean(now.poses[..., :2], 1)


def observe(now: Snapshot, layout: ObservationLayout, k: int, order: np.ndarray | None = None) -> np.ndarray:
    """[B, N, size] observations (float64, before noise and clipping), each in its robot's
    frame (see `observation_layout`); ``order``: `observation_order` of the layout, where the
    caller keeps it."""
    xy, theta = now.poses[..., :2], now.poses[..., 2]
    b, n = theta.shape
    offsets = xy[:, None, :, :] - xy[:, :, None, :]  # [b, i, j] = p_j − p_i
    distance = offsets[..., 0] ** 2 + offsets[..., 1] ** 2
    diagonal = np.arange(n)
    distance[:, diagonal, diagonal] = np.inf
    nearest = np.argsort(distance, axis=2)[..., :k]
    # every planar vector of robot i, to be rotated into its frame at once: [B, N, 3 + k, 2]
    m = 3 + k
    vectors = np.empty((b, n, m, 2))
    np.subtract(now.places, xy, out=vectors[:, :, 0])
    vectors[:, :, 1] = now.leader_velocity[:, None, :]
    np.subtract(now.box[:, None, :2], xy, out=vectors[:, :, 2])
    vectors[:, :, 3:] = offsets[np.arange(b)[:, None, None], diagonal[None, :, None], nearest]
    # the values in the order of `observation_order`: the rotated vectors (x, y of each), the
    # leader's and the box's heading relative to the own one (wrapped), v, ω, the box's tilt
    values = np.empty((b, n, 2 * m + 5))
    c, s = np.cos(theta)[..., None], np.sin(theta)[..., None]
    x, y = vectors[..., 0], vectors[..., 1]
    np.add(c * x, s * y, out=values[..., 0:2 * m:2])
    np.add(-s * x, c * y, out=values[..., 1:2 * m:2])
    angles = values[..., 2 * m:2 * m + 2]
    np.subtract(now.leader[:, 2:3], theta, out=angles[..., 0])
    np.subtract(now.box[:, 3:4], theta, out=angles[..., 1])
    angles[...] = wrap_angle(angles)
    values[..., 2 * m + 2:2 * m + 4] = now.velocities
    values[..., 2 * m + 4] = now.box[:, 4:5]
    return values[..., observation_order(layout, k) if order is None else order]


def observation_order(layout: ObservationLayout, k: int) -> np.ndarray:
    """Where each entry of an observation comes from in `observe`'s values: their indices in
    the layout's order."""
    at, m = layout.slice, 3 + k
    sources = {"place_error": [0, 1], "leader_velocity": [2, 3], "payload_offset": [4, 5],
               "neighbours": list(range(6, 2 * m)), "heading_error": [2 * m], "payload_yaw": [2 * m + 1],
               "v": [2 * m + 2], "omega": [2 * m + 3], "payload_tilt": [2 * m + 4]}
    order = np.empty(layout.size, dtype=np.intp)
    for name, where in sources.items():
        order[at(name)] = where
    return order


def finish_observations(obs: np.ndarray, noise: np.ndarray, rngs, layout: ObservationLayout) -> np.ndarray:
    """Gaussian sensor noise of std ``noise[b]`` on copy b (drawn from its generator
    ``rngs[b]``), clipped to the layout's ranges, as float32."""
    for b in np.flatnonzero(noise > 0):
        obs[b] += rngs[b].normal(0.0, noise[b], obs.shape[1:])
    clip(obs, layout.low, layout.high, out=obs)
    return obs.astype(np.float32)


def global_state(now: Snapshot, layout: ObservationLayout) -> np.ndarray:
    """[B, size] global state (world frame, see `state_layout`), clipped, float32."""
    b = len(now.t)
    state = np.empty((b, layout.size))
    poses = now.poses
    state[:, layout.slice("robot_poses")] = np.stack(
        [poses[..., 0], poses[..., 1], np.cos(poses[..., 2]), np.sin(poses[..., 2])], axis=-1).reshape(b, -1)
    state[:, layout.slice("robot_velocities")] = now.velocities.reshape(b, -1)
    state[:, layout.slice("places")] = now.places.reshape(b, -1)
    leader = now.leader
    state[:, layout.slice("leader")] = np.stack(
        [leader[:, 0], leader[:, 1], np.cos(leader[:, 2]), np.sin(leader[:, 2])], axis=-1)
    state[:, layout.slice("leader_velocity")] = now.leader_velocity
    state[:, layout.slice("payload")] = now.box
    state[:, layout.index("time")] = now.t
    return np.clip(state, layout.low, layout.high).astype(np.float32)


@dataclass(frozen=True)
class StepOutcome:
    """The reward parts (name -> [B], `REWARD_TERMS`) and episode-end flags [B] of a step."""

    parts: dict[str, np.ndarray]
    place_error: np.ndarray  # [B, N] [m]
    dropped: np.ndarray
    collided: np.ndarray
    flipped: np.ndarray
    box_offset: np.ndarray  # [B, 2], the next step's slip anchor

    @property
    def reward(self) -> np.ndarray:
        """[B] team reward: the sum of the parts in `REWARD_TERMS` order."""
        return cast(np.ndarray, sum(self.parts.values()))


def episode_failures(now: Snapshot, box_start_height: np.ndarray | None, sound: np.ndarray,
                     contacts: np.ndarray, tilts: np.ndarray,
                     p: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """[B] bool each: the box dropped (below its start height by `DROP_HEIGHT`, or tilted
    beyond `DROP_TILT`; never without a box), two robots touch, a robot flipped (the last two
    only where ``sound``)."""
    if box_start_height is None:
        dropped = np.zeros(len(now.t), dtype=bool)
    else:
        dropped = (now.box[:, 2] < box_start_height - DROP_HEIGHT) | (now.box[:, 4] > DROP_TILT)
    collided = sound & np.logical_or.reduce(contacts, axis=1)
    flipped = sound & np.logical_or.reduce(tilts > p["flip_angle"], axis=1)
    return dropped, collided, flipped


def score(now: Snapshot, actions: np.ndarray, slip_anchor: np.ndarray, box_start_height: np.ndarray | None,
          sound: np.ndarray, contacts: np.ndarray, tilts: np.ndarray, p: Mapping[str, Any],
          energy: np.ndarray, rate: np.ndarray,
          flags: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> StepOutcome:
    """Reward parts (`REWARD_TERMS`: the alive bonus, the shaping costs capped at it, the
    failure penalties) and episode ends of B copies. ``actions`` [B, N, 2] after clipping;
    ``sound`` [B]: the copy's physics did not diverge (a diverged copy's ``now`` is its last
    good snapshot and its contacts and tilts are not read); ``contacts`` [B, N] and ``tilts``
    [B, N] from the simulators; ``box_start_height`` [B] [m] or None without a box;
    ``energy`` [B, N] [J] (`formation_mj.envs.common.drawn_energy`, 0 where not sound) and
    ``rate`` [B, N] (`formation_mj.envs.common.action_change`); ``flags``: `episode_failures`
    of the same inputs where the caller has them already."""
    gap = now.places - now.poses[..., :2]
    error = np.sqrt(gap[..., 0] ** 2 + gap[..., 1] ** 2)
    offset = box_offsets(now)
    moved = offset - slip_anchor
    slip = np.sqrt(moved[:, 0] ** 2 + moved[:, 1] ** 2) / p["control_dt"]
    dropped, collided, flipped = flags or episode_failures(now, box_start_height, sound, contacts, tilts, p)
    alive = np.full(len(error), float(p["w_alive"]))
    shaping = {
        "formation": -p["w_formation"] * mean(error, 1),
        "payload_slip": -p["w_payload_slip"] * slip,
        "tilt": -p["w_tilt"] * now.box[:, 4],
        "control": -p["w_control"] * mean(np.add.reduce(actions ** 2, axis=2), 1),
        "energy": -p["w_energy"] * mean(energy, 1),
        "action_rate": -p["w_action_rate"] * mean(rate, 1),
    }
    cost = -sum(shaping.values())
    parts = {
        "alive": alive,
        **shaping,
        "cap": np.maximum(cost - alive, 0.0),  # the shaping cost beyond w_alive is given back
        "collision": -p["w_collision"] * collided,
        "drop": -p["w_drop"] * dropped,
        "diverged": -p["w_diverged"] * ~sound,
    }
    return StepOutcome(parts, error, dropped, collided, flipped, offset)


def start_poses(reference, formation, start_lag: float, start_noise, rng: np.random.Generator) -> np.ndarray:
    """[N, 3] start poses of one copy: every robot ``start_lag`` [m] behind its place along
    the leader's heading, perturbed uniformly by ``start_noise`` (position [m], heading
    [rad]) from ``rng``."""
    leader = leader_poses(reference, np.zeros(1))
    places = formation.targets_batch(leader)[0]
    leader = leader[0]
    heading = np.array([np.cos(leader[2]), np.sin(leader[2])])
    pos_noise, yaw_noise = start_noise
    n = len(places)
    poses = np.empty((n, 3))
    poses[:, :2] = places - start_lag * heading + rng.uniform(-pos_noise, pos_noise, (n, 2))
    poses[:, 2] = leader[2] + rng.uniform(-yaw_noise, yaw_noise, n)
    return poses


def _task_from_scenario(path: str, explicit: Collection[str]) -> dict[str, Any]:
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


class TransportTask:
    """The transport `formation_mj.envs.core.Task`, configured from ``transport_v0``'s parsed
    keywords ``p`` (a scenario file's robots, formation, reference, payload and conditions
    merged in, the keywords named in ``explicit`` winning): the robot type, the reference and
    formation, the condition sampler, the action scale and the layouts; `build_simulator`
    makes one world of it. Over B copies it keeps the latest `Snapshot` (``now``), the box's
    start heights and the slip anchors, and computes observations, rewards and state with
    the batched functions of this module."""

    NAME = NAME
    reward_terms = REWARD_TERMS
    kinematic_batch = True  # reads poses, velocities, contacts and tilts only
    warp_batch = True  # the same through the batch's readers: the vector env may run on MuJoCo Warp

    def __init__(self, p: Mapping[str, Any], explicit: Collection[str] = ()):
        p = dict(p)
        task = _task_from_scenario(p["scenario"], explicit) if p["scenario"] else {}
        p.update({k: v for k, v in task.items() if k in p})
        self.params = p
        self.robot = get_robot(p["robot"])
        n = p["n_robots"]
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agent_robots = slice(None)  # every robot is an agent
        self.reference = task.get("reference_object") or make_reference(p["reference"],
                                                                        field=f"{NAME}.reference")
        angles = task.get("angles", 2.0 * np.pi * np.arange(n) / n)
        self.formation = CircularFormation(p["formation_radius"], angles, leader="reference")
        self.sampler = condition_sampler(p, NAME, base=task.get("base_conditions"), supported=EFFECTS)
        self.k = min(p["k_neighbors"], n - 1)
        self.limits = np.array([self.robot.v_max, self.robot.omega_max])
        self.observation_layout = observation_layout(self.k)
        self.observation_order = observation_order(self.observation_layout, self.k)
        self.state_layout = state_layout(n)

    def build_simulator(self):
        """One world of this task: the robots on their places at t = 0, under the preset's
        fixed conditions (the vector env builds one per copy)."""
        p = self.params
        places = self.formation.targets_batch(leader_poses(self.reference, np.zeros(1)))[0]
        heading = float(self.reference.heading(0.0))
        placements = [RobotPlacement(self.robot, x, y, heading) for x, y in places]
        payload = PayloadSpec(p["payload_size"]) if p["backend"] == "mujoco" else None
        return make_simulator(p["backend"], placements, p["control_dt"], self.sampler.fixed().physics,
                              payload=payload)

    # --- the Task protocol over B copies (formation_mj.envs.core) ---------------------------
    def allocate(self, n_envs: int) -> None:
        self.now: Snapshot | None = None  # every copy's latest sound reading
        self.box_start_height: np.ndarray | None = None  # [B] [m]; None without a box
        self.slip_anchor = np.zeros((n_envs, 2))  # [B, 2] the box offset the slip is measured from
        self.contacts = np.zeros((n_envs, len(self.possible_agents)), dtype=bool)
        self.tilts = np.zeros((n_envs, len(self.possible_agents)))
        self.flags: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # this step's failures

    def initialize_episode(self, copies, b: int, rng: np.random.Generator) -> np.ndarray:
        p = self.params
        return start_poses(self.reference, self.formation, p["start_lag"], p["start_noise"], rng)

    def begin_episodes(self, copies, env_ids: Sequence[int]) -> None:
        """Read the copies at their starts: snapshot, box start heights, slip anchors."""
        started = self.read(copies)
        if self.now is None or len(env_ids) == copies.n_envs:
            self.now = started
            if self.params["backend"] == "mujoco":  # the box rides on the MuJoCo robots only
                self.box_start_height = started.box[:, 2].copy()
        else:
            mask = np.zeros(copies.n_envs, dtype=bool)
            mask[env_ids] = True
            self.now = started.where(mask, self.now)
            if self.box_start_height is not None:
                self.box_start_height[env_ids] = started.box[env_ids, 2]
        self.slip_anchor[env_ids] = box_offsets(self.now)[env_ids]

    def commands(self, copies, executed: np.ndarray) -> np.ndarray:
        return executed

    def after_step(self, copies, good: Sequence[int], sound: np.ndarray) -> None:
        """A new snapshot for the sound copies (a diverged copy's last good one stands)."""
        fresh = self.read(copies)
        assert self.now is not None  # (begin_episodes read every copy)
        self.now = fresh if len(good) == copies.n_envs else fresh.where(sound, self.now)

    def read(self, copies) -> Snapshot:
        """Every copy's `Snapshot` now."""
        batch = copies.batch
        t = np.asarray(copies.t, dtype=float)
        poses, velocities = batch.robot_states()
        return read_snapshot(t, poses, velocities, batch.payload_poses(), batch.payload_tilts(),
                             self.reference, self.formation, self.leader_at(t))

    def __getstate__(self) -> dict[str, Any]:
        """Copies (pickle, deepcopy) leave out the kept leader poses (`leader_at`)."""
        state = self.__dict__.copy()
        state.pop("_leader_kept", None)
        return state

    def leader_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The leader's poses [B, 3], its velocity [B, 2] and the places [B, N, 2] at times
        ``t`` [B]. They depend on the time alone, and every episode passes through the same
        times, so a single copy's (B = 1) are kept per time (read-only; up to `LEADER_KEPT`
        times) and each is computed once, with the same calls."""
        reference, formation = self.reference, self.formation
        if t.size != 1:
            leader, velocity = leader_motion(reference, t)
            return leader, velocity, formation.targets_batch(leader)
        kept = self.__dict__.setdefault("_leader_kept", {})
        of = kept.get("of")
        if of is None or of[0] is not reference or of[1] is not formation or len(kept) > LEADER_KEPT:
            kept.clear()
            kept["of"] = (reference, formation)
        key = float(t[0])
        found = kept.get(key)
        if found is None:
            leader, velocity = leader_motion(reference, t)
            found = kept[key] = (leader, velocity, formation.targets_batch(leader))
            for array in found:
                array.setflags(write=False)
        return found

    def observe(self, copies, b: int) -> np.ndarray:
        return self.observe_batch(copies, [b])[0]

    def observe_batch(self, copies, env_ids: Sequence[int]) -> np.ndarray:
        """[len(env_ids), N, size] observations of those copies (noise from each one's
        generator), computed across every copy at once."""
        assert self.now is not None
        layout = self.observation_layout
        noise = np.zeros(copies.n_envs)
        for b in env_ids:
            noise[b] = copies.episodes[b].effects.sensor_noise
        obs = finish_observations(observe(self.now, layout, self.k, self.observation_order), noise,
                                  copies.rngs, layout)
        return obs if copies.n_envs == 1 else obs[env_ids]  # (one copy: env_ids is [0])

    def termination(self, copies, good: Sequence[int]) -> dict[str, np.ndarray]:
        """The box dropped, robots touching, a robot flipped (contacts and tilts read where sound)."""
        assert self.now is not None
        sound = np.zeros(copies.n_envs, dtype=bool)
        sound[good] = True
        if len(good) == copies.n_envs:  # every copy sound: nothing to mask
            self.contacts = copies.batch.robot_contacts()
            self.tilts = copies.batch.robot_tilts()
        elif good:
            self.contacts = copies.batch.robot_contacts() & sound[:, None]
            self.tilts = np.where(sound[:, None], copies.batch.robot_tilts(), 0.0)
        else:
            self.contacts = np.zeros_like(self.contacts)
            self.tilts = np.zeros_like(self.tilts)
        self.flags = dropped, collided, flipped = episode_failures(
            self.now, self.box_start_height, sound, self.contacts, self.tilts, self.params)
        return {"payload_dropped": dropped, "collision": collided, "flipped": flipped}

    def reward(self, copies, clipped: np.ndarray, sound: np.ndarray, failures: Mapping[str, np.ndarray],
               energy: np.ndarray, rate: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """`REWARD_TERMS` [B] and the per-robot ``place_error`` [B, N]; the slip anchors move on."""
        assert self.now is not None
        outcome = score(self.now, clipped, self.slip_anchor, self.box_start_height, sound, self.contacts,
                        self.tilts, self.params, energy, rate, self.flags)
        self.slip_anchor = outcome.box_offset
        return outcome.parts, {"place_error": outcome.place_error}

    def state(self, copies, b: int) -> np.ndarray:
        return self.state_batch(copies)[b]

    def state_batch(self, copies) -> np.ndarray:
        assert self.now is not None
        return global_state(self.now, self.state_layout)
