"""Tune an analytical controller's parameters with Optuna (``formation-mj tune``).

``tune("s000_saturated_tracking", "transport", trials=60, out="runs/tune_s000")`` searches the
controller's declared parameters — those of its ``PARAMS`` with a ``search`` range
(`formation_mj.control.controllers.base.Param`), log-uniform, or the subset ``params`` names —
with Optuna's TPE sampler (seeded: the same study every run), on a grid of conditions (default
`TUNE_GRID`, four corners of the comparison's default grid), ``episodes`` per cell.

**Objective** — the ordering of the comparison's report: first the success rate (higher),
then the error metric over the completed episodes (``error_metric``, default RMS place
error; lower), energy as a tie-break:

    score = (1 − success rate) · 10 + mean error [m or s] + 10⁻⁴ · mean energy [J]

(minimized; a trial whose episodes all fail scores 10 + 10 = 20 without an error term). One
lost episode in 8 costs 1.25, more than any error difference; 10 J of energy cost 1 mm.

**Seeds** — trial episodes are seeded ``seed + j`` with ``seed`` = 10000 by default, disjoint
from a comparison's (0 … K − 1 by default), so the set is not tuned on the episodes it is
judged on. Every trial runs the same episodes (common random numbers between trials).

**Writes** into ``out`` (refused if it holds anything): ``params.toml`` (the best set: the
controller, the task, ``[params]`` — the format of a shipped parameter set,
``assets/params/<name>/``), ``trials.csv`` (every trial's parameters, success rate, error,
energy, score), ``tuning.json`` (the study: controller, task, grid, episodes, seeds, trials,
objective, wall time, the best trial, and the feasibility report of the paper's sufficient
conditions for the best set — whether it keeps the paper's guarantee — beside the paper's
set's). Files appear only when the study finishes; an interrupted study writes nothing.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from formation_mj.errors import ConfigError
from formation_mj.studies.report import atomic_write, rows_csv
from formation_mj.versions import package_versions

TUNE_GRID: tuple[tuple[str, tuple], ...] = (("floor_friction", (1.0, 0.1)), ("voltage_scale", (1.0, 0.5)))
TUNE_SEED = 10_000
FAIL_WEIGHT = 10.0
ENERGY_WEIGHT = 1e-4  # [m/J]: the tie-break
ERROR_METRICS = ("rms_error", "max_error", "time_to_5cm")
TASKS = ("transport", "follow", "tracking")


def search_space(controller: str, names: Sequence[str] | None = None) -> dict[str, tuple[float, float]]:
    """name -> (low, high) of the parameters to tune (all with a ``search`` range, or
    ``names``); `ConfigError` naming ``--params`` for one that is unknown or not tunable."""
    from formation_mj.control.controllers import CONTROLLERS

    declared = CONTROLLERS[controller].PARAMS
    tunable = {k: p.search for k, p in declared.items() if p.search is not None}
    if names is None:
        if not tunable:
            raise ConfigError("CONTROLLER", f"{controller} declares no parameter with a search range")
        return tunable
    out = {}
    for name in names:
        if name not in declared:
            raise ConfigError("--params", f"{name!r} is not a parameter of {controller}; allowed: "
                                          f"{', '.join(tunable)}")
        if name not in tunable:
            raise ConfigError("--params", f"{name!r} has no search range; tunable: {', '.join(tunable)}")
        out[name] = tunable[name]
    if not out:
        raise ConfigError("--params", "no parameter named")
    return out


def score(rows: Sequence[Mapping[str, Any]], error_metric: str = "rms_error") -> dict[str, float]:
    """The objective of a trial's episode rows (module docstring), with its parts."""
    success = float(np.mean([r["success"] for r in rows]))
    done = [r for r in rows if r["success"]]
    if error_metric == "time_to_5cm":
        errors = [r["horizon_s"] if r["time_to_5cm"] is None else r["time_to_5cm"] for r in done]
    else:
        errors = [r[error_metric] for r in done]
    energy = [r["energy"] for r in done]
    error = float(np.mean(errors)) if errors else math.nan
    mean_energy = float(np.mean(energy)) if energy else math.nan
    value = FAIL_WEIGHT * (1.0 - success) + (error if errors else FAIL_WEIGHT) + \
        (ENERGY_WEIGHT * mean_energy if energy else 0.0)
    return {"success": success, "error": error, "energy": mean_energy, "score": value}


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", f"{out} is not a folder")
    if out.is_dir() and any(out.iterdir()):
        raise ConfigError("--out", f"{out} is not empty; choose a new or empty folder")


