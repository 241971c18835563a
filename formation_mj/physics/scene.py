"""Compose one MuJoCo model from robots, a payload, obstacles and a floor with `mujoco.MjSpec`.

Robot ``i`` is attached with the prefix ``robot_i/`` (``robot_0/left_wheel_motor`` …), the
payload is ``payload/box``, obstacles are ``obstacle_k`` (a non-convex polygon: its convex
pieces ``obstacle_k_piece_p``, mesh prisms). Every obstacle geom is of the default class
``obstacle``, in geom group `OBSTACLE_GROUP` and no other geom is, so that ray casts
(`mujoco.mj_ray` with a group mask) can see obstacles alone. Physical conditions are written into
the spec before compiling: floor, castor and payload friction, payload mass, the motors'
DC-motor parameters (voltage and torque scale), their wheel-speed controller when
``Conditions.speed_loop`` is "physics", and the solver settings.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from formation_mj.errors import ConfigError
from formation_mj.maths import yaw_quat
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.polygons import check_polygon, convex_pieces
from formation_mj.physics.robots import ASSETS_DIR
from formation_mj.physics.world import ARENA_HALF_SIZE, Obstacle, PayloadSpec, RobotPlacement, check_obstacle

FLOOR_XML = ASSETS_DIR / "arenas" / "floor.xml"
PAYLOAD_XML = ASSETS_DIR / "payloads" / "box.xml"
# Gap between a plate's top and the box's bottom at the start: the box settles onto the
# plates within a few steps instead of starting in penetration.
PAYLOAD_DROP_GAP = 0.0005
PAYLOAD_PREFIX = "payload/"
PAYLOAD_BODY = "payload/box"
# Geom group of the obstacles (and of nothing else): the floor and the payload are in group
# 0, the robots' visuals in 2 and their collision geoms in 3 (the robots' default classes,
# assets/<robot>/<robot>.xml). Group 1 is drawn by default, so obstacles show in renders.
OBSTACLE_GROUP = 1
OBSTACLE_CLASS = "obstacle"
OBSTACLE_RGBA = [0.7, 0.3, 0.3, 1.0]
# The mask that makes a ray cast see obstacle geoms only (mj_ray's geomgroup).
OBSTACLE_RAY_GROUPS = np.array([int(g == OBSTACLE_GROUP) for g in range(mujoco.mjNGROUP)], dtype=np.uint8)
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
    # names of the geoms of each obstacle, in the order of the obstacles given
    obstacle_geoms: tuple[tuple[str, ...], ...] = ()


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
            raise ConfigError("payload.carriers",
                              f"robot index {c} does not exist (0..{len(placements) - 1})")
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


def obstacle_geom_names(k: int, obstacle: Obstacle) -> tuple[str, ...]:
    """The geom names `build_scene` gives obstacle ``k``: ``obstacle_k``, or for a polygon
    that is not convex its convex pieces ``obstacle_k_piece_0``, ``_1``, ..."""
    if obstacle.kind == "polygon":
        pieces = convex_pieces(_local_polygon(obstacle))
        if len(pieces) > 1:
            return tuple(f"obstacle_{k}_piece_{p}" for p in range(len(pieces)))
    return (f"obstacle_{k}",)


def _local_polygon(obstacle: Obstacle) -> np.ndarray:
    """A polygon obstacle's vertices [n, 2] in its own frame, counter-clockwise."""
    return check_polygon("vertices", obstacle.vertices)


def _add_obstacle(spec: mujoco.MjSpec, default, k: int, obstacle: Obstacle) -> tuple[str, ...]:
    """Obstacle ``k`` as geoms of the ``obstacle`` class, standing on the floor; returns
    their names. A polygon is a mesh prism per convex piece (MuJoCo collides with a mesh's
    convex hull, so a non-convex prism must be split), vertices in the obstacle's frame."""
    check_obstacle(f"obstacles[{k}]", obstacle)
    kinds = {"box": mujoco.mjtGeom.mjGEOM_BOX, "wall": mujoco.mjtGeom.mjGEOM_BOX,
             "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER}
    half_height = obstacle.half_height
    pose = dict(pos=[obstacle.x, obstacle.y, half_height], quat=yaw_quat(obstacle.yaw))
    if obstacle.kind != "polygon":
        size = list(obstacle.size)
        spec.worldbody.add_geom(default, name=f"obstacle_{k}", type=kinds[obstacle.kind],
                                size=size + [0] * (3 - len(size)), **pose)
        return (f"obstacle_{k}",)
    names = obstacle_geom_names(k, obstacle)
    for name, piece in zip(names, convex_pieces(_local_polygon(obstacle))):
        n = len(piece)
        prism = np.concatenate([np.column_stack([piece, np.full(n, -half_height)]),
                                np.column_stack([piece, np.full(n, half_height)])])
        # no faces given: MuJoCo makes the mesh the convex hull of its vertices, which for a
        # convex piece is exactly the prism
        spec.add_mesh(name=name, uservert=prism.ravel().tolist())
        spec.worldbody.add_geom(default, name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name,
                                **pose)
    return names


RANGE_SITES = ("range_front", "range_left", "range_right")


def _add_range_sensors(spec: mujoco.MjSpec, n_robots: int, max_range: float) -> None:
    """A rangefinder on each robot's range_front|left|right site (it measures along +z)."""
    for i in range(n_robots):
        for site in RANGE_SITES:
            sensor = spec.add_sensor(name=f"{robot_prefix(i)}{site}",
                                     type=mujoco.mjtSensor.mjSENS_RANGEFINDER)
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
    default = spec.add_default(OBSTACLE_CLASS, spec.default)
    default.geom.group = OBSTACLE_GROUP
    default.geom.rgba = OBSTACLE_RGBA
    obstacle_geoms = tuple(_add_obstacle(spec, default, k, obstacle) for k, obstacle in enumerate(obstacles))
    if range_sensors:
        _add_range_sensors(spec, len(placements), max_range)
    model = spec.compile()
    return Scene(model=model, spec=spec, placements=tuple(placements), payload=payload,
                 payload_start_height=start_height, obstacle_geoms=obstacle_geoms)
