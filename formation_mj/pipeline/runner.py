"""Run a scenario: controller and simulator in a loop, then write the results.

``run(scenario)`` goes through three stages:

1. **set-up** (`_set_up`): the backend choice, a fresh controller and the simulator
   (`formation_mj.physics.make_simulator`), the output folder (`RunFolder`: checked, not yet
   made) and the memory the records will need (`record_bytes`, refused beyond
   `MEMORY_FRACTION` of the machine's available memory). Bad input raises a one-line
   `ConfigError` here, before anything is created. Then the header, the scenario's warnings
   and the controller's feasibility report are printed.
2. **the loop** (`_loop`), for every control step k (t_k = k·control_dt)::

       obs = Observation(t_k, sim.robot_poses(), sim.body_velocities())
       out = controller.compute(obs)           # cmd recorded here, BEFORE any saturation
       sim.step(out.cmd, "unicycle")           # the simulator clips to the hardware

   With the scenario's ``[effects]`` (`formation_mj.control.effects`; seed 001's real-robot
   effects) the controller samples every ``1/controller_rate`` s and its output is held in
   between (the recorded ``cmd`` and ``target`` are the held ones); it sees ``odometry``
   instead of the truth when encoders are modelled, its readings through ``sensor_noise``
   and ``sensor_dropout``, and its robots' messages pass a channel with ``message_delay``
   and ``message_loss`` — a robot that lost a message of one of its leaders
   (``Controller.leaders_of``) keeps its previous command at that sample. The commands
   reach the robots through ``command_delay`` and ``command_loss`` (the recorded ``cmd`` is
   the controller's, before the channel). A
   controller with ``needs_camera`` gets ``extras["camera"]`` (`formation_mj.control.camera`)
   from the scenario's ``[sensors.camera]``, else from its own ``camera_spec()``, each robot
   watching its first leader (−1 without one), with its own generator seeded from the
   scenario's seed (`CAMERA_STREAM`).
3. **finishing** (`_finish`): metrics, then ``trajectory.npz``, ``plots/*.png``,
   ``video.mp4`` and ``metrics.json`` written into the run folder's staging copy, which
   then replaces the output folder whole (`formation_mj.pipeline.output`).

Recorded arrays (``trajectory.npz``; robot order = scenario order; T = number of control
steps, N = robots). State at t_k (read before the step, `formation_mj.pipeline.recorder`):

- ``t`` [T] s; ``pose`` [T,N,3] (x, y, θ) true; ``vel`` [T,N,2] measured (v, ω);
  ``measured_pose`` [T,N,3] the odometry the controller saw (with encoders only);
  ``wheel_speed`` [T,N,2] (left, right) rad/s;
- ``cmd`` [T,N,2] the controller's (v, ω) output before saturation; ``target`` [T,N,2] each
  robot's desired position; ``info_<name>`` [T,N] the controller's diagnostics;
- with a payload on a backend that simulates it (MuJoCo): ``payload_pose`` [T,7]
  (x, y, z, qw, qx, qy, qz), ``payload_tilt`` [T] rad, ``payload_contact`` [T,N] plate
  normal forces N.

What the motors did during [t_k, t_k + control_dt) (read after the step):
``voltage`` [T,N,2] V, ``torque`` [T,N,2] N·m, ``saturated`` [T,N,2] bool, ``slip`` [T,N,2].

Contacts (`Simulator.collisions`, read at t_k) are kept as intervals in
``metrics.json["collisions"]`` (`formation_mj.pipeline.recorder.CollisionLog`), listed in
the summary and marked on ``plots/xy.png``.

How a run can end (``metrics.json`` and `RunResult` say which):

- completed: every step ran;
- **diverged** (`SimulationDiverged`, or a non-finite state or command): the records before
  it are written (never a NaN) and ``metrics.json["diverged"]`` names the step, time and
  reason;
- **interrupted** by SIGINT or SIGTERM: the handlers (installed only while the run folder
  is open, the previous ones restored after) note the signal, the loop stops before its
  next step, and what was recorded is written as usual with ``"interrupted": true``,
  ``"interrupted_by"`` and ``simulated_time`` the time reached; the video is closed
  properly. A repeated signal while the files are written is ignored (writing takes
  seconds); SIGKILL leaves the output folder as it was before the run.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from formation_mj.control.effects import CommandChannel
from formation_mj.control.sensing import Perception
from formation_mj.errors import ConfigError, SimulationDiverged
from formation_mj.pipeline.output import RunFolder
from formation_mj.pipeline.recorder import CollisionLog, Recorder, read_motors, read_state
from formation_mj.pipeline.scenario import Scenario, load_scenario
from formation_mj.versions import package_versions

VIDEO_FPS = 30
VIDEO_SIZE = (640, 480)
VIDEO_PATH_SEGMENTS = 60  # the reference path in a run's video, drawn as lines (about +10 % of its time)
PROGRESS_MIN_STEPS = 2000  # runs shorter than this show no progress bar
# with a video the bar counts frames (rendering is most of such a run's time) from this many
PROGRESS_MIN_FRAMES = 150
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
# The records are kept in memory (the metrics look back over the whole run and the .npz is
# written whole); a run whose records would need more than this fraction of the memory
# available at its start is refused — the rest is room for the copies made while writing.
MEMORY_FRACTION = 0.5
# Controller diagnostics (info_<name>) per robot per step counted by `record_bytes`; the
# shipped controllers report at most 10 (s001_psd_avoid).
INFO_ALLOWANCE = 12
# The camera's generator is np.random.default_rng([seed, CAMERA_STREAM]): its own stream, so
# that its draws neither depend on nor shift the encoders' and the channel's.
CAMERA_STREAM = 4


@dataclass
class RunResult:
    """What a run produced. ``records`` holds the arrays written to trajectory.npz;
    ``interrupted`` the number of the signal that stopped the run (None if none did)."""

    scenario: Scenario
    backend: str
    records: dict[str, np.ndarray]
    metrics: dict[str, Any]
    out_dir: Path | None = None
    files: dict[str, Path] = field(default_factory=dict)
    frames: int | None = None
    diverged: SimulationDiverged | None = None
    wall_time: float = 0.0
    interrupted: int | None = None
    collisions: list[dict[str, Any]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """The run completed: it neither diverged nor was interrupted."""
        return self.diverged is None and self.interrupted is None


# --- memory -----------------------------------------------------------------------------
def record_bytes(n_steps: int, n_robots: int, payload: bool, encoders: bool) -> int:
    """Bytes of the records of ``n_steps`` steps (the layout of the module docstring, with
    `INFO_ALLOWANCE` diagnostics per robot)."""
    per_robot = 3 + 2 * 7 + INFO_ALLOWANCE  # pose; vel cmd target wheel_speed voltage torque slip
    floats = 1 + n_robots * (per_robot + (3 if encoders else 0))
    if payload:
        floats += 7 + 1 + n_robots
    return n_steps * (8 * floats + 2 * n_robots)  # + saturated, one byte per wheel


def available_memory() -> int:
    """Bytes of memory available to a new allocation (Linux MemAvailable, else free pages)."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def _size(n_bytes: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n_bytes < 1000:
            return f"{n_bytes:.3g} {unit}"
        n_bytes /= 1000
    return f"{n_bytes:.3g} PB"


