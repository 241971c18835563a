"""Compare policies over a grid of conditions, episode by episode (``formation-mj compare``).

A comparison runs every contestant (`formation_mj.studies.contestants`: analytical controllers
with the paper's, a tuned or a given parameter set; learned policies, one model or a family
of training seeds; each stating what it observes) on every cell of a grid over condition
axes — by default floor friction μ ∈ {1.0, 0.3, 0.1, 0.05} × battery ``voltage_scale`` ∈
{1.0, 0.7, 0.5, 0.35} — for K episodes per cell (default 10), and reports per-episode
metrics, per-cell intervals, pairwise verdicts learned vs analytical, and the best policy
(`formation_mj.studies.verdicts`, `formation_mj.studies.report`).

**Common random numbers.** Episode j of every cell and every policy (every seed of a
family) is reset with seed ``seed + j``: the same start perturbation, the same randomization
draws and the same noise sequence wherever the policies' actions do not change them.
Differences between policies are therefore paired, and differences between cells come from
the conditions, not from other starts. A task's seeds depend only on the episode index,
never on the worker or the order tasks run in, so in-process, worker-process and Ray runs
give the same ``episodes.csv``.

**Tasks.** One task = one policy (one seed of a family) on one cell: `run_task` builds the
cell's env and the policy, and calls `formation_mj.rl.evaluation.evaluate` once per episode
(so that each episode's drawn conditions — its torque scale, for the energy — can be read
from the env). Each finished task is written atomically to ``DIR/tasks/p<policy>_c<cell>.json``
by the driving process; ``DIR/manifest.json`` holds the comparison's arguments. Run again
into the same DIR, only the missing tasks are computed; other arguments are refused
(`ConfigError`).

**Per-episode metrics** (`episode_row`; records of `formation_mj.rl.evaluation.run_episode`),
with H the task's horizon (``--max-steps``, else the env's ``max_cycles`` or TimeLimit) and
the same window for every episode:

- ``end_reason``: ``ran_to_end`` (the horizon reached), ``collision``, ``payload_dropped``,
  ``flipped``, ``diverged``, and Tracking-v0's ``max_distance``; ``success`` = ran to the end
  with the box on. An episode that ended early is a failure: its error metrics are empty;
- ``rms_error``, ``max_error`` [m]: place error over t ∈ [H·dt/2, H·dt) (all robots);
- ``time_to_5cm`` [s]: when every robot came within 5 cm for good (empty: never — censored
  at the horizon ``horizon_s`` in the statistics); ``reached_5cm`` 1/0;
- ``payload_dropped``, ``drop_time`` [s] (empty: no drop, or no box on the kinematic backend);
- ``collisions``: 1 if the episode ended on a collision (the env terminates on the first);
- ``saturated_fraction``: fraction of motor steps with a saturated motor (robots' mean);
- ``control_effort``: mean over steps, robots and both components of the squared action
  (the env's normalized actions in [-1, 1]);
- ``energy`` [J]: electrical energy Σ_k Σ_motors V·I·Δt with I = (V − K ω)/R' from the
  recorded terminal voltage V at the end of step k, the wheel speed ω at that instant and
  the robot's `MotorSpec` at the episode's torque scale (`episode_energy`); negative terms
  (braking that feeds power back) count. On the kinematic backend the voltage is K ω, so the
  energy is 0 (the ideal model has no load);
- ``max_tilt`` [rad] of the box (empty without a box); ``return`` (team reward summed).

Each row also names the ``policy`` (the report's row), its ``train_seed`` (empty for an
analytical controller) and what it ``observe``-d.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import json
import math
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_mj.control.effects import EFFECT_FIELDS, RENAMED
from formation_mj.envs.presets import EFFECTS_RANDOMIZABLE, PRESETS, RANDOMIZABLE, ConditionSampler
from formation_mj.errors import ConfigError
from formation_mj.physics.conditions import Conditions
from formation_mj.pipeline.output import LOCK_FILE, FolderLock, linked_folder
from formation_mj.processes import run_tasks
from formation_mj.rl.evaluation import ENV_NAMES, env_effects, evaluate, make_env
from formation_mj.studies import report
from formation_mj.studies.contestants import (
    PolicyRef,
    group,
    load_policy_file,
    parse_policy_names,
    resolve_with_origins,
)
from formation_mj.studies.report import atomic_write
from formation_mj.studies.verdicts import METRICS, cell_statistics
from formation_mj.validation import read_toml_file
from formation_mj.versions import package_versions

MANIFEST_FILE = "manifest.json"
TASKS_DIR = "tasks"
LOG_FILE = "log.txt"
VERSIONS_FILE = "versions.json"
MANIFEST_VERSION = 2
DEFAULT_EPISODES = 10

DEFAULT_GRID: tuple[tuple[str, tuple], ...] = (
    ("floor_friction", (1.0, 0.3, 0.1, 0.05)),
    ("voltage_scale", (1.0, 0.7, 0.5, 0.35)),
)
# Fields a grid axis may set: every Conditions field, the numeric effects (those an env can
# draw), a randomization range ("randomize.<field>", values low:high) and the preset.
CONDITION_AXES = tuple(f for f in Conditions.__dataclass_fields__) + EFFECTS_RANDOMIZABLE
STRING_AXES = ("cone", "speed_loop", "preset")
RANDOMIZE_PREFIX = "randomize."
PAYLOAD_AXES = ("payload_mass", "payload_friction")

METRIC_NAMES = tuple(m.name for m in METRICS)
ROW_COLUMNS = ("policy", "train_seed", "observe", "cell", "episode", "seed")  # then the axes, then:
ROW_TAIL = ("end_reason", "length", "duration", "horizon_s", "rms_error", "max_error", "time_to_5cm",
            "reached_5cm", "success", "payload_dropped", "drop_time", "collisions", "saturated_fraction",
            "control_effort", "energy", "max_tilt", "return")


# --- the grid ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Grid:
    """Axes (field, values) in order; the cells are their product, the last axis fastest."""

    axes: tuple[tuple[str, tuple], ...]

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(f for f, _ in self.axes)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for _, v in self.axes)

    def cells(self) -> list[dict[str, Any]]:
        import itertools

        return [dict(zip(self.fields, combo)) for combo in itertools.product(*(v for _, v in self.axes))]

    def as_json(self) -> list:
        return [[f, [list(v) if isinstance(v, tuple) else v for v in values]] for f, values in self.axes]


def _axis_kind(name: str, where: str) -> str:
    inner = name[len(RANDOMIZE_PREFIX):] if name.startswith(RANDOMIZE_PREFIX) else name
    if inner in RENAMED:
        raise ConfigError(f"{where}{name}", f"renamed: use {RENAMED[inner]}")
    if name.startswith(RANDOMIZE_PREFIX):
        if inner not in RANDOMIZABLE:
            raise ConfigError(f"{where}{name}", f"{inner!r} cannot be randomized; allowed: "
                                                f"{', '.join(RANDOMIZABLE)}")
        return "range"
    if name in STRING_AXES:
        return "string"
    if name in CONDITION_AXES:
        return "number"
    allowed = sorted(CONDITION_AXES) + ["preset", RANDOMIZE_PREFIX + "<field>"]
    raise ConfigError(f"{where}{name}", f"unknown grid field; allowed: {', '.join(allowed)}")


def _parse_value(name: str, kind: str, raw: Any, where: str):
    """One axis value from the command line (a string) or TOML (a number, string or pair)."""
    field_name = f"{where}{name}"
    if kind == "string":
        if not isinstance(raw, str) or not raw:
            raise ConfigError(field_name, f"expected a name, got {raw!r}")
        return raw
    if kind == "range":
        parts = raw.split(":") if isinstance(raw, str) else raw
        if not isinstance(parts, (list, tuple)) or len(parts) != 2:
            raise ConfigError(field_name, f"expected a range low:high, got {raw!r}")
        return tuple(_number(field_name, p) for p in parts)
    return _number(field_name, raw)


def _number(field_name: str, raw: Any) -> float:
    if isinstance(raw, bool):
        raise ConfigError(field_name, f"expected a number, got {raw!r}")
    try:
        value = float(raw)
    except (TypeError, ValueError):
        raise ConfigError(field_name, f"expected a number, got {raw!r}") from None
    if not math.isfinite(value):
        raise ConfigError(field_name, f"expected a finite number, got {raw!r}")
    return value


def _check_axis_value(name: str, kind: str, value, where: str) -> None:
    """Validate one value alone (the env's own rules), naming the field on failure."""
    try:
        if name == "preset":
            if value not in PRESETS:
                raise ConfigError("preset", f"unknown preset {value!r}; allowed: {', '.join(PRESETS)}")
        elif kind == "range":
            ConditionSampler(randomize={name[len(RANDOMIZE_PREFIX):]: value},
                             supported=EFFECTS_RANDOMIZABLE)
        elif name in EFFECT_FIELDS:
            ConditionSampler(effects={name: value}, supported=EFFECTS_RANDOMIZABLE)
        else:
            ConditionSampler(overrides={name: value})
    except ConfigError as err:
        raise ConfigError(f"{where}{name}", f"{_show(value)}: {err.message}") from None


def _show(value) -> str:
    if isinstance(value, tuple):
        return ":".join(f"{v:g}" for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def make_grid(axes: Iterable[tuple[str, Sequence]] | Mapping[str, Sequence] | None = None,
              where: str = "grid.") -> Grid:
    """A validated `Grid` from (field, values) pairs (default `DEFAULT_GRID`). Values may
    be strings (command line) or numbers / [low, high] pairs (TOML, Python)."""
    if axes is None:
        axes = DEFAULT_GRID
    items = list(axes.items()) if isinstance(axes, Mapping) else list(axes)
    if not items:
        raise ConfigError(where.rstrip("."), "the grid has no axis")
    seen, out = set(), []
    for name, values in items:
        if not isinstance(name, str):
            raise ConfigError(where.rstrip("."), f"an axis name must be a string, got {name!r}")
        kind = _axis_kind(name, where)
        if name in seen:
            raise ConfigError(f"{where}{name}", "given twice")
        seen.add(name)
        if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or not values:
            raise ConfigError(f"{where}{name}", f"expected a non-empty list of values, got {values!r}")
        parsed = tuple(_parse_value(name, kind, v, where) for v in values)
        if len(set(parsed)) != len(parsed):
            raise ConfigError(f"{where}{name}", "a value is given twice")
        for value in parsed:
            _check_axis_value(name, kind, value, where)
        out.append((name, parsed))
    return Grid(tuple(out))


def parse_grid_options(options: Sequence[str]) -> list[tuple[str, list[str]]]:
    """``--grid FIELD=V1,V2`` options -> (field, [values]) (strings, validated by
    `make_grid`). A range value is ``low:high``."""
    out = []
    for option in options:
        if "=" not in option:
            raise ConfigError("--grid", f"{option!r}: expected FIELD=VALUE[,VALUE...], "
                                        f"e.g. floor_friction=1.0,0.1")
        name, _, values = option.partition("=")
        name = name.strip()
        if not name:
            raise ConfigError("--grid", f"{option!r}: no field before '='")
        parts = [v.strip() for v in values.split(",")]
        if not values.strip() or any(not p for p in parts):
            raise ConfigError(f"--grid {name}", f"{option!r}: an empty value")
        out.append((name, parts))
    return out


def load_grid_file(path: str | Path) -> list[tuple[str, list]]:
    """Axes from a TOML file: a ``[grid]`` table (or top-level keys) of field = [values],
    randomization ranges as ``[grid.randomize] payload_mass = [[1.0, 3.0], [1.0, 8.0]]`` or
    ``"randomize.payload_mass" = [[1.0, 3.0]]``."""
    table = read_toml_file(path, "--grid-file", "TOML file with a [grid] table")
    if "grid" in table:
        others = sorted(k for k in table if k != "grid")
        if others:
            raise ConfigError(f"--grid-file {path}: {others[0]}",
                              "unknown key beside [grid]; a grid file holds one [grid] table of "
                              "field = [values]")
        table = table["grid"]
    if not isinstance(table, dict) or not table:
        raise ConfigError(f"--grid-file {path}", "no grid axis: give a [grid] table of field = [values]")
    out: list[tuple[str, Any]] = []
    for name, values in table.items():
        if name == "randomize" and isinstance(values, dict):
            out.extend((RANDOMIZE_PREFIX + k, v) for k, v in values.items())
        else:
            out.append((name, values))
    for name, _ in out:  # a misspelt field is named in the file it is in
        _axis_kind(name, f"--grid-file {path}: grid.")
    return out


def cell_env_kwargs(base: Mapping[str, Any], cell: Mapping[str, Any]) -> dict[str, Any]:
    """The env keywords of one cell: ``base`` with the cell's values put into
    ``conditions``, ``effects``, ``randomize`` or ``preset``."""
    kwargs = copy.deepcopy(dict(base))
    conditions = dict(kwargs.get("conditions", {}))
    effects = dict(kwargs.get("effects", {}))
    randomize = dict(kwargs.get("randomize", {}))
    for name, value in cell.items():
        if name == "preset":
            kwargs["preset"] = value
        elif name.startswith(RANDOMIZE_PREFIX):
            randomize[name[len(RANDOMIZE_PREFIX):]] = tuple(value)
        elif name in EFFECT_FIELDS:
            effects[name] = value
        else:
            conditions[name] = int(value) if name == "solver_iterations" else value
    if conditions:
        kwargs["conditions"] = conditions
    if effects:
        kwargs["effects"] = effects
    if randomize:
        kwargs["randomize"] = randomize
    return kwargs


# --- policies ------------------------------------------------------------------------------
_MODELS: dict[str, Any] = {}


def _load_model(path: str, allow_pickle: bool = False):
    """The policy at ``path``, loaded once per process (torch limited to one thread, so that
    its sums are the same in every process: identical results in-process and on workers);
    an SB3 zip only with ``allow_pickle`` (`formation_mj.rl.training.load_policy`)."""
    if path not in _MODELS:
        import torch

        torch.set_num_threads(1)
        from formation_mj.rl.training import load_policy

        _MODELS[path] = load_policy(path, allow_pickle=allow_pickle)
    return _MODELS[path]


def build_policy(ref: PolicyRef, env):
    """The `formation_mj.rl.policies.Policy` of ``ref`` acting in ``env``: a controller with
    its parameters on what ``ref.observe`` says, or the model on its observations."""
    from formation_mj.rl.policies import from_sb3, make

    if ref.kind == "controller":
        source = "state" if ref.observe == "truth" else "observations"
        return make(ref.target, env, source=source, **dict(ref.params))
    model = _load_model(ref.target, ref.allow_pickle)
    policy = from_sb3(model, env)
    base = policy.task.base
    space = base.observation_space(base.possible_agents[0]) if policy.task.multi_agent \
        else base.observation_space
    expected = getattr(getattr(model, "observation_space", None), "shape", None)
    if expected is not None and tuple(expected) != tuple(space.shape):
        raise ConfigError("policy.model", f"the model observes shape {tuple(expected)}, the env "
                                          f"gives {tuple(space.shape)}")
    return policy


def _check_applies(ref: PolicyRef, task: str, env_kwargs: Mapping[str, Any], where: str) -> None:
    if ref.kind == "model":
        try:
            _load_model(ref.target, ref.allow_pickle)
        except ConfigError as err:
            raise ConfigError(where, f"cannot load {ref.target}: {err.message}") from None
    env = make_env(task, **{**dict(env_kwargs), **dict(ref.env_kwargs)})
    try:
        build_policy(ref, env)
    except ConfigError as err:
        raise ConfigError(where, f"does not apply to {task}: {err}") from None
    finally:
        env.close()


# --- one task ------------------------------------------------------------------------------
def task_id(policy_index: int, cell_index: int) -> str:
    return f"p{policy_index:02d}_c{cell_index:03d}"


def episode_energy(records: Mapping[str, np.ndarray], motor, torque_scale: float,
                   final_wheel_speed: np.ndarray | None = None) -> float:
    """Σ_k Σ_motors P(V_k, ω_{k+1})·Δt_k [J], P = `MotorSpec.electrical_power` (V·(V − Kω)/R',
    R' = R / torque_scale).

    V_k is the voltage the simulator reports for step k — the terminal voltage in the state
    at the end of the step — so it is paired with the wheel speed at that same instant,
    ω_{k+1} (the next record's, and ``final_wheel_speed`` [N, 2] after the last step; the
    last recorded one when it is not given). Δt_k = t_{k+1} − t_k [s]. Each step is counted
    as if that power held over it (a rectangle rule on the end-of-step state); braking that
    feeds power back counts negative."""
    voltage = np.asarray(records["voltage"], dtype=float)
    if voltage.size == 0:
        return 0.0
    speed = np.asarray(records["wheel_speed"], dtype=float)
    last = speed[-1:] if final_wheel_speed is None else np.asarray(final_wheel_speed, dtype=float)[None]
    after = np.concatenate([speed[1:], last])
    t = np.asarray(records["t"], dtype=float)
    dt = np.diff(np.append(t, float(records["final_t"])))
    power = motor.electrical_power(voltage, after, torque_scale)  # [T, N, 2] W
    return float(np.sum(power.sum(axis=(1, 2)) * dt))


# evaluation's `end` -> the comparison's end_reason
END_REASONS = {"truncated": "ran_to_end", "max_steps": "ran_to_end", "collision": "collision",
               "payload_dropped": "payload_dropped", "flipped": "flipped", "diverged": "diverged",
               "max_distance": "max_distance", "terminated": "terminated"}


def window_errors(records: Mapping[str, np.ndarray], horizon_s: float) -> dict[str, Any]:
    """``rms_error``, ``max_error`` [m] over the records with t ≥ horizon_s / 2 (the second
    half of the horizon, all robots), and ``time_to_5cm`` [s]: the first time after which
    every robot stays within 5 cm up to the last record (None: never)."""
    from formation_mj.pipeline.metrics import SETTLING_THRESHOLD, position_errors, time_below

    t = np.asarray(records["t"], dtype=float)
    error = position_errors(records["pose"], records["target"])  # [T, N]
    late = error[t >= horizon_s / 2.0 - 1e-9]
    times = [time_below(t, error[:, i], SETTLING_THRESHOLD) for i in range(error.shape[1])]
    reached = None if any(x is None for x in times) else max(x for x in times if x is not None)
    return {"rms_error": float(np.sqrt(np.mean(late ** 2))) if late.size else None,
            "max_error": float(late.max()) if late.size else None, "time_to_5cm": reached}


def episode_row(episode: Mapping[str, Any], motor, torque_scale: float, horizon_steps: int, dt: float,
                final_wheel_speed: np.ndarray | None = None) -> dict[str, Any]:
    """The per-episode metrics (module docstring) of one `run_episode` result (with
    records); ``motor`` the robots' `MotorSpec`, ``torque_scale`` the episode's,
    ``horizon_steps`` × ``dt`` [s] the task's horizon and ``final_wheel_speed`` [N, 2] rad/s
    after the last step (for `episode_energy`). Error metrics are empty for an episode that
    did not run to its horizon."""
    m = episode["metrics"]
    records = episode["records"]
    dropped = m.get("payload_dropped")
    reason = END_REASONS.get(episode["end"], episode["end"])
    success = reason == "ran_to_end" and not dropped
    action = np.asarray(records["action"], dtype=float)
    horizon_s = horizon_steps * dt
    errors = window_errors(records, horizon_s) if success else \
        {"rms_error": None, "max_error": None, "time_to_5cm": None}
    return {
        "end_reason": reason,
        "length": int(episode["length"]),
        "duration": float(records["final_t"]),
        "horizon_s": horizon_s,
        **errors,
        "reached_5cm": (int(errors["time_to_5cm"] is not None) if success else None),
        "success": int(success),
        "payload_dropped": None if dropped is None else int(dropped),
        "drop_time": m.get("payload_drop_time"),
        "collisions": int(episode["end"] == "collision"),
        "saturated_fraction": float(m["saturated_fraction"]),
        "control_effort": float(np.mean(action ** 2)) if action.size else 0.0,
        "energy": episode_energy(records, motor, torque_scale, final_wheel_speed),
        "max_tilt": m.get("payload_max_tilt"),
        "return": float(episode["return"]),
    }


def env_horizon(env) -> int:
    """The steps an episode of ``env`` runs when nothing ends it: ``max_cycles`` (transport,
    follow) or the registered TimeLimit (Tracking-v0)."""
    base = getattr(env, "unwrapped", env)
    if "max_cycles" in getattr(base, "params", {}):
        return int(base.params["max_cycles"])
    spec = getattr(env, "spec", None)
    limit = getattr(spec, "max_episode_steps", None)
    if limit is None:
        raise ConfigError("env", f"{type(base).__name__} has no horizon (max_cycles or a TimeLimit)")
    return int(limit)


def row_identity(ref: PolicyRef, spec: Mapping[str, Any], j: int) -> dict[str, Any]:
    """The columns that say whose episode j of task ``spec`` a row is (`ROW_COLUMNS` and the
    grid's axes); episode j is seeded ``seed + j``."""
    return {"policy": ref.label, "train_seed": ref.train_seed, "observe": ref.observe,
            "cell": spec["cell"], "episode": j, "seed": spec["seed"] + j, **spec["axes"]}


def run_task(spec: Mapping[str, Any]) -> dict[str, Any]:
    """Run one (policy, cell) task: ``spec`` as made by `Comparison.task_specs` (plain
    data, so it pickles to worker processes and Ray). Episode j uses seed ``seed + j``.
    Returns ``{"id", "policy", "cell", "rows", "seconds"}``."""
    start = time.perf_counter()
    ref = PolicyRef(**spec["policy"])
    env = make_env(spec["task"], **spec["env_kwargs"])
    rows = []
    try:
        policy = build_policy(ref, env)
        horizon = spec["max_steps"] or env_horizon(env)
        for j in range(spec["episodes"]):
            seed = spec["seed"] + j
            result = evaluate(policy, episodes=1, seed=seed, max_steps=spec["max_steps"])
            episode = result["per_episode"][0]
            conditions = policy.task.base.episode.physics  # this episode's draw
            # the simulator still holds the state after the last step (meaningless after a
            # divergence: then the last recorded speed stands in)
            final_speed = None if episode["diverged"] is not None else \
                np.array(policy.task.base.sim.wheel_speeds(), dtype=float)[policy.task.agent_robots]
            row = row_identity(ref, spec, j)
            row.update(episode_row(episode, policy.task.robot.motor, conditions.torque_scale, horizon,
                                   policy.task.dt, final_speed))
            rows.append(row)
    finally:
        env.close()
    return {"id": spec["id"], "policy": ref.member, "cell": spec["cell"], "rows": rows,
            "seconds": time.perf_counter() - start}


def _rows_of(spec: Mapping[str, Any], rows: Sequence[Mapping[str, Any]]) -> bool:
    """Whether ``rows`` (a task file's, read back) can be the rows `run_task` makes for
    ``spec``: episode j's identity as the spec gives it (policy, train seed, what it
    observes, cell, episode, seed, the axes), a known end reason, and every metric a number
    or empty."""
    ref = PolicyRef(**spec["policy"])
    for j, row in enumerate(rows):
        identity = row_identity(ref, spec, j)
        if any(row[k] != v or type(row[k]) is not type(v) for k, v in identity.items()):
            return False
        if row["end_reason"] not in END_REASONS.values():
            return False
        metrics = (row[k] for k in ROW_TAIL if k != "end_reason")
        if not all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in metrics):
            return False
    return True


# --- the comparison ------------------------------------------------------------------------
def _normal(value):
    return json.loads(json.dumps(value))


@dataclass
class Comparison:
    """A validated comparison (nothing written yet); `run` computes what is missing.
    ``policies`` holds one `PolicyRef` per policy and training seed (a family's seeds share
    its label); ``labels`` are the report's rows."""

    task: str
    policies: list[PolicyRef]
    grid: Grid
    episodes: int
    seed: int
    max_steps: int | None
    env_kwargs: dict[str, Any]
    out: Path
    baseline: str

    @property
    def cells(self) -> list[dict[str, Any]]:
        return self.grid.cells()

    @property
    def labels(self) -> list[str]:
        return list(group(self.policies))

    @property
    def learned(self) -> dict[str, bool]:
        return {label: members[0].learned for label, members in group(self.policies).items()}

    def manifest(self) -> dict[str, Any]:
        """What must match for a resumed run to reuse the task files."""
        return _normal({"version": MANIFEST_VERSION, "task": self.task,
                        "policies": [p.as_json() for p in self.policies],
                        "grid": self.grid.as_json(), "episodes": self.episodes,
                        "seed": self.seed, "max_steps": self.max_steps,
                        "env_kwargs": self.env_kwargs})

    def axis_values(self, cell: Mapping[str, Any]) -> dict[str, Any]:
        return {k: _show(v) if isinstance(v, tuple) else v for k, v in cell.items()}

    def cell_kwargs(self, ref: PolicyRef, cell: Mapping[str, Any]) -> dict[str, Any]:
        """The env keywords ``ref`` runs under in ``cell``."""
        return cell_env_kwargs({**self.env_kwargs, **dict(ref.env_kwargs)}, cell)

    def task_specs(self) -> list[dict[str, Any]]:
        """Every (policy, cell) task as plain data, policies outer, cells inner."""
        specs = []
        for pi, ref in enumerate(self.policies):
            for ci, cell in enumerate(self.cells):
                specs.append({"id": task_id(pi, ci), "task": self.task, "policy": ref.as_json(),
                              "cell": ci, "axes": self.axis_values(cell),
                              "env_kwargs": self.cell_kwargs(ref, cell),
                              "episodes": self.episodes, "seed": self.seed,
                              "max_steps": self.max_steps})
        return specs

    @property
    def tasks_dir(self) -> Path:
        return self.out / TASKS_DIR

    def _check_out(self) -> None:
        """Refuse an --out that is a file, a folder of other things, or another comparison."""
        out = self.out
        if out.is_symlink():  # written into the folder it links to (a dangling link is refused)
            linked_folder(out, "--out")
        if out.exists() and not out.is_dir():
            raise ConfigError("--out", f"{out} is not a folder")
        manifest = out / MANIFEST_FILE
        if manifest.is_file():
            try:
                old = json.loads(manifest.read_text())
            except (OSError, ValueError) as err:
                raise ConfigError("--out", f"{manifest}: unreadable ({err})") from None
            new = self.manifest()
            if not isinstance(old, dict):
                old = {}
            if old != new:
                keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
                raise ConfigError("--out", f"{out} holds a comparison with other arguments "
                                           f"(different: {', '.join(keys)}); choose another folder, or "
                                           f"the same arguments to resume it")
        elif out.is_dir() and any(e.name != LOCK_FILE for e in out.iterdir()):
            raise ConfigError("--out", f"{out} is not empty and holds no comparison "
                                       f"({MANIFEST_FILE}); choose a new or empty folder")

    def done(self) -> set[str]:
        """Ids of the tasks whose result file holds a valid result (this task's id, its rows
        with their columns). A file that does not is recomputed, with a one-line note on
        stderr and in the log; a folder in a task file's place is refused (`ConfigError`)."""
        found: set[str] = set()
        if not self.tasks_dir.is_dir():
            return found
        expected = {spec["id"]: spec for spec in self.task_specs()}
        columns = set(self.row_columns)
        for path in sorted(self.tasks_dir.glob("p*_c*.json")):
            if path.stem not in expected:
                continue
            if path.is_dir():
                raise ConfigError("--out",
                                  f"{path} is a folder where a task's result file belongs; remove it")
            try:
                result = json.loads(path.read_text())
                rows = result["rows"]
                valid = (result.get("id") == path.stem and isinstance(rows, list)
                         and len(rows) == expected[path.stem]["episodes"]
                         and all(isinstance(r, dict) and columns <= set(r) for r in rows)
                         and _rows_of(expected[path.stem], rows))
            except (OSError, ValueError, TypeError, KeyError, AttributeError):
                valid = False
            if valid:
                found.add(path.stem)
            else:
                note = f"{path} does not hold a valid task result: recomputing it"
                print(f"note: {note}", file=sys.stderr)
                with (self.out / LOG_FILE).open("a") as log:
                    log.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S')} {note}\n")
        return found

    def run(self, workers: int = 0, ray: str | None = None, progress: bool = True,
            ray_init: Mapping[str, Any] | None = None) -> CompareResult:
        """Compute the missing tasks (in-process, on ``workers`` processes, or on Ray at
        ``ray`` = "auto"/"local" or an address), then write episodes.csv, cells.csv,
        comparisons.csv, report.md and the figures (`formation_mj.studies.report`)."""
        self._check_out()
        specs = self.task_specs()
        computed: list[str] = []
        try:
            with FolderLock(self.out, "--out", "comparison"):
                self._check_out()  # again, now that no one else writes here
                return self._run(specs, computed, workers, ray, progress, ray_init)
        except OSError as err:  # the disk filled up (or failed) under the folder
            kept = len(self.done()) if self.tasks_dir.is_dir() else 0
            raise ConfigError("--out", f"{self.out}: cannot write there ({err.strerror or err}); kept the "
                                       f"{kept} of {len(specs)} tasks finished ({TASKS_DIR}/), no report: "
                                       f"make room and run the same command to resume") from None

    def _run(self, specs, computed, workers, ray, progress, ray_init) -> CompareResult:
        self.tasks_dir.mkdir(parents=True, exist_ok=True)
        atomic_write(self.out / MANIFEST_FILE, json.dumps(self.manifest(), indent=2) + "\n")
        self._note_versions()
        done = self.done()
        pending = [s for s in specs if s["id"] not in done]
        bar = _progress(len(specs), len(specs) - len(pending), progress)
        log = (self.out / LOG_FILE).open("a")
        try:
            def finish(result: dict[str, Any]) -> None:
                atomic_write(self.tasks_dir / f"{result['id']}.json", json.dumps(result) + "\n")
                computed.append(result["id"])
                log.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S')} computed {result['id']} "
                          f"({result['policy']}, cell {result['cell']}) in "
                          f"{result['seconds']:.2f} s\n")
                log.flush()
                bar.update(1)

            if pending:
                run_tasks(run_task, pending, finish, workers=workers, ray=ray, ray_init=ray_init)
        finally:
            bar.close()
            with contextlib.suppress(OSError):  # a full disk: the error that said so is raised
                log.close()
        rows = self.load_rows()
        cells, pairs = cell_statistics(self, rows)
        files = report.write_all(self, rows, cells, pairs)
        return CompareResult(self.out, rows, cells, pairs, computed, sorted(done & {s["id"] for s in specs}),
                             files)

    def _note_versions(self) -> None:
        """``DIR/versions.json``: the package versions of every run that computed tasks here
        (a resumed comparison may span upgrades; the report names them)."""
        path = self.out / VERSIONS_FILE
        try:
            seen = json.loads(path.read_text()) if path.is_file() else []
        except (OSError, ValueError):
            seen = []
        if not isinstance(seen, list):
            seen = []
        current = package_versions()
        if current not in seen:
            seen.append(current)
            atomic_write(path, json.dumps(seen, indent=2) + "\n")

    def versions(self) -> list[dict[str, str]]:
        try:
            value = json.loads((self.out / VERSIONS_FILE).read_text())
            return value if isinstance(value, list) else []
        except (OSError, ValueError):
            return []

    def load_rows(self) -> list[dict[str, Any]]:
        """Every episode row from the task files, in (policy, cell, episode) order."""
        rows = []
        for spec in self.task_specs():
            result = json.loads((self.tasks_dir / f"{spec['id']}.json").read_text())
            rows.extend(result["rows"])
        return rows

    @property
    def row_columns(self) -> tuple[str, ...]:
        return ROW_COLUMNS + self.grid.fields + ROW_TAIL

    # --- what the report says about the set-up ------------------------------------------
    def _facts(self) -> dict[str, Any]:
        """The env under the grid's first cell, read once: its physics step, control step,
        horizon, robots and backend."""
        cached = getattr(self, "_facts_cache", None)
        if cached is None:
            env = make_env(self.task, **cell_env_kwargs(self.env_kwargs, self.cells[0]))
            try:
                base = getattr(env, "unwrapped", env)
                physics = base.sampler.fixed().physics
                cached = {"physics_timestep": physics.physics_timestep,
                          "control_dt": float(base.params["control_dt"]),
                          "horizon": self.max_steps or env_horizon(env),
                          "backend": base.params.get("backend"),
                          "robot": getattr(base.robot, "name", ""),
                          "robots": len(getattr(base, "possible_agents", [None])),
                          "conditions": physics}
            finally:
                env.close()
            self._facts_cache = cached
        return cached

    def physics_timestep(self) -> float:
        return self._facts()["physics_timestep"]

    def horizon(self) -> int:
        """Control steps of every episode (``--max-steps``, else the env's own limit)."""
        return int(self._facts()["horizon"])

    def horizon_text(self) -> str:
        f = self._facts()
        return f"{f['horizon']} steps of {f['control_dt']:g} s ({f['horizon'] * f['control_dt']:g} s)"

    def fixed_conditions(self) -> str:
        f = self._facts()
        gridded = set(self.grid.fields)
        shown = {k: v for k, v in self.env_kwargs.items()}
        physics = f["conditions"]
        parts = [f"{f['robots']} {f['robot']} robots" if self.task != "tracking" else f"one {f['robot']}",
                 f"backend {f['backend']}", f"preset {self.env_kwargs.get('preset', 'nominal')}",
                 f"physics step {f['physics_timestep'] * 1000:g} ms", f"control step {f['control_dt']:g} s"]
        held = ("floor_friction", "voltage_scale", "torque_scale", "castor_friction") + \
            (("payload_mass",) if self.task == "transport" else ())
        parts += [f"{name} = {getattr(physics, name):g}" for name in held if name not in gridded]
        if shown:
            parts.append(f"env keywords `{json.dumps(shown, sort_keys=True)}`")
        return ", ".join(parts)

    def controller_facts(self, ref: PolicyRef) -> tuple[dict[str, Any], str]:
        """(the parameters the controller runs with, what its paper's sufficient conditions
        say of them) in the env under the grid's first cell."""
        env = make_env(self.task, **self.cell_kwargs(ref, self.cells[0]))
        try:
            policy = build_policy(ref, env)
            controller = getattr(policy, "controller", None)
            if controller is None and getattr(policy, "parts", None):
                controller = policy.parts[0][0]
            params = controller.params() if controller is not None else dict(policy.params)
            reports = policy.feasibility if isinstance(policy.feasibility, list) else [policy.feasibility]
        finally:
            env.close()
        conditions = [c for r in reports for c in r.conditions]
        failed = [c for r in reports for c in r.failed]
        if not failed:
            text = f"the paper's sufficient conditions hold ({len(conditions)} checked)"
        else:
            text = "leaves the paper's guarantee: " + "; ".join(
                f"{c.equation} {c.name}: {c.lhs:.4g} {c.relation} {c.rhs:.4g} fails" for c in failed[:3])
            if len(failed) > 3:
                text += f"; {len(failed) - 3} more"
        return params, text

    def effort_lines(self) -> list[str]:
        """Tuning effort (trials × episodes, from each tuned set's record) beside training
        effort (timesteps × seeds, wall time)."""
        from formation_mj.resources import shipped_param_set

        lines = []
        for label, members in group(self.policies).items():
            ref = members[0]
            if ref.kind == "controller" and ref.param_set:
                path = shipped_param_set(ref.param_set)
                try:
                    if path is None:  # the set is gone: no record to read, as for an unreadable one
                        raise FileNotFoundError(ref.param_set)
                    record = json.loads((path.parent / "tuning.json").read_text())
                    trials, episodes = record["trials"], record["episodes_per_trial"]
                    tuned_steps = episodes * trials * record.get("steps_per_episode", 0)
                    lines.append(f"- `{label}`: tuned with {trials} trials × {episodes} "
                                 f"episodes = {trials * episodes} episodes "
                                 f"({tuned_steps / 1e6:.3g} M "
                                 f"env steps, {record.get('wall_s', 0) / 60:.0f} min)")
                except (OSError, ValueError, KeyError, TypeError, AttributeError):
                    lines.append(f"- `{label}`: tuned ({ref.param_set}; no readable tuning record)")
            elif ref.learned:
                from formation_mj.studies.report import _run_records

                records = [_run_records(m.target) for m in members]
                steps = [r.get("train_config.json", {}).get("total_timesteps") for r in records]
                agents = [r.get("train_config.json", {}).get("agents_per_episode", 1) for r in records]
                walls = [r.get("manifest.json", {}).get("wall_time_s") for r in records]
                if all(isinstance(x, (int, float)) for x in steps):
                    env_steps = sum(s / max(int(a or 1), 1) for s, a in zip(steps, agents))
                    text = (f"- `{label}`: trained with {len(members)} seed(s) × {steps[0] / 1e6:.3g} M "
                            f"agent timesteps "
                            f"({env_steps / len(members) / 1e6:.3g} M env steps each, "
                            f"{env_steps / 1e6:.3g} M in all)")
                    if all(isinstance(w, (int, float)) for w in walls):
                        text += f", {sum(walls) / 60:.0f} min of training wall time in all"
                    lines.append(text)
        return (["Effort spent on each side:", "", *lines]) if lines else []

    # --- one cell on video ------------------------------------------------------------------
    def video_plan(self, cell: str, policies: str | None = None, episode: int = 0) -> dict[str, Any]:
        """What ``--video`` renders, checked before anything runs: the cell index, the two
        policies (labels; a family by its first seed), the episode. `ConfigError` for a cell
        that is not in the grid, an unknown label, an episode outside the comparison."""
        if self.task != "transport":
            raise ConfigError("--video",
                              f"the side-by-side video films transport_v0; the task is {self.task}")
        index = self.find_cell(cell)
        groups = group(self.policies)
        if policies is None:
            learned = [label for label in groups if groups[label][0].learned]
            analytical = [label for label in groups if not groups[label][0].learned]
            chosen = (learned[:1] + analytical[:1]) if learned and analytical else list(groups)[:2]
        else:
            chosen = [p.strip() for p in policies.split(",")]
        if len(chosen) != 2 or len(set(chosen)) != 2:
            raise ConfigError("--video-policies", f"expected two different policies, got {chosen}")
        for label in chosen:
            if label not in groups:
                raise ConfigError("--video-policies", f"{label!r} is not one of the policies: "
                                                      f"{', '.join(groups)}")
        if isinstance(episode, bool) or not isinstance(episode, int) or not 0 <= episode < self.episodes:
            raise ConfigError("--video-episode",
                              f"expected an episode in 0-{self.episodes - 1}, got {episode!r}")
        return {"cell": index, "policies": [groups[label][0] for label in chosen], "episode": episode,
                "out": self.out / f"video_c{index:03d}.mp4"}

    def render_video(self, plan: Mapping[str, Any], progress: bool = True) -> dict[str, Any]:
        """The episode of `video_plan` for its two policies side by side (the same seed, the
        cell's conditions: `formation_mj.studies.side_by_side`)."""
        from formation_mj.studies.side_by_side import PolicySpec, side_by_side_video

        cell = self.cells[plan["cell"]]
        names = {label: tag for label, tag in zip(self.labels, report.tags(self).values())}
        specs = []
        for ref in plan["policies"]:
            shown = f"{names[ref.label]} {ref.label}" + ("" if ref.train_seed is None
                                                         else f" (seed {ref.train_seed})")
            specs.append(PolicySpec(ref.member, shown, factory=functools.partial(build_policy, ref),
                                    env_kwargs=dict(ref.env_kwargs)))
        kwargs = cell_env_kwargs(self.env_kwargs, cell)
        dt = float(kwargs.get("control_dt", self._facts()["control_dt"]))
        seconds = self._facts()["horizon"] * dt
        return side_by_side_video(specs[0], specs[1], plan["out"], seconds=seconds,
                                  seed=self.seed + plan["episode"], progress=progress, env_kwargs=kwargs)

    def find_cell(self, text: str) -> int:
        """The index of the cell ``text`` names: its index, or ``FIELD=VALUE`` pairs
        (comma-separated) that pick exactly one cell; `ConfigError` otherwise."""
        cells = self.cells
        text = str(text).strip()
        shown = [", ".join(f"{k}={_show(v)}" for k, v in c.items()) for c in cells]
        if text.isdigit():
            index = int(text)
            if index < len(cells):
                return index
            raise ConfigError("--video", f"cell {index} is not in the grid (cells 0-{len(cells) - 1})")
        wanted = {}
        for part in filter(None, (p.strip() for p in text.split(","))):
            name, sep, value = part.partition("=")
            if not sep or name.strip() not in self.grid.fields:
                raise ConfigError("--video", f"{part!r}: expected FIELD=VALUE with FIELD one of "
                                             f"{', '.join(self.grid.fields)}, or a cell index")
            wanted[name.strip()] = value.strip()
        matches = [i for i, c in enumerate(cells)
                   if all(_same(c[k], v) for k, v in wanted.items())]
        if len(matches) != 1:
            raise ConfigError("--video", f"{text!r} names {len(matches)} cells; the grid's cells: "
                                         f"{'; '.join(shown)}")
        return matches[0]


