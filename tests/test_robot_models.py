"""The robot models in assets/<robot>/: they compile, follow the Menagerie conventions (all
elements named, required names present, no <option> in the robot file), agree with the numbers
of formation_mj/robots.py, stand and drive on the floor without MuJoCo warnings, and compose
through formation_mj.physics.scene.build_scene.

Real MuJoCo, no mocks. Tolerance for "agrees with robots.py": 1e-6 (absolute, SI units).
"""

from __future__ import annotations

import re

import mujoco
import numpy as np
import pytest

from formation_mj.physics.conditions import Conditions
from formation_mj.physics.robots import ASSETS_DIR, ROBOTS, RobotSpec
from formation_mj.physics.scene import build_scene, robot_prefix
from formation_mj.physics.world import RobotPlacement

TOL = 1e-6
NON_ROBOT_FOLDERS = {"arenas", "params", "payloads", "policies"}
ROBOT_NAMES = sorted(ROBOTS)
REQUIRED = {
    mujoco.mjtObj.mjOBJ_JOINT: ["root", "left_wheel", "right_wheel"],
    mujoco.mjtObj.mjOBJ_ACTUATOR: ["left_wheel_motor", "right_wheel_motor"],
    mujoco.mjtObj.mjOBJ_BODY: ["top_plate"],
    mujoco.mjtObj.mjOBJ_GEOM: ["top_plate", "left_wheel", "right_wheel"],
    mujoco.mjtObj.mjOBJ_SITE: ["top_plate", "range_front", "range_left", "range_right"],
    mujoco.mjtObj.mjOBJ_CAMERA: ["camera"],
    mujoco.mjtObj.mjOBJ_KEY: ["home"],
}
NAMED_TYPES = {
    mujoco.mjtObj.mjOBJ_BODY: "nbody",
    mujoco.mjtObj.mjOBJ_GEOM: "ngeom",
    mujoco.mjtObj.mjOBJ_JOINT: "njnt",
    mujoco.mjtObj.mjOBJ_SITE: "nsite",
    mujoco.mjtObj.mjOBJ_ACTUATOR: "nu",
    mujoco.mjtObj.mjOBJ_SENSOR: "nsensor",
    mujoco.mjtObj.mjOBJ_CAMERA: "ncam",
    mujoco.mjtObj.mjOBJ_KEY: "nkey",
}
MAX_TILT_DEG = 10.0
STEP_SECONDS = 2.0


# --- helpers ------------------------------------------------------------------------------
def robot_model(name: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(ROBOTS[name].xml_path))


def scene_path(name: str):
    return ASSETS_DIR / name / "scene.xml"


def scene_model(name: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(scene_path(name)))


def at_home(model: mujoco.MjModel) -> mujoco.MjData:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    return data


def wheel_body(model: mujoco.MjModel, side: str) -> int:
    return int(model.joint(f"{side}_wheel").bodyid[0])


def base_body(model: mujoco.MjModel, prefix: str = "") -> int:
    return int(model.joint(f"{prefix}root").bodyid[0])


def castor_geoms(model: mujoco.MjModel, prefix: str = "") -> list[int]:
    """Colliding geoms whose (unprefixed) name starts with 'caster'."""
    found = []
    for g in range(model.ngeom):
        name = model.geom(g).name
        if name.startswith(prefix) and name[len(prefix):].startswith("caster"):
            if model.geom_contype[g] or model.geom_conaffinity[g]:
                found.append(g)
    return found


def tilt_deg(data: mujoco.MjData, body: int) -> float:
    z_axis = data.xmat[body].reshape(3, 3)[:, 2]
    return float(np.degrees(np.arccos(np.clip(z_axis[2], -1.0, 1.0))))


@pytest.fixture(params=ROBOT_NAMES)
def robot(request) -> RobotSpec:
    return ROBOTS[request.param]


# --- the folders --------------------------------------------------------------------------
def test_every_robot_folder_is_registered_and_complete():
    folders = {p.name for p in ASSETS_DIR.iterdir() if p.is_dir()} - NON_ROBOT_FOLDERS
    assert folders == set(ROBOTS), "assets/ robot folders and formation_mj.physics.robots.ROBOTS differ"
    for name in ROBOTS:
        for file in (f"{name}.xml", "scene.xml", "README.md"):
            assert (ASSETS_DIR / name / file).is_file(), f"assets/{name}/{file} is missing"
    assert (ASSETS_DIR / "README.md").is_file()


