"""One env core for every task: B copies of a `Task` on one batched simulator.

dm_control splits an environment into physics and a *task* (``initialize_episode``,
``get_observation``, ``get_reward``, ``get_termination``); here the split is the same, but
batched: a `Task` computes over B copies at once, and `TaskCopies` is the simulator-facing
core that runs it — per-copy generators and episode conditions, the command channel,
clipping, the physics step with divergence caught per copy, energy and action-rate costs,
the clocks. The PettingZoo env of a task (`TaskParallelEnv`) is the core at B = 1, its
vector env (`TaskVectorEnv`) the core at B, so copy b of the vector env is the single env
under seed s + b bit for bit by construction (by test where a task runs its kinematic copies
as one numpy batch, ``kinematic_batch``: tests/test_conformance.py). A new task is one file: the keywords, the
layouts, a `Task` class and its entry points (docs/tasks.md; the example is
`formation_mj.envs.escort_v0`).

Each copy draws from its own generator in a fixed order: the episode's conditions, then
whatever `Task.initialize_episode` draws, then at every step the command channel's losses,
then the task's own draws (`Task.after_step`, `Task.observe`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, cast, runtime_checkable

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from formation_mj.control.effects import BatchedCommandChannel
from formation_mj.envs.base import PettingZooEnvBase, agent_action_space
from formation_mj.envs.common import (
    RENDER_MODES,
    Argument,
    FormationEnvBase,
    ObservationLayout,
    action_array,
    action_change,
    check_finite,
    clip_unit,
    drawn_energy,
    integer_in,
    parse_arguments,
)
from formation_mj.envs.presets import ConditionSampler
from formation_mj.errors import ConfigError, SimulationDiverged
from formation_mj.physics.batched import BatchedSimulator, SimulatorBatch
from formation_mj.physics.robots import RobotSpec
from formation_mj.physics.simulator import CommandMode

# The limits of every vector env (PettingZoo and Gymnasium alike): copies, and worker threads.
MAX_COPIES = 8192
MAX_THREADS = 64

__all__ = ["Task", "TaskCopies", "TaskGymEnv", "TaskGymVectorEnv", "TaskParallelEnv", "TaskStep",
           "TaskVectorEnv", "gym_vector_arguments", "make_batch"]


def check_count(field: str, value: Any, high: int) -> int:
    """``num_envs``/``threads``: an integer in [1, high], else `ConfigError` naming ``field``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= high:
        raise ConfigError(field, f"expected an integer in [1, {high}], got {value!r}")
    return int(value)


def batch_seeds(seed: int | Sequence[int] | None, num_envs: int, name: str) -> list[int] | None:
    """The copies' seeds of ``reset(seed)``: s + b for an int s, a list as given (one per
    copy, else ``ValueError``), None for None."""
    if seed is None:
        return None
    given: Any = seed
    seeds = [int(given) + b for b in range(num_envs)] if np.ndim(given) == 0 else list(given)
    if len(seeds) != num_envs:
        raise ValueError(f"{name}: {len(seeds)} seeds for {num_envs} copies")
    return seeds


def check_actions(actions: Any, num_envs: int, n_agents: int, name: str) -> np.ndarray:
    """Actions [B, N, 2] as floats; another shape or a non-real dtype raises ``ValueError``
    (NaN and infinite values are refused where they are clipped)."""
    raw = np.asarray(actions)
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"{name}: actions must be real numbers, got {raw.dtype}")
    if raw.shape != (num_envs, n_agents, 2):
        raise ValueError(f"{name}: actions must have shape ({num_envs}, {n_agents}, 2), got {raw.shape}")
    return raw.astype(float)


