"""``formation_mj/Tracking-v0``: one robot tracks a reference trajectory (Gymnasium).

The class docstring is generated from the specs that build the spaces and parse the
keywords (Gymnasium v5 style: action and observation tables, reward, episode end,
arguments).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from formation_mj.physics import make_simulator
from formation_mj.physics.world import RobotPlacement
from formation_mj.envs.common import (RENDER_MODES, Argument, CommandChannel, EnvRenderer,
                                      ObservationField, a_table, arguments_table, check_actions,
                                      check_render_mode, clip_unit, draw_episode, layout_bounds,
                                      layout_table, number_in, parse_arguments, table,)
from formation_mj.maths import to_body_frame, wrap_angle
from formation_mj.envs.presets import PRESETS, ConditionSampler
from formation_mj.physics.robots import get_robot
from formation_mj.control.trajectories import make_reference
from formation_mj.validation import check_choice, check_number

NAME = "Tracking-v0"

ARGUMENTS = [
    Argument("robot", "burger", "robot type (formation_mj.physics.robots.ROBOTS)", lambda f, v: get_robot(v, f).name),
    Argument("reference", {"kind": "ellipse", "semi_axes": [1.0, 0.7], "period": 120.0},
             "the reference, a formation_mj.control.trajectories table", a_table),
    Argument("action_mode", "unicycle", "'unicycle': (v, ω) scaled to v_max, ω_max; 'wheels': "
             "(ω_l, ω_r) scaled to the wheel-speed limit",
             lambda f, v: check_choice(f, v, ("unicycle", "wheels"))),
    Argument("control_dt", 0.1, "seconds per step (commands held)", number_in(0.0, 1.0, False)),
    Argument("backend", "mujoco", "'mujoco' or 'kinematic'",
             lambda f, v: check_choice(f, v, ("mujoco", "kinematic"))),
    Argument("preset", "nominal", f"condition preset: {', '.join(PRESETS)}", lambda f, v: check_choice(f, v, PRESETS)),
    Argument("conditions", {}, "fixed Conditions / channel values on top of the preset", a_table),
    Argument("randomize", {}, "name -> (low, high) drawn per episode (formation_mj.envs.presets)", a_table),
    Argument("start_noise", (0.3, 0.5), "uniform start offset from the reference (position [m], heading [rad])",
             lambda f, v: tuple(check_number(f"{f}[{i}]", x, 0.0, 5.0) for i, x in enumerate(v))),
    Argument("max_distance", 2.0, "farther than this from the reference [m] terminates", number_in(0.0, 100.0, False)),
    Argument("w_position", 1.0, "weight of the distance to the reference point [1/m]", number_in(0.0, 1e6)),
    Argument("w_heading", 0.1, "weight of |heading error|/π", number_in(0.0, 1e6)),
    Argument("w_control", 0.01, "weight of the squared action", number_in(0.0, 1e6)),
    Argument("flip_angle", 1.0, "tilted more than this [rad] has flipped", number_in(0.0, 3.2, False)),
    Argument("render_mode", None, "None, 'rgb_array' or 'human' (needs a display)", check_render_mode),
]

OBSERVATION = [
    ObservationField("position_error", 2, -5.0, 5.0, "m", "reference point minus position, robot frame"),
    ObservationField("heading_error", 1, -np.pi, np.pi, "rad", "reference heading minus heading"),
    ObservationField("v", 1, -1.0, 1.0, "m/s", "measured forward speed"),
    ObservationField("omega", 1, -10.0, 10.0, "rad/s", "measured yaw rate"),
    ObservationField("wheel_speeds", 2, -100.0, 100.0, "rad/s", "left, right wheel speed"),
    ObservationField("reference_velocity", 2, -2.0, 2.0, "m/s", "reference velocity, robot frame"),
]

REWARD_TERMS = [
    ("position", "−w_position · ‖p_d(t) − p‖"),
    ("heading", "−w_heading · |wrap(θ_d(t) − θ)| / π, θ_d the reference's heading"),
    ("control", "−w_control · ‖a‖²  (a after clipping to [-1, 1])"),
]


class TrackingEnv(gymnasium.Env):
    metadata = {"render_modes": RENDER_MODES, "render_fps": 10}

    def __init__(self, **kwargs: Any):
        self.params = p = parse_arguments(ARGUMENTS, kwargs, NAME)
        self.render_mode = p["render_mode"]
        self.robot = get_robot(p["robot"])
        self.reference = make_reference(p["reference"], field=f"{NAME}.reference")
        self.sampler = ConditionSampler(p["preset"], p["conditions"], p["randomize"])
        if p["action_mode"] == "unicycle":
            self.limits = np.array([self.robot.v_max, self.robot.omega_max])
        else:
            self.limits = np.full(2, self.robot.wheel_speed_limit)
        low, high = layout_bounds(OBSERVATION)
        self._obs_low, self._obs_high = low, high
        self.observation_space = gymnasium.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.episode = self.sampler.fixed()
        x, y = self.reference.position(0.0)
        start = RobotPlacement(self.robot, float(x), float(y), float(self.reference.heading(0.0)))
        self.sim = make_simulator(p["backend"], [start], p["control_dt"], self.episode.physics)
        self._renderer = EnvRenderer(self.render_mode)
        self.t, self.steps = 0.0, 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        self.episode = episode = draw_episode(self.sampler, self.sim, rng)
        pos_noise, yaw_noise = self.params["start_noise"]
        x, y = self.reference.position(0.0) + rng.uniform(-pos_noise, pos_noise, 2)
        theta = float(self.reference.heading(0.0)) + rng.uniform(-yaw_noise, yaw_noise)
        self.sim.reset(np.array([[x, y, theta]]))
        self.channel = CommandChannel(1, episode.action_delay, episode.packet_loss, rng)
        self.t, self.steps = 0.0, 0
        return self._observation(), {"t": 0.0, "conditions": episode}

    def step(self, action):
        raw = np.asarray(action, dtype=float).reshape(1, 2)
        check_actions(raw, NAME)
        clipped, n_clipped = clip_unit(raw)
        executed, lost = self.channel.send(clipped * self.limits)
        self.sim.step(executed, self.params["action_mode"])
        self.steps += 1
        self.t = self.steps * self.params["control_dt"]
        p = self.params
        pose = self.sim.robot_poses()[0]
        distance = float(np.linalg.norm(self.reference.position(self.t) - pose[:2]))
        heading_error = float(wrap_angle(self.reference.heading(self.t) - pose[2]))
        parts = {
            "position": -p["w_position"] * distance,
            "heading": -p["w_heading"] * abs(heading_error) / np.pi,
            "control": -p["w_control"] * float(np.sum(clipped ** 2)),
        }
        flipped = bool(self.sim.robot_tilts()[0] > p["flip_angle"])
        terminated = distance > p["max_distance"] or flipped
        info = {"t": self.t, "distance": distance, "heading_error": heading_error,
                "action_clipped": int(n_clipped[0]), "packet_lost": bool(lost[0]), "flipped": flipped,
                **{f"reward_{k}": v for k, v in parts.items()}}
        if self.render_mode == "human":
            self.render()
        # Time limits are the TimeLimit wrapper's (max_episode_steps): never a termination here.
        return self._observation(), float(sum(parts.values())), terminated, False, info

    def render(self):
        return self._renderer.render(self.sim)

    def close(self):
        self._renderer.close()

    def _observation(self) -> np.ndarray:
        pose = self.sim.robot_poses()[0]
        theta = pose[2]
        obs = np.concatenate([
            to_body_frame(self.reference.position(self.t) - pose[:2], theta),
            [wrap_angle(self.reference.heading(self.t) - theta)],
            self.sim.body_velocities()[0],
            self.sim.wheel_speeds()[0],
            to_body_frame(self.reference.velocity(self.t), theta),
        ])
        if self.episode.sensor_noise > 0:
            obs = obs + self.np_random.normal(0.0, self.episode.sensor_noise, obs.shape)
        return np.clip(obs, self._obs_low, self._obs_high).astype(np.float32)


TrackingEnv.__doc__ = f"""One differential-drive robot tracks a reference trajectory (seed 000 Example 1 style).

    The reference (x_d(t), y_d(t)) is an ellipse or circle with analytic derivatives
    (`formation_mj.control.trajectories`); the robot starts near the reference's start, offset at
    random (``start_noise``). On ``mujoco`` the robot has DC motors, a wheel-speed loop and
    contact physics; on ``kinematic`` it is the ideal unicycle, seed 000 (1).

    **Action**: Box(-1, 1, (2,), float32). ``action_mode="unicycle"``: (v, ω) as fractions of
    the robot's v_max and ω_max; ``"wheels"``: (ω_l, ω_r) as fractions of the wheel-speed
    limit. Values outside [-1, 1] are clipped and counted in ``info["action_clipped"]``; NaN
    or infinite actions raise ``ValueError``.

    **Observation** (float32, robot frame, clipped to the ranges; plus Gaussian noise of std
    ``sensor_noise`` when set):

{layout_table(OBSERVATION)}

    **Reward**: the sum of the parts reported as ``info["reward_<part>"]``:

{table(["part", "value"], REWARD_TERMS)}

    **Episode end**: *terminated* when the robot is farther than ``max_distance`` from the
    reference point or tilts more than ``flip_angle``; *truncated* by the registered
    TimeLimit after 400 steps (``max_episode_steps``), never terminated for time. ``info``
    carries ``t``, ``distance``, ``heading_error``, ``packet_lost``, ``flipped``; after reset,
    the drawn ``conditions``.

    **Arguments** (keywords; an unknown one raises ``ConfigError``):

{arguments_table(ARGUMENTS)}
    """
