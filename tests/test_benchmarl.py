"""The formation tasks in BenchMARL (formation_mj.benchmarl): the TorchRL env's specs hold,
copy b of it is copy b of the project's vector env step for step (through the auto-resets),
MAPPO's learning signal moves on an easy set-up, IPPO runs, runs write checkpoints, CSV and
marl-eval JSON, and bad input fails naming the field."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("benchmarl")
import torch  # noqa: E402
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type, step_mdp  # noqa: E402

from formation_mj.benchmarl import GROUP, FormationTask, FormationTorchEnv  # noqa: E402
from formation_mj.benchmarl.env import VECTOR_ENVS  # noqa: E402
from formation_mj.benchmarl.export import actor_weights, export_policy  # noqa: E402
from formation_mj.benchmarl.train import (  # noqa: E402
    RUN_FILE,
    make_experiment,
    read_curves,
    task_from_config,
    train,
)
from formation_mj.errors import ConfigError  # noqa: E402
from formation_mj.rl.policy_files import SAFE_FILE, WEIGHTS_FILE, is_safe, load_safe  # noqa: E402

# an easy set-up that learns in seconds: ideal unicycles, 50-step episodes, 8 copies, lr 3e-4;
# an iteration is one episode of every copy
EASY_TASK = {"backend": "kinematic", "max_cycles": 50}


def easy_experiment(iterations: int, lr: float = 3e-4, episodes: int = 4) -> dict:
    frames = 8 * 50
    return {"max_n_frames": None, "max_n_iters": iterations, "on_policy_collected_frames_per_batch": frames,
            "on_policy_n_envs_per_worker": 8, "on_policy_n_minibatch_iters": 4,
            "on_policy_minibatch_size": frames // 2, "lr": lr, "evaluation_interval": 2 * frames,
            "evaluation_episodes": episodes}


@pytest.mark.parametrize("task, agents, obs, state", [("transport", 5, 15, 52), ("follow", 3, 18, 35)])
def test_the_specs_hold_for_a_rollout(task, agents, obs, state):
    env = FormationTorchEnv(task, num_envs=3, seed=0, env_kwargs={"max_cycles": 4, "backend": "kinematic"})
    check_env_specs(env, seed=0)
    assert env.group_map == {GROUP: list(VECTOR_ENVS[task].SINGLE(backend="kinematic").possible_agents)}
    assert env.batch_size == (3,) and len(env.group_map[GROUP]) == agents
    spec = env.full_observation_spec_unbatched
    assert spec[GROUP, "observation"].shape == (agents, obs) and spec["state"].shape == (state,)
    assert env.full_action_spec_unbatched[GROUP, "action"].space.low.tolist() == [[-1.0, -1.0]] * agents
    # standing still through two truncations: the done flags, the parts as info summing to the reward
    still = torch.zeros(3, agents, 2)
    rollout = env.rollout(10, policy=lambda td: td.set((GROUP, "action"), still), break_when_any_done=False)
    done = rollout["next", "done"][..., 0]
    assert done.sum(1).tolist() == [2, 2, 2] and done[:, [3, 7]].all()
    assert rollout["next", "truncated"].equal(rollout["next", "done"])
    assert not rollout["next", "terminated"].any()
    info = rollout["next", GROUP, "info"]
    parts = sum(info[key] for key in info.keys())
    assert torch.allclose(parts, rollout["next", GROUP, "reward"][..., 0], atol=1e-4)
    env.close()


@pytest.mark.parametrize("task, kwargs", [("transport", {"max_cycles": 9}),
                                          ("follow", {"max_cycles": 7, "backend": "kinematic"})])
def test_copy_b_is_the_vector_envs_copy_b(task, kwargs):
    """Step for step against `vector_env` with the same seed and actions, the TorchRL env
    stepping as collectors do (`step_and_maybe_reset`): every copy's observation, state,
    reward and flags, the last observation and state of an episode from `step`, the next
    episode's first from the partial reset."""
    n_envs, seed = 3, 11
    env = FormationTorchEnv(task, num_envs=n_envs, seed=seed, env_kwargs=kwargs)
    venv = VECTOR_ENVS[task](num_envs=n_envs, **kwargs)
    obs, _ = venv.reset(seed=seed)
    td = env.reset()
    assert np.array_equal(td[GROUP, "observation"].numpy(), obs)
    assert np.array_equal(td["state"].numpy(), venv.state())
    rng = np.random.default_rng(0)
    ended = terminated = 0
    for _ in range(20):
        actions = rng.uniform(-1, 1, (n_envs, venv.n_agents, 2)).astype(np.float32)
        td.set((GROUP, "action"), torch.from_numpy(actions))
        stepped, td = env.step_and_maybe_reset(td)
        obs, rewards, terms, truncs, info = venv.step(actions)
        done = terms[:, 0] | truncs[:, 0]
        last_obs = np.where(done[:, None, None], info["final_observation"], obs)
        last_state = venv.state()
        if done.any():
            last_state = np.where(done[:, None], info["final_state"], last_state)
        nxt = stepped["next"]
        assert np.array_equal(nxt[GROUP, "observation"].numpy(), last_obs)
        assert np.array_equal(nxt["state"].numpy(), last_state)
        assert np.allclose(nxt[GROUP, "reward"].numpy()[..., 0], rewards)
        assert np.array_equal(nxt["terminated"].numpy()[:, 0], terms[:, 0])
        assert np.array_equal(nxt["truncated"].numpy()[:, 0], truncs[:, 0])
        # after the partial reset: the vector env's auto-reset observations and states
        assert np.array_equal(td[GROUP, "observation"].numpy(), obs)
        assert np.array_equal(td["state"].numpy(), venv.state())
        ended += int(done.sum())
        terminated += int(terms[:, 0].sum())
    assert ended >= 6  # every copy through at least two episode ends
    env.close()
    venv.close()


