"""``formation_mj/Tracking-v0``: one robot tracks a reference trajectory (Gymnasium).

The task (`TrackingTask`) runs on the env core (`formation_mj.envs.core`): `TrackingEnv`,
what ``gymnasium.make("formation_mj/Tracking-v0")`` wraps, is the core at B = 1 and
`TrackingVectorEnv`, what ``gymnasium.make_vec(…, vectorization_mode="vector_entry_point")``
builds, the core at B, so copy b of the vector env is the single env under seed s + b bit
for bit. The class docstrings are generated from the specs that build the spaces and
parse the keywords (Gymnasium v5 style: action and observation tables, reward, episode
end, arguments).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, cast

import numpy as np

from formation_mj.control.trajectories import make_reference
from formation_mj.envs import TRACKING_MAX_EPISODE_STEPS
from formation_mj.envs.common import (
    CONDITION_ARGUMENTS,
    RENDER_MODE,
    W_DIVERGED,
    Argument,
    ObservationField,
    ObservationLayout,
    a_table,
    action_rate_argument,
    arguments_table,
    condition_sampler,
    energy_argument,
    number_in,
    numbers_in,
    table,
)
from formation_mj.envs.core import TaskGymEnv, TaskGymVectorEnv, gym_vector_arguments
from formation_mj.envs.presets import ENV_EFFECTS
from formation_mj.maths import to_body_frame, wrap_angle
from formation_mj.physics import make_simulator
from formation_mj.physics.robots import get_robot
from formation_mj.physics.simulator import CommandMode
from formation_mj.physics.world import RobotPlacement
from formation_mj.validation import check_choice

__all__ = ["ARGUMENTS", "MAX_EPISODE_STEPS", "NAME", "OBSERVATION", "REWARD_TERMS", "VECTOR_ARGUMENTS",
           "TrackingEnv", "TrackingTask", "TrackingVectorEnv", "env", "is_terminated", "noisy_observations",
           "reward_parts", "start_pose", "tracking_state"]

NAME = "Tracking-v0"
EFFECTS = ENV_EFFECTS  # the effects Tracking-v0 models (one robot: no messages)
MAX_EPISODE_STEPS = TRACKING_MAX_EPISODE_STEPS  # the registered TimeLimit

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


class TrackingTask:
    """The tracking `formation_mj.envs.core.Task` (one robot, B copies), configured from the
    parsed keywords: the robot, the reference, the condition sampler and the action scale
    (``action_mode``). It keeps each copy's last good distance to the reference point and
    heading error, and computes with the batched functions below."""

    NAME = NAME
    reward_terms = REWARD_TERMS
    observation_layout = state_layout = OBSERVATION  # one robot: its observation is the state
    possible_agents = ["robot_0"]
    agent_robots = slice(None)
    kinematic_batch = True  # reads poses, velocities, wheel speeds and tilts only
    reported_failures = ("flipped",)  # "far": the distance is in the infos

    def __init__(self, p: Mapping[str, Any]):
        self.params = p
        self.robot = get_robot(p["robot"])
        self.reference = make_reference(p["reference"], field=f"{NAME}.reference")
        self.sampler = condition_sampler(p, NAME, supported=EFFECTS)
        self.command_mode: CommandMode = p["action_mode"]
        if p["action_mode"] == "unicycle":
            self.limits = np.array([self.robot.v_max, self.robot.omega_max])
        else:
            self.limits = np.full(2, self.robot.wheel_speed_limit)

    def build_simulator(self):
        """One world: the robot on the reference's start, under the preset's fixed conditions."""
        p = self.params
        x, y = self.reference.position(0.0)
        start = RobotPlacement(self.robot, float(x), float(y), float(self.reference.heading(0.0)))
        return make_simulator(p["backend"], [start], p["control_dt"], self.sampler.fixed().physics)

    # --- the Task protocol over B copies (formation_mj.envs.core) ---------------------------
    def allocate(self, n_envs: int) -> None:
        self.distance = np.zeros(n_envs)  # [B] [m] of the last good state
        self.heading_error = np.zeros(n_envs)  # [B] [rad]

    def initialize_episode(self, copies, b: int, rng: np.random.Generator) -> np.ndarray:
        return start_pose(self.reference, self.params["start_noise"], rng)[None]

    def begin_episodes(self, copies, env_ids: Sequence[int]) -> None:
        pass  # (observe_batch reads the copies)

    def commands(self, copies, executed: np.ndarray) -> np.ndarray:
        return executed

    def after_step(self, copies, good: Sequence[int], sound: np.ndarray) -> None:
        pass

    def observe(self, copies, b: int) -> np.ndarray:
        return self.observe_batch(copies, [b])[0]

    def observe_batch(self, copies, env_ids: Sequence[int]) -> np.ndarray:
        """[len(env_ids), 1, size] observations of those copies now (sensor noise from each
        one's generator); their distances and heading errors are kept."""
        batch = copies.batch
        raw, distance, heading_error = tracking_state(
            self.reference, copies.t[env_ids], batch.robot_poses()[env_ids, 0],
            batch.body_velocities()[env_ids, 0], batch.wheel_speeds()[env_ids, 0])
        noise = np.array([copies.episodes[b].effects.sensor_noise for b in env_ids])
        observations = noisy_observations(raw, noise, [copies.rngs[b] for b in env_ids])
        self.distance[env_ids] = distance
        self.heading_error[env_ids] = heading_error
        return observations[:, None]

    def termination(self, copies, good: Sequence[int]) -> dict[str, np.ndarray]:
        """``flipped`` (read where sound) and ``far`` (beyond ``max_distance``)."""
        flipped = np.zeros(copies.n_envs, dtype=bool)
        if good:
            flipped[good] = copies.batch.robot_tilts()[good, 0] > self.params["flip_angle"]
        return {"flipped": flipped, "far": self.distance > self.params["max_distance"]}

    def reward(self, copies, clipped: np.ndarray, sound: np.ndarray, failures: Mapping[str, np.ndarray],
               energy: np.ndarray, rate: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """`REWARD_TERMS` [B] and the per-agent ``distance`` and ``heading_error`` [B, 1]."""
        parts, _ = reward_parts(self.params, self.distance, self.heading_error, clipped[:, 0], ~sound,
                                energy[:, 0], rate[:, 0])
        return parts, {"distance": self.distance[:, None].copy(),
                       "heading_error": self.heading_error[:, None].copy()}

    def state(self, copies, b: int) -> np.ndarray:
        return copies.observations[b, 0].copy()


class TrackingEnv(TaskGymEnv):
    NAME = NAME
    ARGUMENTS = ARGUMENTS
    TASK = TrackingTask
    task: TrackingTask
    observation_layout = OBSERVATION

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        self.reference = self.task.reference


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
    return parts, cast(np.ndarray, sum(parts.values()))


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


env.metadata = {**TrackingEnv.metadata, "render_modes": ["rgb_array", "human"]}  # type: ignore[attr-defined]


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
    ``sensor_noise`` when set; under ``sensor_dropout`` the last one is kept):

{OBSERVATION.table()}

    **Reward**: the sum of the parts reported as ``info["reward_<part>"]``:

{table(["part", "value"], REWARD_TERMS)}

    **Episode end**: *terminated* when the robot is farther than ``max_distance`` from the
    reference point, tilts more than ``flip_angle``, or the physics diverged (the simulator
    raised `SimulationDiverged`: ``info["diverged"]`` says what it detected, with
    ``diverged_step`` and ``diverged_time``; the observation returned is the last good one,
    and the env must be reset before it steps again); *truncated* by the registered
    TimeLimit after 400 steps (``max_episode_steps``), never terminated for time. ``info``
    carries ``t``, ``distance``, ``heading_error``, ``command_lost``, ``flipped``,
    ``diverged`` (None while the physics is sound); after reset, the drawn ``conditions``.

    **Copies**: the env pickles and deep-copies mid-episode; the copy goes on exactly as the
    original would (see `formation_mj.envs.common.FormationEnvBase`). The layout is
    ``env.observation_layout`` (`formation_mj.envs.common.ObservationLayout`).

    **Arguments** (keywords; an unknown one raises ``ConfigError``):

{arguments_table(ARGUMENTS)}
    """


# The single env's keywords (same checks, same defaults), then the vector env's own.
VECTOR_ARGUMENTS = gym_vector_arguments(ARGUMENTS, f"formation_mj/{NAME}", MAX_EPISODE_STEPS)


class TrackingVectorEnv(TaskGymVectorEnv):
    SINGLE = TrackingEnv
    ARGUMENTS = VECTOR_ARGUMENTS
    task: TrackingTask

    def __init__(self, num_envs: int = 1, **kwargs: Any):
        super().__init__(num_envs=num_envs, **kwargs)
        self.reference = self.task.reference


TrackingVectorEnv.__doc__ = f"""B copies of ``formation_mj/Tracking-v0`` stepped together \
(a Gymnasium `VectorEnv`).

    ``gymnasium.make_vec("formation_mj/Tracking-v0", num_envs=B, vectorization_mode="vector_entry_point",
    **kwargs)`` (or ``TrackingVectorEnv(num_envs=B, **kwargs)``) takes the keywords of
    `TrackingEnv` (same defaults, checks and presets), plus
    ``num_envs``, ``max_episode_steps``, ``autoreset_mode`` and ``threads``. Each copy has one robot.

    **Spaces**: ``single_action_space`` Box(-1, 1, (2,), float32) and ``single_observation_space``
    (the 9 elements of TrackingEnv's table, float32); ``action_space`` and ``observation_space``
    are their batches, (B, 2) and (B, 9).

    **Returns**: ``reset()`` → (observations [B, 9] float32, infos); ``step(actions [B, 2])`` →
    (observations [B, 9] float32, rewards [B] float64, terminations [B] bool, truncations [B]
    bool, infos). Actions of another shape, of a non-real dtype, or with NaN or infinite values
    raise ``ValueError`` naming the problem (and the copies); finite values outside [-1, 1] are
    clipped and counted as in the single env.

    **Same as the single env, bit for bit**: copy b of ``reset(seed=s)`` is ``gymnasium.make(
    "formation_mj/Tracking-v0", **kwargs).reset(seed=s + b)`` (Gymnasium's vector seeding, as
    ``SyncVectorEnv.reset``: an int s seeds copy b with s + b, a list gives one seed or None per
    copy, None leaves each copy's generator going, or seeds it from entropy the first time), and
    its steps return exactly (==) what that env's steps return for copy b's actions, including
    the per-episode condition draws, start offsets, sensor noise, command delay and packet
    loss, each from copy b's own generator (``np_randoms[b]``). Observations, distances,
    rewards and terminations are computed over the batch by the functions TrackingEnv calls
    with one copy; the physics runs on a `formation_mj.physics.batched.BatchedSimulator`.

    **Episode end**: *terminated* as the single env (farther than ``max_distance``, flipped, or
    the physics diverged: that copy alone ends, ``infos["diverged"]`` saying why, with
    ``diverged_step`` and ``diverged_time``, the observation its last good one; the others go
    on); *truncated* after ``max_episode_steps`` steps (``make_vec`` passes the registered
    400), never terminated for time.

    **Autoreset** (``metadata["autoreset_mode"]``): ``NextStep`` by default, Gymnasium's own
    default and what ``SyncVectorEnv`` and the Gymnasium vector wrappers (observation
    wrappers refuse ``SameStep``) expect: the step after a copy ended resets that copy
    (without a seed: its generator goes on), ignores its action and returns its first
    observation with reward 0 and neither flag. ``autoreset_mode="SameStep"`` (what SB3-style
    loops want) resets in the ending step and puts the last observation and info in
    ``infos["final_obs"]`` and ``infos["final_info"]``; ``"Disabled"`` leaves resets to
    ``reset(options={{"reset_mask": mask}})``.

    **Infos** follow Gymnasium's vector convention, exactly as ``SyncVectorEnv`` builds them
    from the single envs' infos: a dict of arrays [B] with a bool mask ``infos["_<key>"]`` of the
    copies that have the key (entries outside it are 0, False or None). Stepped copies have
    ``t``, ``distance``, ``heading_error``, ``action_clipped``, ``command_lost``, ``flipped``,
    ``diverged`` (None while sound; an object array), ``reward_<part>`` (position, heading,
    control, diverged) and, for copies that diverged, ``diverged_step`` and ``diverged_time``;
    copies that were reset have ``t`` (0) and ``conditions`` (their `EpisodeConditions`).

    **Not here**: rendering (``render_mode`` must be None) and pickling.

    **Arguments** (keywords; an unknown one raises ``ConfigError``):

{arguments_table(VECTOR_ARGUMENTS)}
    """