def _same(value, text: str) -> bool:
    if isinstance(value, float):
        try:
            return math.isclose(value, float(text))
        except ValueError:
            return False
    return _show(value) == text


@dataclass
class CompareResult:
    """What `Comparison.run` produced: the folder, the episode rows, the cell statistics, the
    pairwise comparisons, the task ids computed in this run and those reused from an earlier
    one, and the files written."""

    out: Path
    rows: list[dict[str, Any]]
    cells: list[dict[str, Any]]
    comparisons: list[dict[str, Any]]
    computed: list[str]
    reused: list[str]
    files: list[Path]


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, initial: int, enabled: bool):
    if not enabled:
        return _NoBar()
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, unit="task", desc="compare", dynamic_ncols=True)


# --- building a comparison -----------------------------------------------------------------
def _positive_int(field_name: str, value, allow_none: bool = False):
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(field_name, f"expected a positive integer, got {value!r}")
    return value


def prepare(task: str, policies: Sequence[str] | str = (), grid: Grid | Iterable | Mapping | None = None, *,
            out: str | Path, episodes: int = DEFAULT_EPISODES, seed: int = 0, max_steps: int | None = None,
            env_kwargs: Mapping[str, Any] | None = None, baseline: str | None = None,
            policy_file: str | Path | None = None, allow_pickle: bool = False) -> Comparison:
    """Validate everything and return a `Comparison`; writes nothing. ``policies``: names as
    ``--policies`` takes them (a list, or one comma-separated string), and/or ``policy_file``
    (`formation_mj.studies.contestants.load_policy_file`); ``allow_pickle`` lets SB3 zips (pickles)
    be loaded. `ConfigError` (naming the field) for an unknown task, policy or grid field, a
    bad value, a baseline that is not among the policies, or an --out that holds something
    else."""
    if task not in ENV_NAMES:
        raise ConfigError("--task", f"{task!r} is not one of {', '.join(ENV_NAMES)}")
    episodes = _positive_int("--episodes", episodes)
    max_steps = _positive_int("--max-steps", max_steps, allow_none=True)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError("--seed", f"expected a non-negative integer, got {seed!r}")
    grid = grid if isinstance(grid, Grid) else make_grid(grid)
    for name in grid.fields:  # an axis the task's world does not have would give equal cells
        inner = name[len(RANDOMIZE_PREFIX):] if name.startswith(RANDOMIZE_PREFIX) else name
        if task != "transport" and inner in PAYLOAD_AXES:
            raise ConfigError(f"--grid {name}", f"{task} carries no payload; the axes of a payload "
                                                f"({', '.join(PAYLOAD_AXES)}) apply to transport only")
    env_kwargs = dict(env_kwargs or {})
    preset = env_kwargs.get("preset", "nominal")
    if preset not in PRESETS:
        raise ConfigError("--preset", f"unknown preset {preset!r}; allowed: {', '.join(PRESETS)}")
    # every cell must give a valid env: build each cell's condition sampler
    for cell in grid.cells():
        kwargs = cell_env_kwargs(env_kwargs, cell)
        try:
            ConditionSampler(kwargs.get("preset", "nominal"), kwargs.get("conditions", {}),
                             kwargs.get("randomize", {}), effects=kwargs.get("effects", {}),
                             control_dt=kwargs.get("control_dt", ConditionSampler.control_dt),
                             supported=env_effects(task), runner=task)
        except ConfigError as err:
            where = ", ".join(f"{k} = {_show(v)}" for k, v in cell.items())
            raise ConfigError(f"grid ({where})", f"{err.field}: {err.message}") from None
    entries = parse_policy_names(policies) if isinstance(policies, str) else \
        [e for name in policies for e in parse_policy_names(name)]
    if policy_file is not None:
        entries += load_policy_file(policy_file)
    if not entries:
        raise ConfigError("--policies", "no policy given (--policies or --policy-file)")
    refs, origins = resolve_with_origins(entries, task, allow_pickle)
    checked = set()
    for ref in refs:  # every policy and every seed of a family loads and acts in the task's env
        key = (ref.label, ref.kind, ref.target, json.dumps(dict(ref.env_kwargs), sort_keys=True))
        if key not in checked:
            checked.add(key)
            where = origins[ref.label] + (f" ({ref.member})" if ref.member != ref.label else "")
            _check_applies(ref, task, env_kwargs, where)
    labels = list(group(refs))
    if baseline is None:
        baseline = next((r.label for r in refs if r.kind == "controller"), refs[0].label)
    elif baseline not in labels:
        raise ConfigError("--baseline", f"{baseline!r} is not one of the policies: {', '.join(labels)}")
    comparison = Comparison(task, refs, grid, episodes, seed, max_steps, env_kwargs, Path(out), baseline)
    comparison._check_out()
    return comparison


def compare(task: str, policies: Sequence[str] | str = (), grid=None, *, out: str | Path,
            episodes: int = DEFAULT_EPISODES, seed: int = 0, max_steps: int | None = None,
            env_kwargs: Mapping[str, Any] | None = None, baseline: str | None = None, workers: int = 0,
            ray: str | None = None, progress: bool = False, ray_init: Mapping[str, Any] | None = None,
            policy_file: str | Path | None = None, allow_pickle: bool = False) -> CompareResult:
    """`prepare` and `Comparison.run` in one call; see the module docstring."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ConfigError("--workers", f"expected a non-negative integer, got {workers!r}")
    comparison = prepare(task, policies, grid, out=out, episodes=episodes, seed=seed,
                         max_steps=max_steps, env_kwargs=env_kwargs, baseline=baseline,
                         policy_file=policy_file, allow_pickle=allow_pickle)
    return comparison.run(workers=workers, ray=ray, progress=progress, ray_init=ray_init)