def check_memory(scenario: Scenario, backend: str) -> int:
    """The records' bytes, or `ConfigError` (naming ``duration``) when they cannot fit."""
    payload = scenario.payload is not None and backend == "mujoco"
    need = record_bytes(scenario.n_steps, scenario.n_robots, payload,
                        scenario.effects.odometry is not None)
    have = available_memory()
    if need > MEMORY_FRACTION * have:
        raise ConfigError("duration", f"{scenario.duration:g} s at control_dt = "
                          f"{scenario.control_dt:g} s is {scenario.n_steps} steps whose records "
                          f"need {_size(need)}, more than {MEMORY_FRACTION:.0%} of the "
                          f"{_size(have)} of memory available; shorten the run or raise "
                          "control_dt", source=scenario.source_name)
    return need


# --- set-up -----------------------------------------------------------------------------
def build(scenario: Scenario, backend: str | None = None):
    """Validate the backend choice and build (controller, simulator) for ``scenario``.

    Raises `ConfigError` naming the scenario file; creates no files.
    """
    from formation_mj.physics import make_simulator

    backend = backend or scenario.backend
    scenario.check_backend(backend)
    controller = scenario.make_controller()
    try:
        sim = make_simulator(backend, scenario.placements, scenario.control_dt,
                             scenario.conditions, payload=scenario.payload,
                             obstacles=scenario.obstacles, seed=scenario.seed,
                             range_sensors=controller.needs_ranges)
    except ConfigError as err:
        raise (err.with_source(scenario.source_name) if err.source is None else err) from None
    return controller, sim


