"""The edges of the environments' API (issue 7 sections 1, 8, 9): bad actions, calls before
reset, bad keywords, the human render mode off-screen, physics divergence ending an episode,
and the one observation layout both the environments and `ControllerPolicy` read."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

import formation_mj.envs  # noqa: F401  (registers the ids)
from formation_mj.envs import TRACKING_ID, transport_v0
from formation_mj.envs.common import has_display
from formation_mj.envs.tracking_v0 import TrackingEnv
from formation_mj.errors import ConfigError
from formation_mj.maths import to_body_frame, wrap_angle
from formation_mj.rl import policies


def transport(**kwargs):
    return transport_v0.parallel_env(**kwargs)


def zeros(env):
    return {a: np.zeros(2, np.float32) for a in env.agents}


# --- actions -------------------------------------------------------------------------------
def test_transport_refuses_actions_for_unknown_agents_even_nan():
    env = transport(backend="kinematic")
    env.reset(seed=0)
    for extra in ("robot_9", "robot_0 ", 3):
        with pytest.raises(ValueError, match=r"transport_v0: action for unknown agent.*robot_0, robot_1"):
            env.step({**zeros(env), extra: np.array([np.nan, 0.0])})
    assert env.steps == 0  # refused before anything moved


@pytest.mark.parametrize("bad, message", [
    (np.zeros((1, 2)), r"shape \(2,\), got \(1, 2\)"),
    (np.zeros((2, 1)), r"shape \(2,\), got \(2, 1\)"),
    (np.zeros(3), r"shape \(2,\), got \(3,\)"),
    (0.5, r"shape \(2,\), got \(\)"),
    (np.array(["1", "0"]), "real numbers"),
    (np.array([1 + 1j, 0.0]), "real numbers"),
    (np.array([True, False]), "real numbers"),
    ([None, 0.0], "real numbers"),
])
def test_both_envs_refuse_actions_of_the_wrong_shape_or_type(bad, message):
    env = transport(backend="kinematic")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=f"transport_v0: action of robot_1 .*{message}"):
        env.step({**zeros(env), "robot_1": bad})
    tracking = TrackingEnv(backend="kinematic")
    tracking.reset(seed=0)
    with pytest.raises(ValueError, match=f"Tracking-v0: action .*{message}"):
        tracking.step(bad)


def test_huge_finite_actions_are_clipped_not_called_infinite():
    env = transport(backend="kinematic")
    env.reset(seed=0)
    actions = zeros(env)
    actions["robot_0"] = np.array([1e308, -1e308])
    actions["robot_3"] = np.array([np.finfo(np.float32).max, 0.0], np.float32)
    _, _, _, _, infos = env.step(actions)
    assert [infos[a]["action_clipped"] for a in env.possible_agents] == [2, 0, 0, 1, 0]
    np.testing.assert_array_equal(env.sim.body_velocities()[0], [env.robot.v_max, -env.robot.omega_max])
    tracking = TrackingEnv(backend="kinematic")
    tracking.reset(seed=0)
    _, _, _, _, info = tracking.step(np.array([1e308, 1e308]))
    assert info["action_clipped"] == 2 and np.isfinite(info["reward_control"])
    # a real NaN or infinity is still refused
    with pytest.raises(ValueError, match="NaN or infinite"):
        tracking.step(np.array([np.inf, 0.0]))


def test_an_env_is_freed_when_dropped():
    """The cached spaces must not keep the env (its MuJoCo model and data) alive."""
    import gc
    import weakref

    env = transport(n_robots=2)
    env.reset(seed=0)
    assert env.observation_space("robot_0") is env.observation_space("robot_1")
    assert env.action_space("robot_0") is env.action_space("robot_0")
    alive = weakref.ref(env)
    del env
    gc.collect()
    assert alive() is None


# --- calls before reset --------------------------------------------------------------------
def test_calls_before_reset_say_so():
    env = transport(backend="kinematic")
    with pytest.raises(RuntimeError, match=r"transport_v0: step\(\) before reset\(\)"):
        env.step({})
    with pytest.raises(RuntimeError, match=r"transport_v0: state\(\) before reset\(\)"):
        env.state()
    with pytest.raises(RuntimeError, match=r"Tracking-v0: step\(\) before reset\(\)"):
        TrackingEnv(backend="kinematic").step(np.zeros(2))
    # after an episode ended the message is the other one
    env = transport(backend="kinematic", max_cycles=1)
    env.reset(seed=0)
    env.step(zeros(env))
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step({})


# --- keywords ------------------------------------------------------------------------------
@pytest.mark.parametrize("make, name", [(transport, "transport_v0"),
                                        (lambda **kw: gymnasium.make(TRACKING_ID, **kw), "Tracking-v0")])
@pytest.mark.parametrize("value", [5, "0.1", (0.1,), (0.1, 0.2, 0.3), (0.1, None)])
def test_start_noise_of_the_wrong_type_is_a_config_error(make, name, value):
    with pytest.raises(ConfigError, match=f"{name}.start_noise"):
        make(backend="kinematic", start_noise=value)


@pytest.mark.parametrize("make, name", [(transport, "transport_v0"), (TrackingEnv, "Tracking-v0")])
def test_bad_randomize_bounds_and_conditions_name_the_env_and_the_field(make, name):
    with pytest.raises(ConfigError, match=rf"{name}.randomize.floor_friction\[0\]: expected a number"):
        make(backend="kinematic", randomize={"floor_friction": ("a", 1.0)})
    with pytest.raises(ConfigError, match=rf"{name}.conditions.floor_friction: -1 is outside"):
        make(backend="kinematic", conditions={"floor_friction": -1})


@pytest.mark.skipif(has_display(), reason="checks the message on a machine without a display")
@pytest.mark.parametrize("make", [lambda: transport(render_mode="human"),
                                  lambda: gymnasium.make(TRACKING_ID, render_mode="human")])
def test_human_render_mode_without_a_display_says_so_in_both_envs(make):
    env = make()
    with pytest.raises(RuntimeError, match="render_mode='human' needs a display"):
        env.reset(seed=0)


def test_tracking_rgb_array_list_still_gets_gymnasiums_render_collection():
    env = gymnasium.make(TRACKING_ID, backend="kinematic", render_mode="rgb_array_list")
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    frames = env.render()
    assert len(frames) == 2 and frames[0].shape == (480, 640, 3) and frames[1].std() > 5
    env.close()


# --- physics divergence ends the episode ---------------------------------------------------
def _blow_up_wheel(sim):
    """A real divergence in real MuJoCo: a wheel spinning at 10⁶ rad/s makes the next physics
    step's accelerations explode (MuJoCo warns mjWARN_BADQACC)."""
    sim.data.qvel[sim.model.joint("robot_0/left_wheel").dofadr[0]] = 1e6