def tune(controller: str, task: str, *, out: str | Path, trials: int = 40, episodes: int = 2,
         grid=None, seed: int = TUNE_SEED, params: Sequence[str] | None = None, max_steps: int | None = None,
         env_kwargs: Mapping[str, Any] | None = None, error_metric: str = "rms_error", workers: int = 0,
         progress: bool = True, command: str = "") -> dict[str, Any]:
    """Run the study (module docstring); returns the ``tuning.json`` record (``command``: the
    command line that ran it, recorded there)."""
    import optuna

    from formation_mj.control.controllers import CONTROLLERS
    from formation_mj.processes import run_tasks
    from formation_mj.studies.compare import make_grid, prepare, run_task
    from formation_mj.studies.contestants import PolicyRef

    if controller not in CONTROLLERS:
        raise ConfigError("CONTROLLER",
                          f"unknown controller {controller!r}; allowed: {', '.join(CONTROLLERS)}")
    if task not in TASKS:
        raise ConfigError("--task", f"{task!r} is not one of {', '.join(TASKS)}")
    for name, value in (("--trials", trials), ("--episodes", episodes)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(name, f"expected a positive integer, got {value!r}")
    if error_metric not in ERROR_METRICS:
        raise ConfigError("--error-metric", f"{error_metric!r} cannot be computed as the objective's error; "
                                            f"allowed: {', '.join(ERROR_METRICS)}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError("--seed", f"expected a non-negative integer, got {seed!r}")
    space = search_space(controller, params)
    out = Path(out)
    _check_out(out)
    grid = make_grid(TUNE_GRID if grid is None else grid, where="--grid ")
    # the comparison machinery checks the controller against the task and the grid's cells
    try:
        comparison = prepare(task, [controller], grid, out=out, episodes=episodes, seed=seed,
                             max_steps=max_steps, env_kwargs=env_kwargs)
    except ConfigError as err:
        if err.field == f"--policies {controller}":  # the controller is tune's CONTROLLER, not --policies
            raise ConfigError("CONTROLLER", f"{controller}: {err.message}") from None
        raise
    base_ref = comparison.policies[0]
    paper_params, paper_guarantee = comparison.controller_facts(base_ref)
    records: list[dict[str, Any]] = []
    started = time.perf_counter()

    def evaluate(values: Mapping[str, float]) -> dict[str, Any]:
        ref = PolicyRef(base_ref.label, "controller", controller, params=dict(values),
                        observe=base_ref.observe)
        comparison.policies = [ref]
        rows: list[dict[str, Any]] = []
        run_tasks(run_task, comparison.task_specs(), lambda result: rows.extend(result["rows"]),
                  workers=workers)
        return score(rows, error_metric)

    def objective(trial) -> float:
        values = {name: trial.suggest_float(name, low, high, log=True) for name, (low, high) in space.items()}
        result = evaluate(values)
        records.append({"trial": trial.number, **values, **result})
        return result["score"]

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=seed))
    # trial 0: the paper's set (the geometric middle for a parameter the paper does not set)
    study.enqueue_trial({name: float(np.clip(paper_params.get(name, float(np.sqrt(low * high))),
                                             low, high))
                         for name, (low, high) in space.items()})
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=trials, unit="trial", desc=f"tune {controller}", dynamic_ncols=True)
    try:
        study.optimize(objective, n_trials=trials, callbacks=[lambda s, t: bar.update(1)] if bar else None)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - started
    best = min(records, key=lambda r: (r["score"], r["trial"]))
    best_params = {name: float(best[name]) for name in space}
    comparison.policies = [PolicyRef(base_ref.label, "controller", controller, params=best_params)]
    full, guarantee = comparison.controller_facts(comparison.policies[0])
    steps = comparison.horizon()
    record = {
        "command": command, "controller": controller, "task": task, "trials": trials,
        "episodes_per_trial": episodes * len(grid.cells()),
        "episodes_per_cell": episodes, "steps_per_episode": steps, "grid": grid.as_json(),
        "seeds": [seed, seed + episodes - 1],
        "env_kwargs": dict(env_kwargs or {}), "search": {k: list(v) for k, v in space.items()},
        "objective": f"{FAIL_WEIGHT:g}·(1 − success rate) + mean {error_metric} over completed episodes + "
                     f"{ENERGY_WEIGHT:g}·mean energy [J] (minimized)",
        "error_metric": error_metric, "sampler": f"optuna TPESampler(seed={seed}), trial 0 the paper's set",
        "wall_s": round(wall, 1), "best": {"trial": best["trial"], "params": best_params,
                                           **{k: best[k] for k in ("success", "error", "energy", "score")}},
        "paper": {"params": {k: float(v) for k, v in paper_params.items()}, "guarantee": paper_guarantee,
                  **{k: records[0][k] for k in ("success", "error", "energy", "score")}},
        "tuned_guarantee": guarantee, "tuned_params": {k: float(v) for k, v in full.items()},
        "versions": package_versions(),
    }
    lines = [f'controller = "{controller}"', f'task = "{task}"',
             "description = " + json.dumps(f"formation-mj tune {controller} --task {task}: best of {trials} "
                                           f"trials ({guarantee})", ensure_ascii=False),
             "", "[params]"] + [f"{k} = {v!r}" for k, v in best_params.items()]
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "trials.csv",
                 rows_csv(["trial", *space, "success", "error", "energy", "score"], records))
    atomic_write(out / "tuning.json", json.dumps(record, indent=2) + "\n")
    atomic_write(out / "params.toml", "\n".join(lines) + "\n")
    return record
