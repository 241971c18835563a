"""Where the time of a MuJoCo scenario run goes, per simulated second (prints figures;
asserts nothing about time).

By default it profiles seed 000 Example 2 on five s000_small robots
(envs/s000_ex2_pentagon.toml, run on MuJoCo) next to the demo scene (five Burgers carrying
a box, envs/transport_pentagon.toml), each through the real run loop
(`formation_mj.pipeline.runner.run`, no output folder): the simulator, controller,
recorder, contact log and readers are wrapped with timers, and the physics is stepped one
``mj_step`` at a time (bit-identical to ``mj_step(m, d, n)``) so that each step is timed
and its contacts (``data.ncon``), constraint rows (``data.nefc``), solver iterations
(``data.solver_niter`` summed over the constraint islands, and per island: five free robots
are five islands, robots under one box one) are counted. Figures per simulated second:

- physics: mj_step time and count, contacts, constraint rows, solver iterations;
- Python, exclusive of what it calls: the wheel-speed loop (PID update and wheel
  references), the rest of ``MujocoSimulator.step``, the plausibility monitor, the
  controller, the state/motor readers (``read_state``/``read_motors``), the contact query
  (``sim.collisions``) and its interval log, the recorder, and the rest of the loop;
- the loop's wall time and real-time factor, instrumented and (a second, plain pass)
  uninstrumented, and the plain pass's CPU (process) time: on this shared 2-core machine
  the wall-clock real-time factor falls with the load average (s000_ex2 ran at 7-10x while
  the load was 8 and at 30-36x while it was below 1), the CPU-time one much less;
- MuJoCo's warning counters, the robots' max formation errors and the collisions; with
  ``--bins S``, mj_step time, contacts and iterations in windows of S simulated seconds.

Run: ``MUJOCO_GL=egl .venv/bin/python benchmarks/small_robot_profile.py`` (``--quick``:
the first 40 s of s000_ex2 and 20 s of the demo). ``--set physics_timestep=0.01`` (repeatable)
overrides a `Conditions` field in every profiled scenario, ``--scenario FILE`` (repeatable)
profiles other scenario files.
"""

from __future__ import annotations

import argparse
import io
import os
import time
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np

import formation_mj.pipeline.runner as runner
from formation_mj.pipeline.recorder import CollisionLog, Recorder
from formation_mj.pipeline.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
PENTAGON = ROOT / "envs" / "s000_ex2_pentagon.toml"
TRANSPORT = ROOT / "envs" / "transport_pentagon.toml"
WARNING_NAMES = [name for name in mujoco.mjtWarning.__members__ if name != "mjNWARNING"]

# exclusive Python parts, in print order: (key, label)
PARTS = [
    ("physics", "mj_step (physics)"),
    ("speed_loop", "wheel-speed loop (PID + refs)"),
    ("step_rest", "rest of MujocoSimulator.step"),
    ("monitor", "plausibility monitor"),
    ("controller", "controller.compute"),
    ("readers", "read_state + read_motors"),
    ("collisions", "sim.collisions"),
    ("collision_log", "CollisionLog.update"),
    ("recorder", "Recorder.put/new_row"),
    ("loop_rest", "rest of the run loop"),
    ("instrumentation", "(this script's per-step logging)"),
]


class _Clock:
    """Accumulated wall time per key, for wrapped callables."""

    def __init__(self):
        self.total: dict[str, float] = {}
        self.calls: dict[str, int] = {}

    def wrap(self, key: str, fn):
        total, calls = self.total, self.calls
        total.setdefault(key, 0.0)
        calls.setdefault(key, 0)
        perf = time.perf_counter

        def timed(*args, **kwargs):
            t0 = perf()
            try:
                return fn(*args, **kwargs)
            finally:
                total[key] += perf() - t0
                calls[key] += 1
        return timed


def _load() -> str:
    """The 1-minute load average: wall-clock figures on a shared machine scale with it
    (the CPU-time real-time factor much less)."""
    try:
        return open("/proc/loadavg").read().split()[0]
    except OSError:
        return "unknown"