def _assert_same_rollout(a, b, steps, actions):
    for k in range(steps):
        ra, rb = a.step(actions(a, k)), b.step(actions(b, k))
        for x, y in zip(ra, rb):
            assert data_equivalence(x, y, exact=True), k


def test_transport_divergence_terminates_every_agent_with_the_reason_and_resets_clean():
    env = transport(max_cycles=50)
    obs, _ = env.reset(seed=1)
    for _ in range(3):
        obs, *_ = env.step(zeros(env))
    _blow_up_wheel(env.sim)
    after, rewards, terms, truncs, infos = env.step(zeros(env))
    assert all(terms.values()) and not any(truncs.values()) and env.agents == []
    space = env.observation_space("robot_0")
    for agent in env.possible_agents:
        # the last good observation: finite and in its space
        np.testing.assert_array_equal(after[agent], obs[agent])
        assert space.contains(after[agent])
        info = infos[agent]
        assert isinstance(info["diverged"], str) and info["diverged"]
        assert info["diverged_step"] > 0 and 0.3 <= info["diverged_time"] <= 0.4
        assert info["reward_diverged"] == -env.params["w_diverged"]
        assert rewards[agent] == pytest.approx(sum(v for k, v in info.items() if k.startswith("reward_")))
    assert np.all(np.isfinite(env.state())) and env.state_space.contains(env.state())
    # the next reset gives a clean simulator: the same episode as a fresh env's
    env.reset(seed=4)
    fresh = transport(max_cycles=50)
    fresh.reset(seed=4)
    rng = np.random.default_rng(0)
    table = rng.uniform(-1, 1, (20, 5, 2)).astype(np.float32)
    _assert_same_rollout(env, fresh, 20, lambda e, k: dict(zip(e.possible_agents, table[k])))
    assert all(info["diverged"] is None for info in env.step(zeros(env))[4].values())


