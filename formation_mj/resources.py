"""Where the package's data lives: the MJCF assets and the shipped scenario files.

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