@runtime_checkable
class Task(Protocol):
    """A task over B copies. Set at construction: ``params`` (the parsed keywords, with
    ``control_dt`` and ``max_cycles``), ``possible_agents``, ``observation_layout``,
    ``state_layout``, ``reward_terms`` ((part, meaning) pairs, the order the reward sums
    them in), ``limits`` (the action scale [2]), ``sampler`` (episode conditions),
    ``robot`` (the agents' robot type) and ``agent_robots`` (the simulator rows the agents
    drive; the others are scripted by the task).

    ``NAME`` names the task in error messages. The core calls, for the copies it names
    (``copies`` is the `TaskCopies`: clocks ``t``/``steps`` [B], generators ``rngs``,
    ``episodes``, ``batch``, ``sims``):

    - ``allocate(n_envs)`` once: the task's own per-copy state, copy first.
    - ``initialize_episode(copies, b, rng)`` → start poses [R, 3] of copy b (draws from
      ``rng`` after the conditions); then, once the robots stand there,
      ``begin_episodes(copies, env_ids)`` (reset the task's state, read the simulator).
    - ``commands(copies, executed)`` → [B, R, 2]: every robot's command this step, the
      agents' ``executed`` [B, N, 2] (after the channel) in their rows.
    - ``after_step(copies, good, sound)`` for the copies that stepped and whose physics stayed
      sound (``good`` their indices, ``sound`` the same as a bool [B] mask): read them.
    - ``observe(copies, b)`` → [N, size] float32 observations of copy b.
    - ``termination(copies, good)`` → name -> [B] bool failures (each ends the episode; a
      diverged copy's are False).
    - ``reward(copies, clipped, sound, failures, energy, rate)`` → (parts: name -> [B] in
      ``reward_terms`` order, per-agent infos: name -> [B, N]).
    - ``state(copies, b)`` → copy b's global state [size] float32.

    Optional: ``observe_batch(copies, env_ids)`` → [len(env_ids), N, size] and
    ``state_batch(copies)`` → [B, size], for a task that computes them across the copies at
    once (they replace the per-copy calls); ``command_mode`` (`CommandMode`, default
    ``"unicycle"``) and ``kinematic_batch`` (True: the kinematic backend's copies may run
    as one numpy batch, the task reading nothing but poses, velocities and wheel speeds).
    Without ``max_cycles`` in ``params`` the core never truncates (a Gymnasium TimeLimit
    does).
    """

    NAME: str
    observation_layout: ObservationLayout
    state_layout: ObservationLayout
    limits: np.ndarray
    sampler: ConditionSampler
    agent_robots: slice

    # read-only for the core (a task may hold any mapping or sequence there)
    @property
    def params(self) -> Mapping[str, Any]: ...
    @property
    def possible_agents(self) -> Sequence[str]: ...
    @property
    def reward_terms(self) -> Sequence[tuple[str, str]]: ...
    @property
    def robot(self) -> RobotSpec: ...

    def build_simulator(self): ...
    def allocate(self, n_envs: int) -> None: ...
    def initialize_episode(self, copies: TaskCopies, b: int, rng: np.random.Generator) -> np.ndarray: ...
    def begin_episodes(self, copies: TaskCopies, env_ids: Sequence[int]) -> None: ...
    def commands(self, copies: TaskCopies, executed: np.ndarray) -> np.ndarray: ...
    def after_step(self, copies: TaskCopies, good: Sequence[int], sound: np.ndarray) -> None: ...
    def observe(self, copies: TaskCopies, b: int) -> np.ndarray: ...
    def termination(self, copies: TaskCopies, good: Sequence[int]) -> dict[str, np.ndarray]: ...
    def reward(self, copies: TaskCopies, clipped: np.ndarray, sound: np.ndarray,
               failures: Mapping[str, np.ndarray], energy: np.ndarray,
               rate: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]: ...
    def state(self, copies: TaskCopies, b: int) -> np.ndarray: ...


def make_batch(task: Task, num_envs: int, threads: int, backend: str | None = None,
               device: str | None = None) -> BatchedSimulator:
    """``num_envs`` worlds of ``task``, every copy a whole simulator (tasks may read range
    sensors, contacts and rays of each copy): the kinematic copies of a task with
    ``kinematic_batch`` as one `BatchedKinematicSimulator`, MuJoCo copies in C threads where
    the wheel-speed loop allows it, else one copy after the other. ``backend="warp"``: the
    task's MuJoCo world as the worlds of one MuJoCo Warp model on Warp's ``device``
    (`formation_mj.physics.batched_warp.WarpMujocoBatch`; the task reads the batch's
    readers only, ``warp_batch``)."""
    if backend == "warp":
        return _warp_batch(task, num_envs, device)
    if getattr(task, "kinematic_batch", False) and task.params["backend"] == "kinematic":
        from formation_mj.physics.batched_kinematic import BatchedKinematicSimulator

        first = task.build_simulator()  # one world gives the batch its placements and step
        return BatchedKinematicSimulator(first.placements, first.control_dt, num_envs,
                                         conditions=first.conditions)
    sims = [task.build_simulator() for _ in range(num_envs)]
    if num_envs > 1 and all(getattr(sim, "single_call", False) for sim in sims):
        from formation_mj.physics.batched_mujoco import ThreadedMujocoBatch

        return ThreadedMujocoBatch(sims, threads=threads)
    return SimulatorBatch(sims)


def _warp_batch(task: Task, num_envs: int, device: str | None) -> BatchedSimulator:
    """`make_batch` for ``backend="warp"``; `ConfigError` naming the field that cannot be."""
    name = task.NAME
    try:
        from formation_mj.physics.batched_warp import WarpMujocoBatch, warp_device
    except ImportError as err:
        raise ConfigError(f"{name}.backend", f"'warp' needs MuJoCo Warp ({err}); install it with "
                                             "pip install 'formation-mj[warp]'") from None
    try:
        warp_device(device)
    except ValueError as err:
        raise ConfigError(f"{name}.device", str(err)) from None
    template = task.build_simulator()
    if not getattr(template, "physics_loop", False):
        raise ConfigError(f"{name}.conditions", "backend 'warp' runs the in-physics wheel-speed loop only "
                                                "(speed_loop = 'physics'), not 'discrete'")
    return WarpMujocoBatch(template, num_envs, device=device)