def test_tracking_divergence_terminates_with_the_reason_and_resets_clean():
    env = gymnasium.make(TRACKING_ID)
    obs, _ = env.reset(seed=2)
    obs, *_ = env.step(np.zeros(2, np.float32))
    _blow_up_wheel(env.unwrapped.sim)
    after, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert terminated and not truncated
    np.testing.assert_array_equal(after, obs)
    assert env.observation_space.contains(after)
    assert isinstance(info["diverged"], str) and info["diverged"]
    assert info["reward_diverged"] == -env.unwrapped.params["w_diverged"]
    assert reward == pytest.approx(sum(v for k, v in info.items() if k.startswith("reward_")))
    with pytest.raises(RuntimeError, match="diverged.*reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=5)
    fresh = gymnasium.make(TRACKING_ID)
    fresh.reset(seed=5)
    _assert_same_rollout(env, fresh, 20, lambda e, k: np.array([0.5, np.sin(k)], np.float32))


def test_a_divergence_does_not_stop_the_training_vector():
    import functools

    from formation_mj.rl.training import make_transport_env
    from formation_mj.rl.vec_env import make_parallel_vec_env

    venv = make_parallel_vec_env(functools.partial(make_transport_env, n_robots=3, max_cycles=40),
                                 n_copies=2, seed=0)
    try:
        venv.reset()
        actions = np.zeros((6, 2), np.float32)
        venv.step(actions)
        _blow_up_wheel(venv.get_attr("sim", indices=[3])[0])  # copy 1
        obs, rewards, dones, infos = venv.step(actions)
        assert list(dones) == [False] * 3 + [True] * 3
        assert all(info["diverged"] and not info["TimeLimit.truncated"] for info in infos[3:])
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rewards))
        for _ in range(5):  # the copy was reset and steps on
            obs, rewards, dones, infos = venv.step(actions)
        assert not dones.any() and all(info["diverged"] is None for info in infos)
    finally:
        venv.close()


# --- one observation layout ----------------------------------------------------------------
def test_transport_observation_fields_are_their_definitions():
    """Each named slice of the observation holds what its layout row says, computed here
    from the simulator's readers (float32, bit for bit)."""
    env = transport(max_cycles=20)
    env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step({a: np.array([0.6, 0.3], np.float32) for a in env.agents})
    layout = env.observation_layout
    poses, velocities = env.sim.robot_poses(), env.sim.body_velocities()
    leader = env.leader_pose(env.t)
    places = env.formation.targets(leader)
    box_pose = env.sim.payload_pose()
    for i, agent in enumerate(env.possible_agents):
        o, theta = obs[agent], poses[i, 2]
        expect = {
            "place_error": to_body_frame(places[i] - poses[i, :2], theta),
            "heading_error": wrap_angle(leader[2] - theta),
            "v": velocities[i, 0], "omega": velocities[i, 1],
            "leader_velocity": to_body_frame(env.reference.velocity(env.t), theta),
            "payload_offset": to_body_frame(box_pose[:2] - poses[i, :2], theta),
            "payload_tilt": env.sim.payload_tilt(),
        }
        for name, value in expect.items():
            np.testing.assert_allclose(o[layout.slice(name)], np.ravel(value).astype(np.float32),
                                       rtol=0, atol=2e-7, err_msg=name)
        others = np.delete(poses[:, :2], i, axis=0) - poses[i, :2]
        nearest = others[np.argsort(np.einsum("ij,ij->i", others, others))[:env.k]]
        np.testing.assert_allclose(o[layout.slice("neighbours")],
                                   to_body_frame(nearest, theta).ravel().astype(np.float32), atol=2e-7)
    assert layout.size == env.observation_space("robot_0").shape[0]
    np.testing.assert_array_equal(layout.low, env.observation_space("robot_0").low)


