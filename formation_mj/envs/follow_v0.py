"""``follow_v0``: N followers keep a chain formation behind a leader robot (PettingZoo).

The leader–follower task of seed 001 as a multi-agent environment: robot 0 is the *leader*,
driven by the environment along a reference (a `formation_mj.control.leaders` motion, or a
randomized smooth path drawn per episode); the *followers* ``follower_0 … follower_{N-1}``
(robots 1 … N) are the agents. The formation is given in the terms of a leader–follower
controller family (`formation_mj.control.follow_formations`): by default seed 001's l–ψ chain
(§4.2, (4.12)-(4.13)), follower i keeping the distance l_i [m] and the bearing ψ_i [rad] from
its predecessor (follower i−1, the leader for follower 0) in the predecessor's frame; or
seed 001's l–l, seed 002's (d, φ) or seed 003's global offsets. ``controller=NAME`` sets the
whole task up in one controller's terms (`CONTROLLER_SETUPS`: its family, formation
parameters, robots, leader and control step).

Module functions follow PettingZoo's conventions: `parallel_env` (native), `env` (AEC,
order enforced), `raw_env` (AEC without the order wrapper); the env is registered as
``formation_mj/Follow-v0`` (``pettingzoo.make("parallel", …)``). The class docstring's
tables are generated from the specs the code uses.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils import OrderEnforcingWrapper
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from formation_mj.control.camera import Camera, CameraSpec
from formation_mj.control.controllers import follow_setups
from formation_mj.control.controllers.s004_fov import study_c_data, study_c_setup
from formation_mj.control.follow_formations import FAMILIES, FollowFormation
from formation_mj.control.leaders import LeaderMotion, leader_command, make_leader, random_path
from formation_mj.envs.common import (
    CONDITION_ARGUMENTS,
    RENDER_MODE,
    RENDER_MODES,
    W_DIVERGED,
    Argument,
    CommandChannel,
    FormationEnvBase,
    ObservationField,
    ObservationLayout,
    action_array,
    action_change,
    action_rate_argument,
    arguments_table,
    check_finite,
    clip_unit,
    draw_episode,
    drawn_energy,
    energy_argument,
    integer_in,
    number_in,
    numbers_in,
    table,
)
from formation_mj.errors import ConfigError, SimulationDiverged
from formation_mj.maths import wrap_angle
from formation_mj.physics import make_simulator
from formation_mj.physics.footprints import disc_obstacle_gap
from formation_mj.physics.raycast import MAX_RANGE
from formation_mj.physics.robots import get_robot
from formation_mj.physics.world import Obstacle, RobotPlacement
from formation_mj.validation import check_choice, check_number

__all__ = ["ARGUMENTS", "CONTROLLER_SETUPS", "NAME", "REWARD_TERMS", "FollowEnv", "env",
           "observation_layout", "parallel_env", "raw_env",
           "state_layout", "controller_setup", "study_c_data", "study_c_setup"]

NAME = "follow_v0"


def _leader_table(field: str, value: Any) -> Any:
    """``"random"`` or a `formation_mj.control.leaders` table (checked by ``make_leader``)."""
    if value == "random":
        return value
    if not isinstance(value, Mapping):
        raise ConfigError(field, f"expected 'random' or a leader table such as "
                                 f"{{'kind': 'unicycle', 'v': 0.1, 'omega': 0.05}}, got {value!r}")
    return make_leader(value, field, pose="optional")


def _per_follower(low: float, high: float, low_inclusive: bool = True):
    """A keyword check: one number for every follower, or a list with one per follower
    (the length is checked against ``n_followers`` later)."""
    def check(field: str, value: Any) -> tuple[float, ...]:
        if isinstance(value, (list, tuple)):
            if not value:
                raise ConfigError(field, "expected a number or a non-empty list of numbers")
            return tuple(check_number(f"{field}[{i}]", x, low, high, low_inclusive=low_inclusive)
                         for i, x in enumerate(value))
        return (check_number(field, value, low, high, low_inclusive=low_inclusive),)
    return check


def _robot_indices(field: str, value: Any) -> tuple[int, ...] | None:
    """``None`` or a list of robot indices (checked against the followers later)."""
    if value is None:
        return None
    if not isinstance(value, (list, tuple)) or not value:
        raise ConfigError(field, f"expected None or a list of robot indices, got {value!r}")
    out = []
    for i, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, (int, np.integer)):
            raise ConfigError(f"{field}[{i}]", f"expected a robot index, got {x!r}")
        out.append(int(x))
    return tuple(out)


_BELOW_HALF_PI = math.pi / 2 - 1e-9

# controller name -> the keywords that set follow_v0 up in that controller's own terms (each
# controller's `FollowSetup.keywords`; for one read from a scenario file, that file's name)
CONTROLLER_SETUPS: dict[str, dict[str, Any]] = {
    name: {"source": setup.source} if setup.source else setup.keywords()
    for name, setup in follow_setups().items()}


def _obstacle_list(field: str, value: Any) -> tuple:
    if value is None or (isinstance(value, (list, tuple)) and not value):
        return ()
    from formation_mj.physics.world import obstacles_from_tables

    if isinstance(value, tuple):
        value = list(value)
    if isinstance(value, list) and all(isinstance(v, Obstacle) for v in value):
        return tuple(value)
    return obstacles_from_tables(value, field)


def _camera_spec(field: str, value: Any) -> CameraSpec | None:
    if value is None or isinstance(value, CameraSpec):
        return None if value is None else value.validate(field)
    return CameraSpec.from_mapping(value, field)


def controller_setup(name: str) -> dict[str, Any]:
    """The keywords ``controller=name`` sets: the registered controller's own
    `FollowSetup.keywords` (a fresh dict each call)."""
    setups = follow_setups()
    if name not in setups:
        raise ConfigError(f"{NAME}.controller", f"unknown controller {name!r}; allowed: "
                                                f"{', '.join(setups)}")
    return setups[name].keywords()


def _controller_setup(field: str, value: Any) -> str | None:
    return None if value is None else check_choice(field, value, tuple(follow_setups()))


ARGUMENTS = [
    Argument("controller", None, "set the task up in a leader–follower controller's own terms: "
             "one of CONTROLLER_SETUPS (its family, formation, robots, leader, control step); "
             "the other keywords override its settings", _controller_setup),
    Argument("n_followers", 3, "number of followers N (agents follower_0 … follower_{N-1}; "
             "robots 1 … N, robot 0 is the leader)", integer_in(1, 8)),
    Argument("robot", "burger", "robot type of every robot (formation_mj.physics.robots.ROBOTS)",
             lambda f, v: get_robot(v, f).name),
    Argument("l_d", 0.4, "desired distance l_i [m] from follower i to its predecessor, seed 001 "
             "(4.12); one number or one per follower", _per_follower(0.0, 5.0, False)),
    Argument("psi_d", math.pi, "desired bearing ψ_i [rad] of follower i in its predecessor's frame "
             "(π: straight behind), seed 001 (4.13); one number or one per follower",
             _per_follower(-2 * math.pi, 2 * math.pi)),
    Argument("family", "lpsi", "formation family (formation_mj.control.follow_formations): 'lpsi' "
             "(seed 001 l–ψ), 'll' (seed 001 l–l), 'dphi' (seed 002 (d, φ)), 'offset' (seed 003 "
             "global displacement)", lambda f, v: check_choice(f, v, FAMILIES)),
    Argument("follows", None, "the robot each follower follows (its first leader), one index per "
             "follower, each below the follower's own robot index (follower i is robot i + 1); "
             "None: the chain 0, 1, …, N−1 (ll and offset always use the chain)", _robot_indices),
    Argument("d_d", 0.4, "dphi: distance d_i [m] at which follower i sees the robot it follows, "
             "seed 002 (2); one number or one per follower", _per_follower(0.0, 5.0, False)),
    Argument("phi_d", 0.0, "dphi: angle φ_i [rad] of that robot in the follower's OWN frame, "
             "|φ_i| < π/2, seed 002 (2); one number or one per follower",
             _per_follower(-_BELOW_HALF_PI, _BELOW_HALF_PI)),
    Argument("d_x", 0.4, "offset: displacement d_x [m] of follower i behind the robot it follows, "
             "GLOBAL frame, seed 003 (5); one number or one per follower", _per_follower(-5.0, 5.0)),
    Argument("d_y", 0.0, "offset: displacement d_y [m], global frame, seed 003 (5)",
             _per_follower(-5.0, 5.0)),
    Argument("l13_d", 0.3, "ll: distance [m] of follower k ≥ 1 from robot k − 1, its first leader, "
             "seed 001 (4.17); one number or one per follower after the first",
             _per_follower(0.0, 5.0, False)),
    Argument("l23_d", 0.4, "ll: distance [m] of follower k ≥ 1 from robot k, its second leader; "
             "one number or one per follower after the first", _per_follower(0.0, 5.0, False)),
    Argument("leader", "random", "the leader's reference: 'random' (a smooth path drawn per episode, "
             "see path_*) or a formation_mj.control.leaders table (unicycle, line, line_arc, "
             "piecewise; optional pose)", _leader_table),
    Argument("path_speed", (0.05, 0.12), "random path: v_r drawn per segment from [low, high] [m/s]",
             numbers_in(("low [m/s]", "high [m/s]"), 0.0, 10.0)),
    Argument("path_turn", 0.25, "random path: ω_r drawn per segment from [-path_turn, path_turn] [rad/s]",
             number_in(0.0, 10.0)),
    Argument("path_segment", (4.0, 12.0), "random path: segment durations drawn from [low, high] [s]",
             numbers_in(("low [s]", "high [s]"), 0.0, 1e4, low_inclusive=False)),
    Argument("leader_gains", (1.0, 4.0, 2.0), "(k_x [1/s], k_y [1/m²], k_θ [1/m]) of the leader's "
             "tracking law (Kanayama et al. 1990)", numbers_in(("k_x", "k_y", "k_theta"), 0.0, 1e3)),
    Argument("control_dt", 0.1, "seconds per env step (commands held, zero-order hold)",
             number_in(0.0, 1.0, False)),
    Argument("max_cycles", 300, "steps before truncation", integer_in(1, 10**7)),
    Argument("backend", "mujoco", "'mujoco' (contact physics) or 'kinematic' (ideal unicycles)",
             lambda f, v: check_choice(f, v, ("mujoco", "kinematic"))),
    *CONDITION_ARGUMENTS,
    Argument("start_lag", 0.05, "followers start this far behind their places [m]", number_in(0.0, 1.0)),
    Argument("start_noise", (0.02, 0.05), "uniform start perturbation (position [m], heading [rad])",
             numbers_in(("position [m]", "heading [rad]"), 0.0, 1.0)),
    Argument("obstacles", (), "static obstacles: a list of tables as a scenario's [[obstacles]] "
             "(kind box / cylinder / wall / polygon, size, position, yaw, vertices); touching one "
             "is a collision", _obstacle_list),
    Argument("camera", None, "None, or a formation_mj.control.camera.CameraSpec table (rho_min, "
             "rho_max, alpha_min, alpha_max, obstacle_range, rate, noise_rho, noise_alpha, "
             "dropout): each follower then sees the robot it follows only through its field-of-"
             "view camera (seed 004) and measures the nearest obstacle in it", _camera_spec),
    Argument("k_neighbors", 2, "nearest other robots in each observation", integer_in(1, 8)),
    Argument("sensing_range", 1.0, "robots farther than this [m] are not seen as neighbours",
             number_in(0.0, 10.0, False)),
    Argument("w_alive", 1.0, "reward for every step; the shaping costs of a step are capped at it, "
             "so a step is never worth less than 0 and ending early never pays", number_in(0.0, 1e6)),
    Argument("w_formation", 1.0, "weight of the mean place error [1/m]", number_in(0.0, 1e6)),
    Argument("w_heading", 0.1, "weight of the mean heading difference to the predecessor [1/rad]",
             number_in(0.0, 1e6)),
    Argument("w_control", 0.01, "weight of the mean squared action", number_in(0.0, 1e6)),
    energy_argument("mean over the followers"),
    action_rate_argument("mean over the followers"),
    Argument("w_collision", 10.0, "penalty when robots touch", number_in(0.0, 1e6)),
    W_DIVERGED,
    Argument("flip_angle", 1.0, "a robot tilted more than this [rad] has flipped",
             number_in(0.0, 3.2, False)),
    RENDER_MODE,
]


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


class FollowEnv(FormationEnvBase, ParallelEnv):
    metadata = {"name": NAME, "render_modes": RENDER_MODES, "render_fps": 10,
                "is_parallelizable": True}
    NAME = NAME
    ARGUMENTS = ARGUMENTS

    def __init__(self, **kwargs: Any):
        setup = kwargs.get("controller")
        if isinstance(setup, str) and setup in follow_setups():
            kwargs = {**controller_setup(setup), **kwargs}
        p = self._configure(kwargs)
        n = p["n_followers"]
        if p["path_speed"][0] > p["path_speed"][1] or p["path_segment"][0] > p["path_segment"][1]:
            raise ConfigError(f"{NAME}.path_speed", "low must not exceed high (path_speed, path_segment)")
        self.robot = get_robot(p["robot"])
        self.formation = self._formation(p)
        self.formation.check(self.robot.body_radius, f"{NAME}.{p['family']}")
        self.follows = np.array(self.formation.follows)
        nominal = self.formation.nominal((0.0, 0.0, 0.0))
        gap = nominal[1:, :2] - nominal[self.follows, :2]
        self.range_d = np.hypot(gap[:, 0], gap[:, 1])  # distance to the followed robot at zero error
        self.limits = np.array([self.robot.v_max, self.robot.omega_max])
        self.sampler = self._condition_sampler()
        self.possible_agents = [f"follower_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.k = min(p["k_neighbors"], n)
        self.observation_layout = observation_layout(self.k, p["sensing_range"],
                                                     second_leader=p["family"] == "ll",
                                                     camera=p["camera"])
        self.state_layout = state_layout(n + 1)
        self._observation_space = self.observation_layout.space()
        self._action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.state_space = self.state_layout.space()
        fixed = p["leader"] if p["leader"] != "random" else None
        self.leader_pose0 = np.array(fixed.pose0 if fixed is not None and fixed.pose0 else (0.0, 0.0, 0.0))
        self.motion: LeaderMotion = fixed.motion if fixed is not None else random_path(
            np.random.default_rng(0), p["max_cycles"] * p["control_dt"], p["path_speed"],
            p["path_turn"], p["path_segment"])
        self.episode = self.sampler.fixed()
        self.obstacles: tuple[Obstacle, ...] = p["obstacles"]
        start = self._start_poses(None)
        for i, (x, y, _) in enumerate(start):
            for k, obstacle in enumerate(self.obstacles):
                if disc_obstacle_gap(x, y, self.robot.body_radius, obstacle) < 0.0:
                    who = "the leader" if i == 0 else f"follower_{i - 1}"
                    raise ConfigError(f"{NAME}.obstacles[{k}]", f"{who} starts at ({x:.3g}, {y:.3g}) "
                                                                f"inside this {obstacle.kind}; move it")
        placements = [RobotPlacement(self.robot, x, y, th) for x, y, th in start]
        self.sim = make_simulator(p["backend"], placements, p["control_dt"], self.episode.physics,
                                  obstacles=self.obstacles, range_sensors=True)
        self.camera: Camera | None = None  # built at reset, on the episode's generator
        self.camera_sample: dict[str, np.ndarray] | None = None
        self.np_random = np.random.default_rng()

    # --- PettingZoo API ------------------------------------------------------------------
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._observation_space

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._action_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        rng = self.np_random
        p = self.params
        self.episode = episode = draw_episode(self.sampler, self.sim, rng)
        if p["leader"] == "random":
            self.motion = random_path(rng, p["max_cycles"] * p["control_dt"], p["path_speed"],
                                      p["path_turn"], p["path_segment"])
        poses = self._start_poses(rng)
        self._start_episode(episode, poses, rng)
        n = len(self.possible_agents)
        self.channel = CommandChannel(n, episode.action_delay, episode.packet_loss, rng)
        self.broadcast = CommandChannel(n, episode.action_delay, episode.packet_loss, rng)
        self.received = np.zeros((n, 2))  # predecessors' (v, ω) as the followers last received them
        if p["camera"] is not None:  # robot i + 1 watches the robot it follows; the leader none
            self.camera = Camera(p["camera"], self.sim, p["control_dt"], rng,
                                 [-1, *(int(j) for j in self.follows)], field=f"{NAME}.camera")
        self.agents = list(self.possible_agents)
        self._previous_actions = np.zeros((n, 2))
        self._read()
        self._last_observations = self._observations()
        infos = {a: {"t": 0.0, "conditions": episode} for a in self.agents}
        self._render_human()
        return self._copy(self._last_observations), infos

    def step(self, actions: Mapping[str, Any]):
        self._require_reset("step")
        if not self.agents:
            raise RuntimeError(f"{NAME}: step() after the episode ended; call reset()")
        raw = self._action_rows(actions)
        check_finite(raw, NAME)
        clipped, n_clipped = clip_unit(raw)
        executed, lost = self.channel.send(clipped * self.limits)
        leader = np.clip(self._leader_command(), -self.limits, self.limits)
        try:
            self.sim.step(np.vstack([leader[None], executed]), "unicycle")
        except SimulationDiverged as err:
            self.diverged = err
        self.steps += 1
        self.t = self.steps * self.params["control_dt"]
        sound = self.diverged is None
        collided = flipped = False
        energy = np.zeros(len(self.possible_agents))
        if sound:
            energy = drawn_energy(self.robot.motor, self.sim.motor_voltages()[None, 1:],
                                  self.sim.wheel_speeds()[None, 1:], self.episode.physics.torque_scale,
                                  self.params["control_dt"])[0]
            self._read()
            self.received, _ = self.broadcast.send(self.velocities[self.follows])
            self._last_observations = self._observations()
            hits = self.sim.collisions()
            collided = bool(hits.robots or hits.obstacles)
            flipped = bool((self.sim.robot_tilts() > self.params["flip_angle"]).any())
        rate = action_change(clipped, self._previous_actions)
        self._previous_actions = clipped
        parts, error = self._score(clipped, sound, collided, energy, rate)
        reward = float(sum(parts.values()))
        terminated = collided or flipped or not sound
        truncated = (not terminated) and self.steps >= self.params["max_cycles"]
        divergence = self.divergence_info()
        infos = {}
        for i, agent in enumerate(self.possible_agents):
            infos[agent] = {"t": self.t, "place_error": float(error[i]),
                            "range_error": float(self.ranges[i] - self.range_d[i]),
                            "action_clipped": int(n_clipped[i]), "packet_lost": bool(lost[i]),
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
        layout, poses = self.state_layout, self.poses
        state = np.empty(layout.size)
        state[layout.slice("robot_poses")] = np.column_stack(
            [poses[:, :2], np.cos(poses[:, 2]), np.sin(poses[:, 2])]).ravel()
        state[layout.slice("robot_velocities")] = self.velocities.ravel()
        state[layout.slice("places")] = self.places.ravel()
        ref = self.leader_pose(self.t)
        state[layout.slice("reference")] = ref[0], ref[1], math.cos(ref[2]), math.sin(ref[2])
        state[layout.index("time")] = self.t
        return np.clip(state, layout.low, layout.high).astype(np.float32)

    @property
    def reference(self) -> LeaderMotion:
        """The leader's reference inputs (v_r(t), ω_r(t)) of this episode; its pose is
        `leader_pose`."""
        return self.motion

    # --- internals ---------------------------------------------------------------------
    @staticmethod
    def _formation(p: Mapping[str, Any]) -> FollowFormation:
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

    def leader_pose(self, t: float) -> np.ndarray:
        """The leader's reference pose (x_r, y_r, θ_r) at ``t`` [s]: the motion integrated
        exactly from the leader's start pose (`formation_mj.control.leaders.LeaderMotion.pose`)."""
        return self.motion.pose(t, self.leader_pose0)

    def _leader_command(self) -> np.ndarray:
        v_r, w_r = self.motion.command(self.t)
        return np.array(leader_command(self.poses[0], self.leader_pose(self.t), v_r, w_r,
                                       self.params["leader_gains"]))

    def _start_poses(self, rng: np.random.Generator | None) -> np.ndarray:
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

    def _read(self) -> None:
        """Read the simulator once: poses, velocities, places, ranges to the followed robots."""
        self.poses = self.sim.robot_poses().copy()
        self.velocities = self.sim.body_velocities().copy()
        self.places = self.formation.places(self.poses)
        rel = self.poses[self.follows, :2] - self.poses[1:, :2]
        self.ranges = np.hypot(rel[:, 0], rel[:, 1])
        if self.camera is not None:  # this step's sample, every robot's row (the leader's watches nobody)
            self.camera_sample = {key: np.array(value) for key, value in self.camera.sample(self.t).items()}

    def _observations(self) -> dict[str, np.ndarray]:
        layout, k, s = self.observation_layout, self.k, self.params["sensing_range"]
        poses, n = self.poses, len(self.possible_agents)
        xy, theta = poses[:, :2], poses[:, 2]
        obs = np.empty((n, layout.size))
        second = self.formation.family == "ll"
        camera = self.camera_sample
        for i in range(n):
            me, pred = i + 1, self.follows[i]
            c, sn = math.cos(theta[me]), math.sin(theta[me])
            rot = np.array([[c, sn], [-sn, c]])  # world → own frame
            to_pred = rot @ (xy[pred] - xy[me])
            if camera is None:
                obs[i, layout.index("leader_range")] = self.ranges[i]
                obs[i, layout.index("leader_bearing")] = math.atan2(to_pred[1], to_pred[0])
                obs[i, layout.index("leader_heading")] = wrap_angle(theta[pred] - theta[me])
                obs[i, layout.slice("place_error")] = rot @ (self.places[i] - xy[me])
            else:
                seen = bool(camera["visible"][me])
                obs[i, layout.index("leader_visible")] = float(seen)
                obs[i, layout.index("leader_range")] = camera["rho"][me] if seen else 0.0
                obs[i, layout.index("leader_bearing")] = camera["alpha"][me] if seen else 0.0
                near = bool(camera["obstacle_seen"][me])
                obs[i, layout.index("obstacle_seen")] = float(near)
                obs[i, layout.index("obstacle_distance")] = (camera["obstacle_distance"][me] if near
                                                             else self.params["camera"].obstacle_range)
                obs[i, layout.index("obstacle_bearing")] = camera["obstacle_bearing"][me] if near else 0.0
            if second:
                other = self.formation.second_leader(i)
                to_second = rot @ (xy[other] - xy[me]) if other >= 0 else np.zeros(2)
                obs[i, layout.index("leader2_range")] = math.hypot(*to_second)
                obs[i, layout.index("leader2_bearing")] = math.atan2(to_second[1], to_second[0])
            obs[i, layout.index("leader_v")] = self.received[i, 0]
            obs[i, layout.index("leader_omega")] = self.received[i, 1]
            obs[i, layout.index("v")] = self.velocities[me, 0]
            obs[i, layout.index("omega")] = self.velocities[me, 1]
            others = np.delete(np.arange(n + 1), me)
            offsets = (xy[others] - xy[me]) @ rot.T
            dist = np.hypot(offsets[:, 0], offsets[:, 1])
            order = np.argsort(dist, kind="stable")[:k]
            seen = dist[order] <= s
            obs[i, layout.slice("neighbours")] = np.where(seen[:, None], offsets[order], 0.0).ravel()
            obs[i, layout.slice("neighbour_seen")] = seen
        obs[:, layout.slice("ranges")] = self.sim.range_readings()[1:]
        noise = self.episode.sensor_noise
        if noise > 0:
            obs += self.np_random.normal(0.0, noise, obs.shape)
        obs = np.clip(obs, layout.low, layout.high).astype(np.float32)
        return {agent: obs[i] for i, agent in enumerate(self.possible_agents)}

    def _score(self, clipped: np.ndarray, sound: bool, collided: bool, energy: np.ndarray,
               rate: np.ndarray) -> tuple[dict[str, float], np.ndarray]:
        p = self.params
        gap = self.places - self.poses[1:, :2]
        error = np.hypot(gap[:, 0], gap[:, 1])
        heading = np.abs(wrap_angle(self.poses[self.follows, 2] - self.poses[1:, 2]))
        shaping = {"formation": -p["w_formation"] * float(error.mean()),
                   "heading": -p["w_heading"] * float(heading.mean()),
                   "control": -p["w_control"] * float(np.mean(np.sum(clipped ** 2, axis=1))),
                   "energy": -p["w_energy"] * float(energy.mean()),
                   "action_rate": -p["w_action_rate"] * float(rate.mean())}
        cost = -sum(shaping.values())
        alive = float(p["w_alive"])
        parts = {"alive": alive, **shaping, "cap": max(cost - alive, 0.0),
                 "collision": -p["w_collision"] * float(collided),
                 "diverged": -p["w_diverged"] * float(not sound)}
        return parts, error

    def _action_rows(self, actions: Mapping[str, Any]) -> np.ndarray:
        """[N, 2] actions in ``possible_agents`` order; unknown, missing or malformed ones
        raise ``ValueError``."""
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


