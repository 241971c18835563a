"""Reference trajectories (x_d(t), y_d(t)) with analytic derivatives.

Seed 000 needs, besides the reference itself, its first derivative (the speed
|v_traj^sup| = sup_t sqrt(ẋ_d² + ẏ_d²) of Assumption 3 and (17) [m/s]) and its second
derivative (the radius of curvature of (16),
ρ(t) = |(ẋ_d² + ẏ_d²)^1.5 / (ẋ_d ÿ_d − ẏ_d ẍ_d)| [m], whose minimum is R_des^min).
Both are given here in closed form, never by finite differences.

The one family the seeds use is the ellipse run at constant angular rate
ω_T = 2π/T [rad/s]:

    x_d(t) = c_x + a cos(ω_T t + φ),   y_d(t) = c_y + b sin(ω_T t + φ)

with semi-axes a, b [m] along x and y, period T [s] and phase φ [rad]; the motion is
counter-clockwise. A circle is the ellipse with a = b = radius. For this family
ẋ_d ÿ_d − ẏ_d ẍ_d = a b ω_T³ (constant), so

    ρ(t) = (a² sin²(ω_T t + φ) + b² cos²(ω_T t + φ))^1.5 / (a b),
    R_des^min = min(a, b)² / max(a, b),     |v_traj^sup| = ω_T max(a, b).

Seed 000 Example 3 (a = 10, b = 5, T = 360 s): R_min = 2.5 m, |v_sup| = π/18 m/s;
Example 2 (circle R = 10, T = 200 s): R_min = 10 m, |v_sup| = π/10 m/s.

Arrays: ``t`` may be a scalar or any array; results have shape ``t.shape + (2,)``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any

import numpy as np

from formation_mj.errors import ConfigError
from formation_mj.validation import check_choice, check_keys, check_number


class Trajectory(ABC):
    """A smooth reference (x_d(t), y_d(t)) [m] for t ≥ 0 [s] (seed 000 Assumption 1)."""

    kind: str = ""

    @abstractmethod
    def position(self, t) -> np.ndarray:
        """(x_d, y_d) [m], shape ``shape(t) + (2,)``."""

    @abstractmethod
    def velocity(self, t) -> np.ndarray:
        """(ẋ_d, ẏ_d) [m/s]."""

    @abstractmethod
    def acceleration(self, t) -> np.ndarray:
        """(ẍ_d, ÿ_d) [m/s²]."""

    @abstractmethod
    def speed_sup(self) -> float:
        """|v_traj^sup| = sup_t sqrt(ẋ_d² + ẏ_d²) [m/s], seed 000 Assumption 3 and (17)."""

    @abstractmethod
    def min_curvature_radius(self) -> float:
        """R_des^min = min_t ρ(t) [m], seed 000 (16)."""

    def heading(self, t) -> np.ndarray:
        """Direction of motion atan2(ẏ_d, ẋ_d) [rad] in (-π, π]."""
        vel = self.velocity(t)
        return np.arctan2(vel[..., 1], vel[..., 0])

    def speed(self, t) -> np.ndarray:
        """sqrt(ẋ_d² + ẏ_d²) [m/s]."""
        return np.linalg.norm(self.velocity(t), axis=-1)

    def curvature_radius(self, t) -> np.ndarray:
        """ρ(t) = |(ẋ_d² + ẏ_d²)^1.5 / (ẋ_d ÿ_d − ẏ_d ẍ_d)| [m], the quantity minimised in
        seed 000 (16); ``inf`` where the path is straight."""
        vel, acc = self.velocity(t), self.acceleration(t)
        cross = vel[..., 0] * acc[..., 1] - vel[..., 1] * acc[..., 0]
        speed2 = vel[..., 0] ** 2 + vel[..., 1] ** 2
        with np.errstate(divide="ignore"):
            return np.abs(speed2 ** 1.5 / cross)

    def describe(self) -> dict[str, Any]:
        """The parameters as a plain dict (for run records)."""
        return {"kind": self.kind}


class Ellipse(Trajectory):
    """x_d = c_x + a cos(2π t/T + φ), y_d = c_y + b sin(2π t/T + φ) (seed 000 Examples 1, 3).

    Args:
        center: (c_x, c_y) [m].
        semi_axes: (a, b) [m], a along x, b along y; both > 0.
        period: T [s] for one lap (> 0).
        phase: φ [rad] at t = 0.
    """

    kind = "ellipse"

    def __init__(self, center=(0.0, 0.0), semi_axes=(10.0, 6.0), period: float = 200.0,
                 phase: float = 0.0):
        self.center = np.array([float(center[0]), float(center[1])])
        self.a, self.b = float(semi_axes[0]), float(semi_axes[1])
        self.period = float(period)
        self.phase = float(phase)
        if not (self.a > 0 and self.b > 0 and self.period > 0):
            raise ValueError("semi-axes and period must be positive")
        self.rate = 2.0 * math.pi / self.period  # ω_T [rad/s]

    def _angle(self, t):
        return self.rate * np.asarray(t, dtype=float) + self.phase

    # (filled in place rather than np.stack-ed: the same numbers in fewer calls; envs call these every step)
    def position(self, t) -> np.ndarray:
        s = self._angle(t)
        out = np.empty(np.shape(s) + (2,))
        out[..., 0] = self.center[0] + self.a * np.cos(s)
        out[..., 1] = self.center[1] + self.b * np.sin(s)
        return out

    def velocity(self, t) -> np.ndarray:
        s, w = self._angle(t), self.rate
        out = np.empty(np.shape(s) + (2,))
        out[..., 0] = -self.a * w * np.sin(s)
        out[..., 1] = self.b * w * np.cos(s)
        return out

    def acceleration(self, t) -> np.ndarray:
        s, w2 = self._angle(t), self.rate ** 2
        return np.stack([-self.a * w2 * np.cos(s), -self.b * w2 * np.sin(s)], axis=-1)

    def speed_sup(self) -> float:
        """ω_T max(a, b) = 2π/T · max(a, b) [m/s]."""
        return self.rate * max(self.a, self.b)

    def min_curvature_radius(self) -> float:
        """min(a, b)² / max(a, b) [m] (at the ends of the major axis)."""
        return min(self.a, self.b) ** 2 / max(self.a, self.b)

    def curvature_radius(self, t) -> np.ndarray:
        """ρ(t) = (a² sin² s + b² cos² s)^1.5 / (a b), s = 2π t/T + φ [m]."""
        s = self._angle(t)
        return (self.a ** 2 * np.sin(s) ** 2 + self.b ** 2 * np.cos(s) ** 2) ** 1.5 / (self.a * self.b)

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "center": self.center.tolist(), "semi_axes": [self.a, self.b],
                "period": self.period, "phase": self.phase}

    def __repr__(self) -> str:
        return (f"Ellipse(center={self.center.tolist()}, semi_axes=({self.a:g}, {self.b:g}), "
                f"period={self.period:g}, phase={self.phase:g})")


class Circle(Ellipse):
    """The ellipse with a = b = ``radius`` [m] (seed 000 Example 2)."""

    kind = "circle"

    def __init__(self, center=(0.0, 0.0), radius: float = 10.0, period: float = 200.0,
                 phase: float = 0.0):
        super().__init__(center, (radius, radius), period, phase)
        self.radius = float(radius)

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "center": self.center.tolist(), "radius": self.radius,
                "period": self.period, "phase": self.phase}

    def __repr__(self) -> str:
        return (f"Circle(center={self.center.tolist()}, radius={self.radius:g}, "
                f"period={self.period:g}, phase={self.phase:g})")


REFERENCE_KINDS = ("ellipse", "circle")
_KEYS = {"ellipse": ("kind", "center", "semi_axes", "period", "phase"),
         "circle": ("kind", "center", "radius", "period", "phase")}


def _vector(field: str, value: Any, length: int, positive: bool = False) -> list[float]:
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise ConfigError(field, f"expected a list of {length} numbers, got {value!r}")
    return [check_number(f"{field}[{i}]", v, 0.0 if positive else -math.inf, math.inf,
                         low_inclusive=not positive) for i, v in enumerate(value)]


def _require(field: str, table: Mapping[str, Any], key: str) -> Any:
    if key not in table:
        raise ConfigError(f"{field}.{key}", "missing required key")
    return table[key]


def make_reference(table: Mapping[str, Any], field: str = "reference") -> Trajectory:
    """Build a reference from its scenario table (strict keys).

    ``kind = "ellipse"``: ``semi_axes = [a, b]``; ``kind = "circle"``: ``radius``; both
    take ``period`` (required, s), ``center`` (default [0, 0], m) and ``phase`` (default
    0, rad). Any other key, a missing one or a bad value raises `ConfigError` naming the
    field, e.g. ``reference.period``.
    """
    if not isinstance(table, Mapping):
        raise ConfigError(field, f"expected a table, got {table!r}")
    table = dict(table)
    kind = check_choice(f"{field}.kind", _require(field, table, "kind"), REFERENCE_KINDS)
    check_keys(field, table, _KEYS[kind])
    center = _vector(f"{field}.center", table.get("center", [0.0, 0.0]), 2)
    period = check_number(f"{field}.period", _require(field, table, "period"), 0.0, math.inf,
                          low_inclusive=False)
    phase = check_number(f"{field}.phase", table.get("phase", 0.0), -math.inf, math.inf)
    if kind == "circle":
        radius = check_number(f"{field}.radius", _require(field, table, "radius"), 0.0, math.inf,
                              low_inclusive=False)
        return Circle(center, radius, period, phase)
    axes = _vector(f"{field}.semi_axes", _require(field, table, "semi_axes"), 2, positive=True)
    return Ellipse(center, axes, period, phase)
