"""follow_v0 (issue 10 §2): the leader–follower task passes the checks transport_v0 passes —
PettingZoo's parallel and AEC API tests, render, seeds, observations inside their spaces,
reward parts summing to the reward, truncation vs termination, refused input."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import api_test, parallel_api_test, render_test

import formation_mj.envs  # noqa: F401  (registers the ids)
from formation_mj.envs import FOLLOW_ID, follow_v0
from formation_mj.envs.presets import PRESETS
from formation_mj.errors import ConfigError


def follow(**kwargs):
    kwargs.setdefault("backend", "kinematic")
    return follow_v0.parallel_env(**kwargs)


def random_actions(env, rng):
    return {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}


def zeros(env):
    return {a: np.zeros(2, np.float32) for a in env.agents}


def rollout(env, seed, steps, actions_seed=0):
    env.reset(seed=seed)
    rng = np.random.default_rng(actions_seed)
    trace = []
    for _ in range(steps):
        if not env.agents:
            break
        trace.append(env.step(random_actions(env, rng)))
    return trace


# --- PettingZoo checkers -------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["kinematic", pytest.param("mujoco", marks=pytest.mark.slow)])
def test_parallel_api(backend):
    parallel_api_test(follow(backend=backend, max_cycles=60), num_cycles=120)


def test_aec_api():
    api_test(follow_v0.env(backend="kinematic", max_cycles=40), num_cycles=80, verbose_progress=False)


def test_render_rgb_array():
    render_test(lambda render_mode=None: follow_v0.env(render_mode=render_mode, max_cycles=5))
    env = follow_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8 and frame.std() > 5
    env.close()


def test_registered_for_pettingzoo_make():
    par = pettingzoo.make("parallel", FOLLOW_ID, n_followers=2, backend="kinematic")
    aec = pettingzoo.make("aec", FOLLOW_ID, n_followers=2, backend="kinematic")
    assert par.possible_agents == ["follower_0", "follower_1"] == aec.possible_agents
    assert par.metadata["name"] == "follow_v0"


def test_spaces_are_cached_and_docstring_has_the_tables():
    env = follow()
    assert env.observation_space("follower_0") is env.observation_space("follower_2")
    assert env.action_space("follower_1") is env.action_space("follower_1")
    doc = follow_v0.FollowEnv.__doc__
    for word in ("leader_range", "neighbour_seen", "w_alive", "leader_gains", "Kanayama", "(4.12)"):
        assert word in doc


# --- seeds ---------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["kinematic", pytest.param("mujoco", marks=pytest.mark.slow)])
def test_same_seed_same_trajectory_and_different_seeds_differ(backend):
    kwargs = dict(backend=backend, max_cycles=80, randomize={"floor_friction": (0.3, 1.0)},
                  effects={"command_delay": 0.1, "command_loss": 0.2, "message_delay": 0.1,
                           "message_loss": 0.2, "sensor_noise": 0.01, "sensor_dropout": 0.2})
    a = rollout(follow(**kwargs), seed=3, steps=80)
    b = rollout(follow(**kwargs), seed=3, steps=80)
    c = rollout(follow(**kwargs), seed=4, steps=80)
    assert len(a) == len(b) and len(a) > 10
    for (oa, ra, ta, tra, ia), (ob, rb, tb, trb, ib) in zip(a, b):
        assert all(np.array_equal(oa[k], ob[k]) for k in oa)
        assert ra == rb and ta == tb and tra == trb and ia == ib
    assert not np.array_equal(a[0][0]["follower_0"], c[0][0]["follower_0"])


def test_random_path_is_drawn_per_episode_and_a_table_is_fixed():
    env = follow()
    env.reset(seed=0)
    first = env.leader_pose(20.0)
    env.reset(seed=1)
    assert not np.allclose(first, env.leader_pose(20.0))
    env = follow(leader={"kind": "unicycle", "v": 0.1, "omega": 0.0, "pose": [1.0, 2.0, 0.0]})
    env.reset(seed=0)
    np.testing.assert_allclose(env.leader_pose(10.0), [2.0, 2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(env.poses[0], [1.0, 2.0, 0.0])


def test_leader_tracks_its_reference():
    env = follow(max_cycles=200)
    env.reset(seed=5)
    errors = []
    while env.agents:
        env.step(zeros(env))
        errors.append(np.hypot(*(env.poses[0, :2] - env.leader_pose(env.t)[:2])))
    assert max(errors) < 0.02


def test_copies_go_on_as_the_original():
    env = follow(max_cycles=40)
    rollout(env, seed=2, steps=10)
    twin, clone = copy.deepcopy(env), pickle.loads(pickle.dumps(env))
    act = {a: np.array([0.5, 0.1], np.float32) for a in env.agents}
    outs = [e.step(act)[0]["follower_1"] for e in (env, twin, clone)]
    assert np.array_equal(outs[0], outs[1]) and np.array_equal(outs[0], outs[2])


# --- observations, reward, episode end -----------------------------------------------------
@pytest.mark.parametrize("preset", list(PRESETS))
@pytest.mark.parametrize("backend", ["kinematic", pytest.param("mujoco", marks=pytest.mark.slow)])
def test_observations_stay_in_their_spaces(preset, backend):
    env = follow(preset=preset, backend=backend, max_cycles=100,
                 randomize={"sensor_noise": (0.0, 0.05), "command_delay": (0.0, 0.2),
                            "command_loss": (0.0, 0.3), "message_delay": (0.0, 0.2),
                            "message_loss": (0.0, 0.3), "sensor_dropout": (0.0, 0.3)})
    space, state_space = env.observation_space("follower_0"), env.state_space
    rng = np.random.default_rng(1)
    steps, episode = 0, 0
    while steps < 300:
        obs, _ = env.reset(seed=episode)
        episode += 1
        assert all(space.contains(o) for o in obs.values())
        while env.agents and steps < 300:
            obs, *_ = env.step(random_actions(env, rng))
            steps += 1
            for o in obs.values():
                assert o.dtype == np.float32 and space.contains(o)
            assert state_space.contains(env.state())


def test_observation_fields_mean_what_they_say():
    env = follow(start_noise=(0.0, 0.0), start_lag=0.0, leader={"kind": "line", "v": 0.1})
    obs, _ = env.reset(seed=0)
    layout = env.observation_layout
    o = obs["follower_0"]
    assert o[layout.index("leader_range")] == pytest.approx(0.4, abs=1e-6)
    assert o[layout.index("leader_bearing")] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(o[layout.slice("place_error")], 0.0, atol=1e-6)
    np.testing.assert_allclose(o[layout.slice("neighbours")][:2], [0.4, 0.0], atol=1e-6)
    for _ in range(3):
        obs, *_ = env.step(zeros(env))
    # follower_0 receives the leader's measured speed (no delay in the nominal preset)
    assert obs["follower_0"][layout.index("leader_v")] == pytest.approx(0.1, abs=0.02)
    assert obs["follower_1"][layout.index("leader_v")] == pytest.approx(0.0, abs=1e-6)


def test_team_reward_is_the_sum_of_its_parts():
    env = follow(max_cycles=60)
    for _obs, rewards, _terms, _truncs, infos in rollout(env, seed=0, steps=60):
        for agent, info in infos.items():
            parts = sum(v for k, v in info.items() if k.startswith("reward_"))
            assert rewards[agent] == pytest.approx(parts, abs=1e-12)
            assert rewards[agent] >= -env.params["w_collision"] - env.params["w_diverged"]
        assert len(set(rewards.values())) == 1
    names = {k[7:] for k in infos["follower_0"] if k.startswith("reward_")}
    assert names == {name for name, _ in follow_v0.REWARD_TERMS}


def test_truncation_at_max_cycles_is_not_termination():
    env = follow(max_cycles=25)
    env.reset(seed=0)
    for _ in range(25):
        _, _, terms, truncs, _ = env.step(zeros(env))
        assert not any(terms.values())
    assert all(truncs.values()) and env.agents == []
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step({})


@pytest.mark.parametrize("backend", ["kinematic", pytest.param("mujoco", marks=pytest.mark.slow)])
def test_driving_into_the_leader_is_a_collision_and_terminates(backend):
    env = follow(backend=backend, leader={"kind": "line", "v": 0.05}, max_cycles=200)
    env.reset(seed=0)
    act = zeros(env)
    act["follower_0"] = np.array([1.0, 0.0], np.float32)
    for _ in range(200):
        _, rewards, terms, truncs, infos = env.step(act)
        if any(terms.values()):
            break
    assert all(terms.values()) and not any(truncs.values())
    assert infos["follower_0"]["collision"] and infos["follower_0"]["reward_collision"] == -10.0
    assert env.agents == []


# --- refused input -------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, field", [
    ({"n_follower": 3}, "follow_v0.n_follower"),
    ({"n_followers": 0}, "follow_v0.n_followers"),
    ({"l_d": [0.4, 0.5]}, "follow_v0.l_d"),
    ({"l_d": -1.0}, "follow_v0.l_d"),
    ({"psi_d": "behind"}, "follow_v0.psi_d"),
    ({"leader": "circle"}, "follow_v0.leader"),
    ({"leader": {"kind": "line"}}, "follow_v0.leader.v"),
    ({"path_speed": (0.2, 0.1)}, "follow_v0.path_speed"),
    ({"preset": "icy"}, "follow_v0.preset"),
    ({"backend": "warp"}, "follow_v0.backend"),
])
def test_bad_keywords_are_config_errors_naming_them(kwargs, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        follow(**kwargs)


@pytest.mark.parametrize("bad, message", [
    (np.zeros(3), r"shape \(2,\)"), (np.array(["1", "0"]), "real numbers"),
    (np.array([np.nan, 0.0]), "NaN"), (np.array([np.inf, 0.0]), "infinite"),
])
def test_bad_actions_are_refused(bad, message):
    env = follow()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step({**zeros(env), "follower_1": bad})
    with pytest.raises(ValueError, match="unknown agent 'robot_0'"):
        env.step({**zeros(env), "robot_0": np.zeros(2)})
    with pytest.raises(ValueError, match="no action for follower_2"):
        env.step({"follower_0": np.zeros(2), "follower_1": np.zeros(2)})
    assert env.steps == 0
    with pytest.raises(RuntimeError, match=r"step\(\) before reset\(\)"):
        follow().step({})


def test_out_of_range_actions_are_clipped_and_counted():
    env = follow()
    env.reset(seed=0)
    act = zeros(env)
    act["follower_0"] = np.array([5.0, -5.0], np.float32)
    _, _, _, _, infos = env.step(act)
    assert [infos[a]["action_clipped"] for a in env.possible_agents] == [2, 0, 0]
    np.testing.assert_allclose(env.sim.body_velocities()[1], [env.robot.v_max, -env.robot.omega_max])


# --- a leader-follower controller as a policy ----------------------------------------------
def _episode(env, seed, policy=None):
    from formation_mj.rl import policies

    obs, infos = env.reset(seed=seed)
    if policy is not None:
        policy = policies.make(policy, env)
        policy.reset(obs, infos)
    rng = np.random.default_rng(seed)
    total, errors, ended = 0.0, [], False
    while env.agents:
        actions = policy.act(obs, infos) if policy is not None else random_actions(env, rng)
        obs, rewards, terms, truncs, infos = env.step(actions)
        total += rewards["follower_0"]
        errors.append(np.mean([info["place_error"] for info in infos.values()]))
        ended = any(terms.values())
    return total, float(np.mean(errors)), ended


@pytest.mark.parametrize("backend", ["kinematic", pytest.param("mujoco", marks=pytest.mark.slow)])
def test_s001_lpsi_keeps_the_chain_far_better_than_random_actions(backend):
    for seed in (0, 1):
        ret, error, ended = _episode(follow(backend=backend, max_cycles=300), seed, "s001_lpsi")
        rand_ret, rand_error, _ = _episode(follow(backend=backend, max_cycles=300), seed)
        assert not ended and ret > 240 and error < 0.1  # measured: ≈ 258-261, ≈ 0.065-0.077 m
        assert rand_error > 5 * error and rand_ret < ret - 150  # random: ≈ 0.69 m, ≈ 54


def test_controllers_of_another_family_or_task_are_refused():
    from formation_mj.rl import policies

    with pytest.raises(ConfigError, match="s001_ll keeps the 'll' formation family, the env's is 'lpsi'"):
        policies.make("s001_ll", follow())
    with pytest.raises(ConfigError, match="'s000_saturated_tracking' does not act in follow_v0"):
        policies.make("s000_saturated_tracking", follow())