@dataclass
class _Setup:
    scenario: Scenario
    backend: str
    controller: Any
    sim: Any
    report: Any  # the controller's FeasibilityReport, or None
    folder: RunFolder | None
    record_bytes: int
    camera: Any = None  # formation_mj.control.camera.Camera for a controller with needs_camera


def _set_up(scenario, backend, out_dir, video, controller, simulator, overwrite) -> _Setup:
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    backend = backend or scenario.backend
    if video and out_dir is None:
        raise ConfigError("video", "a video needs an output folder (out_dir)")
    folder = out_dir if isinstance(out_dir, RunFolder) or out_dir is None else \
        RunFolder(out_dir, overwrite=overwrite)
    if simulator is None:
        built, sim = build(scenario, backend)
    else:
        scenario.check_backend(backend)
        built = None if controller is not None else scenario.make_controller()
        sim = simulator
    ctrl = controller if controller is not None else built
    need = check_memory(scenario, backend)
    camera = _camera(scenario, ctrl, sim)
    return _Setup(scenario, backend, ctrl, sim, ctrl.feasibility(), folder, need, camera)


def _camera(scenario: Scenario, controller, sim):
    """The `Camera` a controller with ``needs_camera`` sees through (None for others): the
    scenario's ``[sensors.camera]``, else ``controller.camera_spec()``; robot i watches
    ``leaders_of(i)[0]`` (−1 without a leader). `ConfigError` naming the file if there is no
    camera to build or its rate does not fit the control step."""
    if not getattr(controller, "needs_camera", False):
        return None
    from formation_mj.control.camera import Camera

    spec, field = scenario.camera, "sensors.camera"
    if spec is None:
        spec, field = controller.camera_spec(), "controller.camera"
    if spec is None:
        raise ConfigError("sensors.camera", f"controller {getattr(controller, 'name', '?')!r} needs a "
                          "camera and declares none: add a [sensors.camera] table",
                          source=scenario.source_name)
    targets = [(controller.leaders_of(i) or (-1,))[0] for i in range(scenario.n_robots)]
    try:
        return Camera(spec, sim, scenario.control_dt,
                      np.random.default_rng([scenario.seed, CAMERA_STREAM]), targets, field=field)
    except ConfigError as err:
        raise (err.with_source(scenario.source_name) if err.source is None else err) from None


def _print_header(setup: _Setup, stream: TextIO) -> None:
    s = setup.scenario
    print(f"scenario {s.name} ({s.source_name}) on the {setup.backend} backend: "
          f"{s.n_robots} robot(s), {s.duration:g} s at control_dt = {s.control_dt:g} s",
          file=stream)
    if setup.record_bytes >= 100e6:
        print(f"records: up to {_size(setup.record_bytes)} of memory by the end of the run",
              file=stream)
    for warning in s.warnings:
        print(f"warning: {warning}", file=stream)
    if setup.report is not None:
        print(setup.report.format(), file=stream)
    stream.flush()


