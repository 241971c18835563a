"""Physical conditions of a run, as one validated parameter set.

Every switch that makes the physics differ from the papers' ideal unicycle lives here:
wheel slip (floor friction), castor drag, the payload, motor saturation (battery voltage
and torque scale), the rate of the wheel-speed loop and the physics integration settings.
Scenario files give them in a ``[conditions]`` table; keywords take the same names.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

from formation_mj.maths import whole_multiple
from formation_mj.validation import check_choice, check_keys, check_number

# Field name -> (low, high, low_inclusive, high_inclusive, unit, meaning). One table so the
# validation, the error messages and the documentation cannot drift apart.
NUMERIC_FIELDS: dict[str, tuple[float, float, bool, bool, str, str]] = {
    "floor_friction": (0.0, 5.0, False, True, "-", "sliding friction floor-wheel (and floor-chassis); low values make wheels slip"),
    "castor_friction": (0.0, 5.0, True, True, "-", "sliding friction of the castor ball on the floor (drag)"),
    "wheel_stiction": (0.0, 5.0, True, True, "N·m", "static friction at each wheel (the slow start of seed 001 Fig. 5.1)"),
    "payload_mass": (0.0, 200.0, False, True, "kg", "mass of the carried box"),
    "payload_friction": (0.0, 5.0, False, True, "-", "sliding friction box-top plate"),
    "voltage_scale": (0.0, 2.0, False, True, "-", "battery voltage as a fraction of the robot's nominal battery voltage"),
    "torque_scale": (0.0, 2.0, False, True, "-", "motor stall torque as a fraction of the datasheet value (no-load speed kept)"),
    "speed_loop_rate": (1.0, 5000.0, True, True, "Hz", "rate of the discrete wheel-speed PI loop (seed 001 sec. 3.2.4)"),
    "physics_timestep": (1e-4, 0.02, True, True, "s", "MuJoCo integration step"),
    "solver_iterations": (1, 1000, True, True, "-", "maximum constraint-solver iterations per physics step"),
    "impratio": (1.0, 1000.0, True, True, "-", "friction-to-normal impedance ratio of elliptic cones (higher: less creep)"),
}
CONES = ("pyramidal", "elliptic")


@dataclass(frozen=True)
class Conditions:
    """Physical conditions. Defaults are the nominal setting (see benchmarks/physics_speed.py
    for the measurement that chose the physics timestep, cone and iterations)."""

    floor_friction: float = 1.0
    castor_friction: float = 0.05
    wheel_stiction: float = 0.0
    payload_mass: float = 3.0
    payload_friction: float = 0.8
    voltage_scale: float = 1.0
    torque_scale: float = 1.0
    speed_loop_rate: float = 100.0
    physics_timestep: float = 0.005
    solver_iterations: int = 20
    impratio: float = 10.0
    cone: str = "elliptic"

    def __post_init__(self):
        for name, (low, high, lo_inc, hi_inc, _, _) in NUMERIC_FIELDS.items():
            value = check_number(f"conditions.{name}", getattr(self, name), low, high, lo_inc, hi_inc)
            object.__setattr__(self, name, int(value) if name == "solver_iterations" else value)
        check_choice("conditions.cone", self.cone, CONES)
        whole_multiple("conditions.speed_loop_rate", self.speed_loop_period, self.physics_timestep,
                       "physics_timestep =", label=f"the speed-loop period 1/{self.speed_loop_rate:g} s")

    @property
    def speed_loop_period(self) -> float:
        """Seconds between two updates of the wheel-speed loop."""
        return 1.0 / self.speed_loop_rate

    @property
    def physics_steps_per_speed_loop(self) -> int:
        return int(round(self.speed_loop_period / self.physics_timestep))

    def replace(self, **changes: Any) -> "Conditions":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], field: str = "conditions") -> "Conditions":
        """Build from a TOML table or keyword dict; unknown keys raise `ConfigError`."""
        check_keys(field, dict(table), [f.name for f in dataclasses.fields(cls)])
        return cls(**dict(table))

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
