"""Speed and fidelity of the physics core (prints figures; asserts nothing about time).

1. The five-Burger + box transport scene (envs/transport_pentagon.toml) under its seed 000
   controller: mean mj_step time and contacts per step, simulator time per control step and
   its ratio to the raw physics it contains (measured interleaved, step by step, against a
   bit-identical twin), the real-time factor of the whole run loop, and render frames/s at
   640x480.
2. The kinematic backend's real-time factor on envs/s000_ex2_pentagon.toml.
3. Speed vs fidelity: physics settings against a high-accuracy reference (1 ms, elliptic
   cones, 100 iterations): straight-line speed of a Burger at full voltage, mean slip ratio
   on a slippery floor (μ = 0.05, first second of a 0.15 m/s step), drift of a 5 kg box on
   four Burgers at rest over 10 s, and the transport scene's cost per simulated second
   (the rows use the default wheel-speed loop, in the physics, but the last: the discrete
   loop at 100 Hz).

Run: ``MUJOCO_GL=egl .venv/bin/python benchmarks/physics_speed.py`` (``--quick`` for less).
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np

from formation_mj.control.controllers.base import Observation
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.mujoco_backend import MujocoSimulator
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.world import PayloadSpec, RobotPlacement
from formation_mj.pipeline.runner import build
from formation_mj.pipeline.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
TRANSPORT = ROOT / "envs" / "transport_pentagon.toml"
PENTAGON = ROOT / "envs" / "s000_ex2_pentagon.toml"
BURGER = ROBOTS["burger"]

REFERENCE = dict(physics_timestep=0.001, cone="elliptic", solver_iterations=100, impratio=10.0)
SETTINGS = {
    "reference 1 ms elliptic, 100 it": REFERENCE,
    "2 ms elliptic": dict(physics_timestep=0.002, cone="elliptic", solver_iterations=20, impratio=10.0),
    "5 ms elliptic (default)": dict(),
    "10 ms elliptic": dict(physics_timestep=0.01, cone="elliptic", solver_iterations=20, impratio=10.0),
    "5 ms pyramidal": dict(physics_timestep=0.005, cone="pyramidal", solver_iterations=20, impratio=1.0),
    "5 ms elliptic, impratio 1": dict(physics_timestep=0.005, cone="elliptic", solver_iterations=20,
                                      impratio=1.0),
    "5 ms elliptic, discrete loop 100 Hz": dict(speed_loop="discrete"),
}


def _run_controller(scenario, on_step=None, before_step=None):
    """Controller + simulator loop; ``before_step(k, sim)`` right before each step and
    ``on_step(k, sim, stepped)`` after it, with the wall time the simulator step took.
    Returns the simulator and the loop's wall time."""
    controller, sim = build(scenario, "mujoco")
    sim.reset()
    controller.reset(sim.n_robots, scenario.control_dt,
                     Observation(0.0, sim.robot_poses(), sim.body_velocities()))
    loop_start = time.perf_counter()
    for k in range(scenario.n_steps):
        out = controller.compute(Observation(sim.time, sim.robot_poses(), sim.body_velocities()))
        if before_step is not None:
            before_step(k, sim)
        t0 = time.perf_counter()
        sim.step(out.cmd, "unicycle")
        stepped = time.perf_counter() - t0
        if on_step is not None:
            on_step(k, sim, stepped)
    return sim, time.perf_counter() - loop_start


