"""Scalar metrics of a run, computed from its recorded arrays.

Definitions (all per robot, in scenario order):

- position error e_i(t) = |(x_i, y_i)(t) − target_i(t)| [m], the distance to the robot's
  desired position at that step (its formation slot, or the reference for one robot).
- ``max_error`` / ``rms_error``: max and root-mean-square of e_i over the last half of the
  run (records with t ≥ t_end / 2).
- ``settling_time``: the time to settle into the robot's *final band* — the first recorded
  time after which e_i stays inside ``settling_band`` until the end of the run, where
  ``settling_band`` = max(``SETTLING_THRESHOLD`` = 5 cm, (1 + ``SETTLING_MARGIN``) × max of
  e_i over the last half), with a 5 % margin as in the classic 5 % settling criterion (so a
  flat plateau settles where it starts). It is measured against the error the run ends
  with, not against an absolute accuracy: a controller that converges to its target settles
  into the classic 5 cm band; the seeds' saturated controllers converge only to a
  neighbourhood (seed 000's robot lags its moving target by D* ≈ 0.16 m, its ultimate bound
  b_D), and then the band is that ultimate bound as the run shows it (in the spirit of the
  seed 000 figure "D(t) ≤ b_D for t > 22 s"), however wide. It is 0.0 if the error was
  always inside the band, and None (never settled) while the error still grows: when its
  max over the last quarter of the run exceeds (1 + margin) × its max over the third quarter
  plus ``SETTLING_GROWTH`` (1 cm). Read it beside ``time_to_5cm``.
- ``time_to_5cm``: the time to come within the absolute 5 cm band — the first recorded time
  after which e_i stays below 5 cm (``None``, JSON null, if it is above 5 cm at the last
  record).
- ``saturated_fraction``: fraction of control steps during which at least one of the robot's
  two motors was saturated (``Simulator.motor_saturated``).
- ``max_abs_v`` / ``max_abs_omega``: max |v| [m/s] and |ω| [rad/s] of the measured body
  velocity; ``max_abs_cmd_v`` / ``max_abs_cmd_omega`` the same for the controller's output
  before saturation.

Run-level: ``max_error``, ``rms_error`` (over all robots), ``saturated_fraction`` (their mean),
``settling_time``, ``time_to_5cm`` (the last robot's; None if any robot never),
``settling_band`` (the widest robot's).

Payload (when the scenario carries one and the backend simulates it):

- ``payload_dropped``: whether the box was dropped, defined as its centre falling more than
  ``DROP_HEIGHT`` (5 cm) below its start height, or its tilt exceeding ``DROP_TILT``
  (0.5 rad); ``payload_drop_time`` is the first recorded time that happened (None if never).
- ``payload_max_tilt`` [rad], ``payload_final_offset`` [m]: the box centre's final horizontal
  distance from the carriers' mean position.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from formation_mj.maths import tilt_from_quat

SETTLING_THRESHOLD = 0.05  # m
SETTLING_MARGIN = 0.05  # relative margin above the last half's maximum error
SETTLING_GROWTH = 0.01  # m; more growth than this from the third to the last quarter: not settled
DROP_HEIGHT = 0.05  # m
DROP_TILT = 0.5  # rad


def position_errors(pose: np.ndarray, target: np.ndarray) -> np.ndarray:
    """[T, N] distance between each robot's position and its target."""
    return np.linalg.norm(np.asarray(pose)[..., :2] - np.asarray(target), axis=-1)


def time_below(t: np.ndarray, error: np.ndarray, threshold: float,
               inclusive: bool = False) -> float | None:
    """First time after which ``error`` stays below ``threshold`` (or at it, ``inclusive``);
    0.0 if it always did, None if it is outside at the last record."""
    error = np.asarray(error)
    above = np.flatnonzero(error > threshold if inclusive else error >= threshold)
    if above.size == 0:
        return 0.0
    last = int(above[-1])
    if last == len(t) - 1:
        return None
    return round(float(t[last + 1]), 9)


def settling_band(t: np.ndarray, error: np.ndarray,
                  threshold: float = SETTLING_THRESHOLD) -> float:
    """max(threshold, (1 + SETTLING_MARGIN) · max of ``error`` over the last half)."""
    t, error = np.asarray(t, dtype=float), np.asarray(error, dtype=float)
    half = t >= t[-1] / 2.0
    return float(max(threshold, (1.0 + SETTLING_MARGIN) * np.max(error[half])))


