"""Policies: analytical controllers and SB3 models acting in the environments.

A policy acts in one environment — `formation_mj.envs.transport_v0`'s ``parallel_env`` (PettingZoo)
or ``formation_mj/Tracking-v0`` (Gymnasium, wrappers allowed: the policy reads the task
definition from ``env.unwrapped``) — through one interface::

    policy = make("s000_saturated_tracking", env)      # or from_sb3(model, env)
    observations, infos = env.reset(seed=0)
    policy.reset(observations, infos)
    while ...:
        actions = policy.act(observations, infos)       # dict (PettingZoo) / array (Gymnasium)
        observations, rewards, terminations, truncations, infos = env.step(actions)

Actions are what the env's action space expects: (v, ω) as fractions of ``env.limits``
(``action_mode="unicycle"``), or the wheel speeds (ω_l, ω_r) as fractions of the
wheel-speed limit (Tracking-v0 ``action_mode="wheels"``), **clipped to [-1, 1]**, float32.
``policy.last_command`` keeps the command before scaling and clipping, [N, 2] (v [m/s],
ω [rad/s]), one row per robot — the controller's raw output, what scenario runs record as
``cmd`` (for an SB3 model: its clipped action times the limits).

What each policy uses
---------------------

`ControllerPolicy` (built by `make` from any controller of
`formation_mj.control.controllers.CONTROLLERS`) gets the same information a controller has in a
scenario run — every robot's pose and measured (v, ω), the time, the reference, the
formation — from what the environment provides:

- **transport_v0**, ``source="state"`` (default): the global state ``env.state()`` — robot
  poses from (x, y, cos θ, sin θ), θ = atan2(sin θ, cos θ), and (v, ω) from
  ``robot_velocities`` (float32, not noisy: ``sensor_noise`` acts on observations only) —
  the time ``infos[agent]["t"]``, and the task the env was built with: ``env.reference``
  (the virtual leader rides on it, as `CircularFormation` with ``leader="reference"``),
  ``env.formation``, ``env.robot``, ``env.params["control_dt"]`` (the controller's τ).
  This is a centralized controller, like a scenario run on truth poses.
- **transport_v0**, ``source="observations"``: each robot's pose rebuilt from its *own*
  observation and the same task definition: θ_i = θ_0(t) − heading_error_i, p_i = B_i(t) −
  R(θ_i)·place_error_i, (v, ω) from the observation (noisy with ``sensor_noise``, wrong
  where ``place_error`` is clipped at ±3 m). Decentralized: no robot reads another's.
- **Tracking-v0** (no global state): the robot's pose rebuilt from the observation, the
  reference and the time: θ = θ_d(t) − heading_error, p = p_d(t) − R(θ)·position_error,
  (v, ω) from the observation (noisy with ``sensor_noise``; exact up to float32 otherwise,
  since ``max_distance`` terminates before the ±5 m clip).

Observations and the state are decoded through the env's own ``env.observation_layout``
and ``env.state_layout`` (`formation_mj.envs.common.ObservationLayout`, the objects the env
writes them with), never through indices written here.

No policy reads ``env.sim`` (the simulator's truth); `formation_mj.rl.evaluation` does, to record.

`SB3Policy` (`from_sb3`): the model's ``predict`` on each agent's own observation
(parameter sharing: one model acts for every robot, on the batch of their observations).

Default gains
-------------

For ``s000_saturated_tracking`` on a TurtleBot3 Burger the defaults are those of
``envs/transport_pentagon.toml``: v_max = 0.12 m/s, ω_max = 1.25 rad/s, η_v = 6.2 1/m,
η_ω = 10 1/rad, Ω_max = 0.5 rad/s, ε_θ = 0.05 rad/s. They satisfy seed 000 (9)
(6.2 < 2(1.25 − 0.1)/(3·0.12) = 6.39), (10) (0.5 < 1.2) and the wheel-speed limit
(0.12 + 1.25·0.08)/0.033 = 6.67 rad/s ≤ 0.22/0.033. For another robot type they are
derived by `s000_default_gains` (the same rule, which gives the Burger's values to 3 digits
and Table 1's v_max, ω_max for ``s000_small``). Any of them can be overridden by keywords of
`make`; a controller without default gains (its `TransportSetup.default_gains`) needs its
parameters given.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any

import numpy as np

from formation_mj.control.controllers import (
    CONTROLLERS,
    Controller,
    Observation,
    follow_setups,
    make_controller,
)
from formation_mj.control.controllers.s000_saturated import PENTAGON_BURGER_GAINS, s000_default_gains
from formation_mj.envs.follow_task import FollowTask
from formation_mj.errors import ConfigError
from formation_mj.maths import to_world_frame, wrap_angle
from formation_mj.physics.robots import RobotSpec

__all__ = ["PENTAGON_BURGER_GAINS", "ControllerPolicy", "FollowControllerPolicy", "Policy", "SB3Policy",
           "TaskView", "follow_setups", "from_sb3", "make", "make_follow", "s000_default_gains"]

# --- the task an environment defines ---------------------------------------------------
def is_follow_env(env) -> bool:
    """Whether ``env`` (unwrapped) runs follow_v0's task, whose controllers `make_follow`
    builds for its followers."""
    return isinstance(getattr(env, "task", None), FollowTask)


class TaskView:
    """What a policy may read of an environment: its kind, agents, task definition and
    action scaling. ``env`` may be a PettingZoo ParallelEnv or a (wrapped) Gymnasium env;
    the attributes are read from ``env.unwrapped``."""

    def __init__(self, env):
        self.env = env
        base = getattr(env, "unwrapped", env)
        for attr in ("reference", "robot", "limits", "params", "observation_layout"):
            if not hasattr(base, attr):
                raise TypeError(f"{type(base).__name__} is not a formation_mj environment "
                                f"(no {attr!r}); expected transport_v0's or follow_v0's "
                                f"parallel_env or formation_mj/Tracking-v0")
        self.base = base
        self.multi_agent = hasattr(base, "possible_agents")
        if self.multi_agent and not hasattr(base, "state"):
            raise TypeError("a PettingZoo env needs state(); use the parallel form of transport_v0")
        self.agents: list[str] = list(base.possible_agents) if self.multi_agent else []
        self.n = len(self.agents) if self.multi_agent else 1
        # the simulator's robots the agents drive, as the task says (follow_v0: 1 … N, robot 0
        # is its scripted leader)
        self.follow = is_follow_env(base)
        task = getattr(base, "task", None)
        first = (task.agent_robots.start or 0) if task is not None else 0  # a slice of robot rows
        self.agent_robots = np.arange(first, first + self.n)
        self.reference = base.reference
        self.formation = getattr(base, "formation", None) if self.multi_agent else None
        self.robot: RobotSpec = base.robot
        self.limits = np.asarray(base.limits, dtype=float)
        self.dt = float(base.params["control_dt"])
        self.action_mode = base.params.get("action_mode", "unicycle")
        # the env's own layouts (formation_mj.envs.common.ObservationLayout): what decodes
        # observations and the state here is what wrote them there
        self.observation_layout = base.observation_layout
        self.state_layout = getattr(base, "state_layout", None)

    def time(self, infos) -> float:
        """The time ``infos[agent]["t"]`` (PettingZoo) / ``info["t"]`` (Gymnasium) [s]."""
        if self.multi_agent:
            for agent in self.agents:
                if agent in infos and "t" in infos[agent]:
                    return float(infos[agent]["t"])
            raise KeyError("infos carry no 't' for any agent")
        return float(infos["t"])

    def leader_pose(self, t: float) -> np.ndarray:
        """The virtual leader's pose at ``t``, as transport_v0 defines it (part of the task)."""
        return self.base.leader_pose(t)

    def state_robots(self) -> tuple[np.ndarray, np.ndarray]:
        """(poses [R, 3], velocities [R, 2]) of every robot of the simulator (follow_v0: the
        leader first) from ``env.state()``: θ = atan2(sin θ, cos θ) of its x, y, cos θ, sin θ."""
        layout = self.state_layout
        n = self.n + 1 if self.follow else self.n
        state = np.asarray(self.base.state(), dtype=float)
        poses4 = state[layout.slice("robot_poses")].reshape(n, 4)
        poses = np.column_stack([poses4[:, :2], np.arctan2(poses4[:, 3], poses4[:, 2])])
        return poses, state[layout.slice("robot_velocities")].reshape(n, 2).copy()

    def targets(self, t: float) -> np.ndarray:
        """[N, 2] each agent's formation place at ``t`` (the env's current step): transport's
        place around the leader on the reference, follow_v0's place from the actual poses,
        Tracking-v0's reference point."""
        if self.follow:
            return np.array(self.base.places, dtype=float)
        if self.multi_agent:
            return self.formation.targets(self.leader_pose(t))
        return np.asarray(self.reference.position(t), dtype=float).reshape(1, 2)

    def to_actions(self, command: np.ndarray):
        """Command [N, 2] (v [m/s], ω [rad/s]) -> the env's actions, clipped to [-1, 1]."""
        command = np.asarray(command, dtype=float).reshape(self.n, 2)
        if self.action_mode == "wheels":
            left, right = self.robot.wheel_speeds(command[:, 0], command[:, 1])
            scaled = np.stack([left, right], axis=1) / self.limits
        else:
            scaled = command / self.limits
        return self.pack(scaled)

    def pack(self, scaled: np.ndarray):
        scaled = np.clip(np.asarray(scaled, dtype=float).reshape(self.n, 2), -1.0, 1.0).astype(np.float32)
        if self.multi_agent:
            return {agent: scaled[i] for i, agent in enumerate(self.agents)}
        return scaled[0]

    def command_of(self, scaled: np.ndarray) -> np.ndarray:
        """Actions [N, 2] (already clipped) -> (v, ω) [N, 2] they ask for."""
        scaled = np.asarray(scaled, dtype=float).reshape(self.n, 2)
        if self.action_mode == "wheels":
            wheels = scaled * self.limits
            v, omega = self.robot.body_velocity(wheels[:, 0], wheels[:, 1])
            return np.stack([v, omega], axis=1)
        return scaled * self.limits


