"""The versions of the packages a result depends on, recorded beside it (a run's metrics.json,
a comparison's report and manifest, a tuning record, a saved policy): a figure can then be
traced to the software that made it. Imports nothing of the package."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

PACKAGES = ("formation-mj", "mujoco", "numpy", "scipy", "gymnasium", "pettingzoo", "stable_baselines3",
            "torch", "optuna")


def package_versions(names=PACKAGES) -> dict[str, str]:
    """name -> installed version, for those of ``names`` that are installed."""
    out = {}
    for name in names:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            pass
    return out
