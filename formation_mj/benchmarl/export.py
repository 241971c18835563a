"""A BenchMARL actor as a policy of this project, in the safe format (weights as tensors, no pickle).

BenchMARL's MAPPO and IPPO act through an MLP (one shared by the agents with
``share_policy_params``, the default) whose output is split into a location and a scale per
action, squashed by tanh (TorchRL's ``TanhNormal`` on [-1, 1]); its deterministic action is
tanh(location). `export_policy` copies that MLP's weights out of a live `Experiment` into the
safe format's ``TanhGaussianMlp`` (`formation_mj.rl.policy_files.save_tanh_mlp`) and writes a
``train_config.json`` beside it, so that the run folder loads anywhere a policy is taken —
``formation-mj evaluate RUN``, ``compare --policies RUN``, the side-by-side video — without
BenchMARL and without unpickling BenchMARL's checkpoints. `train` exports at the end of every
run.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from benchmarl.models.mlp import Mlp

from formation_mj.benchmarl.env import GROUP, FormationTorchEnv
from formation_mj.errors import ConfigError
from formation_mj.pipeline.output import written_aside
from formation_mj.rl.policy_files import ACTIVATIONS, save_tanh_mlp

CONFIG_FILE = "train_config.json"  # (formation_mj.rl.training's name for it; that module needs SB3)

__all__ = ["CONFIG_FILE", "actor_weights", "export_policy"]


def actor_weights(experiment) -> tuple[dict[str, torch.Tensor], list[int], str]:
    """The group's actor MLP of ``experiment`` as (``torch.nn.Sequential`` state dict,
    hidden sizes, activation name); `ConfigError` naming the field for an actor the safe
    format cannot hold (per-agent weights, another model than an MLP, layer norms)."""
    if not experiment.config.share_policy_params:
        raise ConfigError("experiment.share_policy_params", "the export holds one policy shared by the "
                                                            "agents; train with share_policy_params true")
    mlps = [m for m in experiment.policy.modules() if isinstance(m, Mlp)]
    if len(mlps) != 1:
        raise ConfigError("model", f"expected one MLP actor (BenchMARL's layers/mlp), found {len(mlps)}")
    model = experiment.model_config
    activation = model.activation_class.__name__
    if (model.layer_class is not torch.nn.Linear or model.norm_class is not None
            or activation not in ACTIVATIONS):
        raise ConfigError("model", f"the safe format holds Linear layers with {', '.join(ACTIVATIONS)} "
                                   f"and no norm; got {model.layer_class.__name__}, {activation}, "
                                   f"{model.norm_class}")
    prefix = "mlp.params."
    weights = {key[len(prefix):]: value.detach().cpu().clone()
               for key, value in mlps[0].state_dict().items()
               if key.startswith(prefix) and isinstance(value, torch.Tensor)}
    return weights, list(model.num_cells), activation


def export_policy(experiment, folder: str | Path, *, task: str, task_config: Mapping[str, Any],
                  algorithm: str, seed: int) -> list[Path]:
    """Write ``experiment``'s actor into ``folder``: ``policy.json``, ``policy_weights.pt``
    (the safe format) and ``train_config.json`` (``env_name``, ``env_kwargs`` — the task
    config without ``threads`` —, ``seed``, ``physics_timestep``, ``library``, ``algorithm``).
    Returns the paths written."""
    env = experiment.test_env
    while not isinstance(env, FormationTorchEnv):
        env = env.base_env
    venv = env.vector_env
    weights, arch, activation = actor_weights(experiment)
    env_kwargs = {k: v for k, v in task_config.items() if k != "threads"}
    config = {"env_name": task, "env_kwargs": env_kwargs, "seed": seed, "library": "benchmarl",
              "algorithm": algorithm, "group": GROUP,
              "physics_timestep": float(venv.task.sampler.fixed().physics.physics_timestep)}
    folder = Path(folder)
    paths = save_tanh_mlp(folder, weights, net_arch=arch, activation=activation,
                          observation_space=venv.single_observation_space,
                          action_space=venv.single_action_space, algorithm=algorithm, library="benchmarl",
                          config=config)
    with written_aside(folder / CONFIG_FILE) as partial:
        partial.write_text(json.dumps(config, indent=2, default=str) + "\n")
    return [*paths, folder / CONFIG_FILE]
