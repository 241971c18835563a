"""Gymnasium and PettingZoo conformance of the environments, with real physics."""

from __future__ import annotations

import gymnasium
import numpy as np
import pettingzoo
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, render_test

import formation_mj.envs  # noqa: F401  (registers the ids)
from formation_mj.envs import TRACKING_ID, TRANSPORT_ID, transport_v0
from formation_mj.envs.presets import PRESETS
from formation_mj.errors import ConfigError


def transport(**kwargs):
    return transport_v0.parallel_env(**kwargs)


def random_actions(env, rng):
    return {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}


# --- Tracking-v0 ---------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["mujoco", "kinematic"])
def test_tracking_passes_gymnasium_and_sb3_checkers(backend):
    sb3_check_env = pytest.importorskip("stable_baselines3.common.env_checker").check_env  # the rl extra
    gymnasium_check_env(gymnasium.make(TRACKING_ID, backend=backend).unwrapped)
    sb3_check_env(gymnasium.make(TRACKING_ID, backend=backend))


def test_tracking_truncates_at_the_time_limit_and_reward_is_the_sum_of_its_parts():
    env = gymnasium.make(TRACKING_ID, backend="kinematic", max_distance=50.0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _step in range(1, 401):
        _, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2))
        parts = sum(v for k, v in info.items() if k.startswith("reward_"))
        assert reward == pytest.approx(parts, abs=1e-12)
        assert not terminated
        if truncated:
            break
    assert _step == 400 and truncated


def test_tracking_wheel_action_mode_scales_to_the_wheel_limit():
    env = gymnasium.make(TRACKING_ID, action_mode="wheels", backend="kinematic").unwrapped
    env.reset(seed=0)
    env.step(np.array([0.5, 0.5]))
    limit = env.robot.wheel_speed_limit
    assert env.sim.wheel_speeds()[0] == pytest.approx([0.5 * limit, 0.5 * limit])


# --- transport_v0 --------------------------------------------------------------------------
def test_transport_parallel_api():
    parallel_api_test(transport(max_cycles=60), num_cycles=150)


def test_transport_passes_pettingzoo_max_cycles_test():
    max_cycles_test(transport_v0)


def test_transport_aec_api():
    api_test(transport_v0.env(max_cycles=40), num_cycles=100, verbose_progress=False)


