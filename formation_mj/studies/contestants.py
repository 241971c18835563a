"""The policies a comparison runs: who they are, with which parameters, seeing what.

A contestant is one row of a comparison's report. It is

- an **analytical controller** (a registered name of
  `formation_mj.control.controllers.CONTROLLERS`), with the paper's parameter set (the
  defaults of `formation_mj.rl.policies.make`), a parameter set given in a policy file
  (``params = {eta_v = 40}``), or a **shipped parameter set** by name
  (``assets/params/<name>/params.toml``, written by ``formation-mj tune``); or
- a **learned policy**: an SB3 model file, a training run folder, or a shipped policy by
  name — and a **family** when it was trained with several seeds (a folder holding
  ``seed_<s>/model.zip`` for each seed: what ``formation-mj train --seeds`` writes, and how
  the shipped families are laid out). A family is one row of the report; every seed is run
  on every episode (`PolicyRef.train_seed`), and its intervals are over seeds and episodes
  (`formation_mj.studies.stats`).

Each contestant states what it **observes** (``observe``):

- ``"truth"``: the env's global state, ``env.state()`` (robot poses and velocities,
  noise-free) — a centralized controller on true poses;
- ``"observations"``: each robot's own observation from the env, with its sensor noise,
  channel delay and loss — what a learned policy always sees. An analytical controller
  then rebuilds what its law needs from that observation and the task definition (say which
  in `OBSERVE_NOTES`).

Both forms of naming work on the command line: ``--policies NAME,LABEL=NAME,…`` and
``--policy-file FILE``, a TOML file of ``[[policy]]`` tables::

    [[policy]]
    label = "s000_paper"                  # the report's row
    controller = "s000_saturated_tracking"
    observe = "truth"

    [[policy]]
    label = "s000_tuned"
    controller = "s000_saturated_tracking_tuned"   # a shipped parameter set
    observe = "observations"

    [[policy]]
    label = "s000_eta40"
    controller = "s000_saturated_tracking"
    params = {eta_v = 40}                 # on top of the paper's set

    [[policy]]
    label = "ppo_nominal"
    model = "ppo_transport_nominal"       # a shipped policy (a family), a run folder or a file

Bad input raises `ConfigError` naming the file (or option), the field and what is allowed.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from formation_mj.errors import ConfigError
from formation_mj.resources import (
    PARAM_SET_FILE,
    policy_file,
    shipped_param_set,
    shipped_param_sets,
    shipped_policy_members,
)
from formation_mj.validation import read_toml_file

OBSERVE = ("truth", "observations")
POLICY_KEYS = ("label", "controller", "model", "params", "observe")
# Keywords of a model's training env that define its observation/action interface: a model
# is run in the comparison's env with these taken from its train_config.json.
INTERFACE_KEYS = ("action_mode", "k_neighbors")
# What an analytical controller acting on observations rebuilds, per task (the report
# prints it beside the row).
OBSERVE_NOTES = {
    "transport": "each robot's pose rebuilt from its own observation and the task: θ_i = θ_0(t) − "
                 "heading_error_i, p_i = B_i(t) − R(θ_i)·place_error_i; (v, ω) its measured ones",
    "tracking": "the pose rebuilt from the observation and the reference: θ = θ_d(t) − heading_error, "
                "p = p_d(t) − R(θ)·position_error; (v, ω) the measured ones",
    "follow": "each follower runs its law in its own frame on its own observation: the predecessor's "
              "range, bearing and relative heading, the predecessor's (v, ω) as broadcast over the "
              "channel, its own measured (v, ω)",
}
MAX_POLICY_FILE = 1 << 20  # [bytes]: a policy file is a few lines


@dataclass(frozen=True)
class PolicyRef:
    """One policy of a comparison (one seed of a family).

    Attributes:
        label: the report's row (shared by every seed of a family).
        kind: ``"controller"`` (``target`` its registered name) or ``"model"`` (``target`` the
            model file's absolute path, ``sha256`` its content, ``env_kwargs`` the interface
            keywords of its training run).
        params: controller parameters on top of the paper's set (analytical only).
        param_set: the name of the shipped parameter set they came from ("" if none).
        observe: ``"truth"`` or ``"observations"`` (module docstring).
        train_seed: the model's training seed (None for a controller).
        physics_timestep: [s] the physics step the model was trained on (None: unknown, or a
            controller).
        allow_pickle: the model is an SB3 zip (a pickle) the user allowed to be loaded.
    """

    label: str
    kind: str
    target: str
    sha256: str = ""
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    params: Mapping[str, Any] = field(default_factory=dict)
    param_set: str = ""
    observe: str = "truth"
    train_seed: int | None = None
    physics_timestep: float | None = None
    allow_pickle: bool = False

    @property
    def learned(self) -> bool:
        return self.kind == "model"

    @property
    def member(self) -> str:
        """A name unique among the comparison's policies: the label, with ``@seed_<s>`` for a
        learned policy's seed."""
        return self.label if self.train_seed is None else f"{self.label}@seed_{self.train_seed}"

    def as_json(self) -> dict[str, Any]:
        return {"label": self.label, "kind": self.kind, "target": self.target, "sha256": self.sha256,
                "env_kwargs": dict(self.env_kwargs), "params": dict(self.params),
                "param_set": self.param_set, "observe": self.observe, "train_seed": self.train_seed,
                "physics_timestep": self.physics_timestep, "allow_pickle": self.allow_pickle}


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# --- parameter sets ------------------------------------------------------------------------
def load_param_set(path: str | Path, where: str = "") -> dict[str, Any]:
    """A parameter set file (``params.toml``: ``controller``, ``task``, ``[params]`` and
    anything else as its record) as a dict; `ConfigError` naming the file and the field."""
    from formation_mj.control.controllers import CONTROLLERS

    path = Path(path)
    label = where or str(path)
    table = _read_toml(path, label)
    for key in ("controller", "params"):
        if key not in table:
            raise ConfigError(f"{label}: {key}", "missing; a parameter set names its controller and "
                                                 "gives a [params] table")
    if table["controller"] not in CONTROLLERS:
        raise ConfigError(f"{label}: controller", f"unknown controller {table['controller']!r}; "
                                                  f"allowed: {', '.join(CONTROLLERS)}")
    if not isinstance(table["params"], dict):
        raise ConfigError(f"{label}: params", "expected a table of numbers")
    return table


