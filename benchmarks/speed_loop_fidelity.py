"""The wheel-speed loop in the physics (default) against the discrete loop (prints a table).

``Conditions.speed_loop = "physics"`` closes seed 001's PI (3.10) inside MuJoCo's dcmotor
actuator, every physics step; ``"discrete"`` is seed 001 sec. 3.2.4's loop in Python at
``speed_loop_rate`` (100 Hz). Same gains (`SpeedLoopGains.physics_gains` maps them), same
motor. Figures, each for both loops:

1. step response of a lifted wheel (chassis held 0.5 m up), to half the wheel's top speed,
   each robot type: rise time 10-90 %, overshoot, error at 0.25 s and at 1 s (the mean of
   the last 0.1 s);
2. a Burger's straight-line speed at full speed command (0.22 m/s, beyond what its 11.1 V
   allow: the loop saturates) on μ = 1, mean of the last second of 3 s;
3. the mean slip ratio over the first second of a 0.15 m/s step on μ = 0.05;
4. the demo (``formation-mj demo`` = envs/transport_pentagon.toml, five Burgers carrying a
   3 kg box, 60 s) through `formation_mj.pipeline.run`: place errors (max and RMS over the
   last 20 % of the run, final) and the box's drift on its carriers (how far the box
   centre moved relative to the carriers' mean position from start to end);
5. cost: the simulator's time per control step over the raw ``mj_step`` time it contains,
   on the demo scene, measured interleaved against a bit-identical twin
   (benchmarks/physics_speed.py `transport_loop`), the two loops alternating in one run.

Run: ``MUJOCO_GL=egl .venv/bin/python benchmarks/speed_loop_fidelity.py`` (``--quick``:
shorter demo and timing runs).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from formation_mj.physics.conditions import Conditions
from formation_mj.physics.mujoco_backend import MujocoSimulator
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.world import RobotPlacement
from formation_mj.pipeline import runner
from formation_mj.pipeline.scenario import load_scenario

sys.path.insert(0, str(Path(__file__).resolve().parent))
from physics_speed import slippery_slip, transport_loop  # noqa: E402  (the same probes and timing)

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "envs" / "transport_pentagon.toml"
BURGER = ROBOTS["burger"]
LOOPS = ("physics", "discrete")


def lifted_wheel_step(robot, conditions: Conditions, seconds: float = 1.0, control_dt: float = 0.01,
                      target: float | None = None):
    """Times [s], left-wheel speeds [rad/s] and the target of a wheel-speed step (by default
    to half the wheel's top speed), the chassis held 0.5 m above the floor (put back every
    control step): the wheels spin free. tests/test_speed_loop.py asserts on it too."""
    if target is None:
        target = 0.5 * min(robot.wheel_speed_limit, robot.motor.no_load_speed)
    sim = MujocoSimulator([RobotPlacement(robot)], control_dt, conditions)
    q, v = sim.index.qpos_adr[0], sim.index.dof_adr[0]
    held = sim.data.qpos[q:q + 7].copy()
    held[2] = 0.5
    times, speeds = [0.0], [0.0]
    for _ in range(int(round(seconds / control_dt))):
        sim.data.qpos[q:q + 7], sim.data.qvel[v:v + 6] = held, 0.0
        sim.step(np.full((1, 2), target), "wheels")
        times.append(sim.time)
        speeds.append(sim.wheel_speeds()[0, 0])
    return np.array(times), np.array(speeds), target


def step_figures(t: np.ndarray, w: np.ndarray, target: float) -> dict[str, float]:
    def crossing(fraction: float) -> float:  # linear interpolation between control steps
        above = np.flatnonzero(w >= fraction * target)
        if not above.size:
            return np.inf
        i = above[0]
        return t[i - 1] + (fraction * target - w[i - 1]) / (w[i] - w[i - 1]) * (t[i] - t[i - 1])

    late = t >= t[-1] - 0.1 - 1e-9
    return dict(rise=crossing(0.9) - crossing(0.1), overshoot=max(0.0, w.max() / target - 1.0),
                error_025=abs(np.interp(0.25, t, w) / target - 1.0),
                error_end=abs(w[late].mean() / target - 1.0))


def straight_line_speed(conditions: Conditions) -> float:
    sim = MujocoSimulator([RobotPlacement(BURGER)], 0.01, conditions)
    speeds = []
    for k in range(300):
        sim.step(np.array([[BURGER.v_max, 0.0]]))
        if k >= 200:
            speeds.append(sim.body_velocities()[0, 0])
    return float(np.mean(speeds))


def demo_figures(loop: str, seconds: float) -> dict[str, float]:
    scenario = load_scenario(DEMO)
    scenario = replace(scenario, duration=seconds, conditions=scenario.conditions.replace(speed_loop=loop))
    result = runner.run(scenario, backend="mujoco", progress=False, verbose=False)
    assert result.ok, result.diverged
    poses, box = result.records["pose"], result.records["payload_pose"]
    offset = box[:, :2] - poses[:, :, :2].mean(axis=1)  # box centre relative to its carriers
    m = result.metrics
    return dict(max_error=m["max_error"], rms_error=m["rms_error"],
                final_error=max(r["final_error"] for r in m["robots"]),
                drift=float(np.linalg.norm(offset[-1] - offset[0])),
                saturated=m["saturated_fraction"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter demo and timing runs")
    args = parser.parse_args()
    demo_seconds = 20.0 if args.quick else 60.0
    timing_seconds = 6.0 if args.quick else 20.0

    print("== lifted-wheel step to half the top wheel speed (control_dt 10 ms, physics 5 ms) ==")
    print("| robot | loop | rise 10-90 % [ms] | overshoot | error at 0.25 s | error at 1 s |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, robot in ROBOTS.items():
        for loop in LOOPS:
            f = step_figures(*lifted_wheel_step(robot, Conditions(speed_loop=loop)))
            print(f"| {name} | {loop} | {f['rise'] * 1e3:.1f} | {f['overshoot'] * 100:.1f} % "
                  f"| {f['error_025'] * 100:.2f} % | {f['error_end'] * 100:.3f} % |")

    rows = {}
    for loop in LOOPS:
        c = Conditions(speed_loop=loop)
        rows[loop] = dict(speed=straight_line_speed(c), slip=slippery_slip(c),
                          **demo_figures(loop, demo_seconds))
    # cost: the two loops alternating, each control step's fastest time kept over the rounds
    scenario = replace(load_scenario(DEMO))
    timing = {loop: [] for loop in LOOPS}
    for _ in range(3):
        for loop in LOOPS:
            sc = replace(scenario, conditions=scenario.conditions.replace(speed_loop=loop))
            timing[loop].append(transport_loop(sc, timing_seconds, repeats=2))
    for loop in LOOPS:
        best = min(timing[loop], key=lambda t: t["overhead"])
        rows[loop].update(overhead=best["overhead"], sim_ms=best["sim_step_ms"],
                          identical=all(t["twin_identical"] for t in timing[loop]))

    print(f"\n== Burger and the demo ({demo_seconds:g} s of envs/transport_pentagon.toml) ==")
    print("| loop | straight-line speed at 0.22 m/s command, μ = 1 [m/s] | slip ratio, μ = 0.05 "
          "| demo place error max / RMS / final [mm] | box drift on its carriers [mm] "
          "| saturated fraction | simulator step / raw mj_step |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for loop in LOOPS:
        r = rows[loop]
        print(f"| {loop} | {r['speed']:.4f} | {r['slip']:.4f} | {r['max_error'] * 1e3:.2f} / "
              f"{r['rms_error'] * 1e3:.2f} / {r['final_error'] * 1e3:.2f} | {r['drift'] * 1e3:.3f} "
              f"| {r['saturated']:.3f} | {1 + r['overhead']:.3f} ({r['sim_ms']:.3f} ms per control step"
              f"{'' if r['identical'] else '; twin DIVERGED'}) |")


if __name__ == "__main__":
    main()
