"""Physical conditions of a run, as one validated parameter set.

Every switch that makes the physics differ from the papers' ideal unicycle lives here:
wheel slip (floor friction), castor drag, the payload, motor saturation (battery voltage
and torque scale), where the wheel-speed loop runs (``speed_loop``: inside MuJoCo's motor
actuator, continuous, or seed 001's discrete loop in Python at ``speed_loop_rate``) and the
physics integration settings.
Scenario files give them in a ``[conditions]`` table; keywords take the same names.

The solver settings are limited to what gives valid physics. A sweep of the five-Burger
transport scene (3 s runs) over 2,520 combinations of solver iterations (2-100), timestep
(1-20 ms), cone, floor friction (0.05-5) and impratio (1-1000), and probes of the other
frictions and the payload mass, found robots at up to 10^13 m/s, sunk 5 cm into the floor
or their box thrown a metre up whenever one of these held, and none of it otherwise
(``benchmarks/conditions_sweep.py`` runs the issue's grid and the corners of the ranges
below):

- fewer than 20 solver iterations (at 15, a pyramidal cone on ice still blew up);
- ``impratio`` above 100 (elliptic cones; 300 blew up at 20 iterations);
- a physics step above 10 ms: MuJoCo then raises every contact's time constant (0.02 s)
  to 2 × timestep (its ``refsafe``), softer than modelled — five Burgers at rest under a
  200 kg box sink 17.8 mm at 20 ms against 4.4 mm at 5 or 10 ms (and with ``refsafe`` off
  the 20 ms step throws them 10 m up);
- with ``cone = "pyramidal"``, whose edges carry the normal force as well as the friction:
  a friction coefficient (floor, castor or payload) above 1 — the contact softens with μ²:
  at μ = 5 the robots sank 48 mm into the floor under a 3 kg box, at μ = 1.5 11 mm under
  200 kg (8 mm at μ = 1, as with the elliptic cone) — or below 0.05 — the pyramid
  degenerates: a frictionless castor (μ = 0) sent robots off at 100-1000 m/s, a box with
  μ = 0.001 on the plates pushed them into the floor —, or ``impratio`` above 3 (at 10,
  robots on a μ = 0.1 floor reached 0.7 m/s at the 10 ms step). The elliptic cone (the
  default) showed none of this anywhere in its ranges.

What still goes wrong inside these ranges is caught while running by the plausibility
monitor (`formation_mj.physics.monitor`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from formation_mj.errors import ConfigError
from formation_mj.maths import whole_multiple
from formation_mj.validation import check_choice, check_keys, check_number

# Field name -> (low, high, low_inclusive, high_inclusive, unit, meaning). One table so the
# validation, the error messages and the documentation cannot drift apart.
NUMERIC_FIELDS: dict[str, tuple[float, float, bool, bool, str, str]] = {
    "floor_friction": (0.0, 5.0, False, True, "-",
                       "sliding friction floor-wheel (and floor-chassis); low values make wheels slip"),
    "castor_friction": (0.0, 5.0, True, True, "-", "sliding friction of the castor ball on the floor (drag)"),
    "wheel_stiction": (0.0, 5.0, True, True, "N·m",
                       "static friction at each wheel (the slow start of seed 001 Fig. 5.1)"),
    "payload_mass": (0.0, 200.0, False, True, "kg", "mass of the carried box"),
    "payload_friction": (0.0, 5.0, False, True, "-", "sliding friction box-top plate"),
    "voltage_scale": (0.0, 2.0, False, True, "-",
                      "battery voltage as a fraction of the robot's nominal battery voltage"),
    "torque_scale": (0.0, 2.0, False, True, "-",
                     "motor stall torque as a fraction of the datasheet value (no-load speed kept)"),
    "speed_loop_rate": (1.0, 5000.0, True, True, "Hz",
                        "rate of the discrete wheel-speed PI loop (seed 001 sec. 3.2.4; "
                        "speed_loop = 'discrete' only)"),
    "physics_timestep": (1e-4, 0.01, True, True, "s",
                         "MuJoCo integration step (above 10 ms MuJoCo softens the contacts)"),
    "solver_iterations": (20, 1000, True, True, "-",
                          "maximum constraint-solver iterations per physics step (fewer blew up)"),
    "impratio": (1.0, 100.0, True, True, "-",
                 "friction-to-normal impedance ratio of the friction cones (higher: less creep)"),
}
CONES = ("pyramidal", "elliptic")
# Where the wheel-speed PI of seed 001 (3.10) runs: "physics" — inside MuJoCo's dcmotor
# actuator, evaluated every physics step, one mj_step call per control step (the default);
# "discrete" — in Python at speed_loop_rate with zero-order hold, seed 001 sec. 3.2.4 (for
# fidelity studies of the sampled loop). See formation_mj/physics/mujoco_backend.py.
SPEED_LOOPS = ("physics", "discrete")
# Narrower ranges with cone = "pyramidal": field -> (low, high, why), see the module docstring.
_PYRAMID_FRICTION = "outside it the friction pyramid softens or degenerates and robots sink or are flung off"
PYRAMIDAL_RANGES: dict[str, tuple[float, float, str]] = {
    "floor_friction": (0.05, 1.0, _PYRAMID_FRICTION),
    "castor_friction": (0.05, 1.0, _PYRAMID_FRICTION),
    "payload_friction": (0.05, 1.0, _PYRAMID_FRICTION),
    "impratio": (1.0, 3.0, "a stiffer friction pyramid flung robots off a slippery floor"),
}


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
    speed_loop: str = "physics"

    def __post_init__(self):
        for name, (low, high, lo_inc, hi_inc, _, _) in NUMERIC_FIELDS.items():
            value = check_number(f"conditions.{name}", getattr(self, name), low, high, lo_inc, hi_inc)
            if name == "solver_iterations" and value != int(value):  # 20.5 must not become 20
                raise ConfigError(f"conditions.{name}",
                                  f"expected a whole number of iterations, got {value:g}")
            object.__setattr__(self, name, int(value) if name == "solver_iterations" else value)
        check_choice("conditions.cone", self.cone, CONES)
        check_choice("conditions.speed_loop", self.speed_loop, SPEED_LOOPS)
        if self.cone == "pyramidal":
            for name, (low, high, why) in PYRAMIDAL_RANGES.items():
                value = getattr(self, name)
                if not low <= value <= high:
                    wide_low, wide_high, low_inclusive, _, _, _ = NUMERIC_FIELDS[name]
                    wide = f"{'[' if low_inclusive else '('}{wide_low:g}, {wide_high:g}]"
                    raise ConfigError(f"conditions.{name}",
                                      f"{value:g} is outside the allowed range [{low:g}, {high:g}] with "
                                      f"cone = 'pyramidal' ({why}); cone = 'elliptic' allows {wide}")
        whole_multiple("conditions.speed_loop_rate", self.speed_loop_period, self.physics_timestep,
                       "physics_timestep =", label=f"the speed-loop period 1/{self.speed_loop_rate:g} s")

    @property
    def speed_loop_period(self) -> float:
        """Seconds between two updates of the wheel-speed loop."""
        return 1.0 / self.speed_loop_rate

    @property
    def physics_steps_per_speed_loop(self) -> int:
        return int(round(self.speed_loop_period / self.physics_timestep))

    def replace(self, **changes: Any) -> Conditions:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], field: str = "conditions") -> Conditions:
        """Build from a TOML table or keyword dict; unknown keys raise `ConfigError`."""
        check_keys(field, dict(table), [f.name for f in dataclasses.fields(cls)])
        return cls(**dict(table))

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