def settling_time(t: np.ndarray, error: np.ndarray,
                  threshold: float = SETTLING_THRESHOLD) -> float | None:
    """First time after which ``error`` stays inside `settling_band`, None while the error
    still grows (module docstring)."""
    t, error = np.asarray(t, dtype=float), np.asarray(error, dtype=float)
    third = (t >= t[-1] / 2.0) & (t < 0.75 * t[-1])
    last = t >= 0.75 * t[-1]
    if third.any() and last.any():
        if error[last].max() > (1.0 + SETTLING_MARGIN) * error[third].max() + SETTLING_GROWTH:
            return None
    band = settling_band(t, error, threshold)
    return time_below(t, error, band, inclusive=True)


def _f(x: Any) -> float:
    return float(x)


def robot_metrics(t: np.ndarray, pose: np.ndarray, target: np.ndarray, cmd: np.ndarray,
                  vel: np.ndarray, saturated: np.ndarray | None) -> list[dict[str, Any]]:
    """Per-robot metrics (see module docstring) from [T], [T,N,3], [T,N,2] arrays."""
    t = np.asarray(t, dtype=float)
    err = position_errors(pose, target)
    half = t >= t[-1] / 2.0 if t.size else np.zeros(0, bool)
    if not half.any():
        half = np.ones_like(t, dtype=bool)
    out = []
    for i in range(err.shape[1]):
        e_last = err[half, i]
        sat = 0.0
        if saturated is not None and len(saturated):
            sat = float(np.mean(np.any(np.asarray(saturated)[:, i], axis=-1)))
        out.append({
            "robot": i,
            "max_error": _f(np.max(e_last)),
            "rms_error": _f(np.sqrt(np.mean(e_last ** 2))),
            "final_error": _f(err[-1, i]),
            "settling_time": settling_time(t, err[:, i]),
            "settling_band": settling_band(t, err[:, i]),
            "time_to_5cm": time_below(t, err[:, i], SETTLING_THRESHOLD),
            "saturated_fraction": sat,
            "max_abs_v": _f(np.max(np.abs(vel[:, i, 0]))),
            "max_abs_omega": _f(np.max(np.abs(vel[:, i, 1]))),
            "max_abs_cmd_v": _f(np.max(np.abs(cmd[:, i, 0]))),
            "max_abs_cmd_omega": _f(np.max(np.abs(cmd[:, i, 1]))),
        })
    return out


def payload_metrics(t: np.ndarray, payload_pose: np.ndarray, payload_tilt: np.ndarray | None,
                    pose: np.ndarray | None = None,
                    carriers: tuple[int, ...] | None = None) -> dict[str, Any]:
    """Payload metrics (see module docstring). ``payload_pose`` [T, 7] (x, y, z, quat)."""
    t = np.asarray(t, dtype=float)
    p = np.asarray(payload_pose, dtype=float)
    tilt = (np.asarray(payload_tilt, dtype=float) if payload_tilt is not None
            else tilt_from_quat(p[:, 3:7]))
    drop = (p[:, 2] < p[0, 2] - DROP_HEIGHT) | (tilt > DROP_TILT)
    hit = np.flatnonzero(drop)
    out: dict[str, Any] = {
        "payload_dropped": bool(hit.size),
        "payload_drop_time": round(float(t[hit[0]]), 9) if hit.size else None,
        "payload_max_tilt": _f(np.max(tilt)),
        "payload_start_height": _f(p[0, 2]),
        "payload_min_height": _f(np.min(p[:, 2])),
        "drop_definition": f"centre {DROP_HEIGHT:g} m below its start height or tilt > "
                           f"{DROP_TILT:g} rad",
    }
    if pose is not None and carriers:
        centre = np.asarray(pose)[-1, list(carriers), :2].mean(axis=0)
        out["payload_final_offset"] = _f(np.linalg.norm(p[-1, :2] - centre))
    return out


def compute_metrics(records: Mapping[str, np.ndarray], *,
                    carriers: tuple[int, ...] | None = None) -> dict[str, Any]:
    """All metrics of a run from its record arrays (keys as in ``trajectory.npz``)."""
    t = records["t"]
    robots = robot_metrics(t, records["pose"], records["target"], records["cmd"],
                           records["vel"], records.get("saturated"))
    out: dict[str, Any] = {
        "n_steps": int(len(t)),
        "t_end": float(t[-1]) if len(t) else 0.0,
        "settling_threshold": SETTLING_THRESHOLD,
        "robots": robots,
        "max_error": max(r["max_error"] for r in robots),
        "rms_error": float(math.sqrt(np.mean([r["rms_error"] ** 2 for r in robots]))),
        "saturated_fraction": float(np.mean([r["saturated_fraction"] for r in robots])),
    }
    for key in ("settling_time", "time_to_5cm"):
        times = [r[key] for r in robots]
        out[key] = None if any(s is None for s in times) else max(times)
    out["settling_band"] = max(r["settling_band"] for r in robots)
    if "payload_pose" in records:
        out.update(payload_metrics(t, records["payload_pose"], records.get("payload_tilt"),
                                   records["pose"], carriers))
    return out
