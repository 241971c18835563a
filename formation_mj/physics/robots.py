"""Robot types and their numbers.

Each robot type is a folder ``assets/<name>/`` with ``<name>.xml`` (the MJCF model) and a
README that gives every number's source. This module holds the numbers the code needs
(geometry, motor datasheet, limits); ``tests/test_robot_models.py`` checks that the MJCF
agrees with them. The scene builder writes the motor parameters from here into the model
(that is how ``Conditions.voltage_scale`` / ``torque_scale`` act), so the MJCF values only
matter when a model is viewed alone.

Units: metres, kilograms, seconds, radians, volts, newton-metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from formation_mj.errors import ConfigError
from formation_mj.resources import ASSETS_DIR


@dataclass(frozen=True)
class MotorSpec:
    """A geared DC motor seen at the wheel (output side of the gearbox).

    Attributes:
        voltage: nominal (battery) voltage V_nom [V] at which the two points below hold.
        stall_torque: output torque at zero speed and ``voltage`` [N·m].
        no_load_speed: output speed at zero torque and ``voltage`` [rad/s].
        gear: gear ratio (documentation; the model works on the output side).
        armature: reflected rotor inertia at the output, J_rotor·gear² [kg·m²].

    The quasi-static model (seed 001 (3.6), MuJoCo dcmotor note eq. 2) is
    τ = (K/R)(u − K ω) with K = V_nom/ω_0 [V·s/rad] and R = K·V_nom/τ_stall [Ω].
    """

    voltage: float
    stall_torque: float
    no_load_speed: float
    gear: float
    armature: float

    @property
    def motor_constant(self) -> float:
        """K = V_nom / ω_0 [V·s/rad = N·m/A]."""
        return self.voltage / self.no_load_speed

    @property
    def resistance(self) -> float:
        """R = K·V_nom / τ_stall [Ω]."""
        return self.motor_constant * self.voltage / self.stall_torque

    def torque(self, voltage: float, speed: float, torque_scale: float = 1.0) -> float:
        """Output torque [N·m] at terminal ``voltage`` [V] and output ``speed`` [rad/s]."""
        k, r = self.motor_constant, self.resistance / torque_scale
        return k / r * (voltage - k * speed)

    def electrical_power(self, voltage, speed, torque_scale=1.0):
        """Electrical power P = V·I [W] drawn at terminal ``voltage`` V [V] and output
        ``speed`` ω [rad/s], I = (V − K ω)/R' the armature current of the quasi-static model
        above, R' = R / ``torque_scale`` [Ω] (how `Conditions.torque_scale` acts). Negative
        where the motor brakes and feeds power back. Element-wise over arrays (``torque_scale``
        broadcast against them)."""
        k = self.motor_constant
        r = self.resistance / torque_scale
        return voltage * (voltage - k * speed) / r


@dataclass(frozen=True)
class SpeedLoopGains:
    """Wheel-speed PID of seed 001 (3.10): G_C(s) = K_P + K_I/s + K_D·N·s/(s + N),
    acting on the wheel-speed error [rad/s] and giving volts, plus a back-EMF feed-forward
    K·ω_ref. K_P [V·s/rad], K_I [V/rad], K_D [V·s²/rad], N [1/s]."""

    kp: float
    ki: float
    kd: float = 0.0
    derivative_filter: float = 50.0

    def physics_gains(self, motor: MotorSpec, torque_scale: float = 1.0) -> tuple[float, float]:
        """The same PI as MuJoCo dcmotor controller gains ``(kp_t, kd_t)`` for
        ``Conditions.speed_loop = "physics"``.

        MuJoCo's controller (input "pos vel") commands the torque
        τ = kp_t (θ_ref − θ) + kd_t (ω_ref − ω) and drives the voltage v = (R/K) τ + K ω,
        clamped at the battery. With θ_ref = ∫ω_ref dt (the slewed position setpoint, see
        formation_mj.physics.mujoco_backend), θ_ref − θ = ∫e dt is the integral of the
        wheel-speed error e = ω_ref − ω. Seed 001 (3.10) with its back-EMF feed-forward gives
        u = K ω_ref + K_P e + K_I ∫e = K ω + (K + K_P) e + K_I ∫e, so the two voltage laws are
        the same when

            kd_t = (K/R)(K + K_P)  [N·m·s/rad],   kp_t = (K/R) K_I  [N·m/rad],

        with K [V·s/rad] and R [Ω] the motor's (R divided by ``torque_scale``, as the
        scene writes it): the continuous-time limit of the discrete loop with the same
        voltage-space gains. The filtered derivative term (K_D, N) has no counterpart
        (all robots here have K_D = 0); MuJoCo's own integral of the angle error is unused."""
        k = motor.motor_constant
        k_over_r = k / (motor.resistance / torque_scale)
        return k_over_r * self.ki, k_over_r * (k + self.kp)


