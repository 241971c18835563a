"""``follow_v0``: N followers keep a chain formation behind a leader robot (PettingZoo).

The leader–follower task of seed 001 as a multi-agent environment: robot 0 is the *leader*,
driven by the environment along a reference (a `formation_mj.control.leaders` motion, or a
randomized smooth path drawn per episode); the *followers* ``follower_0 … follower_{N-1}``
(robots 1 … N) are the agents. The formation is given in the terms of a leader–follower
controller family (`formation_mj.control.follow_formations`): by default seed 001's l–ψ chain
(§4.2, (4.12)-(4.13)), follower i keeping the distance l_i [m] and the bearing ψ_i [rad] from
its predecessor (follower i−1, the leader for follower 0) in the predecessor's frame; or
seed 001's l–l, seed 002's (d, φ) or seed 003's global offsets. ``controller=NAME`` sets the
whole task up in one controller's terms (`controller_setups()`: its family, formation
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

import numpy as np

from formation_mj.control.camera import CameraSpec
from formation_mj.control.controllers import follow_setups
from formation_mj.control.controllers.s004_fov import study_c_data, study_c_setup
from formation_mj.control.follow_formations import FAMILIES
from formation_mj.control.leaders import LeaderMotion, make_leader
from formation_mj.envs.base import entry_points
from formation_mj.envs.common import (
    CONDITION_ARGUMENTS,
    RENDER_MODE,
    W_DIVERGED,
    Argument,
    action_rate_argument,
    arguments_table,
    energy_argument,
    integer_in,
    number_in,
    numbers_in,
    table,
)
from formation_mj.envs.core import TaskParallelEnv, TaskVectorEnv
from formation_mj.envs.follow_task import (
    NAME,
    REWARD_TERMS,
    FollowTask,
    observation_layout,
    state_layout,
)
from formation_mj.errors import ConfigError
from formation_mj.physics.robots import get_robot
from formation_mj.physics.world import Obstacle
from formation_mj.validation import check_choice, check_number

__all__ = ["ARGUMENTS", "NAME", "REWARD_TERMS", "FollowEnv", "FollowVectorEnv", "env",
           "observation_layout", "parallel_env", "raw_env", "vector_env",
           "state_layout", "controller_setup", "controller_setups", "study_c_data", "study_c_setup"]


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

def controller_setups() -> dict[str, dict[str, Any]]:
    """Controller name -> the keywords that set follow_v0 up in that controller's own terms:
    every registered controller's `FollowSetup.keywords` (for one read from a scenario file,
    that file's name), as the registry holds them now."""
    return {name: {"source": setup.source} if setup.source else setup.keywords()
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
             "one of controller_setups() (its family, formation, robots, leader, control step); "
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


def configure(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """The keywords with ``controller=NAME``'s set-up merged under them (`controller_setup`;
    explicit keywords win)."""
    setup = kwargs.get("controller")
    if isinstance(setup, str) and setup in follow_setups():
        return {**controller_setup(setup), **kwargs}
    return dict(kwargs)


class FollowEnv(TaskParallelEnv):
    NAME = NAME
    ARGUMENTS = ARGUMENTS
    TASK = FollowTask
    task: FollowTask

    @classmethod
    def configure(cls, kwargs: Mapping[str, Any]) -> dict[str, Any]:
        return configure(kwargs)

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        task = self.task
        self.formation, self.follows, self.range_d = task.formation, task.follows, task.range_d
        self.k = task.k
        self.leader_pose0, self.obstacles = task.leader_pose0, task.obstacles

    # --- the one copy's state ------------------------------------------------------------
    motion = property(lambda self: self.task.motions[0], doc="the leader's reference inputs")
    poses = property(lambda self: self.task.poses[0], doc="[N+1, 3] poses, leader first, as last read")
    velocities = property(lambda self: self.task.velocities[0], doc="[N+1, 2] (v, ω) as last read")
    places = property(lambda self: self.task.places[0], doc="[N, 2] the followers' desired places")
    ranges = property(lambda self: self.task.ranges[0], doc="[N] distances to the followed robots")
    received = property(lambda self: self.task.received[0], doc="[N, 2] predecessors' (v, ω) received")
    broadcast = property(lambda self: self.task.broadcast.channels[0], doc="the (v, ω) broadcast channel")
    camera = property(lambda self: self.task.cameras[0], doc="the followers' cameras (None without)")
    camera_sample = property(lambda self: self.task.camera_samples[0], doc="the cameras' last sample")

    @property
    def reference(self) -> LeaderMotion:
        """The leader's reference inputs (v_r(t), ω_r(t)) of this episode; its pose is
        `leader_pose`."""
        return self.motion

    def leader_pose(self, t: float) -> np.ndarray:
        """The leader's reference pose (x_r, y_r, θ_r) at ``t`` [s]: the motion integrated
        exactly from the leader's start pose (`formation_mj.control.leaders.LeaderMotion.pose`)."""
        return self.task.leader_pose(0, t)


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

    ``controller=NAME`` sets the task up in that controller's terms, `controller_setups`
    (the other keywords override it; the controllers registered when the module was loaded):

{table(["controller", "setup"],
       [(name, ", ".join(f"{k}={_short(v)}" for k, v in setup.items()))
        for name, setup in controller_setups().items()])}

    **Action** (per agent): Box(-1, 1, (2,), float32) = (v, ω) as fractions of the robot's
    limits (Burger: 0.22 m/s, 2.84 rad/s), through the `CommandChannel` (``command_delay``,
    ``command_loss``). Values outside [-1, 1] are clipped and counted in
    ``infos[agent]["action_clipped"]``; ``ValueError`` for NaN or infinite values, anything
    but two real numbers, an action for an unknown agent, a missing one.

    **Observation** (per agent, float32, own frame; clipped to the ranges; plus Gaussian
    noise of std ``sensor_noise`` when set; under ``sensor_dropout`` an agent keeps its last
    one). The predecessor's (v, ω) reach the follower as messages, through ``message_delay``
    and ``message_loss``:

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
    ``command_lost``, ``collision``, ``flipped``; after reset the episode's ``conditions``.

    **Arguments** (keywords; an unknown one raises ``ConfigError``):

{arguments_table(ARGUMENTS)}
    """


parallel_env, raw_env, env = entry_points(FollowEnv, __name__)


class FollowVectorEnv(TaskVectorEnv):
    """B copies of ``follow_v0`` (N followers behind a scripted leader robot), stepped together.

    ``reset(seed=None, options=None) -> (observations, infos)`` and
    ``step(actions) -> (observations, rewards, terminations, truncations, infos)``: actions
    [B, N, 2] (each follower's (v, ω) as fractions of its limits; clipped; NaN/inf or another
    shape raise ``ValueError``), observations [B, N, obs] float32 (``parallel_env``'s layout),
    rewards [B, N] (the copy's team reward for each follower), terminations [B, N] (robots
    touching, a robot flipped, physics diverged) and truncations [B, N] (``max_cycles``).

    **Auto-reset, same step**, as `formation_mj.envs.transport_v0.TransportVectorEnv`: a
    copy whose episode ended is reset inside ``step``; ``infos["final_observation"]``
    [B, N, obs] holds its last observations where ``infos["_final_observation"]`` [B] is True,
    and ``infos["final_state"]`` [B, state] (in such a step) its ``state()`` before the reset.

    **infos** (dict of arrays, copy first): ``t`` [B] [s] (of the step, before any reset),
    ``place_error``, ``range_error``, ``action_clipped``, ``command_lost`` [B, N],
    ``collision``, ``flipped`` [B], ``diverged`` [B] (object: None or what the simulator
    detected) with ``diverged_step`` [B] (-1 where none) and ``diverged_time`` [B] (NaN where
    none), ``reward_<part>`` [B] for every part of ``REWARD_TERMS``, and ``conditions``: the
    copies' current `EpisodeConditions`.

    **Seeds**: ``reset(seed=s)`` seeds copy b with ``s + b``; a list of B seeds seeds each
    copy; ``seed=None`` leaves the generators as they are.

    Args:
        num_envs: B, the number of copies (1-8192, `formation_mj.envs.core.MAX_COPIES`).
        threads: threads stepping the MuJoCo copies' physics (1-64).
        **kwargs: the keywords of ``follow_v0.parallel_env``.
    """

    SINGLE = FollowEnv
    task: FollowTask


def vector_env(num_envs: int = 8, threads: int = 1, **kwargs: Any) -> FollowVectorEnv:
    """B = ``num_envs`` copies stepped together, arrays shaped ``[B, N, …]``, the physics of
    the MuJoCo copies in ``threads`` C threads (`FollowVectorEnv`; the keywords are
    ``parallel_env``'s)."""
    return FollowVectorEnv(num_envs=num_envs, threads=threads, **kwargs)