def test_layout_slices_tile_the_vector_and_write_the_docstring_table():
    env = transport(backend="kinematic", k_neighbors=3)
    layout = env.observation_layout
    covered = np.concatenate([np.arange(layout.size)[layout.slice(f.name)] for f in layout.fields])
    np.testing.assert_array_equal(covered, np.arange(layout.size))
    assert layout.index("heading_error") == layout.slice("heading_error").start
    with pytest.raises(KeyError, match="no field 'heading'.*place_error"):
        layout.slice("heading")
    with pytest.raises(ValueError, match="place_error has 2 elements"):
        layout.index("place_error")
    assert transport_v0.observation_layout(2).table() in transport_v0.TransportEnv.__doc__
    tracking = TrackingEnv(backend="kinematic")
    assert tracking.observation_layout.table() in TrackingEnv.__doc__


def test_controller_policy_decodes_observations_with_the_envs_layout():
    """With ``source="observations"`` the poses rebuilt from each robot's own observation
    are the simulator's (float32 rounding), on both envs."""
    env = transport(backend="kinematic", max_cycles=30, k_neighbors=1)
    policy = policies.make("s000_saturated_tracking", env, source="observations")
    obs, infos = env.reset(seed=3)
    policy.reset(obs, infos)
    for _ in range(10):
        obs, _, _, _, infos = env.step(policy.act(obs, infos))
        seen = policy.observe(obs, infos)
        np.testing.assert_allclose(seen.poses[:, :2], env.sim.robot_poses()[:, :2], atol=2e-6)
        np.testing.assert_allclose(seen.poses[:, 2], env.sim.robot_poses()[:, 2], atol=2e-6)
        np.testing.assert_allclose(seen.velocities, env.sim.body_velocities(), atol=1e-6)
    tracking = TrackingEnv(backend="kinematic")
    policy = policies.make("s000_saturated_tracking", tracking)
    obs, info = tracking.reset(seed=1)
    policy.reset(obs, info)
    for _ in range(10):
        obs, _, _, _, info = tracking.step(policy.act(obs, info))
        seen = policy.observe(obs, info)
        np.testing.assert_allclose(seen.poses[0], tracking.sim.robot_poses()[0], atol=2e-6)


def test_an_evaluated_episode_that_diverges_says_so_and_keeps_the_last_good_state():
    """evaluate() names a divergence as the episode's end and takes the final state from
    the last record, not from the blown-up simulator."""
    from formation_mj.rl import evaluation

    class BlowsUpAtStep3(policies.ControllerPolicy):
        def act(self, observations, infos):
            self.calls = getattr(self, "calls", 0) + 1
            if self.calls == 4:
                _blow_up_wheel(self.env.sim)
            return super().act(observations, infos)

    env = transport(max_cycles=50)
    base = policies.make("s000_saturated_tracking", env)
    policy = BlowsUpAtStep3(env, base.controller, base.params)
    episode = evaluation.evaluate(policy, episodes=1, seed=0)["per_episode"][0]
    assert episode["end"] == "diverged" and episode["terminated"] and episode["length"] == 4
    assert isinstance(episode["diverged"], str) and episode["diverged"]
    records = episode["records"]
    np.testing.assert_array_equal(records["final_pose"], records["pose"][-1])
    assert np.abs(records["final_pose"][:, :2]).max() < 5.0  # a place on the circle, not garbage
    assert episode["metrics"]["payload_dropped"] is False