def _short(value: Any) -> str:
    """A set-up value for the docstring table, numbers to 4 significant digits."""
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_short(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k}: {_short(v)}" for k, v in value.items()) + "}"
    return repr(value)


FollowEnv.__doc__ = f"""N followers keep a chain formation (l–ψ) behind a leader robot.

    **Robots**: robot 0 is the leader, robots 1 … N the followers (agents ``follower_0`` …
    ``follower_{{N-1}}``), all of type ``robot``. The leader follows its reference q_r(t) —
    the ``leader`` table's `formation_mj.control.leaders` motion from its ``pose`` (default
    (0, 0, 0)), or with ``leader="random"`` a smooth random path drawn from the seed at
    every reset (`random_path`) — under the env's own tracking law (Kanayama et al. 1990,
    `leader_command`): v = v_r cos e_θ + k_x e_x, ω = ω_r + v_r (k_y e_y + k_θ sin e_θ),
    clipped to the robot's limits, not through the channel. ``env.leader_pose(t)`` is q_r(t).

    **Formation** (``family``, `formation_mj.control.follow_formations`), from the *actual* poses,
    j the robot follower i follows (``follows``; default its predecessor in the chain):

    - ``lpsi`` (default; seed 001 (4.12)-(4.13) with c = 0): p_j + l_i (cos(θ_j + ψ_i),
      sin(θ_j + ψ_i)), keywords ``l_d``, ``psi_d``. Default l = 0.4 m, ψ = π: a column.
    - ``ll`` (seed 001 (4.16)-(4.18)): follower_0 as lpsi; follower k ≥ 1 at ``l13_d`` from
      robot k − 1 and ``l23_d`` from robot k, behind them.
    - ``dphi`` (seed 002 (2)): p_j − d_i (cos(θ_i + φ_i), sin(θ_i + φ_i)), ``d_d``, ``phi_d``
      (the followed robot seen at d, φ in the follower's own frame).
    - ``offset`` (seed 003 (5)): p_j − (d_x, d_y), ``d_x``, ``d_y`` in the global frame.

    ``controller=NAME`` sets the task up in that controller's terms, `CONTROLLER_SETUPS`
    (the other keywords override it):

{table(["controller", "setup"],
       [(name, ", ".join(f"{k}={_short(v)}" for k, v in setup.items()))
        for name, setup in CONTROLLER_SETUPS.items()])}

    **Action** (per agent): Box(-1, 1, (2,), float32) = (v, ω) as fractions of the robot's
    limits (Burger: 0.22 m/s, 2.84 rad/s), through the `CommandChannel` (``action_delay``,
    ``packet_loss``). Values outside [-1, 1] are clipped and counted in
    ``infos[agent]["action_clipped"]``; ``ValueError`` for NaN or infinite values, anything
    but two real numbers, an action for an unknown agent, a missing one.

    **Observation** (per agent, float32, own frame; clipped to the ranges; plus Gaussian
    noise of std ``sensor_noise`` when set). The predecessor's (v, ω) reach the follower over
    a channel with the same delay and loss as the commands:

{observation_layout(2).table()}

    (with ``k_neighbors`` = 2, ``sensing_range`` = 1 m). ``state()`` (world frame):

{state_layout(2).table()}

    (per-robot fields repeat for every robot).

    **Reward**: one team reward, the sum of the parts reported as ``infos[agent]["reward_<part>"]``;
    the shaping costs are capped at ``w_alive``, so a step is never worth less than 0 and
    failing early never pays (as in ``transport_v0``):

{table(["part", "value"], REWARD_TERMS)}

    **Episode end**: all agents *terminate* together when two robots touch (the leader
    included), a robot tilts more than ``flip_angle``, or the physics diverged
    (``infos[agent]["diverged"]``); they are *truncated* after ``max_cycles`` steps (never a
    termination). ``infos[agent]`` also carries ``t`` [s], ``place_error`` [m],
    ``range_error`` [m] (distance to the followed robot minus its value at zero error),
    ``packet_lost``, ``collision``, ``flipped``; after reset the episode's ``conditions``.

    **Arguments** (keywords; an unknown one raises ``ConfigError``):

{arguments_table(ARGUMENTS)}
    """


def parallel_env(**kwargs: Any) -> FollowEnv:
    """The native parallel environment."""
    return FollowEnv(**kwargs)


def raw_env(**kwargs: Any):
    """AEC form without the order-enforcing wrapper."""
    return parallel_to_aec_wrapper(parallel_env(**kwargs))


def env(**kwargs: Any):
    """AEC form, order enforced (PettingZoo's usual ``env()``)."""
    return OrderEnforcingWrapper(raw_env(**kwargs))
