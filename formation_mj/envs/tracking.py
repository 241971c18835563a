"""``formation_mj/Tracking-v0``: one robot tracks a reference trajectory (Gymnasium).

The class docstring is generated from the specs that build the spaces and parse the
keywords (Gymnasium v5 style: action and observation tables, reward, episode end,
arguments).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from formation_mj.control.trajectories import make_reference
from formation_mj.envs.common import (
    CONDITION_ARGUMENTS,
    RENDER_MODE,
    RENDER_MODES,
    W_DIVERGED,
    Argument,
    FormationEnvBase,
    ObservationField,
    ObservationLayout,
    a_table,
    action_array,
    action_change,
    action_rate_argument,
    arguments_table,
    draw_episode,
    drawn_energy,
    energy_argument,
    number_in,
    numbers_in,
    table,
)
from formation_mj.maths import to_body_frame, wrap_angle
from formation_mj.physics import make_simulator
from formation_mj.physics.robots import get_robot
from formation_mj.physics.world import RobotPlacement
from formation_mj.validation import check_choice

NAME = "Tracking-v0"

ARGUMENTS = [
    Argument("robot", "burger", "robot type (formation_mj.physics.robots.ROBOTS)",
             lambda f, v: get_robot(v, f).name),
    Argument("reference", {"kind": "ellipse", "semi_axes": [1.0, 0.7], "period": 120.0},
             "the reference, a formation_mj.control.trajectories table", a_table),
    Argument("action_mode", "unicycle", "'unicycle': (v, ω) scaled to v_max, ω_max; 'wheels': "
             "(ω_l, ω_r) scaled to the wheel-speed limit",
             lambda f, v: check_choice(f, v, ("unicycle", "wheels"))),
    Argument("control_dt", 0.1, "seconds per step (commands held)", number_in(0.0, 1.0, False)),
    Argument("backend", "mujoco", "'mujoco' or 'kinematic'",
             lambda f, v: check_choice(f, v, ("mujoco", "kinematic"))),
    *CONDITION_ARGUMENTS,
    Argument("start_noise", (0.3, 0.5),
             "uniform start offset from the reference (position [m], heading [rad])",
             numbers_in(("position [m]", "heading [rad]"), 0.0, 5.0)),
    Argument("max_distance", 2.0, "farther than this from the reference [m] terminates",
             number_in(0.0, 100.0, False)),
    Argument("w_alive", 1.0, "reward for every step; the shaping costs of a step are capped at it, so a "
             "step is never worth less than 0 and ending early (max_distance) never pays",
             number_in(0.0, 1e6)),
    Argument("w_position", 1.0, "weight of the distance to the reference point [1/m]", number_in(0.0, 1e6)),
    Argument("w_heading", 0.1, "weight of |heading error|/π", number_in(0.0, 1e6)),
    Argument("w_control", 0.01, "weight of the squared action", number_in(0.0, 1e6)),
    energy_argument("the robot's two motors"),
    action_rate_argument("the robot"),
    W_DIVERGED,
    Argument("flip_angle", 1.0, "tilted more than this [rad] has flipped", number_in(0.0, 3.2, False)),
    RENDER_MODE,
]

OBSERVATION = ObservationLayout([
    ObservationField("position_error", 2, -5.0, 5.0, "m", "reference point minus position, robot frame"),
    ObservationField("heading_error", 1, -np.pi, np.pi, "rad", "reference heading minus heading"),
    ObservationField("v", 1, -1.0, 1.0, "m/s", "measured forward speed"),
    ObservationField("omega", 1, -10.0, 10.0, "rad/s", "measured yaw rate"),
    ObservationField("wheel_speeds", 2, -100.0, 100.0, "rad/s", "left, right wheel speed"),
    ObservationField("reference_velocity", 2, -2.0, 2.0, "m/s", "reference velocity, robot frame"),
])

REWARD_TERMS = [
    ("alive", "+w_alive every step"),
    ("position", "−w_position · ‖p_d(t) − p‖"),
    ("heading", "−w_heading · |wrap(θ_d(t) − θ)| / π, θ_d the reference's heading"),
    ("control", "−w_control · ‖a‖²  (a after clipping to [-1, 1])"),
    ("energy", "−w_energy · E, E [J] the electrical energy the motors drew in the step (end-of-step "
               "power V·(V − Kω)/R' held over control_dt, braking counted 0)"),
    ("action_rate", "−w_action_rate · ‖a − a_prev‖²  (the first step's against 0)"),
    ("cap", "+ the amount by which position + heading + control + energy + action_rate cost more "
            "than w_alive: the step's shaping never goes below −w_alive"),
    ("diverged", "−w_diverged if the physics diverged this step (position and heading are then "
                 "those of the last good state)"),
]


class TrackingEnv(FormationEnvBase, gymnasium.Env):
    metadata = {"render_modes": RENDER_MODES, "render_fps": 10}
    NAME = NAME
    ARGUMENTS = ARGUMENTS
    observation_layout = OBSERVATION

    def __init__(self, **kwargs: Any):
        p = self._configure(kwargs)
        self.robot = get_robot(p["robot"])
        self.reference = make_reference(p["reference"], field=f"{NAME}.reference")
        self.sampler = self._condition_sampler()
        if p["action_mode"] == "unicycle":
            self.limits = np.array([self.robot.v_max, self.robot.omega_max])
        else:
            self.limits = np.full(2, self.robot.wheel_speed_limit)
        self.observation_space = OBSERVATION.space()
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.episode = self.sampler.fixed()
        x, y = self.reference.position(0.0)
        start = RobotPlacement(self.robot, float(x), float(y), float(self.reference.heading(0.0)))
        self.sim = make_simulator(p["backend"], [start], p["control_dt"], self.episode.physics)
        self._last = None  # (observation, distance, heading error) of the last good state

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        self.episode = episode = draw_episode(self.sampler, self.sim, rng)
        start = start_pose(self.reference, self.params["start_noise"], rng)
        self._start_episode(episode, start[None], rng)
        self._previous_action = np.zeros((1, 2))
        observation, distance, heading_error = self._observe()
        self._last = (observation, distance, heading_error)
        self._render_human()
        return observation.copy(), {"t": 0.0, "conditions": episode}

    def step(self, action):
        self._require_reset("step")
        if self.diverged is not None:
            raise RuntimeError(f"{NAME}: the physics diverged in the last step ({self.diverged}); "
                               "call reset()")
        raw = action_array(action, f"{NAME}: action").reshape(1, 2)
        clipped, n_clipped, lost = self._step_physics(raw, self.params["action_mode"])
        p = self.params
        diverged = self.diverged is not None
        if not diverged:
            observation, distance, heading_error = self._observe()
            flipped = bool(self.sim.robot_tilts()[0] > p["flip_angle"])
            self._last = (observation, distance, heading_error)
            energy = drawn_energy(self.robot.motor, self.sim.motor_voltages()[None],
                                  self.sim.wheel_speeds()[None], self.episode.physics.torque_scale,
                                  p["control_dt"])[:, 0]
        else:  # the simulator's state means nothing now: the last good one stands in
            observation, distance, heading_error = self._last
            flipped = False
            energy = np.zeros(1)
        rate = action_change(clipped, self._previous_action)
        self._previous_action = clipped
        parts, reward = reward_parts(p, np.array([distance]), np.array([heading_error]), clipped,
                                     np.array([diverged]), energy, rate)
        terminated = bool(is_terminated(p, np.array([distance]), np.array([flipped]),
                                        np.array([diverged]))[0])
        info = {"t": self.t, "distance": distance, "heading_error": heading_error,
                "action_clipped": int(n_clipped[0]), "packet_lost": bool(lost[0]), "flipped": flipped,
                **self.divergence_info(), **{f"reward_{k}": float(v[0]) for k, v in parts.items()}}
        self._render_human()
        # Time limits are the TimeLimit wrapper's (max_episode_steps): never a termination here.
        return observation.copy(), float(reward[0]), terminated, False, info

    def _observe(self) -> tuple[np.ndarray, float, float]:
        """The observation of the state now, the distance to the reference point [m] and the
        heading error [rad] (`tracking_state` with one copy)."""
        raw, distance, heading_error = tracking_state(
            self.reference, np.array([self.t]), self.sim.robot_poses()[None, 0],
            self.sim.body_velocities()[None, 0], self.sim.wheel_speeds()[None, 0])
        observation = noisy_observations(raw, np.array([self.episode.sensor_noise]), [self.np_random])
        return observation[0], float(distance[0]), float(heading_error[0])


# --- the task's math over a leading batch axis: TrackingEnv (B = 1) and TrackingVectorEnv ---
def start_pose(reference, start_noise: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
    """(x, y, θ) of a start: the reference's start offset uniformly by up to ``start_noise``
    (position [m] per axis, heading [rad]); three draws from ``rng``."""
    pos_noise, yaw_noise = start_noise
    x, y = reference.position(0.0) + rng.uniform(-pos_noise, pos_noise, 2)
    theta = float(reference.heading(0.0)) + rng.uniform(-yaw_noise, yaw_noise)
    return np.array([x, y, theta])


def tracking_state(reference, t: np.ndarray, poses: np.ndarray, velocities: np.ndarray,
                   wheel_speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For B copies at times ``t`` [B] with robot ``poses`` [B, 3], body ``velocities``
    [B, 2] and ``wheel_speeds`` [B, 2]: the noise-free observations [B, OBSERVATION.size]
    (float64, not clipped), the distances to the reference point [B] [m] and the heading
    errors [B] [rad]. Row b depends on row b of the inputs only (and bit for bit not on B)."""
    t = np.asarray(t, dtype=float)
    theta = poses[:, 2]
    error = reference.position(t) - poses[:, :2]
    heading_error = wrap_angle(reference.heading(t) - theta)
    layout = OBSERVATION
    obs = np.empty((len(t), layout.size))
    obs[:, layout.slice("position_error")] = to_body_frame(error, theta)
    obs[:, layout.index("heading_error")] = heading_error
    obs[:, layout.index("v")] = velocities[:, 0]
    obs[:, layout.index("omega")] = velocities[:, 1]
    obs[:, layout.slice("wheel_speeds")] = wheel_speeds
    obs[:, layout.slice("reference_velocity")] = to_body_frame(reference.velocity(t), theta)
    return obs, np.linalg.norm(error, axis=-1), heading_error