def transport_loop(scenario, seconds: float, repeats: int = 5):
    """Timing figures of the transport scenario on MuJoCo.

    The simulator's overhead over the raw physics it contains is measured interleaved, so
    that a machine whose load changes during the run biases both sides alike: a first pass
    logs what each ``mj_step`` call of the second half was given — ctrl, and the activations
    and the slew limits and gains of the physics speed loop, which the simulator writes
    before the call (the run is deterministic); a second pass
    copies the whole MjData (solver warm start included) into a twin at the half and times,
    next to each timed ``sim.step``, the twin's bare ``mj_step`` calls on that control step's
    ctrl sequence — before the step on even control steps, after it on odd ones, so that
    neither side always finds the caches warmed by the other. The twin stays bit-identical
    to the simulator (``twin_identical``). The second pass runs ``repeats`` times and each
    control step keeps its fastest time on either side, which drops the moments another
    process had the core. A last, uninstrumented pass gives the real-time factor of the
    whole loop."""
    scenario = replace(scenario, duration=seconds)
    n_steps = scenario.n_steps
    half = n_steps // 2
    log: list = []  # (ctrl, act, slew limits, gains, nstep) fed to mj_step from control step `half` on

    def instrument(k, sim, _):
        if k == half - 1:
            advance, m, d = sim._advance, sim.model, sim.data

            def logged(nstep):
                log.append((d.ctrl.copy(), d.act.copy(), m.actuator_dynprm[:, 7].copy(),
                            m.actuator_gainprm[:, 4:7].copy(), nstep))
                advance(nstep)

            sim._advance = logged

    _run_controller(scenario, instrument)
    timed = n_steps - half
    sim_times, raw_times = np.full((repeats, timed), np.inf), np.full((repeats, timed), np.inf)
    monitor_times = np.full((repeats, timed), np.inf)  # the plausibility check, timed once more
    counts = dict(contacts=0, raw_steps=0)
    twin: dict = {}
    physics_loop = scenario.conditions.speed_loop == "physics"

    def replay(k, sim):
        m, d = sim.model, twin["data"]
        chunk = next(twin["chunks"])
        t0 = time.perf_counter()
        for ctrl, act, slew, gains, nstep in chunk:
            d.ctrl[:] = ctrl
            if physics_loop:  # what the simulator writes before its one call
                d.act[:] = act
                m.actuator_dynprm[:, 7] = slew
                m.actuator_gainprm[:, 4:7] = gains
            mujoco.mj_step(m, d, nstep)
        raw_times[twin["repeat"], k - half] = time.perf_counter() - t0
        counts["raw_steps"] += sum(entry[-1] for entry in chunk)

    def before(k, sim):
        if k >= half and k % 2 == 0:
            replay(k, sim)

    def measure(k, sim, stepped):
        if k == half - 1:  # the state every timed step starts from
            twin["data"] = mujoco.MjData(sim.model)
            mujoco.mj_copyData(twin["data"], sim.model, sim.data)
            twin["chunks"] = iter([log[i:i + sim.loops_per_control]
                                   for i in range(0, len(log), sim.loops_per_control)])
        if k < half:
            return
        if k % 2 == 1:
            replay(k, sim)
        sim_times[twin["repeat"], k - half] = stepped
        t0 = time.perf_counter()
        sim.monitor.check(sim.data.qpos, sim.data.qvel)  # no side effects: the same check again
        monitor_times[twin["repeat"], k - half] = time.perf_counter() - t0
        counts["contacts"] += sim.data.ncon

    identical = True
    for r in range(repeats):
        twin["repeat"] = r
        sim, _ = _run_controller(scenario, measure, before)
        identical &= bool(np.array_equal(twin["data"].qpos, sim.data.qpos))
    _, loop_time = _run_controller(scenario)
    sim_best, raw_best = sim_times.min(axis=0).sum(), raw_times.min(axis=0).sum()
    return dict(
        mj_step_us=raw_best / (counts["raw_steps"] / repeats) * 1e6,
        contacts=counts["contacts"] / (timed * repeats),
        sim_step_ms=sim_best / timed * 1e3,
        overhead=sim_best / raw_best - 1.0,
        monitor=monitor_times.min(axis=0).sum() / raw_best,
        monitor_us=monitor_times.min(axis=0).mean() * 1e6,
        twin_identical=identical,
        rtf=seconds / loop_time,
        physics_rtf=(timed * scenario.control_dt) / sim_best,
        payload_z=float(sim.payload_pose()[2]),
    )


def render_fps(scenario, frames: int = 60) -> float:
    from formation_mj.physics.render import FrameRenderer

    _, sim = build(scenario, "mujoco")
    renderer = FrameRenderer(sim, 640, 480)
    renderer.render()
    t0 = time.perf_counter()
    for _ in range(frames):
        renderer.render()
    fps = frames / (time.perf_counter() - t0)
    renderer.close()
    return fps


def kinematic_rtf(seconds: float) -> tuple[float, float]:
    """(backend alone, controller + backend) real-time factors on s000_ex2_pentagon."""
    scenario = replace(load_scenario(PENTAGON), duration=seconds)
    controller, sim = build(scenario, "kinematic")
    sim.reset()
    controller.reset(sim.n_robots, scenario.control_dt,
                     Observation(0.0, sim.robot_poses(), sim.body_velocities()))
    commands = []
    t0 = time.perf_counter()
    for _ in range(scenario.n_steps):
        out = controller.compute(Observation(sim.time, sim.robot_poses(), sim.body_velocities()))
        sim.step(out.cmd, "unicycle")
        commands.append(out.cmd)
    loop = seconds / (time.perf_counter() - t0)
    sim.reset()
    t0 = time.perf_counter()
    for cmd in commands:  # the same commands replayed: the backend's own cost
        sim.step(cmd, "unicycle")
    return seconds / (time.perf_counter() - t0), loop


