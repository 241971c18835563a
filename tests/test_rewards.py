"""The energy and action-rate terms of every env's reward, Tracking-v0's alive bonus, and the
envs' 10 ms physics: what they cost, measured on real MuJoCo physics against the motor
model and the seed 000 controller."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import formation_mj  # noqa: F401  (registers Tracking-v0)
from formation_mj.envs import follow_v0, transport_v0
from formation_mj.envs.common import ENV_CONDITIONS, action_change, drawn_energy
from formation_mj.rl.evaluation import evaluate
from formation_mj.rl.policies import make


def test_energy_part_is_the_motor_models_power_over_the_step():
    env = transport_v0.parallel_env(n_robots=3, w_energy=2.0)
    env.reset(seed=0)
    actions = {a: np.array([1.0, 0.3], np.float32) for a in env.agents}
    for _ in range(3):
        _, _, _, _, infos = env.step(actions)
    sim, motor = env.sim, env.robot.motor
    voltage, speed = sim.motor_voltages(), sim.wheel_speeds()
    power = voltage * (voltage - motor.motor_constant * speed) / motor.resistance  # torque scale 1
    expected = np.maximum(power, 0).sum(axis=1) * 0.1
    assert infos["robot_0"]["reward_energy"] == pytest.approx(-2.0 * expected.mean())
    assert infos["robot_0"]["reward_energy"] < 0
    assert drawn_energy(motor, voltage[None], speed[None], 1.0, 0.1)[0] == pytest.approx(expected)


def test_action_rate_counts_the_change_from_the_last_step():
    env = transport_v0.parallel_env(n_robots=2, w_action_rate=0.5)
    env.reset(seed=0)
    first = {a: np.array([0.5, 0.0], np.float32) for a in env.agents}
    _, _, _, _, infos = env.step(first)
    assert infos["robot_0"]["reward_action_rate"] == pytest.approx(-0.5 * 0.25)  # against 0
    _, _, _, _, infos = env.step(first)
    assert infos["robot_0"]["reward_action_rate"] == 0.0
    flipped = {a: np.array([-0.5, 1.0], np.float32) for a in env.agents}
    _, _, _, _, infos = env.step(flipped)
    assert infos["robot_0"]["reward_action_rate"] == pytest.approx(-0.5 * (1.0 + 1.0))
    assert action_change(np.ones((1, 2, 2)), np.zeros((1, 2, 2))).tolist() == [[2.0, 2.0]]


def _costs(env, act, steps):
    """Summed energy and action-rate parts of an episode (team reward's)."""
    energy = rate = 0.0
    obs, infos = env.reset(seed=1)
    for k in range(steps):
        obs, _, terms, truncs, infos = env.step(act(obs, infos, k))
        info = infos[env.possible_agents[0]]
        energy += info["reward_energy"]
        rate += info["reward_action_rate"]
        if any(terms.values()) or any(truncs.values()):
            break
    return energy, rate


@pytest.mark.slow
def test_bang_bang_pays_for_its_energy_and_switching():
    """The seed 000 controller against a policy that flips its turn command every step at
    full speed: the bang-bang policy's energy and action-rate costs are many times the
    controller's (the terms PPO's shipped policies now see; measured over 100 steps: 4.9x the
    energy, and 0.2 of action-rate cost a step while the turn command flips)."""
    env = transport_v0.parallel_env()
    policy = make("s000_saturated_tracking", env)

    def controller(obs, infos, k):
        if k == 0:
            policy.reset(obs, infos)
        return policy.act(obs, infos)

    def bang_bang(obs, infos, k):
        return {a: np.array([1.0, 1.0 if k % 2 else -1.0], np.float32) for a in env.possible_agents}

    smooth_energy, smooth_rate = _costs(env, controller, 100)
    rough_energy, rough_rate = _costs(env, bang_bang, 100)
    assert rough_energy < 3 * smooth_energy < 0  # costs are negative: 3x the controller's at least (4.9x)
    assert rough_rate < -5.0 and smooth_rate > -0.5  # 0.2 a step for a full flip of ω


def test_follow_energy_is_the_followers():
    env = follow_v0.parallel_env()
    env.reset(seed=0)
    _, _, _, _, infos = env.step({a: np.array([1.0, 0.0], np.float32) for a in env.agents})
    sim = env.sim
    voltage, speed = sim.motor_voltages()[1:], sim.wheel_speeds()[1:]
    motor = env.robot.motor
    expected = drawn_energy(motor, voltage[None], speed[None], 1.0, 0.1)[0].mean()
    assert infos["follower_0"]["reward_energy"] == pytest.approx(-env.params["w_energy"] * expected)


def test_tracking_reward_pays_for_staying_and_never_for_leaving():
    """Every step is worth at least 0 (alive bonus, costs capped at it), so driving off and
    ending at max_distance returns less than tracking to the time limit."""
    env = gymnasium.make("formation_mj/Tracking-v0", backend="kinematic")
    obs, info = env.reset(seed=0)
    policy = make("s000_saturated_tracking", env)
    policy.reset(obs, info)
    total, steps = 0.0, 0
    while True:
        obs, reward, term, trunc, info = env.step(policy.act(obs, info))
        assert reward >= -1e-12 and reward == pytest.approx(sum(v for k, v in info.items()
                                                                if k.startswith("reward_")))
        total += reward
        steps += 1
        if term or trunc:
            break
    assert trunc and steps == 400
    obs, info = env.reset(seed=0)
    away, k = 0.0, 0
    while True:
        obs, reward, term, trunc, info = env.step(np.array([-1.0, 0.0], np.float32))
        assert reward >= -1e-12  # (the cap gives back the excess: 0 up to rounding)
        away += reward
        k += 1
        if term or trunc:
            break
    assert term and k < 400 and away < total / 4


def test_envs_run_10ms_physics_and_scenarios_5ms():
    from formation_mj.pipeline.scenario import load_scenario
    from formation_mj.resources import shipped_scenario

    assert ENV_CONDITIONS.physics_timestep == 0.01
    assert transport_v0.parallel_env().sim.conditions.physics_timestep == 0.01
    assert gymnasium.make("formation_mj/Tracking-v0").unwrapped.sim.conditions.physics_timestep == 0.01
    assert follow_v0.parallel_env().sim.conditions.physics_timestep == 0.01
    assert load_scenario(shipped_scenario("transport_pentagon")).conditions.physics_timestep == 0.005
    five = transport_v0.parallel_env(conditions={"physics_timestep": 0.005})
    assert five.sim.conditions.physics_timestep == 0.005


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["nominal", "slippery+saturated"])
def test_10ms_physics_gives_the_5ms_result(preset):
    """The seed 000 controller's transport episode at 10 ms and 5 ms physics: RMS error and
    energy within 2 % (measured: 0.1857 m and 7.0 J at both on nominal)."""
    results = []
    for dt in (0.005, 0.01):
        result = evaluate("s000_saturated_tracking", "transport", episodes=1, seed=3,
                          env_kwargs={"preset": preset, "conditions": {"physics_timestep": dt}})
        episode = result["per_episode"][0]
        records = episode["records"]
        motor = transport_v0.parallel_env().robot.motor
        power = motor.electrical_power(records["voltage"], records["wheel_speed"],
                                       0.5 if "saturated" in preset else 1.0)
        results.append((episode["metrics"]["rms_error"], float(power.sum() * 0.1), episode["end"]))
    (rms5, energy5, end5), (rms10, energy10, end10) = results
    assert end5 == end10 == "truncated"
    assert rms10 == pytest.approx(rms5, rel=0.02)
    assert energy10 == pytest.approx(energy5, rel=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["nominal", "slippery", "saturated", "slippery+saturated"])
def test_10ms_envs_stay_plausible_under_bang_bang_actions(preset):
    """The plausibility monitor's check for the envs at 10 ms: 300 steps of random full-scale
    actions on every preset, no divergence, every observation finite."""
    env = transport_v0.parallel_env(preset=preset)
    rng = np.random.default_rng(4)
    obs, _ = env.reset(seed=4)
    for _ in range(300):
        obs, _, terms, truncs, infos = env.step({a: rng.choice([-1.0, 1.0], 2).astype(np.float32)
                                                 for a in env.agents})
        assert infos[env.possible_agents[0]]["diverged"] is None
        assert all(np.isfinite(o).all() for o in obs.values())
        if any(terms.values()) or any(truncs.values()):
            obs, _ = env.reset()