# --- the loop ---------------------------------------------------------------------------
class _StopSignals:
    """SIGINT/SIGTERM handlers that only note the signal (module docstring), installed for
    the ``with`` block; signals reach Python's main thread only, so elsewhere it is a no-op."""

    def __init__(self):
        self.received: int | None = None
        self._previous: dict[int, Any] = {}

    def _note(self, signum, frame) -> None:
        if self.received is None:
            self.received = signum

    def __enter__(self) -> _StopSignals:
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                self._previous[signum] = signal.signal(signum, self._note)
        return self

    def __exit__(self, *exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


def _finite(a: np.ndarray, b: np.ndarray) -> bool:
    """Both arrays finite (one reduction each; a NaN or inf anywhere makes the sum so)."""
    if math.isfinite(float(a.sum()) + float(b.sum())):
        return True
    return bool(np.isfinite(a).all() and np.isfinite(b).all())  # the sum only overflowed


def _diagnostic(value: Any, n: int) -> bool:
    """A controller diagnostic that fits an info_<name> [T, N] column: N numbers."""
    value = np.asarray(value)
    return value.shape == (n,) and value.dtype.kind in "biuf"


@dataclass
class _Outcome:
    length: int  # complete records
    diverged: SimulationDiverged | None
    wall: float


def _loop(setup: _Setup, rec: Recorder, contacts: CollisionLog, writer, stop: _StopSignals,
          bar) -> _Outcome:
    from formation_mj.control.controllers.base import Observation

    scenario, ctrl, sim = setup.scenario, setup.controller, setup.sim
    n, dt, effects = scenario.n_robots, scenario.control_dt, scenario.effects
    every = effects.controller_period_steps(dt)  # control steps per controller sample
    rng = np.random.default_rng(scenario.seed)
    perception = Perception(effects, sim, dt, rng, needs_ranges=ctrl.needs_ranges, camera=setup.camera)
    commands = None  # the command channel, with a command delay or loss
    if effects.command_delay > 0 or effects.command_loss > 0:
        commands = CommandChannel(n, effects.steps("command_delay", dt, "control_dt ="),
                                  effects.command_loss, rng)
    # a lone robot in an empty arena touches nothing: skip the contact query (~20 µs a step)
    can_touch = n > 1 or bool(scenario.obstacles)
    start = time.perf_counter()
    k = 0
    try:
        sim.reset()
        perception.reset()
        poses, vels = perception.measured()
        ctrl.reset(n, dt * every, Observation(0.0, poses, vels))
        cmd = np.zeros((n, 2))
        for k in range(scenario.n_steps):
            if stop.received is not None:
                break
            t = round(k * dt, 12)  # t_k = k·τ without accumulated float noise
            rec.new_row()
            state = read_state(sim)  # the truth, for the records (and the ideal sensors)
            poses, vels = state["pose"], state["vel"]
            if not _finite(poses, vels):
                raise SimulationDiverged(k, t, "non-finite robot pose or velocity")
            if can_touch:
                contacts.update(t, sim.collisions())
            if k % every == 0:  # a controller sample; its output is held until the next
                out = ctrl.compute(perception.observation(t, truth=(poses, vels)))
                fresh_cmd = np.array(out.cmd, dtype=float).reshape(n, 2)
                target = np.array(out.target, dtype=float).reshape(n, 2)
                if not _finite(fresh_cmd, target):
                    raise SimulationDiverged(k, t, "non-finite controller output "
                                                   f"(cmd {fresh_cmd.tolist()}, target {target.tolist()})")
                # a robot that lost a leader's message skips this update (seed 001 sec. 4.2.2)
                skipped = perception.lost(ctrl) if k > 0 else np.zeros(n, dtype=bool)
                cmd = np.where(skipped[:, None], cmd, fresh_cmd)
                info = {f"info_{name}": np.asarray(value, dtype=float)  # NaN where absent
                        for name, value in out.info.items() if _diagnostic(value, n)}
            if effects.odometry is not None:
                rec.put("measured_pose", perception.measured()[0])
            rec.put("t", t)
            rec.put("cmd", cmd)
            rec.put("target", target)
            rec.put_all(state)
            rec.put_all(info)
            # a copy: whatever the channel and the simulator do, the recorded cmd stays the controller's
            sim.step(cmd.copy() if commands is None else commands.send(cmd)[0], "unicycle")
            perception.sense()
            rec.put_all(read_motors(sim))
            if writer is not None and writer.due():  # the frame's notes, only when one is written
                gap = poses[:, :2] - target
                writer.note([f"t = {t + dt:.1f} s",
                             f"mean place error {float(np.hypot(gap[:, 0], gap[:, 1]).mean()):.3f} m"])
                from formation_mj.physics.render import Markers  # loaded with the writer

                writer.mark([Markers(target)])
            if writer is not None and writer.capture() and bar is not None \
                    and bar.unit == "frame":
                bar.update(1)
            if bar is not None and bar.unit == "step" and k % 100 == 99:
                bar.update(100)
        else:
            k = scenario.n_steps
        return _Outcome(k, None, time.perf_counter() - start)
    except SimulationDiverged as err:
        # record k is incomplete; everything before it is finite
        return _Outcome(k, err, time.perf_counter() - start)


# --- finishing --------------------------------------------------------------------------
def _finite_records(rec: Recorder, length: int, dt: float,
                    diverged: SimulationDiverged | None):
    """The records, never a NaN: an info_ column absent or non-finite on some step is
    dropped, and the records are cut before the first step with any other non-finite value
    (a backend reading that turned non-finite in the step that then raised)."""
    records = rec.finish(length)
    for name in [k for k in records if k.startswith("info_")]:
        if not np.isfinite(records[name]).all():
            del records[name]
    bad = np.zeros(length, dtype=bool)
    for arr in records.values():
        if arr.dtype != bool and arr.size:
            bad |= ~np.isfinite(arr.reshape(length, -1)).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        if diverged is None:
            diverged = SimulationDiverged(first, first * dt, "non-finite recorded value")
        records = {key: arr[:first] for key, arr in records.items()}
        length = first
    return records, length, diverged


def _limits(scenario: Scenario) -> tuple[list[float], list[float]]:
    table = scenario.controller_table
    v = [float(table["v_max"]) if isinstance(table.get("v_max"), (int, float)) else s.v_max
         for s in scenario.robots]
    w = [float(table["omega_max"]) if isinstance(table.get("omega_max"), (int, float))
         else s.omega_max for s in scenario.robots]
    return v, w


def _json_safe(value: Any) -> Any:
    """Recursively turn numpy scalars into Python ones and non-finite floats into None."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    return value


def _reference_xy(scenario: Scenario, t_end: float) -> np.ndarray | None:
    try:
        ts = np.linspace(0.0, max(t_end, scenario.control_dt), 1000)
        xy = np.asarray(scenario.reference.position(ts), dtype=float)
        return xy if xy.shape == (len(ts), 2) and np.all(np.isfinite(xy)) else None
    except Exception:  # a reference without a vectorised position(): plot without it
        return None


def _metrics(setup: _Setup, records, length: int, outcome: _Outcome,
             diverged: SimulationDiverged | None, interrupted: int | None,
             collisions: list[dict[str, Any]]) -> dict[str, Any]:
    from formation_mj.pipeline.metrics import compute_metrics

    scenario, report = setup.scenario, setup.report
    payload = scenario.payload  # (records have payload_pose only with a payload)
    carriers = tuple(payload.carriers) if payload is not None and "payload_pose" in records else None
    metrics: dict[str, Any] = compute_metrics(records, carriers=carriers) if length else {}
    sim_time = length * scenario.control_dt
    metrics.update({
        "scenario": scenario.name,
        "source": scenario.source_name,
        "backend": setup.backend,
        "robots": metrics.get("robots", []),
        "robot_types": [s.name for s in scenario.robots],
        "control_dt": scenario.control_dt,
        "duration": scenario.duration,
        "seed": scenario.seed,
        "time_scale": scenario.time_scale,  # < 1: slowed (formation_mj.pipeline.time_scale)
        "simulated_time": sim_time,  # the time reached
        "wall_time": outcome.wall,
        "real_time_factor": sim_time / outcome.wall if outcome.wall > 0 else None,
        "feasible": None if report is None else bool(report.ok),
        "payload_simulated": "payload_pose" in records if scenario.payload is not None else None,
        "collisions": collisions,
        "warnings": list(scenario.warnings),
        "diverged": None if diverged is None else {
            "step": diverged.step, "time": diverged.time, "reason": diverged.reason,
            "message": str(diverged)},
        "interrupted": interrupted is not None,
        "interrupted_by": None if interrupted is None else signal.Signals(interrupted).name,
        "versions": package_versions(),  # the software this run's figures came from
    })
    return metrics


def _finish(setup: _Setup, rec: Recorder, contacts: CollisionLog, outcome: _Outcome,
            frames: int | None, interrupted: int | None) -> RunResult:
    """The records (finite), the collision intervals and the metrics of a run."""
    dt = setup.scenario.control_dt
    records, length, diverged = _finite_records(rec, outcome.length, dt, outcome.diverged)
    collisions = contacts.intervals(length * dt)
    metrics = _metrics(setup, records, length, outcome, diverged, interrupted, collisions)
    if frames is not None:
        metrics["video_frames"] = frames
    return RunResult(scenario=setup.scenario, backend=setup.backend, records=records,
                     metrics=metrics, out_dir=setup.folder.path if setup.folder else None,
                     frames=frames, diverged=diverged, wall_time=outcome.wall,
                     interrupted=interrupted, collisions=collisions)


def _write(folder: RunFolder, result: RunResult) -> dict[str, Path]:
    """trajectory.npz, plots/ and metrics.json (last: it marks a finished run) into the
    folder's staging copy (the video is there already), which then replaces the output
    folder; returns the files by name (``trajectory``, ``metrics``, ``plot_xy``, ...,
    ``video``) at their final place."""
    from formation_mj.pipeline.plots import write_plots

    scenario, records, staging = result.scenario, result.records, folder.staging
    assert staging is not None  # the folder is open
    names = []  # an OSError here (a full disk) is run()'s to report
    if len(records.get("t", ())):
        # (numpy's stub types **arrays as if one could be allow_pickle)
        np.savez_compressed(staging / "trajectory.npz", **records)  # type: ignore[arg-type]
        names.append("trajectory.npz")
        v_max, omega_max = _limits(scenario)
        payload = scenario.payload
        carriers = payload.carriers if payload is not None and "payload_pose" in records else ()
        plots = write_plots(staging / "plots", records,
                            reference_xy=_reference_xy(scenario, float(records["t"][-1])),
                            v_max=v_max, omega_max=omega_max, carriers=carriers,
                            obstacles=scenario.obstacles, collisions=result.collisions,
                            title=scenario.name)
        names += [f"plots/{p.name}" for p in plots]
    (staging / "metrics.json").write_text(
        json.dumps(_json_safe(result.metrics), indent=2, allow_nan=False) + "\n")
    names.append("metrics.json")
    if result.frames:
        names.append("video.mp4")
    out = folder.commit()
    return {(f"plot_{Path(name).stem}" if name.startswith("plots/") else Path(name).stem):
            out / name for name in names}


def _unwritable(folder: RunFolder, err: OSError) -> ConfigError:
    """The one-line error for a run whose files could not be written (a full disk: ENOSPC):
    nothing of it is left, an earlier run in the folder is as it was."""
    return ConfigError(folder.field, f"{folder.shown}: cannot write there ({err.strerror or err}); "
                                     f"nothing of this run was kept")


# --- the entry point --------------------------------------------------------------------
def run(scenario: Scenario | str | Path, backend: str | None = None,
        out_dir: str | Path | RunFolder | None = None, video: bool = False,
        progress: bool = True, *, controller=None, simulator=None, verbose: bool = True,
        stream: TextIO | None = None, overwrite: bool = False) -> RunResult:
    """Run ``scenario`` (a `Scenario` or a path to its TOML file) and write its outputs.

    Args:
        backend: ``kinematic`` or ``mujoco``; default the scenario's own.
        out_dir: folder for trajectory.npz, metrics.json, plots/ and video.mp4 (or a
            `RunFolder` already checked); None writes nothing (the records and metrics are
            still returned). It must be new, empty or — with ``overwrite`` — hold an
            earlier run, which the new one replaces whole (`formation_mj.pipeline.output`).
        video: also write ``out_dir/video.mp4`` (needs ``out_dir``).
        progress: show a progress bar (only on a terminal, for runs of
            ``PROGRESS_MIN_STEPS`` steps or more).
        controller: use this controller instead of a fresh one from the scenario (tests,
            learned policies); it is reset before the run.
        simulator: use this simulator (already built for the scenario's robots) instead of
            one from `make_simulator`; it is reset before the run.
        verbose: print the header, warnings, feasibility report and a summary to ``stream``
            (default stdout).
        overwrite: replace an earlier run in ``out_dir``.

    Raises `ConfigError` for bad input (before anything is written). A divergence or an
    interrupt (SIGINT/SIGTERM) is not raised: see `RunResult.diverged` / ``interrupted``.
    """
    stream = stream or sys.stdout
    setup = _set_up(scenario, backend, out_dir, video, controller, simulator, overwrite)
    folder = setup.folder
    with _StopSignals() as stop:
        # first: a folder that cannot be written is bad input, refused before any output
        staging = folder.open() if folder is not None else None
        try:
            video_text = _video_text(setup) if video else None
            if verbose:
                _print_header(setup, stream)
                if video_text:
                    print(video_text, file=stream, flush=True)
            rec, contacts = Recorder(), CollisionLog()
            with _progress_bar(setup.scenario, progress, video_text) as bar, \
                    _video(setup.sim, staging, video, setup.scenario) as writer:
                outcome = _loop(setup, rec, contacts, writer, stop, bar)
            result = _finish(setup, rec, contacts, outcome,
                             writer.frames if writer is not None else None, stop.received)
            if folder is not None:
                result.files = _write(folder, result)
        except OSError as err:  # the video's or the files' disk filled up, or failed
            if folder is None:
                raise
            raise _unwritable(folder, err) from None
        finally:
            if folder is not None:
                folder.discard()  # what is left after an error; nothing after a commit
    if verbose:
        _summary(result, stream)
    return result


def _frames_due(scenario: Scenario) -> int:
    from formation_mj.media.video import frames_due

    return frames_due(scenario.n_steps, scenario.control_dt, VIDEO_FPS)


def _video_text(setup: _Setup) -> str:
    """What the run renders, e.g. ``rendering 1801 frames → runs/demo/video.mp4``: the
    video's final place (the writer's file is in the staging folder until the end)."""
    shown = setup.folder.shown.rstrip("/") if setup.folder is not None else "."
    return f"rendering {_frames_due(setup.scenario)} frames → {shown}/video.mp4"


@contextmanager
def _progress_bar(scenario: Scenario, progress: bool, video_text: str | None = None):
    """A tqdm bar on a terminal, else None: with a video (``video_text`` says what it
    renders) one that counts frames, at its frames/s, for `PROGRESS_MIN_FRAMES` frames or
    more; without, one that counts steps for runs of `PROGRESS_MIN_STEPS` or more."""
    if not (progress and sys.stderr.isatty()):
        yield None
        return
    if video_text is not None and _frames_due(scenario) >= PROGRESS_MIN_FRAMES:
        total, unit, desc = _frames_due(scenario), "frame", video_text
    elif scenario.n_steps >= PROGRESS_MIN_STEPS:
        total, unit, desc = scenario.n_steps, "step", scenario.name
    else:
        yield None
        return
    from tqdm import tqdm

    with tqdm(total=total, unit=unit, desc=desc, file=sys.stderr, mininterval=0.5,
              leave=False) as bar:
        yield bar


def _video(sim, staging: Path | None, video: bool, scenario=None):
    """The run's `VideoWriter` into the staging folder (closed when the loop ends,
    discarded on an error), or a null context. Its frames carry the scenario's name and
    conditions, the time and the mean place error (the loop's notes)."""
    if not video:
        return nullcontext()
    assert staging is not None  # a video needs an output folder (checked by run)
    from formation_mj.media.overlay import LEGEND, conditions_caption
    from formation_mj.media.video import VideoWriter
    from formation_mj.physics.render import Polyline

    caption, drawn = [], []
    if scenario is not None:
        carried = scenario.payload is not None
        caption = [scenario.name, conditions_caption(scenario.conditions, payload=carried)]
        reference = _reference_xy(scenario, scenario.n_steps * scenario.control_dt)
        if reference is not None:  # a few dozen segments draw it smoothly
            step = max(1, len(reference) // VIDEO_PATH_SEGMENTS)
            drawn.append(Polyline(np.vstack([reference[::step], reference[-1:]]), line_width=3.0))
    footer = None if scenario is None else LEGEND if drawn else LEGEND.split(";")[0]
    return VideoWriter(sim, staging / "video.mp4", fps=VIDEO_FPS, width=VIDEO_SIZE[0],
                       height=VIDEO_SIZE[1], overlay=lambda: caption, decorations=drawn, footer=footer)


# --- the summary ------------------------------------------------------------------------
def _significant(x: float, digits: int = 2) -> str:
    """``x`` with at least ``digits`` significant digits and no exponent (117, 2.5, 0.034)."""
    if x == 0 or not math.isfinite(x):
        return f"{x:g}"
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(x))))
    return f"{x:.{decimals}f}"