def check_params(controller: str, params: Mapping[str, Any], where: str) -> dict[str, float]:
    """``params`` checked against ``controller``'s declared `Param` ranges: an unknown name
    or a value outside its range raises `ConfigError` naming ``where.<name>``."""
    from formation_mj.control.controllers import CONTROLLERS

    declared = CONTROLLERS[controller].PARAMS
    out = {}
    for name, value in params.items():
        if name not in declared:
            raise ConfigError(f"{where}.{name}", f"not a parameter of {controller}; allowed: "
                                                 f"{', '.join(declared) or '(none)'}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}.{name}", f"expected a number, got {value!r}")
        out[name] = declared[name].read(f"{where}.{name}", value)
    return out


# --- files -----------------------------------------------------------------------------------
def _read_toml(path: Path, label: str) -> dict[str, Any]:
    return read_toml_file(path, "", f"policy or parameter file ({label})", MAX_POLICY_FILE)


def load_policy_file(path: str | Path) -> list[dict[str, Any]]:
    """The ``[[policy]]`` tables of a policy file, checked for their keys (module
    docstring); `ConfigError` naming the file, the entry and the field."""
    path = Path(path)
    table = read_toml_file(path, "--policy-file", "TOML file of [[policy]] tables", MAX_POLICY_FILE)
    unknown = [k for k in table if k != "policy"]
    if unknown:
        raise ConfigError(f"{path}: {unknown[0]}", "unknown key; a policy file holds [[policy]] tables")
    entries = table.get("policy")
    if not isinstance(entries, list) or not entries or not all(isinstance(e, dict) for e in entries):
        raise ConfigError(f"{path}: policy", "expected one or more [[policy]] tables")
    for k, entry in enumerate(entries):
        where = f"{path}: policy[{k}]"
        for key in entry:
            if key not in POLICY_KEYS:
                raise ConfigError(f"{where}.{key}", f"unknown key; allowed: {', '.join(POLICY_KEYS)}")
        if ("controller" in entry) == ("model" in entry):
            raise ConfigError(where, "give exactly one of controller (a registered controller or "
                                     "shipped parameter set) or model (a shipped policy, run folder "
                                     "or model file)")
        for key in ("label", "controller", "model", "observe"):
            if key in entry and (not isinstance(entry[key], str) or not entry[key].strip()):
                raise ConfigError(f"{where}.{key}", f"expected a non-empty string, got {entry[key]!r}")
        if "params" in entry and not isinstance(entry["params"], dict):
            raise ConfigError(f"{where}.params", "expected a table, e.g. params = {eta_v = 40}")
        if "params" in entry and "model" in entry:
            raise ConfigError(f"{where}.params", "only an analytical controller takes parameters")
    return [dict(e, where=f"{path}: policy[{k}]") for k, e in enumerate(entries)]


