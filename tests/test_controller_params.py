"""Every controller declares its numeric parameters once (a frozen `ControllerParams`
dataclass whose fields carry their `Param`; `Controller.PARAMS` is derived from it), and the
base class reads a scenario table, fills defaults and checks ranges from that one declaration."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import pytest

from formation_mj.control.controllers import CONTROLLERS, make_controller
from formation_mj.control.controllers.base import ControllerParams, Param, param
from formation_mj.errors import ConfigError
from formation_mj.pipeline.scenario import load_scenario

ENVS = Path(__file__).resolve().parent.parent / "envs"
# one shipped scenario per controller, to build it with real references, leaders and robots
EXAMPLE = {"s000_saturated_tracking": "s000_ex2_pentagon", "s001_cascade": "s001_cascade_triangle",
           "s001_lpsi": "s001_lpsi", "s001_ll": "s001_ll", "s001_psd_avoid": "s001_avoid_wall",
           "s002_consolini": "s002_consolini", "s003_apf_chain": "s003_ex2_circle",
           "s004_fov": "s004_study_a"}


def _scenario(name):
    return load_scenario(ENVS / f"{EXAMPLE[name]}.toml")


def _without_params(name) -> dict:
    s = _scenario(name)
    return {k: v for k, v in s.controller_table.items() if k not in CONTROLLERS[name].PARAMS}


def test_every_controller_has_an_example():
    assert set(EXAMPLE) == set(CONTROLLERS)
    for name in CONTROLLERS:
        assert _scenario(name).controller_table["name"] == name


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_defaults_come_from_the_declaration(name):
    """A table without parameters gives the declared defaults, which lie in their ranges."""
    cls = CONTROLLERS[name]
    assert cls.PARAMS and all(isinstance(p, Param) for p in cls.PARAMS.values())
    s = _scenario(name)
    built = make_controller(_without_params(name), s.reference, s.formation, s.robots)
    defaults = {key: p.default for key, p in cls.PARAMS.items()}
    assert built.params() == defaults
    assert all(p.low <= p.default <= p.high for p in cls.PARAMS.values())


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_ranges_come_from_the_declaration(name):
    """Each parameter is refused just past either end of its declared range (an open end:
    at it), naming controller.<key>; the shipped value is accepted."""
    cls = CONTROLLERS[name]
    s = _scenario(name)
    base = dict(s.controller_table)
    make_controller(copy.deepcopy(base), s.reference, s.formation, s.robots)
    for key, p in cls.PARAMS.items():
        bad = []
        if p.low > -math.inf:
            bad.append(p.low if not p.low_inclusive else p.low - max(1e-6, abs(p.low) * 1e-6))
        if p.high < math.inf:
            bad.append(p.high if not p.high_inclusive else p.high + max(1e-6, abs(p.high) * 1e-6))
        bad += ["fast", math.nan]
        for value in bad:
            table = copy.deepcopy(base)
            table[key] = value
            with pytest.raises(ConfigError) as info:
                make_controller(table, s.reference, s.formation, s.robots)
            assert info.value.field == f"controller.{key}", (key, value, str(info.value))


def test_direct_construction_uses_the_same_defaults():
    s0 = _scenario("s000_saturated_tracking")
    tracking = CONTROLLERS["s000_saturated_tracking"](s0.reference, s0.formation, s0.robots)
    s2 = _scenario("s002_consolini")
    consolini = CONTROLLERS["s002_consolini"](s2.robots)
    for ctrl in (tracking, consolini):
        assert ctrl.params() == {key: p.default for key, p in type(ctrl).PARAMS.items()}


def test_unknown_keyword_fails_loudly():
    cls = CONTROLLERS["s000_saturated_tracking"]
    s = _scenario("s000_saturated_tracking")
    with pytest.raises(TypeError, match=r"no parameter\(s\) \['eta_vv'\]"):
        cls(s.reference, s.formation, s.robots, eta_vv=1.0)


def test_unknown_table_key_lists_the_declared_ones():
    s = _scenario("s001_lpsi")
    table = dict(s.controller_table, alpha3=1.0)
    with pytest.raises(ConfigError) as info:
        make_controller(table, s.reference, s.formation, s.robots)
    assert info.value.field == "controller.alpha3"
    assert "allowed keys: alpha1, alpha2, c, leader, name, pairs" in info.value.message


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_params_are_a_frozen_dataclass_and_params_derives_from_it(name):
    """``PARAMS`` is the fields' metadata, in declaration order, and read-only; the controller
    holds its values as a frozen ``params_type`` instance ``p`` (typed attributes)."""
    cls = CONTROLLERS[name]
    assert issubclass(cls.params_type, ControllerParams) and dataclasses.is_dataclass(cls.params_type)
    fields = dataclasses.fields(cls.params_type)
    assert list(cls.PARAMS) == [f.name for f in fields]
    assert all(f.default == cls.PARAMS[f.name].default and f.type in ("float", float) for f in fields)
    with pytest.raises(TypeError):
        cls.PARAMS["x"] = Param(1.0, "-", "x")
    s = _scenario(name)
    built = make_controller(_without_params(name), s.reference, s.formation, s.robots)
    assert isinstance(built.p, cls.params_type)
    assert built.params() == {f.name: getattr(built.p, f.name) for f in fields}
    key = fields[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(built.p, key, 1.0)


def test_a_field_without_param_is_refused():
    @dataclasses.dataclass(frozen=True, kw_only=True)
    class Bad(ControllerParams):
        gain: float = param(1.0, "1/s", "a gain")
        other: float = 2.0

    with pytest.raises(TypeError, match=r"Bad.other is not declared with param"):
        Bad.specs()


def test_a_controller_declaring_params_by_hand_is_refused():
    from formation_mj.control.controllers.base import Controller

    with pytest.raises(TypeError, match="declare the parameters as a ControllerParams dataclass"):
        class Old(Controller):
            name = "old"
            PARAMS = {"gain": Param(1.0, "1/s", "a gain")}