# --- the interface ---------------------------------------------------------------------
class Policy(ABC):
    """Acts in one environment. ``reset`` at the start of every episode, then ``act`` once
    per step with the observations and infos the env returned.

    Attributes:
        env: the environment the policy acts in.
        last_command: [N, 2] (v [m/s], ω [rad/s]) of the last ``act``, before the actions
            were scaled and clipped (None before the first).
        uses: one line saying which information the policy reads.
    """

    uses: str = ""

    def __init__(self, env):
        self.task = TaskView(env)
        self.env = env
        self.last_command: np.ndarray | None = None
        self._was_reset = False

    def _require_reset(self) -> None:
        if not self._was_reset:
            raise RuntimeError(f"{type(self).__name__}.act() before reset(): call policy.reset(observations, "
                               f"infos) with what env.reset() returned, then act() every step")

    @abstractmethod
    def reset(self, observations, infos) -> None:
        """Forget all memory; called with what ``env.reset`` returned."""

    @abstractmethod
    def act(self, observations, infos):
        """Actions for this step: ``{agent: float32[2]}`` (PettingZoo) or float32[2]
        (Gymnasium), each element clipped to [-1, 1]."""


class ControllerPolicy(Policy):
    """A registered controller acting in the env (see the module docstring for what it
    reads). ``controller`` is the `Controller`; ``last_output`` its last `ControlOutput`;
    ``params`` the parameters it was built with; ``feasibility`` its report."""

    def __init__(self, env, controller: Controller, params: Mapping[str, Any], source: str = "state"):
        super().__init__(env)
        if source not in ("state", "observations"):
            raise ConfigError("policy.source", f"unknown value {source!r}; allowed: state, observations")
        if not self.task.multi_agent and source != "observations":
            source = "observations"  # Tracking-v0 has no global state
        self.controller = controller
        self.params = dict(params)
        self.source = source
        self.feasibility = controller.feasibility()
        self.last_output = None
        self.uses = (
            "env.state() robot poses and velocities, infos[agent]['t'], env.reference, "
            "env.formation, env.params['control_dt']" if source == "state" else
            "each agent's own observation (place/heading error, v, ω), infos[agent]['t'], "
            "env.reference, env.formation, env.params['control_dt']" if self.task.multi_agent else
            "the observation (position/heading error, v, ω), info['t'], env.reference, "
            "env.params['control_dt']")

    # --- what the controller observes ------------------------------------------------
    def observe(self, observations, infos) -> Observation:
        """The controller's `Observation` at the current step."""
        task = self.task
        t = task.time(infos)
        if self.source == "state":
            return Observation(t, *task.state_robots())
        layout = task.observation_layout
        if task.multi_agent:
            obs = np.stack([np.asarray(observations[a], dtype=float) for a in task.agents])
            leader = task.leader_pose(t)
            places = task.formation.targets(leader)
            theta = leader[2] - obs[:, layout.index("heading_error")]
            error = obs[:, layout.slice("place_error")]
        else:
            obs = np.asarray(observations, dtype=float).reshape(1, -1)
            places = np.asarray(task.reference.position(t), dtype=float).reshape(1, 2)
            theta = float(task.reference.heading(t)) - obs[:, layout.index("heading_error")]
            error = obs[:, layout.slice("position_error")]
        world = to_world_frame(error, theta)  # place − position, robot frame → world
        theta = wrap_angle(theta)
        poses = np.column_stack([places - world, theta])
        velocities = obs[:, [layout.index("v"), layout.index("omega")]]
        return Observation(t, poses, velocities)

    def reset(self, observations, infos) -> None:
        self.controller.reset(self.task.n, self.task.dt, self.observe(observations, infos))
        self.last_command = None
        self.last_output = None
        self._was_reset = True

    def act(self, observations, infos):
        self._require_reset()
        out = self.controller.compute(self.observe(observations, infos))
        self.last_output = out
        self.last_command = np.array(out.cmd, dtype=float).reshape(self.task.n, 2)
        return self.task.to_actions(self.last_command)


