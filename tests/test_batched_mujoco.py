"""ThreadedMujocoBatch: copies stepped in C threads equal single simulators stepped one by one."""

from __future__ import annotations

import numpy as np
import pytest

from formation_mj.physics import make_simulator
from formation_mj.physics.batched import SimulatorBatch
from formation_mj.physics.batched_mujoco import ThreadedMujocoBatch
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.robots import get_robot
from formation_mj.physics.world import PayloadSpec, RobotPlacement

pytestmark = pytest.mark.slow


def _sims(n_envs, conditions=None):
    burger = get_robot("burger")
    placements = [RobotPlacement(burger, 0.4 * i, 0.0, 0.0) for i in range(3)]
    conditions = conditions or [Conditions(voltage_scale=0.4 + 0.2 * b) for b in range(n_envs)]
    return [make_simulator("mujoco", placements, 0.1, c, payload=PayloadSpec((1.0, 0.3, 0.05)))
            for c in conditions]


def _state(batch):
    return [np.stack([s.data.qpos for s in batch.sims]), np.stack([s.data.act for s in batch.sims]),
            batch.robot_poses(), batch.body_velocities(), batch.wheel_speeds(), batch.motor_saturated(),
            batch.robot_tilts(), batch.payload_poses(), batch.payload_tilts(), batch.times()]


@pytest.mark.parametrize("threads", [1, 2])
def test_threaded_copies_equal_single_simulators_in_every_mode(threads):
    threaded = ThreadedMujocoBatch(_sims(3), threads=threads)
    reference = SimulatorBatch(_sims(3))
    rng = np.random.default_rng(0)
    modes = (["unicycle"] * 4 + ["wheels"] * 3 + ["voltage"] * 2 + ["unicycle"] * 3
             + ["wheels", "voltage", "unicycle"])
    scale = {"unicycle": [0.4, 5.0], "wheels": [12.0, 12.0], "voltage": [14.0, 14.0]}
    saturated = 0
    for k, mode in enumerate(modes):
        commands = rng.uniform(-1, 1, (3, 3, 2)) * scale[mode]
        active = None if k % 5 else np.array([True, False, True])
        assert threaded.step(commands, mode, active) == reference.step(commands, mode, active)
        for a, b in zip(_state(threaded), _state(reference)):
            assert np.array_equal(a, b)
        saturated += int(threaded.motor_saturated().sum())
    assert saturated > 0  # the clamp and its anti-windup were exercised
    threaded.close()


def test_a_diverging_copy_is_reported_and_the_others_step_on():
    batch = ThreadedMujocoBatch(_sims(3), threads=2)
    before = batch.robot_poses()
    batch.sims[2].data.qvel[:] = 40.0
    diverged = batch.step(np.zeros((3, 3, 2)))
    assert diverged[0] is None and diverged[1] is None
    assert diverged[2] is not None and "speed" in diverged[2].reason
    assert np.allclose(batch.robot_poses()[:2], before[:2], atol=1e-3)
    batch.reset([2], before[2:])
    assert batch.step(np.zeros((3, 3, 2))) == [None, None, None]
    batch.close()


def test_the_discrete_loop_is_refused_and_bad_threads_too():
    with pytest.raises(ValueError, match="discrete"):
        ThreadedMujocoBatch(_sims(2, [Conditions(speed_loop="discrete")] * 2))
    with pytest.raises(ValueError, match="threads"):
        ThreadedMujocoBatch(_sims(1), threads=0)
