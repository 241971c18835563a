"""follow_v0 in every leader–follower controller's own terms (issue 10 §2): the formation
families (`formation_mj.control.follow_formations`), ``controller=NAME`` set-ups, each controller
acting as a policy on both backends, and the ``follow`` task of the comparison harness."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test

from formation_mj import cli
from formation_mj.control.follow_formations import FollowFormation, circle_intersection_behind
from formation_mj.envs import follow_v0
from formation_mj.errors import ConfigError
from formation_mj.rl import policies
from formation_mj.rl.evaluation import evaluate

SETUPS = list(follow_v0.controller_setups())
KEEPING = [name for name in SETUPS if name != "s004_fov"]  # s004's Study C fails by design


def _pose_of(xy, theta):
    return np.array([xy[0], xy[1], theta])


# --- the families' places ------------------------------------------------------------------
def test_each_family_places_the_follower_as_its_paper_defines():
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(-2, 2, (3, 2)), rng.uniform(-np.pi, np.pi, 3)])
    # lpsi, seed 001 (4.12)-(4.13): at l, ψ in the followed robot's frame
    f = FollowFormation("lpsi", (0, 0), (0.3, 0.5), (2.0, -1.0))
    for i in range(2):
        p = f.place(i, poses)
        rel = p - poses[0, :2]
        assert math.hypot(*rel) == pytest.approx(f.first[i])
        assert math.remainder(math.atan2(rel[1], rel[0]) - poses[0, 2] - f.second[i],
                              2 * math.pi) == pytest.approx(0, abs=1e-12)
    # dphi, seed 002 (2): at its place the follower sees the robot it follows at (d, φ) in its OWN frame
    f = FollowFormation("dphi", (0, 1), (0.4, 0.6), (-math.pi / 3, 0.4))
    for i in range(2):
        p = f.place(i, poses)
        lead, own = poses[f.follows[i]], poses[i + 1, 2]
        rel = lead[:2] - p
        c, s = math.cos(own), math.sin(own)
        body = (c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1])
        np.testing.assert_allclose(body,
                                   f.first[i] * np.array([math.cos(f.second[i]), math.sin(f.second[i])]),
                                   atol=1e-12)
    # offset, seed 003 (5): a global displacement, whatever the headings
    f = FollowFormation("offset", (0, 1), (1.0, 1.0), (0.2, 0.2))
    np.testing.assert_allclose(f.place(1, poses), poses[1, :2] - (1.0, 0.2))
    # ll, seed 001 (4.17): follower_1 at l13 from robot 0 and l23 from robot 1, behind them
    f = FollowFormation("ll", (0, 1), (0.4, 0.3), (-math.pi / 2, 0.4))
    nominal = f.nominal((0.0, 0.0, 0.0))
    np.testing.assert_allclose(nominal[1, :2], [0.0, -0.4], atol=1e-12)
    assert math.hypot(*(nominal[2, :2] - nominal[0, :2])) == pytest.approx(0.3)
    assert math.hypot(*(nominal[2, :2] - nominal[1, :2])) == pytest.approx(0.4)
    assert nominal[2, 0] < 0  # behind the leaders, (−0.278, −0.1125) as seed 001 (4.19) sets up
    np.testing.assert_allclose(nominal[2, :2], [-math.sqrt(0.09 - 0.1125 ** 2), -0.1125], atol=1e-12)


def test_circles_that_do_not_meet_give_the_proportional_point():
    p = circle_intersection_behind(np.zeros(2), 0.1, np.array([1.0, 0.0]), 0.3, 0.0)
    np.testing.assert_allclose(p, [0.25, 0.0])


# --- controller=NAME set-ups ----------------------------------------------------------------
@pytest.mark.parametrize("name", SETUPS)
def test_each_setup_passes_the_pettingzoo_checks(name):
    parallel_api_test(follow_v0.parallel_env(controller=name, backend="kinematic", max_cycles=40),
                      num_cycles=80)
    api_test(follow_v0.env(controller=name, backend="kinematic", max_cycles=20), num_cycles=40,
             verbose_progress=False)


@pytest.mark.parametrize("name", SETUPS)
def test_a_setup_starts_in_its_formation_and_observations_fit_their_space(name):
    env = follow_v0.parallel_env(controller=name, backend="kinematic", start_lag=0.0,
                                 start_noise=(0.0, 0.0))
    obs, _ = env.reset(seed=0)
    setup = follow_v0.controller_setup(name)
    assert env.formation.family == setup["family"] and env.robot.name == setup["robot"]
    assert len(env.possible_agents) == setup["n_followers"]
    layout = env.observation_layout
    for o in obs.values():
        assert env.observation_space("follower_0").contains(o)
        if setup.get("camera") is None:
            np.testing.assert_allclose(o[layout.slice("place_error")], 0.0, atol=1e-6)
        else:  # seen through the camera, at (ρ_d, α_d)
            assert o[layout.index("leader_visible")] == 1.0
            assert o[layout.index("leader_bearing")] == pytest.approx(setup["phi_d"], abs=1e-6)
    np.testing.assert_allclose([o[layout.index("leader_range")] for o in obs.values()], env.range_d,
                               atol=1e-6)
    if setup["family"] == "ll":
        assert obs["follower_1"][layout.index("leader2_range")] == pytest.approx(0.3, abs=1e-6)


def test_user_keywords_override_a_setup():
    env = follow_v0.parallel_env(controller="s003_apf_chain", n_followers=2, d_x=0.8, backend="kinematic")
    assert env.possible_agents == ["follower_0", "follower_1"]
    assert env.formation.first == (0.8, 0.8) and env.robot.name == "mtracker"


@pytest.mark.parametrize("kwargs, field", [
    ({"controller": "s005_unknown"}, "follow_v0.controller"),
    ({"family": "circle"}, "follow_v0.family"),
    ({"follows": [0, 2, 1]}, r"follow_v0.follows\[1\]"),
    ({"follows": [0, 0]}, "follow_v0.follows"),
    ({"family": "offset", "follows": [0, 0, 1]}, "follow_v0.follows"),
    ({"family": "ll", "n_followers": 1}, "follow_v0.n_followers"),
    ({"family": "ll", "l13_d": [0.3, 0.3, 0.3]}, "follow_v0.l13_d"),
    ({"family": "dphi", "phi_d": 1.6}, "follow_v0.phi_d"),
    ({"family": "offset", "d_x": 0.0}, "follow_v0.d_x"),
    ({"l_d": 0.1}, "follow_v0.lpsi"),  # robots would overlap
])
def test_bad_family_keywords_are_config_errors_naming_them(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        follow_v0.parallel_env(backend="kinematic", **kwargs)


# --- every leader-follower controller acts as a policy ----------------------------------------
# mean place error over the last half of a set-up's episode (measured kinematic / MuJoCo):
# s001_lpsi 0.022-0.030 m (the offset point's steady error on the circle), s001_ll 0.000 /
# 0.001 m, s002_consolini 0.000 / 0.004 m, s003_apf_chain 0.000 / 0.004 m; zero actions
# leave 0.5-0.9 m after 50 steps
BOUNDS = {"s001_lpsi": 0.045, "s001_ll": 0.01, "s002_consolini": 0.01, "s003_apf_chain": 0.01}


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
@pytest.mark.parametrize("name", KEEPING)
def test_each_controller_keeps_its_own_formation(name, backend):
    env = follow_v0.parallel_env(controller=name, backend=backend)
    result = evaluate(name, env, episodes=1, seed=0)
    episode = result["per_episode"][0]
    assert episode["end"] == "truncated"
    records = episode["records"]
    assert records["pose"].shape[1] == len(env.possible_agents)  # the followers' rows only
    error = np.linalg.norm(records["target"] - records["pose"][:, :, :2], axis=2)
    assert error[len(error) // 2:].mean() < BOUNDS[name]
    zero = evaluate(lambda e: _Zero(e), env, episodes=1, seed=0, max_steps=50)
    assert zero["per_episode"][0]["metrics"]["rms_error"] > 0.3


class _Zero(policies.Policy):
    """Stand still (the comparison's floor)."""

    def reset(self, observations, infos):
        self.last_command = None

    def act(self, observations, infos):
        return self.task.pack(np.zeros((self.task.n, 2)))


def test_feasibility_reports_of_the_setups_hold():
    for name in SETUPS:
        env = follow_v0.parallel_env(controller=name, backend="kinematic")
        report = policies.make(name, env).feasibility
        reports = report if isinstance(report, list) else [report]
        assert all(r.ok for r in reports), name


def test_s003_needs_one_displacement_and_s002_reports_an_infeasible_random_path():
    env = follow_v0.parallel_env(controller="s003_apf_chain", d_x=[1.0, 1.2, 1.0], backend="kinematic")
    with pytest.raises(ConfigError, match="one displacement"):
        policies.make("s003_apf_chain", env)
    # a random path turning at 0.25 rad/s at 0.05 m/s has curvature 5 rad/m: Theorem 1's (4)
    # needs K_0^+ <= 1/d = 2.5 rad/m, so the report says the formation cannot be kept
    env = follow_v0.parallel_env(controller="s002_consolini", leader="random", backend="kinematic")
    report = policies.make("s002_consolini", env).feasibility
    assert not report.ok and any("(4)" in c.equation and not c.holds for c in report.conditions)


def test_the_follow_task_of_the_comparison(tmp_path):
    out = tmp_path / "cmp"
    code = cli.main(["compare", "--task", "follow", "--controller", "s001_ll", "--policies",
                     "s001_ll", "--grid", "floor_friction=1.0,0.1", "--episodes", "2",
                     "--max-steps", "60", "--out", str(out), "--no-progress"])
    assert code == 0
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    assert len(rows) == 4 and {r["floor_friction"] for r in rows} == {"1.0", "0.1"}
    assert all(float(r["rms_error"]) < 0.1 and r["collisions"] == "0" for r in rows)
    assert "follow" in (out / "report.md").read_text()
    assert cli.main(["compare", "--task", "transport", "--controller", "s001_ll",
                     "--out", str(tmp_path / "x")]) == 2


@pytest.mark.parametrize("name", SETUPS)
def test_a_setup_keeps_observations_in_their_space_under_every_preset_and_is_seeded(name):
    from formation_mj.envs.presets import PRESETS

    rng = np.random.default_rng(0)
    for preset in PRESETS:
        env = follow_v0.parallel_env(controller=name, backend="kinematic", preset=preset,
                                     randomize={"sensor_noise": (0.0, 0.05)})
        space = env.observation_space("follower_0")
        obs, _ = env.reset(seed=1)
        for _ in range(60):
            if not env.agents:
                obs, _ = env.reset()
            obs, *_ = env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
            assert all(space.contains(o) for o in obs.values())
            assert env.state_space.contains(env.state())
    a, b = (follow_v0.parallel_env(controller=name, backend="kinematic") for _ in range(2))
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    assert all(np.array_equal(oa[k], ob[k]) for k in oa)