def xml_without_comments(path) -> str:
    # MuJoCo's parser accepts "--" inside comments (the viewer hints use it), a strict XML
    # parser does not: strip the comments and look at the elements as text.
    return re.sub(r"<!--.*?-->", "", path.read_text(), flags=re.S)


def test_robot_file_has_no_sensors_and_runs_carry_only_the_ones_they_read(robot):
    """Sensors are computed every physics step and lag qpos by one step after mj_step; the
    simulator reads qpos/qvel, so a robot file has none, and a composed run holds only the
    rangefinders and payload contact sensors the backend reads."""
    from formation_mj.physics.mujoco_backend import MujocoSimulator
    from formation_mj.physics.world import PayloadSpec

    assert robot_model(robot.name).nsensor == 0
    assert build_scene([RobotPlacement(robot)]).model.nsensor == 0
    carried = MujocoSimulator([RobotPlacement(robot, 0.0, 0.0), RobotPlacement(robot, 0.0, 0.5)], 0.02,
                              payload=PayloadSpec((0.3, 0.8, 0.05)), range_sensors=True)
    types = sorted(mujoco.mjtSensor(t).name for t in carried.model.sensor_type)
    assert types == ["mjSENS_CONTACT"] * 2 + ["mjSENS_RANGEFINDER"] * 6


def test_robot_file_has_no_option_and_scene_includes_floor(robot):
    text = xml_without_comments(robot.xml_path)
    assert re.search(rf'<mujoco\s+model="{re.escape(robot.name)}"', text)
    assert "<option" not in text, "physics options belong in assets/arenas/floor.xml"
    includes = re.findall(r'<include\s+file="([^"]+)"', xml_without_comments(scene_path(robot.name)))
    assert includes == ["../arenas/floor.xml", f"{robot.name}.xml"]


# --- compiling and naming -----------------------------------------------------------------
def test_compiles_alone_and_in_scene(robot):
    alone = robot_model(robot.name)
    scene = scene_model(robot.name)
    assert alone.nu == 2 and scene.nu == 2
    assert scene.ngeom > alone.ngeom  # the floor is there
    assert scene.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_every_element_is_named(robot):
    model = robot_model(robot.name)
    for objtype, count in NAMED_TYPES.items():
        first = 1 if objtype == mujoco.mjtObj.mjOBJ_BODY else 0  # body 0 is the world
        for i in range(first, getattr(model, count)):
            name = mujoco.mj_id2name(model, objtype, i)
            assert name, f"{robot.name}: unnamed {objtype.name} #{i}"


def test_required_names_exist(robot):
    model = robot_model(robot.name)
    for objtype, names in REQUIRED.items():
        for name in names:
            assert mujoco.mj_name2id(model, objtype, name) >= 0, f"{robot.name}: no {objtype.name} {name!r}"
    assert model.joint("root").type[0] == mujoco.mjtJoint.mjJNT_FREE
    for side in ("left", "right"):
        joint = model.joint(f"{side}_wheel")
        assert joint.type[0] == mujoco.mjtJoint.mjJNT_HINGE
        actuator = model.actuator(f"{side}_wheel_motor")
        assert actuator.trntype[0] == mujoco.mjtTrn.mjTRN_JOINT and actuator.trnid[0] == joint.id
        assert model.geom(f"{side}_wheel").bodyid[0] == joint.bodyid[0]
    assert castor_geoms(model), f"{robot.name}: no colliding geom named caster*"
    assert model.geom("top_plate").bodyid[0] == model.body("top_plate").id
    assert model.site("top_plate").bodyid[0] == model.body("top_plate").id


# --- agreement with robots.py ---------------------------------------------------------------
def test_wheels_agree_with_spec(robot):
    model = robot_model(robot.name)
    data = at_home(model)
    centres = {}
    for side in ("left", "right"):
        geom = model.geom(f"{side}_wheel")
        assert geom.type[0] == mujoco.mjtGeom.mjGEOM_SPHERE
        assert geom.contype[0] or geom.conaffinity[0]
        assert abs(geom.size[0] - robot.wheel_radius) < TOL
        centres[side] = data.xpos[wheel_body(model, side)].copy()
        assert abs(centres[side][2] - robot.wheel_radius) < TOL, "wheel must touch the floor at home"
        axis = data.xaxis[model.joint(f"{side}_wheel").id]
        assert np.allclose(axis, [0, 1, 0], atol=TOL), "wheel axis must be +y (positive = forward)"
    assert abs(np.linalg.norm(centres["left"] - centres["right"]) - robot.wheel_separation) < TOL
    assert centres["left"][1] > 0 > centres["right"][1], "left wheel on +y"
    assert abs(centres["left"][0] - centres["right"][0]) < TOL
    assert abs(centres["left"][1] + centres["right"][1]) < TOL, "origin midway between the wheels"


