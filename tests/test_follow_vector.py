"""follow_v0.vector_env: B copies stepped together equal B parallel envs bit for bit (both
backends, every family, the camera, controller set-ups, randomized conditions); shapes,
divergence of one copy, bad input, the SB3 adapter."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_sb3_vec_envs_equal, assert_vector_copies_equal_singles

from formation_mj.envs import follow_v0
from formation_mj.errors import ConfigError

RANDOMIZED = dict(randomize={"sensor_noise": (0.0, 0.05), "command_loss": (0.0, 0.3),
                             "command_delay": (0.0, 0.2), "message_delay": (0.0, 0.2),
                             "message_loss": (0.0, 0.3), "sensor_dropout": (0.0, 0.3),
                             "floor_friction": (0.3, 1.0)})
INFO_SCALARS = ("t", "collision", "flipped", "reward_alive", "reward_formation", "reward_heading",
                "reward_control", "reward_energy", "reward_action_rate", "reward_cap", "reward_collision",
                "reward_diverged")
CAMERA = {"rho_min": 0.1, "rho_max": 2.0, "alpha_min": -1.0, "alpha_max": 1.0, "obstacle_range": 1.0,
          "noise_rho": 0.01, "dropout": 0.2}
AGENT_INFO = ("place_error", "range_error", "action_clipped", "command_lost")


def assert_copies_equal_singles(kwargs, n_envs=3, steps=24, seed=7, threads=1):
    return assert_vector_copies_equal_singles(follow_v0, kwargs, INFO_SCALARS, AGENT_INFO, n_envs, steps,
                                              seed, threads)


@pytest.mark.parametrize("family", ["lpsi", "dphi", "offset", "ll"])
def test_kinematic_copies_equal_parallel_envs_for_every_family(family):
    ends = assert_copies_equal_singles(dict(backend="kinematic", family=family, max_cycles=8, **RANDOMIZED))
    assert ends >= 6  # every copy went through at least two auto-resets


def test_kinematic_camera_and_obstacles_copies_equal_parallel_envs():
    obstacles = [{"kind": "box", "size": [0.2, 0.2, 0.2], "position": [0.6, 0.5]}]
    assert_copies_equal_singles(dict(backend="kinematic", n_followers=1, camera=CAMERA, obstacles=obstacles,
                                     max_cycles=10))


@pytest.mark.parametrize("extra", [{}, RANDOMIZED, {"camera": CAMERA, "n_followers": 1}],
                         ids=["nominal", "randomized", "camera"])
def test_mujoco_copies_equal_parallel_envs_bit_for_bit(extra):
    ends = assert_copies_equal_singles(dict(max_cycles=6, **extra), steps=14, threads=2)
    assert ends >= 6


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["s001_ll", "s002_consolini", "s003_apf_chain"])
def test_controller_setups_copies_equal_parallel_envs(controller):
    assert_copies_equal_singles(dict(controller=controller, max_cycles=6), steps=14)


@pytest.mark.slow
@pytest.mark.parametrize("family", ["dphi", "offset", "ll"])
def test_mujoco_families_copies_equal_parallel_envs(family):
    assert_copies_equal_singles(dict(family=family, max_cycles=6), steps=14)


def test_shapes_spaces_and_the_scripted_leader():
    venv = follow_v0.vector_env(num_envs=2, n_followers=2, backend="kinematic")
    obs, info = venv.reset(seed=0)
    assert obs.shape == venv.observation_space.shape == (2, 2, venv.single_observation_space.shape[0])
    assert obs.dtype == np.float32 and venv.observation_space.contains(obs)
    assert venv.action_space.shape == (2, 2, 2)  # the followers act; robot 0, the leader, is scripted
    assert venv.batch.n_robots == 3
    assert len(info["conditions"]) == 2 and np.array_equal(info["t"], [0.0, 0.0])
    start = venv.batch.robot_poses()[:, 0].copy()
    obs, rewards, terms, truncs, info = venv.step(np.zeros((2, 2, 2)))
    assert not np.array_equal(venv.batch.robot_poses()[:, 0], start)  # the leader drove on
    assert rewards.shape == terms.shape == truncs.shape == (2, 2)
    assert info["place_error"].shape == (2, 2) and info["t"].tolist() == [0.1, 0.1]
    assert venv.state().shape == (2, venv.state_layout.size)


def test_a_copy_that_diverges_ends_alone_and_is_reset():
    venv = follow_v0.vector_env(num_envs=3, max_cycles=50)
    venv.reset(seed=0)
    venv.batch.sims[1].data.qvel[:] = 50.0  # far beyond what the motors allow
    obs, rewards, terms, truncs, info = venv.step(np.zeros((3, 3, 2)))
    assert terms[:, 0].tolist() == [False, True, False]
    assert info["diverged"][1] is not None and info["diverged"][0] is None
    assert info["diverged_step"][0] == -1 and info["reward_diverged"][1] == -10.0
    assert np.all(np.isfinite(obs))
    venv.step(np.zeros((3, 3, 2)))
    assert venv.copies.steps.tolist() == [2, 1, 2]
    venv.close()


def test_bad_arguments_and_actions_are_refused():
    for field, kwargs in (("num_envs", {"num_envs": 0}), ("threads", {"threads": 1.5})):
        with pytest.raises(ConfigError, match=f"follow_v0.{field}"):
            follow_v0.vector_env(backend="kinematic", **kwargs)
    with pytest.raises(ConfigError, match="follow_v0.w_heading"):
        follow_v0.vector_env(num_envs=2, backend="kinematic", w_heading=-1)
    venv = follow_v0.vector_env(num_envs=2, backend="kinematic")
    with pytest.raises(RuntimeError, match="before reset"):
        venv.step(np.zeros((2, 3, 2)))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 3, 2\)"):
        venv.step(np.zeros((2, 3)))
    bad = np.zeros((2, 3, 2))
    bad[1, 2, 0] = np.inf
    with pytest.raises(ValueError, match="NaN or infinite"):
        venv.step(bad)
    with pytest.raises(ValueError, match="3 seeds for 2 copies"):
        venv.reset(seed=[1, 2, 3])


def test_sb3_adapter_matches_the_process_adapter():
    """BatchedVecEnv over the vector env and ParallelVecEnv over parallel_env copies give PPO
    the same observations, rewards, dones and terminal observations."""
    import functools

    from formation_mj.rl.training import make_follow_env
    from formation_mj.rl.vec_env import BatchedVecEnv, make_parallel_vec_env

    kwargs = dict(max_cycles=6, backend="kinematic", **RANDOMIZED)
    batched = BatchedVecEnv(follow_v0.vector_env(num_envs=2, **kwargs))
    batched.seed(11)
    reference = make_parallel_vec_env(functools.partial(make_follow_env, **kwargs), n_copies=2, seed=11)
    assert batched.num_envs == reference.num_envs == 6
    assert_sb3_vec_envs_equal(batched, reference)
