"""Run a scenario: controller and simulator in a loop, then write the results.

``run(scenario)`` validates the backend choice, builds a fresh controller and the simulator
(`formation_mj.physics.simulator.make_simulator`), prints the controller's feasibility report, and then
for every control step k (t_k = k·control_dt)::

    obs = Observation(t_k, sim.robot_poses(), sim.body_velocities())
    out = controller.compute(obs)           # cmd recorded here, BEFORE any saturation
    sim.step(out.cmd, "unicycle")           # the simulator clips to the hardware

With the scenario's ``[effects]`` (seed 001's real-robot effects, `formation_mj.control.sensing`)
the controller samples every ``1/controller_rate`` s and its output is held in between (the
recorded ``cmd`` and ``target`` are the held ones); it sees odometry instead of the truth
when encoders are modelled, and its robots' messages pass a channel with delay and loss — a
robot that lost a message of one of its leaders (``Controller.leaders_of``) keeps its
previous command at that sample.

Recorded arrays (``trajectory.npz``; robot order = scenario order; T = number of control
steps, N = robots). State at t_k (read before the step):

- ``t`` [T] s; ``pose`` [T,N,3] (x, y, θ) true; ``vel`` [T,N,2] measured (v, ω);
  ``measured_pose`` [T,N,3] the odometry the controller saw (with encoders only);
  ``wheel_speed`` [T,N,2] (left, right) rad/s;
- ``cmd`` [T,N,2] the controller's (v, ω) output before saturation; ``target`` [T,N,2] each
  robot's desired position; ``info_<name>`` [T,N] the controller's diagnostics;
- with a payload: ``payload_pose`` [T,7] (x, y, z, qw, qx, qy, qz), ``payload_tilt`` [T] rad,
  ``payload_contact`` [T,N] plate normal forces N.

What the motors did during [t_k, t_k + control_dt) (read after the step):
``voltage`` [T,N,2] V, ``torque`` [T,N,2] N·m, ``saturated`` [T,N,2] bool, ``slip`` [T,N,2].

Outputs in ``out_dir``: ``trajectory.npz``, ``metrics.json`` (see `formation_mj.pipeline.metrics`),
``plots/*.png`` (see `formation_mj.pipeline.plots`) and, with ``video=True``, ``video.mp4`` through
`formation_mj.physics.render.VideoWriter`. Nothing is created before the scenario, the backend and
the simulator have been validated and built.

A physics divergence (`SimulationDiverged`, or a non-finite state or command) stops the run:
the records before it are written (never a NaN), ``metrics.json`` names the step, time and
reason under ``diverged``, and the returned `RunResult` carries the error.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from formation_mj.errors import ConfigError, SimulationDiverged
from formation_mj.pipeline.scenario import Scenario, load_scenario
from formation_mj.control.sensing import Perception

VIDEO_FPS = 30
VIDEO_SIZE = (640, 480)
PROGRESS_MIN_STEPS = 2000  # runs shorter than this show no progress bar


@dataclass
class RunResult:
    """What a run produced. ``records`` holds the arrays written to trajectory.npz."""

    scenario: Scenario
    backend: str
    records: dict[str, np.ndarray]
    metrics: dict[str, Any]
    out_dir: Path | None = None
    files: dict[str, Path] = field(default_factory=dict)
    frames: int | None = None
    diverged: SimulationDiverged | None = None
    wall_time: float = 0.0

    @property
    def ok(self) -> bool:
        return self.diverged is None


def read_state(sim) -> dict[str, np.ndarray]:
    """What a record holds of the simulator at t_k, before the step (the module docstring
    lists the arrays); `formation_mj.rl.evaluation` records episodes with it too."""
    state = {"pose": np.array(sim.robot_poses(), dtype=float),
             "vel": np.array(sim.body_velocities(), dtype=float),
             "wheel_speed": np.array(sim.wheel_speeds(), dtype=float)}
    box = sim.payload_pose()
    if box is not None:
        state["payload_pose"] = np.array(box, dtype=float)
        state["payload_tilt"] = float(sim.payload_tilt())
        state["payload_contact"] = np.array(sim.payload_contact_forces(), dtype=float)
    return state


def read_motors(sim) -> dict[str, np.ndarray]:
    """What the motors did during the last control step (read after it)."""
    return {"voltage": np.array(sim.motor_voltages(), dtype=float),
            "torque": np.array(sim.motor_torques(), dtype=float),
            "saturated": np.array(sim.motor_saturated(), dtype=bool),
            "slip": np.array(sim.slip_ratios(), dtype=float)}


class _Recorder:
    """Preallocated arrays for T steps of N robots."""

    def __init__(self, n_steps: int, n: int, payload: bool):
        self.k = 0
        z2 = lambda: np.zeros((n_steps, n, 2))  # noqa: E731
        self.arrays: dict[str, np.ndarray] = {
            "t": np.zeros(n_steps),
            "pose": np.zeros((n_steps, n, 3)),
            "vel": z2(), "cmd": z2(), "target": z2(), "wheel_speed": z2(),
            "voltage": z2(), "torque": z2(), "slip": z2(),
            "saturated": np.zeros((n_steps, n, 2), dtype=bool),
        }
        if payload:
            self.arrays.update(payload_pose=np.zeros((n_steps, 7)),
                               payload_tilt=np.zeros(n_steps),
                               payload_contact=np.zeros((n_steps, n)))
        self.info: dict[str, np.ndarray] = {}
        self.n_steps, self.n = n_steps, n

    def info_row(self, name: str, value: Any) -> None:
        arr = self.info.get(name)
        if arr is None:
            if np.shape(value) != (self.n,):
                return
            arr = self.info[name] = np.full((self.n_steps, self.n), np.nan)
        try:
            arr[self.k] = value
        except (ValueError, TypeError):  # a diagnostic that changed shape: leave it NaN
            pass

    def result(self, length: int) -> dict[str, np.ndarray]:
        out = {k: v[:length].copy() for k, v in self.arrays.items()}
        for name, v in self.info.items():
            v = v[:length]
            if np.all(np.isfinite(v)):  # never write NaN (a key absent on some steps is dropped)
                out[f"info_{name}"] = v.copy()
        return out


def _finite(a: np.ndarray, b: np.ndarray) -> bool:
    """Both arrays finite (one reduction each; a NaN or inf anywhere makes the sum so)."""
    if math.isfinite(float(a.sum()) + float(b.sum())):
        return True
    return bool(np.isfinite(a).all() and np.isfinite(b).all())  # the sum only overflowed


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


def run(scenario: Scenario | str | Path, backend: str | None = None,
        out_dir: str | Path | None = None, video: bool = False, progress: bool = True, *,
        controller=None, simulator=None, verbose: bool = True,
        stream: TextIO | None = None) -> RunResult:
    """Run ``scenario`` (a `Scenario` or a path to its TOML file) and write its outputs.

    Args:
        backend: ``kinematic`` or ``mujoco``; default the scenario's own.
        out_dir: folder for trajectory.npz, metrics.json, plots/ and video.mp4; None writes
            nothing (the records and metrics are still returned).
        video: also write ``out_dir/video.mp4`` (needs ``out_dir``).
        progress: show a progress bar (only on a terminal, for runs of
            ``PROGRESS_MIN_STEPS`` steps or more).
        controller: use this controller instead of a fresh one from the scenario (tests,
            learned policies); it is reset before the run.
        simulator: use this simulator (already built for the scenario's robots) instead of
            one from `make_simulator`; it is reset before the run.
        verbose: print the feasibility report and a summary to ``stream`` (default stdout).
    """
    from formation_mj.control.controllers.base import Observation

    stream = stream or sys.stdout
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    backend = backend or scenario.backend
    if video and out_dir is None:
        raise ConfigError("video", "a video needs an output folder (out_dir)")
    if simulator is None:
        ctrl_built, sim = build(scenario, backend)
    else:
        scenario.check_backend(backend)
        ctrl_built, sim = (None if controller is not None else scenario.make_controller()), simulator
    ctrl = controller if controller is not None else ctrl_built

    report = ctrl.feasibility()
    if verbose:
        print(f"scenario {scenario.name} ({scenario.source_name}) on the {backend} backend: "
              f"{scenario.n_robots} robot(s), {scenario.duration:g} s at "
              f"control_dt = {scenario.control_dt:g} s", file=stream)
        if report is not None:
            print(report.format(), file=stream)
        stream.flush()

    out_path = Path(out_dir) if out_dir is not None else None
    if out_path is not None:
        out_path.mkdir(parents=True, exist_ok=True)
    writer = None
    if video:
        from formation_mj.physics.render import VideoWriter

        writer = VideoWriter(sim, out_path / "video.mp4", fps=VIDEO_FPS, width=VIDEO_SIZE[0],
                             height=VIDEO_SIZE[1])

    n, dt, n_steps = scenario.n_robots, scenario.control_dt, scenario.n_steps
    has_payload = scenario.payload is not None
    rec = _Recorder(n_steps, n, has_payload)
    if scenario.effects.encoders is not None:  # what the controller believed: its odometry
        rec.arrays["measured_pose"] = np.zeros((n_steps, n, 3))
    A = rec.arrays
    diverged: SimulationDiverged | None = None
    bar = None
    if progress and n_steps >= PROGRESS_MIN_STEPS and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=n_steps, unit="step", desc=scenario.name, file=sys.stderr,
                   mininterval=0.5, leave=False)

    start = time.perf_counter()
    k = 0
    effects = scenario.effects
    every = effects.controller_period_steps(dt)  # control steps per controller sample
    perception = Perception(effects, sim, dt, np.random.default_rng(scenario.seed),
                            needs_ranges=ctrl.needs_ranges)
    try:
        sim.reset()
        perception.reset()
        poses, vels = perception.measured()
        ctrl.reset(n, dt * every, Observation(0.0, poses, vels))
        cmd = np.zeros((n, 2))
        for k in range(n_steps):
            t = round(k * dt, 12)  # t_k = k·τ without accumulated float noise
            rec.k = k
            state = read_state(sim)  # the truth, for the records (and the ideal sensors)
            poses, vels = state["pose"], state["vel"]
            if not _finite(poses, vels):
                raise SimulationDiverged(k, t, "non-finite robot pose or velocity")
            if k % every == 0:  # a controller sample; its output is held until the next
                observation = perception.observation(t, truth=(poses, vels))
                out = ctrl.compute(observation)
                fresh_cmd = np.array(out.cmd, dtype=float).reshape(n, 2)
                target = np.array(out.target, dtype=float).reshape(n, 2)
                if not _finite(fresh_cmd, target):
                    raise SimulationDiverged(k, t, "non-finite controller output "
                                                   f"(cmd {fresh_cmd.tolist()}, target {target.tolist()})")
                # a robot that lost a leader's message skips this update (seed 001 sec. 4.2.2)
                skipped = perception.lost(ctrl) if k > 0 else np.zeros(n, dtype=bool)
                cmd = np.where(skipped[:, None], cmd, fresh_cmd)
                info = out.info
            if effects.encoders is not None:
                A["measured_pose"][k] = perception.measured()[0]
            A["t"][k] = t
            A["cmd"][k] = cmd
            A["target"][k] = target
            for name, value in state.items():
                A[name][k] = value
            for name, value in info.items():
                rec.info_row(name, value)
            # a copy: whatever the simulator clips, the recorded cmd stays the controller's
            sim.step(cmd.copy(), "unicycle")
            perception.sense()
            for name, value in read_motors(sim).items():
                A[name][k] = value
            if writer is not None:
                writer.capture()
            if bar is not None and k % 100 == 99:
                bar.update(100)
        length = n_steps
    except SimulationDiverged as err:
        diverged = err
        length = k  # record k is incomplete; everything before it is finite
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - start

    records = rec.result(length)
    # Never write a NaN: drop any record that is not finite (e.g. a backend reading that
    # turned non-finite in the step that then raised).
    bad = np.zeros(length, dtype=bool)
    for key, arr in records.items():
        if arr.dtype != bool and arr.size:
            bad |= ~np.isfinite(arr.reshape(length, -1)).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        if diverged is None:
            diverged = SimulationDiverged(first, first * dt, "non-finite recorded value")
        records = {key: arr[:first] for key, arr in records.items()}
        length = first

    from formation_mj.pipeline.metrics import compute_metrics

    carriers = tuple(scenario.payload.carriers) if has_payload else None
    metrics: dict[str, Any] = compute_metrics(records, carriers=carriers) if length else {}
    sim_time = length * dt
    metrics.update({
        "scenario": scenario.name,
        "source": scenario.source_name,
        "backend": backend,
        "robots": metrics.get("robots", []),
        "robot_types": [s.name for s in scenario.robots],
        "control_dt": dt,
        "duration": scenario.duration,
        "seed": scenario.seed,
        "simulated_time": sim_time,
        "wall_time": wall,
        "real_time_factor": sim_time / wall if wall > 0 else None,
        "feasible": None if report is None else bool(report.ok),
        "diverged": None if diverged is None else {
            "step": diverged.step, "time": diverged.time, "reason": diverged.reason,
            "message": str(diverged)},
    })

    files: dict[str, Path] = {}
    frames = None
    if out_path is not None:
        if length:
            files["trajectory"] = out_path / "trajectory.npz"
            np.savez_compressed(files["trajectory"], **records)
            v_max, omega_max = _limits(scenario)
            for p in _plots(out_path / "plots", records, scenario, v_max, omega_max, carriers):
                files[f"plot_{p.stem}"] = p
        files["metrics"] = out_path / "metrics.json"
        files["metrics"].write_text(json.dumps(_json_safe(metrics), indent=2, allow_nan=False)
                                    + "\n")
    if writer is not None:
        frames = writer.close()
        files["video"] = out_path / "video.mp4"
        metrics["video_frames"] = frames
        files["metrics"].write_text(json.dumps(_json_safe(metrics), indent=2, allow_nan=False)
                                    + "\n")

    result = RunResult(scenario=scenario, backend=backend, records=records, metrics=metrics,
                       out_dir=out_path, files=files, frames=frames, diverged=diverged,
                       wall_time=wall)
    if verbose:
        _summary(result, stream)
    return result


def _plots(plot_dir: Path, records, scenario: Scenario, v_max, omega_max, carriers):
    from formation_mj.pipeline.plots import write_plots

    return write_plots(plot_dir, records,
                       reference_xy=_reference_xy(scenario, float(records["t"][-1])),
                       v_max=v_max, omega_max=omega_max, carriers=carriers or (),
                       title=scenario.name)


def _summary(result: RunResult, stream: TextIO) -> None:
    m = result.metrics
    if result.diverged is not None:
        print(f"DIVERGED: {result.diverged}", file=stream)
    if m.get("robots"):
        settle = m.get("settling_time")
        print(f"max error (last half) {m['max_error']:.4f} m, rms {m['rms_error']:.4f} m, "
              f"settling time {'never' if settle is None else f'{settle:.2f} s'}, "
              f"saturated {100 * m['saturated_fraction']:.1f}% of steps, "
              f"real-time factor {m['real_time_factor'] or 0:.0f}x", file=stream)
    if "payload_dropped" in m:
        when = m["payload_drop_time"]
        print(f"payload {'DROPPED at t = %.2f s' % when if m['payload_dropped'] else 'held'}, "
              f"max tilt {m['payload_max_tilt']:.3f} rad", file=stream)
    if result.out_dir is not None:
        extra = f", video.mp4 ({result.frames} frames)" if result.frames is not None else ""
        print(f"wrote {result.out_dir}/: trajectory.npz, metrics.json, plots/{extra}",
              file=stream)