@dataclass(frozen=True)
class TaskStep:
    """One step of B copies: reward parts (name -> [B]) and their sum, the failures
    (name -> [B] bool), episode ends [B], per-agent infos [B, N] and what the core adds."""

    parts: dict[str, np.ndarray]
    reward: np.ndarray
    failures: dict[str, np.ndarray]
    per_agent: dict[str, np.ndarray]
    action_clipped: np.ndarray
    command_lost: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    diverged: list[SimulationDiverged | None] = field(default_factory=list)


class TaskCopies:
    """The core: the episodes of B copies of ``task`` on ``batch``, copy b drawing from
    ``rngs[b]`` (replace a generator before `start` to seed it). ``observations`` [B, N, obs]
    holds every copy's latest observations (a diverged copy keeps its last good ones)."""

    def __init__(self, task: Task, batch: BatchedSimulator, rngs: Sequence[np.random.Generator]):
        self.task, self.batch = task, batch
        self.sims = getattr(batch, "sims", [])  # the copies' simulators (none in a numpy batch)
        b, n = batch.n_envs, len(task.possible_agents)
        self.n_envs, self.n_agents = b, n
        self.rngs = list(rngs)
        self.episodes = [task.sampler.fixed()] * b
        self.channel = BatchedCommandChannel(b, n)
        self.steps = np.zeros(b, dtype=int)
        self.t = np.zeros(b)
        self.previous_actions = np.zeros((b, n, 2))
        self.observations = np.zeros((b, n, task.observation_layout.size), dtype=np.float32)
        self.dropout = np.zeros(b)  # each copy's sensor_dropout this episode
        self.command_mode: CommandMode = getattr(task, "command_mode", "unicycle")
        self._observe_batch = getattr(task, "observe_batch", None)
        task.allocate(b)

    def observe(self, env_ids: Sequence[int], first: bool = False) -> None:
        """The task's observations of copies ``env_ids`` into `observations`. Under
        ``sensor_dropout`` (not on an episode's ``first`` observation) an agent's new
        observation does not come with that probability: it keeps its last one (one uniform
        draw per agent from the copy's generator, after the task's own draws)."""
        if not len(env_ids):
            return
        held = [] if first or not self.dropout.any() else [b for b in env_ids if self.dropout[b] > 0]
        last = {b: self.observations[b].copy() for b in held}
        if self._observe_batch is not None:
            if self.n_envs == 1:  # (env_ids is [0]: no fancy indexing)
                self.observations[...] = self._observe_batch(self, env_ids)
            else:
                self.observations[env_ids] = self._observe_batch(self, env_ids)
        else:
            for b in env_ids:
                self.observations[b] = self.task.observe(self, b)
        for b in held:
            dropped = self.rngs[b].random(self.n_agents) < self.dropout[b]
            self.observations[b][dropped] = last[b][dropped]

    def start(self, env_ids: Sequence[int] | np.ndarray) -> None:
        """Copies ``env_ids`` begin an episode: conditions and the task's start drawn from
        each copy's generator, robots placed, channel and clocks reset, observed."""
        task = self.task
        env_ids = [int(b) for b in env_ids]
        poses = None
        for k, b in enumerate(env_ids):
            rng = self.rngs[b]
            self.episodes[b] = episode = task.sampler.sample(rng)
            self.batch.apply_conditions(b, episode.physics)
            start = task.initialize_episode(self, b, rng)
            if poses is None:
                poses = np.empty((len(env_ids),) + start.shape)
            poses[k] = start
        assert poses is not None  # (env_ids is not empty)
        self.batch.reset(env_ids, poses)
        for b in env_ids:
            episode = self.episodes[b]
            self.channel.reset(b, episode.command_delay_steps, episode.effects.command_loss, self.rngs[b])
            self.dropout[b] = episode.effects.sensor_dropout
        self.steps[env_ids] = 0
        self.t[env_ids] = 0.0
        self.previous_actions[env_ids] = 0.0
        task.begin_episodes(self, env_ids)
        self.observe(env_ids, first=True)

    def step(self, raw: np.ndarray, active: np.ndarray | None = None) -> TaskStep:
        """One control step of the copies ``active`` (bool [B]; None: all) with the agents'
        actions ``raw`` [B, N, 2] (refused if not finite, clipped to [-1, 1], scaled, through
        the command channel). A copy not active keeps its state, clocks and channel; its
        entries of the result mean nothing (its flags are False)."""
        task = self.task
        p = task.params
        check_finite(raw, task.NAME)
        clipped, n_clipped = clip_unit(raw)
        executed, lost = self.channel.send(clipped * task.limits, active)
        diverged = self.batch.step(task.commands(self, executed), self.command_mode, active=active)
        if active is None:
            self.steps += 1
        else:
            self.steps[active] += 1
        self.t = self.steps * p["control_dt"]
        sound = np.array([d is None for d in diverged])
        stepped = sound if active is None else sound & active
        good = [b for b, ok in enumerate(stepped.tolist()) if ok]
        if good:
            rows = task.agent_robots
            torque_scale = np.array([e.physics.torque_scale for e in self.episodes])
            energy = drawn_energy(task.robot.motor, self.batch.motor_voltages()[:, rows],
                                  self.batch.wheel_speeds()[:, rows], torque_scale, p["control_dt"])
            if len(good) < self.n_envs:
                energy[~stepped] = 0.0
            task.after_step(self, good, stepped)
            self.observe(good)
        else:
            energy = np.zeros((self.n_envs, self.n_agents))
        failures = task.termination(self, good)
        rate = action_change(clipped, self.previous_actions)
        if active is None:
            self.previous_actions = clipped
        else:
            self.previous_actions = np.where(active[:, None, None], clipped, self.previous_actions)
        parts, per_agent = task.reward(self, clipped, sound, failures, energy, rate)
        terminated = ~sound
        for failed in failures.values():
            terminated = terminated | failed
        if active is not None:
            terminated = terminated & active
        limit = p.get("max_cycles")
        if limit is None:
            truncated = np.zeros(self.n_envs, dtype=bool)
        else:
            truncated = ~terminated & (self.steps >= limit)
            if active is not None:
                truncated = truncated & active
        reward = cast(np.ndarray, sum(parts.values()))
        return TaskStep(parts, reward, failures, per_agent, n_clipped, lost, terminated, truncated, diverged)

    def state(self, b: int) -> np.ndarray:
        return self.task.state(self, b)

    def states(self) -> np.ndarray:
        """[B, size] every copy's global state."""
        state_batch = getattr(self.task, "state_batch", None)
        if state_batch is not None:
            return state_batch(self)
        return np.stack([self.task.state(self, b) for b in range(self.n_envs)])