def test_mass_agrees_with_spec(robot):
    model = robot_model(robot.name)
    assert abs(model.body_subtreemass[base_body(model)] - robot.mass) < TOL
    assert abs(model.body_mass.sum() - robot.mass) < TOL


def test_centre_of_mass_puts_most_weight_on_the_wheels(robot):
    """Static share of the weight on the wheels from the lever rule about the castor line."""
    model = robot_model(robot.name)
    data = at_home(model)
    com_x = data.subtree_com[base_body(model)][0]
    castors = castor_geoms(model)
    bottoms = {g: data.geom_xpos[g][2] - model.geom_size[g][0] for g in castors}
    load_bearing = [g for g, z in bottoms.items() if abs(z) < TOL]
    assert load_bearing, "at least one castor must touch the floor at home"
    castor_x = float(np.mean([data.geom_xpos[g][0] for g in load_bearing]))
    axle_x = data.xpos[wheel_body(model, "left")][0]
    assert castor_x < com_x < axle_x + TOL, "centre of mass between the castor(s) and the axle"
    wheel_share = (com_x - castor_x) / (axle_x - castor_x)
    assert wheel_share > 0.5


def test_top_plate_agrees_with_spec(robot):
    model = robot_model(robot.name)
    data = at_home(model)
    geom = model.geom("top_plate")
    assert geom.type[0] == mujoco.mjtGeom.mjGEOM_BOX
    assert geom.contype[0] or geom.conaffinity[0]
    assert np.allclose(data.geom_xmat[geom.id].reshape(3, 3), np.eye(3), atol=TOL)
    top = data.geom_xpos[geom.id][2] + geom.size[2]
    assert abs(top - robot.top_plate_height) < TOL
    assert abs(geom.size[0] - robot.top_plate_radius) < TOL
    assert abs(geom.size[1] - robot.top_plate_radius) < TOL
    # Nothing of the robot reaches above the plate's top face (a payload rests on it alone).
    for g in range(model.ngeom):
        if model.geom_contype[g] or model.geom_conaffinity[g]:
            half_height = np.abs(data.geom_xmat[g].reshape(3, 3)) @ model.geom_aabb[g][3:]
            assert data.geom_xpos[g][2] + half_height[2] <= robot.top_plate_height + TOL, model.geom(g).name


def test_body_radius_contains_the_footprint(robot):
    """Every collision geom's corners (box, sphere or cylinder bounds) lie within body_radius
    of the origin in the floor plane, and the radius is not loose by more than 1 cm."""
    model = robot_model(robot.name)
    data = at_home(model)
    reach = 0.0
    for g in range(model.ngeom):
        if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
            continue
        size = model.geom_size[g]
        half = {mujoco.mjtGeom.mjGEOM_BOX: size,
                mujoco.mjtGeom.mjGEOM_SPHERE: np.full(3, size[0]),
                mujoco.mjtGeom.mjGEOM_CYLINDER: np.array([size[0], size[0], size[1]]),
                }[mujoco.mjtGeom(int(model.geom_type[g]))]
        corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T * half
        points = data.geom_xpos[g] + corners @ data.geom_xmat[g].reshape(3, 3).T
        reach = max(reach, float(np.hypot(points[:, 0], points[:, 1]).max()))
    assert reach <= robot.body_radius <= reach + 0.01


def test_motors_agree_with_spec(robot):
    model = robot_model(robot.name)
    motor = robot.motor
    for side in ("left", "right"):
        actuator = model.actuator(f"{side}_wheel_motor")
        assert actuator.gaintype[0] == mujoco.mjtGain.mjGAIN_DCMOTOR
        resistance, motor_constant = actuator.gainprm[0:2]
        assert abs(resistance - motor.resistance) < TOL, (resistance, motor.resistance)
        assert abs(motor_constant - motor.motor_constant) < TOL, (motor_constant, motor.motor_constant)
        assert actuator.ctrllimited[0]
        assert np.allclose(actuator.ctrlrange, [-motor.voltage, motor.voltage], atol=TOL)
        dof = model.joint(f"{side}_wheel").dofadr[0]
        assert abs(model.dof_armature[dof] - motor.armature) < TOL


def test_castors_slide_with_the_default_drag(robot):
    model = robot_model(robot.name)
    for g in castor_geoms(model):
        assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE
        assert model.geom_priority[g] == 2
        assert abs(model.geom_friction[g][0] - Conditions().castor_friction) < TOL


