"""``gymnasium.make_vec("formation_mj/Tracking-v0", vectorization_mode="vector_entry_point")``:
`TrackingVectorEnv` is B single envs bit for bit (observations, rewards, flags and infos, across
auto-resets, with randomization and noise), on both backends."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import batch_space

import formation_mj.envs  # noqa: F401  (registers the ids)
from formation_mj.envs import TRACKING_ID
from formation_mj.envs.tracking_v0 import TrackingVectorEnv
from formation_mj.errors import ConfigError

NOISY = {"preset": "slippery+saturated",
         "randomize": {"floor_friction": (0.05, 1.0), "payload_mass": (1.0, 4.0), "voltage_scale": (0.5, 1.0),
                       "sensor_noise": (0.0, 0.05), "command_delay": (0.0, 0.3), "command_loss": (0.0, 0.4)}}
SHORT = {"max_distance": 0.4, "max_episode_steps": 30}  # episodes end within the test


def make_vec(num_envs, **kwargs):
    return gymnasium.make_vec(TRACKING_ID, num_envs=num_envs, vectorization_mode="vector_entry_point",
                              **kwargs)


def assert_same(a, b, where):
    """Exact (==) equality of nested results, dtypes and shapes included; says where not."""
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), f"{where}: keys differ: {sorted(set(a) ^ set(b))}"
        for key in a:
            assert_same(a[key], b[key], f"{where}[{key!r}]")
    else:
        assert data_equivalence(a, b, exact=True), f"{where}: {a!r} != {b!r}"


def actions_table(steps, n, seed=0):
    """Forward-biased random actions (some beyond [-1, 1]): robots leave the reference, so
    episodes terminate as well as truncate."""
    return np.random.default_rng(seed).uniform([0.5, -0.5], [1.6, 1.5], (steps, n, 2)).astype(np.float32)


def test_make_vec_returns_the_vector_env_with_the_single_envs_spaces():
    single = gymnasium.make(TRACKING_ID, backend="kinematic")
    vec = make_vec(4, backend="kinematic")
    assert isinstance(vec, TrackingVectorEnv) and isinstance(vec, gymnasium.vector.VectorEnv)
    assert vec.num_envs == 4 and vec.max_episode_steps == 400  # make_vec passes the registered limit
    assert vec.single_observation_space == single.observation_space
    assert vec.single_action_space == single.action_space
    assert vec.observation_space == batch_space(single.observation_space, 4)
    assert vec.action_space == batch_space(single.action_space, 4)
    assert vec.observation_space.shape == (4, 9) and vec.action_space.shape == (4, 2)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert make_vec(2, backend="kinematic", max_episode_steps=7).max_episode_steps == 7
    assert make_vec(2, backend="kinematic", autoreset_mode="SameStep").metadata["autoreset_mode"] \
        == AutoresetMode.SAME_STEP
    assert vec.spec.id == TRACKING_ID
    assert "make_vec" in TrackingVectorEnv.__doc__ and "max_distance" in TrackingVectorEnv.__doc__
    # make_vec without a mode picks the vector entry point
    assert isinstance(gymnasium.make_vec(TRACKING_ID, num_envs=2, backend="kinematic"), TrackingVectorEnv)


def test_kinematic_copies_run_on_the_numpy_batch():
    from formation_mj.physics.batched_kinematic import BatchedKinematicSimulator

    assert isinstance(make_vec(3, backend="kinematic").batch, BatchedKinematicSimulator)


def test_the_vector_env_passes_vector_api_checks():
    """Gymnasium has no checker for vector envs; these are the checks its single-env checker
    makes, for the batch: spaces contain what comes back, types and dtypes, seeding
    determinism, and Gymnasium's own vector wrappers run on it."""
    vec = make_vec(3, backend="kinematic", **SHORT)
    obs, info = vec.reset(seed=0)
    assert vec.observation_space.contains(obs) and isinstance(info, dict)
    for _ in range(40):
        obs, rewards, terminated, truncated, info = vec.step(vec.action_space.sample())
        assert vec.observation_space.contains(obs)
        assert rewards.shape == (3,) and rewards.dtype == np.float64
        assert terminated.dtype == truncated.dtype == np.bool_ and terminated.shape == truncated.shape == (3,)
        for key, value in info.items():
            if not key.startswith("_"):
                assert value.shape[0] == 3 and info[f"_{key}"].dtype == np.bool_, key
    again = make_vec(3, backend="kinematic", **SHORT)
    assert_same(again.reset(seed=0), make_vec(3, backend="kinematic", **SHORT).reset(seed=0), "reset")
    other = again.reset(seed=1)[0]
    assert not np.array_equal(other, make_vec(3, backend="kinematic", **SHORT).reset(seed=0)[0])

    wrapped = gymnasium.wrappers.vector.RecordEpisodeStatistics(
        gymnasium.wrappers.vector.NormalizeObservation(make_vec(3, backend="kinematic", **SHORT)))
    wrapped.reset(seed=0)
    episodes = 0
    for _ in range(70):
        _, _, terminated, truncated, info = wrapped.step(np.tile([1.0, 0.0], (3, 1)))
        episodes += int(info.get("_episode", np.zeros(3, bool)).sum())
    assert episodes >= 3  # full speed away from the reference: every copy ended at least once
    vec.close()
    assert vec.closed


