"""Analytical controllers as policies (formation_mj.rl.policies) and the evaluation helper
(formation_mj.rl.evaluation), on the real environments.

Numbers measured with the seed 000 virtual-structure policy (Burger gains of
envs/transport_pentagon.toml) on transport_v0's defaults (five Burgers, circle R = 2 m,
T = 200 s, 300 steps of 0.1 s), evaluation ``rms_error`` = RMS place error over the last
half, seeds 0-4:

=====================  =========================================  ===============
preset                 rms_error [m] (seeds 0, 1, 2, 3, 4)         payload
=====================  =========================================  ===============
nominal                0.186, 0.185, 0.185, 0.186, 0.186           held, truncated
saturated              0.187, 0.185, 0.186, 0.186, 0.186           held, truncated
slippery               0.783, 0.877, 0.768, 0.757, 0.707           held, truncated
slippery+saturated     0.808, 0.887, 0.819, 0.806, 0.776           held, truncated
=====================  =========================================  ===============

Nominal is law (7)'s equilibrium lag D* ≈ 0.18 m (transport_pentagon.toml). On μ = 0.05 the
robots crawl (max |v| 0.042 m/s against the 0.063 m/s the leader runs) and fall behind.

Tracking-v0 defaults (mujoco, 400 steps), seeds 0-2: controller returns −136, −125, −132
(never terminated); uniform random actions −313, −347, −523 (two of three terminated early,
farther than 2 m).
"""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

from formation_mj.envs import transport_v0
from formation_mj.physics.robots import ROBOTS
from formation_mj.rl import policies
from formation_mj.rl.evaluation import _episode_metrics, as_json, evaluate, make_env

CTRL = "s000_saturated_tracking"

# Measured maxima/minima above, and the margins asserted (well inside them).
NOMINAL_RMS = (0.15, 0.22)  # measured 0.185 … 0.186
WORSE_BY = 0.3  # [m] slippery+saturated − nominal, measured ≥ 0.59 per seed
WORSE_RATIO = 2.5  # measured ≥ 4.1 per seed


class RandomPolicy(policies.Policy):
    """Uniform random actions from a generator seeded once (so evaluations repeat)."""

    uses = "nothing"

    def __init__(self, env, seed: int = 0):
        super().__init__(env)
        self.rng = np.random.default_rng(seed)

    def reset(self, observations, infos):
        pass

    def act(self, observations, infos):
        return self.task.pack(self.rng.uniform(-1.0, 1.0, (self.task.n, 2)))


# --- fast: no contact physics ----------------------------------------------------------
def test_default_gains_satisfy_seed000_conditions_for_every_robot():
    for name in ROBOTS:
        env = make_env("tracking", robot=name, backend="kinematic")
        policy = policies.make(CTRL, env)
        report = policy.feasibility
        for eq in ("seed 000 (9)", "seed 000 (10)"):
            assert report[eq].holds, (name, report.format())
        wheel = [c for c in report.conditions if "wheel speed limit" in c.name]
        assert wheel and all(c.holds for c in wheel), (name, report.format())
        env.close()
    env = transport_v0.parallel_env(backend="kinematic")
    assert policies.make(CTRL, env).params == policies.PENTAGON_BURGER_GAINS
    assert policies.make(CTRL, env, eta_v=3.0).params["eta_v"] == 3.0


def test_s000_small_rule_gives_table1_limits():
    gains = policies.s000_default_gains(ROBOTS["s000_small"])
    assert gains["v_max"] == pytest.approx(0.52) and gains["omega_max"] == pytest.approx(11.5)


def test_bad_names_and_params_raise():
    env = transport_v0.parallel_env(backend="kinematic")
    with pytest.raises(ValueError, match="unknown controller"):
        policies.make("nope", env)
    with pytest.raises(ValueError, match="policy.s000_saturated_tracking.gain"):
        policies.make(CTRL, env, gain=1.0)
    with pytest.raises(TypeError, match="not a formation_mj environment"):
        policies.make(CTRL, gymnasium.make("CartPole-v1"))


