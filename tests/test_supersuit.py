"""PettingZoo's tutorial path to stable-baselines3 on transport_v0: SuperSuit's
``pettingzoo_env_to_vec_env_v1`` then ``concat_vec_envs_v1`` (which cloudpickles the env
once per copy). It trains and acts; its two caveats (documented in `formation_mj.rl.vec_env`)
are measured here beside the project's own adapter."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import supersuit  # the rl extra installs it

from formation_mj.envs import transport_v0  # noqa: E402
from formation_mj.rl.training import make_transport_env  # noqa: E402
from formation_mj.rl.vec_env import make_parallel_vec_env  # noqa: E402

KW = {"backend": "kinematic", "n_robots": 3, "max_cycles": 8}


def supersuit_vec(n_copies=2, num_cpus=0, **kw):
    env = transport_v0.parallel_env(**dict(KW, **kw))
    markov = supersuit.pettingzoo_env_to_vec_env_v1(env)
    return supersuit.concat_vec_envs_v1(markov, n_copies, num_cpus=num_cpus,
                                        base_class="stable_baselines3")


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_ppo_trains_on_the_supersuit_vector_and_acts(backend):
    from stable_baselines3 import PPO

    venv = supersuit_vec(backend=backend)
    assert venv.num_envs == 2 * 3
    venv.venv.reset(seed=0)  # the only way to seed the copies (PPO(seed=…) cannot, see below)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, device="cpu")
    model.learn(total_timesteps=384)
    assert model.num_timesteps >= 384
    env = transport_v0.parallel_env(**dict(KW, backend=backend))
    obs, _ = env.reset(seed=0)
    steps = 0
    while env.agents:
        batch = np.stack([obs[a] for a in env.agents])
        actions, _ = model.predict(batch, deterministic=True)
        assert actions.shape == (3, 2) and np.all(np.isfinite(actions))
        obs, _, _, _, _ = env.step({a: actions[i] for i, a in enumerate(env.agents)})
        steps += 1
    assert steps == KW["max_cycles"]
    venv.close()


def test_supersuit_copies_in_worker_processes_step_as_in_process():
    """``num_cpus=2`` sends the cloudpickled env (MuJoCo model and data in it) to two
    processes; seeded alike, they step as the in-process copies do, bit for bit."""
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (12, 6, 2)).astype(np.float32)
    runs = []
    for num_cpus in (0, 2):
        venv = supersuit_vec(num_cpus=num_cpus, backend="mujoco")
        obs, _ = venv.venv.reset(seed=5)
        trace = [obs]
        for a in actions:
            obs, rewards, dones, _ = venv.step(a)
            trace += [obs, rewards, dones]
        runs.append(trace)
        venv.close()
    for x, y in zip(*runs):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(runs[0][0][:3], runs[0][0][3:])  # copy 1 seeded 6, copy 0 seeded 5


def test_supersuit_caveats_time_limit_is_an_end_and_ppo_cannot_seed_it():
    """At ``max_cycles`` SuperSuit's SB3 vector says ``done`` and never
    ``TimeLimit.truncated``, so SB3 treats the time-out as a termination (value 0), where
    the project's `ParallelVecEnv` marks it as truncation (value bootstrapped). And its
    vector has no ``seed()``: ``PPO(…, seed=s)`` fails."""
    from stable_baselines3 import PPO

    ours = make_parallel_vec_env(functools.partial(make_transport_env, **KW), n_copies=2, seed=0)
    theirs = supersuit_vec()
    last_infos = {}
    for name, venv in (("ours", ours), ("supersuit", theirs)):
        venv.reset()
        actions = np.zeros((venv.num_envs, 2), np.float32)
        for step in range(1, KW["max_cycles"] + 1):
            _, _, dones, infos = venv.step(actions)
            assert dones.all() == (step == KW["max_cycles"]), (name, step)
        assert all("terminal_observation" in info for info in infos), name
        last_infos[name] = infos
    assert all(info["TimeLimit.truncated"] for info in last_infos["ours"])
    assert not any(info.get("TimeLimit.truncated", False) for info in last_infos["supersuit"])
    with pytest.raises(AttributeError, match="seed"):
        PPO("MlpPolicy", theirs, n_steps=64, batch_size=64, seed=0, device="cpu")
    # unseeded, the copies are clones (generator included): every copy starts alike
    obs = theirs.reset()
    np.testing.assert_array_equal(obs[:3], obs[3:])
    ours.close()
    theirs.close()