def test_a_partial_reset_of_a_running_copy_starts_its_next_episode():
    env = FormationTorchEnv("follow", num_envs=2, seed=3, env_kwargs={"backend": "kinematic"})
    td = env.reset()
    td.set((GROUP, "action"), torch.zeros(2, 3, 2))
    td = step_mdp(env.step(td))
    start = td["state"].clone()
    td.set("_reset", torch.tensor([[False], [True]]))
    out = env.reset(td)
    assert torch.equal(out["state"][0], start[0])  # copy 0 goes on
    assert not torch.equal(out["state"][1], start[1])  # copy 1 was moved to a new start
    assert int(env.vector_env.copies.steps[1]) == 0 and int(env.vector_env.copies.steps[0]) == 1
    env.close()


def test_the_yaml_configs_pass_keywords_through_to_the_env():
    task = FormationTask.TRANSPORT.get_from_yaml()
    assert task.config["max_cycles"] == 300 and task.config["threads"] == 1
    task = task_from_config("follow", {"randomize": {"floor_friction": (0.3, 1.0)}, "max_cycles": 20})
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()
    assert env.vector_env.params["max_cycles"] == 20 and task.max_steps(env) == 20
    assert env.vector_env.task.sampler is not None
    env.close()


@pytest.mark.parametrize("task, config, field", [
    ("transport", {"max_cyclez": 10}, "transport_v0.max_cyclez"),
    ("follow", {"preset": "no_such_preset"}, "follow_v0.preset"),
    ("transport", {"threads": 0}, "transport_v0.threads"),
    ("tracking", {}, "task"),
    ("follow", {"group_map": {"leaders": ["follower_0"], "followers": ["follower_1", "follower_2"]}},
     "follow_v0.group_map"),
])
def test_a_bad_task_config_names_the_field(task, config, field):
    with pytest.raises(ConfigError) as caught:
        task_from_config(task, config)
    assert caught.value.field == field


def test_discrete_actions_are_refused_naming_the_algorithm():
    with pytest.raises(ConfigError, match="continuous actions only") as caught:
        task_from_config("transport").get_env_fun(2, continuous_actions=False, seed=0, device="cpu")
    assert caught.value.field == "algorithm"


def test_a_bad_experiment_or_algorithm_field_is_refused(tmp_path):
    with pytest.raises(ConfigError) as caught:
        train("transport", "mappo", tmp_path, experiment_overrides={"lrr": 1e-3})
    assert caught.value.field == "experiment.lrr"
    with pytest.raises(ConfigError) as caught:
        train("transport", "mappo", tmp_path, algorithm_overrides={"clip": 0.1})
    assert caught.value.field == "mappo.clip"
    with pytest.raises(ConfigError) as caught:
        train("transport", "qmix", tmp_path)
    assert caught.value.field == "algorithm"
    with pytest.raises(ConfigError, match="not a multiple") as caught:
        train("transport", "mappo", tmp_path, experiment_overrides={"evaluation_interval": 1001})
    assert caught.value.field == "experiment"


