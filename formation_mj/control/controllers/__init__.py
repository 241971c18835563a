"""Formation controllers of the seeds, by registry name.

`CONTROLLERS` maps each name to its class; `make_controller` builds one from a scenario's
``[controller]`` table (``name`` plus the class's parameters, strict keys). A controller
carries its own set-up for the environments' tasks (`Controller.follow`,
`Controller.transport`), so the envs, the policies and the command line list what the
registry holds. `register_controller` adds one from a user's own package (CONTRIBUTING.md
shows a worked example).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from formation_mj.control.controllers.base import Controller, ControlOutput, FollowSetup, Observation
from formation_mj.control.controllers.s000_saturated import SaturatedTracking
from formation_mj.control.controllers.s001_cascade import CascadeFormation
from formation_mj.control.controllers.s001_ll import LLFormation
from formation_mj.control.controllers.s001_lpsi import LPsiFormation
from formation_mj.control.controllers.s001_psd_avoid import PSDAvoidance
from formation_mj.control.controllers.s002_consolini import ConsoliniLeaderFollower
from formation_mj.control.controllers.s003_apf_chain import APFChain
from formation_mj.control.controllers.s004_fov import FOVFollower
from formation_mj.errors import ConfigError
from formation_mj.physics.robots import RobotSpec

CONTROLLERS: dict[str, type[Controller]] = {}

__all__ = ["CONTROLLERS", "CascadeFormation", "ControlOutput", "Controller", "LLFormation",
           "LPsiFormation", "Observation", "SaturatedTracking", "follow_setups", "make_controller",
           "register_controller"]


def register_controller(cls: type[Controller]) -> type[Controller]:
    """Add ``cls`` to `CONTROLLERS` under ``cls.name`` (usable as a class decorator). Scenario
    files, ``formation-mj list``, the policies and ``follow_v0(controller=...)`` (where it has
    a `FollowSetup`) then know it. `ConfigError` for a name already taken by another class
    or one that is not a string."""
    name = getattr(cls, "name", None)
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise ConfigError("controller", f"{cls!r} is not a Controller subclass")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{cls.__name__}.name", f"expected the controller's registry name, got {name!r}")
    if CONTROLLERS.get(name, cls) is not cls:
        raise ConfigError(f"{cls.__name__}.name", f"{name!r} is already the name of "
                                                  f"{CONTROLLERS[name].__module__}.{CONTROLLERS[name].__name__}")
    CONTROLLERS[name] = cls
    return cls


for _cls in (SaturatedTracking, CascadeFormation, LPsiFormation, LLFormation, PSDAvoidance,
             ConsoliniLeaderFollower, APFChain, FOVFollower):
    register_controller(_cls)


def follow_setups() -> dict[str, FollowSetup]:
    """The `FollowSetup` of every registered controller that acts in follow_v0, by name."""
    return {name: cls.follow for name, cls in CONTROLLERS.items() if cls.follow is not None}


def make_controller(table: Mapping[str, Any], reference, formation, robots: Sequence[RobotSpec],
                    field: str = "controller") -> Controller:
    """The controller named by ``table["name"]`` with the table's other keys as parameters.

    Raises `ConfigError` for a missing or unknown name (listing the allowed names), an
    unknown parameter or a bad value (e.g. ``controller.eta_v``), or a formation whose
    number of places differs from the number of robots.
    """
    if not isinstance(table, Mapping):
        raise ConfigError(field, f"expected a table, got {table!r}")
    allowed = ", ".join(CONTROLLERS)
    if "name" not in table:
        raise ConfigError(f"{field}.name", f"missing required key; allowed: {allowed}")
    name = table["name"]
    if not isinstance(name, str) or name not in CONTROLLERS:
        raise ConfigError(f"{field}.name", f"unknown controller {name!r}; allowed: {allowed}")
    robots = list(robots)
    if formation is not None and formation.n_robots != len(robots):
        raise ConfigError("formation.angles",
                          f"{formation.n_robots} formation places for {len(robots)} robots")
    return CONTROLLERS[name].from_table(table, reference, formation, robots, field=field)
