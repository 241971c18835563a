"""Pieces both environments share: one argument spec that both validates keywords and
writes the docstring's table, observation layouts that give both the space bounds and the
observation table, the action scaling with clip counting, the command channel (delay and
packet loss) and rendering.
"""

from __future__ import annotations

import math
import os
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from formation_mj.errors import ConfigError
from formation_mj.validation import check_number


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


def a_table(field: str, value: Any) -> dict:
    """A keyword check: a dict (a TOML-style table)."""
    if not isinstance(value, dict):
        raise ConfigError(field, f"expected a table (dict), got {value!r}")
    return dict(value)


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


def layout_bounds(layout: Sequence[ObservationField]) -> tuple[np.ndarray, np.ndarray]:
    low = np.concatenate([np.full(f.size, f.low) for f in layout]).astype(np.float32)
    high = np.concatenate([np.full(f.size, f.high) for f in layout]).astype(np.float32)
    return low, high


def layout_table(layout: Sequence[ObservationField]) -> str:
    rows, start = [], 0
    for f in layout:
        index = str(start) if f.size == 1 else f"{start}-{start + f.size - 1}"
        rows.append((index, f.name, f"[{f.low:g}, {f.high:g}]", f.unit, f.doc))
        start += f.size
    return table(["index", "name", "range", "unit", "meaning"], rows)


# --- episodes --------------------------------------------------------------------------------
def draw_episode(sampler, sim, rng: np.random.Generator):
    """This episode's `EpisodeConditions`, drawn from ``rng``; the simulator takes their
    physics (in place) when they differ from what it has."""
    episode = sampler.sample(rng)
    if episode.physics != sim.conditions:
        sim.apply_conditions(episode.physics)
    return episode


# --- actions ---------------------------------------------------------------------------------
def check_actions(actions: np.ndarray, where: str) -> None:
    """A NaN or infinite action is a bug in the policy: refuse it before it reaches physics."""
    if not math.isfinite(float(np.sum(actions))):
        raise ValueError(f"{where}: action contains NaN or infinite values: {np.asarray(actions).tolist()}")


def clip_unit(actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Actions clipped to [-1, 1] and, per row, how many elements were outside."""
    clipped = np.clip(actions, -1.0, 1.0)
    return clipped, np.count_nonzero(clipped != actions, axis=-1)


class CommandChannel:
    """Robot commands through a channel with a delay of ``delay`` control steps and i.i.d.
    loss of each robot's packet with probability ``loss`` (a robot that loses its packet
    keeps executing the last command it received). Draws come from the env's generator."""

    def __init__(self, n_robots: int, delay: int, loss: float, rng: np.random.Generator):
        self.delay, self.loss, self.rng = int(delay), float(loss), rng
        self.queue: deque[np.ndarray] = deque(np.zeros((n_robots, 2)) for _ in range(self.delay))
        self.held = np.zeros((n_robots, 2))

    def send(self, commands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Commands the robots execute now, and which robots lost this step's packet."""
        self.queue.append(np.array(commands, dtype=float))
        arriving = self.queue.popleft()
        lost = self.rng.random(len(arriving)) < self.loss if self.loss > 0 else np.zeros(len(arriving), bool)
        self.held = np.where(lost[:, None], self.held, arriving)
        return self.held.copy(), lost


# --- rendering -------------------------------------------------------------------------------
class EnvRenderer:
    """``rgb_array``: frames from `formation_mj.physics.render.FrameRenderer`; ``human``: MuJoCo's
    passive viewer where a display exists."""

    def __init__(self, mode: str | None, width: int = 640, height: int = 480):
        self.mode, self.width, self.height = mode, width, height
        self._frames = None
        self._viewer = None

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


def check_render_mode(field: str, value: Any) -> Any:
    if value not in (None, "rgb_array", "human"):
        raise ConfigError(field, f"unknown render mode {value!r}; allowed: None, 'rgb_array', 'human'")
    return value

