"""Both environments survive pickle, cloudpickle and deepcopy mid-episode: the copy goes on
exactly as the original would (observations, rewards, ends, infos, bit for bit), through
episode ends and unseeded resets, on both backends."""

from __future__ import annotations

import copy
import pickle

import cloudpickle
import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.utils.env_match import check_environments_match
from pettingzoo.test import parallel_seed_test

import formation_mj.envs  # noqa: F401  (registers the ids)
from formation_mj.envs import TRACKING_ID, transport_v0

COPIERS = {
    "pickle": lambda env: pickle.loads(pickle.dumps(env)),
    "cloudpickle": lambda env: cloudpickle.loads(cloudpickle.dumps(env)),
    "deepcopy": copy.deepcopy,
}
# every source of per-episode randomness, so the generator and the channel queue matter
NOISY = {"randomize": {"floor_friction": (0.4, 1.0), "payload_mass": (1.0, 4.0)},
         "effects": {"sensor_noise": 0.01, "sensor_dropout": 0.1, "command_delay": 0.2, "command_loss": 0.2}}


def _transport_actions(k):
    rng = np.random.default_rng(k)
    return {f"robot_{i}": rng.uniform(-1, 1, 2).astype(np.float32) for i in range(3)}


def _step_transport(env, k):
    if not env.agents:
        return env.reset()  # unseeded: the generator goes on
    return env.step(_transport_actions(k))


def _assert_same(a, b, where):
    assert data_equivalence(a, b, exact=True), where


@pytest.mark.parametrize("backend", ["mujoco", "kinematic"])
def test_transport_copies_mid_episode_go_on_identically(backend):
    env = transport_v0.parallel_env(backend=backend, n_robots=3, max_cycles=20, **NOISY)
    env.reset(seed=11)
    for k in range(7):
        _step_transport(env, k)
    copies = {name: copier(env) for name, copier in COPIERS.items()}
    ends = 0
    for k in range(50):  # crosses two episode ends and unseeded resets
        expected = _step_transport(env, k)
        ends += len(expected) == 2
        for name, other in copies.items():
            _assert_same(expected, _step_transport(other, k), f"{name}, step {k}")
            _assert_same(env.state(), other.state(), f"{name} state, step {k}")
    assert ends >= 2


@pytest.mark.parametrize("backend", ["mujoco", "kinematic"])
def test_tracking_copies_mid_episode_go_on_identically(backend):
    env = gymnasium.make(TRACKING_ID, backend=backend, max_episode_steps=15, **NOISY)
    env.reset(seed=3)
    actions = np.random.default_rng(0).uniform(-1, 1, (60, 2)).astype(np.float32)
    for k in range(5):
        env.step(actions[k])
    copies = {name: copier(env) for name, copier in COPIERS.items()}
    ends = 0
    for k in range(5, 55):
        expected = env.step(actions[k])
        for name, other in copies.items():
            _assert_same(expected, other.step(actions[k]), f"{name}, step {k}")
        if expected[2] or expected[3]:  # the TimeLimit's counter was copied too
            ends += 1
            expected = env.reset()
            for name, other in copies.items():
                _assert_same(expected, other.reset(), f"{name}, reset after step {k}")
    assert ends >= 2


def test_gymnasium_env_match_after_pickling():
    env = gymnasium.make(TRACKING_ID, **NOISY)
    check_environments_match(env, pickle.loads(pickle.dumps(env)), num_steps=50, seed=7)


def test_pettingzoo_seed_test_and_aec_form_pickles():
    parallel_seed_test(lambda: transport_v0.parallel_env(n_robots=3, max_cycles=40, **NOISY),
                       num_cycles=40)
    aec = transport_v0.env(n_robots=3, max_cycles=10)
    aec.reset(seed=0)
    twin = pickle.loads(pickle.dumps(aec))
    for agent, other in zip(aec.agent_iter(30), twin.agent_iter(30)):
        assert agent == other
        last = aec.last()
        _assert_same(last, twin.last(), agent)
        action = None if last[2] or last[3] else np.array([0.7, -0.2], np.float32)
        aec.step(action)
        twin.step(action)


def test_a_copy_of_an_rgb_array_env_renders_and_still_detects_divergence():
    env = transport_v0.parallel_env(n_robots=3, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()  # the renderer (a GL context) is not copied; the copy makes its own
    twin = copy.deepcopy(env)
    np.testing.assert_array_equal(twin.render(), frame)
    twin.sim.data.qvel[twin.sim.model.joint("robot_0/left_wheel").dofadr[0]] = 1e6
    _, _, terms, _, infos = twin.step({a: np.zeros(2, np.float32) for a in twin.agents})
    assert all(terms.values()) and infos["robot_0"]["diverged"]
    assert env.agents  # the original is untouched
    env.close()
    twin.close()
