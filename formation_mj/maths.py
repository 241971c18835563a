"""Pure planar maths every layer uses: angles, frames, quaternions, the unicycle step, and the
"whole multiple of a period" check of the loop rates. numpy only; imports nothing of the
package but its errors, so anything may import it.

Angles are in radians, positions in metres, times in seconds. Quaternions are MuJoCo's
(w, x, y, z).
"""

from __future__ import annotations

import math

import numpy as np

from formation_mj.errors import ConfigError

TWO_PI = 2.0 * math.pi


def wrap_angle(theta):
    """θ wrapped to (-π, π] [rad], elementwise; angles already inside are returned
    bit-exactly. A Python (or numpy) float gives a float, computed with `math` (controllers
    wrap scalars many times per step, and numpy's scalar path costs ten times more)."""
    if isinstance(theta, float):
        return theta - TWO_PI * math.ceil((theta - math.pi) / TWO_PI)
    return theta - TWO_PI * np.ceil((theta - math.pi) / TWO_PI)


def clip(x, low, high, out=None):
    """``np.clip(x, low, high)`` for ``low <= high``, bit for bit (NaN passes through, as
    there), as the two ufuncs it is made of: np.clip's Python layers cost more than the
    ufuncs on the small arrays of one env's step, which calls it many times."""
    return np.minimum(np.maximum(x, low, out=out), high, out=out)


def mean(x: np.ndarray, axis: int) -> np.ndarray:
    """``x.mean(axis)`` of a float array, bit for bit (np.mean's sum, then a division by the
    count), without np.mean's Python layers."""
    return np.add.reduce(x, axis=axis) / x.shape[axis]


def yaw_from_quat(quat) -> np.ndarray:
    """Yaw [rad] (rotation about the world z axis) of unit quaternions (w, x, y, z) [..., 4]."""
    quat = np.asarray(quat, dtype=float)
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def tilt_from_quat(quat) -> np.ndarray:
    """Angle [rad] between a body's z axis and the world's, from quaternions (w, x, y, z)
    [..., 4] (normalised here, so a slightly denormalised one reads right)."""
    q = np.asarray(quat, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    norm2 = w * w + x * x + y * y + z * z
    zz = 1.0 - 2.0 * (x * x + y * y) / np.where(norm2 > 0, norm2, 1.0)
    return np.arccos(np.clip(zz, -1.0, 1.0))


def yaw_quat(yaw: float) -> list[float]:
    """Unit quaternion (w, x, y, z) of a rotation by ``yaw`` [rad] about z."""
    return [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]


def to_body_frame(vectors, theta) -> np.ndarray:
    """World-frame planar vectors [..., 2] expressed in frames rotated by ``theta`` [...]:
    R(θ)ᵀ v."""
    vectors = np.asarray(vectors, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    x, y = vectors[..., 0], vectors[..., 1]
    return np.stack([c * x + s * y, -s * x + c * y], axis=-1)


def to_world_frame(vectors, theta) -> np.ndarray:
    """Planar vectors [..., 2] given in frames rotated by ``theta`` [...], in the world
    frame: R(θ) v (the inverse of `to_body_frame`)."""
    vectors = np.asarray(vectors, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    x, y = vectors[..., 0], vectors[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def rk4_unicycle(x, y, theta, v, omega, h):
    """One classic RK4 step of the unicycle, seed 000 (1), over ``h`` [s] with (v [m/s],
    ω [rad/s]) held constant.

    ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω. Since θ̇ is constant over the step, the RK4 stages are
    θ, θ + hω/2 (twice) and θ + hω, and the update is exactly
    x⁺ = x + h v (cos θ + 4 cos(θ + hω/2) + cos(θ + hω)) / 6 (sin for y), θ⁺ = θ + hω.
    Arrays of equal (or broadcastable) shape; returns (x⁺, y⁺, θ⁺), θ⁺ not wrapped.
    """
    half = theta + (0.5 * h) * omega
    full = theta + h * omega
    weight = h / 6.0 * v
    x_new = x + weight * (np.cos(theta) + 4.0 * np.cos(half) + np.cos(full))
    y_new = y + weight * (np.sin(theta) + 4.0 * np.sin(half) + np.sin(full))
    return x_new, y_new, full


def whole_multiple(field: str, value: float, period: float, what: str, *,
                   minimum: int = 1, label: str | None = None, context: str = "") -> int:
    """``value / period`` as an integer if ``value`` [s] is a whole multiple (at least
    ``minimum`` times) of ``period`` [s]; `ConfigError` on ``field`` otherwise.

    The message reads "<label or value> s must be a whole multiple of <what> <period> s
    <context>", e.g. ``what="the wheel-speed loop period"``. One check for every loop rate
    (speed loop in physics steps, control step in speed-loop periods, controller period in
    control steps, channel delay in controller periods)."""
    ratio = value / period
    count = int(round(ratio))
    if count < minimum or abs(ratio - count) > 1e-6:
        name = label if label is not None else f"{value:g} s"
        tail = f" {context}" if context else ""
        raise ConfigError(field, f"{name} must be a whole multiple of {what} {period:g} s{tail}")
    return count
