"""Which physics conditions give valid physics: short runs of the transport scene over grids of
conditions, each classified as refused (``Conditions`` raises `ConfigError`), flagged (the
run raised `SimulationDiverged`: a MuJoCo warning or the plausibility monitor), blown up
unflagged (the run ended "fine" but its state was impossible), or clean. Prints counts and
the runs that were not clean; asserts nothing.

"Impossible", judged from the state after every control step independently of the monitor:
a body faster than twice the Burger's no-load speed (the scene commands at most 0.12 m/s),
a wheel faster than 1.3 × its no-load speed, a robot's origin 1 cm into the floor or 5 cm
above it, or the box 1 cm above its start height.

Grids:
- ``issue``: the issue's 192 combinations, solver_iterations {1, 5, 20, 100} × physics_timestep
  {1, 2, 5, 10 ms} × cone × floor_friction {1, 5} × impratio {1, 10, 1000};
- ``fine``: the 2,520 combinations the limits were derived from (before they existed),
  solver_iterations {2, 3, 5, 10, 15, 20, 30, 50, 100} × physics_timestep {1, 2, 5, 10,
  20 ms} × cone × floor_friction {0.05, 1, 2, 5} × impratio {1, 3, 10, 30, 100, 300, 1000};
- ``corners``: the corners of the allowed ranges (`formation_mj.physics.conditions`):
  a full factorial of the solver settings (timestep, iterations, impratio, floor friction,
  cone: 32) times a resolution-IV fractional factorial of the load settings (payload mass and
  friction, castor friction, wheel stiction, voltage and torque scale, speed-loop rate: 16),
  512 runs; open lower bounds are taken 1 % of the range inside.

Run: ``.venv/bin/python benchmarks/conditions_sweep.py issue`` (or ``fine``, ``corners``;
``--seconds``, ``--json FILE``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from formation_mj.control.controllers.base import Observation
from formation_mj.errors import ConfigError, SimulationDiverged
from formation_mj.physics.conditions import NUMERIC_FIELDS, PYRAMIDAL_RANGES
from formation_mj.pipeline.runner import build
from formation_mj.pipeline.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENE = load_scenario(ROOT / "envs" / "transport_pentagon.toml")
BURGER = SCENE.robots[0]


def impossible(peaks: dict) -> list[str]:
    """The ground-truth criteria of the module docstring that a run's peaks meet."""
    found = []
    if peaks["speed"] > 2.0 * BURGER.motor_speed_limit:
        found.append(f"speed {peaks['speed']:.3g} m/s")
    if peaks["wheel"] > 1.3 * BURGER.motor.no_load_speed:
        found.append(f"wheel {peaks['wheel']:.3g} rad/s")
    if peaks["z_min"] < -0.01:
        found.append(f"sunk to z = {peaks['z_min']:.3g} m")
    if peaks["z_max"] > 0.05:
        found.append(f"lifted to z = {peaks['z_max']:.3g} m")
    if peaks["payload_rise"] > 0.01:
        found.append(f"box {peaks['payload_rise']:.3g} m up")
    return found


def run_one(changes: dict, seconds: float) -> dict:
    row = dict(conditions=changes)
    try:
        scenario = replace(SCENE, duration=seconds, conditions=SCENE.conditions.replace(**changes))
    except ConfigError as err:
        return dict(row, outcome="refused", why=str(err))
    controller, sim = build(scenario, "mujoco")
    sim.reset()
    controller.reset(sim.n_robots, scenario.control_dt,
                     Observation(0.0, sim.robot_poses(), sim.body_velocities()))
    d = sim.data
    peaks = dict(speed=0.0, wheel=0.0, z_min=np.inf, z_max=-np.inf, payload_rise=-np.inf)
    start = sim.payload_start_height
    t0 = time.perf_counter()
    try:
        for _ in range(scenario.n_steps):
            out = controller.compute(Observation(sim.time, sim.robot_poses(), sim.body_velocities()))
            sim.step(out.cmd, "unicycle")
            speed = float(np.linalg.norm(d.qvel[sim.index.linvel], axis=1).max())
            peaks["speed"] = max(peaks["speed"], speed)
            peaks["wheel"] = max(peaks["wheel"], float(np.abs(d.qvel[sim.index.wheel_dof]).max()))
            z = d.qpos[sim.index.pos[:, 2]]
            peaks["z_min"], peaks["z_max"] = (min(peaks["z_min"], float(z.min())),
                                              max(peaks["z_max"], float(z.max())))
            peaks["payload_rise"] = max(peaks["payload_rise"], float(sim.payload_pose()[2] - start))
    except SimulationDiverged as err:
        return dict(row, outcome="flagged", why=str(err), wall=time.perf_counter() - t0)
    found = impossible(peaks)
    return dict(row, outcome="unflagged blow-up" if found else "clean", why="; ".join(found), peaks=peaks,
                wall=time.perf_counter() - t0)


