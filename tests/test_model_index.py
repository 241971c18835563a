"""The MuJoCo backend's public index and constants (`ModelIndex`, `RobotConstants`,
`MotorConstants`), its one wheel-reference map, and that the batch stepper reads no private
attribute of `MujocoSimulator`."""

from __future__ import annotations

import ast
import copy
import dataclasses
import pickle
from pathlib import Path

import numpy as np
import pytest

from formation_mj.physics import batched_mujoco
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.mujoco_backend import (
    ModelIndex,
    MotorConstants,
    MujocoSimulator,
    RobotConstants,
    wheel_references,
)
from formation_mj.physics.robots import get_robot
from formation_mj.physics.scene import robot_prefix
from formation_mj.physics.world import PayloadSpec, RobotPlacement


def _sim(conditions=None, payload=True):
    placements = [RobotPlacement(get_robot(name), 0.5 * i, 0.0, 0.0)
                  for i, name in enumerate(["burger", "waffle_pi", "burger"])]
    spec = PayloadSpec((1.0, 0.3, 0.05)) if payload else None
    return MujocoSimulator(placements, 0.1, conditions, payload=spec)


def test_the_index_names_each_robots_joints_and_motors():
    sim = _sim()
    m, ix = sim.model, sim.index
    for i in range(sim.n_robots):
        p = robot_prefix(i)
        root = m.joint(f"{p}root")
        assert ix.pos[i].tolist() == list(range(root.qposadr[0], root.qposadr[0] + 3))
        assert ix.quat[i].tolist() == list(range(root.qposadr[0] + 3, root.qposadr[0] + 7))
        assert ix.linvel[i].tolist() == list(range(root.dofadr[0], root.dofadr[0] + 3))
        assert ix.yawrate[i] == root.dofadr[0] + 5
        for side, name in enumerate(("left", "right")):
            joint, motor = m.joint(f"{p}{name}_wheel"), m.actuator(f"{p}{name}_wheel_motor")
            assert ix.wheel_qpos[i, side] == joint.qposadr[0] and ix.wheel_dof[i, side] == joint.dofadr[0]
            assert ix.actuator[i, side] == motor.id
            assert ix.ctrl[i, side] == m.actuator_ctrladr[motor.id]
            assert ix.ctrl_speed[i, side] == ix.ctrl[i, side] + 1
            assert ix.ctrl_voltage[i, side] == ix.ctrl[i, side] + 2
            assert ix.slew_act[i, side] == m.actuator_actadr[motor.id]
    dynprm = m.actuator_dynprm.reshape(-1)
    assert np.array_equal(dynprm[ix.slew_prm], m.actuator_dynprm[ix.actuator.ravel(), 7])
    payload = m.joint("payload/root")
    assert (ix.payload_qpos, ix.payload_dof) == (payload.qposadr[0], payload.dofadr[0])
    assert _sim(payload=False).index.payload_qpos is None


def test_index_and_constants_are_frozen_and_read_only():
    sim = _sim()
    for record in (sim.index, sim.robot_constants, sim.motor_constants):
        with pytest.raises(dataclasses.FrozenInstanceError):
            record.pos = None  # type: ignore[misc, union-attr]
        for field in dataclasses.fields(record):
            value = getattr(record, field.name)
            if isinstance(value, np.ndarray):
                with pytest.raises(ValueError):
                    value[...] = 0
    assert isinstance(sim.index, ModelIndex) and isinstance(sim.robot_constants, RobotConstants)
    assert isinstance(sim.motor_constants, MotorConstants)


@pytest.mark.parametrize("mode", ["unicycle", "wheels"])
def test_wheel_references_over_a_batch_equal_each_world_bit_for_bit(mode):
    sim = _sim()
    rng = np.random.default_rng(4)
    scale = [0.5, 6.0] if mode == "unicycle" else [15.0, 15.0]  # some beyond the wheel limit
    commands = rng.uniform(-1, 1, (7, sim.n_robots, 2)) * scale
    batched = wheel_references(commands, mode, sim.robot_constants)
    assert batched.shape == commands.shape
    for b in range(len(commands)):
        single = sim.wheel_references(commands[b], mode)
        assert np.array_equal(batched[b], single)
        assert single.tobytes() == batched[b].tobytes()
    limit = sim.robot_constants.wheel_limit
    assert np.all(np.abs(batched) <= limit) and np.any(np.abs(batched) == limit)
    if mode == "wheels":
        inside = np.abs(commands) < limit
        assert np.array_equal(batched[inside], commands[inside])


