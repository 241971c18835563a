"""PPO training: the PettingZoo → SB3 VecEnv adapter (contract, truncation vs termination,
worker processes, seeds), short PPO runs on both environments (train, save, reload, act,
resume), and the ``train`` / ``evaluate`` subcommands."""

from __future__ import annotations

import csv
import functools
import json
import sys

import cloudpickle
import gymnasium
import numpy as np
import pytest
from pettingzoo import ParallelEnv

from formation_mj import cli
from formation_mj.errors import ConfigError
from formation_mj.rl.training import latest_checkpoint, load_policy, make_transport_env, train_ppo
from formation_mj.rl.vec_env import ParallelVecEnv, make_parallel_vec_env

# The toy env below is defined in this test module; worker processes must unpickle it by value.
cloudpickle.register_pickle_by_value(sys.modules[__name__])

OBS_DIM = 4


class ToyParallelEnv(ParallelEnv):
    """Agents on a line, pushed by their actions towards a random target; continuous Box
    spaces. Truncated at ``max_cycles``; terminated at step ``terminate_at`` (all agents, or
    only ``robot_0`` with ``lone=True``)."""

    metadata = {"name": "toy_v0", "render_modes": []}

    def __init__(self, n_agents=3, max_cycles=5, terminate_at=None, lone=False):
        self.possible_agents = [f"robot_{i}" for i in range(n_agents)]
        self.agents = []
        self.max_cycles = max_cycles
        self.terminate_at = terminate_at
        self.lone = lone
        self.render_mode = None
        self._obs_space = gymnasium.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        self._act_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._rng = np.random.default_rng()

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def _obs(self):
        return {a: np.array([self.x[i], self.target[i], self.t, i], dtype=np.float32)
                for i, a in enumerate(self.possible_agents) if a in self.agents}

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self.x = self._rng.normal(size=len(self.agents))
        self.target = self._rng.normal(size=len(self.agents))
        self.t = 0
        return self._obs(), {a: {"start": float(self.x[i])} for i, a in enumerate(self.agents)}

    def step(self, actions):
        for i, a in enumerate(self.possible_agents):
            if a in actions:
                self.x[i] += 0.1 * float(actions[a][0]) + 0.01 * self._rng.normal()
        self.t += 1
        obs = self._obs()
        reward = -float(np.mean(np.abs(self.x - self.target)))
        rewards = {a: reward for a in self.agents}
        end = self.terminate_at is not None and self.t >= self.terminate_at
        terms = {a: end and (not self.lone or a == "robot_0") for a in self.agents}
        truncs = {a: (not terms[a]) and self.t >= self.max_cycles for a in self.agents}
        infos = {a: {"t": self.t} for a in self.agents}
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos


def _toy_vec(n_copies=2, n_workers=0, seed=0, **kw):
    return make_parallel_vec_env(functools.partial(ToyParallelEnv, **kw), n_copies, n_workers,
                                 seed=seed)


# --- adapter: SB3's VecEnv contract ---------------------------------------------------------
def test_vecenv_contract_shapes_and_auto_reset():
    venv = _toy_vec(n_copies=2, max_cycles=5)
    try:
        assert venv.num_envs == 2 * 3 and venv.n_agents == 3
        assert venv.observation_space.shape == (OBS_DIM,)
        obs = venv.reset()
        assert obs.shape == (6, OBS_DIM) and obs.dtype == np.float32
        assert len(venv.reset_infos) == 6 and "start" in venv.reset_infos[0]
        actions = np.stack([venv.action_space.sample() for _ in range(6)])
        for step in range(1, 6):
            obs, rewards, dones, infos = venv.step(actions)
            assert obs.shape == (6, OBS_DIM)
            assert rewards.shape == (6,) and rewards.dtype == np.float32
            assert dones.shape == (6,) and dones.dtype == bool
            assert isinstance(infos, list) and len(infos) == 6
            assert all(info["t"] == step for info in infos)
        # step 5 ended the episode: auto-reset, the returned batch is the next episode's start
        assert dones.all()
        assert np.all(obs[:, 2] == 0)  # t = 0 again
        assert all(info["terminal_observation"][2] == 5 for info in infos)
        obs, _, dones, infos = venv.step(actions)
        assert not dones.any() and all(info["t"] == 1 for info in infos)
        # slot j*n_agents + i is agent i of copy j
        assert list(obs[:, 3]) == [0, 1, 2, 0, 1, 2]
        assert venv.get_attr("max_cycles") == [5] * 6
        assert venv.get_attr("render_mode", indices=[4]) == [None]
        assert venv.env_method("observation_space", "robot_0", indices=0)[0] == \
            venv.observation_space
    finally:
        venv.close()