def noisy_observations(raw: np.ndarray, noise: np.ndarray, rngs) -> np.ndarray:
    """Observations [B, size] float32: ``raw`` plus, for each copy b with ``noise[b]`` > 0,
    Gaussian noise of that std drawn from ``rngs[b]`` (``size`` draws), clipped to the ranges."""
    obs = raw
    noisy = np.flatnonzero(noise > 0)
    if len(noisy):
        obs = raw.copy()
        for b in noisy:
            obs[b] = raw[b] + rngs[b].normal(0.0, noise[b], raw.shape[1])
    return np.clip(obs, OBSERVATION.low, OBSERVATION.high).astype(np.float32)


def reward_parts(params, distance: np.ndarray, heading_error: np.ndarray, clipped: np.ndarray,
                 diverged: np.ndarray, energy: np.ndarray,
                 rate: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The reward parts of `REWARD_TERMS`, each [B], and their sum [B], from the distances and
    heading errors [B], the clipped actions [B, 2], whether each copy diverged [B], the energy
    its motors drew [B] [J] (`formation_mj.envs.common.drawn_energy`) and its action change
    [B] (`formation_mj.envs.common.action_change`)."""
    alive = np.full(len(distance), float(params["w_alive"]))
    shaping = {
        "position": -params["w_position"] * distance,
        "heading": -params["w_heading"] * np.abs(heading_error) / np.pi,
        "control": -params["w_control"] * np.sum(clipped ** 2, axis=-1),
        "energy": -params["w_energy"] * energy,
        "action_rate": -params["w_action_rate"] * rate,
    }
    cost = -sum(shaping.values())
    parts = {"alive": alive, **shaping, "cap": np.maximum(cost - alive, 0.0),
             "diverged": -params["w_diverged"] * diverged.astype(float)}
    return parts, sum(parts.values())


def is_terminated(params, distance: np.ndarray, flipped: np.ndarray, diverged: np.ndarray) -> np.ndarray:
    """[B] bool: farther than ``max_distance`` from the reference, flipped, or diverged."""
    return (distance > params["max_distance"]) | flipped | diverged


def env(**kwargs: Any) -> TrackingEnv:
    """The registry's entry point (``gymnasium.make("formation_mj/Tracking-v0", …)``).

    A function rather than the class because ``gymnasium.make`` reads the render modes from
    the entry point: for ``"human"`` missing there it substitutes its own pygame
    ``HumanRendering`` wrapper, and the class lists ``"human"`` (MuJoCo's viewer) only where
    a display exists. This function lists every mode the env implements, so ``"human"``
    reaches the env, which off-screen says that it needs a display (as transport_v0 does),
    while ``"rgb_array_list"`` still gets Gymnasium's ``RenderCollection``.
    """
    return TrackingEnv(**kwargs)


env.metadata = {**TrackingEnv.metadata, "render_modes": ["rgb_array", "human"]}


TrackingEnv.__doc__ = f"""One differential-drive robot tracks a reference trajectory \
(seed 000 Example 1 style).

    The reference (x_d(t), y_d(t)) is an ellipse or circle with analytic derivatives
    (`formation_mj.control.trajectories`); the robot starts near the reference's start, offset at
    random (``start_noise``). On ``mujoco`` the robot has DC motors, a wheel-speed loop and
    contact physics; on ``kinematic`` it is the ideal unicycle, seed 000 (1).

    **Action**: Box(-1, 1, (2,), float32). ``action_mode="unicycle"``: (v, ω) as fractions of
    the robot's v_max and ω_max; ``"wheels"``: (ω_l, ω_r) as fractions of the wheel-speed
    limit. Values outside [-1, 1] (however large) are clipped and counted in
    ``info["action_clipped"]``; NaN or infinite values, and anything but two real numbers
    (shape (1, 2), strings, complex numbers), raise ``ValueError``.

    **Observation** (float32, robot frame, clipped to the ranges; plus Gaussian noise of std
    ``sensor_noise`` when set):

{OBSERVATION.table()}

    **Reward**: the sum of the parts reported as ``info["reward_<part>"]``:

{table(["part", "value"], REWARD_TERMS)}

    **Episode end**: *terminated* when the robot is farther than ``max_distance`` from the
    reference point, tilts more than ``flip_angle``, or the physics diverged (the simulator
    raised `SimulationDiverged`: ``info["diverged"]`` says what it detected, with
    ``diverged_step`` and ``diverged_time``; the observation returned is the last good one,
    and the env must be reset before it steps again); *truncated* by the registered
    TimeLimit after 400 steps (``max_episode_steps``), never terminated for time. ``info``
    carries ``t``, ``distance``, ``heading_error``, ``packet_lost``, ``flipped``,
    ``diverged`` (None while the physics is sound); after reset, the drawn ``conditions``.

    **Copies**: the env pickles and deep-copies mid-episode; the copy goes on exactly as the
    original would (see `formation_mj.envs.common.FormationEnvBase`). The layout is
    ``env.observation_layout`` (`formation_mj.envs.common.ObservationLayout`).

    **Arguments** (keywords; an unknown one raises ``ConfigError``):

{arguments_table(ARGUMENTS)}
    """