# --- the envs every task gets ------------------------------------------------------------------
class TaskParallelEnv(PettingZooEnvBase):
    """A task's PettingZoo parallel env: `TaskCopies` at B = 1. A subclass sets ``NAME``,
    ``ARGUMENTS`` and ``TASK`` (the `Task` class, built from the parsed keywords); `configure`
    may rewrite the keywords first. Per-agent infos carry ``t``, the task's per-agent
    figures, ``action_clipped``, ``command_lost``, the failures, the divergence and
    ``reward_<part>``."""

    TASK: type = object

    @classmethod
    def configure(cls, kwargs: Mapping[str, Any]) -> dict[str, Any]:
        return dict(kwargs)

    @classmethod
    def build_task(cls, params: dict[str, Any], kwargs: Mapping[str, Any]) -> Task:
        """The task of the parsed keywords ``params`` (``kwargs``: those the caller gave);
        its ``params`` become the env's."""
        return cls.TASK(params)

    def __init__(self, **kwargs: Any):
        kwargs = self.configure(kwargs)
        p = self._configure(kwargs)
        self.task = task = self.build_task(p, kwargs)
        self.params = dict(task.params)
        self.robot, self.limits, self.sampler = task.robot, task.limits, task.sampler
        self.possible_agents = list(task.possible_agents)
        self.agents: list[str] = []
        self._set_spaces(task.observation_layout, task.state_layout)
        self.copies = TaskCopies(task, SimulatorBatch([task.build_simulator()]), [np.random.default_rng()])

    @property
    def np_random(self) -> np.random.Generator:
        return self.copies.rngs[0]

    @np_random.setter
    def np_random(self, rng: np.random.Generator) -> None:
        self.copies.rngs[0] = rng

    sim = property(lambda self: self.copies.sims[0], doc="the simulator")
    episode = property(lambda self: self.copies.episodes[0], doc="this episode's EpisodeConditions")

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        copies = self.copies
        copies.start([0])
        self.channel = copies.channel.channels[0]
        self.t, self.steps = 0.0, 0
        self.diverged = None
        self.agents = list(self.possible_agents)
        infos = {a: {"t": 0.0, "conditions": self.episode} for a in self.agents}
        self._render_human()
        return self._agent_rows(copies.observations[0]), infos

    def step(self, actions: Mapping[str, Any]):
        self._require_reset("step")
        if not self.agents:
            raise RuntimeError(f"{self.NAME}: step() after the episode ended; call reset()")
        copies = self.copies
        out = copies.step(self._action_rows(actions)[None])
        self.diverged = out.diverged[0]
        self.steps = int(copies.steps[0])
        self.t = t = self.steps * self.params["control_dt"]
        reward = float(out.reward[0])
        terminated, truncated = bool(out.terminated[0]), bool(out.truncated[0])
        # every agent's info: "t", the task's per-agent figures, action_clipped, command_lost,
        # then what all agents share (failures, divergence, reward parts), read out of the
        # [1, …] arrays with one tolist() per array instead of a float() per element
        shared: dict[str, Any] = {name: bool(value[0]) for name, value in out.failures.items()}
        shared.update(self.divergence_info())
        shared.update({f"reward_{name}": float(value[0]) for name, value in out.parts.items()})
        names = list(out.per_agent)
        columns = [value[0].astype(float).tolist() for value in out.per_agent.values()]
        clipped = out.action_clipped[0].astype(int).tolist()
        lost = out.command_lost[0].astype(bool).tolist()
        infos = {}
        for i, agent in enumerate(self.possible_agents):
            info = {"t": t}
            for name, column in zip(names, columns):
                info[name] = column[i]
            info["action_clipped"] = clipped[i]
            info["command_lost"] = lost[i]
            info.update(shared)
            infos[agent] = info
        agents = self.possible_agents
        rewards = dict.fromkeys(agents, reward)
        terminations = dict.fromkeys(agents, terminated)
        truncations = dict.fromkeys(agents, truncated)
        if terminated or truncated:
            self.agents = []
        self._render_human()
        return self._agent_rows(copies.observations[0]), rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        self._require_reset("state")
        return self.copies.state(0)