def make(name: str, env, *, source: str = "state", **params: Any) -> Policy:
    """The registered controller ``name`` as a policy acting in ``env``.

    Args:
        name: a key of `formation_mj.control.controllers.CONTROLLERS`.
        env: transport_v0's parallel env, or a Tracking-v0 env (wrapped or not).
        source: transport only: ``"state"`` (``env.state()``, default) or ``"observations"``
            (each robot's own observation); Tracking-v0 always uses its observation.
        **params: controller parameters overriding the robot's defaults (the controller's
            `TransportSetup.default_gains`; for ``s000_saturated_tracking`` on a Burger those
            of transport_pentagon.toml).

    Raises `ConfigError` for an unknown controller, an unknown or bad parameter, or a
    controller without default gains and no parameters given.
    """
    if name not in CONTROLLERS:
        raise ConfigError("policy.name", f"unknown controller {name!r}; allowed: {', '.join(CONTROLLERS)}")
    if is_follow_env(getattr(env, "unwrapped", env)):
        return make_follow(name, env, source=source, **params)
    task = TaskView(env)
    setup = CONTROLLERS[name].transport
    rule = setup.default_gains if setup is not None else None
    if rule is None and not params:
        raise ConfigError(f"policy.{name}", "no default gains for this controller; give its parameters")
    gains = {**(rule(task.robot) if rule is not None else {}), **params}
    formation = task.formation
    if formation is not None and formation.leader != "reference":
        raise ConfigError("policy.formation", "the env's virtual leader must ride on the reference")
    controller = make_controller({"name": name, **gains}, task.reference, formation,
                                 [task.robot] * task.n, field=f"policy.{name}")
    return ControllerPolicy(env, controller, gains, source=source)


