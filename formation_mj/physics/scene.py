"""Compose one MuJoCo model from robots, a payload, obstacles and a floor with `mujoco.MjSpec`.

Robot ``i`` is attached with the prefix ``robot_i/`` (``robot_0/left_wheel_motor`` …), the
payload is ``payload/box``, obstacles are ``obstacle_k``. Physical conditions are written into
the spec before compiling: floor, castor and payload friction, payload mass, the motors'
DC-motor parameters (voltage and torque scale), their wheel-speed controller when
``Conditions.speed_loop`` is "physics", and the solver settings.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import mujoco
import numpy as np

from formation_mj.physics.world import ARENA_HALF_SIZE, Obstacle, PayloadSpec, RobotPlacement
from formation_mj.maths import yaw_quat
from formation_mj.physics.conditions import Conditions
from formation_mj.errors import ConfigError
from formation_mj.physics.robots import ASSETS_DIR

FLOOR_XML = ASSETS_DIR / "arenas" / "floor.xml"
PAYLOAD_XML = ASSETS_DIR / "payloads" / "box.xml"
# Gap between a plate's top and the box's bottom at the start: the box settles onto the
# plates within a few steps instead of starting in penetration.
PAYLOAD_DROP_GAP = 0.0005
PAYLOAD_PREFIX = "payload/"
PAYLOAD_BODY = "payload/box"
# dcmotor input signature with the speed loop in the physics: position and velocity
# setpoints of the on-board controller, and the raw terminal voltage (mjtCtrlInput flags).
PHYSICS_LOOP_INPUTS = int(mujoco.mjtCtrlInput.mjINPUT_POS | mujoco.mjtCtrlInput.mjINPUT_VEL
                          | mujoco.mjtCtrlInput.mjINPUT_VOLTAGE)


def robot_prefix(i: int) -> str:
    return f"robot_{i}/"


@dataclass(frozen=True)
class Scene:
    """A compiled scene and what was put in it."""

    model: mujoco.MjModel
    spec: mujoco.MjSpec
    placements: tuple[RobotPlacement, ...]
    payload: PayloadSpec | None
    payload_start_height: float | None


def _set_options(spec: mujoco.MjSpec, conditions: Conditions) -> None:
    opt = spec.option
    opt.timestep = conditions.physics_timestep
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.cone = (mujoco.mjtCone.mjCONE_ELLIPTIC if conditions.cone == "elliptic"
                else mujoco.mjtCone.mjCONE_PYRAMIDAL)
    opt.iterations = conditions.solver_iterations
    # impratio > 1 stiffens friction against normal force in elliptic cones: a box at rest on
    # four Burgers creeps 26 µm in 10 s with 10 instead of 230 µm with 1 (tests/test_physics.py).
    opt.impratio = conditions.impratio
    # MuJoCo's "auto" picks a dense Jacobian below 60 dofs (five Burgers and the box: 46), but
    # each contact row touches only two bodies: sparse made mj_step 1.85x faster with robots
    # moving at random (benchmarks/env_speed.py), results equal to round-off.
    opt.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE


def _robot_spec(placement: RobotPlacement, conditions: Conditions) -> mujoco.MjSpec:
    """Load one robot's MJCF and write the run's motor and castor parameters into it."""
    robot = placement.spec
    child = mujoco.MjSpec.from_file(str(robot.xml_path))
    motor = robot.motor
    battery = motor.voltage * conditions.voltage_scale
    nominal = [motor.voltage, motor.stall_torque * conditions.torque_scale, motor.no_load_speed]
    for actuator in child.actuators:
        # nominal = (V_nom, τ_stall·scale, ω_0): K = V_nom/ω_0 unchanged, R = K·V_nom/τ_stall
        # divided by the torque scale.
        if conditions.speed_loop == "physics":
            # The wheel-speed PI inside the actuator: controls (θ_ref, ω_ref, u) = inputs
            # "pos vel voltage"; controller = (kp_t, ki = 0, kd_t, slewmax, Imax = 0, Vmax =
            # battery). The slew limit gives the position setpoint its own activation (the
            # ramp θ_ref = ∫ω_ref dt, rate written per control step by the backend; the 1 rad/s
            # here only makes MuJoCo allocate it). The battery clamps the controller's drive
            # voltage (Vmax); the raw voltage input, added after that clamp, is clipped by
            # the backend. See formation_mj.physics.mujoco_backend.
            kp_t, kd_t = robot.speed_loop.physics_gains(motor, conditions.torque_scale)
            actuator.set_to_dcmotor(motorconst=[0.0, 0.0], resistance=0.0, nominal=nominal,
                                    controller=[kp_t, 0.0, kd_t, 1.0, 0.0, battery],
                                    ctrlspec=PHYSICS_LOOP_INPUTS)
            actuator.ctrllimited = False  # one range would bind all three inputs
            actuator.ctrlrange = [0.0, 0.0]
        else:
            # The discrete loop drives the terminal voltage; the battery clamps it (ctrlrange).
            actuator.set_to_dcmotor(motorconst=[0.0, 0.0], resistance=0.0, nominal=nominal)
            actuator.ctrlrange = [-battery, battery]
            actuator.ctrllimited = True
    for joint in child.joints:
        if joint.type == mujoco.mjtJoint.mjJNT_HINGE:
            joint.armature = motor.armature
            joint.frictionloss = conditions.wheel_stiction  # static (Coulomb) friction [N·m]
    for geom in child.geoms:
        if geom.name.startswith("caster"):
            if geom.contype or geom.conaffinity:
                geom.friction = [conditions.castor_friction, geom.friction[1], geom.friction[2]]
    for key in list(child.keys):
        child.delete(key)  # a robot's keyframe does not fit the composed model
    return child


def _add_payload(spec: mujoco.MjSpec, payload: PayloadSpec, placements: Sequence[RobotPlacement],
                 conditions: Conditions) -> float:
    carriers = payload.carriers or tuple(range(len(placements)))
    for c in carriers:
        if not 0 <= c < len(placements):
            raise ConfigError("payload.carriers", f"robot index {c} does not exist (0..{len(placements) - 1})")
    if any(s <= 0 for s in payload.size):
        raise ConfigError("payload.size", f"all sizes must be > 0, got {list(payload.size)}")
    xy = np.mean([[placements[c].x, placements[c].y] for c in carriers], axis=0)
    plate_top = max(placements[c].spec.top_plate_height for c in carriers)
    half = np.asarray(payload.size, dtype=float) / 2.0
    height = plate_top + half[2] + PAYLOAD_DROP_GAP
    box = mujoco.MjSpec.from_file(str(PAYLOAD_XML))
    geom = box.geom("box")
    geom.size = half
    geom.mass = conditions.payload_mass
    geom.friction = [conditions.payload_friction, geom.friction[1], geom.friction[2]]
    frame = spec.worldbody.add_frame(pos=[xy[0], xy[1], height])
    spec.attach(box, prefix=PAYLOAD_PREFIX, frame=frame)
    for c in carriers:
        sensor = spec.add_sensor(name=f"payload_contact_{c}", type=mujoco.mjtSensor.mjSENS_CONTACT)
        sensor.objtype = mujoco.mjtObj.mjOBJ_BODY
        sensor.objname = PAYLOAD_BODY
        sensor.reftype = mujoco.mjtObj.mjOBJ_BODY
        sensor.refname = f"{robot_prefix(c)}top_plate"
        sensor.intprm = [3, 3, 1]  # data = found|force, reduce = netforce, one slot
    return float(height)


def _add_obstacle(spec: mujoco.MjSpec, k: int, obstacle: Obstacle) -> None:
    kinds = {"box": (mujoco.mjtGeom.mjGEOM_BOX, 3), "wall": (mujoco.mjtGeom.mjGEOM_BOX, 3),
             "cylinder": (mujoco.mjtGeom.mjGEOM_CYLINDER, 2)}
    if obstacle.kind not in kinds:
        raise ConfigError(f"obstacles[{k}].kind", f"unknown kind {obstacle.kind!r}; allowed: {', '.join(kinds)}")
    gtype, nsize = kinds[obstacle.kind]
    size = list(obstacle.size)
    if len(size) != nsize or any(s <= 0 for s in size):
        raise ConfigError(f"obstacles[{k}].size", f"{obstacle.kind} needs {nsize} positive half sizes, got {size}")
    half_height = size[-1]
    spec.worldbody.add_geom(name=f"obstacle_{k}", type=gtype, size=size + [0] * (3 - nsize),
                            pos=[obstacle.x, obstacle.y, half_height], quat=yaw_quat(obstacle.yaw),
                            rgba=[0.7, 0.3, 0.3, 1])


RANGE_SITES = ("range_front", "range_left", "range_right")


def _add_range_sensors(spec: mujoco.MjSpec, n_robots: int, max_range: float) -> None:
    """A rangefinder on each robot's range_front|left|right site (it measures along +z)."""
    for i in range(n_robots):
        for site in RANGE_SITES:
            sensor = spec.add_sensor(name=f"{robot_prefix(i)}{site}", type=mujoco.mjtSensor.mjSENS_RANGEFINDER)
            sensor.objtype = mujoco.mjtObj.mjOBJ_SITE
            sensor.objname = f"{robot_prefix(i)}{site}"
            sensor.intprm = [1, 0, 0]  # data = distance
            sensor.cutoff = max_range