def test_home_keyframe_stands_on_the_floor_without_penetration(robot):
    model = scene_model(robot.name)
    data = at_home(model)
    assert np.allclose(model.key("home").qpos[:7], [0, 0, 0, 1, 0, 0, 0])
    assert data.ncon >= 3, "two wheels and a castor touch the floor"
    assert data.contact.dist[: data.ncon].min() >= -TOL


# --- stepping -------------------------------------------------------------------------------
@pytest.mark.parametrize("drive", ["zero", "full", "spin"])
def test_scene_steps_without_warning_and_stays_upright(robot, drive):
    model = scene_model(robot.name)
    data = at_home(model)
    base = base_body(model)
    volts = robot.motor.voltage
    ctrl = {"zero": [0.0, 0.0], "full": [volts, volts], "spin": [-volts, volts]}[drive]
    worst_tilt, lowest, highest = 0.0, np.inf, -np.inf
    for _ in range(int(round(STEP_SECONDS / model.opt.timestep))):
        data.ctrl[:] = ctrl
        mujoco.mj_step(model, data)
        worst_tilt = max(worst_tilt, tilt_deg(data, base))
        lowest, highest = min(lowest, data.xpos[base][2]), max(highest, data.xpos[base][2])
    assert not data.warning.number.any(), dict(zip(mujoco.mjtWarning.__members__, data.warning.number))
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    assert worst_tilt < MAX_TILT_DEG, f"{robot.name} tilted {worst_tilt:.1f} deg"
    assert -0.005 < lowest and highest < 0.005, f"base height left the floor: {lowest:.4f} .. {highest:.4f} m"
    linvel = data.qvel[0:3]
    yaw_rate = data.qvel[5]
    if drive == "zero":
        assert np.linalg.norm(linvel) < 1e-3 and abs(yaw_rate) < 1e-2
    elif drive == "full":
        # Positive voltage drives forward; without load the speed approaches r * omega_0.
        ratio = linvel[0] / robot.motor_speed_limit
        assert 0.9 < ratio < 1.001, (f"{robot.name}: {linvel[0]:.3f} m/s vs r*omega_0 "
                                     f"{robot.motor_speed_limit:.3f}")
        assert abs(data.qpos[1]) < 0.01 and abs(yaw_rate) < 1e-2, "a straight run stays straight"
    else:
        # Right wheel forward, left backward: counter-clockwise at about 2 r omega_0 / L.
        expected = 2 * robot.motor_speed_limit / robot.wheel_separation
        assert 0.8 * expected < yaw_rate < 1.001 * expected, (yaw_rate, expected)


# --- composing with formation_mj.physics.scene --------------------------------------------------------
def test_build_scene_composes_the_robot(robot):
    scene = build_scene([RobotPlacement(robot)])
    model = scene.model
    p = robot_prefix(0)
    for name in ("left_wheel_motor", "right_wheel_motor"):
        actuator = model.actuator(p + name)
        assert abs(actuator.gainprm[0] - robot.motor.resistance) < TOL
        assert abs(actuator.gainprm[1] - robot.motor.motor_constant) < TOL
    assert model.body(p + "top_plate").id > 0
    assert model.site(p + "range_front").id >= 0 and model.camera(p + "camera").id >= 0
    assert model.nkey == 0  # the robot's keyframe is dropped on composition
    data = mujoco.MjData(model)
    for _ in range(100):
        mujoco.mj_step(model, data)
    assert not data.warning.number.any()
    assert tilt_deg(data, base_body(model, p)) < 1.0


def test_build_scene_applies_castor_friction_to_every_castor(robot):
    conditions = Conditions(castor_friction=0.2)
    model = build_scene([RobotPlacement(robot)], conditions).model
    castors = castor_geoms(model, robot_prefix(0))
    assert len(castors) == len(castor_geoms(robot_model(robot.name)))
    for g in castors:
        assert abs(model.geom_friction[g][0] - 0.2) < TOL


def test_all_robot_types_compose_into_one_scene():
    placements = [RobotPlacement(ROBOTS[name], x=1.0 * i) for i, name in enumerate(ROBOT_NAMES)]
    model = build_scene(placements).model
    data = mujoco.MjData(model)
    for i, name in enumerate(ROBOT_NAMES):
        assert abs(model.body_subtreemass[base_body(model, robot_prefix(i))] - ROBOTS[name].mass) < TOL
    for _ in range(200):
        data.ctrl[:] = 0.0
        mujoco.mj_step(model, data)
    assert not data.warning.number.any()
