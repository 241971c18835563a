"""The shipped trained policies: families of training seeds in the safe format, each seed with
its manifest and learning curve, loading by name and doing their task — the transport
family on the nominal cell within the comparison's targets (RMS ≤ 0.05 m, energy ≤ 3× the
seed 000 controller's, saturated fraction ≤ 0.3)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from formation_mj.resources import shipped_policies, shipped_policy_members, shipped_policy_path
from formation_mj.rl import evaluation
from formation_mj.rl.training import load_policy

SEEDS = {"ppo_transport_nominal": 3, "ppo_transport_randomized": 3, "ppo_follow_randomized": 3,
         "ppo_tracking": 1, "ppo_follow_study_c": 1}


def _curve(folder):
    with (folder / "learning_curve.csv").open() as f:
        rows = list(csv.DictReader(f))
    return (np.array([float(r["timesteps"]) for r in rows]),
            np.array([float(r["mean_return"]) for r in rows]),
            np.array([float(r["mean_length"]) for r in rows]))


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_each_shipped_family_has_its_seeds_in_the_safe_format(name):
    assert name in shipped_policies()
    members = shipped_policy_members(name)
    assert len(members) >= SEEDS[name]
    seeds = []
    for policy_json in members:
        folder = policy_json.parent
        assert policy_json.name == "policy.json" and (folder / "policy_weights.pt").is_file()
        assert not (folder / "model.zip").exists() and not (folder / "vecnormalize.pkl").exists()  # no pickle
        manifest = json.loads((folder / "manifest.json").read_text())
        config = json.loads((folder / "train_config.json").read_text())
        assert manifest["command"].startswith(f"python baselines/train_shipped_policies.py {name}")
        assert manifest["seed"] == config["seed"] and folder.name == f"seed_{config['seed']}"
        assert config["physics_timestep"] == 0.01
        assert manifest["wall_time_s"] > 0
        assert set(manifest["versions"]) >= {"mujoco", "stable_baselines3", "torch"}
        steps, returns, lengths = _curve(folder)
        # to the end, last rollout logged
        assert steps[-1] >= 0.99 * manifest["config"]["total_timesteps"] and np.all(np.diff(steps) > 0)
        last = slice(-max(len(steps) // 10, 1), None)
        assert returns[last].mean() > returns[:3].mean() + 50.0  # it learnt
        assert manifest["final_mean_return"] == pytest.approx(returns[last].mean(), rel=0.01)
        seeds.append(config["seed"])
    assert len(set(seeds)) == len(seeds)


def _transport_metrics(policy, preset="nominal", seed=0):
    result = evaluation.evaluate(policy, "transport", episodes=1, seed=seed, env_kwargs={"preset": preset})
    episode = result["per_episode"][0]
    records = episode["records"]
    from formation_mj.studies.compare import episode_energy

    motor = evaluation.make_env("transport").robot.motor
    return episode, episode_energy(records, motor, 1.0)


@pytest.mark.slow
def test_the_nominal_family_meets_the_targets_on_the_nominal_cell():
    """Every seed carries the box; most seeds, and the family's median, meet the targets —
    RMS ≤ 0.05 m, energy ≤ 3× the seed 000 controller's, saturated fraction ≤ 0.3 (the
    bang-bang policies shipped before used 8-23× the energy and saturated 58-99 % of the
    steps). On this episode four of the five seeds meet all three; seed 1 stays bang-bang
    (measured: 0.10 m, 71 J against the controller's 8 J, 69 % saturated). Over the results page
    comparison's 10 episodes three seeds meet them and the family's mean energy is 3.4× the
    controller's (seeds 1 and 3): the variance of the learning method the family makes
    visible, reported as such."""
    controller, controller_energy = _transport_metrics("s000_saturated_tracking")
    rms, energy, saturated = [], [], []
    for member in shipped_policy_members("ppo_transport_nominal"):
        episode, joules = _transport_metrics(load_policy(member.parent))
        assert episode["end"] == "truncated" and not episode["metrics"]["payload_dropped"]
        rms.append(episode["metrics"]["rms_error"])
        energy.append(joules)
        saturated.append(episode["metrics"]["saturated_fraction"])
    rms, energy, saturated = np.array(rms), np.array(energy), np.array(saturated)
    meets = (rms <= 0.05) & (energy <= 3.0 * controller_energy) & (saturated <= 0.3)
    assert meets.sum() >= 3, (rms, energy, controller_energy, saturated)
    assert (np.median(rms) <= 0.05 and np.median(energy) <= 3.0 * controller_energy
            and np.median(saturated) <= 0.3)
    assert rms.max() < controller["metrics"]["rms_error"]  # even the bang-bang seed beats the paper's lag


@pytest.mark.slow
def test_shipped_tracking_policy_tracks():
    policy = load_policy(shipped_policy_path("ppo_tracking").parent)
    result = evaluation.evaluate(policy, "tracking", episodes=1, seed=0)
    assert result["lengths"] == [400] and result["terminated"] == 0
    assert result["mean_rms_error"] < 0.05


@pytest.mark.slow
def test_shipped_follow_family_keeps_the_chain():
    """Every seed of ppo_follow_randomized keeps the column to the end on nominal and icy
    floors (seed 001's l–ψ controller on the same episodes is the reference)."""
    for member in shipped_policy_members("ppo_follow_randomized"):
        policy = load_policy(member.parent)
        for preset in ("nominal", "slippery"):
            learnt = evaluation.evaluate(policy, "follow", episodes=1, seed=0, env_kwargs={"preset": preset})
            assert learnt["lengths"] == [300] and learnt["terminated"] == 0, (member, preset)
            assert learnt["mean_rms_error"] < 0.25, (member, preset, learnt["mean_rms_error"])


@pytest.mark.parametrize("task, file, labels", [
    ("transport", "compare_transport.toml", {"s000_paper": 1, "s000_tuned": 1, "s000_tuned_obs": 1,
                                             "ppo_nominal": 5, "ppo_randomized": 3}),
    ("follow", "compare_follow.toml", {"s001_lpsi_paper": 1, "s001_lpsi_tuned": 1, "s001_lpsi_tuned_obs": 1,
                                       "ppo_follow": 3}),
])
def test_the_readmes_policy_files_resolve(task, file, labels):
    """The comparisons of docs/results/compare.md: the paper's and the tuned sets (shipped), the learned
    families with their seeds."""
    from formation_mj.resources import ASSETS_DIR
    from formation_mj.studies.contestants import group, load_policy_file, resolve_all

    refs = resolve_all(load_policy_file(ASSETS_DIR.parent / "baselines" / file), task)
    rows = group(refs)
    assert {label: len(members) for label, members in rows.items()} == labels
    assert {r.observe for r in rows[list(labels)[2]]} == {"observations"}
    tuned = rows[list(labels)[1]][0]
    assert tuned.param_set and tuned.params


@pytest.mark.slow
def test_the_study_c_follower_scores_better_but_does_not_get_round_the_corner():
    """Seed 004 Study C (the seed 004 paper page, "A learned follower in Study C"): on the same episode the
    shipped PPO follower and the analytical s004_fov both run the corridor's 648 steps
    without a collision; PPO's RMS place error is less than half of s004_fov's (measured
    1.11 m against 2.93 m) — by parking where the leader is ρ_d ahead through the wall,
    still more than 0.5 m from its place: the reward gap the paper page describes."""
    kwargs = {"controller": "s004_fov"}
    analytical = evaluation.evaluate("s004_fov", "follow", episodes=1, seed=0, env_kwargs=kwargs)
    policy = load_policy(shipped_policy_members("ppo_follow_study_c")[0].parent)
    learnt = evaluation.evaluate(policy, "follow", episodes=1, seed=0, env_kwargs=kwargs)
    for result in (analytical, learnt):
        assert result["lengths"] == [648] and result["terminated"] == 0
    assert learnt["mean_rms_error"] < 0.5 * analytical["mean_rms_error"]
    assert learnt["mean_rms_error"] > 0.5 and learnt["never_settled"] == 1
