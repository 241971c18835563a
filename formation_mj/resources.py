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


def shipped_policy_path(name: str) -> Path | None:
    """The model file of the shipped policy ``name`` (``<dir>/<name>/model.zip`` in
    `POLICY_DIRS`), or None if there is none."""
    if not _safe_name(name):
        return None
    for folder in POLICY_DIRS:
        path = folder / name / POLICY_MODEL_FILE
        if path.is_file():
            return path
    return None


def shipped_policies() -> list[str]:
    """Names of the shipped policies, sorted."""
    names = {p.parent.name for folder in POLICY_DIRS if folder.is_dir()
             for p in folder.glob(f"*/{POLICY_MODEL_FILE}")}
    return sorted(names)