def issue_grid() -> list[dict]:
    return [dict(solver_iterations=it, physics_timestep=dt, cone=cone, floor_friction=mu, impratio=imp)
            for it, dt, cone, mu, imp in itertools.product((1, 5, 20, 100), (0.001, 0.002, 0.005, 0.01),
                                                           ("pyramidal", "elliptic"), (1.0, 5.0),
                                                           (1.0, 10.0, 1000.0))]


def fine_grid() -> list[dict]:
    rows = []
    for it, dt, cone, mu, imp in itertools.product((2, 3, 5, 10, 15, 20, 30, 50, 100),
                                                   (0.001, 0.002, 0.005, 0.01, 0.02),
                                                   ("pyramidal", "elliptic"), (0.05, 1.0, 2.0, 5.0),
                                                   (1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0)):
        rows.append(dict(solver_iterations=it, physics_timestep=dt, cone=cone, floor_friction=mu,
                         impratio=imp, speed_loop_rate=min(100.0, 1.0 / dt)))
    return rows


def _corner(name: str, high: bool, cone: str) -> float:
    low, top, low_inclusive, _, _, _ = NUMERIC_FIELDS[name]
    if cone == "pyramidal" and name in PYRAMIDAL_RANGES:
        low, top, _ = PYRAMIDAL_RANGES[name]
        low_inclusive = True
    if high:
        return top
    return low if low_inclusive else low + 0.01 * (top - low)


def corner_grid() -> list[dict]:
    rows = []
    for dt_hi, it_hi, imp_hi, mu_hi, cone in itertools.product((0, 1), (0, 1), (0, 1), (0, 1),
                                                               ("pyramidal", "elliptic")):
        solver = dict(physics_timestep=_corner("physics_timestep", dt_hi, cone),
                      solver_iterations=int(_corner("solver_iterations", it_hi, cone)),
                      impratio=_corner("impratio", imp_hi, cone),
                      floor_friction=_corner("floor_friction", mu_hi, cone), cone=cone)
        for a, b, c, dd in itertools.product((0, 1), repeat=4):  # 2^(7-3), generators E=ABC, F=BCD, G=ACD
            e, f, g = a ^ b ^ c, b ^ c ^ dd, a ^ c ^ dd
            load = dict(payload_mass=_corner("payload_mass", a, cone),
                        payload_friction=_corner("payload_friction", b, cone),
                        castor_friction=_corner("castor_friction", c, cone),
                        wheel_stiction=_corner("wheel_stiction", dd, cone),
                        voltage_scale=_corner("voltage_scale", e, cone),
                        torque_scale=_corner("torque_scale", f, cone),
                        # slowest loop the 20 ms control step allows, or one loop per physics step
                        speed_loop_rate=(min(NUMERIC_FIELDS["speed_loop_rate"][1],
                                             1.0 / solver["physics_timestep"])
                                         if g else 1.0 / SCENE.control_dt))
            rows.append(dict(solver, **load))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("grid", choices=("issue", "fine", "corners"))
    parser.add_argument("--seconds", type=float, default=3.0, help="simulated time per run")
    parser.add_argument("--json", type=Path, help="also write every run's row here")
    args = parser.parse_args()
    grid = {"issue": issue_grid, "fine": fine_grid, "corners": corner_grid}[args.grid]()
    rows = []
    for changes in grid:
        row = run_one(changes, args.seconds)
        rows.append(row)
        if row["outcome"] != "clean":
            print(f"{row['outcome']:<18} {json.dumps(changes)}: {row['why']}", flush=True)
    counts = {k: sum(r["outcome"] == k for r in rows)
              for k in ("refused", "flagged", "unflagged blow-up", "clean")}
    print(f"\n{args.grid}: {len(rows)} runs of {args.seconds:g} s: "
          + ", ".join(f"{v} {k}" for k, v in counts.items()))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