def test_actions_are_clipped_scaled_commands_and_sources_agree():
    env = transport_v0.parallel_env(backend="kinematic", max_cycles=80)
    by_state = policies.make(CTRL, env)
    by_obs = policies.make(CTRL, env, source="observations")
    obs, infos = env.reset(seed=3)
    by_state.reset(obs, infos)
    by_obs.reset(obs, infos)
    while env.agents:
        actions = by_state.act(obs, infos)
        by_obs.act(obs, infos)
        cmd = by_state.last_command
        expect = np.clip(cmd / env.limits, -1, 1)
        for i, agent in enumerate(env.possible_agents):
            assert actions[agent].dtype == np.float32 and env.action_space(agent).contains(actions[agent])
            np.testing.assert_allclose(actions[agent], expect[i], atol=1e-6)
        # the same poses rebuilt from each robot's own observation (float32 rounding only)
        np.testing.assert_allclose(by_obs.last_command, cmd, atol=1e-4)
        obs, _, _, _, infos = env.step(actions)


def test_payload_drop_that_ends_an_episode_counts():
    """The env terminates in the state where the box dropped; evaluation must see it."""
    t = np.arange(3) * 0.1
    pose = np.zeros((3, 2, 3))
    box = np.tile([0.0, 0.0, 0.24, 1.0, 0.0, 0.0, 0.0], (3, 1))
    records = {"t": t, "pose": pose, "target": np.zeros((3, 2, 2)), "cmd": np.zeros((3, 2, 2)),
               "vel": np.zeros((3, 2, 2)), "saturated": np.zeros((3, 2, 2), bool),
               "payload_pose": box, "payload_tilt": np.zeros(3),
               "final_t": np.array(0.3), "final_pose": np.zeros((2, 3)),
               "final_payload_pose": np.array([0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0]),
               "final_payload_tilt": np.array(0.0)}
    m = _episode_metrics(records, (0, 1))
    assert m["payload_dropped"] and m["payload_drop_time"] == pytest.approx(0.3)


@pytest.mark.slow
def test_from_sb3_untrained_ppo_acts_inside_the_spaces():
    import stable_baselines3 as sb3

    tracking = make_env("tracking", backend="kinematic")
    model = sb3.PPO("MlpPolicy", tracking, seed=0, device="cpu", n_steps=64, batch_size=64)
    result = evaluate(model, "tracking", episodes=1, seed=0, env_kwargs={"backend": "kinematic"},
                      max_steps=100)
    acts = result["per_episode"][0]["records"]["action"]
    assert acts.shape == (100, 1, 2) and np.all(np.abs(acts) <= 1.0)
    policy = policies.from_sb3(model, tracking)
    obs, info = tracking.reset(seed=1)
    policy.reset(obs, info)
    action = policy.act(obs, info)
    assert tracking.action_space.contains(action)
    np.testing.assert_allclose(policy.last_command[0], action * tracking.unwrapped.limits, rtol=1e-6)

    # Transport: one model for every robot (parameter sharing), built on the agent's spaces.
    env = transport_v0.parallel_env(backend="kinematic", max_cycles=40)

    class Spaces(gymnasium.Env):
        observation_space = env.observation_space("robot_0")
        action_space = env.action_space("robot_0")

        def reset(self, *, seed=None, options=None):
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, False, True, {}

    shared = sb3.PPO("MlpPolicy", Spaces(), seed=0, device="cpu", n_steps=64, batch_size=64)
    policy = policies.from_sb3(shared, env, deterministic=False)
    steps = 0
    for seed in range(3):
        obs, infos = env.reset(seed=seed)
        policy.reset(obs, infos)
        while env.agents:
            actions = policy.act(obs, infos)
            assert set(actions) == set(env.agents)
            assert all(env.action_space(a).contains(actions[a]) for a in actions)
            obs, _, _, _, infos = env.step(actions)
            steps += 1
    assert steps >= 3


# --- MuJoCo ----------------------------------------------------------------------------
@pytest.mark.slow
def test_virtual_structure_policy_holds_payload_nominal_and_degrades_slippery_saturated():
    seeds = 3
    nominal = evaluate(CTRL, "transport", episodes=seeds, seed=0)
    rough = evaluate(CTRL, "transport", episodes=seeds, seed=0,
                     env_kwargs={"preset": "slippery+saturated"})
    for e in nominal["per_episode"]:
        m = e["metrics"]
        # the whole default episode: never terminated, truncated at the step limit
        assert e["length"] == 300 and e["truncated"] and not e["terminated"], e["end"]
        assert not m["payload_dropped"] and m["payload_drop_time"] is None
        assert m["payload_max_tilt"] < 0.05 and m["payload_final_offset"] < 0.05
        assert NOMINAL_RMS[0] < m["rms_error"] < NOMINAL_RMS[1], m["rms_error"]
        assert m["max_error"] < 0.26  # measured 0.227 … 0.228
    for a, b in zip(nominal["per_episode"], rough["per_episode"]):
        worse, base = b["metrics"]["rms_error"], a["metrics"]["rms_error"]
        assert worse > base + WORSE_BY and worse > WORSE_RATIO * base, (base, worse)
        assert b["return"] < a["return"] - 50.0  # measured −172 … −189 against −54 … −55
    assert rough["mean_saturated_fraction"] > 0.5 > nominal["mean_saturated_fraction"]


