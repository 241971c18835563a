"""Compare policies over a grid of conditions, episode by episode (``formation-mj compare``).

A comparison runs every policy (registered analytical controllers by name, SB3 model files,
shipped policies by name) on every cell of a grid over condition axes — by default floor
friction μ ∈ {1.0, 0.3, 0.1, 0.05} × battery ``voltage_scale`` ∈ {1.0, 0.7, 0.5, 0.35} — for
K episodes per cell, and reports per-episode metrics, per-cell means with intervals, and
paired differences against a baseline.

**Common random numbers.** Episode j of every cell and every policy is reset with seed
``seed + j``: the same start perturbation, the same randomization draws and the same noise
sequence wherever the policies' actions do not change them. Differences between policies are
therefore paired (`formation_mj.rl.stats.paired_difference`), and differences between cells
come from the conditions, not from other starts. A task's seeds depend only on the episode
index, never on the worker or the order tasks run in, so in-process, worker-process and Ray
runs give the same ``episodes.csv``.

**Tasks.** One task = one policy on one cell: `run_task` builds the cell's env, the policy,
and calls `formation_mj.rl.evaluation.evaluate` once per episode (so that each episode's drawn
conditions — its torque scale, for the energy — can be read from the env). Each finished
task is written atomically to ``DIR/tasks/p<policy>_c<cell>.json`` by the driving process;
``DIR/manifest.json`` holds the comparison's arguments. Run again into the same DIR, only
the missing tasks are computed; other arguments are refused (`ConfigError`).

**Per-episode metrics** (`episode_row`; records of `formation_mj.rl.evaluation.run_episode`):

- ``rms_error``, ``max_error`` [m]: place error over the last half of the episode (all robots);
- ``time_to_5cm`` [s]: when every robot came within 5 cm for good (empty: never);
- ``success``: the episode ran to its end (time limit or ``max_steps``), no divergence, no
  collision, no flip, box not dropped;
- ``payload_dropped``, ``drop_time`` [s] (empty: no drop, or no box on the kinematic backend);
- ``collisions``: 1 if the episode ended on a collision (the env terminates on the first);
- ``saturated_fraction``: fraction of motor steps with a saturated motor (robots' mean);
- ``control_effort``: mean over steps, robots and both components of the squared action
  (the env's normalized actions in [-1, 1]; what transport_v0's ``w_control`` weighs);
- ``energy`` [J]: electrical energy Σ_k Σ_motors V·I·Δt with I = (V − K ω)/R' from the
  recorded terminal voltage V at the end of step k, the wheel speed ω at that instant and
  the robot's `MotorSpec` at the episode's torque scale (R' = R / torque_scale, K =
  V_nom/ω_0); negative terms (braking that feeds power back) count (`episode_energy`). On
  the kinematic backend the voltage is K ω, so the energy is 0 (the ideal model has no
  load);
- ``max_tilt`` [rad] of the box (empty without a box); ``return`` (team reward summed).

For the statistics, an episode that never came within 5 cm counts with its duration as
``time_to_5cm`` (a lower bound), so that "never" does not drop out of the mean.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from formation_mj.envs.presets import CHANNEL_FIELDS, PRESETS, RANDOMIZABLE, ConditionSampler
from formation_mj.errors import ConfigError
from formation_mj.physics.conditions import Conditions
from formation_mj.resources import shipped_policy_path
from formation_mj.rl import compare_report, stats
from formation_mj.rl.compare_report import METRICS, atomic_write, metric_values
from formation_mj.rl.evaluation import ENV_NAMES, evaluate, make_env
from formation_mj.rl.tasks import run_tasks

MANIFEST_FILE = "manifest.json"
TASKS_DIR = "tasks"
LOG_FILE = "log.txt"
MANIFEST_VERSION = 1

DEFAULT_GRID: tuple[tuple[str, tuple], ...] = (
    ("floor_friction", (1.0, 0.3, 0.1, 0.05)),
    ("voltage_scale", (1.0, 0.7, 0.5, 0.35)),
)
# Fields a grid axis may set: every Conditions field, the channel effects, a randomization
# range ("randomize.<field>", values low:high) and the preset.
CONDITION_AXES = tuple(f for f in Conditions.__dataclass_fields__) + tuple(CHANNEL_FIELDS)
STRING_AXES = ("cone", "speed_loop", "preset")
RANDOMIZE_PREFIX = "randomize."
# Keywords of a model's training env that define its observation/action interface: a model
# is run in the comparison's env with these taken from its train_config.json.
INTERFACE_KEYS = ("action_mode", "k_neighbors")


METRIC_NAMES = tuple(m.name for m in METRICS)
ROW_COLUMNS = ("policy", "cell", "episode", "seed")  # then the axes, then these:
ROW_TAIL = ("end", "length", "duration") + METRIC_NAMES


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
    if name.startswith(RANDOMIZE_PREFIX):
        inner = name[len(RANDOMIZE_PREFIX):]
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
            ConditionSampler(randomize={name[len(RANDOMIZE_PREFIX):]: value})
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
    path = Path(path)
    try:
        table = tomllib.loads(path.read_text())
    except OSError as err:
        raise ConfigError("--grid-file", f"{path}: cannot read ({err.strerror})") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError("--grid-file", f"{path}: not TOML ({err})") from None
    table = table.get("grid", table)
    out = []
    for name, values in table.items():
        if name == "randomize" and isinstance(values, dict):
            out.extend((RANDOMIZE_PREFIX + k, v) for k, v in values.items())
        else:
            out.append((name, values))
    return out


def cell_env_kwargs(base: Mapping[str, Any], cell: Mapping[str, Any]) -> dict[str, Any]:
    """The env keywords of one cell: ``base`` with the cell's values put into
    ``conditions``, ``randomize`` or ``preset``."""
    kwargs = copy.deepcopy(dict(base))
    conditions = dict(kwargs.get("conditions", {}))
    randomize = dict(kwargs.get("randomize", {}))
    for name, value in cell.items():
        if name == "preset":
            kwargs["preset"] = value
        elif name.startswith(RANDOMIZE_PREFIX):
            randomize[name[len(RANDOMIZE_PREFIX):]] = tuple(value)
        else:
            conditions[name] = int(value) if name in ("action_delay", "solver_iterations") else value
    if conditions:
        kwargs["conditions"] = conditions
    if randomize:
        kwargs["randomize"] = randomize
    return kwargs


# --- policies ------------------------------------------------------------------------------
@dataclass(frozen=True)
class PolicyRef:
    """A policy of the comparison: ``kind`` "controller" (``target`` its registered name)
    or "model" (``target`` the model file's absolute path, ``sha256`` its content, and
    ``env_kwargs`` the interface keywords from its training run)."""

    label: str
    kind: str
    target: str
    sha256: str = ""
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)

    def as_json(self) -> dict[str, Any]:
        return {"label": self.label, "kind": self.kind, "target": self.target,
                "sha256": self.sha256, "env_kwargs": dict(self.env_kwargs)}


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _model_label(path: Path) -> str:
    return path.parent.name if path.stem == "model" and path.parent.name else path.stem


def resolve_policy(name: str, task: str, env_kwargs: Mapping[str, Any]) -> PolicyRef:
    """A `PolicyRef` from a name: ``LABEL=PATH`` or a path (an SB3 model file or run
    folder), a registered controller, or a shipped policy (`shipped_policy_path`). The
    policy is built once in the task's env to check that it applies (`ConfigError` if
    not)."""
    from formation_mj.control.controllers import CONTROLLERS

    field_name = f"--policies {name}"
    label, _, target = name.partition("=") if "=" in name else ("", "", name)
    label, target = label.strip(), target.strip()
    if not target:
        raise ConfigError("--policies", f"{name!r}: an empty policy name")
    if not label and target in CONTROLLERS:
        ref = PolicyRef(target, "controller", target)
    else:
        path = shipped_policy_path(target) if "/" not in target and "\\" not in target else None
        if path is None:
            candidate = Path(target)
            if candidate.is_dir():
                candidate = candidate / "model.zip"
            elif not candidate.exists() and candidate.with_suffix(".zip").is_file():
                candidate = candidate.with_suffix(".zip")
            path = candidate if candidate.is_file() else None
        if path is None:
            raise ConfigError(field_name, f"unknown policy: not a registered controller "
                                          f"({', '.join(CONTROLLERS)}), a shipped policy or a "
                                          f"model file")
        path = path.resolve()
        config = _train_config(path, field_name)
        trained_on = config.get("env_name")
        if trained_on is not None and trained_on != task:
            raise ConfigError(field_name, f"the model was trained on {trained_on!r}, not {task!r}")
        interface = {k: v for k, v in dict(config.get("env_kwargs", {})).items()
                     if k in INTERFACE_KEYS and k not in env_kwargs}
        ref = PolicyRef(label or _model_label(path), "model", str(path), _sha256(path), interface)
    _check_applies(ref, task, env_kwargs, field_name)
    return ref


def _train_config(path: Path, field_name: str) -> dict:
    from formation_mj.rl.training import load_config

    try:
        return load_config(path)
    except (OSError, ValueError) as err:
        raise ConfigError(field_name, f"cannot read the model's train_config.json ({err})") from None


def _check_applies(ref: PolicyRef, task: str, env_kwargs: Mapping[str, Any], field_name: str) -> None:
    env = make_env(task, **{**dict(env_kwargs), **dict(ref.env_kwargs)})
    try:
        build_policy(ref, env)
    except ConfigError as err:
        raise ConfigError(field_name, f"does not apply to {task}: {err}") from None
    finally:
        env.close()


_MODELS: dict[str, Any] = {}


def _load_model(path: str):
    """The SB3 model at ``path``, loaded once per process (torch limited to one thread, so
    that its sums are the same in every process: identical results in-process and on
    workers)."""
    if path not in _MODELS:
        import torch

        torch.set_num_threads(1)
        from formation_mj.rl.training import load_policy

        _MODELS[path] = load_policy(path)
    return _MODELS[path]


def build_policy(ref: PolicyRef, env):
    """The `formation_mj.rl.policies.Policy` of ``ref`` acting in ``env``."""
    from formation_mj.rl.policies import from_sb3, make

    if ref.kind == "controller":
        return make(ref.target, env)
    model = _load_model(ref.target)
    policy = from_sb3(model, env)
    base = policy.task.base
    space = base.observation_space(base.possible_agents[0]) if policy.task.multi_agent \
        else base.observation_space
    expected = getattr(getattr(model, "observation_space", None), "shape", None)
    if expected is not None and tuple(expected) != tuple(space.shape):
        raise ConfigError("policy.model", f"the model observes shape {tuple(expected)}, the env "
                                          f"gives {tuple(space.shape)}")
    return policy


# --- one task ------------------------------------------------------------------------------
def task_id(policy_index: int, cell_index: int) -> str:
    return f"p{policy_index:02d}_c{cell_index:03d}"


def episode_energy(records: Mapping[str, np.ndarray], motor, torque_scale: float,
                   final_wheel_speed: np.ndarray | None = None) -> float:
    """Σ_k Σ_motors V_k·I_k·Δt_k [J], I_k = (V_k − K ω_{k+1})/(R / torque_scale).

    V_k is the voltage the simulator reports for step k — the terminal voltage in the state
    at the end of the step — so it is paired with the wheel speed at that same instant,
    ω_{k+1} (the next record's, and ``final_wheel_speed`` [N, 2] after the last step; the
    last recorded one when it is not given). Δt_k = t_{k+1} − t_k [s]. Each step is counted
    as if that power held over it (a rectangle rule on the end-of-step state)."""
    voltage = np.asarray(records["voltage"], dtype=float)
    if voltage.size == 0:
        return 0.0
    speed = np.asarray(records["wheel_speed"], dtype=float)
    last = speed[-1:] if final_wheel_speed is None else np.asarray(final_wheel_speed, dtype=float)[None]
    after = np.concatenate([speed[1:], last])
    t = np.asarray(records["t"], dtype=float)
    dt = np.diff(np.append(t, float(records["final_t"])))
    k = motor.motor_constant
    r = motor.resistance / torque_scale
    power = voltage * (voltage - k * after) / r  # [T, N, 2] W
    return float(np.sum(power.sum(axis=(1, 2)) * dt))


def episode_row(episode: Mapping[str, Any], motor, torque_scale: float,
                final_wheel_speed: np.ndarray | None = None) -> dict[str, Any]:
    """The per-episode metrics (module docstring) of one `run_episode` result (with
    records); ``motor`` the robots' `MotorSpec`, ``torque_scale`` the episode's, and
    ``final_wheel_speed`` [N, 2] rad/s after the last step (for `episode_energy`)."""
    m = episode["metrics"]
    records = episode["records"]
    dropped = m.get("payload_dropped")
    diverged = episode.get("diverged") is not None
    finished = episode["end"] in ("truncated", "max_steps")
    action = np.asarray(records["action"], dtype=float)
    return {
        "end": episode["end"],
        "length": int(episode["length"]),
        "duration": float(records["final_t"]),
        "rms_error": float(m["rms_error"]),
        "max_error": float(m["max_error"]),
        "time_to_5cm": m.get("time_to_5cm"),
        "success": int(finished and not diverged and not dropped),
        "payload_dropped": None if dropped is None else int(dropped),
        "drop_time": m.get("payload_drop_time"),
        "collisions": int(episode["end"] == "collision"),
        "saturated_fraction": float(m["saturated_fraction"]),
        "control_effort": float(np.mean(action ** 2)) if action.size else 0.0,
        "energy": episode_energy(records, motor, torque_scale, final_wheel_speed),
        "max_tilt": m.get("payload_max_tilt"),
        "return": float(episode["return"]),
    }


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
        for j in range(spec["episodes"]):
            seed = spec["seed"] + j
            result = evaluate(policy, episodes=1, seed=seed, max_steps=spec["max_steps"])
            episode = result["per_episode"][0]
            conditions = policy.task.base.episode.physics  # this episode's draw
            # the simulator still holds the state after the last step (meaningless after a
            # divergence: then the last recorded speed stands in)
            final_speed = None if episode["diverged"] is not None else \
                np.array(policy.task.base.sim.wheel_speeds(), dtype=float)[policy.task.agent_robots]
            row = {"policy": ref.label, "cell": spec["cell"], "episode": j, "seed": seed,
                   **spec["axes"]}
            row.update(episode_row(episode, policy.task.robot.motor, conditions.torque_scale,
                                   final_speed))
            rows.append(row)
    finally:
        env.close()
    return {"id": spec["id"], "policy": ref.label, "cell": spec["cell"], "rows": rows,
            "seconds": time.perf_counter() - start}


# --- the comparison ------------------------------------------------------------------------
def _normal(value):
    return json.loads(json.dumps(value))


@dataclass
class Comparison:
    """A validated comparison (nothing written yet); `run` computes what is missing."""

    task: str
    policies: list[PolicyRef]
    grid: Grid
    episodes: int
    seed: int
    max_steps: int | None
    env_kwargs: dict[str, Any]
    out: Path
    baseline: str
    resamples: int = stats.DEFAULT_RESAMPLES

    @property
    def cells(self) -> list[dict[str, Any]]:
        return self.grid.cells()

    def manifest(self) -> dict[str, Any]:
        """What must match for a resumed run to reuse the task files."""
        return _normal({"version": MANIFEST_VERSION, "task": self.task,
                        "policies": [p.as_json() for p in self.policies],
                        "grid": self.grid.as_json(), "episodes": self.episodes,
                        "seed": self.seed, "max_steps": self.max_steps,
                        "env_kwargs": self.env_kwargs})

    def _axis_values(self, cell: Mapping[str, Any]) -> dict[str, Any]:
        return {k: _show(v) if isinstance(v, tuple) else v for k, v in cell.items()}

    def task_specs(self) -> list[dict[str, Any]]:
        """Every (policy, cell) task as plain data, policies outer, cells inner."""
        specs = []
        for pi, ref in enumerate(self.policies):
            base = {**self.env_kwargs, **dict(ref.env_kwargs)}
            for ci, cell in enumerate(self.cells):
                specs.append({"id": task_id(pi, ci), "task": self.task, "policy": ref.as_json(),
                              "cell": ci, "axes": self._axis_values(cell),
                              "env_kwargs": cell_env_kwargs(base, cell),
                              "episodes": self.episodes, "seed": self.seed,
                              "max_steps": self.max_steps})
        return specs

    @property
    def tasks_dir(self) -> Path:
        return self.out / TASKS_DIR

    def _check_out(self) -> None:
        """Refuse an --out that is a file, a folder of other things, or another comparison."""
        out = self.out
        if out.exists() and not out.is_dir():
            raise ConfigError("--out", f"{out} is not a folder")
        manifest = out / MANIFEST_FILE
        if manifest.is_file():
            try:
                old = json.loads(manifest.read_text())
            except (OSError, ValueError) as err:
                raise ConfigError("--out", f"{manifest}: unreadable ({err})") from None
            new = self.manifest()
            if old != new:
                keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
                raise ConfigError("--out", f"{out} holds a comparison with other arguments "
                                           f"(different: {', '.join(keys)}); give another --out "
                                           f"or delete that folder to start over")
        elif out.is_dir() and any(out.iterdir()):
            raise ConfigError("--out", f"{out} is not empty and holds no comparison "
                                       f"({MANIFEST_FILE}); give a new or empty folder")

    def done(self) -> set[str]:
        """Ids of the tasks whose result file exists and is readable."""
        found = set()
        if self.tasks_dir.is_dir():
            for path in self.tasks_dir.glob("p*_c*.json"):
                try:
                    json.loads(path.read_text())
                except (OSError, ValueError):
                    continue  # a torn file from another tool: recompute
                found.add(path.stem)
        return found

    def run(self, workers: int = 0, ray: str | None = None, progress: bool = True,
            ray_init: Mapping[str, Any] | None = None) -> "CompareResult":
        """Compute the missing tasks (in-process, on ``workers`` processes, or on Ray at
        ``ray`` = "auto"/"local" or an address), then write episodes.csv, cells.csv,
        report.md and heatmaps/ (`formation_mj.rl.compare_report`)."""
        self._check_out()
        self.tasks_dir.mkdir(parents=True, exist_ok=True)
        atomic_write(self.out / MANIFEST_FILE, json.dumps(self.manifest(), indent=2) + "\n")
        specs = self.task_specs()
        done = self.done()
        pending = [s for s in specs if s["id"] not in done]
        computed: list[str] = []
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
            log.close()
        rows = self.load_rows()
        cells = cell_statistics(self, rows)
        files = compare_report.write_all(self, rows, cells)
        return CompareResult(self.out, rows, cells, computed, sorted(done & {s["id"] for s in specs}), files)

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


@dataclass
class CompareResult:
    """What `Comparison.run` produced: the folder, the episode rows, the cell statistics,
    the task ids computed in this run and those reused from an earlier one, and the files
    written."""

    out: Path
    rows: list[dict[str, Any]]
    cells: list[dict[str, Any]]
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


# --- statistics per cell -------------------------------------------------------------------
def cell_statistics(comparison: Comparison, rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One record per (policy, cell, metric): ``n``, ``mean`` with its 95 % interval
    (bootstrap; Wilson for 0/1 metrics) and, for every policy but the baseline, the paired
    difference policy − baseline over the same episodes with its bootstrap interval."""
    by_key: dict[tuple[str, int], list[Mapping[str, Any]]] = {}
    for row in rows:
        by_key.setdefault((row["policy"], row["cell"]), []).append(row)
    out = []
    for ci, cell in enumerate(comparison.cells):
        axes = comparison._axis_values(cell)
        base_rows = sorted(by_key.get((comparison.baseline, ci), []), key=lambda r: r["episode"])
        for ref in comparison.policies:
            mine = sorted(by_key.get((ref.label, ci), []), key=lambda r: r["episode"])
            for metric in METRICS:
                values = metric_values(mine, metric.name)
                if metric.binary:
                    est = stats.rate(values)
                else:
                    est = stats.bootstrap_mean(values, resamples=comparison.resamples,
                                               seed=comparison.seed)
                record = {"policy": ref.label, "cell": ci, **axes, "metric": metric.name,
                          "n": est.n, "mean": est.mean, "ci_low": est.low, "ci_high": est.high,
                          "baseline": comparison.baseline, "diff_n": None, "diff_mean": None,
                          "diff_low": None, "diff_high": None}
                if ref.label != comparison.baseline and base_rows:
                    diff = stats.paired_difference(values, metric_values(base_rows, metric.name),
                                                   resamples=comparison.resamples,
                                                   seed=comparison.seed)
                    record.update(diff_n=diff.n, diff_mean=diff.mean, diff_low=diff.low,
                                  diff_high=diff.high)
                out.append(record)
    return out