class TaskVectorEnv:
    """A task's vector env: `TaskCopies` at B, arrays shaped ``[B, N, …]``, auto-reset in the
    same step (``infos["final_observation"]`` where ``infos["_final_observation"]``; in a step
    where a copy's episode ended, also ``infos["final_state"]`` [B, state], its ``state()``
    before the reset, zeros for the other copies), the interface of
    `formation_mj.envs.transport_v0.TransportVectorEnv`. A subclass sets
    ``SINGLE`` (the task's `TaskParallelEnv` class: keywords, configure and task)."""

    SINGLE: type[TaskParallelEnv] = TaskParallelEnv

    def __init__(self, num_envs: int = 8, threads: int = 1, device: str | None = None, **kwargs: Any):
        single = self.SINGLE
        self.name = name = single.NAME
        self.metadata = {"name": f"{name}_vector", "autoreset_mode": "same_step"}
        self.num_envs = check_count(f"{name}.num_envs", num_envs, MAX_COPIES)
        self.threads = check_count(f"{name}.threads", threads, MAX_THREADS)
        # backend "warp": the task's MuJoCo world, its copies stepped as one MuJoCo Warp model
        warp = kwargs.get("backend") == "warp"
        if warp and not getattr(single.TASK, "warp_batch", False):
            raise ConfigError(f"{name}.backend", "'warp' is not available for this env yet (transport_v0's "
                                                 "vector env has it); use 'mujoco' or 'kinematic'")
        if device is not None and not warp:
            raise ConfigError(f"{name}.device", f"a Warp device ({device!r}) needs backend='warp'")
        if warp:
            kwargs = {**kwargs, "backend": "mujoco"}
        kwargs = single.configure(kwargs)
        self.task = task = single.build_task(parse_arguments(single.ARGUMENTS, kwargs, name), kwargs)
        self.params = dict(task.params)
        self.possible_agents = list(task.possible_agents)
        self.n_agents = len(self.possible_agents)
        self.observation_layout, self.state_layout = task.observation_layout, task.state_layout
        self.single_observation_space = self.observation_layout.space()
        self.single_action_space = agent_action_space()
        shape = (self.num_envs, self.n_agents)
        layout = self.observation_layout
        self.observation_space = gymnasium.spaces.Box(
            np.broadcast_to(layout.low, shape + (layout.size,)),
            np.broadcast_to(layout.high, shape + (layout.size,)), dtype=np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=shape + (2,), dtype=np.float32)
        self.batch = make_batch(task, self.num_envs, self.threads, "warp" if warp else None, device)
        if warp:
            self.params.update(backend="warp", device=str(getattr(self.batch, "device", device)))
        self.copies = TaskCopies(task, self.batch, [np.random.default_rng() for _ in range(self.num_envs)])
        self._ready = False
        self.render_mode = None  # (SB3 asks every vector env for one)

    @property
    def np_randoms(self) -> list[np.random.Generator]:
        return self.copies.rngs

    @property
    def episodes(self):
        return self.copies.episodes

    def reset(self, seed: int | Sequence[int] | None = None, options: dict | None = None):
        seeds = batch_seeds(seed, self.num_envs, self.name)
        if seeds is not None:
            self.copies.rngs = [np.random.default_rng(s) for s in seeds]
        self.copies.start(range(self.num_envs))
        self._ready = True
        return self.copies.observations.copy(), {"t": np.zeros(self.num_envs),
                                                 "conditions": list(self.copies.episodes)}

    def step(self, actions):
        if not self._ready:
            raise RuntimeError(f"{self.name}: step() before reset(); call reset() first")
        copies = self.copies
        out = copies.step(check_actions(actions, self.num_envs, self.n_agents, self.name))
        obs = copies.observations.copy()
        infos = self._infos(copies.t.copy(), out)
        done = out.terminated | out.truncated
        infos["_final_observation"] = done
        infos["final_observation"] = np.where(done[:, None, None], obs, 0.0).astype(np.float32)
        if done.any():
            # the global state at the episode's end, before the reset replaces it: a centralized
            # critic bootstraps a truncated episode from it (the reset copy's state() is the next one's)
            infos["final_state"] = np.where(done[:, None], copies.states(), 0.0).astype(np.float32)
            ended = np.flatnonzero(done)
            copies.start(ended)
            obs[ended] = copies.observations[ended]
        infos["conditions"] = list(copies.episodes)
        shape = (self.num_envs, self.n_agents)
        rewards = np.broadcast_to(out.reward[:, None], shape).copy()
        return (obs, rewards, np.broadcast_to(out.terminated[:, None], shape).copy(),
                np.broadcast_to(out.truncated[:, None], shape).copy(), infos)

    def state(self) -> np.ndarray:
        """[B, state] the global state of every copy (``parallel_env.state()``'s layout)."""
        if not self._ready:
            raise RuntimeError(f"{self.name}: state() before reset(); call reset() first")
        return self.copies.states()

    def close(self) -> None:
        self.batch.close()

    @staticmethod
    def _infos(t, out: TaskStep) -> dict[str, Any]:
        diverged = out.diverged
        infos: dict[str, Any] = {
            "t": t.astype(float), **out.per_agent, "action_clipped": out.action_clipped,
            "command_lost": out.command_lost, **out.failures,
            "diverged": np.array([None if d is None else d.reason for d in diverged], dtype=object),
            "diverged_step": np.array([-1 if d is None else d.step for d in diverged]),
            "diverged_time": np.array([np.nan if d is None else d.time for d in diverged])}
        for name, value in out.parts.items():
            infos[f"reward_{name}"] = value
        return infos