def _compare_with_sync(kwargs, mode=AutoresetMode.NEXT_STEP, steps=75, seed=11, n=3):
    """Step the vector env and gymnasium's SyncVectorEnv over n ``gymnasium.make`` envs (copy b
    seeded s + b, reset without a seed when it ends: the single env's generator goes on) with
    the same actions; every result must be equal. Returns (terminations, truncations)."""
    vec = make_vec(n, autoreset_mode=mode.value, **kwargs)
    ref = SyncVectorEnv([lambda: gymnasium.make(TRACKING_ID, **kwargs) for _ in range(n)],
                        autoreset_mode=mode)
    assert_same(vec.reset(seed=seed), ref.reset(seed=seed), "reset")
    ends = np.zeros(2, int)
    table = actions_table(steps, n)
    for k in range(steps):
        out_vec, out_ref = vec.step(table[k]), ref.step(table[k])
        for name, a, b in zip(("obs", "reward", "terminated", "truncated", "info"), out_vec, out_ref):
            assert_same(a, b, f"step {k} {name}")
        ends += [out_vec[2].sum(), out_vec[3].sum()]
    # reseeding: None continues every generator, a list seeds copy by copy
    assert_same(vec.reset(), ref.reset(), "reset(seed=None)")
    assert_same(vec.reset(seed=[3, None, 8][:n]), ref.reset(seed=[3, None, 8][:n]), "reset(seed=list)")
    for k in range(10):
        assert_same(vec.step(table[k]), ref.step(table[k]), f"after reseeding, step {k}")
    return ends


@pytest.mark.parametrize("conditions", [{"preset": "nominal"}, NOISY], ids=["nominal", "randomized"])
def test_kinematic_copies_are_the_single_env_bit_for_bit(conditions):
    terminated, truncated = _compare_with_sync({"backend": "kinematic", **SHORT, **conditions})
    assert terminated >= 2 and truncated >= 2  # both kinds of end, and the auto-resets after them


@pytest.mark.slow
@pytest.mark.parametrize("conditions", [{"preset": "nominal"}, NOISY], ids=["nominal", "randomized"])
def test_mujoco_copies_are_the_single_env_bit_for_bit(conditions):
    terminated, truncated = _compare_with_sync({"backend": "mujoco", **SHORT, **conditions})
    assert terminated >= 2 and truncated >= 2


@pytest.mark.parametrize("backend", ["kinematic", pytest.param("mujoco", marks=pytest.mark.slow)])
def test_same_step_autoreset_is_the_single_env_bit_for_bit(backend):
    terminated, truncated = _compare_with_sync({"backend": backend, **SHORT, **NOISY},
                                               AutoresetMode.SAME_STEP)
    assert terminated >= 2 and truncated >= 2