def build_scene(placements: Sequence[RobotPlacement], conditions: Conditions | None = None,
                payload: PayloadSpec | None = None, obstacles: Sequence[Obstacle] = (),
                range_sensors: bool = False, max_range: float = 0.8) -> Scene:
    """Compose and compile the scene. Robots stand on the floor at their (x, y, θ).
    ``range_sensors`` adds the rangefinders (ray casts every physics step: only on demand)."""
    conditions = conditions or Conditions()
    if not placements:
        raise ConfigError("robots", "at least one robot is needed")
    spec = mujoco.MjSpec.from_file(str(FLOOR_XML))
    _set_options(spec, conditions)
    floor = spec.geom("floor")
    floor.friction = [conditions.floor_friction, floor.friction[1], floor.friction[2]]
    floor.size = [ARENA_HALF_SIZE, ARENA_HALF_SIZE, floor.size[2]]  # drawn size; collides as infinite
    for i, placement in enumerate(placements):
        frame = spec.worldbody.add_frame(pos=[placement.x, placement.y, 0.0], quat=yaw_quat(placement.theta))
        spec.attach(_robot_spec(placement, conditions), prefix=robot_prefix(i), frame=frame)
    start_height = _add_payload(spec, payload, placements, conditions) if payload is not None else None
    for k, obstacle in enumerate(obstacles):
        _add_obstacle(spec, k, obstacle)
    if range_sensors:
        _add_range_sensors(spec, len(placements), max_range)
    model = spec.compile()
    return Scene(model=model, spec=spec, placements=tuple(placements), payload=payload,
                 payload_start_height=start_height)