# --- the Gymnasium envs of a single-robot task ---------------------------------------------
class TaskGymEnv(FormationEnvBase, gymnasium.Env):
    """A single-robot task's Gymnasium env: `TaskCopies` at B = 1 with one agent. A subclass
    sets ``NAME``, ``ARGUMENTS`` and ``TASK``. ``step`` returns the observation [size]
    float32, the reward, ``terminated`` (a failure or a divergence; after a divergence the
    env must be reset) and ``truncated`` False (time limits are Gymnasium's ``TimeLimit``);
    ``info`` carries ``t``, the task's per-agent figures, ``action_clipped``,
    ``command_lost``, the failures the task reports, the divergence and ``reward_<part>``."""

    metadata: dict[str, Any] = {"render_modes": RENDER_MODES, "render_fps": 10}
    TASK: type = object

    @classmethod
    def build_task(cls, params: dict[str, Any], kwargs: Mapping[str, Any]) -> Task:
        """The task of the parsed keywords ``params`` (its ``params`` become the env's)."""
        return cls.TASK(params)

    def __init__(self, **kwargs: Any):
        p = self._configure(kwargs)
        self.task = task = self.build_task(p, kwargs)
        self.params = dict(task.params)
        self.robot, self.limits, self.sampler = task.robot, task.limits, task.sampler
        self.observation_layout = task.observation_layout
        self.observation_space = task.observation_layout.space()
        self.action_space = agent_action_space()
        self.copies = TaskCopies(task, SimulatorBatch([task.build_simulator()]), [np.random.default_rng()])

    sim = property(lambda self: self.copies.sims[0], doc="the simulator")
    episode = property(lambda self: self.copies.episodes[0], doc="this episode's EpisodeConditions")

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        copies = self.copies
        copies.rngs[0] = self.np_random  # gymnasium.Env's generator is the copy's
        copies.start([0])
        self.channel = copies.channel.channels[0]
        self.t, self.steps = 0.0, 0
        self.diverged = None
        self._render_human()
        return copies.observations[0, 0].copy(), {"t": 0.0, "conditions": self.episode}

    def step(self, action):
        self._require_reset("step")
        name = self.NAME
        if self.diverged is not None:
            raise RuntimeError(f"{name}: the physics diverged in the last step ({self.diverged}); "
                               "call reset()")
        raw = action_array(action, f"{name}: action").reshape(1, 2)
        check_finite(raw, name)
        copies = self.copies
        copies.rngs[0] = self.np_random
        out = copies.step(raw[None])
        self.diverged = out.diverged[0]
        self.steps = int(copies.steps[0])
        self.t = self.steps * self.params["control_dt"]
        failures = reported_failures(self.task, out.failures)
        info = {"t": self.t, **{key: float(value[0, 0]) for key, value in out.per_agent.items()},
                "action_clipped": int(out.action_clipped[0, 0]), "command_lost": bool(out.command_lost[0, 0]),
                **{key: bool(out.failures[key][0]) for key in failures}, **self.divergence_info(),
                **{f"reward_{key}": float(value[0]) for key, value in out.parts.items()}}
        self._render_human()
        return copies.observations[0, 0].copy(), float(out.reward[0]), bool(out.terminated[0]), False, info


def reported_failures(task: Task, failures: Mapping[str, np.ndarray]) -> Sequence[str]:
    """The failures a single-robot task names in its infos: ``task.reported_failures`` where
    it has one, else every one (a failure left out still ends the episode; its figure is
    among the per-agent infos)."""
    names = getattr(task, "reported_failures", None)
    return list(failures) if names is None else names


def check_autoreset_mode(field: str, value: Any) -> AutoresetMode:
    if isinstance(value, AutoresetMode):
        return value
    for mode in AutoresetMode:
        if value in (mode.value, mode.name, mode.name.lower()):
            return mode
    raise ConfigError(field, f"unknown autoreset mode {value!r}; allowed: "
                             f"{', '.join(repr(m.value) for m in AutoresetMode)} (or AutoresetMode members)")