def parse_policy_names(text: str) -> list[dict[str, Any]]:
    """``--policies`` (comma-separated ``NAME`` or ``LABEL=NAME``) as policy entries."""
    entries = []
    for name in text.split(","):
        name = name.strip()
        label, _, target = name.partition("=") if "=" in name else ("", "", name)
        label, target = label.strip(), target.strip()
        if not target:
            raise ConfigError("--policies", f"{name!r}: an empty policy name")
        entry = {"target": target, "where": f"--policies {name}"}
        if label:
            entry["label"] = label
        entries.append(entry)
    return entries


# --- resolving -------------------------------------------------------------------------------
def _seed_folders(root: Path, where: str) -> list[Path]:
    """The policy files of the ``seed_<s>`` folders of a family folder, sorted by seed; a
    seed folder without a policy is refused (a family with a missing seed cannot be scored
    over its seeds)."""
    seeds = sorted((int(d.name[5:]), d) for d in root.iterdir()
                   if d.is_dir() and d.name.startswith("seed_") and d.name[5:].isdigit())
    files = [policy_file(d) for _, d in seeds]
    missing = [d.name for (_, d), file in zip(seeds, files) if file is None]
    if missing:
        raise ConfigError(where, f"{root}: {', '.join(missing)} of the family has no policy (policy.json "
                                 f"or model.zip); every seed folder needs one (or remove the folder)")
    return [file for file in files if file is not None]  # all of them: none is missing


def _model_files(target: str, where: str) -> list[Path] | None:
    """The policy files named by ``target``: a shipped policy (its seeds), a folder holding
    ``seed_<s>/`` policies (a family), a run folder (its ``policy.json`` or ``model.zip``) or
    a file; None if none."""
    if "/" not in target and "\\" not in target:
        from formation_mj.resources import POLICY_DIRS

        for folder in POLICY_DIRS:
            if (folder / target).is_dir():
                seeds = _seed_folders(folder / target, where)
                if seeds:
                    return seeds
        members = shipped_policy_members(target)
        if members:
            return members
    path = Path(target)
    if path.is_dir():
        seeds = _seed_folders(path, where)
        if seeds:
            return seeds
        found = policy_file(path)
        return None if found is None else [found]
    if not path.exists() and path.with_suffix(".zip").is_file():
        path = path.with_suffix(".zip")
    return [path] if path.is_file() else None


