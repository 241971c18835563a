"""Leader references of seed 001: a unicycle driven by (v_r(t), ω_r(t)).

Seed 001 drives every reference the same way: a robot (a real one, robot 1 of the l–ψ and
l–l set-ups, or the "virtual robot" of the cascade controller (4.1)-(4.7)) obeys the
unicycle (3.1)

    ẋ = v_r cos φ,   ẏ = v_r sin φ,   φ̇ = ω_r          (x, y [m], φ [rad])

with inputs v_r(t) [m/s], ω_r(t) [rad/s] that are piecewise constant in time. A `LeaderMotion`
is that input: a list of segments (duration [s], v [m/s], ω [rad/s]) and what follows the
last one (``after``: stop, i.e. v = ω = 0, or keep the last segment's inputs forever).

Kinds (``make_leader`` reads them from a scenario table, strict keys):

- ``unicycle``: constant inputs ``v`` [m/s], ``omega`` [rad/s] (default 0) forever. Seed 001
  §4.1.2 (v_r = 0.1, ω_r = 0.05) and §4.2.2 (v_r = 0.1, ω_r = 0.1).
- ``line``: a straight line at constant ``v`` (ω_r = 0). Seed 001 §4.3.2 and §5.2.2
  (v_i = 0.1, ω_i = 0).
- ``line_arc``: seed 001 §5.2.1 (the second l–ψ experiment, (5.2)): "a straight line for one
  meter with a constant velocity. After the straight line, the leader performs a circle with
  a radius of 0.25 m and an angle of 180°". Keys: ``v`` [m/s] (the paper does not give it;
  default 0.1, the leader speed of every other experiment of seed 001), ``line_length``
  [m] (1.0), ``radius`` [m] (0.25), ``arc_deg`` [degrees] (180), ``turn`` ("left" (default) or
  "right"; the paper does not say), ``after`` ("stop" (default: the trajectory ends) or
  "line": straight on). The arc is run at the same speed, ω_r = ±v/radius. The paper's
  remark that the followers' lengths jump "at the time t = 2.3 seconds ... the point when the
  leader changes from the straight line to the circle" would mean v ≈ 1 m / 2.3 s ≈ 0.43 m/s;
  set ``v = 0.435`` for that reading.
- ``piecewise``: ``segments = [[duration, v, omega], ...]`` and ``after`` ("stop" or "hold").
- ``sine_turn`` (seed 004 Study A (4.1): θ̇_L = 0.09 sin(0.05 t)): constant ``v`` [m/s] and
  ω(t) = ``amplitude`` sin(``frequency`` t + ``phase``) + ``bias`` [rad/s] (frequency
  [rad/s], phase [rad], bias default 0). Not piecewise constant, so it is a `SmoothTurnMotion`
  (no segments): only callers that ask for it (``make_leader(..., smooth=True)``, the seed 004
  controller) accept it. Its heading is exact, its position a Gauss–Legendre quadrature of
  v (cos φ, sin φ) (error below 1e-12 m per 5 s panel at the speeds of the seeds).

A virtual leader also has an initial pose (``pose = [x, y, φ]``, allowed only where the caller
asks for it, e.g. the cascade's virtual robot q_r,0 = [0, −2, 0] of seed 001 §4.1.2).

Pose integration is exact: over a stretch where (v, ω) is constant the unicycle moves on a
circular arc (a line for ω = 0),

    x⁺ = x + v h sinc(ωh/2) cos(φ + ωh/2),   y⁺ = y + v h sinc(ωh/2) sin(φ + ωh/2),
    φ⁺ = φ + ω h,

(sinc(u) = sin(u)/u), and `LeaderMotion.pose` chains these over the segments, splitting at
every breakpoint, so the pose at any t is exact (no step-size error, no drift).

``follow_v0``'s leader robot drives a `random_path` (a smooth path drawn per episode) or a
table's reference under `leader_command`, the tracking law of Kanayama et al. (1990).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from formation_mj.errors import ConfigError
from formation_mj.maths import wrap_angle
from formation_mj.validation import check_choice, check_keys, check_number

LEADER_KINDS = ("unicycle", "line", "line_arc", "piecewise")
SMOOTH_KINDS = ("sine_turn",)
_KEYS = {
    "unicycle": ("kind", "v", "omega"),
    "line": ("kind", "v"),
    "line_arc": ("kind", "v", "line_length", "radius", "arc_deg", "turn", "after"),
    "piecewise": ("kind", "segments", "after"),
    "sine_turn": ("kind", "v", "amplitude", "frequency", "phase", "bias"),
}
_SPEED_LIMIT = 100.0  # |v| [m/s], |ω| [rad/s] accepted in tables (typo guard)


def _sinc(u):
    """sin(u)/u, 1 at u = 0 (series below 1e-4, exact to double precision there)."""
    u = np.asarray(u, dtype=float)
    small = np.abs(u) < 1e-4
    safe = np.where(small, 1.0, u)
    return np.where(small, 1.0 - u * u / 6.0, np.sin(safe) / safe)


def integrate_unicycle(pose, v, omega, h):
    """Exact pose of the unicycle (3.1) after ``h`` [s] with (v [m/s], ω [rad/s]) constant.

    ``pose`` is (x, y, φ) or an array [..., 3]; v, ω, h broadcast. Returns the same shape, φ
    not wrapped.
    """
    pose = np.asarray(pose, dtype=float)
    x, y, phi = pose[..., 0], pose[..., 1], pose[..., 2]
    half = 0.5 * omega * h
    chord = v * h * _sinc(half)
    mid = phi + half
    return np.stack([x + chord * np.cos(mid), y + chord * np.sin(mid), phi + omega * h], axis=-1)


@dataclass(frozen=True)
class Segment:
    """Inputs (v [m/s], ω [rad/s]) held from ``start`` for ``duration`` [s] (inf: forever)."""

    start: float
    duration: float
    v: float
    omega: float

    @property
    def end(self) -> float:
        return self.start + self.duration


class LeaderMotion:
    """Piecewise-constant inputs (v_r(t), ω_r(t)) of a leader and its exact pose.

    Args:
        segments: (duration [s] > 0, v [m/s], ω [rad/s]) in time order, from t = 0.
        after: ``"stop"`` (v = ω = 0 after the last segment) or ``"hold"`` (the last
            segment's inputs forever). A last segment with ``duration = inf`` makes it moot.
        kind: the table kind it came from (for reports).
        params: the table's parameters (for ``as_dict``).
    """

    def __init__(self, segments: Sequence[tuple[float, float, float]], after: str = "stop",
                 kind: str = "piecewise", params: Mapping[str, Any] | None = None):
        if not segments:
            raise ValueError("a leader motion needs at least one segment")
        check_choice("after", after, ("stop", "hold"))
        self.kind = kind
        self.after = after
        self.params = dict(params or {})
        segs, t = [], 0.0
        for duration, v, omega in segments:
            if not duration > 0:
                raise ValueError("segment durations must be positive")
            if not math.isfinite(t):
                raise ValueError("only the last segment may last forever")
            segs.append(Segment(t, float(duration), float(v), float(omega)))
            t += float(duration)
        if math.isfinite(t):
            v, w = (0.0, 0.0) if after == "stop" else (segs[-1].v, segs[-1].omega)
            segs.append(Segment(t, math.inf, v, w))
        self.segments: tuple[Segment, ...] = tuple(segs)
        self._starts = np.array([s.start for s in self.segments])
        # pose0 -> the poses at the ends of segments 0, 1, … integrated whole (`pose`)
        self._segment_ends: dict[tuple[float, ...], list[np.ndarray]] = {}

    # --- inputs -------------------------------------------------------------------------
    @property
    def breakpoints(self) -> tuple[float, ...]:
        """Times [s] at which the inputs change (segment starts after t = 0)."""
        return tuple(s.start for s in self.segments[1:])

    def _index(self, t: float) -> int:
        # right-continuous: at a breakpoint the new segment's inputs apply
        return max(0, int(np.searchsorted(self._starts, t, side="right")) - 1)

    def command(self, t: float) -> tuple[float, float]:
        """(v_r(t) [m/s], ω_r(t) [rad/s]); right-continuous; t < 0 gives the first segment."""
        seg = self.segments[self._index(float(t))]
        return seg.v, seg.omega

    def speed_sup(self) -> float:
        """sup_t |v_r(t)| [m/s]."""
        return max(abs(s.v) for s in self.segments)

    def omega_sup(self) -> float:
        """sup_t |ω_r(t)| [rad/s]."""
        return max(abs(s.omega) for s in self.segments)

    def constant_pieces(self) -> list[tuple[float, float, float, float]]:
        """(start [s], end [s], v, ω) of every segment (end may be inf)."""
        return [(s.start, s.end, s.v, s.omega) for s in self.segments]

    # --- seed 001 (4.4) -----------------------------------------------------------------
    def omega_sq_integral(self, t0: float, t1: float) -> float:
        """∫_{t0}^{t1} ω_r(τ)² dτ [rad²/s] (t0 ≤ t1, exact for the piecewise-constant ω_r)."""
        total = 0.0
        for s in self.segments:
            lo, hi = max(t0, s.start), min(t1, s.end)
            if hi > lo:
                total += s.omega * s.omega * (hi - lo)
        return total

    def excitation_level(self, window: float) -> float:
        """k = inf_{t ≥ 0} ∫_t^{t+δ} ω_r(τ)² dτ for δ = ``window`` [s]: the largest k for which
        the persistent-excitation condition (4.4) of seed 001 holds with that δ.

        ∫_t^{t+δ} ω_r² is piecewise linear in t for piecewise-constant ω_r, so its infimum is
        attained at t = 0, at t = b or t = b − δ for a breakpoint b, or as t → ∞ (the last
        segment's δ ω²); the result is exact.
        """
        if not window > 0:
            raise ValueError("window must be positive")
        candidates = {0.0}
        for b in self.breakpoints:
            candidates.add(b)
            if b - window > 0:
                candidates.add(b - window)
        level = min(self.omega_sq_integral(t, t + window) for t in candidates)
        tail = self.segments[-1]
        return min(level, tail.omega * tail.omega * window)

    # --- pose ---------------------------------------------------------------------------
    def pose(self, t: float, pose0: Sequence[float] | np.ndarray) -> np.ndarray:
        """Exact (x, y, φ) at time ``t`` ≥ 0 [s] from ``pose0`` at t = 0 (φ not wrapped):
        the segments integrated one after the other. The poses at the ends of the whole
        segments passed are kept (per ``pose0``), so an env asking at every step integrates
        one segment, not all since t = 0 (the same numbers: the same integrations)."""
        t = float(t)
        pose = np.asarray(pose0, dtype=float).copy()
        kept = self.__dict__.setdefault("_segment_ends", {})  # (absent from older pickles)
        if len(kept) > 8:  # a few start poses at a time
            kept.clear()
        ends = kept.setdefault(tuple(pose.tolist()), [])
        for k, s in enumerate(self.segments):
            if t <= s.start:
                break
            if t >= s.end and k < len(ends):  # a whole segment integrated before
                pose = ends[k].copy()
                continue
            h = min(t, s.end) - s.start
            pose = integrate_unicycle(pose, s.v, s.omega, h)
            if t >= s.end and k == len(ends):  # (every segment before it whole, too)
                ends.append(pose.copy())
        return pose

    def poses(self, ts, pose0: Sequence[float] | np.ndarray) -> np.ndarray:
        """[len(ts), 3] poses at the times ``ts`` (each exact)."""
        return np.array([self.pose(t, pose0) for t in np.ravel(ts)])

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, **self.params}

    def __repr__(self) -> str:
        return f"LeaderMotion(kind={self.kind!r}, {self.params})"


class SmoothTurnMotion:
    """A leader at constant speed v [m/s] with ω(t) = a sin(f t + φ0) + b [rad/s] (kind
    ``sine_turn``). Same reading interface as `LeaderMotion` (command, pose, poses,
    speed_sup, omega_sup, as_dict); no segments, no breakpoints.

    Heading φ(t) = φ(0) + b t + (a/f)(cos φ0 − cos(f t + φ0)) exactly; position by 8-point
    Gauss–Legendre quadrature on panels of at most ``panel`` seconds.
    """

    kind = "sine_turn"
    breakpoints: tuple[float, ...] = ()

    def __init__(self, v: float, amplitude: float, frequency: float, phase: float = 0.0,
                 bias: float = 0.0, panel: float = 5.0):
        if not frequency > 0:
            raise ValueError("frequency must be positive")
        self.v, self.amplitude, self.frequency = float(v), float(amplitude), float(frequency)
        self.phase, self.bias, self.panel = float(phase), float(bias), float(panel)
        self.params = {"v": self.v, "amplitude": self.amplitude, "frequency": self.frequency,
                       "phase": self.phase, "bias": self.bias}
        self._nodes, self._weights = np.polynomial.legendre.leggauss(8)

    def command(self, t: float) -> tuple[float, float]:
        """(v [m/s], ω(t) [rad/s])."""
        return self.v, self.amplitude * math.sin(self.frequency * float(t) + self.phase) + self.bias

    def heading(self, t, phi0: float = 0.0):
        """φ(t) [rad] from φ(0) = ``phi0`` (exact; arrays allowed)."""
        a, f, p0 = self.amplitude, self.frequency, self.phase
        return phi0 + self.bias * t + (a / f) * (math.cos(p0) - np.cos(f * np.asarray(t) + p0))

    def speed_sup(self) -> float:
        return abs(self.v)

    def omega_sup(self) -> float:
        return abs(self.amplitude) + abs(self.bias)

    def pose(self, t: float, pose0: Sequence[float] | np.ndarray) -> np.ndarray:
        """(x, y, φ) at ``t`` ≥ 0 [s] from ``pose0`` at t = 0 (φ not wrapped)."""
        t = float(t)
        x0, y0, phi0 = (float(c) for c in pose0)
        if t <= 0.0:
            return np.array([x0, y0, phi0])
        panels = max(1, int(math.ceil(t / self.panel)))
        edges = np.linspace(0.0, t, panels + 1)
        half = 0.5 * np.diff(edges)
        mid = 0.5 * (edges[1:] + edges[:-1])
        s = (mid[:, None] + half[:, None] * self._nodes[None, :]).ravel()
        w = (half[:, None] * self._weights[None, :]).ravel()
        phi = self.heading(s, phi0)
        return np.array([x0 + self.v * float(np.sum(w * np.cos(phi))),
                         y0 + self.v * float(np.sum(w * np.sin(phi))),
                         float(self.heading(t, phi0))])

    def poses(self, ts, pose0: Sequence[float] | np.ndarray) -> np.ndarray:
        return np.array([self.pose(t, pose0) for t in np.ravel(ts)])

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, **self.params}

    def __repr__(self) -> str:
        return f"SmoothTurnMotion({self.params})"


@dataclass(frozen=True)
class Leader:
    """A leader definition from a table: its inputs and, for a virtual leader, its pose at
    t = 0 (None when the table gave none)."""

    motion: LeaderMotion | SmoothTurnMotion
    pose0: tuple[float, float, float] | None = None


class VirtualRobot:
    """A virtual robot driven by a `LeaderMotion` from ``pose0``; ``advance(h)`` integrates
    exactly over [t, t + h], splitting at the motion's breakpoints."""

    def __init__(self, motion: LeaderMotion, pose0: Sequence[float] | np.ndarray):
        self.motion = motion
        self.pose0 = np.asarray(pose0, dtype=float).copy()
        self.reset()

    def reset(self) -> None:
        self.time = 0.0
        self.pose = self.pose0.copy()

    def advance(self, h: float) -> np.ndarray:
        t0, t1 = self.time, self.time + float(h)
        pose = self.pose
        for s in self.motion.segments:
            lo, hi = max(t0, s.start), min(t1, s.end)
            if hi > lo:
                pose = integrate_unicycle(pose, s.v, s.omega, hi - lo)
        self.pose, self.time = pose, t1
        return pose.copy()


# --- tables -----------------------------------------------------------------------------
def _number(field: str, table: Mapping[str, Any], key: str, default=None, low=-_SPEED_LIMIT,
            high=_SPEED_LIMIT, low_inclusive=True) -> float:
    if key not in table:
        if default is None:
            raise ConfigError(f"{field}.{key}", "missing required key")
        return float(default)
    return check_number(f"{field}.{key}", table[key], low, high, low_inclusive=low_inclusive)


def _pose(field: str, value: Any) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ConfigError(field, f"expected [x, y, phi] (m, m, rad), got {value!r}")
    x, y, phi = (check_number(f"{field}[{i}]", v, -1e6, 1e6) for i, v in enumerate(value))
    return x, y, phi


def make_leader(table: Mapping[str, Any], field: str = "leader", pose: str = "forbidden",
                smooth: bool = False) -> Leader:
    """Build a `Leader` from a scenario table (strict keys; see the module docstring).

    Args:
        table: e.g. ``{kind = "unicycle", v = 0.1, omega = 0.1}``.
        field: dotted name for errors (e.g. ``controller.leader``).
        pose: ``"forbidden"`` (a real robot: its pose is its ``[[robots]]`` pose),
            ``"required"`` (a virtual leader) or ``"optional"``.
        smooth: also accept the kinds of ``SMOOTH_KINDS`` (a `SmoothTurnMotion`, which has no
            segments: only for callers that read nothing but its commands and poses).

    Raises `ConfigError` naming ``<field>.<key>`` for a missing, unknown or bad key.
    """
    if not isinstance(table, Mapping):
        raise ConfigError(field, f"expected a table, got {table!r}")
    table = dict(table)
    check_choice("pose", pose, ("forbidden", "required", "optional"))
    kinds = LEADER_KINDS + (SMOOTH_KINDS if smooth else ())
    if "kind" not in table:
        raise ConfigError(f"{field}.kind", f"missing required key; allowed: {', '.join(kinds)}")
    kind = check_choice(f"{field}.kind", table["kind"], kinds)
    allowed = _KEYS[kind] + (("pose",) if pose != "forbidden" else ())
    check_keys(field, table, allowed)
    pose0 = None
    if "pose" in table:
        pose0 = _pose(f"{field}.pose", table["pose"])
    elif pose == "required":
        raise ConfigError(f"{field}.pose", "missing required key: the virtual leader's initial "
                                           "pose [x, y, phi] (m, m, rad)")

    if kind == "sine_turn":
        v = _number(field, table, "v")
        amp = _number(field, table, "amplitude")
        freq = _number(field, table, "frequency", None, 0.0, 1e3, low_inclusive=False)
        phase = _number(field, table, "phase", 0.0, -1e3, 1e3)
        bias = _number(field, table, "bias", 0.0)
        return Leader(SmoothTurnMotion(v, amp, freq, phase, bias), pose0)
    if kind == "unicycle":
        v = _number(field, table, "v")
        w = _number(field, table, "omega", 0.0)
        motion = LeaderMotion([(math.inf, v, w)], kind=kind, params={"v": v, "omega": w})
    elif kind == "line":
        v = _number(field, table, "v")
        motion = LeaderMotion([(math.inf, v, 0.0)], kind=kind, params={"v": v})
    elif kind == "line_arc":
        v = _number(field, table, "v", 0.1, 0.0, _SPEED_LIMIT, low_inclusive=False)
        length = _number(field, table, "line_length", 1.0, 0.0, 1e4)
        radius = _number(field, table, "radius", 0.25, 0.0, 1e4, low_inclusive=False)
        arc_deg = _number(field, table, "arc_deg", 180.0, 0.0, 36000.0, low_inclusive=False)
        turn = check_choice(f"{field}.turn", table.get("turn", "left"), ("left", "right"))
        after = check_choice(f"{field}.after", table.get("after", "stop"), ("stop", "line"))
        w = (v / radius) * (1.0 if turn == "left" else -1.0)
        segments = []
        if length > 0:
            segments.append((length / v, v, 0.0))
        segments.append((math.radians(arc_deg) * radius / v, v, w))
        if after == "line":
            segments.append((math.inf, v, 0.0))
        motion = LeaderMotion(segments, after="stop", kind=kind,
                              params={"v": v, "line_length": length, "radius": radius,
                                      "arc_deg": arc_deg, "turn": turn, "after": after})
    else:  # piecewise
        raw = table.get("segments")
        if not isinstance(raw, list) or not raw:
            raise ConfigError(f"{field}.segments", "expected a non-empty array of "
                                                   "[duration, v, omega] (s, m/s, rad/s)")
        segments = []
        for i, seg in enumerate(raw):
            where = f"{field}.segments[{i}]"
            if not isinstance(seg, list) or len(seg) != 3:
                raise ConfigError(where, f"expected [duration, v, omega], got {seg!r}")
            d = check_number(f"{where}[0]", seg[0], 0.0, 1e6, low_inclusive=False)
            v = check_number(f"{where}[1]", seg[1], -_SPEED_LIMIT, _SPEED_LIMIT)
            w = check_number(f"{where}[2]", seg[2], -_SPEED_LIMIT, _SPEED_LIMIT)
            segments.append((d, v, w))
        after = check_choice(f"{field}.after", table.get("after", "stop"), ("stop", "hold"))
        motion = LeaderMotion(segments, after=after, kind=kind,
                              params={"segments": [list(s) for s in segments], "after": after})
    return Leader(motion, pose0)


# --- a random leader path and the law that tracks it (follow_v0's leader) ---------------
def random_path(rng: np.random.Generator, duration: float, speed, turn: float, segment) -> LeaderMotion:
    """A smooth random reference: piecewise-constant (v_r, ω_r) with v_r ~ U(speed), ω_r ~
    U(−turn, turn), durations ~ U(segment) [s], until ``duration`` [s] is covered (then the
    last inputs hold). Driven through the unicycle (seed 001 (3.1)) the path's heading is
    continuous and its curvature piecewise constant (lines and arcs joined tangentially)."""
    segments: list[tuple[float, float, float]] = []
    t = 0.0
    while t < duration or not segments:
        d = float(rng.uniform(*segment))
        segments.append((d, float(rng.uniform(*speed)), float(rng.uniform(-turn, turn))))
        t += d
    return LeaderMotion(segments, after="hold", kind="random",
                        params={"segments": [list(s) for s in segments]})


def leader_command(pose, reference, v_r: float, w_r: float, gains) -> tuple[float, float]:
    """The leader's tracking law (Kanayama, Kimura, Miyazaki, Noguchi 1990): with the error
    of the reference pose q_r = (x_r, y_r, θ_r) in the leader's frame

        e_x = cos θ (x_r − x) + sin θ (y_r − y),  e_y = −sin θ (x_r − x) + cos θ (y_r − y),
        e_θ = wrap(θ_r − θ),

    v = v_r cos e_θ + k_x e_x [m/s],  ω = ω_r + v_r (k_y e_y + k_θ sin e_θ) [rad/s].
    It is locally asymptotically stable for v_r > 0 and k_x, k_y, k_θ > 0; the env clips the
    result to the robot's limits (the leader is not an agent: its command bypasses the
    follower's channel)."""
    k_x, k_y, k_t = gains
    dx, dy = reference[0] - pose[0], reference[1] - pose[1]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    e_x, e_y = c * dx + s * dy, -s * dx + c * dy
    e_t = float(wrap_angle(reference[2] - pose[2]))
    return v_r * math.cos(e_t) + k_x * e_x, w_r + v_r * (k_y * e_y + k_t * math.sin(e_t))