def gym_vector_arguments(single: Sequence[Argument], env_id: str, max_episode_steps: int) -> list[Argument]:
    """The keywords of a `TaskGymVectorEnv`: the single env's (same checks, same defaults;
    ``render_mode`` None only), then ``num_envs``, ``max_episode_steps`` (None: the
    registered ``max_episode_steps``), ``autoreset_mode`` and ``threads``."""

    def check_render_mode(field: str, value: Any) -> None:
        if value is not None:
            raise ConfigError(field, f"the vector env does not render (got {value!r}); render a single "
                                     f"gymnasium.make('{env_id}') instead")
        return None

    def check_max_episode_steps(field: str, value: Any) -> int:
        # gymnasium.make treats None as "the registered limit"; so does the vector env.
        return max_episode_steps if value is None else integer_in(1, 10 ** 9)(field, value)

    return [
        *[Argument(a.name, a.default, a.doc + " (None only: the vector env does not render)",
                   check_render_mode) if a.name == "render_mode" else a for a in single],
        Argument("num_envs", 1, f"B, the number of copies (1-{MAX_COPIES})", integer_in(1, MAX_COPIES)),
        Argument("max_episode_steps", max_episode_steps, "truncation after this many steps of an episode "
                 f"(make_vec passes the registered {max_episode_steps}); None: {max_episode_steps}",
                 check_max_episode_steps),
        Argument("autoreset_mode", AutoresetMode.NEXT_STEP.value, "'NextStep' (default), 'SameStep' or "
                 "'Disabled' (gymnasium.vector.AutoresetMode)", check_autoreset_mode),
        Argument("threads", 1, "worker threads of the physics batch (used by batches that have them)",
                 integer_in(1, MAX_THREADS)),
    ]


def _put(infos: dict, key: str, values: Any, mask: np.ndarray) -> None:
    """``infos[key]`` and its mask ``infos["_" + key]`` as `SyncVectorEnv` would build them
    from the single envs' infos (entries outside ``mask`` are 0, False or None); nothing
    when no copy has the key."""
    if not mask.any():
        return
    values = np.asarray(values)
    if values.dtype == object:
        array = np.full(len(mask), None, dtype=object)
        array[mask] = values[mask]
    else:
        array = np.where(mask, values, np.zeros((), values.dtype))
    infos[key], infos[f"_{key}"] = array, mask.copy()