# --- building a comparison -----------------------------------------------------------------
def _positive_int(field_name: str, value, allow_none: bool = False):
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(field_name, f"expected a positive integer, got {value!r}")
    return value


def prepare(task: str, policies: Sequence[str], grid: Grid | Iterable | Mapping | None = None, *,
            out: str | Path, episodes: int = 10, seed: int = 0, max_steps: int | None = None,
            env_kwargs: Mapping[str, Any] | None = None, baseline: str | None = None,
            resamples: int = stats.DEFAULT_RESAMPLES) -> Comparison:
    """Validate everything and return a `Comparison`; writes nothing. `ConfigError`
    (naming the field) for an unknown task, policy or grid field, a bad value, a baseline
    that is not among the policies, or an --out that holds something else."""
    if task not in ENV_NAMES:
        raise ConfigError("--task", f"{task!r} is not one of {', '.join(ENV_NAMES)}")
    episodes = _positive_int("--episodes", episodes)
    max_steps = _positive_int("--max-steps", max_steps, allow_none=True)
    resamples = _positive_int("--resamples", resamples)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError("--seed", f"expected a non-negative integer, got {seed!r}")
    grid = grid if isinstance(grid, Grid) else make_grid(grid)
    env_kwargs = dict(env_kwargs or {})
    preset = env_kwargs.get("preset", "nominal")
    if preset not in PRESETS:
        raise ConfigError("--preset", f"unknown preset {preset!r}; allowed: {', '.join(PRESETS)}")
    # every cell must give a valid env: build each cell's condition sampler
    for cell in grid.cells():
        kwargs = cell_env_kwargs(env_kwargs, cell)
        try:
            ConditionSampler(kwargs.get("preset", "nominal"), kwargs.get("conditions", {}),
                             kwargs.get("randomize", {}))
        except ConfigError as err:
            where = ", ".join(f"{k} = {_show(v)}" for k, v in cell.items())
            raise ConfigError(f"grid ({where})", f"{err.field}: {err.message}") from None
    names = [p for p in policies]
    if not names:
        raise ConfigError("--policies", "no policy given")
    refs = [resolve_policy(name, task, env_kwargs) for name in names]
    labels = [r.label for r in refs]
    for label in labels:
        if labels.count(label) > 1:
            raise ConfigError("--policies", f"{label!r} appears twice (name a model LABEL=PATH)")
    if baseline is None:
        baseline = next((r.label for r in refs if r.kind == "controller"), refs[0].label)
    elif baseline not in labels:
        raise ConfigError("--baseline", f"{baseline!r} is not one of the policies: {', '.join(labels)}")
    comparison = Comparison(task, refs, grid, episodes, seed, max_steps, env_kwargs, Path(out),
                            baseline, resamples)
    comparison._check_out()
    return comparison


def compare(task: str, policies: Sequence[str], grid=None, *, out: str | Path, episodes: int = 10,
            seed: int = 0, max_steps: int | None = None, env_kwargs: Mapping[str, Any] | None = None,
            baseline: str | None = None, workers: int = 0, ray: str | None = None,
            progress: bool = False, resamples: int = stats.DEFAULT_RESAMPLES,
            ray_init: Mapping[str, Any] | None = None) -> CompareResult:
    """`prepare` and `Comparison.run` in one call; see the module docstring."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ConfigError("--workers", f"expected a non-negative integer, got {workers!r}")
    comparison = prepare(task, policies, grid, out=out, episodes=episodes, seed=seed,
                         max_steps=max_steps, env_kwargs=env_kwargs, baseline=baseline,
                         resamples=resamples)
    return comparison.run(workers=workers, ray=ray, progress=progress, ray_init=ray_init)
