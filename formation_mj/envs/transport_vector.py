"""``transport_v0.vector_env``: B copies of the transport task stepped together.

`TransportVectorEnv` takes the keywords of `formation_mj.envs.transport_v0.parallel_env`
(scenario, presets, randomization, reward weights …) plus ``num_envs`` and ``threads``, and
returns arrays shaped ``[B, N, …]``. The physics of the copies runs through one batched
simulator (`formation_mj.physics.batched`): MuJoCo copies in C threads
(`ThreadedMujocoBatch`), the kinematic twin over B × N robots in numpy
(`BatchedKinematicSimulator`), or, under the discrete wheel-speed loop, one copy after the
other (`SimulatorBatch`). Observations, rewards and episode ends are computed across the
batch by the task functions of `formation_mj.envs.transport_v0` — the very functions the
parallel env calls with B = 1 — so copy b equals ``parallel_env(**kwargs)`` reset with seed
``seed + b`` and stepped with copy b's actions, bit for bit, auto-resets included.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np

from formation_mj.envs.common import (
    BatchedCommandChannel,
    action_change,
    check_finite,
    clip_unit,
    drawn_energy,
)
from formation_mj.envs.core import MAX_THREADS, batch_seeds, check_actions, check_count
from formation_mj.envs.transport_task import (
    NAME,
    REWARD_TERMS,
    TransportTask,
    box_offsets,
    finish_observations,
    global_state,
    observe,
    read_snapshot,
    score,
    start_poses,
)
from formation_mj.physics.batched import BatchedSimulator, SimulatorBatch


def make_batch(task: TransportTask, num_envs: int, threads: int) -> BatchedSimulator:
    """The batched simulator of ``num_envs`` worlds of ``task``."""
    sims = [task.build_simulator() for _ in range(num_envs)]
    backend = task.params["backend"]
    if backend == "kinematic":
        from formation_mj.physics.batched_kinematic import BatchedKinematicSimulator

        first = sims[0]
        return BatchedKinematicSimulator(first.placements, first.control_dt, num_envs,
                                         conditions=first.conditions)
    if all(getattr(sim, "single_call", False) for sim in sims):
        from formation_mj.physics.batched_mujoco import ThreadedMujocoBatch

        return ThreadedMujocoBatch(sims, threads=threads)
    return SimulatorBatch(sims)


class TransportVectorEnv:
    """B copies of ``transport_v0`` (N robots carrying a box), stepped together.

    ``reset(seed=None, options=None) -> (observations, infos)`` and
    ``step(actions) -> (observations, rewards, terminations, truncations, infos)``, where

    ===============  ================  ==========================================================
    name             shape, dtype      meaning
    ===============  ================  ==========================================================
    actions          [B, N, 2]         each robot's (v, ω) as fractions of its limits (as in
                                       ``parallel_env``); clipped to [-1, 1]; NaN/inf or another
                                       shape raise ``ValueError``
    observations     [B, N, obs], f32  robot i of copy b, ``parallel_env``'s observation layout
    rewards          [B, N], f64       the team reward of the copy, for each of its robots
    terminations     [B, N], bool      box dropped, robots touching, a robot flipped, physics
                                       diverged (all robots of a copy together)
    truncations      [B, N], bool      ``max_cycles`` reached (never a termination)
    ===============  ================  ==========================================================

    **Auto-reset, same step**: a copy whose episode ended is reset inside ``step``; the
    observations returned for it are the first of its next episode, and
    ``infos["final_observation"]`` [B, N, obs] holds the last ones of the episode that ended,
    for the copies where ``infos["_final_observation"]`` [B] is True (Gymnasium's
    ``AutoresetMode.SAME_STEP`` convention; what stable-baselines3 needs for bootstrapping a
    truncated episode). A reset copy draws its next episode's conditions and start from its
    own generator, as ``parallel_env.reset()`` without a seed would.

    **infos** (dict of arrays, copy first): ``t`` [B] [s] (of the step, before any reset),
    ``place_error`` [B, N] [m], ``action_clipped`` [B, N], ``packet_lost`` [B, N],
    ``payload_dropped``, ``collision``, ``flipped`` [B] bool, ``diverged`` [B] (object: None
    or what the simulator detected) with ``diverged_step`` [B] (-1 where none) and
    ``diverged_time`` [B] (NaN where none), ``reward_<part>`` [B] for every part of
    ``REWARD_TERMS``, ``final_observation``/``_final_observation`` as above, and
    ``conditions``: the B copies' current `EpisodeConditions` (after any reset).

    **Seeds**: ``reset(seed=s)`` seeds copy b with ``s + b``; a list of B seeds seeds each
    copy; ``seed=None`` leaves the generators as they are (fresh entropy on the first reset).

    Args:
        num_envs: B, the number of copies (1-4096).
        threads: threads stepping the MuJoCo copies' physics (1-64; ignored by the kinematic
            backend and the discrete wheel-speed loop).
        **kwargs: the keywords of ``transport_v0.parallel_env``.
    """

    metadata = {"name": f"{NAME}_vector", "autoreset_mode": "same_step"}

    def __init__(self, num_envs: int = 8, threads: int = 1, **kwargs: Any):
        self.num_envs = check_count(f"{NAME}.num_envs", num_envs, 4096)
        self.threads = check_count(f"{NAME}.threads", threads, MAX_THREADS)
        self.task = task = TransportTask(kwargs)
        self.params = task.params
        self.possible_agents = list(task.possible_agents)
        self.n_agents = len(self.possible_agents)
        self.observation_layout, self.state_layout = task.observation_layout, task.state_layout
        self.single_observation_space = self.observation_layout.space()
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        shape = (self.num_envs, self.n_agents)
        layout = self.observation_layout
        self.observation_space = gymnasium.spaces.Box(
            np.broadcast_to(layout.low, shape + (layout.size,)),
            np.broadcast_to(layout.high, shape + (layout.size,)),
            dtype=np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=shape + (2,), dtype=np.float32)
        self.batch = make_batch(task, self.num_envs, self.threads)
        self.channel = BatchedCommandChannel(self.num_envs, self.n_agents)
        self.np_randoms = [np.random.default_rng() for _ in range(self.num_envs)]
        self.episodes = [task.sampler.fixed()] * self.num_envs
        self._noise = np.zeros(self.num_envs)
        self._steps = np.zeros(self.num_envs, dtype=int)
        self._ready = False
        self.render_mode = None  # (SB3 asks every vector env for one)

    # --- API ---------------------------------------------------------------------------
    def reset(self, seed: int | Sequence[int] | None = None, options: dict | None = None):
        seeds = batch_seeds(seed, self.num_envs, NAME)
        if seeds is not None:
            self.np_randoms = [np.random.default_rng(s) for s in seeds]
        self.now = None
        self._box_start_height = None
        self._start(np.arange(self.num_envs))
        self._ready = True
        obs = self._observe(np.ones(self.num_envs, dtype=bool))
        self._last_obs = obs
        return obs.copy(), {"t": np.zeros(self.num_envs), "conditions": list(self.episodes)}

    def step(self, actions):
        if not self._ready:
            raise RuntimeError(f"{NAME}: step() before reset(); call reset() first")
        raw = check_actions(actions, self.num_envs, self.n_agents, NAME)
        check_finite(raw, NAME)
        clipped, n_clipped = clip_unit(raw)
        executed, lost = self.channel.send(clipped * self.task.limits)
        diverged = self.batch.step(executed, "unicycle")
        self._steps += 1
        t = self._steps * self.params["control_dt"]
        sound = np.array([d is None for d in diverged])
        previous = self.now
        fresh = self._read(t)
        self.now = fresh if sound.all() else fresh.where(sound, previous)
        obs = self._observe(sound)
        if not sound.all():  # a diverged copy's state means nothing: its last observations stand in
            obs[~sound] = self._last_obs[~sound]
        contacts = self.batch.robot_contacts() & sound[:, None]
        tilts = np.where(sound[:, None], self.batch.robot_tilts(), 0.0)
        torque_scale = np.array([episode.physics.torque_scale for episode in self.episodes])
        energy = drawn_energy(self.task.robot.motor, self.batch.motor_voltages(), self.batch.wheel_speeds(),
                              torque_scale, self.params["control_dt"])
        energy[~sound] = 0.0
        rate = action_change(clipped, self._previous_actions)
        self._previous_actions = clipped
        outcome = score(self.now, clipped, self._slip_anchor, self._box_start_height, sound, contacts,
                        tilts, self.params, energy, rate)
        self._slip_anchor = outcome.box_offset
        terminated = outcome.dropped | outcome.collided | outcome.flipped | ~sound
        truncated = ~terminated & (self._steps >= self.params["max_cycles"])
        infos = self._infos(t, outcome, n_clipped, lost, diverged)
        done = terminated | truncated
        infos["_final_observation"] = done
        infos["final_observation"] = np.where(done[:, None, None], obs, 0.0).astype(np.float32)
        if done.any():
            ended = np.flatnonzero(done)
            self._start(ended)
            obs[ended] = self._observe(done)[ended]
        infos["conditions"] = list(self.episodes)
        self._last_obs = obs
        shape = (self.num_envs, self.n_agents)
        rewards = np.broadcast_to(outcome.reward[:, None], shape).copy()
        return (obs.copy(), rewards, np.broadcast_to(terminated[:, None], shape).copy(),
                np.broadcast_to(truncated[:, None], shape).copy(), infos)

    def state(self) -> np.ndarray:
        """[B, state] the global state of every copy (``parallel_env.state()``'s layout)."""
        if not self._ready:
            raise RuntimeError(f"{NAME}: state() before reset(); call reset() first")
        return global_state(self.now, self.state_layout)

    def close(self) -> None:
        self.batch.close()

    # --- internals ---------------------------------------------------------------------
    def _start(self, env_ids: np.ndarray) -> None:
        """Copies ``env_ids`` begin an episode: conditions and start drawn from each copy's
        generator in ``parallel_env.reset``'s order, robots placed, channel and clock reset."""
        p, task = self.params, self.task
        poses = np.empty((len(env_ids), self.n_agents, 3))
        for k, b in enumerate(env_ids):
            rng = self.np_randoms[b]
            episode = task.sampler.sample(rng)
            self.batch.apply_conditions(b, episode.physics)
            self.episodes[b] = episode
            self._noise[b] = episode.sensor_noise
            poses[k] = start_poses(task.reference, task.formation, p["start_lag"], p["start_noise"], rng)
            self.channel.reset(b, episode.action_delay, episode.packet_loss, rng)
        self.batch.reset(env_ids, poses)
        self._steps[env_ids] = 0
        if self.now is None:
            self._previous_actions = np.zeros((self.num_envs, self.n_agents, 2))
        self._previous_actions[env_ids] = 0.0
        started = self._read(self._steps * p["control_dt"])
        if self.now is None:
            self.now = started
            self._slip_anchor = np.zeros((self.num_envs, 2))
            if self.batch.payload_poses() is not None:
                self._box_start_height = started.box[:, 2].copy()
        else:
            mask = np.zeros(self.num_envs, dtype=bool)
            mask[env_ids] = True
            self.now = started.where(mask, self.now)
            if self._box_start_height is not None:
                self._box_start_height[env_ids] = started.box[env_ids, 2]
        self._slip_anchor[env_ids] = box_offsets(self.now)[env_ids]

    def _read(self, t: np.ndarray):
        batch, task = self.batch, self.task
        return read_snapshot(np.asarray(t, dtype=float), batch.robot_poses(), batch.body_velocities(),
                             batch.payload_poses(), batch.payload_tilts(), task.reference, task.formation)

    def _observe(self, drawing: np.ndarray) -> np.ndarray:
        """Observations of ``self.now`` for every copy, with sensor noise drawn only for the
        copies ``drawing`` (bool [B]); the other rows are for the caller to discard."""
        obs = observe(self.now, self.observation_layout, self.task.k)
        return finish_observations(obs, np.where(drawing, self._noise, 0.0), self.np_randoms,
                                   self.observation_layout)

    def _infos(self, t, outcome, n_clipped, lost, diverged) -> dict[str, Any]:
        infos: dict[str, Any] = {
            "t": t.astype(float), "place_error": outcome.place_error, "action_clipped": n_clipped,
            "packet_lost": lost, "payload_dropped": outcome.dropped, "collision": outcome.collided,
            "flipped": outcome.flipped,
            "diverged": np.array([None if d is None else d.reason for d in diverged], dtype=object),
            "diverged_step": np.array([-1 if d is None else d.step for d in diverged]),
            "diverged_time": np.array([np.nan if d is None else d.time for d in diverged]),
        }
        for name, _ in REWARD_TERMS:
            infos[f"reward_{name}"] = outcome.parts[name]
        return infos