class TaskGymVectorEnv(VectorEnv):
    """A single-robot task's Gymnasium vector env: `TaskCopies` at B, observations [B, size],
    Gymnasium's autoreset modes (``NextStep``, ``SameStep``, ``Disabled``) and info masks,
    truncation after ``max_episode_steps``. A subclass sets ``SINGLE`` (the task's
    `TaskGymEnv` class) and ``ARGUMENTS`` (`gym_vector_arguments` of the single env's)."""

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}
    SINGLE: type[TaskGymEnv] = TaskGymEnv
    ARGUMENTS: Sequence[Argument] = ()

    def __init__(self, num_envs: int = 1, **kwargs: Any):
        single = self.SINGLE
        self.name = name = single.NAME
        p = parse_arguments(self.ARGUMENTS, {"num_envs": num_envs, **kwargs}, name)
        self.task = task = single.build_task(p, kwargs)
        self.params = p = dict(task.params)
        self.num_envs = n = p["num_envs"]
        self.max_episode_steps = p["max_episode_steps"]
        self.autoreset_mode = p["autoreset_mode"]
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.render_mode = None
        self.robot, self.limits, self.sampler = task.robot, task.limits, task.sampler
        self.observation_layout = task.observation_layout
        self.single_observation_space = task.observation_layout.space()
        self.single_action_space = agent_action_space()
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self.batch = make_batch(task, n, p["threads"])
        # one generator per copy, from entropy as gymnasium.Env.np_random until seeded
        self.copies = TaskCopies(task, self.batch, [seeding.np_random()[0] for _ in range(n)])
        self._done = np.zeros(n, dtype=bool)  # ended last step: reset at the next (NextStep)
        self._started = False

    np_randoms = property(lambda self: self.copies.rngs, doc="the copies' generators")
    episodes = property(lambda self: self.copies.episodes, doc="the copies' EpisodeConditions")
    steps = property(lambda self: self.copies.steps, doc="[B] steps of each copy's episode")
    t = property(lambda self: self.copies.t, doc="[B] time of each copy's episode [s]")
    channel = property(lambda self: self.copies.channel, doc="the copies' command channel")

    # --- reset -------------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        n, name = self.num_envs, self.name
        seeds: list[int | None]
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + b for b in range(n)]
        else:
            seeds = list(cast(Sequence[int | None], seed))
            if len(seeds) != n:
                raise ValueError(f"{name}: seeds passed as a list must number num_envs={n}, got {len(seeds)}")
        mask = np.ones(n, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = options["reset_mask"]
            if not (isinstance(mask, np.ndarray) and mask.shape == (n,) and mask.dtype == np.bool_):
                raise ValueError(f"{name}: options['reset_mask'] must be a bool array of shape ({n},), "
                                 f"got {mask!r}")
            if not mask.any():
                raise ValueError(f"{name}: options['reset_mask'] resets no copy")
        elif not self._started:
            self._started = True
        if not self._started:
            raise RuntimeError(f"{name}: reset with a reset_mask before a full reset(); call reset() first")
        ids = np.flatnonzero(mask)
        for b in ids:
            if seeds[b] is not None:
                self.copies.rngs[b], _ = seeding.np_random(seeds[b])
        self.copies.start(ids)
        self._done[ids] = False
        observations = self.copies.observations[:, 0].copy()
        infos: dict[str, Any] = {}
        self._reset_infos(infos, mask)
        return observations, infos

    def _reset_infos(self, infos: dict, mask: np.ndarray) -> None:
        conditions = np.full(self.num_envs, None, dtype=object)
        for b in np.flatnonzero(mask):
            conditions[b] = self.copies.episodes[b]
        _put(infos, "t", self.copies.t, mask)
        _put(infos, "conditions", conditions, mask)

    # --- step --------------------------------------------------------------------------
    def step(self, actions):
        n, name, copies = self.num_envs, self.name, self.copies
        if not self._started:
            raise RuntimeError(f"{name}: step() before reset(); call reset() first")
        actions = np.asarray(actions)
        if actions.dtype.kind not in "iuf":
            raise ValueError(f"{name}: actions must be real numbers (int or float), "
                             f"got {actions.dtype} values")
        if actions.shape != (n, 2):
            raise ValueError(f"{name}: actions must have shape (num_envs, 2) = ({n}, 2), got {actions.shape}")
        actions = actions.astype(float)
        if not np.isfinite(actions).all():
            bad = np.flatnonzero(~np.isfinite(actions).all(axis=1)).tolist()
            check_finite(actions[bad], f"{name}: copies {bad}")  # raises, naming the copies
        if self.autoreset_mode == AutoresetMode.DISABLED and self._done.any():
            raise RuntimeError(f"{name}: copies {np.flatnonzero(self._done).tolist()} ended; reset them "
                               "(reset(options={'reset_mask': ...})) before stepping "
                               "(autoreset_mode Disabled)")
        resetting = self._done.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(n, bool)
        stepping = ~resetting
        if resetting.any():  # NextStep: these copies' actions are ignored
            copies.start(np.flatnonzero(resetting))

        out = copies.step(actions[:, None, :], active=stepping)
        errors = out.diverged
        diverged = np.array([e is not None for e in errors]) & stepping
        observations = copies.observations[:, 0].copy()  # a diverged copy keeps its last good one
        rewards = np.where(stepping, out.reward, 0.0)
        terminated = out.terminated
        truncated = stepping & (copies.steps >= self.max_episode_steps)  # the TimeLimit's rule

        reasons = np.full(n, None, dtype=object)
        steps_at, times_at = np.zeros(n, dtype=np.int64), np.zeros(n)
        for b in np.flatnonzero(diverged):
            error = errors[b]
            assert error is not None
            reasons[b], steps_at[b], times_at[b] = error.reason, error.step, error.time
        failures = reported_failures(self.task, out.failures)
        step_info = {"t": copies.t, **{key: value[:, 0] for key, value in out.per_agent.items()},
                     "action_clipped": out.action_clipped[:, 0], "command_lost": out.command_lost[:, 0],
                     **{key: out.failures[key] for key in failures}, "diverged": reasons,
                     **{f"reward_{key}": value for key, value in out.parts.items()}}

        infos: dict[str, Any] = {}
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            final_obs = np.full(n, None, dtype=object)
            for b in np.flatnonzero(done):
                final_obs[b] = observations[b].copy()
            final_info: dict[str, Any] = {}
            self._step_infos(final_info, step_info, done, diverged, steps_at, times_at)
            _put(infos, "final_obs", final_obs, done)
            infos["final_info"], infos["_final_info"] = final_info, done.copy()
            copies.start(np.flatnonzero(done))
            observations[done] = copies.observations[done, 0]
            reported = stepping & ~done  # the others report their reset instead
            self._step_infos(infos, {**step_info, "t": copies.t}, reported, diverged, steps_at, times_at)
            self._reset_infos(infos, done)
            infos["t"], infos["_t"] = copies.t.copy(), np.ones(n, dtype=bool)
        else:
            self._step_infos(infos, step_info, stepping, diverged, steps_at, times_at)
            self._reset_infos(infos, resetting)
            if resetting.any():
                infos["t"], infos["_t"] = copies.t.copy(), np.ones(n, dtype=bool)
            self._done = done
        return observations, rewards, terminated, truncated, infos

    @staticmethod
    def _step_infos(infos, step_info, mask, diverged, steps_at, times_at) -> None:
        for key, values in step_info.items():
            _put(infos, key, values, mask)
        _put(infos, "diverged_step", steps_at, diverged & mask)
        _put(infos, "diverged_time", times_at, diverged & mask)

    def close_extras(self, **kwargs: Any) -> None:
        self.batch.close()
