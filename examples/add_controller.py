"""Add a controller: a proportional point-tracking law (not from a paper) as a `Controller`,
registered under a name, then run from a scenario table on both backends like the papers'
controllers.

    .venv/bin/python examples/add_controller.py

FORMATION_MJ_EXAMPLE_STEPS (default 60) is the run's duration in seconds (the tests set 10).
A controller that should ship goes into formation_mj/control/controllers/ with a docstring
citing its equations; CONTRIBUTING.md ("Adding a controller") lists the steps, and
docs/extending.md adds a robot, a controller and a scenario from outside the package.
"""

import os
from dataclasses import dataclass

import numpy as np

from formation_mj.control.controllers import register_controller
from formation_mj.control.controllers.base import Controller, ControllerParams, ControlOutput, param
from formation_mj.pipeline import runner
from formation_mj.pipeline.scenario import scenario_from_dict

duration = float(os.environ.get("FORMATION_MJ_EXAMPLE_STEPS", "60"))


@dataclass(frozen=True, kw_only=True)
class GoToReferenceParams(ControllerParams):
    k_v: float = param(0.5, "1/s", "gain on the distance ahead")
    k_omega: float = param(2.0, "1/s", "gain on the bearing error")


@register_controller  # now scenario files can name it
class GoToReference(Controller):
    """v = k_v · distance ahead, ω = k_ω · bearing error, towards the reference's point."""

    name = "example_go_to_reference"
    equations = "v = k_v e_x, ω = k_ω atan2(e_y, e_x)"
    params_type = GoToReferenceParams
    p: GoToReferenceParams

    @classmethod
    def build(cls, table, params, reference, formation, robots, field):
        controller = cls()
        controller.set_params(params)
        controller.reference, controller.v_max = reference, robots[0].v_max
        return controller

    def reset(self, n_robots, dt, observation):
        self.n = n_robots

    def compute(self, observation):
        target = np.tile(self.reference.position(observation.t), (self.n, 1))
        x, y, theta = observation.poses.T
        dx, dy = target[:, 0] - x, target[:, 1] - y
        ahead = np.cos(theta) * dx + np.sin(theta) * dy
        left = -np.sin(theta) * dx + np.cos(theta) * dy
        v = np.clip(self.p.k_v * ahead, -self.v_max, self.v_max)
        cmd = np.stack([v, self.p.k_omega * np.arctan2(left, ahead)], axis=1)
        return ControlOutput(cmd=cmd, target=target)


scenario = scenario_from_dict({
    "name": "example_controller", "duration": duration, "control_dt": 0.05,
    "robots": [{"type": "burger", "pose": [2.0, 0.0, 1.5708]}],
    "reference": {"kind": "circle", "radius": 2.0, "period": 200.0},
    "controller": {"name": GoToReference.name, "k_v": 0.8},
})
for backend in ("kinematic", "mujoco"):
    run = runner.run(scenario, backend=backend, progress=False, verbose=False)
    print(f"{GoToReference.name} on {backend}: RMS error {run.metrics['rms_error']:.3f} m "
          f"over the last half of {run.metrics['simulated_time']:.0f} s")
