"""The physics: world description, the two simulator backends behind one interface, scene
composition, ray casting and rendering.

- `world`: robots at poses, payload, obstacles (dataclasses); `robots`: robot types;
  `conditions`: the physical conditions of a run.
- `simulator`: the `Simulator` interface; `mujoco_backend` (contact physics) and
  `kinematic_backend` (the papers' ideal unicycle) implement it; `make_simulator` picks one.
- `scene` composes the MuJoCo model, `raycast` the kinematic range sensors and camera
  queries, `polygons` the polygonal obstacles' geometry, `render` frames and videos, `monitor` the
  plausibility checks that catch a blown-up physics state.
"""

from __future__ import annotations

from collections.abc import Sequence

from formation_mj.physics.conditions import Conditions
from formation_mj.physics.simulator import BACKENDS, Simulator
from formation_mj.physics.world import Obstacle, PayloadSpec, RobotPlacement

__all__ = ["BACKENDS", "Conditions", "Obstacle", "PayloadSpec", "RobotPlacement", "Simulator",
           "make_simulator"]


def make_simulator(backend: str, placements: Sequence[RobotPlacement], control_dt: float,
                   conditions: Conditions | None = None, payload: PayloadSpec | None = None,
                   obstacles: Sequence[Obstacle] = (), seed: int = 0,
                   range_sensors: bool = False) -> Simulator:
    """Build the named backend (``kinematic`` or ``mujoco``) for the given robots.
    ``range_sensors`` adds MuJoCo rangefinders (the kinematic backend casts rays anyway)."""
    from formation_mj.validation import check_choice

    check_choice("backend", backend, BACKENDS)
    conditions = conditions or Conditions()
    if backend == "kinematic":
        from formation_mj.physics.kinematic_backend import KinematicSimulator

        return KinematicSimulator(placements, control_dt, conditions, payload=payload,
                                  obstacles=obstacles, seed=seed)
    from formation_mj.physics.mujoco_backend import MujocoSimulator

    return MujocoSimulator(placements, control_dt, conditions, payload=payload,
                           obstacles=obstacles, seed=seed, range_sensors=range_sensors)
