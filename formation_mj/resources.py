"""Where the package's data lives: the MJCF assets, the shipped scenario files and policies.

In a source checkout (and an editable install) they are the repository's top-level
``assets/`` and ``envs/`` folders; a built wheel carries copies of both under
``formation_mj/data/`` (see ``setup.py``), so a non-editable install runs the shipped
scenarios from any directory. Imports nothing of the package.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def _data_dir(name: str) -> Path:
    packaged = _PACKAGE_DIR / "data" / name
    if packaged.is_dir():
        return packaged
    return _PACKAGE_DIR.parent / name


ASSETS_DIR = _data_dir("assets")
SCENARIOS_DIR = _data_dir("envs")
# Shipped trained policies: <POLICIES_DIR>/<name>/model.zip with the run's vecnormalize.pkl,
# train_config.json, learning_curve.csv and manifest.json beside it (assets/policies/ in a
# checkout, its copy in a wheel; baselines/train_shipped_policies.py writes them).
POLICIES_DIR = ASSETS_DIR / "policies"
POLICY_DIRS = (POLICIES_DIR,)
POLICY_MODEL_FILE = "model.zip"
# a policy folder holds the safe format's description (formation_mj.rl.policy_files) or an
# SB3 zip; a member is named by the first of these it has
POLICY_FILES = ("policy.json", POLICY_MODEL_FILE)


def policy_file(folder: Path) -> Path | None:
    """The file that names the policy in ``folder`` (`POLICY_FILES`), or None."""
    for name in POLICY_FILES:
        if (folder / name).is_file():
            return folder / name
    return None


def shipped_scenarios() -> list[Path]:
    """The shipped scenario files, sorted by name."""
    return sorted(SCENARIOS_DIR.glob("*.toml"))


def shipped_scenario(name: str) -> Path | None:
    """The shipped scenario file called ``name`` (with or without ``.toml``), or None."""
    stem = name[:-5] if name.endswith(".toml") else name
    if not stem or "/" in stem or "\\" in stem or stem.startswith("."):
        return None
    path = SCENARIOS_DIR / f"{stem}.toml"
    return path if path.is_file() else None


def _safe_name(name: str) -> bool:
    return bool(name) and "/" not in name and "\\" not in name and not name.startswith(".")


def _seed_of(folder: Path) -> int | None:
    name = folder.name
    return int(name[5:]) if name.startswith("seed_") and name[5:].isdigit() else None


def shipped_policy_members(name: str) -> list[Path]:
    """The policy files (`policy_file`) of the shipped policy ``name``: a family trained with
    several seeds (``<dir>/<name>/seed_<s>/``, sorted by seed) or one policy
    (``<dir>/<name>/``); [] if there is none."""
    if not _safe_name(name):
        return []
    for folder in POLICY_DIRS:
        root = folder / name
        if not root.is_dir():
            continue
        seeds = sorted((s, f) for d in root.iterdir() if d.is_dir() and (s := _seed_of(d)) is not None
                       and (f := policy_file(d)) is not None)
        if seeds:
            return [f for _, f in seeds]
        single = policy_file(root)
        if single is not None:
            return [single]
    return []


def shipped_policy_path(name: str) -> Path | None:
    """The model file of the shipped policy ``name`` — of a family, its first seed's — or
    None if there is none (`shipped_policy_members` gives every seed)."""
    members = shipped_policy_members(name)
    return members[0] if members else None


def shipped_policies() -> list[str]:
    """Names of the shipped policies (single policies and families), sorted."""
    names = set()
    for folder in POLICY_DIRS:
        if folder.is_dir():
            names |= {d.name for d in folder.iterdir() if d.is_dir() and shipped_policy_members(d.name)}
    return sorted(names)


# Shipped parameter sets of the analytical controllers (tuned with `formation-mj tune`):
# <PARAMS_DIR>/<name>/params.toml ([params] table, the controller, the task) with the tuning
# record beside it (trials.csv, tuning.json).
PARAMS_DIR = ASSETS_DIR / "params"
PARAM_SET_FILE = "params.toml"


def shipped_param_set(name: str) -> Path | None:
    """The ``params.toml`` of the shipped parameter set ``name``, or None."""
    if not _safe_name(name):
        return None
    path = PARAMS_DIR / name / PARAM_SET_FILE
    return path if path.is_file() else None


def shipped_param_sets() -> list[str]:
    """Names of the shipped parameter sets, sorted."""
    return (sorted(p.parent.name for p in PARAMS_DIR.glob(f"*/{PARAM_SET_FILE}"))
            if PARAMS_DIR.is_dir() else [])
