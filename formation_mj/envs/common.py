"""Pieces both environments share: one argument spec that both validates keywords and
writes the docstring's table, the observation layout that the environment writes its
observations with, the space bounds and the docstring table come from, and the policies
decode with; the action checks with clip counting, the condition sampler of the ``preset``,
``conditions``, ``effects`` and ``randomize`` keywords, rendering, and `FormationEnvBase`,
the step skeleton both environments run (divergence caught, calls before reset refused,
copies by pickle and deepcopy).
"""

from __future__ import annotations

import builtins
import functools
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np

from formation_mj.control.effects import CommandChannel
from formation_mj.envs.presets import ENV_EFFECTS, PRESETS, ConditionSampler
from formation_mj.errors import ConfigError, SimulationDiverged
from formation_mj.maths import clip
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.simulator import Simulator
from formation_mj.validation import check_choice, check_number


# --- keyword arguments ---------------------------------------------------------------------
@dataclass(frozen=True)
class Argument:
    """One keyword of an environment: its default, a check and its documentation."""

    name: str
    default: Any
    doc: str
    check: Callable[[str, Any], Any] | None = None


def parse_arguments(spec: Sequence[Argument], kwargs: Mapping[str, Any], env_name: str) -> dict[str, Any]:
    """Defaults overridden by ``kwargs``; an unknown keyword or a bad value raises
    `ConfigError` naming ``<env_name>.<keyword>`` (a typo must fail loudly)."""
    known = {a.name: a for a in spec}
    for key in kwargs:
        if key not in known:
            raise ConfigError(f"{env_name}.{key}", f"unknown keyword; allowed: {', '.join(known)}")
    values = {}
    for argument in spec:
        value = kwargs.get(argument.name, argument.default)
        if argument.check is not None:
            value = argument.check(f"{env_name}.{argument.name}", value)
        values[argument.name] = value
    return values