@pytest.mark.parametrize("backend", ["kinematic", pytest.param("mujoco", marks=pytest.mark.slow)])
def test_copy_b_is_the_single_env_seeded_s_plus_b(backend):
    """The same, written out without SyncVectorEnv: copy b against its own gymnasium.make env,
    the info values key by key, the next-step auto-reset (action ignored, reward 0)."""
    kwargs = {"backend": backend, **SHORT, **NOISY}
    n, seed, steps = 3, 4, 70
    vec = make_vec(n, **kwargs)
    singles = [gymnasium.make(TRACKING_ID, **kwargs) for _ in range(n)]
    obs, infos = vec.reset(seed=seed)
    for b, env in enumerate(singles):
        single_obs, single_info = env.reset(seed=seed + b)
        assert np.array_equal(obs[b], single_obs) and infos["conditions"][b] == single_info["conditions"]
    done = np.zeros(n, bool)
    table = actions_table(steps, n, seed=1)
    resets = 0
    for k in range(steps):
        obs, rewards, terminated, truncated, infos = vec.step(table[k])
        for b, env in enumerate(singles):
            if done[b]:
                single_obs, single_info = env.reset()
                single = (single_obs, 0.0, False, False, single_info)
                resets += 1
            else:
                single = env.step(table[k, b])
            assert np.array_equal(obs[b], single[0]), (k, b)
            assert (rewards[b], terminated[b], truncated[b]) == single[1:4], (k, b)
            for key, value in single[4].items():
                assert infos[f"_{key}"][b] and infos[key][b] == value, (k, b, key)
            assert sum(infos[key][b] for key in infos if key.startswith("_")) == len(single[4])
        done = terminated | truncated
    assert resets >= 4


@pytest.mark.slow
def test_a_diverged_copy_terminates_alone_and_comes_back():
    def _blow_up_wheel(sim):  # as tests/test_env_api.py: MuJoCo warns mjWARN_BADQACC next step
        sim.data.qvel[sim.model.joint("robot_0/left_wheel").dofadr[0]] = 1e6

    kwargs = {"backend": "mujoco", "max_episode_steps": 50}
    vec = make_vec(3, **kwargs)
    ref = SyncVectorEnv([lambda: gymnasium.make(TRACKING_ID, **kwargs) for _ in range(3)])
    assert_same(vec.reset(seed=2), ref.reset(seed=2), "reset")
    zeros = np.zeros((3, 2), np.float32)
    before = vec.step(zeros)
    assert_same(before, ref.step(zeros), "step")
    _blow_up_wheel(vec.batch.sims[1])
    _blow_up_wheel(ref.envs[1].unwrapped.sim)
    out = vec.step(zeros)
    assert_same(out, ref.step(zeros), "diverging step")
    obs, rewards, terminated, truncated, info = out
    assert terminated.tolist() == [False, True, False] and not truncated.any()
    assert isinstance(info["diverged"][1], str) and info["diverged"][1]
    assert info["diverged"][0] is None and info["diverged"][2] is None
    assert info["_diverged_step"].tolist() == [False, True, False] and info["diverged_step"][1] > 0
    assert info["reward_diverged"].tolist() == [0.0, -10.0, 0.0]
    assert np.array_equal(obs[1], before[0][1])  # the last good observation
    for k in range(5):  # auto-reset: the copy is back and sound
        out = vec.step(zeros)
        assert_same(out, ref.step(zeros), f"after the divergence, step {k}")
    assert not out[2].any() and all(d is None for d in out[4]["diverged"])


SCRIPT = textwrap.dedent("""
    import hashlib, sys, numpy as np, gymnasium, formation_mj
    vec = gymnasium.make_vec("formation_mj/Tracking-v0", num_envs=3, vectorization_mode="vector_entry_point",
                             backend=sys.argv[1], max_distance=0.5, max_episode_steps=30, preset="slippery",
                             randomize={"sensor_noise": (0.0, 0.05), "command_loss": (0.0, 0.4)})
    digest = hashlib.sha256(vec.reset(seed=123)[0].tobytes())
    rng = np.random.default_rng(5)
    for _ in range(60):
        obs, reward, terminated, truncated, info = vec.step(rng.uniform(-0.6, 1.6, (3, 2)))
        for array in (obs, reward, terminated, truncated):
            digest.update(array.tobytes())
        for key in sorted(info):  # every info array but the objects (diverged, conditions)
            digest.update(key.encode() + (b"" if info[key].dtype == object else info[key].tobytes()))
    print(digest.hexdigest())
""")