# --- follow_v0: leader-follower controllers in the env's formation --------------------
class FollowControllerPolicy(Policy):
    """Leader-follower controllers acting for follow_v0's followers. They read what
    `ControllerPolicy` reads with ``source="state"`` — ``env.state()`` (every robot's pose
    and (v, ω), the leader first), ``infos[agent]["t"]`` — plus the env's formation
    (``env.formation``) and ``env.params["control_dt"]``.

    ``parts`` are (controller, robots, commands): each controller is built for the robots
    ``robots`` (indices into the env's N + 1 robots, robot 0 the leader) and sees only
    their rows; ``commands`` maps a follower robot to its row in that controller's output.
    The rows of the robots a controller drives as leaders are discarded (the env drives
    robot 0; a follower's row comes from the part that commands it)."""

    uses = ("env.state() robot poses and velocities, infos[agent]['t'], env.formation, "
            "env.params['control_dt']")

    def __init__(self, env, parts, params: Mapping[str, Any], source: str = "state", name: str = ""):
        super().__init__(env)
        if source not in ("state", "observations"):
            raise ConfigError("policy.source", f"unknown value {source!r}; allowed: state, observations")
        if source == "observations":
            # laws that read only the follower's own pose and what it knows of its predecessor
            # (Observation.known) can act on each follower's own observation
            laws = [n for n, setup in follow_setups().items() if setup.on_observations]
            if name not in laws:
                raise ConfigError("policy.observe", f"{name} needs more than a follower's own observation "
                                                    f"holds; allowed: truth (observations: "
                                                    f"{', '.join(laws)})")
            if self.task.base.params.get("camera") is not None:
                raise ConfigError("policy.observe", "with the env's camera the observation has no "
                                                    "predecessor heading; allowed: truth")
            self.uses = ("each follower's own observation (predecessor range, bearing, relative "
                         "heading, its broadcast (v, ω); own (v, ω)), infos[agent]['t'], "
                         "env.formation, env.params['control_dt']")
        self.source = source
        self.parts = [(c, tuple(r), dict(m)) for c, r, m in parts]
        self.controller = self.parts[0][0] if len(self.parts) == 1 else None
        self.params = dict(params)
        reports = [c.feasibility() for c, _, _ in self.parts]
        self.feasibility = reports[0] if len(reports) == 1 else reports
        self.last_output = None

    def observe(self, observations, infos) -> Observation:
        if self.source == "observations":
            return self._own_views(observations, infos)
        task = self.task
        poses, velocities = task.state_robots()
        extras = {}
        sample = getattr(task.base, "camera_sample", None)
        if sample is not None:  # the env's camera (seed 004): what each follower sees
            extras["camera"] = {key: np.array(value) for key, value in sample.items()}
        return Observation(task.time(infos), poses, velocities, extras)

    def _own_views(self, observations, infos) -> Observation:
        """Each follower's view from its own observation, in its own frame (the laws whose
        `FollowSetup.on_observations` is set are invariant to the frame): its pose (0, 0, 0), its measured
        (v, ω), and in ``extras["received"]`` its predecessor at (r cos β, r sin β) with
        heading Δθ and the (v, ω) the predecessor broadcast. Rows nobody reads stay 0."""
        task = self.task
        layout = task.observation_layout
        n = task.n + 1
        poses = np.zeros((n, 3))
        velocities = np.zeros((n, 2))
        received = np.zeros((n, n, 5))
        for i, agent in enumerate(task.agents):
            obs = np.asarray(observations[agent], dtype=float)
            me, pred = i + 1, int(task.base.follows[i])
            r, bearing = obs[layout.index("leader_range")], obs[layout.index("leader_bearing")]
            received[me, pred] = (r * np.cos(bearing), r * np.sin(bearing),
                                  obs[layout.index("leader_heading")],
                                  obs[layout.index("leader_v")], obs[layout.index("leader_omega")])
            velocities[me] = obs[layout.index("v")], obs[layout.index("omega")]
        return Observation(task.time(infos), poses, velocities, {"received": received})

    @staticmethod
    def _subset(observation: Observation, robots: tuple[int, ...]) -> Observation:
        rows = list(robots)
        if rows == list(range(len(observation.poses))):
            return observation
        extras = {}
        if "received" in observation.extras:
            extras["received"] = observation.extras["received"][np.ix_(rows, rows)]
        return Observation(observation.t, observation.poses[rows], observation.velocities[rows], extras)

    def reset(self, observations, infos) -> None:
        full = self.observe(observations, infos)
        for controller, robots, _ in self.parts:
            controller.reset(len(robots), self.task.dt, self._subset(full, robots))
        self.last_command = None
        self.last_output = None
        self._was_reset = True

    def act(self, observations, infos):
        self._require_reset()
        full = self.observe(observations, infos)
        command = np.zeros((self.task.n + 1, 2))
        outputs = []
        for controller, robots, commands in self.parts:
            out = controller.compute(self._subset(full, robots))
            outputs.append(out)
            for robot, row in commands.items():
                command[robot] = np.asarray(out.cmd, dtype=float)[row]
        self.last_output = outputs[0] if len(outputs) == 1 else outputs
        self.last_command = command[1:]
        return self.task.to_actions(self.last_command)


