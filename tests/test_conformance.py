"""The conformance suite (dm_control's domains_test pattern): every task × backend × single
env / vector env passes the same checks — the PettingZoo (or Gymnasium) API test, spaces
that contain the observations under every preset, seeding (same seed, same trajectory;
other seeds differ), pickling mid-episode, divergence handling, reward parts that sum to
the reward, and copy b of the vector env equal to the single env under seed s + b."""

from __future__ import annotations

import pickle

import gymnasium
import numpy as np
import pytest

from formation_mj.envs import TRACKING_ID, escort_v0, follow_v0, transport_v0
from formation_mj.envs.presets import PRESETS

MULTI = {"transport": transport_v0, "follow": follow_v0, "escort": escort_v0}
TASKS = [*MULTI, "tracking"]
BACKENDS = ["mujoco", "kinematic"]
FORMS = ["single", "vector"]
SHORT = {"transport": {"max_cycles": 8}, "follow": {"max_cycles": 8}, "escort": {"max_cycles": 8},
         "tracking": {}}


def make(task, backend, form, **kwargs):
    kwargs = {**SHORT[task], "backend": backend, **kwargs}
    if task == "tracking":
        if form == "single":
            return gymnasium.make(TRACKING_ID, **kwargs)
        return gymnasium.make_vec(TRACKING_ID, num_envs=2, vectorization_mode="vector_entry_point",
                                  autoreset_mode="SameStep", **kwargs)
    module = MULTI[task]
    return module.parallel_env(**kwargs) if form == "single" else module.vector_env(num_envs=2, **kwargs)


def random_actions(env, form, rng):
    """Actions for every agent (single) or every copy (vector), in [-1.2, 1.2]."""
    if isinstance(env, gymnasium.Env):
        return rng.uniform(-1.2, 1.2, 2).astype(np.float32)
    if form == "single" and not isinstance(env, gymnasium.vector.VectorEnv):
        return {a: rng.uniform(-1.2, 1.2, 2) for a in env.agents}
    return rng.uniform(-1.2, 1.2, env.action_space.shape)


def rollout(env, form, seed, steps=6):
    """Observations and rewards of a few steps from reset(seed); a single multi-agent env is
    reset (without a seed) when its episode ends."""
    rng = np.random.default_rng(seed + 1000)
    obs, _ = env.reset(seed=seed)
    out = [_flat(obs)]
    for _ in range(steps):
        if isinstance(obs, dict) and not env.agents:
            obs, _ = env.reset()
        obs, reward, term, trunc, _ = env.step(random_actions(env, form, rng))
        out += [_flat(obs), _flat(reward)]
        if isinstance(env, gymnasium.Env) and (term or trunc):
            obs, _ = env.reset()
    return out


def _flat(x):
    if isinstance(x, dict):
        return np.stack([np.asarray(x[k], dtype=float).ravel() for k in sorted(x)])
    return np.asarray(x, dtype=float)


CASES = [(t, b, f) for t in TASKS for b in BACKENDS for f in FORMS]
IDS = [f"{t}-{b}-{f}" for t, b, f in CASES]


@pytest.mark.parametrize("task,backend,form", CASES, ids=IDS)
def test_same_seed_same_trajectory_other_seed_differs(task, backend, form):
    first = rollout(make(task, backend, form), form, seed=3)
    again = rollout(make(task, backend, form), form, seed=3)
    other = rollout(make(task, backend, form), form, seed=4)
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    assert not all(np.array_equal(a, b) for a, b in zip(first, other))


@pytest.mark.parametrize("task,backend,form", CASES, ids=IDS)
def test_spaces_contain_the_observations_under_every_preset(task, backend, form):
    for preset in PRESETS:
        env = make(task, backend, form, preset=preset)
        obs, _ = env.reset(seed=1)
        rng = np.random.default_rng(0)
        for _ in range(3):
            if isinstance(env, gymnasium.Env) or isinstance(env, gymnasium.vector.VectorEnv):
                assert env.observation_space.contains(obs), preset
            elif form == "single":
                assert all(env.observation_space(a).contains(o) for a, o in obs.items()), preset
            else:
                assert env.observation_space.contains(obs), preset
            if isinstance(obs, dict) and not env.agents:
                break
            obs = env.step(random_actions(env, form, rng))[0]


@pytest.mark.parametrize("task,backend,form", CASES, ids=IDS)
def test_reward_parts_sum_to_the_reward(task, backend, form):
    env = make(task, backend, form)
    env.reset(seed=2)
    rng = np.random.default_rng(1)
    for _ in range(4):
        _, reward, _, _, info = env.step(random_actions(env, form, rng))
        if isinstance(reward, dict):  # PettingZoo: one team reward, the parts in every agent's info
            agent = sorted(reward)[0]
            parts = [v for k, v in info[agent].items() if k.startswith("reward_")]
            assert sum(parts) == pytest.approx(reward[agent], abs=1e-12)
            if not env.agents:
                env.reset()
        elif np.ndim(reward) == 0:  # Gymnasium
            assert sum(v for k, v in info.items() if k.startswith("reward_")) == pytest.approx(reward)
        else:
            parts = sum(v for k, v in info.items() if k.startswith("reward_") and not k.startswith("_"))
            copy_reward = reward if reward.ndim == 1 else reward[:, 0]
            assert np.allclose(parts, copy_reward, atol=1e-12)