def _parse_sets(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        if key == "cone":
            out[key] = value
        elif key == "solver_iterations":
            out[key] = int(value)
        else:
            out[key] = float(value)
    return out


def profile(path: Path, seconds: float | None, sets: dict, bin_s: float | None) -> dict:
    """One instrumented run and one plain run of the scenario at ``path`` on MuJoCo."""
    scenario = load_scenario(path)
    if seconds is not None:
        scenario = replace(scenario, duration=min(seconds, scenario.duration))
    if sets:
        scenario = replace(scenario, conditions=scenario.conditions.replace(**sets))
    controller, sim = runner.build(scenario, "mujoco")
    clock = _Clock()
    m, d = sim.model, sim.data
    step_log = []  # per physics step: (t, seconds, ncon, nefc, iterations, islands)
    perf = time.perf_counter
    raw_step = mujoco.mj_step

    def mj_step(model, data, nstep: int = 1) -> None:  # one step at a time: each timed and counted
        for _ in range(nstep):
            t0 = perf()
            raw_step(model, data)
            dt = perf() - t0
            if data is d:
                step_log.append((d.time, dt, d.ncon, d.nefc,
                                 int(d.solver_niter[:max(d.nisland, 1)].sum()), d.nisland))

    # The backend's Python parts, where this version of it has them (the wheel-speed loop
    # may run inside MuJoCo's actuator instead: then its row reads 0).
    for obj, name, key in ((getattr(sim, "speed_loop", None), "update", "speed_loop"),
                           (sim, "wheel_references", "wheel_refs"), (sim.monitor, "check", "monitor")):
        clock.total.setdefault(key, 0.0)
        if obj is not None and hasattr(obj, name):
            setattr(obj, name, clock.wrap(key, getattr(obj, name)))
    physics = clock.wrap("physics", mj_step)
    sim.step = clock.wrap("step", sim.step)
    sim.collisions = clock.wrap("collisions", sim.collisions)
    controller.compute = clock.wrap("controller", controller.compute)
    saved = (runner.read_state, runner.read_motors, Recorder.put, Recorder.new_row, CollisionLog.update)
    mujoco.mj_step = physics  # every call site of mujoco.mj_step in this process
    runner.read_state = clock.wrap("read_state", runner.read_state)
    runner.read_motors = clock.wrap("read_motors", runner.read_motors)
    Recorder.put = clock.wrap("recorder_put", Recorder.put)
    Recorder.new_row = clock.wrap("recorder_row", Recorder.new_row)
    CollisionLog.update = clock.wrap("collision_log", CollisionLog.update)
    try:
        result = runner.run(scenario, "mujoco", controller=controller, simulator=sim,
                            progress=False, verbose=False, stream=io.StringIO())
    finally:
        mujoco.mj_step = raw_step
        (runner.read_state, runner.read_motors, Recorder.put, Recorder.new_row,
         CollisionLog.update) = saved
    warnings = {WARNING_NAMES[k]: int(n) for k, n in enumerate(d.warning.number) if n}
    t = clock.total
    simulated = len(step_log) * m.opt.timestep
    parts = {
        "physics": t["physics"],
        "speed_loop": t["speed_loop"] + t["wheel_refs"],
        "step_rest": t["step"] - t["physics"] - t["speed_loop"] - t["wheel_refs"] - t["monitor"],
        "monitor": t["monitor"],
        "controller": t["controller"],
        "readers": t["read_state"] + t["read_motors"],
        "collisions": t["collisions"],
        "collision_log": t["collision_log"],
        "recorder": t["recorder_put"] + t["recorder_row"],
    }
    log = np.array(step_log)
    mj_time = float(log[:, 1].sum())
    parts["physics"] = mj_time  # the C calls alone; the per-step logging around them:
    parts["instrumentation"] = t["physics"] - mj_time
    parts["loop_rest"] = result.wall_time - sum(parts.values())
    # the plain pass: the same run, nothing wrapped but the loop (CPU time next to wall time)
    loop, cpu = runner._loop, {}

    def timed_loop(*args, **kwargs):
        c0 = time.process_time()
        try:
            return loop(*args, **kwargs)
        finally:
            cpu["loop"] = time.process_time() - c0
    runner._loop = timed_loop
    try:
        plain = runner.run(scenario, "mujoco", progress=False, verbose=False, stream=io.StringIO())
    finally:
        runner._loop = loop
    bins = []
    if bin_s:
        edges = np.arange(0.0, simulated + bin_s, bin_s)
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (log[:, 0] > lo) & (log[:, 0] <= hi + 1e-9)
            if sel.any():
                bins.append((lo, hi, log[sel, 1].mean() * 1e6, log[sel, 2].mean(), log[sel, 3].mean(),
                             log[sel, 4].mean()))
    errors = [r["max_error"] for r in result.metrics.get("robots", [])]
    return dict(
        name=scenario.name, simulated=simulated, control_dt=scenario.control_dt,
        timestep=m.opt.timestep, loop_rate=scenario.conditions.speed_loop_rate,
        iterations=m.opt.iterations, cone="elliptic" if m.opt.cone else "pyramidal",
        nv=m.nv, ngeom_collide=int(np.count_nonzero(m.geom_contype | m.geom_conaffinity)),
        control_steps=clock.calls["step"], physics_steps=len(step_log),
        mj_time=mj_time, ncon=float(log[:, 2].mean()), nefc=float(log[:, 3].mean()),
        niter=float(log[:, 4].mean()), niter_max=int(log[:, 4].max()), nisland=float(log[:, 5].mean()),
        niter_island=float((log[:, 4] / np.maximum(log[:, 5], 1)).mean()), plain_cpu=cpu["loop"],
        ncon_max=int(log[:, 2].max()), parts=parts, wall=result.wall_time, plain_wall=plain.wall_time,
        warnings=warnings, bins=bins, max_errors=errors,
        collisions=[(c.get("robots") or c.get("robot"), round(c["t_start"], 2), round(c["t_end"], 2))
                    for c in result.collisions],
        identical=bool(np.array_equal(result.records["pose"], plain.records["pose"])),
    )


def report(profiles: list[dict]) -> None:
    w = 18
    names = [p["name"][:w] for p in profiles]
    print(f"{'':38}" + "".join(f"{n:>{w}}" for n in names))

    def row(label, fmt, values):
        print(f"{label:38}" + "".join(f"{format(v, fmt):>{w}}" for v in values))

    row("simulated [s]", ".1f", [p["simulated"] for p in profiles])
    row("physics timestep [ms]", "g", [p["timestep"] * 1e3 for p in profiles])
    row("speed loop rate [Hz]", "g", [p["loop_rate"] for p in profiles])
    row("control_dt [ms]", "g", [p["control_dt"] * 1e3 for p in profiles])
    row("solver iterations (max) / cone", "s", [f"{p['iterations']} {p['cone']}" for p in profiles])
    row("dofs / colliding geoms", "s", [f"{p['nv']} / {p['ngeom_collide']}" for p in profiles])
    row("physics steps per control step", ".0f", [p["physics_steps"] / p["control_steps"] for p in profiles])
    row("control steps per sim s", ".0f", [p["control_steps"] / p["simulated"] for p in profiles])
    row("mj_step calls per sim s", ".0f", [p["physics_steps"] / p["simulated"] for p in profiles])
    row("mj_step mean [µs]", ".1f", [p["mj_time"] / p["physics_steps"] * 1e6 for p in profiles])
    row("contacts per step (mean / max)", "s", [f"{p['ncon']:.1f} / {p['ncon_max']}" for p in profiles])
    row("constraint rows nefc per step", ".1f", [p["nefc"] for p in profiles])
    row("solver iterations per step (mean/max)", "s",
        [f"{p['niter']:.2f} / {p['niter_max']}" for p in profiles])
    row("  constraint islands per step", ".2f", [p["nisland"] for p in profiles])
    row("  iterations per island", ".2f", [p["niter_island"] for p in profiles])
    print("\nms of wall time per simulated second (instrumented pass):")
    for key, label in PARTS:
        row(f"  {label}", ".2f", [p["parts"][key] / p["simulated"] * 1e3 for p in profiles])
    row("  = loop total", ".2f", [p["wall"] / p["simulated"] * 1e3 for p in profiles])
    row("  of which Python (not mj_step)", ".0%", [1 - p["mj_time"] / p["wall"] for p in profiles])
    print("\nµs per control step:")
    for key, label in PARTS:
        if key != "physics":
            row(f"  {label}", ".1f", [p["parts"][key] / p["control_steps"] * 1e6 for p in profiles])
    print()
    row("real-time factor, instrumented", ".1f", [p["simulated"] / p["wall"] for p in profiles])
    row("real-time factor, plain run loop", ".1f", [p["simulated"] / p["plain_wall"] for p in profiles])
    row("ms per sim s, plain run loop", ".2f", [p["plain_wall"] / p["simulated"] * 1e3 for p in profiles])
    row("  CPU ms per sim s (process time)", ".2f", [p["plain_cpu"] / p["simulated"] * 1e3 for p in profiles])
    row("real-time factor on CPU time", ".1f", [p["simulated"] / p["plain_cpu"] for p in profiles])
    row("plain run == instrumented run", "s", ["yes" if p["identical"] else "NO" for p in profiles])
    for p in profiles:
        print(f"\n{p['name']}: MuJoCo warnings {p['warnings'] or 'none'}; max formation error per robot "
              f"[m] {', '.join(f'{e:.3f}' for e in p['max_errors'])}; collisions {p['collisions'] or 'none'}")
        if p["bins"]:
            print(f"  {'window [s]':>14} {'mj_step µs':>11} {'contacts':>9} {'nefc':>7} {'iterations':>11}")
            for lo, hi, us, ncon, nefc, niter in p["bins"]:
                print(f"  {lo:6.0f}-{hi:<7.0f} {us:11.1f} {ncon:9.1f} {nefc:7.1f} {niter:11.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="40 s of s000_ex2, 20 s of the demo")
    parser.add_argument("--scenario", action="append", type=Path, help="scenario file (repeatable)")
    parser.add_argument("--seconds", type=float, help="simulate at most this long")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override a Conditions field (repeatable)")
    parser.add_argument("--bins", type=float, metavar="S", help="per-window mj_step figures, S seconds wide")
    args = parser.parse_args()
    print(f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '(unset)')}, mujoco {mujoco.__version__}, "
          f"overrides {args.set or 'none'}, {os.cpu_count()} CPUs, load average {_load()}")
    sets = _parse_sets(args.set)
    if args.scenario:
        jobs = [(path, args.seconds) for path in args.scenario]
    elif args.quick:
        jobs = [(PENTAGON, 40.0), (TRANSPORT, 20.0)]
    else:
        jobs = [(PENTAGON, args.seconds), (TRANSPORT, args.seconds)]
    report([profile(path, seconds, sets, args.bins) for path, seconds in jobs])
    print(f"\nload average at the end {_load()} ({os.cpu_count()} CPUs): with more runnable processes "
          "than CPUs the wall-clock figures stretch by about load/CPUs")


if __name__ == "__main__":
    main()