@dataclass(frozen=True)
class RobotSpec:
    """One robot type.

    Attributes:
        name: registry name, also the asset folder.
        wheel_radius: r [m]. wheel_separation: distance between wheel contact points L [m].
        mass: total mass of the robot without payload [kg].
        motor: the wheel motors (both sides equal).
        v_max, omega_max: the advertised / paper limits of body speed [m/s] and yaw rate
            [rad/s]; controllers use them, the physics may allow less (see README).
        wheel_speed_limit: the firmware's clamp on the wheel-speed command [rad/s].
        payload_max: rated payload [kg]: the maker's figure (Burger 15 kg, Waffle Pi 30 kg,
            ROBOTIS e-manual) or, where the source gives none (s000_small, mtracker), an
            assumption stated in the robot's README. A scenario whose box is heavier than
            its carriers' sum gets a warning (formation_mj.pipeline.scenario).
        top_plate_height: height of the top of the top plate above the floor [m].
        top_plate_radius: half-size of the top plate's footprint [m].
        speed_loop: gains of the wheel-speed loop.
        body_radius: radius of a circle about the origin that contains every collision geom's
            footprint [m] (overlap checks, plots); tests/test_robot_models.py checks it.
        xml: its MJCF file; None: the package's ``assets/<name>/<name>.xml``. A robot from
            another package (`register_robot`) names its own, with the elements the backend
            looks for, named as in ``assets/burger/burger.xml``: the free joint ``root``, the
            hinges ``left_wheel``/``right_wheel`` with the motors ``left_wheel_motor``/
            ``right_wheel_motor``, the ``top_plate`` geom a box rests on, the camera site
            ``range_front`` (the camera's and the front range sensor's site) and castor geoms
            named ``caster…``.
    """

    name: str
    wheel_radius: float
    wheel_separation: float
    mass: float
    motor: MotorSpec
    v_max: float
    omega_max: float
    wheel_speed_limit: float
    payload_max: float
    top_plate_height: float
    top_plate_radius: float
    speed_loop: SpeedLoopGains
    body_radius: float
    description: str = ""
    xml: Path | None = None

    @property
    def xml_path(self) -> Path:
        return Path(self.xml) if self.xml is not None else ASSETS_DIR / self.name / f"{self.name}.xml"

    @property
    def motor_speed_limit(self) -> float:
        """Body speed the motors allow with no load at nominal voltage, r·ω_0 [m/s]."""
        return self.wheel_radius * self.motor.no_load_speed

    def wheel_speeds(self, v, omega):
        """(ω_left, ω_right) [rad/s] from (v, ω), seed 001 (3.2) / seed 000 (1)."""
        half = self.wheel_separation / 2.0
        return (v - omega * half) / self.wheel_radius, (v + omega * half) / self.wheel_radius

    def body_velocity(self, w_left, w_right):
        """(v, ω) from wheel speeds, seed 000 (1): v = r(ω_r+ω_l)/2, ω = r(ω_r−ω_l)/L."""
        r = self.wheel_radius
        return r * (w_right + w_left) / 2.0, r * (w_right - w_left) / self.wheel_separation


RPM = 2.0 * 3.141592653589793 / 60.0