PICKLED = [(t, b) for t in TASKS for b in BACKENDS]


@pytest.mark.parametrize("task,backend", PICKLED, ids=[f"{t}-{b}" for t, b in PICKLED])
def test_a_pickled_copy_goes_on_identically(task, backend):
    env = make(task, backend, "single")
    env.reset(seed=5)
    rng = np.random.default_rng(2)
    for _ in range(2):
        env.step(random_actions(env, "single", rng))
    twin = pickle.loads(pickle.dumps(env))
    for _ in range(3):
        actions = random_actions(env, "single", rng)
        if isinstance(actions, dict) and not env.agents:
            break
        a, b = env.step(actions), twin.step(actions)
        assert np.array_equal(_flat(a[0]), _flat(b[0])) and np.array_equal(_flat(a[1]), _flat(b[1]))


@pytest.mark.parametrize("task,form", [(t, f) for t in TASKS for f in FORMS],
                         ids=[f"{t}-{f}" for t in TASKS for f in FORMS])
def test_a_diverging_copy_terminates_with_the_penalty(task, form):
    env = make(task, "mujoco", form)
    env.reset(seed=0)
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    sim = base.sim if form == "single" else base.batch.sims[1]
    sim.data.qvel[:] = 50.0  # far beyond what the motors allow
    _, reward, term, _, info = env.step(random_actions(env, form, np.random.default_rng(0)))
    if form == "single":
        if isinstance(term, dict):
            agent = sorted(term)[0]
            assert term[agent] and info[agent]["diverged"] is not None
            assert info[agent]["reward_diverged"] == -10.0
        else:
            assert term and info["diverged"] is not None and info["reward_diverged"] == -10.0
    else:
        copy_term = term if term.ndim == 1 else term[:, 0]
        assert copy_term.tolist() == [False, True]
        diverged = info["final_info"]["diverged"] if task == "tracking" else info["diverged"]
        assert diverged[1] is not None


@pytest.mark.parametrize("task,backend", [(t, b) for t in MULTI for b in BACKENDS],
                         ids=[f"{t}-{b}" for t in MULTI for b in BACKENDS])
def test_pettingzoo_parallel_api(task, backend):
    from pettingzoo.test import parallel_api_test

    parallel_api_test(make(task, backend, "single"), num_cycles=20)


@pytest.mark.parametrize("backend", BACKENDS)
def test_gymnasium_check_env(backend):
    from gymnasium.utils.env_checker import check_env

    check_env(make("tracking", backend, "single").unwrapped, skip_render_check=True)


@pytest.mark.parametrize("task,backend", PICKLED, ids=[f"{t}-{b}" for t, b in PICKLED])
def test_vector_copies_equal_single_envs(task, backend):
    """Every task, single and vector, on both backends: copy b of the vector env reset with
    seed s is the single env reset with seed s + b, bit for bit, through episode ends and
    the resets that follow (the vector env's in the same step)."""
    venv = make(task, backend, "vector")
    singles = [make(task, backend, "single") for _ in range(2)]
    gym = task == "tracking"

    def rows(obs, agents):  # a multi-agent env's observations as [N, obs]
        return np.stack([obs[a] for a in agents])

    obs, _ = venv.reset(seed=9)
    for b, single in enumerate(singles):
        first, _ = single.reset(seed=9 + b)
        assert np.array_equal(obs[b], first if gym else rows(first, single.possible_agents))
    rng = np.random.default_rng(0)
    for _ in range(12):
        actions = rng.uniform(-1.2, 1.2, venv.action_space.shape)
        obs, rewards, terms, truncs, info = venv.step(actions)
        for b, single in enumerate(singles):
            if gym:
                o, r, te, tr, _ = single.step(actions[b])
                done = te or tr
                last = info["final_obs"][b] if done else obs[b]
                assert np.array_equal(last, o) and rewards[b] == r
                if done:
                    assert np.array_equal(obs[b], single.reset()[0])
            else:
                agents = single.possible_agents
                o, r, te, tr, _ = single.step({a: actions[b, i] for i, a in enumerate(agents)})
                done = te[agents[0]] or tr[agents[0]]
                last = info["final_observation"][b] if done else obs[b]
                assert np.array_equal(last, rows(o, agents)) and rewards[b, 0] == r[agents[0]]
                if done:
                    assert np.array_equal(obs[b], rows(single.reset()[0], agents))