@pytest.mark.parametrize("backend", ["kinematic", pytest.param("mujoco", marks=pytest.mark.slow)])
def test_the_same_seed_gives_the_same_rollout_in_two_processes(backend):
    digests = [subprocess.run([sys.executable, "-c", SCRIPT, backend], capture_output=True, text=True,
                              check=True, timeout=300).stdout.strip() for _ in range(2)]
    assert len(digests[0]) == 64 and digests[0] == digests[1]


@pytest.mark.parametrize("bad", [0, -2, 1.5, True, "3"])
def test_a_bad_num_envs_is_refused_naming_it(bad):
    with pytest.raises(ConfigError, match="Tracking-v0.num_envs"):
        make_vec(bad, backend="kinematic")


def test_bad_keywords_are_refused_as_in_the_single_env():
    with pytest.raises(ConfigError, match="Tracking-v0.max_distance"):
        make_vec(2, backend="kinematic", max_distance=-1.0)
    with pytest.raises(ConfigError, match="Tracking-v0.typo"):
        make_vec(2, backend="kinematic", typo=1)
    with pytest.raises(ConfigError, match="Tracking-v0.max_episode_steps"):
        make_vec(2, backend="kinematic", max_episode_steps=0)
    with pytest.raises(ConfigError, match="Tracking-v0.autoreset_mode"):
        make_vec(2, backend="kinematic", autoreset_mode="sometimes")
    with pytest.raises(ConfigError, match="Tracking-v0.render_mode"):
        make_vec(2, backend="kinematic", render_mode="rgb_array")


@pytest.mark.parametrize("bad, message", [
    (np.zeros(2), r"shape \(num_envs, 2\) = \(3, 2\), got \(2,\)"),
    (np.zeros((3, 3)), r"got \(3, 3\)"),
    (np.zeros((4, 2)), r"got \(4, 2\)"),
    (np.zeros((3, 2), complex), "real numbers"),
    (np.array([["a", "b"]] * 3), "real numbers"),
    (np.array([[0.0, 0.0], [np.nan, 0.0], [0.0, 0.0]]), r"copies \[1\].*NaN or infinite"),
    (np.array([[0.0, 0.0], [0.0, 0.0], [0.0, -np.inf]]), r"copies \[2\].*NaN or infinite"),
])
def test_bad_actions_are_refused_naming_what_is_wrong(bad, message):
    vec = make_vec(3, backend="kinematic")
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=f"Tracking-v0.*{message}"):
        vec.step(bad)
    _, _, _, _, info = vec.step(np.full((3, 2), 1e308))  # finite: clipped, counted; nothing moved before
    assert info["action_clipped"].tolist() == [2, 2, 2] and info["t"].tolist() == [0.1, 0.1, 0.1]


def test_calls_out_of_order_and_bad_seeds_are_refused():
    vec = make_vec(3, backend="kinematic")
    with pytest.raises(RuntimeError, match=r"step\(\) before reset\(\)"):
        vec.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="num_envs=3, got 2"):
        vec.reset(seed=[1, 2])


def test_disabled_autoreset_leaves_resets_to_a_reset_mask_as_sync_vector_env_does():
    kwargs = {"backend": "kinematic", **SHORT, **NOISY}
    vec = make_vec(3, autoreset_mode="Disabled", **kwargs)
    ref = SyncVectorEnv([lambda: gymnasium.make(TRACKING_ID, **kwargs) for _ in range(3)],
                        autoreset_mode=AutoresetMode.DISABLED)
    assert_same(vec.reset(seed=0), ref.reset(seed=0), "reset")
    table, masked_resets = actions_table(60, 3, seed=2), 0
    for k in range(60):
        out = vec.step(table[k])
        assert_same(out, ref.step(table[k]), f"step {k}")
        done = out[2] | out[3]
        if done.any():
            with pytest.raises(RuntimeError, match=r"copies \[.*\] ended; reset them"):
                vec.step(table[k])
            seeds = [100 + k, None, None]
            assert_same(vec.reset(seed=seeds, options={"reset_mask": done}),
                        ref.reset(seed=seeds, options={"reset_mask": done.copy()}), f"masked reset {k}")
            masked_resets += 1
    assert masked_resets >= 3
