"""The BenchMARL task family ``formation_mj``: `FormationTask.TRANSPORT` and `FormationTask.FOLLOW`.

BenchMARL describes an environment by a `benchmarl.environments.Task` enum (one member per
task) and a `benchmarl.environments.TaskClass` that builds its TorchRL env and tells the
algorithms its specs. Here the env is `formation_mj.benchmarl.env.FormationTorchEnv`: the
project's vector env (B copies, C physics threads), one group ``"agents"``, the per-agent
observation, the global ``state`` (MAPPO's centralized critic reads it; IPPO does not), the
action Box(-1, 1, (2,)) per agent, and the reward parts as the group's ``info``.

A task's config is a flat dict: ``threads`` (physics threads) and the env's own keywords,
passed through unchanged — ``preset``, ``conditions``, ``randomize``, rewards, effects: the env
checks them, so this module names none of them and follows the env when they change. The
defaults are ``conf/<task>.yaml`` beside this file (`FormationTask.get_from_yaml`). A config
that names an unknown keyword raises `ConfigError` naming it when the task is made.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml
from benchmarl.environments import Task, TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase

from formation_mj.benchmarl.env import GROUP, VECTOR_ENVS, FormationTorchEnv
from formation_mj.envs.common import parse_arguments
from formation_mj.envs.core import check_count
from formation_mj.errors import ConfigError

CONF = Path(__file__).resolve().parent / "conf"
ENV_NAME = "formation_mj"

__all__ = ["CONF", "ENV_NAME", "FormationTask", "FormationTaskClass", "check_task_config"]


def _base(env: EnvBase) -> FormationTorchEnv:
    """The `FormationTorchEnv` under BenchMARL's transforms."""
    while not isinstance(env, FormationTorchEnv):
        inner = getattr(env, "base_env", None)
        if inner is None:
            raise TypeError(f"not a formation_mj env: {type(env).__name__}")
        env = inner
    return env


def check_task_config(task: str, config: Mapping[str, Any]) -> dict[str, Any]:
    """``config`` checked against the task's keywords (``threads`` and the env's): an unknown
    keyword or a bad value raises `ConfigError` naming it (``<env>.<keyword>``). Returns a copy."""
    if task not in VECTOR_ENVS:
        raise ConfigError("task", f"unknown formation_mj task {task!r}; allowed: {', '.join(VECTOR_ENVS)}")
    if not isinstance(config, Mapping):
        raise ConfigError(f"{ENV_NAME}/{task}", f"expected a table of keywords, got {config!r}")
    checked = copy.deepcopy(dict(config))
    single = VECTOR_ENVS[task].SINGLE
    for key in ("group_map", "groups"):
        if key in checked:
            raise ConfigError(f"{single.NAME}.{key}", f"the task has one group, {GROUP!r}, of every agent "
                                                      f"the env has ({single.NAME}'s possible_agents); its "
                                                      "group layout is not configurable")
    check_count(f"{single.NAME}.threads", checked.get("threads", 1), 64)
    env_kwargs = {k: v for k, v in checked.items() if k != "threads"}
    parse_arguments(single.ARGUMENTS, single.configure(env_kwargs), single.NAME)
    return checked


class FormationTaskClass(TaskClass):
    """A formation task with its config (BenchMARL's `TaskClass`): builds `FormationTorchEnv`
    and hands BenchMARL its group, specs and episode length."""

    def __init__(self, name: str, config: dict[str, Any] | None):
        super().__init__(name, check_task_config(name.lower(), config or {}))

    @property
    def task(self) -> str:
        """``"transport"`` or ``"follow"``."""
        return self.name.lower()

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ConfigError("algorithm", f"{ENV_NAME}/{self.task} has continuous actions only "
                                           "(Box(-1, 1, (2,)) per agent); choose an algorithm for them")
        config = copy.deepcopy(self.config)
        threads = config.pop("threads", 1)
        task = self.task
        return lambda: FormationTorchEnv(task, num_envs=num_envs, threads=threads, seed=seed, device=device,
                                         env_kwargs=config)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return _base(env).max_steps

    def has_render(self, env: EnvBase) -> bool:
        return False  # videos: formation-mj's own side-by-side and rendering, not BenchMARL's callback

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return _base(env).group_map

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        del spec[(GROUP, "info")]
        del spec["state"]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched.clone()
        del spec[(GROUP, "observation")]
        del spec["state"]
        return spec

    def state_spec(self, env: EnvBase) -> Composite | None:
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return ENV_NAME


class FormationTask(Task):
    """The formation_mj tasks for BenchMARL (``FormationTask.TRANSPORT.get_from_yaml()``, or
    ``.get_task(config)`` with a config of your own)."""

    TRANSPORT = None
    FOLLOW = None

    @staticmethod
    def associated_class():
        return FormationTaskClass

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        """The task with the config of ``path`` (default: ``conf/<task>.yaml`` of this package)."""
        source = Path(path) if path is not None else CONF / f"{self.name.lower()}.yaml"
        config = yaml.safe_load(source.read_text()) or {}
        try:
            return self.get_task(config=config)
        except ConfigError as error:
            raise error.with_source(str(source)) from None