def _policy_digest(path: Path) -> str:
    """sha256 of what the policy is made of: the safe format's three files, or the file."""
    from formation_mj.rl.policy_files import SAFE_FILE, SAFE_FILES

    parts = ([path.parent / n for n in SAFE_FILES if (path.parent / n).is_file()]
             if path.name == SAFE_FILE else [path])
    digest = hashlib.sha256()
    for part in parts:
        digest.update(_sha256(part).encode())
    return digest.hexdigest()


def _train_config(path: Path, where: str) -> dict:
    from formation_mj.rl.training import load_config

    try:
        config = load_config(path)
    except (OSError, ValueError) as err:
        raise ConfigError(where, f"cannot read the model's train_config.json ({err})") from None
    if not isinstance(config, dict):
        raise ConfigError(where, f"{path.parent}/train_config.json: expected a JSON object")
    return config


def _trained_timestep(config: Mapping[str, Any]) -> float | None:
    """The physics step a run was trained on: recorded by `train_ppo`, or the env's default
    of the time for an older run (None: unknown)."""
    value = config.get("physics_timestep")
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _default_label(target: str, files: list[Path]) -> str:
    if "/" not in target and "\\" not in target and not target.endswith((".zip", ".json")):
        return target
    first = files[0]
    if len(files) > 1:
        return first.parent.parent.name
    return first.parent.name if first.stem in ("model", "policy") and first.parent.name else first.stem


def resolve(entry: Mapping[str, Any], task: str, allow_pickle: bool = False) -> list[PolicyRef]:
    """The `PolicyRef` (one per training seed for a family) of one entry of
    `parse_policy_names` or `load_policy_file`. A model that is an SB3 zip (a pickle) is
    refused unless ``allow_pickle``."""
    from formation_mj.control.controllers import CONTROLLERS

    where = entry["where"]
    observe = entry.get("observe")
    if observe is not None and observe not in OBSERVE:
        raise ConfigError(f"{where}.observe", f"unknown value {observe!r}; allowed: {', '.join(OBSERVE)}")
    controller = entry.get("controller")
    model = entry.get("model")
    target = entry.get("target")
    if target is not None:  # from --policies: a controller, a parameter set or a model
        if target in CONTROLLERS or shipped_param_set(target) is not None:
            controller = target
        else:
            model = target
    if controller is not None:
        return [_controller_ref(entry, controller, observe, task, where)]
    # an entry names a target (parse_policy_names) or exactly one of controller and model
    # (load_policy_file): with no controller, it names a model
    assert model is not None
    files = _model_files(model, where)
    if files is None:
        raise ConfigError(where, f"unknown policy {model!r}: not a registered controller "
                                 f"({', '.join(CONTROLLERS)}), a shipped parameter set "
                                 f"({', '.join(shipped_param_sets()) or 'none'}), a shipped policy or "
                                 f"a model file / run folder")
    if observe == "truth":
        raise ConfigError(f"{where}.observe", "a learned policy acts on its own observations; allowed: "
                                              "observations")
    label = entry.get("label") or _default_label(model, files)
    refs = []
    for path in files:
        path = path.resolve()
        if path.suffix == ".zip" and not allow_pickle:
            from formation_mj.rl.training import PICKLE_WARNING

            raise ConfigError(where, f"{path} is an SB3 zip: {PICKLE_WARNING}; give a run folder in the safe "
                                     f"format (policy.json), or pass --allow-pickle for a file you trust")
        config = _train_config(path, where)
        trained_on = config.get("env_name")
        if trained_on is not None and trained_on != task:
            raise ConfigError(where, f"the model was trained on {trained_on!r}, not {task!r}")
        env_kwargs = config.get("env_kwargs", {})
        if not isinstance(env_kwargs, dict):
            raise ConfigError(where, f"{path.parent}/train_config.json: env_kwargs must be an object")
        interface = {k: v for k, v in env_kwargs.items() if k in INTERFACE_KEYS}
        seed = config.get("seed")
        seed = int(seed) if isinstance(seed, int) and not isinstance(seed, bool) else None
        if len(files) > 1 and seed is None:
            raise ConfigError(where, f"{path.parent}: a family's seed folder names no training seed "
                                     f"in its train_config.json")
        refs.append(PolicyRef(label, "model", str(path), _policy_digest(path), interface,
                              observe="observations", train_seed=seed,
                              physics_timestep=_trained_timestep(config),
                              allow_pickle=path.suffix == ".zip"))
    seeds = [r.train_seed for r in refs]
    if len(refs) > 1 and len(set(seeds)) != len(seeds):
        raise ConfigError(where, f"the family's seed folders repeat a training seed: {seeds}")
    return refs


