"""follow_v0 with obstacles and seed 004's field-of-view camera: the predecessor is seen only
through the camera (lost behind a wall or outside the field of view), obstacles are
collisions, and bad keywords name themselves — on both backends."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_mj.envs import follow_v0
from formation_mj.errors import ConfigError

CAMERA = {"rho_min": 0.1, "rho_max": 1.5, "alpha_min": -0.6, "alpha_max": 0.6, "obstacle_range": 1.0}
BACKENDS = ["kinematic", "mujoco"]


def _env(backend, **kwargs):
    kwargs.setdefault("leader", {"kind": "line", "v": 0.1})
    kwargs.setdefault("start_noise", (0.0, 0.0))
    return follow_v0.parallel_env(backend=backend, n_followers=1, camera=CAMERA, **kwargs)


def _field(env, obs, name):
    return float(obs["follower_0"][env.observation_layout.index(name)])


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_camera_sees_the_leader_ahead_and_measures_it(backend):
    env = _env(backend, start_lag=0.0)
    obs, _ = env.reset(seed=0)
    assert _field(env, obs, "leader_visible") == 1.0
    assert _field(env, obs, "leader_range") == pytest.approx(0.4, abs=1e-6)
    assert _field(env, obs, "leader_bearing") == pytest.approx(0.0, abs=1e-6)
    assert "place_error" not in env.observation_layout._slices  # a camera does not measure it
    assert _field(env, obs, "obstacle_seen") == 0.0 and _field(env, obs, "obstacle_distance") == 1.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_wall_between_them_hides_the_leader_and_is_the_nearest_obstacle(backend):
    # a thin wall across the line of sight, 0.2 m ahead of the follower (which starts at x = -0.4)
    wall = {"kind": "wall", "size": [0.02, 0.3, 0.3], "position": [-0.2, 0.0], "yaw": 0.0}
    env = _env(backend, start_lag=0.0, obstacles=[wall])
    obs, _ = env.reset(seed=0)
    assert _field(env, obs, "leader_visible") == 0.0
    assert _field(env, obs, "leader_range") == 0.0
    assert _field(env, obs, "obstacle_seen") == 1.0
    # the wall's near face is at x = -0.22: 0.18 m ahead (MuJoCo's ray fan: within 0.5 %)
    assert _field(env, obs, "obstacle_distance") == pytest.approx(0.18, rel=0.01)
    assert _field(env, obs, "obstacle_bearing") == pytest.approx(0.0, abs=0.01)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_leader_outside_the_field_of_view_is_lost(backend):
    env = _env(backend, start_lag=0.0, psi_d=math.pi - 1.0)  # the leader 57° off the follower's axis
    obs, _ = env.reset(seed=0)
    assert _field(env, obs, "leader_visible") == 0.0
    env = _env(backend, start_lag=0.0, psi_d=math.pi - 0.5)  # behind-left at 29°: inside α_max = 0.6 rad
    obs, _ = env.reset(seed=0)
    assert _field(env, obs, "leader_visible") == 1.0
    assert _field(env, obs, "leader_bearing") == pytest.approx(-0.5, abs=1e-6)  # to its right


@pytest.mark.parametrize("backend", BACKENDS)
def test_driving_into_an_obstacle_is_a_collision(backend):
    box = {"kind": "polygon", "size": [0.2], "vertices": [[0.5, -0.1], [0.5, -0.5], [0.8, -0.3]]}
    env = follow_v0.parallel_env(backend=backend, n_followers=1, obstacles=[box],
                                 leader={"kind": "line", "v": 0.0}, start_noise=(0.0, 0.0),
                                 psi_d=-math.pi / 2, l_d=0.3)  # the follower beside the leader
    env.reset(seed=0)
    act = {"follower_0": np.array([1.0, 0.0], np.float32)}
    for _ in range(60):
        _, rewards, terms, _, infos = env.step(act)
        if terms["follower_0"]:
            break
    assert terms["follower_0"] and infos["follower_0"]["collision"]
    assert not env.sim.collisions().robots and env.sim.collisions().obstacles == ((1, 0),)


def test_camera_observations_stay_in_their_space_and_are_seeded():
    from formation_mj.envs.presets import PRESETS

    obstacles = [{"kind": "cylinder", "size": [0.15, 0.2], "position": [1.0, 0.5]}]
    rng = np.random.default_rng(0)
    for preset in PRESETS:
        env = follow_v0.parallel_env(backend="kinematic", preset=preset, obstacles=obstacles,
                                     camera={**CAMERA, "noise_rho": 0.02, "dropout": 0.2})
        space = env.observation_space("follower_0")
        env.reset(seed=2)
        for _ in range(80):
            if not env.agents:
                env.reset()
            obs, *_ = env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
            assert all(space.contains(o) for o in obs.values())
    runs = []
    for _ in range(2):
        env = follow_v0.parallel_env(backend="kinematic", camera={**CAMERA, "dropout": 0.3})
        env.reset(seed=5)
        runs.append([env.step({a: np.zeros(2, np.float32) for a in env.agents})[0]["follower_1"]
                     for _ in range(20)])
    assert all(np.array_equal(a, b) for a, b in zip(*runs))
    seen = [o[env.observation_layout.index("leader_visible")] for o in runs[0]]
    assert 0 < sum(seen) < 20  # the dropout acted


@pytest.mark.parametrize("kwargs, field", [
    ({"camera": {"alpha_max": -0.1}}, "follow_v0.camera"),
    ({"camera": {"fov": 1.0}}, "follow_v0.camera.fov"),
    ({"obstacles": [{"kind": "rock", "size": [1.0]}]}, r"follow_v0.obstacles\[0\].kind"),
    ({"obstacles": [{"kind": "box", "size": [0.3, 0.3, 0.2], "position": [-0.4, 0.0]}]},
     r"follow_v0.obstacles\[0\]"),  # follower_0 would start inside it
])
def test_bad_camera_and_obstacles_are_config_errors_naming_them(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        follow_v0.parallel_env(backend="kinematic", **kwargs)


# --- seed 004's controller as a policy: Study C's corridor -------------------------------------
def _study_c_episode(seed, backend="kinematic"):
    from formation_mj.rl.policies import make

    env = follow_v0.parallel_env(controller="s004_fov", backend=backend)
    policy = make("s004_fov", env)
    obs, infos = env.reset(seed=seed)
    policy.reset(obs, infos)
    modes, errors, visible = [], [], []
    while env.agents:
        obs, _, terms, _, infos = env.step(policy.act(obs, infos))
        modes.append(int(policy.last_output.info["mode"][1]))
        errors.append(infos["follower_0"]["place_error"])
        visible.append(obs["follower_0"][env.observation_layout.index("leader_visible")])
    return env, policy, np.array(modes), np.array(errors), np.array(visible), terms["follower_0"]


@pytest.mark.parametrize("seed", [0, 1])
def test_s004_in_study_cs_corridor_loses_the_leader_at_the_first_corner_and_stops(seed):
    """controller="s004_fov" is Study C (envs/s004_study_c.toml) as a follow_v0 task; the
    analytical follower fails there as in the thesis and the scenario run: the camera loses
    L at the first corner (measured 14.35 s; the scenario file's exact start: 15.25 s), F
    drives to the last detected position, stops (19.7 s) and never sees L again."""
    env, policy, modes, errors, visible, terminated = _study_c_episode(seed)
    dt = env.params["control_dt"]
    assert policy.feasibility.ok and not terminated and len(modes) == 648
    lost = np.argmax(visible == 0.0) * dt
    assert 12.0 < lost < 17.0 and not visible[int(lost / dt):].any()
    stopped = np.argmax(modes == 3) * dt
    assert lost < stopped < 23.0 and np.all(modes[int(stopped / dt):] == 3)
    assert errors[-1] > 3.0  # L went on down the next lane


def test_s004_needs_the_env_camera_and_its_family():
    from formation_mj.rl.policies import make

    with pytest.raises(ConfigError, match="through the env's camera"):
        make("s004_fov", follow_v0.parallel_env(backend="kinematic", family="dphi", d_d=1.0))
    with pytest.raises(ConfigError, match="'dphi' formation family"):
        make("s004_fov", follow_v0.parallel_env(backend="kinematic", camera=CAMERA))