@pytest.mark.slow
def test_tracking_policy_beats_random_actions():
    ctrl = evaluate(CTRL, "tracking", episodes=3, seed=0)
    rand = evaluate(RandomPolicy, "tracking", episodes=3, seed=0)
    assert ctrl["terminated"] == 0 and ctrl["lengths"] == [400, 400, 400]
    # measured −131 mean against −394 (random episodes also end early, which shortens
    # their sums): the controller costs less than half of random in total and per step
    assert ctrl["mean_return"] > 0.5 * rand["mean_return"], (ctrl["returns"], rand["returns"])
    per_step = lambda r: np.mean(np.array(r["returns"]) / np.array(r["lengths"]))  # noqa: E731
    assert per_step(ctrl) > 0.5 * per_step(rand)
    assert ctrl["mean_rms_error"] < 0.45  # measured 0.35 (law (7)'s lag at v_max = 0.12)


@pytest.mark.slow
def test_evaluation_is_bit_identical_for_the_same_seed():
    kw = {"max_cycles": 60,
          "randomize": {"floor_friction": (0.3, 1.0), "payload_mass": (1.0, 4.0),
                        "sensor_noise": (0.0, 0.01)}}
    a = evaluate(CTRL, "transport", episodes=2, seed=7, env_kwargs=kw)
    b = evaluate(CTRL, "transport", episodes=2, seed=7, env_kwargs=kw)
    for ea, eb in zip(a["per_episode"], b["per_episode"]):
        assert ea["records"].keys() == eb["records"].keys()
        for key in ea["records"]:
            assert np.array_equal(ea["records"][key], eb["records"][key]), key
        assert ea["return"] == eb["return"]
    assert as_json(a) == as_json(b)
    assert a["returns"][0] != a["returns"][1]  # different seeds differ
    # Episode j is the one of seed S + j whatever ran before it in the env (randomizing
    # payload_mass is left out here: see the report on sim.apply_conditions).
    kw["randomize"].pop("payload_mass")
    two = evaluate(CTRL, "transport", episodes=2, seed=7, env_kwargs=kw)
    one = evaluate(CTRL, "transport", episodes=1, seed=8, env_kwargs=kw)
    for key, value in one["per_episode"][0]["records"].items():
        assert np.array_equal(value, two["per_episode"][1]["records"][key]), key


@pytest.mark.slow
def test_an_episode_saves_as_mp4(tmp_path):
    import imageio.v3 as iio

    from formation_mj.envs import transport_v0
    from formation_mj.rl.evaluation import run_episode
    from formation_mj.rl.policies import make

    env = transport_v0.parallel_env(max_cycles=20)
    episode = run_episode(make("s000_saturated_tracking", env), seed=0, video=tmp_path / "episode.mp4")
    frames = iio.imread(tmp_path / "episode.mp4")
    assert episode["length"] == 20
    assert frames.shape == (21, 480, 640, 3)  # the reset state and one frame per step
    assert frames[-1].std() > 5


@pytest.mark.parametrize("kind", ["controller", "follow", "model"])
def test_act_before_reset_names_act(kind):
    from formation_mj.envs import follow_v0, transport_v0
    from formation_mj.rl.policies import from_sb3, make

    if kind == "follow":
        env = follow_v0.parallel_env(backend="kinematic")
        policy = make("s001_lpsi", env)
    else:
        env = transport_v0.parallel_env(backend="kinematic")
        if kind == "controller":
            policy = make("s000_saturated_tracking", env)
        else:
            class Zero:
                def predict(self, obs, deterministic=True):
                    return np.zeros((len(obs), 2), np.float32), None

            policy = from_sb3(Zero(), env)
    obs, infos = env.reset(seed=0)
    with pytest.raises(RuntimeError, match=r"act\(\) before reset\(\)"):
        policy.act(obs, infos)
    policy.reset(obs, infos)
    policy.act(obs, infos)