def _controller_ref(entry, controller: str, observe: str | None, task: str, where: str) -> PolicyRef:
    from formation_mj.control.controllers import CONTROLLERS

    params: dict[str, Any] = {}
    param_set = ""
    name = controller
    if controller not in CONTROLLERS:
        path = shipped_param_set(controller)
        if path is None:
            raise ConfigError(f"{where}.controller", f"unknown controller or parameter set {controller!r}; "
                                                     f"allowed: {', '.join(CONTROLLERS)} or "
                                                     f"{', '.join(shipped_param_sets()) or 'no shipped set'}")
        record = load_param_set(path, f"{path.parent.name}/{PARAM_SET_FILE}")
        if record.get("task") not in (None, task):
            raise ConfigError(where, f"the parameter set {controller} was tuned for {record['task']!r}, "
                                     f"not {task!r}")
        param_set, name = controller, record["controller"]
        params = check_params(name, record["params"], f"{path.parent.name}/{PARAM_SET_FILE}: params")
    params.update(check_params(name, entry.get("params", {}), f"{where}.params"))
    if observe is None:
        observe = "observations" if task == "tracking" else "truth"
    if task == "tracking" and observe == "truth":
        raise ConfigError(f"{where}.observe", "Tracking-v0 has no global state; allowed: observations")
    label = entry.get("label") or controller
    return PolicyRef(label, "controller", name, params=params, param_set=param_set, observe=observe)


def resolve_all(entries: Sequence[Mapping[str, Any]], task: str,
                allow_pickle: bool = False) -> list[PolicyRef]:
    """Every entry resolved; labels must be distinct (`ConfigError` otherwise)."""
    return resolve_with_origins(entries, task, allow_pickle)[0]


def resolve_with_origins(entries: Sequence[Mapping[str, Any]], task: str,
                         allow_pickle: bool = False) -> tuple[list[PolicyRef], dict[str, str]]:
    """`resolve_all`, and for each label where it was given (``FILE: policy[k]`` or
    ``--policies NAME``), for messages about it."""
    refs: list[PolicyRef] = []
    seen: dict[str, str] = {}
    for entry in entries:
        members = resolve(entry, task, allow_pickle)
        label = members[0].label
        if label in seen:
            raise ConfigError(entry["where"], f"the label {label!r} is taken by {seen[label]}; give "
                                              f"this one a label (LABEL=NAME, or label = ... in a policy "
                                              f"file)")
        seen[label] = entry["where"]
        refs.extend(members)
    return refs, seen


def group(refs: Sequence[PolicyRef]) -> dict[str, list[PolicyRef]]:
    """The rows of a report: label -> its policies (the seeds of a family), in order."""
    out: dict[str, list[PolicyRef]] = {}
    for ref in refs:
        out.setdefault(ref.label, []).append(ref)
    return out


def params_json(params: Mapping[str, Any]) -> str:
    """Parameters as short text for tables (``eta_v=40, eta_omega=10``)."""
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) and math.isfinite(v) else f"{k}={v}"
                     for k, v in params.items())


__all__ = ["INTERFACE_KEYS", "OBSERVE", "OBSERVE_NOTES", "PolicyRef", "check_params", "group",
           "load_param_set", "load_policy_file", "params_json", "parse_policy_names", "resolve",
           "resolve_all"]