def _collision_text(collisions: list[dict[str, Any]], shown: int = 3) -> str:
    def one(c):
        who = (f"robots {c['robots'][0]}-{c['robots'][1]}" if "robots" in c
               else f"robot {c['robot']}-obstacle {c['obstacle']}")
        end = "the end" if c["until_end"] else f"{c['t_end']:.2f} s"
        return f"{who} from {c['t_start']:.2f} s to {end}"

    if not collisions:
        return "collisions: none"
    text = "; ".join(one(c) for c in collisions[:shown])
    more = f"; ... ({len(collisions)} in all, see metrics.json)" if len(collisions) > shown else ""
    return f"COLLISIONS: {text}{more}"


def _summary(result: RunResult, stream: TextIO) -> None:
    m = result.metrics
    if result.diverged is not None:
        print(f"DIVERGED: {result.diverged}", file=stream)
    if result.interrupted is not None:
        print(f"INTERRUPTED by {m['interrupted_by']} at t = {m['simulated_time']:.2f} s of "
              f"{m['duration']:g} s: the metrics cover what was recorded", file=stream)
    if m.get("robots"):
        band, settle, near = m["settling_band"], m["settling_time"], m["time_to_5cm"]
        print(f"max error (last half) {m['max_error']:.4f} m, rms {m['rms_error']:.4f} m, "
              f"saturated {100 * m['saturated_fraction']:.1f}% of steps", file=stream)
        if settle is None:
            settled = "the error still grows at the end: no final band"
        else:
            settled = f"it settled into its final band of {band:.3f} m after {settle:.2f} s"
        near_text = (f"every robot within 5 cm for good after {near:.2f} s" if near is not None else
                     f"not within 5 cm at the end (the law's steady band is {band:.3f} m)")
        print(f"{near_text}; {settled}", file=stream)
    print(_collision_text(result.collisions), file=stream)
    if m.get("payload_simulated") is False:
        print(f"payload: not simulated on the {result.backend} backend (no contact physics)",
              file=stream)
    elif "payload_dropped" in m:
        when = m["payload_drop_time"]
        print(f"payload {f'DROPPED at t = {when:.2f} s' if m['payload_dropped'] else 'held'}, "
              f"max tilt {m['payload_max_tilt']:.3f} rad", file=stream)
    rtf = m.get("real_time_factor")
    if rtf is not None:
        print(f"real-time factor {_significant(rtf)}x ({m['simulated_time']:g} s simulated in "
              f"{m['wall_time']:.3g} s)", file=stream)
    if result.out_dir is not None and result.files:
        written = [name for key, name in (("trajectory", "trajectory.npz"),
                                          ("metrics", "metrics.json"), ("plot_xy", "plots/"),
                                          ("video", f"video.mp4 ({result.frames} frames)"))
                   if key in result.files]
        print(f"wrote {result.out_dir}/: {', '.join(written)}", file=stream)