def test_transport_render_rgb_array():
    render_test(lambda render_mode=None: transport_v0.env(render_mode=render_mode, max_cycles=10))
    env = transport(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8 and frame.std() > 5


def test_transport_registered_for_pettingzoo_make():
    par = pettingzoo.make("parallel", TRANSPORT_ID, n_robots=3)
    aec = pettingzoo.make("aec", TRANSPORT_ID, n_robots=3)
    assert par.possible_agents == ["robot_0", "robot_1", "robot_2"]
    assert aec.possible_agents == par.possible_agents
    assert par.metadata["name"] == "transport_v0"


def test_transport_spaces_are_cached():
    env = transport()
    assert env.observation_space("robot_0") is env.observation_space("robot_0")
    assert env.action_space("robot_3") is env.action_space("robot_3")


def rollout(env, seed, steps, actions_seed=0):
    obs, infos = env.reset(seed=seed)
    rng = np.random.default_rng(actions_seed)
    trace = []
    for _ in range(steps):
        if not env.agents:
            break
        obs, rewards, terms, truncs, infos = env.step(random_actions(env, rng))
        trace.append((obs, rewards, terms, truncs, infos))
    return trace


def test_same_seed_same_200_steps_and_different_seeds_differ():
    """PettingZoo's parallel_seed_test stops after one step in releases up to 1.26: this
    compares 200 steps, observations, rewards and infos, bit for bit."""
    kwargs = dict(randomize={"floor_friction": (0.3, 1.0), "payload_mass": (1.0, 5.0)}, max_cycles=200)
    a = rollout(transport(**kwargs), seed=3, steps=200)
    b = rollout(transport(**kwargs), seed=3, steps=200)
    c = rollout(transport(**kwargs), seed=4, steps=200)
    assert len(a) == len(b) and len(a) > 20
    for (oa, ra, ta, tra, ia), (ob, rb, tb, trb, ib) in zip(a, b):
        assert all(np.array_equal(oa[k], ob[k]) for k in oa)
        assert ra == rb and ta == tb and tra == trb
        assert ia == ib
    assert not np.array_equal(a[0][0]["robot_0"], c[0][0]["robot_0"])


@pytest.mark.slow
@pytest.mark.parametrize("preset", list(PRESETS))
def test_observations_stay_in_their_spaces_for_1000_random_steps(preset):
    env = transport(preset=preset, max_cycles=250)
    space = env.observation_space("robot_0")
    state_space = env.state_space
    rng = np.random.default_rng(1)
    steps, episode = 0, 0
    while steps < 1000:
        obs, _ = env.reset(seed=episode)
        episode += 1
        seen = [np.stack([obs[a] for a in env.agents])]
        while env.agents and steps < 1000:
            obs, *_ = env.step(random_actions(env, rng))
            steps += 1
            for o in obs.values():
                assert o.dtype == np.float32 and space.contains(o)
            assert state_space.contains(env.state())
            seen.append(np.stack(list(obs.values())))
        # no observation element is constant over an episode
        seen = np.stack(seen)
        if len(seen) > 20:
            assert np.all(seen.std(axis=0) > 0)


def test_consecutive_resets_differ():
    env = transport()
    first, _ = env.reset(seed=0)
    second, _ = env.reset()
    assert not np.array_equal(first["robot_0"], second["robot_0"])


def test_team_reward_is_the_sum_of_its_parts():
    env = transport(max_cycles=50)
    for _obs, rewards, _terms, _truncs, infos in rollout(env, seed=0, steps=50):
        for agent, info in infos.items():
            parts = sum(v for k, v in info.items() if k.startswith("reward_"))
            assert rewards[agent] == pytest.approx(parts, abs=1e-12)
        assert len(set(rewards.values())) == 1  # one team reward


def test_truncation_is_never_a_termination():
    env = transport(max_cycles=30)
    env.reset(seed=0)
    zero = {a: np.zeros(2, np.float32) for a in env.agents}
    for _ in range(1, 31):
        _, _, terms, truncs, _ = env.step(zero)
        assert not any(terms.values())
    assert all(truncs.values()) and env.agents == []


def test_nan_action_is_refused_and_physics_stays_finite():
    env = transport()
    env.reset(seed=0)
    actions = {a: np.zeros(2, np.float32) for a in env.agents}
    actions["robot_2"] = np.array([np.nan, 0.0], np.float32)
    with pytest.raises(ValueError, match="NaN"):
        env.step(actions)
    actions["robot_2"] = np.array([np.inf, 0.0], np.float32)
    with pytest.raises(ValueError, match="infinite"):
        env.step(actions)
    assert np.all(np.isfinite(env.sim.data.qpos)) and np.all(np.isfinite(env.state()))


def test_out_of_range_actions_are_clipped_and_counted():
    env = transport()
    env.reset(seed=0)
    actions = {a: np.zeros(2, np.float32) for a in env.agents}
    actions["robot_1"] = np.array([3.0, -2.0], np.float32)
    actions["robot_4"] = np.array([0.5, 1.5], np.float32)
    _, _, _, _, infos = env.step(actions)
    assert [infos[a]["action_clipped"] for a in env.possible_agents] == [0, 2, 0, 0, 1]
    v_wanted = env.sim.wheel_references(np.array([[env.robot.v_max, -env.robot.omega_max]]), "unicycle")
    assert np.all(np.abs(v_wanted) <= env.robot.wheel_speed_limit + 1e-12)


def test_unknown_keyword_and_bad_values_fail_loudly():
    with pytest.raises(ConfigError, match="transport_v0.n_robot"):
        transport(n_robot=4)
    with pytest.raises(ConfigError, match="transport_v0.preset"):
        transport(preset="icy")
    with pytest.raises(ConfigError, match="randomize.floor_friction"):
        transport(randomize={"floor_friction": (-1.0, 1.0)})
    with pytest.raises(ConfigError, match="Tracking-v0.max_distance"):
        gymnasium.make(TRACKING_ID, max_distance=-1.0)


def test_per_episode_randomization_is_drawn_from_the_seed():
    ranges = {"floor_friction": (0.2, 1.0), "payload_mass": (1.0, 8.0), "voltage_scale": (0.6, 1.0),
              "sensor_noise": (0.0, 0.01), "command_delay": (0.0, 0.2), "command_loss": (0.0, 0.3)}
    env = transport(randomize=ranges)
    drawn = [env.reset(seed=s)[1]["robot_0"]["conditions"] for s in (5, 6, 5)]
    assert drawn[0] == drawn[2] and drawn[0] != drawn[1]
    physics = drawn[0].physics
    assert env.sim.model.geom("floor").friction[0] == pytest.approx(physics.floor_friction)
    assert env.sim.model.body("payload/box").mass[0] == pytest.approx(physics.payload_mass)


def test_command_delay_and_loss_reach_the_robots():
    delayed = transport(effects={"command_delay": 0.3})
    delayed.reset(seed=0)
    forward = {a: np.array([1.0, 0.0], np.float32) for a in delayed.agents}
    for _ in range(3):
        delayed.step(forward)
    assert np.abs(delayed.sim.body_velocities()[:, 0]).max() < 0.02  # still the initial zeros
    delayed.step(forward)
    assert delayed.sim.body_velocities()[:, 0].min() > 0.05

    lossy = transport(effects={"command_loss": 1.0})
    lossy.reset(seed=0)
    _, _, _, _, infos = lossy.step(forward)
    assert all(info["command_lost"] for info in infos.values())
    assert np.abs(lossy.sim.body_velocities()[:, 0]).max() < 0.02


def test_kinematic_backend_has_no_box_but_the_same_api():
    env = transport(backend="kinematic", max_cycles=20)
    parallel_api_test(env, num_cycles=40)
    env.reset(seed=0)
    assert env.sim.payload_pose() is None


def test_transport_takes_its_task_from_a_scenario_file():
    from pathlib import Path

    from formation_mj.pipeline.scenario import load_scenario

    path = Path(__file__).resolve().parent.parent / "envs" / "transport_pentagon.toml"
    scenario = load_scenario(path)
    env = transport(scenario=str(path))
    assert env.possible_agents == [f"robot_{i}" for i in range(scenario.n_robots)]
    assert env.formation.radius == scenario.formation.radius
    np.testing.assert_allclose(env.formation.angles, scenario.formation.angles)
    assert env.reference.describe() == scenario.reference.describe()
    assert env.sim.model.body("payload/box").mass[0] == pytest.approx(scenario.conditions.payload_mass)
    # an explicit keyword still wins over the file
    assert transport(scenario=str(path), n_robots=3).possible_agents == ["robot_0", "robot_1", "robot_2"]
    with pytest.raises(ConfigError, match="no such scenario file"):
        transport(scenario="envs/missing.toml")


def test_carrying_the_box_to_the_end_beats_ending_early():
    """Every step is worth >= 0 (the alive bonus pays for the capped shaping costs) and a
    failure costs its weight: a policy that crashes loses against one that keeps going."""
    from formation_mj.envs import transport_v0
    from formation_mj.rl import evaluation, policies

    env = transport_v0.parallel_env(backend="kinematic", max_cycles=60)
    obs, _ = env.reset(seed=0)
    assert env.params["w_alive"] == 1.0
    controller = policies.make("s000_saturated_tracking", env)
    held = evaluation.evaluate(controller, episodes=1, seed=0)
    assert held["lengths"] == [60] and held["mean_return"] > 0.5 * 60  # measured 50.4
    # two robots driven into each other: the episode ends on a collision
    crash = transport_v0.parallel_env(backend="kinematic", max_cycles=60)
    crash.reset(seed=0)
    total, steps = 0.0, 0
    while crash.agents:
        actions = {a: np.array([1.0, 0.0]) if a in ("robot_0", "robot_1") else np.zeros(2)
                   for a in crash.agents}
        actions["robot_1"] = np.array([1.0, 1.0])
        _, rewards, terms, truncs, infos = crash.step(actions)
        total += rewards["robot_0"]
        steps += 1
        for value in (infos["robot_0"][f"reward_{name}"] for name in ("alive", "cap")):
            assert value >= 0.0
    assert steps < 60 and infos["robot_0"]["collision"]
    assert total < held["mean_return"] - 10.0