ROBOTS: dict[str, RobotSpec] = {
    spec.name: spec
    for spec in (
        RobotSpec(
            name="burger",
            description="TurtleBot3 Burger (ROBOTIS): two XL430-W250 wheels, one rear castor",
            wheel_radius=0.033,
            wheel_separation=0.160,
            mass=1.0,
            # XL430-W250-T e-manual: 1.4 N·m stall and 57 rpm no-load at 11.1 V; gear 258.5:1.
            motor=MotorSpec(voltage=11.1, stall_torque=1.4, no_load_speed=57 * RPM, gear=258.5,
                            armature=0.0067),
            v_max=0.22,
            omega_max=2.84,
            wheel_speed_limit=0.22 / 0.033,
            payload_max=15.0,
            top_plate_height=0.192,
            top_plate_radius=0.07,
            speed_loop=SpeedLoopGains(kp=2.0, ki=20.0),
            body_radius=0.125,  # chassis corners at 0.124 m (ROBOTIS ROBOT_RADIUS is 0.105)
        ),
        RobotSpec(
            name="waffle_pi",
            description="TurtleBot3 Waffle Pi class: two XM430-W210 wheels, two rear castors",
            wheel_radius=0.033,
            wheel_separation=0.287,
            mass=1.8,
            # XM430-W210-T e-manual: 2.7 N·m stall (11.1 V ... 12 V: 3.0) and 70 rpm no-load at
            # 11.1 V (77 rpm at 12 V); gear 212.6:1.
            motor=MotorSpec(voltage=11.1, stall_torque=2.7, no_load_speed=70 * RPM, gear=212.6,
                            armature=0.0045),
            v_max=0.26,
            omega_max=1.82,
            wheel_speed_limit=0.26 / 0.033,
            payload_max=30.0,
            top_plate_height=0.141,
            top_plate_radius=0.13,
            speed_loop=SpeedLoopGains(kp=2.0, ki=20.0),
            body_radius=0.245,  # chassis corners at 0.244 m (ROBOTIS ROBOT_RADIUS is 0.220)
        ),
        RobotSpec(
            name="s000_small",
            description="small two-wheel robot of seed 000 Table 1 (R = 0.02 m, L = 0.09 m)",
            wheel_radius=0.02,
            wheel_separation=0.09,
            mass=0.3,
            # Seed 000 gives only the 52 rad/s wheel-speed limit; the motor is an assumed
            # 6 V micro gear motor whose no-load speed is 60 rad/s (untuned, see README).
            motor=MotorSpec(voltage=6.0, stall_torque=0.08, no_load_speed=60.0, gear=50.0,
                            armature=2.0e-5),
            v_max=0.52,
            omega_max=11.5,
            wheel_speed_limit=52.0,
            payload_max=0.5,
            top_plate_height=0.06,
            top_plate_radius=0.04,
            speed_loop=SpeedLoopGains(kp=0.1, ki=2.0),
            body_radius=0.07,
        ),
        RobotSpec(
            name="mtracker",
            description="MTracker of seed 003 (Poznan University of Technology)",
            wheel_radius=0.025,
            wheel_separation=0.145,
            mass=1.5,
            # Seed 003 gives geometry and the 16 rad/s safety limit only; the 12 V motor
            # (20 rad/s no-load, 1 N·m stall at the wheel) is an assumption (untuned).
            motor=MotorSpec(voltage=12.0, stall_torque=1.0, no_load_speed=20.0, gear=50.0,
                            armature=0.002),
            v_max=16.0 * 0.025,
            omega_max=2 * 16.0 * 0.025 / 0.145,
            wheel_speed_limit=16.0,
            payload_max=3.0,
            top_plate_height=0.09,
            top_plate_radius=0.07,
            speed_loop=SpeedLoopGains(kp=1.0, ki=10.0),
            body_radius=0.105,
        ),
    )
}


def register_robot(spec: RobotSpec) -> RobotSpec:
    """Add ``spec`` to `ROBOTS` under ``spec.name``, so that scenario files, the envs' ``robot``
    keyword and ``formation-mj list`` know it (CONTRIBUTING.md shows a worked example).
    `ConfigError` for a name already taken by another spec, or an MJCF file that does not
    exist."""
    if not isinstance(spec, RobotSpec):
        raise ConfigError("robot", f"expected a RobotSpec, got {type(spec).__name__}")
    if ROBOTS.get(spec.name, spec) != spec:
        raise ConfigError("robot.name", f"{spec.name!r} is already a registered robot type")
    if not spec.xml_path.is_file():
        raise ConfigError(f"robot.{spec.name}.xml", f"no MJCF file at {spec.xml_path}")
    ROBOTS[spec.name] = spec
    return spec


def get_robot(name: str, field: str = "robot") -> RobotSpec:
    """The `RobotSpec` registered under ``name``; `ConfigError` naming the choices if unknown."""
    try:
        return ROBOTS[name]
    except (KeyError, TypeError):
        raise ConfigError(field, f"unknown robot type {name!r}; allowed: {', '.join(ROBOTS)}") from None