def test_unicycle_references_are_the_differential_drive_map():
    sim = _sim()
    v, w = 0.1, 0.4
    reference = sim.wheel_references(np.tile([v, w], (sim.n_robots, 1)), "unicycle")
    for i, robot in enumerate(sim.robots):
        r, half = robot.wheel_radius, robot.wheel_separation / 2
        assert np.allclose(reference[i], [(v - w * half) / r, (v + w * half) / r])


def test_motor_constants_follow_apply_conditions():
    sim = _sim()
    before = sim.motor_constants
    changed = Conditions(voltage_scale=0.7, torque_scale=0.8)
    sim.apply_conditions(changed)
    after = sim.motor_constants
    assert after is not before
    fresh = _sim(changed).motor_constants
    for field in dataclasses.fields(MotorConstants):
        assert np.array_equal(getattr(after, field.name), getattr(fresh, field.name)), field.name
    assert np.array_equal(after.battery, before.battery * 0.7)
    assert not np.array_equal(after.r_over_k, before.r_over_k)
    assert after.ramp_gains() == (after.kp_t, after.kd_t, after.motor_k, after.r_over_k, after.k_over_r,
                                  after.battery)
    gainprm = sim.model.actuator_gainprm[sim.index.actuator]
    assert np.array_equal(gainprm[..., 7], after.battery) and np.array_equal(gainprm[..., 4], after.kp_t)


def test_the_discrete_loop_has_no_physics_gains():
    sim = _sim(Conditions(speed_loop="discrete"))
    assert np.isnan(sim.motor_constants.kp_t).all() and np.isnan(sim.motor_constants.kd_t).all()
    assert np.isfinite(sim.motor_constants.battery).all()


@pytest.mark.parametrize("copier", [copy.deepcopy, lambda sim: pickle.loads(pickle.dumps(sim))])
def test_copies_rebind_their_views(copier):
    sim = _sim()
    sim.step(np.tile([0.1, 0.2], (sim.n_robots, 1)))
    other = copier(sim)
    assert np.shares_memory(other.warning_counts, other.data.warning.number)
    assert not np.shares_memory(other.warning_counts, sim.data.warning.number)
    for field in dataclasses.fields(ModelIndex):
        assert np.array_equal(getattr(other.index, field.name), getattr(sim.index, field.name))
    command = np.tile([0.2, -0.3], (sim.n_robots, 1))
    sim.step(command)
    other.step(command)
    assert np.array_equal(sim.data.qpos, other.data.qpos) and np.array_equal(sim.data.act, other.data.act)


@pytest.mark.parametrize("module", ["batched_mujoco.py", "batched_warp.py"])
def test_the_batch_reads_no_private_attribute_of_another_object(module):
    """In the batches every ``x._name`` is on ``self`` (the batch's own state); they read
    the simulators through their public index, constants and readers."""
    tree = ast.parse((Path(batched_mujoco.__file__).parent / module).read_text())
    foreign = [(node.lineno, ast.unparse(node)) for node in ast.walk(tree)
               if isinstance(node, ast.Attribute) and node.attr.startswith("_")
               and not (node.attr.startswith("__") and node.attr.endswith("__"))
               and not (isinstance(node.value, ast.Name) and node.value.id == "self")]
    assert foreign == []


def test_the_records_stay_read_only_in_pickled_and_deep_copies():
    """An env pickled or deep-copied mid-episode keeps its index and constants read-only
    (unpickling alone would restore the arrays writeable)."""
    import copy
    import pickle

    from formation_mj.envs import transport_v0

    env = transport_v0.parallel_env()
    env.reset(seed=0)
    for twin in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        sim = twin.sim
        for array in (sim.index.pos, sim.index.wheel_dof, sim.robot_constants.wheel_limit,
                      sim.motor_constants.battery):
            assert not array.flags.writeable
        np.testing.assert_array_equal(sim.index.pos, env.sim.index.pos)