def test_time_limit_arrives_as_truncation():
    venv = _toy_vec(n_copies=2, max_cycles=5)
    try:
        venv.reset()
        for step in range(1, 6):
            obs, _, dones, infos = venv.step(np.zeros((venv.num_envs, 2), np.float32))
            if step < 5:
                assert not dones.any()
                assert not any(info["TimeLimit.truncated"] for info in infos)
        assert dones.all()
        for info in infos:
            assert info["TimeLimit.truncated"] is True
            assert info["terminal_observation"].shape == venv.observation_space.shape
            assert "episode_cut" not in info
    finally:
        venv.close()


def test_termination_is_not_truncation():
    venv = _toy_vec(n_copies=2, max_cycles=5, terminate_at=3)
    try:
        venv.reset()
        for _ in range(3):
            obs, _, dones, infos = venv.step(np.zeros((venv.num_envs, 2), np.float32))
        assert dones.all()
        assert not any(info["TimeLimit.truncated"] for info in infos)
        assert all(info["terminal_observation"].shape == (OBS_DIM,) for info in infos)
    finally:
        venv.close()


def test_lone_termination_cuts_the_copy_for_the_others():
    venv = _toy_vec(n_copies=1, max_cycles=50, terminate_at=2, lone=True)
    try:
        venv.reset()
        venv.step(np.zeros((3, 2), np.float32))
        _, _, dones, infos = venv.step(np.zeros((3, 2), np.float32))
        assert dones.all()
        assert infos[0]["TimeLimit.truncated"] is False and "episode_cut" not in infos[0]
        assert all(i["TimeLimit.truncated"] and i["episode_cut"] for i in infos[1:])
    finally:
        venv.close()


def test_seeds_copy_j_is_reset_with_seed_plus_j():
    venv = _toy_vec(n_copies=3, seed=11)
    try:
        obs = venv.reset()
        for j in range(3):
            ref, _ = ToyParallelEnv().reset(seed=11 + j)
            assert np.array_equal(obs[3 * j:3 * j + 3], np.stack(list(ref.values())))
        assert venv.seed(5) == [5, 5, 5, 6, 6, 6, 7, 7, 7]
    finally:
        venv.close()


def _rollout(venv, steps=12, seed=0):
    rng = np.random.default_rng(seed)
    out = [venv.reset()]
    for _ in range(steps):
        obs, rew, done, infos = venv.step(rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32))
        term = [i.get("terminal_observation", np.zeros(1)) for i in infos]
        out += [obs, rew, done, np.concatenate([np.ravel(t) for t in term]),
                [i["TimeLimit.truncated"] for i in infos]]
    return out


def _assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_worker_processes_match_in_process_toy():
    ref = _toy_vec(n_copies=3, n_workers=0, seed=3, max_cycles=4)
    sub = _toy_vec(n_copies=3, n_workers=2, seed=3, max_cycles=4)
    try:
        _assert_same(_rollout(ref), _rollout(sub))
    finally:
        ref.close()
        sub.close()


def test_worker_error_reaches_the_parent():
    def broken():
        raise ValueError("broken env factory")

    with pytest.raises(RuntimeError, match="broken env factory"):
        ParallelVecEnv([broken, broken], n_workers=2)


# --- adapter on the real transport env ------------------------------------------------------
TRANSPORT_KW = {"backend": "kinematic", "n_robots": 3}