# --- fidelity probes -------------------------------------------------------------------
def straight_line_speed(conditions: Conditions) -> float:
    sim = MujocoSimulator([RobotPlacement(BURGER)], 0.01, conditions)
    speeds = []
    for k in range(300):
        sim.step(np.full((1, 2), BURGER.motor.voltage), "voltage")
        if k >= 200:
            speeds.append(sim.body_velocities()[0, 0])
    return float(np.mean(speeds))


def slippery_slip(conditions: Conditions) -> float:
    sim = MujocoSimulator([RobotPlacement(BURGER)], 0.01, conditions.replace(floor_friction=0.05))
    slips = []
    for _ in range(100):
        sim.step(np.array([[0.15, 0.0]]), "unicycle")
        slips.append(sim.slip_ratios()[0].mean())
    return float(np.mean(slips))


def payload_drift(conditions: Conditions) -> float:
    offsets = [(0.2, 0.2), (-0.2, 0.2), (-0.2, -0.2), (0.2, -0.2)]
    sim = MujocoSimulator([RobotPlacement(BURGER, x, y) for x, y in offsets], 0.02,
                          conditions.replace(payload_mass=5.0), payload=PayloadSpec((0.6, 0.6, 0.1)))
    zero = np.zeros((4, 2))
    for _ in range(10):
        sim.step(zero)
    start = sim.payload_pose()[:3]
    for _ in range(500):
        sim.step(zero)
    return float(np.linalg.norm(sim.payload_pose()[:3] - start))


def fidelity_table(scenario, seconds: float) -> list[str]:
    rows = []
    ref = None
    for label, settings in SETTINGS.items():
        conditions = Conditions(**settings)
        figures = dict(speed=straight_line_speed(conditions), slip=slippery_slip(conditions),
                       drift=payload_drift(conditions))
        timing = transport_loop(replace(scenario, conditions=scenario.conditions.replace(**settings)),
                                seconds, repeats=2)
        figures["cost"] = 1e3 / timing["physics_rtf"]  # ms of simulator time per simulated second
        ref = ref or figures
        rows.append(
            f"| {label:<32} | {figures['speed']:.4f} ({100 * (figures['speed'] / ref['speed'] - 1):+.1f}%) "
            f"| {figures['slip']:.3f} ({100 * (figures['slip'] / ref['slip'] - 1):+.1f}%) "
            f"| {figures['drift'] * 1e6:7.1f} | {figures['cost']:6.1f} | {timing['physics_rtf']:6.1f}x |")
    header = ["| setting | straight-line speed m/s (vs ref) | slip ratio μ=0.05 (vs ref) "
              "| box drift µm / 10 s | ms per sim s | simulator RTF |",
              "|---|---|---|---|---|---|"]
    return header + rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs")
    args = parser.parse_args()
    seconds = 10.0 if args.quick else 30.0
    print(f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '(unset)')}, mujoco {mujoco.__version__}")
    scenario = load_scenario(TRANSPORT)
    t = transport_loop(scenario, seconds)
    c = scenario.conditions
    print(f"\n== transport_pentagon: 5 Burgers + 3 kg box, {seconds:g} s, "
          f"physics {c.physics_timestep * 1e3:g} ms "
          f"{c.cone}, speed loop "
          f"{c.speed_loop if c.speed_loop == 'physics' else f'{c.speed_loop_rate:g} Hz'}, "
          f"control_dt {scenario.control_dt * 1e3:g} ms ==")
    print(f"mj_step                       {t['mj_step_us']:8.1f} µs/step, {t['contacts']:.1f} contacts/step")
    print(f"simulator per control step    {t['sim_step_ms']:8.3f} ms "
          f"({t['overhead'] * 100:+.1f}% over the raw physics it contains, measured interleaved; "
          f"target <= +10%; twin {'bit-identical' if t['twin_identical'] else 'DIVERGED'})")
    print(f"  of which plausibility check {t['monitor_us']:8.1f} µs per control step "
          f"({t['monitor'] * 100:.1f}% of the raw physics)")
    print(f"real-time factor, whole loop  {t['rtf']:8.1f}x (controller + simulator; target >= 50x)")
    print(f"real-time factor, simulator   {t['physics_rtf']:8.1f}x")
    print(f"payload height at the end     {t['payload_z']:8.3f} m (still carried)")
    print(f"render 640x480                {render_fps(scenario):8.1f} frames/s (target >= 30)")
    backend_rtf, loop_rtf = kinematic_rtf(200.0 if not args.quick else 50.0)
    print(f"kinematic backend, s000_ex2   {backend_rtf:8.0f}x real time (5 robots, τ = 10 ms, "
          f"RK4; target >= 1000x); with the controller in the loop {loop_rtf:.0f}x")
    print("\n== speed vs fidelity (reference: 1 ms, elliptic, 100 iterations) ==")
    for line in fidelity_table(scenario, seconds / 3):
        print(line)


if __name__ == "__main__":
    main()
