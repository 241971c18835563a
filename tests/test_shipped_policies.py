"""The shipped trained policies load by name and do their task; their learning curves show
the episode length growing to the time limit as the return improves."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from formation_mj.resources import POLICIES_DIR, shipped_policies, shipped_policy_path
from formation_mj.rl import evaluation
from formation_mj.rl.training import load_policy

# follow_v0 preset -> bound on ppo_follow_randomized's RMS place error [m] over the last half
# (measured on 4 episodes: 0.112 nominal, 0.124 slippery; s001_lpsi 0.052, 0.072)
FOLLOW_BOUND = {"nominal": 0.2, "slippery": 0.25}
TRANSPORT = {  # name -> (preset, bound on the RMS place error over the last half [m])
    "ppo_transport_nominal": ("nominal", 0.08),  # measured 0.023 (seed 000 controller: 0.186)
    "ppo_transport_randomized": ("slippery", 0.4),  # measured 0.125 on ice; the controller: 0.81
}


def _curve(name):
    with (POLICIES_DIR / name / "learning_curve.csv").open() as f:
        rows = list(csv.DictReader(f))
    return (np.array([float(r["timesteps"]) for r in rows]), np.array([float(r["mean_return"]) for r in rows]),
            np.array([float(r["mean_length"]) for r in rows]))


@pytest.mark.parametrize("name", sorted(TRANSPORT) + ["ppo_follow_randomized", "ppo_follow_study_c",
                                                      "ppo_tracking"])
def test_each_shipped_policy_has_its_files_and_a_curve_that_learnt_to_last(name):
    assert name in shipped_policies()
    folder = POLICIES_DIR / name
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["command"].startswith("python baselines/train_shipped_policies.py " + name)
    assert (folder / "vecnormalize.pkl").is_file() and (folder / "train_config.json").is_file()
    steps, returns, lengths = _curve(name)
    assert steps[-1] >= manifest["config"]["total_timesteps"]
    first, last = slice(0, 3), slice(-max(len(steps) // 10, 1), None)  # the first rollouts; the last tenth
    if name in TRANSPORT:  # random actions crash within tens of steps: it learnt to last
        assert lengths[first].mean() < 0.5 * 300 and lengths[last].mean() > 0.95 * 300
    elif name == "ppo_follow_randomized":  # random followers touch a neighbour now and then
        assert lengths[last].mean() > 0.95 * 300
    elif name == "ppo_follow_study_c":  # Study C's 648 steps; a wall ends an episode early
        assert lengths[last].mean() > 0.95 * 648
    else:  # Tracking-v0's robot rarely strays 2 m in 400 steps, even at random
        assert lengths[last].mean() > 0.95 * 400
    assert returns[last].mean() > returns[first].mean() + 50.0


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(TRANSPORT))
def test_shipped_transport_policies_carry_the_box(name):
    preset, bound = TRANSPORT[name]
    policy = load_policy(shipped_policy_path(name))
    result = evaluation.evaluate(policy, "transport", episodes=1, seed=0, env_kwargs={"preset": preset})
    episode = result["per_episode"][0]
    assert result["lengths"] == [300] and episode["end"] == "truncated"
    assert not episode["metrics"]["payload_dropped"]
    assert result["mean_rms_error"] < bound


@pytest.mark.slow
def test_shipped_tracking_policy_tracks():
    policy = load_policy(shipped_policy_path("ppo_tracking"))
    result = evaluation.evaluate(policy, "tracking", episodes=1, seed=0)
    assert result["lengths"] == [400] and result["terminated"] == 0
    assert result["mean_rms_error"] < 0.01  # measured 0.0004 (the seed 000 controller: 0.117)


@pytest.mark.slow
def test_shipped_follow_policy_keeps_the_chain_on_ice_and_in_the_nominal_env():
    """ppo_follow_randomized (trained on follow_v0's random paths, μ ∈ [0.05, 1], battery
    ∈ [35 %, 100 %]) against seed 001's l–ψ controller on the same episodes."""
    policy = load_policy(shipped_policy_path("ppo_follow_randomized"))
    for preset in ("nominal", "slippery"):
        learnt = evaluation.evaluate(policy, "follow", episodes=2, seed=0, env_kwargs={"preset": preset})
        lpsi = evaluation.evaluate("s001_lpsi", "follow", episodes=2, seed=0, env_kwargs={"preset": preset})
        assert learnt["lengths"] == [300, 300] and learnt["terminated"] == 0
        assert learnt["mean_rms_error"] < FOLLOW_BOUND[preset], (preset, learnt["mean_rms_error"],
                                                                  lpsi["mean_rms_error"])


@pytest.mark.slow
def test_shipped_study_c_policy_stops_at_the_corner_too():
    """ppo_follow_study_c against s004_fov in seed 004 Study C's corridor (controller="s004_fov"):
    the learned follower scores a lower place error (RMS 1.08 m against 2.93 m) but does not
    get round the corner either. It loses the leader at 14.4 s (s004_fov: 14.35 s), then parks
    0.6 m from the tip of the separating wall, where the leader in the next lane is ρ_d away
    ahead of it — through the wall: follow_v0's (d, φ) place is met without a line of sight."""
    from formation_mj.envs import follow_v0
    from formation_mj.rl.policies import from_sb3

    env = follow_v0.parallel_env(controller="s004_fov")
    policy = from_sb3(load_policy(shipped_policy_path("ppo_follow_study_c")), env)
    layout = env.observation_layout
    obs, infos = env.reset(seed=0)
    policy.reset(obs, infos)
    visible, sight, place_error, position = [], [], [], []
    while env.agents:
        obs, _, terms, _, infos = env.step(policy.act(obs, infos))
        visible.append(obs["follower_0"][layout.index("leader_visible")])
        sight.append(env.sim.line_of_sight(1, 0))
        place_error.append(infos["follower_0"]["place_error"])
        position.append(env.poses[1, :2].copy())
    t = np.arange(1, len(visible) + 1) * env.params["control_dt"]
    visible, sight, position = np.array(visible), np.array(sight), np.array(position)
    assert not terms["follower_0"] and len(t) == 648            # no collision, to the end
    assert 13.0 < t[np.argmax(visible == 0.0)] < 16.0           # lost at the first corner
    assert not visible[t > 20.0].any() and not sight[t > 20.0].any()
    assert place_error[int(20.0 / 0.05) - 1] < 0.1               # "in formation" through the wall
    assert np.linalg.norm(position[-1] - position[t > 22.4][0]) < 0.05  # stopped for the last 10 s
    assert np.linalg.norm(position[-1] - (2.586, -0.636)) < 0.8  # by the separating wall's tip
