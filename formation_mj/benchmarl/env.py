"""A task's vector env as a batched TorchRL `EnvBase` (what BenchMARL and TorchRL collect from).

`FormationTorchEnv` wraps `formation_mj.envs.core.TaskVectorEnv` (``transport_v0`` or
``follow_v0``'s ``vector_env``: B copies in C physics threads) without a PettingZoo env per
copy: ``batch_size`` is [B], one agent group ``"agents"`` holding the N robots the task's
agents drive, stacked in ``possible_agents`` order. Its keys (shapes with the batch first):

=====================================  ============  ==================================================
key                                    shape, dtype  meaning
=====================================  ============  ==================================================
``("agents", "observation")``          [B, N, obs]   the env's per-agent observation (own frame)
``"state"``                            [B, state]    the env's global ``state()`` (world frame), what
                                                     MAPPO's centralized critic reads
``("agents", "action")``               [B, N, 2]     (v, ω) as fractions of the robot's limits, in [-1, 1]
``("agents", "reward")``               [B, N, 1]     the team reward (the same for every agent)
``("agents", "info", "reward_<part>")``  [B, N]      each part of the reward (``task.reward_terms``)
``"done"``, ``"terminated"``,          [B, 1], bool  a failure ends a copy's episode (terminated); the
``"truncated"``                                      time limit ``max_cycles`` truncates it
=====================================  ============  ==================================================

The vector env resets a copy inside the step in which its episode ended; TorchRL instead
wants the last observation of the episode from ``step`` and the first of the next from
``reset`` (with ``"_reset"`` naming the copies). So ``step`` returns the vector env's
``final_observation`` and ``final_state`` for the ended copies, and a partial ``reset``
returns the already started next episode of those copies — no copy is reset twice and
none loses its last step. A partial reset of a copy whose episode had not ended starts a
new episode for it. Observations and the state are `Unbounded`: sensor noise is added after
the layouts' clipping, so their ranges are not bounds.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from formation_mj.envs import follow_v0, transport_v0
from formation_mj.envs.core import TaskVectorEnv
from formation_mj.errors import ConfigError

GROUP = "agents"
# the project's vector envs a task name builds (each one's SINGLE is its PettingZoo env)
VECTOR_ENVS: dict[str, type[TaskVectorEnv]] = {"transport": transport_v0.TransportVectorEnv,
                                               "follow": follow_v0.FollowVectorEnv}

__all__ = ["GROUP", "VECTOR_ENVS", "FormationTorchEnv"]


class FormationTorchEnv(EnvBase):
    """B copies of a formation task as one batched TorchRL env (keys in the module docstring).

    Args:
        task: ``"transport"`` or ``"follow"`` (`VECTOR_ENVS`).
        num_envs: B, the number of copies.
        threads: C threads stepping the MuJoCo copies' physics.
        seed: the first full reset seeds copy b with ``seed + b`` (the vector env's rule);
            None: fresh entropy. `set_seed` replaces it for the next full reset.
        device: where the tensors live (the physics runs on the CPU either way).
        env_kwargs: the task's keywords (``parallel_env``'s: ``preset``, ``conditions``,
            ``randomize``, ``max_cycles``, rewards …), passed through unchanged and checked by
            the env (an unknown one raises `ConfigError` naming it).
    """

    def __init__(self, task: str, num_envs: int = 8, threads: int = 1, seed: int | None = None,
                 device: Any = "cpu", env_kwargs: Mapping[str, Any] | None = None):
        if task not in VECTOR_ENVS:
            raise ConfigError("task", f"unknown task {task!r}; allowed: {', '.join(VECTOR_ENVS)}")
        self.task_name = task
        kwargs = dict(env_kwargs or {})
        self.vector_env = venv = VECTOR_ENVS[task](num_envs=num_envs, threads=threads, **kwargs)
        super().__init__(device=device, batch_size=torch.Size([venv.num_envs]))
        self.agent_names = list(venv.possible_agents)
        self.n_agents = venv.n_agents
        self.max_steps = int(venv.params["max_cycles"])
        self.reward_parts = [name for name, _ in venv.task.reward_terms]
        self._seed = seed
        self._started = False
        self._ended = np.zeros(venv.num_envs, dtype=bool)  # copies whose episode ended in the last step
        self._make_specs()

    @property
    def group_map(self) -> dict[str, list[str]]:
        """One group, ``"agents"``, of the task's agents (``possible_agents`` order)."""
        return {GROUP: list(self.agent_names)}

    def _make_specs(self) -> None:
        venv = self.vector_env
        b, n = venv.num_envs, venv.n_agents
        obs_size, state_size = venv.observation_layout.size, venv.state_layout.size
        agents = (b, n)
        info = Composite({f"reward_{part}": Unbounded(shape=agents, dtype=torch.float32)
                          for part in self.reward_parts}, shape=agents)
        self.observation_spec = Composite({
            GROUP: Composite({"observation": Unbounded(shape=(b, n, obs_size), dtype=torch.float32),
                              "info": info}, shape=agents),
            "state": Unbounded(shape=(b, state_size), dtype=torch.float32)}, shape=(b,))
        self.action_spec = Composite({GROUP: Composite(
            {"action": Bounded(-1.0, 1.0, shape=(b, n, 2), dtype=torch.float32)}, shape=agents)}, shape=(b,))
        self.reward_spec = Composite({GROUP: Composite(
            {"reward": Unbounded(shape=(b, n, 1), dtype=torch.float32)}, shape=agents)}, shape=(b,))
        flag = Categorical(2, shape=(b, 1), dtype=torch.bool)
        self.done_spec = Composite({"done": flag, "terminated": flag.clone(), "truncated": flag.clone()},
                                   shape=(b,))

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(array, dtype=np.float32), device=self.device)

    def _flags(self, terminated: np.ndarray, truncated: np.ndarray) -> dict[str, torch.Tensor]:
        term = torch.as_tensor(terminated.reshape(-1, 1), device=self.device)
        trunc = torch.as_tensor(truncated.reshape(-1, 1), device=self.device)
        return {"done": term | trunc, "terminated": term, "truncated": trunc}

    def _out(self, obs: np.ndarray, state: np.ndarray, info: dict[str, np.ndarray]) -> dict[str, Any]:
        b, n = self.batch_size[0], self.n_agents
        parts = TensorDict({key: self._tensor(value) for key, value in info.items()}, batch_size=(b, n),
                           device=self.device)
        group = TensorDict({"observation": self._tensor(obs), "info": parts}, batch_size=(b, n),
                           device=self.device)
        return {GROUP: group, "state": self._tensor(state)}

    def _zero_info(self) -> dict[str, np.ndarray]:
        shape = (self.batch_size[0], self.n_agents)
        return {f"reward_{part}": np.zeros(shape, dtype=np.float32) for part in self.reward_parts}

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        venv = self.vector_env
        b = venv.num_envs
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None or not self._started:
            venv.reset(seed=self._seed)
            self._seed = None  # later full resets go on with the copies' generators
            self._started = True
            self._ended = np.zeros(b, dtype=bool)
        else:
            wanted = mask.reshape(b).cpu().numpy()
            # copies whose episode ended in the last step have started their next one already
            fresh = np.flatnonzero(wanted & ~self._ended)
            if fresh.size:
                venv.copies.start(fresh)
            self._ended = self._ended & ~wanted
        none = np.zeros(b, dtype=bool)
        out = self._out(venv.copies.observations, venv.state(), self._zero_info())
        return TensorDict({**out, **self._flags(none, none)}, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        venv = self.vector_env
        actions = tensordict.get((GROUP, "action")).detach().cpu().numpy()
        obs, rewards, terms, truncs, info = venv.step(actions)
        terminated, truncated = terms[:, 0], truncs[:, 0]
        ended = terminated | truncated
        state = venv.state()
        if ended.any():
            obs = np.where(ended[:, None, None], info["final_observation"], obs)
            state = np.where(ended[:, None], info["final_state"], state)
        self._ended = ended
        n = self.n_agents
        parts = {f"reward_{part}": np.repeat(np.asarray(info[f"reward_{part}"])[:, None], n, axis=1)
                 for part in self.reward_parts}
        out = self._out(obs, state, parts)
        out[GROUP].set("reward", self._tensor(rewards[:, :, None]))
        return TensorDict({**out, **self._flags(terminated, truncated)}, batch_size=self.batch_size,
                          device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        self._seed = seed
        self._started = False  # the next reset is a full one, with this seed

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.vector_env.close()
        super().close(raise_if_closed=raise_if_closed)
