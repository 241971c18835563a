"""Run a baseline: seed 000's saturated tracking controller carrying the box in transport_v0
on the slippery floor, and the same law on a shipped scenario file on both backends.

    .venv/bin/python examples/run_baseline.py

FORMATION_MJ_EXAMPLE_STEPS (default 300, a full episode) caps the episode's steps and the
scenario's duration in seconds (the tests set 20).
"""

import dataclasses
import os

from formation_mj.pipeline import runner
from formation_mj.pipeline.scenario import load_scenario
from formation_mj.rl import evaluation

steps = int(os.environ.get("FORMATION_MJ_EXAMPLE_STEPS", "300"))

# 1. the controller as a policy in the environment
result = evaluation.evaluate("s000_saturated_tracking", "transport", episodes=1, seed=0,
                             env_kwargs={"preset": "slippery"}, max_steps=steps)
print(f"transport_v0, slippery: return {result['mean_return']:.1f}, "
      f"RMS place error {result['mean_rms_error']:.3f} m over {result['per_episode'][0]['length']} steps")

# 2. the same law on a paper's experiment, on the ideal unicycle (kinematic) and on MuJoCo
scenario = load_scenario("s000_ex2_pentagon")  # a shipped scenario, by name
scenario = dataclasses.replace(scenario, duration=float(min(steps, scenario.duration)))
for backend in ("kinematic", "mujoco"):
    run = runner.run(scenario, backend=backend, progress=False, verbose=False)
    print(f"s000_ex2_pentagon on {backend}: {run.metrics['simulated_time']:.0f} s simulated, "
          f"RMS place error {run.metrics['rms_error']:.3f} m, collisions {len(run.metrics['collisions'])}")
