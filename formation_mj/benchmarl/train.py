"""MAPPO and IPPO on the formation tasks through BenchMARL's `Experiment` (``formation-mj train
--library benchmarl``).

`make_experiment` builds one BenchMARL experiment — a `FormationTask` with its config, an
algorithm (`ALGORITHMS`), MLP actor and critic from BenchMARL's yaml defaults, an
`ExperimentConfig` with this project's defaults (`PROJECT_DEFAULTS`: CSV logs, marl-eval JSON,
a checkpoint at the end, no wandb, no rendering) under the caller's overrides — and `train`
runs it into a run folder:

    OUT/benchmarl_run.json                  what ran: task, its config, algorithm, seed, the
                                            experiment folder (written before the run, so a
                                            resume can refuse a checkpoint of another task)
    OUT/policy.json, policy_weights.pt,     the trained actor in the safe format with its task
    OUT/train_config.json                   (`formation_mj.benchmarl.export`): what
                                            ``evaluate`` and ``compare`` load
    OUT/<experiment>/<experiment>.json      marl-eval JSON (BenchMARL's ``create_json``)
    OUT/<experiment>/<experiment>/scalars/  CSV logs, one file per scalar
    OUT/<experiment>/checkpoints/*.pt       BenchMARL checkpoints (``--resume`` continues one)

BenchMARL's checkpoints and its ``config.pkl`` are pickles (loading them runs code from the
file); ``benchmarl_run.json`` is plain JSON.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from benchmarl.algorithms import IppoConfig, MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig

from formation_mj.benchmarl.env import VECTOR_ENVS
from formation_mj.benchmarl.export import export_policy
from formation_mj.benchmarl.task import FormationTask
from formation_mj.errors import ConfigError

ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig}
RUN_FILE = "benchmarl_run.json"
# this project's choices over BenchMARL's base_experiment.yaml
PROJECT_DEFAULTS: dict[str, Any] = {"loggers": ["csv"], "create_json": True, "render": False,
                                    "checkpoint_at_end": True, "sampling_device": "cpu",
                                    "train_device": "cpu", "buffer_device": "cpu"}

__all__ = ["ALGORITHMS", "PROJECT_DEFAULTS", "RUN_FILE", "experiment_config", "make_experiment",
           "read_curves", "task_from_config", "train"]


def _task_member(task: str) -> FormationTask:
    if task not in VECTOR_ENVS:
        raise ConfigError("task", f"unknown formation_mj task {task!r}; allowed: {', '.join(VECTOR_ENVS)}")
    return getattr(FormationTask, task.upper())


def task_from_config(task: str, overrides: Mapping[str, Any] | None = None):
    """The `FormationTaskClass` of ``task`` with its yaml defaults under ``overrides`` (the
    env's keywords and ``threads``; checked: an unknown keyword raises `ConfigError`)."""
    member = _task_member(task)
    base = member.get_from_yaml()
    return member.get_task({**base.config, **dict(overrides or {})})


def experiment_config(overrides: Mapping[str, Any] | None = None, *,
                      on_policy: bool = True) -> ExperimentConfig:
    """BenchMARL's base `ExperimentConfig` with `PROJECT_DEFAULTS`, then ``overrides`` (its
    fields: ``lr``, ``max_n_frames``, ``on_policy_collected_frames_per_batch`` …). An unknown
    field or a combination BenchMARL refuses raises `ConfigError` naming ``experiment.<field>``."""
    config = ExperimentConfig.get_from_yaml()
    known = {f.name for f in dataclasses.fields(ExperimentConfig)}
    for key, value in {**PROJECT_DEFAULTS, **dict(overrides or {})}.items():
        if key not in known:
            raise ConfigError(f"experiment.{key}", f"not a BenchMARL ExperimentConfig field; allowed: "
                                                   f"{', '.join(sorted(known))}")
        setattr(config, key, value)
    try:
        config.validate(on_policy)
    except ValueError as err:
        raise ConfigError("experiment", str(err)) from None
    return config


def algorithm_config(name: str, overrides: Mapping[str, Any] | None = None):
    """The algorithm's BenchMARL yaml defaults under ``overrides`` (its own fields, e.g.
    ``entropy_coef``); an unknown algorithm or field raises `ConfigError`."""
    if name not in ALGORITHMS:
        raise ConfigError("algorithm", f"unknown algorithm {name!r}; allowed: {', '.join(ALGORITHMS)}")
    config = ALGORITHMS[name].get_from_yaml()
    known = {f.name for f in dataclasses.fields(config)}
    for key, value in dict(overrides or {}).items():
        if key not in known:
            raise ConfigError(f"{name}.{key}", f"not a field of {name}; allowed: {', '.join(sorted(known))}")
        setattr(config, key, value)
    return config


def make_experiment(task: str, algorithm: str, out: Path, *, seed: int = 0,
                    task_overrides: Mapping[str, Any] | None = None,
                    experiment_overrides: Mapping[str, Any] | None = None,
                    algorithm_overrides: Mapping[str, Any] | None = None,
                    restore_file: Path | None = None) -> Experiment:
    """One BenchMARL experiment saving under ``out`` (created). ``restore_file``: continue
    from that checkpoint (`train` checks first that it is one of the same task)."""
    task_class = task_from_config(task, task_overrides)
    overrides = dict(experiment_overrides or {})
    algo = algorithm_config(algorithm, algorithm_overrides)
    overrides["save_folder"] = str(out.resolve())
    if restore_file is not None:
        overrides["restore_file"] = str(restore_file)
    config = experiment_config(overrides, on_policy=algo.on_policy())
    out.mkdir(parents=True, exist_ok=True)  # (after every check: bad input leaves no folder)
    return Experiment(task=task_class, algorithm_config=algo, model_config=MlpConfig.get_from_yaml(),
                      critic_model_config=MlpConfig.get_from_yaml(), seed=seed, config=config)


def _latest_checkpoint(out: Path, record: Mapping[str, Any]) -> Path:
    folder = out / record["experiment"] / "checkpoints"
    found = sorted(folder.glob("checkpoint_*.pt"), key=lambda p: int(p.stem.split("_")[1]))
    if not found:
        raise ConfigError("--resume", f"no BenchMARL checkpoint in {folder}")
    return found[-1]


def _check_resume(out: Path, task: str, algorithm: str, task_config: Mapping[str, Any]) -> dict[str, Any]:
    path = out / RUN_FILE
    if not path.exists():
        raise ConfigError("--resume", f"{path} not found: not a BenchMARL run folder of formation-mj")
    record = json.loads(path.read_text())
    for key, wanted in (("task", task), ("algorithm", algorithm)):
        if record.get(key) != wanted:
            raise ConfigError(f"checkpoint.{key}", f"{out} holds a {record.get(key)!r} run, not {wanted!r}")
    if record.get("task_config") != dict(task_config):
        changed = sorted(k for k in {**record["task_config"], **task_config}
                         if record["task_config"].get(k) != task_config.get(k))
        raise ConfigError(f"checkpoint.task_config.{changed[0]}",
                          f"{out} was trained with {record['task_config'].get(changed[0])!r}, not "
                          f"{task_config.get(changed[0])!r}")
    return record


def train(task: str, algorithm: str, out: Path, *, seed: int = 0,
          task_overrides: Mapping[str, Any] | None = None,
          experiment_overrides: Mapping[str, Any] | None = None,
          algorithm_overrides: Mapping[str, Any] | None = None, resume: bool = False) -> dict[str, Any]:
    """Run one experiment into ``out`` (layout in the module docstring) and return its record:
    the run file's fields, ``wall_s``, ``frames``, ``marl_eval_json`` and the curves of
    `read_curves`. ``resume``: continue the latest checkpoint of the run already in ``out``
    (refused, naming the field, if it is of another task, algorithm or task config)."""
    out = Path(out)
    task_config = task_from_config(task, task_overrides).config
    restore = None
    if resume:
        restore = _latest_checkpoint(out, _check_resume(out, task, algorithm, task_config))
    experiment = make_experiment(task, algorithm, out, seed=seed, task_overrides=task_overrides,
                                 experiment_overrides=experiment_overrides,
                                 algorithm_overrides=algorithm_overrides, restore_file=restore)
    folder = Path(experiment.folder_name)
    record: dict[str, Any] = {"library": "benchmarl", "task": task, "algorithm": algorithm, "seed": seed,
                              "task_config": task_config, "experiment": folder.name,
                              "experiment_config": dict(experiment_overrides or {}),
                              "algorithm_config": dict(algorithm_overrides or {})}
    (out / RUN_FILE).write_text(json.dumps(record, indent=2, default=str) + "\n")
    start = time.perf_counter()
    try:
        experiment.run()
        wall = time.perf_counter() - start
        export_policy(experiment, out, task=task, task_config=task_config, algorithm=algorithm, seed=seed)
    finally:
        experiment.close()
    return {**record, "wall_s": wall, "frames": int(experiment.total_frames),
            "marl_eval_json": str(folder / f"{folder.name}.json"), **read_curves(folder)}


def _csv_column(path: Path) -> list[float]:
    if not path.exists():
        return []
    with path.open() as handle:
        return [float(row[1]) for row in csv.reader(handle) if row]


def read_curves(folder: Path) -> dict[str, list[float]]:
    """An experiment folder's learning curves from its CSV logs: ``collection_return`` (the mean
    return of the episodes that ended in each iteration's collection) and ``eval_return`` (the
    mean return of each evaluation)."""
    scalars = Path(folder) / folder.name / "scalars"
    return {"collection_return": _csv_column(scalars / "collection_reward_episode_reward_mean.csv"),
            "eval_return": _csv_column(scalars / "eval_reward_episode_reward_mean.csv")}
