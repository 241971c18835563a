"""The follow task: N followers keep a chain formation behind a leader robot.

Everything about ``follow_v0`` that does not depend on how many copies run: the observation
and state layouts, the reward terms, and `FollowTask`, the formation built from the keywords
and the task (`formation_mj.envs.core.Task`) over B copies on one batched simulator — their
leader paths, broadcast channels, cameras, observations, rewards and episode ends, over a
leading batch axis ``[B, …]``. The env core (`formation_mj.envs.core.TaskCopies`) runs it
with B = 1 in the PettingZoo env (`formation_mj.envs.follow_v0.FollowEnv`) and with B copies
in the vector env (`formation_mj.envs.follow_v0.FollowVectorEnv`), so copy b of the
vector env equals the parallel env under the same seed bit for bit.

Each copy draws from its own generator in the parallel env's order (conditions, leader
path, start, then at every step the command channel, the camera, the broadcast channel and
the sensor noise), and the per-robot geometry of an observation is computed with the same
scalar operations for every copy, so a copy's numbers do not depend on B.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from formation_mj.control.camera import Camera, CameraSpec
from formation_mj.control.effects import BatchedCommandChannel
from formation_mj.control.follow_formations import FollowFormation
from formation_mj.control.leaders import LeaderMotion, leader_command, random_path
from formation_mj.envs.common import (
    ObservationField,
    ObservationLayout,
    condition_sampler,
)
from formation_mj.envs.presets import ENV_EFFECTS, MESSAGE_EFFECTS
from formation_mj.errors import ConfigError
from formation_mj.maths import clip, mean, wrap_angle
from formation_mj.physics import make_simulator
from formation_mj.physics.footprints import disc_obstacle_gap
from formation_mj.physics.raycast import MAX_RANGE
from formation_mj.physics.robots import get_robot
from formation_mj.physics.world import Obstacle, RobotPlacement

NAME = "follow_v0"
# The effects follow_v0 models: every env's, and the predecessors' (v, ω) as messages.
EFFECTS = ENV_EFFECTS + MESSAGE_EFFECTS


def observation_layout(k: int, sensing_range: float = 1.0, second_leader: bool = False,
                       camera: CameraSpec | None = None) -> ObservationLayout:
    """Per-follower observation, in the follower's own frame (x forward, y left): what a
    real follower measures (range and bearing to the robot it follows — its predecessor —,
    relative heading, the predecessor's velocities as received over the channel, own
    odometry, neighbours within sensing range, its three range sensors); with
    ``second_leader`` (the ll family) also range and bearing to its second leader.

    With a ``camera`` (seed 004) the predecessor is seen only through it: ``leader_visible``,
    the camera's ``leader_range`` and ``leader_bearing`` (0 while not visible, held between
    samples), no relative heading and no place error (a camera measures neither), and the
    nearest obstacle point in the field of view (``obstacle_seen``, ``obstacle_distance``,
    ``obstacle_bearing``)."""
    s = float(sensing_range)
    second = [
        ObservationField("leader2_range", 1, 0.0, 5.0, "m",
                         "ll: distance to the other leader, robot k − 1 (0 for follower_0, which has "
                         "none)"),
        ObservationField("leader2_bearing", 1, -np.pi, np.pi, "rad",
                         "ll: bearing of the other leader in the own frame"),
    ] if second_leader else []
    if camera is None:
        sight = [
            ObservationField("leader_range", 1, 0.0, 5.0, "m",
                             "distance to the predecessor (the robot it follows)"),
            ObservationField("leader_bearing", 1, -np.pi, np.pi, "rad",
                             "bearing of the predecessor in the own frame"),
            *second,
            ObservationField("leader_heading", 1, -np.pi, np.pi, "rad",
                             "predecessor's heading minus own heading"),
        ]
        place = [ObservationField("place_error", 2, -3.0, 3.0, "m",
                                  "desired place (the family's, from the predecessor) minus own position")]
        obstacle = []
    else:
        sight = [
            ObservationField("leader_visible", 1, 0.0, 1.0, "-",
                             "camera: 1 while the predecessor is detected"),
            ObservationField("leader_range", 1, 0.0, camera.rho_max, "m",
                             "camera: ρ of the predecessor (0 while not visible)"),
            ObservationField("leader_bearing", 1, -np.pi, np.pi, "rad",
                             "camera: α of the predecessor (0 while not visible)"),
            *second,
        ]
        place = []
        obstacle = [
            ObservationField("obstacle_seen", 1, 0.0, 1.0, "-",
                             "camera: 1 when an obstacle point is within the field of view and "
                             "obstacle_range"),
            ObservationField("obstacle_distance", 1, 0.0, camera.obstacle_range, "m",
                             "camera: ρ_o of the nearest obstacle point (obstacle_range when none)"),
            ObservationField("obstacle_bearing", 1, -np.pi, np.pi, "rad",
                             "camera: α_o of that point (0 when none)"),
        ]
    return ObservationLayout([
        *sight,
        ObservationField("leader_v", 1, -1.0, 1.0, "m/s",
                         "predecessor's forward speed, as received over the channel"),
        ObservationField("leader_omega", 1, -10.0, 10.0, "rad/s",
                         "predecessor's yaw rate, as received over the channel"),
        *place,
        *obstacle,
        ObservationField("v", 1, -1.0, 1.0, "m/s", "own measured forward speed"),
        ObservationField("omega", 1, -10.0, 10.0, "rad/s", "own measured yaw rate"),
        ObservationField("neighbours", 2 * k, -s, s, "m",
                         f"positions of the {k} nearest other robots, nearest first; (0, 0) beyond "
                         "sensing_range"),
        ObservationField("neighbour_seen", k, 0.0, 1.0, "-",
                         "1 where that neighbour is within sensing_range"),
        ObservationField("ranges", 3, 0.0, MAX_RANGE, "m", "range sensors (front, left, right)"),
    ])


def state_layout(n_robots: int) -> ObservationLayout:
    """Global state (world frame) for centralized critics and controllers; robot 0 is the leader."""
    n = n_robots
    return ObservationLayout([
        ObservationField("robot_poses", 4 * n, -1e3, 1e3, "m, -",
                         "x, y, cos θ, sin θ of every robot (leader first)"),
        ObservationField("robot_velocities", 2 * n, -10.0, 10.0, "m/s, rad/s", "v, ω of every robot"),
        ObservationField("places", 2 * (n - 1), -1e3, 1e3, "m", "every follower's desired place"),
        ObservationField("reference", 4, -1e3, 1e3, "m, -", "x, y, cos θ, sin θ of the leader's reference"),
        ObservationField("time", 1, 0.0, 1e7, "s", "time since reset"),
    ])


REWARD_TERMS = [
    ("alive", "+w_alive every step"),
    ("formation", "−w_formation · mean_i ‖place_i − p_i‖  (place_i: the family's place from the actual "
                  "poses)"),
    ("heading", "−w_heading · mean_i |wrap(θ_pred(i) − θ_i)|"),
    ("control", "−w_control · mean_i ‖a_i‖²  (a_i after clipping to [-1, 1])"),
    ("energy", "−w_energy · mean_i E_i, E_i [J] the electrical energy follower i's motors drew in "
               "the step (end-of-step power V·(V − Kω)/R' held over control_dt, braking counted 0)"),
    ("action_rate", "−w_action_rate · mean_i ‖a_i − a_i,prev‖²  (the first step's against 0)"),
    ("cap", "+ the amount by which formation + heading + control + energy + action_rate cost more "
            "than w_alive (usually 0): the step's shaping never goes below −w_alive"),
    ("collision", "−w_collision if any two robots (leader included) touch"),
    ("diverged", "−w_diverged if the physics diverged this step (shaping then from the last good state)"),
]



def build_formation(p: Mapping[str, Any]) -> FollowFormation:
    """The keywords' formation, each per-follower list checked for its length."""
    n, family = p["n_followers"], p["family"]

    def per_follower(key: str, count: int) -> np.ndarray:
        if len(p[key]) not in (1, count):
            raise ConfigError(f"{NAME}.{key}", f"expected one number or {count} (one per "
                                               f"follower{' after the first' if count < n else ''}), "
                                               f"got {len(p[key])}")
        return np.broadcast_to(np.asarray(p[key], float), (count,))

    follows = tuple(range(n)) if p["follows"] is None else p["follows"]
    if p["follows"] is not None and family in ("ll", "offset") and follows != tuple(range(n)):
        raise ConfigError(f"{NAME}.follows", f"the {family} family keeps the chain "
                                             f"{list(range(n))}; got {list(follows)}")
    if len(follows) != n:
        raise ConfigError(f"{NAME}.follows", f"expected {n} robot indices (one per follower), "
                                             f"got {len(follows)}")
    for i, j in enumerate(follows):
        if not 0 <= j <= i:
            raise ConfigError(f"{NAME}.follows[{i}]", f"follower_{i} is robot {i + 1}: it may "
                                                      f"follow robots 0 … {i}, got {j}")
    if family == "lpsi":
        first, second = per_follower("l_d", n), per_follower("psi_d", n)
    elif family == "dphi":
        first, second = per_follower("d_d", n), per_follower("phi_d", n)
    elif family == "offset":
        first, second = per_follower("d_x", n), per_follower("d_y", n)
        if np.any(np.hypot(first, second) == 0.0):
            raise ConfigError(f"{NAME}.d_x", "a follower's displacement (d_x, d_y) must not be 0")
    else:
        if n < 2:
            raise ConfigError(f"{NAME}.n_followers", "the ll family needs at least 2 followers "
                                                     "(the second is the first with two leaders)")
        head_l, head_psi = per_follower("l_d", n), per_follower("psi_d", n)
        first = np.concatenate([head_l[:1], per_follower("l13_d", n - 1)])
        second = np.concatenate([head_psi[:1], per_follower("l23_d", n - 1)])
    return FollowFormation(family, tuple(int(j) for j in follows),
                           tuple(float(x) for x in first), tuple(float(x) for x in second))


