"""Time scaling of a scenario: the same paths, run slower by a factor s ∈ (0, 1].

The unicycle kinematics ẋ = u cos θ, ẏ = u sin θ, θ̇ = ω are invariant under a change of
clock t' = t / s when every speed and angular rate is multiplied by s: the robot passes the
same points, s times slower. A controller law keeps that property when it is homogeneous in
time, i.e. when each of its parameters is scaled by the time exponent of its unit: a
parameter whose unit holds s^e is multiplied by s^(−e) (m/s, rad/s, 1/s, m²/s, rad²/s,
m rad/s: × s; s: ÷ s; m, rad, -, rad/m, 1/m: unchanged). `time_exponent` reads e from the
``Param.unit`` strings of the controller class
(``formation_mj.control.controllers.CONTROLLERS[name].PARAMS``) and refuses a unit it cannot
classify.

Seed 004's law (`formation_mj.control.controllers.s004_fov`) is homogeneous, checked term
by term (every quantity on the right of ``→`` has the scale of the left side):

- (3.5) u_F,t = (1/cos α)[k_ρ ∇B_ρ + ū_L tanh(ū_L ∇B_ρ/δ_ρ)]: k_ρ, ū_L × s, so u_F,t × s;
  the tanh argument ū_L ∇B_ρ/δ_ρ keeps its value (ū_L and δ_ρ both × s); ∇B_ρ, ∇B_α (3.1)-(3.4)
  depend only on ρ, α, β (unchanged).
- (3.6) ω_F,t = (u_F/ρ) sin α + (ū_L/ρ) tanh(ū_L ∇B_α/(ρ δ_α)) + k_α ∇B_α: every term × s,
  the tanh argument unchanged (ū_L, δ_α × s).
- Table 1-2 and (3.19)-(3.21): ω_F,a = k_αo ∇B_αo × s, u_F,a = u_avoid × s; the regions
  (3.13) depend on ρ_o,safe, ρ_o,sen (m) only; min{ω_b + ω_F,a, ω̄_F} × s.
- (3.30)-(3.34): l̇ = u_F,p cos ᵛθ_F + k_1 ᵛx_F × s (u_follow, k_1 × s); δ = −θ_δ tanh(β_δ ᵛy_F)
  unchanged; δ̇ = −θ_δ (1 − tanh²) β_δ ᵛẏ_F × s (ᵛẏ_F = u_F,p sin ᵛθ_F); the γ term
  γ tanh(ᵛy)(1 − tanh²ᵛy) u_F,p (...) and k_2 tanh(ᵛθ_F − δ) × s; so ω_F,p × s.
- the saturation (2.16) at ū_F, ω̄_F × s; ``obstacle_memory`` [s] ÷ s (a static point is
  remembered for the same stretch of path); ``goal_tolerance`` [m] unchanged.

Every feasibility condition of its report is preserved, because each compares quantities of
one unit, which scale alike: (2.10)-(2.11), (3.18), (3.19) geometry (unchanged); ū_F > ū_L,
(3.22) |u_avoid| ≤ ū_F, (3.35) u_follow ≤ ū_F, (2.16) sup|u_L| ≤ ū_L (all m/s, × s); (3.7)
k_ρ ≤ (ū_F ξ_ρ − ū_L)/G_ρ and (3.8) k_α ≤ (ω̄_F ρ_min − ū_L − ū_F ξ_α)/(G_α ρ_min) (both sides
× s; ξ, G unchanged); (3.23) k_αo ≤ ω̄_F/G_αo and (3.36) k_2 + θ_δ β_δ u_F,p + (2√3/9) γ u_F,p
≤ ω̄_F (rad/s, × s). Each margin is multiplied by s, so each holds or fails as before.

What is scaled (`time_scale_dict`): ``duration`` ÷ s; the controller table's numeric PARAMS
by unit — also the time-carrying parameters the table leaves out, whose defaults are in the
unslowed clock — and the per-follower override tables of s004_fov (``followers``); the
leader motion tables of `formation_mj.control.leaders` (v, ω, amplitude, frequency, bias × s;
segment durations ÷ s; lengths, radii, angles, phase unchanged); ``[sensors.camera].rate``
× s; ``[effects].controller_rate`` × s, ``message_delay`` and ``command_delay`` ÷ s (the
camera and the controller sample the same stretches of path; the slowed rates and delays
must still divide into control steps, which the scenario validation checks).

What is not: ``control_dt``. The laws are continuous-time; keeping the step while the
motion slows samples the same path s⁻¹ times more finely, a closer approximation of the
thesis's continuous law. Measured on the kinematic backend (tests/test_s004_mujoco.py):
slowed Studies A and C trace the original paths within 0.06 and 0.08 m, Study B within
0.19-0.32 m, with the same leader losses and regains; most of the difference is the
original's error (its leader's command breakpoints fall between control steps: the original
Study B leader ends 0.18 m from the exact path of its motion, the slowed one 0.002 m). On
MuJoCo control_dt must stay a whole multiple of the physics step, which an unchanged
control_dt does. ``[conditions]``
(the robot's motors, friction, speed loop) is not scaled either: the point of slowing is to
keep the robots as they are. Robots, obstacles, payload and formation are geometry.

Refused with `ConfigError` (naming the key): a ``[reference]`` table (trajectories are not
rescaled here), a controller table key other than ``leader``, s004_fov's ``followers`` and
s001's ``pairs`` (geometry only), a leader kind outside `formation_mj.control.leaders`, a
parameter unit that cannot be classified, and a factor that is not a number in (0, 1].

Only s004_fov has been checked by hand to be homogeneous; other controllers are scaled by
their units, which slows their paths exactly only if their laws hold no hidden time
constants.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from formation_mj.control.effects import DELAY_FIELDS
from formation_mj.errors import ConfigError

# Base symbols a Param.unit may hold, with their exponent of the second.
_BASE_TIME_EXPONENT = {"m": 0, "rad": 0, "deg": 0, "kg": 0, "1": 0, "s": 1, "Hz": -1, "N": -2}
_TOKEN = re.compile(r"^([A-Za-z]+|1)(?:\^(-?\d+))?$")
# Leader motion kinds of formation_mj.control.leaders and their keys, each with its exponent
# of the second (segments and the non-numeric keys are handled apart).
_LEADER_KEY_EXPONENT = {
    "unicycle": {"v": -1, "omega": -1},
    "line": {"v": -1},
    "line_arc": {"v": -1, "line_length": 0, "radius": 0, "arc_deg": 0},
    "piecewise": {},
    "sine_turn": {"v": -1, "amplitude": -1, "frequency": -1, "phase": 0, "bias": -1},
}
# per-follower / per-pair tables whose other keys are not PARAMS: the robot indices and,
# for s001's pairs, the desired geometry l_d [m], psi_d [rad], psi_d_deg [deg]
_GEOMETRY_PAIR_KEYS = ("follower", "leader", "l_d", "psi_d", "psi_d_deg")


def check_factor(value: Any, field: str = "time_scale") -> float:
    """The time-scale factor s as a float; `ConfigError` on ``field`` unless it is a finite
    number (or a string holding one) with 0 < s ≤ 1."""
    if isinstance(value, str):
        try:
            number = float(value)
        except ValueError:
            raise ConfigError(field, f"expected a number in (0, 1], got {value!r}") from None
    elif isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(field, f"expected a number in (0, 1], got {value!r}")
    else:
        number = float(value)
    if not math.isfinite(number) or not 0.0 < number <= 1.0:
        raise ConfigError(field, f"{value!r} is not in (0, 1]: the factor slows a run "
                                 "(every speed x s, every duration / s)")
    return number


def time_exponent(unit: str, field: str = "unit") -> int:
    """The exponent of the second in ``unit`` (a ``Param.unit`` string such as ``"m/s"``,
    ``"m^2/s"``, ``"rad/(m s)"``, ``"m rad/s"``, ``"-"``): "m/s" → −1, "s" → 1, "rad/m" → 0.
    `ConfigError` on ``field`` for a unit it cannot classify (then the time scaling of that
    parameter is unknown)."""
    text = unit.strip() if isinstance(unit, str) else None
    if text is None:
        raise ConfigError(field, f"cannot classify the unit {unit!r} for time scaling")
    if text in ("-", "", "1"):
        return 0
    parts = text.split("/")
    if len(parts) > 2:
        raise ConfigError(field, f"cannot classify the unit {unit!r} for time scaling "
                                 "(more than one '/')")
    total = 0
    for sign, part in zip((1, -1), parts):
        part = part.strip()
        if part.startswith("(") and part.endswith(")"):
            part = part[1:-1]
        tokens = [t for t in re.split(r"[\s*·]+", part) if t]
        if not tokens:
            raise ConfigError(field, f"cannot classify the unit {unit!r} for time scaling")
        for token in tokens:
            match = _TOKEN.match(token)
            if match is None or match.group(1) not in _BASE_TIME_EXPONENT:
                raise ConfigError(field, f"cannot classify the unit {unit!r} for time scaling "
                                         f"(unknown symbol {token!r}; known: "
                                         f"{', '.join(_BASE_TIME_EXPONENT)})")
            power = int(match.group(2)) if match.group(2) else 1
            total += sign * power * _BASE_TIME_EXPONENT[match.group(1)]
    return total


def param_multiplier(unit: str, factor: float, field: str = "unit") -> float:
    """What a parameter of ``unit`` is multiplied by when a run is slowed by ``factor``:
    s^(−e), e = `time_exponent` (× s for m/s, ÷ s for s, 1 for m)."""
    return float(factor) ** (-time_exponent(unit, field))


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _scaled(value: Any, multiplier: float) -> Any:
    """``value`` × multiplier if it is a number (else unchanged: validation reports it)."""
    return value * multiplier if _is_number(value) and multiplier != 1.0 else value


def scale_params(table: Mapping[str, Any], params: Mapping[str, Any], factor: float,
                 field: str, fill_defaults: bool) -> dict[str, Any]:
    """A copy of ``table`` with each key of ``params`` (a controller's PARAMS) scaled by its
    unit; with ``fill_defaults`` the time-carrying parameters the table leaves out are added
    at their default × multiplier (the defaults are in the unslowed clock). Other keys are
    copied unchanged."""
    out = dict(table)
    for key, param in params.items():
        mult = param_multiplier(param.unit, factor, f"{field}.{key} (unit)")
        if key in out:
            out[key] = _scaled(out[key], mult)
        elif fill_defaults and mult != 1.0 and _is_number(param.default) \
                and math.isfinite(param.default):
            out[key] = param.default * mult
    return out


def scale_leader(table: Any, factor: float, field: str = "controller.leader") -> Any:
    """A leader motion table (`formation_mj.control.leaders` kinds unicycle, line, line_arc,
    piecewise, sine_turn) slowed by ``factor``: v [m/s], omega, amplitude, frequency, bias
    [rad/s] × s, segment durations [s] ÷ s, lengths, radii, angles, phase and ``pose``
    unchanged. A list of tables (one per leader robot) is scaled table by table. `ConfigError`
    for an unknown kind."""
    if isinstance(table, list):
        return [scale_leader(t, factor, f"{field}[{k}]") for k, t in enumerate(table)]
    if not isinstance(table, Mapping):
        return table  # not a table: the validation says so
    kind = table.get("kind")
    if kind not in _LEADER_KEY_EXPONENT:
        raise ConfigError(f"{field}.kind", f"time scaling knows the leader kinds "
                                           f"{', '.join(_LEADER_KEY_EXPONENT)}; got {kind!r}")
    out = dict(table)
    for key, e in _LEADER_KEY_EXPONENT[kind].items():
        if key in out:
            out[key] = _scaled(out[key], factor ** (-e))
    if kind == "line_arc" and "v" not in out:
        # the default speed is in the unslowed clock: read it from the leader module itself
        from formation_mj.control.leaders import make_leader

        original = make_leader(dict(table), field, pose="optional").motion
        out["v"] = original.params["v"] * factor
    if kind == "piecewise" and isinstance(out.get("segments"), list):
        segments = []
        for seg in out["segments"]:
            if isinstance(seg, list) and len(seg) == 3 and all(_is_number(x) for x in seg):
                seg = [seg[0] / factor, seg[1] * factor, seg[2] * factor]
            segments.append(seg)
        out["segments"] = segments
    return out


def _scale_pair_tables(value: Any, params: Mapping[str, Any], factor: float,
                       field: str) -> Any:
    """s004_fov ``followers`` / s001 ``pairs``: each table's PARAMS keys by unit, the robot
    indices and the desired geometry unchanged; `ConfigError` for any other key."""
    if not isinstance(value, list):
        return value
    out = []
    for k, p in enumerate(value):
        if not isinstance(p, Mapping):
            out.append(p)
            continue
        for key in p:
            if key not in params and key not in _GEOMETRY_PAIR_KEYS:
                raise ConfigError(f"{field}[{k}].{key}", "time scaling does not know this key")
        out.append(scale_params(p, params, factor, f"{field}[{k}]", fill_defaults=False))
    return out


# controller table keys (besides PARAMS) that time scaling knows, per key
_TABLE_SCALERS = {
    "leader": lambda value, params, factor, field: scale_leader(value, factor, field),
    "followers": _scale_pair_tables,
    "pairs": _scale_pair_tables,
}


def scale_controller(table: Mapping[str, Any], factor: float,
                     field: str = "controller") -> dict[str, Any]:
    """The ``[controller]`` table slowed by ``factor``: its PARAMS by unit (left-out
    time-carrying parameters filled in at their scaled defaults), ``leader``,
    ``followers`` (s004_fov) and ``pairs`` (s001) tables. `ConfigError` naming the key for an
    unknown controller or a table key time scaling does not know."""
    from formation_mj.control.controllers import CONTROLLERS

    if not isinstance(table, Mapping):
        raise ConfigError(field, f"expected a table, got {table!r}")
    name = table.get("name")
    if not isinstance(name, str) or name not in CONTROLLERS:
        raise ConfigError(f"{field}.name", f"unknown controller {name!r}; allowed: "
                                           f"{', '.join(CONTROLLERS)}")
    cls = CONTROLLERS[name]
    params = cls.PARAMS
    for key in table:
        if key != "name" and key not in params and key not in _TABLE_SCALERS:
            if key in cls.TABLE_KEYS:
                raise ConfigError(f"{field}.{key}", f"time scaling does not know how to slow "
                                                    f"the {key!r} table of {name}")
            # an unknown key: left for the validation to name
    out = scale_params(table, params, factor, field, fill_defaults=True)
    for key, scaler in _TABLE_SCALERS.items():
        if key in out:
            out[key] = scaler(out[key], params, factor, f"{field}.{key}")
    return out


def time_scale_dict(data: Mapping[str, Any], factor: Any) -> dict[str, Any]:
    """A raw scenario dict (as read from TOML, before
    `formation_mj.pipeline.scenario.scenario_from_dict`) slowed by ``factor`` s ∈ (0, 1]:
    ``duration`` [s] ÷ s, ``control_dt`` unchanged, the controller table by `scale_controller`,
    ``[sensors.camera].rate`` [Hz] × s, ``[effects].controller_rate`` [Hz] × s,
    ``message_delay`` and ``command_delay`` [s] ÷ s; the description notes the factor. The input is not
    changed. `ConfigError` for a bad factor or for what time scaling cannot slow (module
    docstring)."""
    s = check_factor(factor)
    out = copy.deepcopy(dict(data))
    if s == 1.0:
        return out
    if "reference" in out:
        raise ConfigError("reference", "time scaling does not rescale [reference] trajectories")
    if _is_number(out.get("duration")):
        out["duration"] = out["duration"] / s
    if "controller" in out:
        out["controller"] = scale_controller(out["controller"], s)
    sensors = out.get("sensors")
    if isinstance(sensors, dict) and isinstance(sensors.get("camera"), dict) \
            and "rate" in sensors["camera"]:
        sensors["camera"]["rate"] = _scaled(sensors["camera"]["rate"], s)
    effects = out.get("effects")
    if isinstance(effects, dict):
        if "controller_rate" in effects:
            effects["controller_rate"] = _scaled(effects["controller_rate"], s)
        for delay in DELAY_FIELDS:
            if delay in effects:
                effects[delay] = _scaled(effects[delay], 1.0 / s)
    text = f"slowed by time scale s = {s:g} (speeds x s, durations / s)"
    description = out.get("description", "")
    if isinstance(description, str):  # (anything else: the validation names it)
        out["description"] = f"{description} [{text}]" if description else text
    return out


def note(factor: float) -> str:
    """The line a slowed run's header and metrics carry."""
    return (f"time scale s = {factor:g}: the run is slowed by {factor:g} (every speed and rate "
            f"x {factor:g}, every duration / {factor:g}, control_dt unchanged; "
            f"formation_mj.pipeline.time_scale)")


def load_time_scaled(path: str | Path, factor: Any):
    """The scenario file ``path`` (or a shipped scenario's name) slowed by ``factor``: the
    original is validated first (`load_scenario`: its errors name its own fields), then
    `time_scale_dict` and `scenario_from_dict`. With s < 1 the scenario's warnings start
    with `note` (the run's header prints it, metrics.json["warnings"] keeps it). Returns the
    `Scenario`."""
    import dataclasses

    from formation_mj.pipeline.scenario import load_scenario, resolve_scenario, scenario_from_dict

    s = check_factor(factor)
    original = load_scenario(path)
    if s == 1.0:
        return original
    source = resolve_scenario(path)
    data = tomllib.loads(source.read_text(encoding="utf-8"))  # parsed fine just above
    try:
        slowed = time_scale_dict(data, s)
    except ConfigError as err:
        raise (err.with_source(str(source)) if err.source is None else err) from None
    scenario = scenario_from_dict(slowed, source=source)
    return dataclasses.replace(scenario, warnings=(note(s),) + tuple(scenario.warnings),
                               time_scale=s)