@pytest.mark.slow
@pytest.mark.parametrize("task", ["transport", "follow"])
def test_mappo_learns_on_an_easy_set_up(task, tmp_path):
    """20 iterations (8,000 env-steps, ~10 s): the mean collected return of the last three
    iterations is well above that of the first three (measured: transport −3.0 → 33.3, follow
    22.7 → 36.7; with lr 0 transport stays at −4). The run folder has BenchMARL's checkpoint,
    CSV logs and marl-eval JSON."""
    record = train(task, "mappo", tmp_path, seed=0, task_overrides=EASY_TASK,
                   experiment_overrides=easy_experiment(20))
    curve = record["collection_return"]
    assert len(curve) == 20 and record["frames"] == 8000
    first, last = np.mean(curve[:3]), np.mean(curve[-3:])
    assert last > first + 8.0, curve
    folder = tmp_path / record["experiment"]
    assert [p.name for p in (folder / "checkpoints").glob("*.pt")] == ["checkpoint_8000.pt"]
    marl_eval = json.loads((folder / f"{folder.name}.json").read_text())
    runs = marl_eval["formation_mj"][task]["mappo"]["seed_0"]
    assert len(runs["step_0"]["return"]) == 4 and "absolute_metrics" in runs
    assert json.loads((tmp_path / RUN_FILE).read_text())["task_config"]["max_cycles"] == 50
    assert is_safe(tmp_path) and json.loads((tmp_path / "train_config.json").read_text())["env_name"] == task
    assert read_curves(folder)["eval_return"] == record["eval_return"] and len(record["eval_return"]) == 11


@pytest.mark.slow
def test_ippo_runs_and_a_resume_refuses_another_tasks_run(tmp_path):
    record = train("follow", "ippo", tmp_path, task_overrides=EASY_TASK,
                   experiment_overrides=easy_experiment(2))
    assert record["frames"] == 800 and len(record["collection_return"]) == 2
    more = easy_experiment(3)
    with pytest.raises(ConfigError) as caught:
        train("transport", "ippo", tmp_path, task_overrides=EASY_TASK, experiment_overrides=more, resume=True)
    assert caught.value.field == "checkpoint.task"
    with pytest.raises(ConfigError) as caught:
        train("follow", "ippo", tmp_path, task_overrides={**EASY_TASK, "max_cycles": 60},
              experiment_overrides=more, resume=True)
    assert caught.value.field == "checkpoint.task_config.max_cycles"
    resumed = train("follow", "ippo", tmp_path, task_overrides=EASY_TASK, experiment_overrides=more,
                    resume=True)
    assert resumed["frames"] == 1200 and resumed["experiment"] == record["experiment"]


def test_the_package_imports_without_loading_benchmarl():
    code = "import formation_mj.cli, formation_mj.envs, sys; assert 'benchmarl' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "formation_mj", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