def _transport_vec(n_copies, n_workers, seed, **kw):
    return make_parallel_vec_env(functools.partial(make_transport_env, **dict(TRANSPORT_KW, **kw)),
                                 n_copies, n_workers, seed=seed)


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_transport_truncation_at_max_cycles(backend):
    venv = _transport_vec(2, 0, seed=0, max_cycles=5, backend=backend)
    try:
        assert venv.num_envs == 2 * 3
        obs = venv.reset()
        assert obs.shape == (6, *venv.observation_space.shape)
        for step in range(1, 6):
            obs, rewards, dones, infos = venv.step(np.zeros((6, 2), np.float32))
            assert obs.shape == (6, *venv.observation_space.shape)
            assert np.all(np.isfinite(rewards))
            if step < 5:
                assert not dones.any()
        assert dones.all()
        for info in infos:
            assert info["TimeLimit.truncated"] is True
            assert info["terminal_observation"].shape == venv.observation_space.shape
    finally:
        venv.close()


def test_transport_termination_is_not_truncation():
    # full speed straight on with opposite turns: the robots collide long before max_cycles
    venv = _transport_vec(1, 0, seed=0, max_cycles=300)
    try:
        venv.reset()
        actions = np.tile([1.0, 1.0], (venv.num_envs, 1)).astype(np.float32)
        actions[1::2, 1] = -1.0
        for _ in range(300):
            _, _, dones, infos = venv.step(actions)
            if dones.any():
                break
        assert dones.all()
        assert not any(info["TimeLimit.truncated"] for info in infos), infos[0]
    finally:
        venv.close()


def test_transport_worker_processes_match_in_process():
    ref = _transport_vec(2, 0, seed=7, max_cycles=6)
    sub = _transport_vec(2, 2, seed=7, max_cycles=6)
    try:
        _assert_same(_rollout(ref, steps=15), _rollout(sub, steps=15))
    finally:
        ref.close()
        sub.close()


# --- PPO ------------------------------------------------------------------------------------
SMALL_PPO = {"n_steps": 64, "batch_size": 64, "n_epochs": 2}


def _check_acts(policy, obs_batch, space):
    actions, _ = policy.predict(obs_batch, deterministic=True)
    assert actions.shape == (len(obs_batch), *space.shape)
    assert np.all(np.isfinite(actions))
    assert np.all(actions >= space.low) and np.all(actions <= space.high)


def _curve(path):
    with path.open() as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_ppo_transport_trains_saves_reloads_acts_and_resumes(tmp_path):
    out = tmp_path / "transport"
    kw = dict(TRANSPORT_KW, max_cycles=40)
    model = train_ppo("transport", 2000, out, seed=1, n_envs=2, n_workers=0, env_kwargs=kw,
                      ppo_kwargs=SMALL_PPO, progress=False, checkpoint_every=1000)
    assert model.num_timesteps >= 2000
    assert (out / "model.zip").exists() and latest_checkpoint(out) is not None
    assert list((out / "tb").glob("PPO_1/events.out.tfevents.*"))
    rows = _curve(out / "learning_curve.csv")
    assert rows and all(np.isfinite(float(r["mean_return"])) for r in rows)
    assert json.loads((out / "train_config.json").read_text())["env_name"] == "transport"

    policy = load_policy(out / "model.zip")
    env = make_transport_env(**kw)
    obs, _ = env.reset(seed=0)
    _check_acts(policy, np.stack([obs[a] for a in env.agents]), env.action_space("robot_0"))
    env.close()

    first = model.num_timesteps
    # no env_kwargs: a resumed run goes on in the environment it started in
    resumed = train_ppo("transport", first + 1000, out, seed=1, n_envs=2, n_workers=2,
                        resume=True, progress=False, checkpoint_every=1000)
    assert resumed.num_timesteps >= first + 1000
    assert int(latest_checkpoint(out).stem.split("_")[1]) == resumed.num_timesteps
    assert len(_curve(out / "learning_curve.csv")) > len(rows)
    assert not list((out / "tb").glob("PPO_2"))  # the TensorBoard run continues
    config = json.loads((out / "train_config.json").read_text())
    assert config["env_kwargs"] == kw and config["ppo_kwargs"] == SMALL_PPO
    assert config["resumed"][0]["from"] == f"ppo_{first}_steps.zip"