def integer_in(low: int, high: int):
    """A keyword check: an integer in [low, high]."""
    def check(field: str, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(field, f"expected an integer, got {value!r}")
        return int(check_number(field, value, low, high))
    return check


def number_in(low: float, high: float, low_inclusive: bool = True):
    """A keyword check: a finite number in [low, high] (or (low, high])."""
    return lambda field, value: check_number(field, value, low, high, low_inclusive=low_inclusive)


def numbers_in(meaning: Sequence[str], low: float, high: float, low_inclusive: bool = True):
    """A keyword check: a list or tuple of ``len(meaning)`` numbers, each in [low, high]
    (or (low, high]); ``meaning`` names the elements for the error message."""
    def check(field: str, value: Any) -> tuple[float, ...]:
        if not (isinstance(value, (list, tuple)) and len(value) == len(meaning)):
            raise ConfigError(field, f"expected {len(meaning)} numbers ({', '.join(meaning)}), got {value!r}")
        return tuple(check_number(f"{field}[{i}]", x, low, high, low_inclusive=low_inclusive)
                     for i, x in enumerate(value))
    return check


def a_table(field: str, value: Any) -> dict:
    """A keyword check: a dict (a TOML-style table)."""
    if not isinstance(value, dict):
        raise ConfigError(field, f"expected a table (dict), got {value!r}")
    return dict(value)


def check_render_mode(field: str, value: Any) -> Any:
    if value not in (None, "rgb_array", "human"):
        raise ConfigError(field, f"unknown render mode {value!r}; allowed: None, 'rgb_array', 'human'")
    return value


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A reStructuredText grid-free "simple table" (what Gymnasium's docstrings use)."""
    cells = [[str(h) for h in headers]] + [[str(c) for c in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]
    rule = "  ".join("=" * w for w in widths)
    lines = [rule, "  ".join(c.ljust(w) for c, w in zip(cells[0], widths)).rstrip(), rule]
    lines += ["  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in cells[1:]]
    lines.append(rule)
    return "\n".join(lines)


def arguments_table(spec: Sequence[Argument]) -> str:
    return table(["keyword", "default", "meaning"], [(a.name, repr(a.default), a.doc) for a in spec])


# Keywords both environments take, with the same meaning.
CONDITION_ARGUMENTS = [
    Argument("preset", "nominal", f"condition preset: {', '.join(PRESETS)}",
             lambda f, v: check_choice(f, v, PRESETS)),
    Argument("conditions", {}, "fixed physical Conditions values on top of the preset", a_table),
    Argument("effects", {}, "real-robot effects: the fields of a scenario's [effects] that the env "
             "models (formation_mj.control.effects; delays in s)", a_table),
    Argument("randomize", {}, "name -> (low, high) drawn per episode, conditions or effects "
             "(formation_mj.envs.presets)", a_table),
]
W_DIVERGED = Argument("w_diverged", 10.0, "penalty when the physics diverges (the episode then "
                      "terminates)", number_in(0.0, 1e6))
RENDER_MODE = Argument("render_mode", None, "None, 'rgb_array' or 'human' (needs a display)",
                       check_render_mode)


# --- what a step costs the robots: energy and action changes ----------------------------------
# Default weights of the two costs every env's reward has (tests/test_rewards.py shows what
# they do to a bang-bang policy against the seed 000 controller's).
W_ENERGY_DEFAULT = 2.0
W_ACTION_RATE_DEFAULT = 0.05


def energy_argument(what: str = "mean over robots") -> Argument:
    return Argument("w_energy", W_ENERGY_DEFAULT, "weight of the electrical energy the motors draw "
                    f"from the battery in the step [1/J] ({what}; `drawn_energy`)", number_in(0.0, 1e6))


def action_rate_argument(what: str = "mean over robots") -> Argument:
    return Argument("w_action_rate", W_ACTION_RATE_DEFAULT, "weight of the squared change of the "
                    f"action since the last step ({what}; the first step's against 0)", number_in(0.0, 1e6))


def drawn_energy(motor, voltage: np.ndarray, wheel_speed: np.ndarray, torque_scale, dt: float) -> np.ndarray:
    """[B, N] energy [J] each robot's two motors draw from the battery over one control step
    of ``dt`` [s]: the power `MotorSpec.electrical_power` at the end of the step (``voltage``
    and ``wheel_speed`` [B, N, 2], ``torque_scale`` [B]) held over the step — the rule of the
    comparison's ``energy`` metric — with a braking motor's negative power counted as 0, so
    that a reward never pays for braking. 0 on the kinematic backend (V = K ω)."""
    scale = np.asarray(torque_scale, dtype=float).reshape(-1, 1, 1)
    power = motor.electrical_power(np.asarray(voltage, dtype=float), np.asarray(wheel_speed, dtype=float),
                                   scale)
    return np.add.reduce(np.maximum(power, 0.0), axis=-1) * dt


def action_change(actions: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """[B, N] squared change ‖a − a_prev‖² of every robot's clipped action [B, N, 2]."""
    change = actions - previous
    return np.add.reduce(change * change, axis=-1)  # (np.sum's reduction, without its Python layers)


# --- observations ----------------------------------------------------------------------------
@dataclass(frozen=True)
class ObservationField:
    """A named slice of an observation vector: ``size`` elements in [low, high] of ``unit``."""

    name: str
    size: int
    low: float
    high: float
    unit: str
    doc: str


class ObservationLayout:
    """An observation vector as named fields laid end to end. The environment writes each
    field through ``slice(name)`` (or ``index(name)`` for a one-element field), its space
    takes ``low``/``high``, its docstring ``table()``, and a policy that decodes
    observations reads them through the same slices — one definition of the layout.
    """

    def __init__(self, fields: Sequence[ObservationField]):
        self.fields = tuple(fields)
        self._slices: dict[str, slice] = {}
        start = 0
        for f in self.fields:
            if f.name in self._slices:
                raise ValueError(f"observation field {f.name!r} appears twice")
            self._slices[f.name] = slice(start, start + f.size)
            start += f.size
        self.size = start
        self.low = np.concatenate([np.full(f.size, f.low) for f in self.fields]).astype(np.float32)
        self.high = np.concatenate([np.full(f.size, f.high) for f in self.fields]).astype(np.float32)

    def slice(self, name: str) -> slice:
        """Where field ``name`` lies in the vector."""
        try:
            return self._slices[name]
        except KeyError:
            raise KeyError(f"no field {name!r}; fields: {', '.join(self._slices)}") from None

    def index(self, name: str) -> int:
        """The position of the one-element field ``name``."""
        where = self.slice(name)
        if where.stop - where.start != 1:
            raise ValueError(f"{name} has {where.stop - where.start} elements; use slice({name!r})")
        return where.start

    @functools.cached_property
    def positions(self) -> dict[str, builtins.slice | int]:
        """Every field's `slice`, or `index` for a one-element field, by name (for code that
        writes all fields every step)."""
        return {f.name: self.index(f.name) if f.size == 1 else self.slice(f.name) for f in self.fields}

    def space(self) -> gymnasium.spaces.Box:
        return gymnasium.spaces.Box(self.low, self.high, dtype=np.float32)

    def table(self) -> str:
        rows = []
        for f in self.fields:
            where = self._slices[f.name]
            index = str(where.start) if f.size == 1 else f"{where.start}-{where.stop - 1}"
            rows.append((index, f.name, f"[{f.low:g}, {f.high:g}]", f.unit, f.doc))
        return table(["index", "name", "range", "unit", "meaning"], rows)


# --- actions ---------------------------------------------------------------------------------
def action_array(value: Any, where: str) -> np.ndarray:
    """One agent's action as float[2]. Anything but two real numbers is a bug in the
    policy (a string, a complex number, a (1, 2) array): refuse it with ``ValueError``."""
    array = np.asarray(value)
    if array.dtype.kind not in "iuf":  # signed, unsigned, float: not bool, complex, str, object
        raise ValueError(f"{where} must be real numbers (int or float), got {array.dtype} values {value!r}")
    if array.shape != (2,):
        raise ValueError(f"{where} must have shape (2,), got {array.shape}")
    return array.astype(float)


def check_finite(actions: np.ndarray, env_name: str) -> None:
    """A NaN or infinite action is a bug in the policy: refuse it before it reaches physics.
    (Finite values, however large, are clipped.)"""
    if not np.logical_and.reduce(np.isfinite(actions), axis=None):  # .all() without its Python layer
        raise ValueError(f"{env_name}: action contains NaN or infinite values: {actions.tolist()}")


def clip_unit(actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Actions clipped to [-1, 1] and, per row, how many elements were outside."""
    clipped = clip(actions, -1.0, 1.0)
    # np.count_nonzero(..., axis=-1) is this sum, behind several Python calls
    return clipped, np.add.reduce(clipped != actions, axis=-1, dtype=np.intp)


# --- rendering -------------------------------------------------------------------------------
class EnvRenderer:
    """``rgb_array``: frames from `formation_mj.physics.render.FrameRenderer`; ``human``: MuJoCo's
    passive viewer where a display exists."""

    def __init__(self, mode: str | None, width: int = 640, height: int = 480):
        self.mode, self.width, self.height = mode, width, height
        self._frames: Any = None  # a FrameRenderer, made on the first rgb_array frame
        self._viewer: Any = None  # MuJoCo's passive viewer

    def render(self, sim) -> np.ndarray | None:
        if self.mode is None:
            return None
        if self.mode == "rgb_array":
            if self._frames is None or self._frames.sim is not sim:
                from formation_mj.physics.render import FrameRenderer

                self.close()
                self._frames = FrameRenderer(sim, self.width, self.height)
            return self._frames.render()
        if self._viewer is None:
            if not has_display():
                raise RuntimeError("render_mode='human' needs a display (DISPLAY is not set); "
                                   "use render_mode='rgb_array' off-screen")
            model = getattr(sim, "model", None)
            if model is None:
                raise RuntimeError("render_mode='human' needs the mujoco backend")
            import mujoco.viewer

            self._viewer = mujoco.viewer.launch_passive(model, sim.data)
        self._viewer.sync()
        return None

    def close(self) -> None:
        if self._frames is not None:
            self._frames.close()
            self._frames = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


# "human" is offered only where a display exists, so render tests try only modes that work.
RENDER_MODES = ["rgb_array", "human"] if has_display() else ["rgb_array"]


# --- episodes --------------------------------------------------------------------------------
# The environments' physics under their presets: 10 ms MuJoCo steps where scenario runs keep
# 5 ms. docs/physics.md ("Physics settings"): at 10 ms straight-line speed, slip ratio and box drift stay
# within 0.2 % of the 1 ms reference at about half the cost of 5 ms, and the monitor's sweep
# (benchmarks/conditions_sweep.py) allows steps up to 10 ms. conditions={"physics_timestep":
# 0.005} gives the scenario runs' step; an env built from a scenario file keeps the file's.
ENV_CONDITIONS = Conditions(physics_timestep=0.01)


def condition_sampler(params: Mapping[str, Any], env_name: str, base: Conditions | None = None,
                      supported: Sequence[str] = ENV_EFFECTS) -> ConditionSampler:
    """The sampler of the ``preset``, ``conditions``, ``effects`` and ``randomize`` keywords
    in ``params`` on top of ``base`` (default `ENV_CONDITIONS`), for an env that models the
    effects ``supported`` at ``params["control_dt"]``; a bad value raises `ConfigError`
    naming the env and the keyword."""
    try:
        return ConditionSampler(params["preset"], params["conditions"], params["randomize"],
                                base=base or ENV_CONDITIONS, effects=params["effects"],
                                control_dt=params["control_dt"], supported=tuple(supported),
                                runner=env_name)
    except ConfigError as err:
        raise ConfigError(f"{env_name}.{err.field}", err.message) from None


class FormationEnvBase:
    """What every env of a task does the same way (`formation_mj.envs.core.TaskParallelEnv`
    and `TaskGymEnv` stand on it). A subclass sets ``NAME`` and ``ARGUMENTS``, calls
    `_configure` first in its ``__init__`` and has ``sim``, ``sampler`` and ``limits`` (the
    action scale); its ``reset`` sets ``channel`` and clears ``diverged``.

    - **Calls before reset** raise ``RuntimeError`` saying so.
    - **Divergence**: a `SimulationDiverged` from the simulator ends the episode instead of
      escaping ``step``; it is kept in ``self.diverged`` until the next reset (which puts the
      simulator back to a clean state: MuJoCo's ``mj_resetData``), and `divergence_info` is
      what the step's info says about it.
    - **Copies**: ``pickle``, ``cloudpickle`` and ``copy.deepcopy`` copy the whole episode
      state — simulator (MuJoCo's model and data), generator, channel queue, counters — so a
      copy goes on bit for bit as the original would. The renderer (a GL context or a viewer
      window) is not copied: the copy opens its own when it first renders.
    """

    # set by the subclass's __init__ (see above)
    sim: Simulator
    limits: np.ndarray

    NAME: str = ""
    ARGUMENTS: Sequence[Argument] = ()

    def _configure(self, kwargs: Mapping[str, Any]) -> dict[str, Any]:
        self.params = parse_arguments(self.ARGUMENTS, kwargs, self.NAME)
        self.render_mode = self.params["render_mode"]
        self._renderer = EnvRenderer(self.render_mode)
        self.t, self.steps = 0.0, 0
        self.channel: CommandChannel | None = None  # None until the first reset
        self.diverged: SimulationDiverged | None = None
        return self.params

    def _require_reset(self, call: str) -> None:
        if self.channel is None:
            raise RuntimeError(f"{self.NAME}: {call}() before reset(); call reset() first")

    def divergence_info(self) -> dict[str, Any]:
        """``diverged``: None, or what the simulator detected; with it ``diverged_step``
        (physics step) and ``diverged_time`` [s]."""
        err = self.diverged
        if err is None:
            return {"diverged": None}
        return {"diverged": err.reason, "diverged_step": err.step, "diverged_time": err.time}

    def _render_human(self) -> None:
        """``human`` renders at every reset and step (so a missing display shows at reset)."""
        if self.render_mode == "human":
            self.render()

    def render(self):
        return self._renderer.render(self.sim)

    def close(self):
        self._renderer.close()

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._renderer = EnvRenderer(self.render_mode)