@pytest.mark.parametrize("args, field", [
    (["tracking", "--library", "benchmarl"], "env:"),
    (["transport", "--library", "benchmarl", "--algorithm", "ppo"], "--algorithm:"),
    (["transport", "--algorithm", "mappo"], "--algorithm:"),
    (["follow", "--library", "benchmarl", "--normalize"], "--normalize:"),
    (["follow", "--library", "benchmarl", "--benchmarl", '{"lrr": 1}'], "experiment.lrr:"),
    (["follow", "--library", "benchmarl", "--preset", "icy"], "follow_v0.preset:"),
    (["transport", "--library", "benchmarl", "--resume"], "--resume:"),
])
def test_bad_benchmarl_command_lines_fail_in_one_line(args, field, tmp_path):
    proc = _cli("train", *args, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {field}"), proc.stderr
    assert not (tmp_path / "runs").exists() or args[-1] == "--resume"


@pytest.mark.slow
def test_the_cli_trains_mappo_and_resumes_it(tmp_path):
    config = tmp_path / "task.yaml"
    config.write_text("backend: kinematic\nmax_cycles: 25\n")
    small = '{"on_policy_collected_frames_per_batch": 100, "on_policy_minibatch_size": 50, ' \
            '"on_policy_n_minibatch_iters": 1, "evaluation_interval": 200, "evaluation_episodes": 2}'
    common = ["train", "transport", "--library", "benchmarl", "--n-envs", "4", "--task-config", str(config),
              "--benchmarl", small, "--out", "run"]
    proc = _cli(*common, "--timesteps", "200", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "mappo on transport, seed 0: 200 env-steps" in proc.stdout
    record = json.loads((tmp_path / "run" / RUN_FILE).read_text())
    assert record["task_config"] == {"threads": 1, "max_cycles": 25, "backend": "kinematic", "n_robots": 5,
                                     "preset": "nominal", "conditions": {}, "randomize": {}}
    proc = _cli(*common, "--timesteps", "300", "--resume", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "300 env-steps" in proc.stdout
    proc = _cli("train", "follow", "--library", "benchmarl", "--out", "run", "--resume", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.startswith("error: checkpoint.task: ")
    # the trained actor is a policy of evaluate and compare (the safe format), on its own task only
    proc = _cli("evaluate", "run", "--episodes", "2", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    result = json.loads((tmp_path / "run" / "evaluation_nominal_0.json").read_text())
    assert result["episodes"] == 2 and result["mean_length"] == 25 and np.isfinite(result["mean_return"])
    compare = ["compare", "--policies", "s000_saturated_tracking,mappo=run", "--episodes", "1",
               "--max-steps", "10", "--backend", "kinematic", "--grid", "floor_friction=1.0", "--out", "cmp"]
    proc = _cli(*compare, "--task", "transport", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "mappo" in (tmp_path / "cmp" / "episodes.csv").read_text()
    proc = _cli(*compare[:-1], "cmp_follow", "--task", "follow", cwd=tmp_path)
    assert proc.returncode == 2 and "trained on 'transport', not 'follow'" in proc.stderr


def _untrained(task: str, tmp_path, **experiment):
    overrides = {**easy_experiment(1), "evaluation": False, **experiment}
    return make_experiment(task, "mappo", tmp_path / "exp", task_overrides=EASY_TASK,
                           experiment_overrides=overrides)


@pytest.mark.parametrize("task", ["transport", "follow"])
def test_the_exported_actor_acts_as_benchmarls_deterministic_policy(task, tmp_path):
    experiment = _untrained(task, tmp_path)
    config = task_from_config(task, EASY_TASK).config
    paths = export_policy(experiment, tmp_path / "policy", task=task, task_config=config, algorithm="mappo",
                          seed=3)
    assert sorted(p.name for p in paths) == ["policy.json", "policy_weights.pt", "train_config.json"]
    policy = load_safe(tmp_path / "policy")
    assert policy.train_config["env_name"] == task and "threads" not in policy.train_config["env_kwargs"]
    td = experiment.test_env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        expected = experiment.policy(td.clone())[GROUP, "action"].numpy()
    observations = td[GROUP, "observation"].numpy()
    got = np.stack([policy.predict(obs, deterministic=True)[0] for obs in observations])
    assert got.shape == expected.shape and np.abs(got - expected).max() < 1e-6
    assert np.abs(expected).max() > 1e-3  # (an untrained actor, but not a zero one)
    with pytest.raises(ValueError, match="deterministically"):
        policy.predict(observations[0], deterministic=False)
    experiment.close()


def test_a_policy_the_safe_format_cannot_hold_is_refused_naming_the_field(tmp_path):
    experiment = _untrained("follow", tmp_path, share_policy_params=False)
    with pytest.raises(ConfigError) as caught:
        actor_weights(experiment)
    assert caught.value.field == "experiment.share_policy_params"
    experiment.close()


def test_a_tampered_export_is_refused_naming_the_field(tmp_path):
    experiment = _untrained("follow", tmp_path)
    folder = tmp_path / "policy"
    export_policy(experiment, folder, task="follow", task_config=task_from_config("follow", EASY_TASK).config,
                  algorithm="mappo", seed=0)
    experiment.close()
    weights = torch.load(folder / WEIGHTS_FILE, weights_only=True)
    torch.save({**weights, "4.weight": weights["4.weight"][:3]}, folder / WEIGHTS_FILE)
    with pytest.raises(ConfigError) as caught:
        load_safe(folder)
    assert caught.value.field.endswith("policy_weights.pt: 4.weight")
    table = json.loads((folder / SAFE_FILE).read_text())
    (folder / SAFE_FILE).write_text(json.dumps({**table, "policy_class": "Pickled"}))
    with pytest.raises(ConfigError) as caught:
        load_safe(folder)
    assert caught.value.field.endswith("policy.json: policy_class")


def test_the_cli_names_the_algorithms_train_has():
    from formation_mj import cli
    from formation_mj.benchmarl.train import ALGORITHMS

    assert cli.BENCHMARL_ALGORITHMS == tuple(ALGORITHMS)