@pytest.mark.slow
def test_ppo_tracking_trains_saves_reloads_acts_and_resumes(tmp_path):
    out = tmp_path / "tracking"
    kw = {"backend": "mujoco"}
    model = train_ppo("tracking", 1024, out, seed=2, n_envs=2, env_kwargs=kw,
                      ppo_kwargs=SMALL_PPO, progress=False, normalize=True)
    assert model.num_timesteps >= 1024
    assert (out / "vecnormalize.pkl").exists()
    policy = load_policy(out)
    env = gymnasium.make("formation_mj/Tracking-v0", **kw)
    obs, _ = env.reset(seed=0)
    _check_acts(policy, obs[None], env.action_space)
    env.close()
    # continued on SB3's SubprocVecEnv (one process per copy)
    resumed = train_ppo("tracking", 2048, out, seed=2, n_envs=2, n_workers=2, resume=True,
                        progress=False)
    assert resumed.num_timesteps >= 2048 > model.num_timesteps
    assert latest_checkpoint(out).with_name(
        f"ppo_vecnormalize_{resumed.num_timesteps}_steps.pkl").exists()


# --- command line ---------------------------------------------------------------------------
@pytest.mark.parametrize("args", [
    ["train", "pendulum"],
    ["train", "tracking", "--timesteps", "0"],
    ["train", "tracking", "--preset", "icy"],
    ["train", "transport", "--n-envs", "1", "--workers", "3"],
    ["train", "tracking", "--resume", "--out", "{tmp}/nothing"],
    ["train", "tracking", "--ppo", "{not json"],
    ["train", "tracking", "--ppo", '{"n_stepz": 64}'],
    ["evaluate", "{tmp}/missing.zip"],
])
def test_cli_bad_input_is_one_line_exit_2(args, tmp_path, capsys):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    try:
        code = cli.main(args)
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err, err
    assert not (tmp_path / "nothing").exists()


def test_cli_train_and_evaluate(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["train", "tracking", "--timesteps", "256", "--out", str(out), "--seed", "3",
                     "--n-envs", "1", "--backend", "kinematic", "--no-progress"]) == 0
    assert (out / "model.zip").exists()
    capsys.readouterr()
    assert cli.main(["evaluate", str(out / "model.zip"), "--episodes", "2", "--seed", "0"]) == 0
    assert "mean return" in capsys.readouterr().out
    result = json.loads((out / "evaluation_nominal_0.json").read_text())
    assert result["env"] == "tracking" and result["episodes"] == 2
    assert np.isfinite(result["mean_return"]) and result["env_kwargs"]["backend"] == "kinematic"
    # a fresh run into a folder that holds one is refused (it would mix two runs)
    assert cli.main(["train", "tracking", "--timesteps", "256", "--out", str(out),
                     "--backend", "kinematic", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: out_dir:") and "--resume" in err


def test_a_folder_of_other_files_is_refused_and_left_as_it_was(tmp_path):
    """As for run, gap and compare: a non-empty folder that holds no training run is not
    trained into (a run that never reached its first checkpoint, with its train_config.json,
    starts again in place)."""
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="is not empty and holds no training run; choose a new"):
        train_ppo("tracking", 128, out, n_envs=1, progress=False, env_kwargs={"backend": "kinematic"})
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


@pytest.mark.parametrize("keywords, field", [
    ({"env_kwargs": {"backend": "kinematic", "n_robots": 99}}, "transport_v0.n_robots"),
    ({"env_kwargs": {"backend": "kinematic"}, "ppo_kwargs": {"n_steps": 0}}, "ppo_kwargs"),  # SB3's assert
])
def test_bad_keywords_leave_no_folder(tmp_path, keywords, field):
    out = tmp_path / "never"
    with pytest.raises(ConfigError) as err:
        train_ppo("transport", 128, out, n_envs=1, progress=False, **keywords)
    assert err.value.field == field and not out.exists()