class FollowTask:
    """The follow `formation_mj.envs.core.Task`, configured from ``follow_v0``'s parsed
    keywords (a controller's set-up already merged in): the robot type, the formation and
    who follows whom, the leader's fixed reference (or the default random path), the
    condition sampler, the action scale, the obstacles and the layouts; `build_simulator`
    makes one world of it."""

    NAME = NAME
    reward_terms = REWARD_TERMS

    def __init__(self, p: Mapping[str, Any]):
        n = p["n_followers"]
        if p["path_speed"][0] > p["path_speed"][1] or p["path_segment"][0] > p["path_segment"][1]:
            raise ConfigError(f"{NAME}.path_speed", "low must not exceed high (path_speed, path_segment)")
        self.params = p
        self.robot = get_robot(p["robot"])
        self.formation = build_formation(p)
        self.formation.check(self.robot.body_radius, f"{NAME}.{p['family']}")
        self.follows = np.array(self.formation.follows)
        nominal = self.formation.nominal((0.0, 0.0, 0.0))
        gap = nominal[1:, :2] - nominal[self.follows, :2]
        self.range_d = np.hypot(gap[:, 0], gap[:, 1])  # distance to the followed robot at zero error
        self.limits = np.array([self.robot.v_max, self.robot.omega_max])
        self.sampler = condition_sampler(p, NAME, supported=EFFECTS)
        self.possible_agents = [f"follower_{i}" for i in range(n)]
        self.agent_robots = slice(1, None)  # robot 0, the leader, is scripted
        self.k = min(p["k_neighbors"], n)
        self.observation_layout = observation_layout(self.k, p["sensing_range"],
                                                     second_leader=p["family"] == "ll", camera=p["camera"])
        self.state_layout = state_layout(n + 1)
        fixed = p["leader"] if p["leader"] != "random" else None
        self.random_leader = fixed is None
        self.leader_pose0 = np.array(fixed.pose0 if fixed is not None and fixed.pose0 else (0.0, 0.0, 0.0))
        self.motion: LeaderMotion = fixed.motion if fixed is not None else random_path(
            np.random.default_rng(0), p["max_cycles"] * p["control_dt"], p["path_speed"],
            p["path_turn"], p["path_segment"])
        self.obstacles: tuple[Obstacle, ...] = p["obstacles"]
        self._start = self.start_poses(None)
        for i, (x, y, _) in enumerate(self._start):
            for k, obstacle in enumerate(self.obstacles):
                if disc_obstacle_gap(x, y, self.robot.body_radius, obstacle) < 0.0:
                    who = "the leader" if i == 0 else f"follower_{i - 1}"
                    raise ConfigError(f"{NAME}.obstacles[{k}]", f"{who} starts at ({x:.3g}, {y:.3g}) "
                                                                f"inside this {obstacle.kind}; move it")

    def build_simulator(self):
        """One world of this task (the leader and the followers on their places, range
        sensors, the obstacles) under the preset's fixed conditions."""
        p = self.params
        placements = [RobotPlacement(self.robot, x, y, th) for x, y, th in self._start]
        return make_simulator(p["backend"], placements, p["control_dt"], self.sampler.fixed().physics,
                              obstacles=self.obstacles, range_sensors=True)

    def draw_motion(self, rng: np.random.Generator) -> LeaderMotion:
        """The leader's reference of an episode: a random path drawn from ``rng``, or the
        fixed one (no draw)."""
        p = self.params
        if not self.random_leader:
            return self.motion
        return random_path(rng, p["max_cycles"] * p["control_dt"], p["path_speed"], p["path_turn"],
                           p["path_segment"])

    def start_poses(self, rng: np.random.Generator | None) -> np.ndarray:
        """[N+1, 3]: the leader on its reference at t = 0, each follower on its place (with the
        heading of the robot it follows, already placed), ``start_lag`` [m] further back along
        that heading and perturbed by ``start_noise`` from ``rng`` (none without)."""
        n = len(self.possible_agents)
        poses = np.empty((n + 1, 3))
        poses[0] = self.leader_pose0
        pos_noise, yaw_noise = self.params["start_noise"]
        lag = self.params["start_lag"]
        for i in range(n):
            pred = poses[self.follows[i]]
            poses[i + 1, 2] = pred[2]  # the place of a dphi follower depends on its own heading
            place = self.formation.place(i, poses)
            place -= lag * np.array([math.cos(pred[2]), math.sin(pred[2])])
            heading = pred[2]
            if rng is not None:
                place = place + rng.uniform(-pos_noise, pos_noise, 2)
                heading = heading + rng.uniform(-yaw_noise, yaw_noise)
            poses[i + 1] = place[0], place[1], heading
        return poses

    # --- the Task protocol over B copies (formation_mj.envs.core) ---------------------------
    def allocate(self, n_envs: int) -> None:
        """Per-copy state, copy first: leader paths, the broadcast channel of the predecessors'
        (v, ω), cameras and their samples, and what the last read found."""
        b, n = n_envs, len(self.possible_agents)
        self.motions = [self.motion] * b
        self.broadcast = BatchedCommandChannel(b, n)
        self.cameras: list[Camera | None] = [None] * b
        self.camera_samples: list[dict[str, np.ndarray] | None] = [None] * b
        self.poses = np.zeros((b, n + 1, 3))
        self.velocities = np.zeros((b, n + 1, 2))
        self.places = np.zeros((b, n, 2))
        self.ranges = np.zeros((b, n))
        self.received = np.zeros((b, n, 2))  # predecessors' (v, ω) as the followers last received them

    def initialize_episode(self, copies, b: int, rng: np.random.Generator) -> np.ndarray:
        """Copy ``b``'s leader path (a random one drawn from ``rng``) and start poses."""
        self.motions[b] = self.draw_motion(rng)
        return self.start_poses(rng)

    def begin_episodes(self, copies, env_ids: Sequence[int]) -> None:
        p = self.params
        for b in env_ids:
            episode, rng = copies.episodes[b], copies.rngs[b]
            self.broadcast.reset(b, episode.message_delay_steps, episode.effects.message_loss, rng)
            if p["camera"] is not None:  # robot i + 1 watches the robot it follows; the leader none
                self.cameras[b] = Camera(p["camera"], copies.sims[b], p["control_dt"], rng,
                                         [-1, *(int(j) for j in self.follows)], field=f"{NAME}.camera")
        self.received[env_ids] = 0.0
        self._read(copies, env_ids)

    def commands(self, copies, executed: np.ndarray) -> np.ndarray:
        """The leaders' own commands (their tracking law, clipped to the limits, not through
        the channel) in row 0, the followers' ``executed`` after it."""
        commands = np.empty((copies.n_envs, len(self.possible_agents) + 1, 2))
        commands[:, 1:] = executed
        for b in range(copies.n_envs):
            commands[b, 0] = clip(self.leader_command(copies, b), -self.limits, self.limits)
        return commands

    def after_step(self, copies, good: Sequence[int], sound: np.ndarray) -> None:
        """Read the sound copies; the predecessors' new (v, ω) go through the broadcast channel."""
        self._read(copies, good)
        received, _ = self.broadcast.send(self.velocities[:, self.follows], active=sound)
        self.received[sound] = received[sound]

    def termination(self, copies, good: Sequence[int]) -> dict[str, np.ndarray]:
        """Two robots (the leader included) or a robot and an obstacle touching; a robot flipped."""
        collided = np.zeros(copies.n_envs, dtype=bool)
        flipped = np.zeros(copies.n_envs, dtype=bool)
        if good:
            tilts = copies.batch.robot_tilts()
            for b in good:
                hits = copies.sims[b].collisions()
                collided[b] = bool(hits.robots or hits.obstacles)
                flipped[b] = bool((tilts[b] > self.params["flip_angle"]).any())
        return {"collision": collided, "flipped": flipped}

    def leader_pose(self, b: int, t: float) -> np.ndarray:
        """Copy ``b``'s leader reference pose (x_r, y_r, θ_r) at ``t`` [s]."""
        return self.motions[b].pose(t, self.leader_pose0)

    def leader_command(self, copies, b: int) -> np.ndarray:
        """Copy ``b``'s leader's (v, ω) from its tracking law (before clipping)."""
        t = float(copies.t[b])
        v_r, w_r = self.motions[b].command(t)
        return np.array(leader_command(self.poses[b, 0], self.leader_pose(b, t), v_r, w_r,
                                       self.params["leader_gains"]))

    def _read(self, copies, env_ids: Sequence[int]) -> None:
        """Read copies ``env_ids`` once: poses, velocities, places, ranges to the followed
        robots, and this step's camera sample (every robot's row; the leader's watches nobody)."""
        poses, velocities = copies.batch.robot_states()
        for b in env_ids:
            self.poses[b] = poses[b]
            self.velocities[b] = velocities[b]
            self.places[b] = self.formation.places(self.poses[b])
            rel = self.poses[b, self.follows, :2] - self.poses[b, 1:, :2]
            self.ranges[b] = np.hypot(rel[:, 0], rel[:, 1])
            camera = self.cameras[b]
            if camera is not None:
                sample = camera.sample(float(copies.t[b]))
                self.camera_samples[b] = {key: np.array(value) for key, value in sample.items()}

    def observe(self, copies, b: int) -> np.ndarray:
        """Copy ``b``'s observations [N, size] float32 (noise from its generator, clipped)."""
        layout, k, s = self.observation_layout, self.k, self.params["sensing_range"]
        poses, n = self.poses[b], len(self.possible_agents)
        xy, theta = poses[:, :2], poses[:, 2]
        obs = np.empty((n, layout.size))
        second = self.formation.family == "ll"
        at = layout.positions
        seen_at = layout.slice("neighbour_seen")  # (a slice, also for k = 1)
        others_of = self._others(n + 1)
        camera = self.camera_samples[b]
        ranges, places = self.ranges[b], self.places[b]
        received, velocities = self.received[b], self.velocities[b]
        for i in range(n):
            me, pred = i + 1, self.follows[i]
            c, sn = math.cos(theta[me]), math.sin(theta[me])
            rot = np.array([[c, sn], [-sn, c]])  # world → own frame
            to_pred = rot @ (xy[pred] - xy[me])
            if camera is None:
                obs[i, at["leader_range"]] = ranges[i]
                obs[i, at["leader_bearing"]] = math.atan2(to_pred[1], to_pred[0])
                obs[i, at["leader_heading"]] = wrap_angle(theta[pred] - theta[me])
                obs[i, at["place_error"]] = rot @ (places[i] - xy[me])
            else:
                seen = bool(camera["visible"][me])
                obs[i, at["leader_visible"]] = float(seen)
                obs[i, at["leader_range"]] = camera["rho"][me] if seen else 0.0
                obs[i, at["leader_bearing"]] = camera["alpha"][me] if seen else 0.0
                near = bool(camera["obstacle_seen"][me])
                obs[i, at["obstacle_seen"]] = float(near)
                obs[i, at["obstacle_distance"]] = (camera["obstacle_distance"][me] if near
                                                   else self.params["camera"].obstacle_range)
                obs[i, at["obstacle_bearing"]] = camera["obstacle_bearing"][me] if near else 0.0
            if second:
                other = self.formation.second_leader(i)
                to_second = rot @ (xy[other] - xy[me]) if other >= 0 else np.zeros(2)
                obs[i, at["leader2_range"]] = math.hypot(*to_second)
                obs[i, at["leader2_bearing"]] = math.atan2(to_second[1], to_second[0])
            obs[i, at["leader_v"]] = received[i, 0]
            obs[i, at["leader_omega"]] = received[i, 1]
            obs[i, at["v"]] = velocities[me, 0]
            obs[i, at["omega"]] = velocities[me, 1]
            others = others_of[me]
            offsets = (xy[others] - xy[me]) @ rot.T
            dist = np.hypot(offsets[:, 0], offsets[:, 1])
            order = np.argsort(dist, kind="stable")[:k]
            seen = dist[order] <= s
            obs[i, at["neighbours"]] = np.where(seen[:, None], offsets[order], 0.0).ravel()
            obs[i, seen_at] = seen
        obs[:, at["ranges"]] = copies.sims[b].range_readings()[1:]
        noise = copies.episodes[b].effects.sensor_noise
        if noise > 0:
            obs += copies.rngs[b].normal(0.0, noise, obs.shape)
        return clip(obs, layout.low, layout.high).astype(np.float32)

    def _others(self, count: int) -> list[np.ndarray]:
        """``np.delete(np.arange(count), i)`` for every robot i, made once."""
        others = self.__dict__.get("_others_cache")
        if others is None or len(others) != count:
            others = self._others_cache = [np.delete(np.arange(count), i) for i in range(count)]
            for row in others:
                row.setflags(write=False)
        return others

    def reward(self, copies, clipped: np.ndarray, sound: np.ndarray, failures: Mapping[str, np.ndarray],
               energy: np.ndarray, rate: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Reward parts [B] (`REWARD_TERMS`) and the per-follower ``place_error`` and
        ``range_error`` [B, N] (of the last good state where a copy diverged)."""
        p, follows = self.params, self.follows
        gap = self.places - self.poses[:, 1:, :2]
        error = np.hypot(gap[..., 0], gap[..., 1])
        heading = np.abs(wrap_angle(self.poses[:, follows, 2] - self.poses[:, 1:, 2]))
        shaping = {"formation": -p["w_formation"] * mean(error, 1),
                   "heading": -p["w_heading"] * mean(heading, 1),
                   "control": -p["w_control"] * mean(np.add.reduce(clipped ** 2, axis=2), 1),
                   "energy": -p["w_energy"] * mean(energy, 1),
                   "action_rate": -p["w_action_rate"] * mean(rate, 1)}
        cost = -sum(shaping.values())
        alive = np.full(copies.n_envs, float(p["w_alive"]))
        parts = {"alive": alive, **shaping, "cap": np.maximum(cost - alive, 0.0),
                 "collision": -p["w_collision"] * failures["collision"],
                 "diverged": -p["w_diverged"] * ~sound}
        return parts, {"place_error": error, "range_error": self.ranges - self.range_d}

    def state(self, copies, b: int) -> np.ndarray:
        """Copy ``b``'s global state (world frame, `state_layout`), clipped, float32."""
        layout, poses = self.state_layout, self.poses[b]
        t = float(copies.t[b])
        state = np.empty(layout.size)
        state[layout.slice("robot_poses")] = np.column_stack(
            [poses[:, :2], np.cos(poses[:, 2]), np.sin(poses[:, 2])]).ravel()
        state[layout.slice("robot_velocities")] = self.velocities[b].ravel()
        state[layout.slice("places")] = self.places[b].ravel()
        ref = self.leader_pose(b, t)
        state[layout.slice("reference")] = ref[0], ref[1], math.cos(ref[2]), math.sin(ref[2])
        state[layout.index("time")] = t
        return np.clip(state, layout.low, layout.high).astype(np.float32)
