"""``follow_v0.vector_env``: B copies of the follow task stepped together.

`FollowVectorEnv` takes the keywords of `formation_mj.envs.follow_v0.parallel_env`
(controller set-ups, families, leader paths, camera, obstacles, presets …) plus
``num_envs`` and ``threads``, and returns arrays shaped ``[B, N, …]`` with the interface of
`formation_mj.envs.transport_vector.TransportVectorEnv`. The copies' episodes are
`formation_mj.envs.follow_task.FollowCopies` — what the parallel env runs with B = 1 — on a
batch of whole simulators (MuJoCo copies in C threads where the wheel-speed loop allows),
so copy b equals ``parallel_env(**kwargs)`` reset with seed ``seed + b`` and stepped with
copy b's actions, bit for bit, auto-resets included. The leader robots are scripted: only
the followers act.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np

from formation_mj.envs.follow_task import NAME, REWARD_TERMS, FollowCopies, FollowTask, make_batch
from formation_mj.envs.transport_vector import MAX_THREADS, batch_seeds, check_actions, check_count


class FollowVectorEnv:
    """B copies of ``follow_v0`` (N followers behind a scripted leader robot), stepped together.

    ``reset(seed=None, options=None) -> (observations, infos)`` and
    ``step(actions) -> (observations, rewards, terminations, truncations, infos)``: actions
    [B, N, 2] (each follower's (v, ω) as fractions of its limits; clipped; NaN/inf or another
    shape raise ``ValueError``), observations [B, N, obs] float32 (``parallel_env``'s layout),
    rewards [B, N] (the copy's team reward for each follower), terminations [B, N] (robots
    touching, a robot flipped, physics diverged) and truncations [B, N] (``max_cycles``).

    **Auto-reset, same step**, as `TransportVectorEnv`: a copy whose episode ended is reset
    inside ``step``; ``infos["final_observation"]`` [B, N, obs] holds its last observations
    where ``infos["_final_observation"]`` [B] is True.

    **infos** (dict of arrays, copy first): ``t`` [B] [s] (of the step, before any reset),
    ``place_error``, ``range_error``, ``action_clipped``, ``packet_lost`` [B, N],
    ``collision``, ``flipped`` [B], ``diverged`` [B] (object: None or what the simulator
    detected) with ``diverged_step`` [B] (-1 where none) and ``diverged_time`` [B] (NaN where
    none), ``reward_<part>`` [B] for every part of ``REWARD_TERMS``, and ``conditions``: the
    copies' current `EpisodeConditions`.

    **Seeds**: ``reset(seed=s)`` seeds copy b with ``s + b``; a list of B seeds seeds each
    copy; ``seed=None`` leaves the generators as they are.

    Args:
        num_envs: B, the number of copies (1-4096).
        threads: threads stepping the MuJoCo copies' physics (1-64).
        **kwargs: the keywords of ``follow_v0.parallel_env``.
    """

    metadata = {"name": f"{NAME}_vector", "autoreset_mode": "same_step"}

    def __init__(self, num_envs: int = 8, threads: int = 1, **kwargs: Any):
        from formation_mj.envs.common import parse_arguments
        from formation_mj.envs.follow_v0 import ARGUMENTS, configure

        self.num_envs = check_count(f"{NAME}.num_envs", num_envs, 4096)
        self.threads = check_count(f"{NAME}.threads", threads, MAX_THREADS)
        self.params = parse_arguments(ARGUMENTS, configure(kwargs), NAME)
        self.task = task = FollowTask(self.params)
        self.possible_agents = list(task.possible_agents)
        self.n_agents = len(self.possible_agents)
        self.observation_layout, self.state_layout = task.observation_layout, task.state_layout
        self.single_observation_space = self.observation_layout.space()
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        shape = (self.num_envs, self.n_agents)
        layout = self.observation_layout
        self.observation_space = gymnasium.spaces.Box(
            np.broadcast_to(layout.low, shape + (layout.size,)),
            np.broadcast_to(layout.high, shape + (layout.size,)), dtype=np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=shape + (2,), dtype=np.float32)
        self.batch = make_batch(task, self.num_envs, self.threads)
        self.copies = FollowCopies(task, self.batch, [np.random.default_rng() for _ in range(self.num_envs)])
        self._ready = False
        self.render_mode = None  # (SB3 asks every vector env for one)

    @property
    def np_randoms(self) -> list[np.random.Generator]:
        return self.copies.rngs

    @property
    def episodes(self):
        return self.copies.episodes

    # --- API ---------------------------------------------------------------------------
    def reset(self, seed: int | Sequence[int] | None = None, options: dict | None = None):
        seeds = batch_seeds(seed, self.num_envs, NAME)
        if seeds is not None:
            self.copies.rngs = [np.random.default_rng(s) for s in seeds]
        self.copies.start(range(self.num_envs))
        self._ready = True
        return self.copies.observations.copy(), {"t": np.zeros(self.num_envs),
                                                 "conditions": list(self.copies.episodes)}

    def step(self, actions):
        if not self._ready:
            raise RuntimeError(f"{NAME}: step() before reset(); call reset() first")
        copies = self.copies
        out = copies.step(check_actions(actions, self.num_envs, self.n_agents, NAME))
        t = copies.t.copy()
        obs = copies.observations.copy()
        infos = self._infos(t, out)
        done = out.terminated | out.truncated
        infos["_final_observation"] = done
        infos["final_observation"] = np.where(done[:, None, None], obs, 0.0).astype(np.float32)
        if done.any():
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
            raise RuntimeError(f"{NAME}: state() before reset(); call reset() first")
        return np.stack([self.copies.state(b) for b in range(self.num_envs)])

    def close(self) -> None:
        self.batch.close()

    # --- internals ---------------------------------------------------------------------
    @staticmethod
    def _infos(t, out) -> dict[str, Any]:
        diverged = out.diverged
        infos: dict[str, Any] = {
            "t": t.astype(float), "place_error": out.place_error, "range_error": out.range_error,
            "action_clipped": out.action_clipped, "packet_lost": out.packet_lost,
            "collision": out.collided, "flipped": out.flipped,
            "diverged": np.array([None if d is None else d.reason for d in diverged], dtype=object),
            "diverged_step": np.array([-1 if d is None else d.step for d in diverged]),
            "diverged_time": np.array([np.nan if d is None else d.time for d in diverged]),
        }
        for name, _ in REWARD_TERMS:
            infos[f"reward_{name}"] = out.parts[name]
        return infos
