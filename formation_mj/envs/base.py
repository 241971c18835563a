"""The PettingZoo base every multi-robot task's parallel env stands on, and its entry points.

`PettingZooEnvBase` owns what a PettingZoo env of this package does the same way whatever
the task: the ``metadata`` (from ``NAME``), the cached spaces (one object per env, the same
for every agent and call, as PettingZoo asks), the global ``state_space``, the check that
turns an action dict into rows in ``possible_agents`` order (`_action_rows`), the copies of
the observations an env hands out (`_agent_rows`), and — from `FormationEnvBase` — the refusal of
calls before reset, divergence handling and copying by pickle. `entry_points` makes a task
module's ``parallel_env``, ``raw_env`` and ``env`` (PettingZoo's conventions; the module
functions are what the registry in `formation_mj.envs` points at).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils import OrderEnforcingWrapper
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from formation_mj.envs.common import RENDER_MODES, FormationEnvBase, ObservationLayout, action_array

__all__ = ["PettingZooEnvBase", "agent_action_space", "entry_points"]


def agent_action_space() -> gymnasium.spaces.Box:
    """Every robot's action: (v, ω) (or wheel speeds) as fractions of its limits."""
    return gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


class PettingZooEnvBase(FormationEnvBase, ParallelEnv):
    """A PettingZoo ``ParallelEnv`` of one of this package's tasks. A subclass sets ``NAME``
    and ``ARGUMENTS`` (its ``metadata`` follows from ``NAME``), calls `_set_spaces` with its
    layouts in ``__init__`` and sets ``possible_agents``; the rest is `FormationEnvBase`'s
    contract."""

    metadata: dict[str, Any] = {"name": "", "render_modes": RENDER_MODES, "render_fps": 10,
                                "is_parallelizable": True}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "metadata" not in cls.__dict__ and cls.NAME:
            cls.metadata = {"name": cls.NAME, "render_modes": RENDER_MODES, "render_fps": 10,
                            "is_parallelizable": True}

    def _set_spaces(self, observation_layout: ObservationLayout, state_layout: ObservationLayout) -> None:
        """The layouts and the spaces built from them, once per env."""
        self.observation_layout, self.state_layout = observation_layout, state_layout
        self._observation_space = observation_layout.space()
        self._action_space = agent_action_space()
        self.state_space = state_layout.space()

    # One space object per env, the same for every agent and every call (PettingZoo asks for
    # cached spaces). Not functools.lru_cache on the methods: its cache would keep every env
    # ever made alive, MuJoCo model and data included.
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._observation_space

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._action_space

    def _action_rows(self, actions: Mapping[str, Any]) -> np.ndarray:
        """[N, 2] actions in ``possible_agents`` order; an action for an agent that is not
        in the episode, a missing one or a malformed one raises ``ValueError``."""
        rows = self._action_rows_fast(actions)
        if rows is not None:
            return rows
        name = self.NAME
        if not isinstance(actions, Mapping):
            raise ValueError(f"{name}: actions must be a dict agent -> action, got {type(actions).__name__}")
        unknown = [a for a in actions if a not in self.agents]
        if unknown:
            raise ValueError(f"{name}: action for unknown agent {', '.join(map(repr, unknown))}; "
                             f"agents: {', '.join(self.agents)}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"{name}: no action for {', '.join(missing)}")
        return np.stack([action_array(actions[a], f"{name}: action of {a}") for a in self.possible_agents])

    def _action_rows_fast(self, actions: Any) -> np.ndarray | None:
        """The common case of `_action_rows` in a few checks: a dict with exactly every
        agent's action, each a real numpy array of shape (2,), all agents in the episode.
        None for anything else (the full checks then run, and raise where they should)."""
        agents = self.possible_agents
        if type(actions) is not dict or len(actions) != len(agents) or len(self.agents) != len(agents):
            return None
        values = []
        for agent in agents:
            value = actions.get(agent)
            if type(value) is not np.ndarray or value.shape != (2,) or value.dtype.kind not in "iuf":
                return None
            values.append(value)
        return np.array(values, dtype=float)  # what np.stack of each as float gives

    def _agent_rows(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Rows [N, …] as agent -> row, the rows views of one copy of ``rows`` (one copy for
        all agents instead of one per agent; each agent's row is still the caller's own)."""
        return dict(zip(self.possible_agents, rows.copy()))


def entry_points(make: Callable[..., ParallelEnv], module: str) -> tuple[Callable, Callable, Callable]:
    """``(parallel_env, raw_env, env)`` of a task whose parallel env ``make(**kwargs)``
    builds: the native parallel form, the AEC form without and with PettingZoo's
    order-enforcing wrapper. ``module`` is the task module's ``__name__``: the functions
    pickle by reference to it (assign them to those three names there)."""

    def parallel_env(**kwargs: Any):
        """The native parallel environment."""
        return make(**kwargs)

    def raw_env(**kwargs: Any):
        """AEC form without the order-enforcing wrapper."""
        return parallel_to_aec_wrapper(parallel_env(**kwargs))

    def env(**kwargs: Any):
        """AEC form, order enforced (PettingZoo's usual ``env()``)."""
        return OrderEnforcingWrapper(raw_env(**kwargs))

    for function in (parallel_env, raw_env, env):
        function.__module__ = module
        function.__qualname__ = function.__name__
    return parallel_env, raw_env, env