def make_follow(name: str, env, *, source: str = "state", **params: Any) -> FollowControllerPolicy:
    """``name`` (a controller with a `FollowSetup`, `follow_setups`) acting in a follow_v0
    env whose formation is in that controller's family (``follow_v0.parallel_env(controller=name)``
    sets one up), built by the controller's own `FollowSetup.parts`. ``params`` override the
    controller's defaults (the controllers are listed below)."""
    setups = follow_setups()
    if name not in setups:
        raise ConfigError("policy.name", f"{name!r} does not act in follow_v0; allowed: "
                                         f"{', '.join(setups)}")
    setup = setups[name]
    base = getattr(env, "unwrapped", env)
    family = base.formation.family
    if family != setup.family:
        raise ConfigError("policy.name", f"{name} keeps the {setup.family!r} formation "
                                         f"family, the env's is {family!r}; build the env with "
                                         f"follow_v0.parallel_env(controller={name!r})")
    parts = setup.parts(base, dict(params), f"policy.{name}")
    return FollowControllerPolicy(env, parts, params, source, name)


make_follow.__doc__ = (make_follow.__doc__ or "") + "\n\n" + "\n".join(
    f"    - ``{name}``: {setup.summary}." for name, setup in follow_setups().items())


# --- stable-baselines3 -----------------------------------------------------------------
class SB3Policy(Policy):
    """An SB3 model (anything with ``predict(obs, deterministic=...)``, e.g. PPO or
    `formation_mj.rl.policy_files.NormalizedPolicy`) acting for every agent on its own observation
    (parameter sharing). ``last_command`` = clipped action × limits."""

    uses = "each agent's own observation only"

    def __init__(self, model, env, deterministic: bool = True):
        super().__init__(env)
        self.model = model
        self.deterministic = bool(deterministic)

    def reset(self, observations, infos) -> None:
        self.last_command = None
        self._was_reset = True

    def act(self, observations, infos):
        self._require_reset()
        task = self.task
        if task.multi_agent:
            batch = np.stack([np.asarray(observations[a], dtype=np.float32) for a in task.agents])
        else:
            batch = np.asarray(observations, dtype=np.float32).reshape(1, -1)
        actions, _ = self.model.predict(batch, deterministic=self.deterministic)
        scaled = np.clip(np.asarray(actions, dtype=float).reshape(task.n, 2), -1.0, 1.0)
        self.last_command = task.command_of(scaled)
        return task.pack(scaled)


def from_sb3(model, env, deterministic: bool = True) -> SB3Policy:
    """A stable-baselines3 model as a policy in ``env`` (same interface as `make`)."""
    if not callable(getattr(model, "predict", None)):
        raise TypeError(f"{type(model).__name__} has no predict(); expected a stable-baselines3 model")
    space = getattr(model, "action_space", None)
    if space is not None and getattr(space, "shape", None) not in (None, (2,)):
        raise ConfigError("policy.model", f"the model's action space has shape {space.shape}, the env's (2,)")
    return SB3Policy(model, env, deterministic)

