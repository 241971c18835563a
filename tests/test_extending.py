"""docs/extending.md runs as written: a robot, a controller and a scenario registered from
outside the package, and what they do measured."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from formation_mj.control.controllers import CONTROLLERS
from formation_mj.errors import ConfigError
from formation_mj.physics.robots import ROBOTS

PAGE = Path(__file__).resolve().parent.parent / "docs" / "extending.md"
BLOCKS = re.findall(r"```python\n(.*?)```", PAGE.read_text(), flags=re.S)


@pytest.fixture
def registries():
    """The page registers a robot and a controller: the registries are put back after."""
    robots, controllers = dict(ROBOTS), dict(CONTROLLERS)
    yield
    ROBOTS.clear()
    ROBOTS.update(robots)
    CONTROLLERS.clear()
    CONTROLLERS.update(controllers)


def test_every_block_of_the_page_runs_and_does_what_it_says(registries, tmp_path, capsys):
    assert len(BLOCKS) == 5
    namespace: dict = {}
    for i, block in enumerate(BLOCKS):
        exec(compile(block, f"docs/extending.md block {i}", "exec"), namespace)
    printed = capsys.readouterr().out.splitlines()
    # the XM430 Burger reaches the firmware's 0.22 m/s clamp, the XL430 one stays at ~0.197 m/s
    speeds = [float(x) for x in re.findall(r"([\d.]+) m/s", printed[0])]
    assert 0.185 < speeds[0] < 0.2 and speeds[1] > speeds[0] + 0.012
    # the example law closes in on its places (the robots start 0.15 m and more behind) and
    # trails them by the lag the page states, u/k_v = 0.063/2 = 0.032 m
    error = float(re.search(r"([\d.]+) m", printed[1]).group(1))
    assert 0.026 < error < 0.038
    rms = float(re.search(r"rms place error ([\d.]+) m", printed[2]).group(1))
    assert rms < 0.04
    assert "burger_xm430" in ROBOTS and "example_place_pursuit" in CONTROLLERS


def test_a_registered_name_cannot_be_taken_twice(registries):
    import dataclasses

    from formation_mj.control.controllers import register_controller
    from formation_mj.physics.robots import register_robot

    with pytest.raises(ConfigError, match="already a registered robot type"):
        register_robot(dataclasses.replace(ROBOTS["burger"], mass=2.0))
    with pytest.raises(ConfigError, match="no MJCF file"):
        register_robot(dataclasses.replace(ROBOTS["burger"], name="ghost", xml=Path("/nowhere.xml")))

    class Impostor(CONTROLLERS["s001_lpsi"]):
        pass

    with pytest.raises(ConfigError, match="already the name of"):
        register_controller(Impostor)
    with pytest.raises(ConfigError, match="not a Controller subclass"):
        register_controller(dict)
