"""transport_v0.vector_env: B copies stepped together equal B parallel envs bit for bit;
shapes, auto-reset, divergence of one copy, bad input, the SB3 adapter, threads."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import assert_sb3_vec_envs_equal, assert_vector_copies_equal_singles

from formation_mj.envs import transport_v0
from formation_mj.errors import ConfigError

RANDOMIZED = dict(randomize={"sensor_noise": (0.0, 0.05), "command_loss": (0.0, 0.3),
                             "command_delay": (0.0, 0.2), "sensor_dropout": (0.0, 0.3),
                             "floor_friction": (0.3, 1.0), "payload_mass": (1.0, 4.0)})
INFO_ARRAYS = ("t", "payload_dropped", "collision", "flipped", "reward_alive", "reward_formation",
               "reward_payload_slip", "reward_tilt", "reward_control", "reward_cap", "reward_collision",
               "reward_drop", "reward_diverged")
AGENT_INFO = ("place_error", "action_clipped", "command_lost")


def assert_copies_equal_singles(kwargs, n_envs=3, steps=30, seed=7, threads=1):
    return assert_vector_copies_equal_singles(transport_v0, kwargs, INFO_ARRAYS, AGENT_INFO, n_envs, steps,
                                              seed, threads)


@pytest.mark.slow
@pytest.mark.parametrize("extra", [{}, RANDOMIZED, {"preset": "slippery+saturated"}],
                         ids=["nominal", "randomized", "slippery+saturated"])
def test_mujoco_copies_equal_parallel_envs_bit_for_bit(extra):
    ends = assert_copies_equal_singles(dict(max_cycles=12, **extra))
    assert ends >= 6  # every copy went through at least two auto-resets


@pytest.mark.slow
def test_two_threads_give_the_same_numbers_as_one():
    def run(threads):
        venv = transport_v0.vector_env(num_envs=4, threads=threads, max_cycles=8)
        out = [venv.reset(seed=3)[0]]
        rng = np.random.default_rng(1)
        for _ in range(12):
            step = venv.step(rng.uniform(-1, 1, (4, 5, 2)))
            out += [step[0], step[1]]
        venv.close()
        return out
    for a, b in zip(run(1), run(2)):
        assert np.array_equal(a, b)


def test_kinematic_copies_equal_parallel_envs_bit_for_bit():
    ends = assert_copies_equal_singles(dict(backend="kinematic", max_cycles=10, **RANDOMIZED), steps=25)
    assert ends >= 6


def test_shapes_spaces_and_reset_infos():
    venv = transport_v0.vector_env(num_envs=2, n_robots=3, backend="kinematic")
    obs, info = venv.reset(seed=0)
    assert obs.shape == venv.observation_space.shape == (2, 3, venv.single_observation_space.shape[0])
    assert obs.dtype == np.float32 and venv.observation_space.contains(obs)
    assert venv.action_space.shape == (2, 3, 2)
    assert len(info["conditions"]) == 2 and np.array_equal(info["t"], [0.0, 0.0])
    obs, rewards, terms, truncs, info = venv.step(np.zeros((2, 3, 2)))
    assert rewards.shape == terms.shape == truncs.shape == (2, 3)
    assert info["place_error"].shape == (2, 3) and info["t"].tolist() == [0.1, 0.1]
    assert venv.state().shape == (2, venv.state_layout.size)


@pytest.mark.slow
def test_a_copy_that_diverges_ends_alone_and_is_reset():
    venv = transport_v0.vector_env(num_envs=3)
    venv.reset(seed=0)
    venv.batch.sims[1].data.qvel[:] = 50.0  # far beyond what the motors allow
    obs, rewards, terms, truncs, info = venv.step(np.zeros((3, 5, 2)))
    assert terms[:, 0].tolist() == [False, True, False]
    assert info["diverged"][1] is not None and "speed" in info["diverged"][1]
    assert info["diverged"][0] is None and info["diverged_step"][0] == -1
    assert info["reward_diverged"][1] == -10.0
    # the copy was reset at once: its robots stand still at their start again
    assert np.allclose(venv.batch.body_velocities()[1], 0.0, atol=1e-6)
    assert np.all(np.isfinite(obs))
    venv.step(np.zeros((3, 5, 2)))
    assert venv.copies.steps.tolist() == [2, 1, 2]


def test_bad_arguments_and_actions_are_refused():
    for field, kwargs in (("num_envs", {"num_envs": 0}), ("num_envs", {"num_envs": "4"}),
                          ("threads", {"threads": 0}), ("threads", {"threads": 1.5})):
        with pytest.raises(ConfigError, match=f"transport_v0.{field}"):
            transport_v0.vector_env(backend="kinematic", **kwargs)
    with pytest.raises(ConfigError, match="transport_v0.w_tilt"):
        transport_v0.vector_env(num_envs=2, backend="kinematic", w_tilt=-1)
    venv = transport_v0.vector_env(num_envs=2, backend="kinematic")
    with pytest.raises(RuntimeError, match="before reset"):
        venv.step(np.zeros((2, 5, 2)))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 5, 2\)"):
        venv.step(np.zeros((2, 5)))
    bad = np.zeros((2, 5, 2))
    bad[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite"):
        venv.step(bad)
    with pytest.raises(ValueError, match="real numbers"):
        venv.step(np.full((2, 5, 2), "a"))
    with pytest.raises(ValueError, match="3 seeds for 2 copies"):
        venv.reset(seed=[1, 2, 3])


@pytest.mark.slow
def test_sb3_adapter_matches_the_process_adapter():
    """BatchedVecEnv (batched copies) and ParallelVecEnv (parallel_env copies) give PPO the
    same observations, rewards, dones and terminal observations."""
    import functools

    from formation_mj.rl.training import make_transport_env
    from formation_mj.rl.vec_env import BatchedVecEnv, make_parallel_vec_env

    kwargs = dict(max_cycles=6, **RANDOMIZED)
    batched = BatchedVecEnv(transport_v0.vector_env(num_envs=2, **kwargs))
    batched.seed(11)
    reference = make_parallel_vec_env(functools.partial(make_transport_env, **kwargs), n_copies=2, seed=11)
    assert batched.num_envs == reference.num_envs == 10
    assert_sb3_vec_envs_equal(batched, reference)


SCRIPT = """
import hashlib, numpy as np
from formation_mj.envs import transport_v0
venv = transport_v0.vector_env(num_envs=3, backend="kinematic", max_cycles=5,
                               randomize={"sensor_noise": (0, 0.1)})
