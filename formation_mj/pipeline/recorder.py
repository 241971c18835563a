"""What a run records step by step: named per-step arrays and the intervals of contact.

One recorder serves scenario runs (`formation_mj.pipeline.runner`) and evaluation episodes
(`formation_mj.rl.evaluation`):

- `read_state` / `read_motors`: what a record holds of the simulator — its state at t_k
  (before the step) and what the motors did during the step;
- `Recorder`: rows of named values. A column is made the first time a name is put (its row
  shape and dtype from that value: bool stays bool, every other number is float64) and
  rows that did not get a value hold NaN (False for bool). Rows are stored in chunks of
  `CHUNK_ROWS`, so memory follows the steps actually taken — a 10⁷-step run does not claim
  its gigabytes at the start, and an interrupted one never holds more than it recorded;
- `CollisionLog`: robot–robot and robot–obstacle contacts (`Simulator.collisions`) as
  intervals ``{"robots": [i, j] | "robot": i, "obstacle": k, "t_start", "t_end"}``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from formation_mj.physics.world import Collisions

CHUNK_ROWS = 4096
COLLISION_MERGE_GAP = 0.5  # s; a contact broken off for less counts as the same collision


def read_state(sim) -> dict[str, Any]:
    """The simulator at t_k, before the step: ``pose`` [N,3] (x, y, θ), ``vel`` [N,2]
    (v, ω), ``wheel_speed`` [N,2] rad/s and, when the backend simulates a payload,
    ``payload_pose`` [7], ``payload_tilt`` rad, ``payload_contact`` [N] N."""
    state: dict[str, Any] = {"pose": np.array(sim.robot_poses(), dtype=float),
             "vel": np.array(sim.body_velocities(), dtype=float),
             "wheel_speed": np.array(sim.wheel_speeds(), dtype=float)}
    box = sim.payload_pose()
    if box is not None:
        state["payload_pose"] = np.array(box, dtype=float)
        state["payload_tilt"] = float(sim.payload_tilt())
        state["payload_contact"] = np.array(sim.payload_contact_forces(), dtype=float)
    return state


def read_motors(sim) -> dict[str, np.ndarray]:
    """What the motors did during the last control step (read after it): ``voltage`` [N,2]
    V, ``torque`` [N,2] N·m, ``saturated`` [N,2] bool, ``slip`` [N,2]."""
    return {"voltage": np.array(sim.motor_voltages(), dtype=float),
            "torque": np.array(sim.motor_torques(), dtype=float),
            "saturated": np.array(sim.motor_saturated(), dtype=bool),
            "slip": np.array(sim.slip_ratios(), dtype=float)}


class _Column:
    """One named column: its chunks, and the one the current row falls in."""

    __slots__ = ("shape", "dtype", "fill", "chunks", "current", "index")

    def __init__(self, value: np.ndarray):
        self.shape = value.shape
        self.dtype = np.dtype(bool) if value.dtype == bool else np.dtype(float)
        self.fill = False if self.dtype == bool else np.nan
        self.chunks: list[np.ndarray] = []
        self.index = -1  # of ``current`` in ``chunks``

    def reach(self, index: int) -> None:
        """Make chunk ``index`` current (and any chunk before it a late column skipped)."""
        while len(self.chunks) <= index:
            self.chunks.append(np.full((CHUNK_ROWS, *self.shape), self.fill, self.dtype))
        self.current, self.index = self.chunks[index], index


class Recorder:
    """Rows of named values (module docstring). ``new_row()`` starts row ``length``;
    ``put`` writes into the current row; `finish` hands over the arrays."""

    def __init__(self):
        self._columns: dict[str, _Column] = {}
        self.length = 0  # rows started
        self._chunk, self._offset = 0, -1  # where the current row lies

    def new_row(self) -> None:
        self._chunk, self._offset = divmod(self.length, CHUNK_ROWS)
        self.length += 1

    def put(self, name: str, value: Any) -> None:
        """``value`` into the current row of column ``name``; a value of another shape
        than the column's raises ValueError."""
        column = self._columns.get(name)
        if column is None:
            column = self._columns[name] = _Column(np.asarray(value))
        if column.index != self._chunk:  # once per chunk: the fast path is one assignment
            column.reach(self._chunk)
        column.current[self._offset] = value

    def put_all(self, values: Mapping[str, Any]) -> None:
        for name, value in values.items():
            self.put(name, value)

    def finish(self, length: int | None = None) -> dict[str, np.ndarray]:
        """The first ``length`` rows (default all) as ``name -> [length, *shape]`` arrays.
        Hands the data over: the recorder is empty afterwards, and each column's chunks
        are released as it is joined, so the peak stays near one copy of the records."""
        length = self.length if length is None else length
        used = -(-length // CHUNK_ROWS)
        out: dict[str, np.ndarray] = {}
        for name in list(self._columns):
            column = self._columns.pop(name)
            if used:
                column.reach(used - 1)  # a column never put in the last chunks
                out[name] = np.concatenate(column.chunks[:used])[:length]
            else:
                out[name] = np.zeros((0, *column.shape), column.dtype)
            column.chunks.clear()
        self.length, self._chunk, self._offset = 0, 0, -1
        return out


class CollisionLog:
    """Contact intervals from one `Collisions` reading per record.

    ``t_start`` is the first recorded time at which a pair touched, ``t_end`` the first
    recorded time at which it no longer did — or the time the run reached, for a pair
    still in contact at the end (``"until_end": true``). Robots pressed together chatter in
    and out of contact from one step to the next: a contact that resumes within
    ``merge_gap`` seconds of its end continues the same interval.
    """

    def __init__(self, merge_gap: float = COLLISION_MERGE_GAP):
        self.merge_gap = merge_gap
        self._open: dict[tuple[str, int, int], float] = {}  # pair -> t_start
        self._ended: dict[tuple[str, int, int], tuple[float, float]] = {}  # last (t0, t1)
        self._closed: list[tuple[tuple[str, int, int], float, float]] = []

    def update(self, t: float, collisions: Collisions) -> None:
        now = ({("robots", i, j) for i, j in collisions.robots}
               | {("obstacle", i, k) for i, k in collisions.obstacles})
        for key in now - self._open.keys():
            ended = self._ended.pop(key, None)  # its last (t0, t1)
            if ended is not None and t - ended[1] <= self.merge_gap:
                self._open[key] = ended[0]  # the same collision, after a short break
            else:
                if ended is not None:
                    self._closed.append((key, ended[0], ended[1]))
                self._open[key] = t
        for key in self._open.keys() - now:
            self._ended[key] = (self._open.pop(key), t)

    @staticmethod
    def _interval(key, t_start: float, t_end: float, until_end: bool) -> dict[str, Any]:
        kind, a, b = key
        who = {"robots": [a, b]} if kind == "robots" else {"robot": a, "obstacle": b}
        return {**who, "t_start": t_start, "t_end": t_end, "until_end": until_end}

    def intervals(self, t_reached: float) -> list[dict[str, Any]]:
        """Every interval, by start time; pairs still touching end at ``t_reached``."""
        done = self._closed + [(key, t0, t1) for key, (t0, t1) in self._ended.items()]
        rows = [(t0, key, self._interval(key, t0, t1, False)) for key, t0, t1 in done]
        rows += [(t0, key, self._interval(key, t0, t_reached, True))
                 for key, t0 in self._open.items()]
        return [interval for _, _, interval in sorted(rows, key=lambda row: row[:2])]