h = hashlib.sha256(venv.reset(seed=5)[0].tobytes())
rng = np.random.default_rng(0)
for _ in range(12):
    h.update(venv.step(rng.uniform(-1, 1, (3, 5, 2)))[0].tobytes())
print(h.hexdigest())
"""


def test_same_seed_same_numbers_across_processes():
    digests = {subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                              check=True).stdout.strip() for _ in range(2)}
    assert len(digests) == 1 and len(digests.pop()) == 64


@pytest.mark.slow
def test_the_contact_gate_never_hides_a_contact():
    """Robots driven into each other at random: the batch's gated contacts equal MuJoCo's
    contact list read every step, and some steps do have contacts."""
    from formation_mj.physics.simulator import Simulator

    venv = transport_v0.vector_env(num_envs=4, threads=2, formation_radius=0.15, max_cycles=10**6,
                                   w_collision=0.0)
    venv.reset(seed=1)
    rng = np.random.default_rng(4)
    touching_steps = 0
    for _ in range(60):
        venv.batch.step(rng.uniform(-0.3, 0.3, (4, 5, 2)) * [1.0, 10.0])
        gated = venv.batch.robot_contacts()
        full = np.stack([Simulator.robot_contacts(sim) for sim in venv.batch.sims])
        assert np.array_equal(gated, full)
        touching_steps += int(full.any())
    assert touching_steps > 0
    venv.close()
