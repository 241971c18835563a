"""The seed 004 camera: nearest obstacle point and line of sight on both backends, the field
of view and range limits, the sample rate, dropout and noise from the seeded generator,
``[sensors.camera]`` and the runner's wiring."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from formation_mj.control.camera import Camera, CameraSpec
from formation_mj.control.controllers.base import Controller, ControlOutput
from formation_mj.errors import ConfigError
from formation_mj.physics import make_simulator
from formation_mj.physics.footprints import disc_obstacle_gap
from formation_mj.physics.mujoco_backend import FAN_SPACING
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.world import Obstacle, RobotPlacement
from formation_mj.pipeline.scenario import scenario_from_dict

REPO = Path(__file__).resolve().parent.parent
BURGER = ROBOTS["burger"]
U = ((0.0, -0.5), (0.6, -0.5), (0.6, 0.5), (0.0, 0.5), (0.0, 0.25), (0.4, 0.25), (0.4, -0.25),
     (0.0, -0.25))
HEX = ((0.0, -0.3), (0.3, -0.45), (0.6, -0.3), (0.6, 0.3), (0.3, 0.45), (0.0, 0.3))
OBSTACLES = {
    "box": Obstacle("box", (0.2, 0.3, 0.2), 0.3, 0.2, 0.4),
    "wall": Obstacle("wall", (0.6, 0.02, 0.2), 0.0, 0.0, -0.3),
    "cylinder": Obstacle("cylinder", (0.25, 0.2), 0.0, 0.0),
    "convex polygon": Obstacle("polygon", (0.2,), -0.3, 0.0, 1.0, HEX),
    "U polygon": Obstacle("polygon", (0.2,), -0.3, 0.0, 0.2, U),
}


def _two_robots(backend: str, obstacles=(), follower=(0.0, 0.0, 0.0), leader=(1.0, 0.0, 0.0)):
    return make_simulator(backend, [RobotPlacement(BURGER, *follower), RobotPlacement(BURGER, *leader)],
                          0.02, obstacles=obstacles)


# --- nearest obstacle ------------------------------------------------------------------------
@pytest.mark.parametrize("kind", list(OBSTACLES))
def test_nearest_obstacle_agrees_between_backends_within_the_ray_spacing(kind):
    """60 random robot poses around each obstacle, mostly facing it, and random sectors: the
    MuJoCo fan is never
    nearer than the exact point, at most δ·d farther (δ = FAN_SPACING, d the distance: the
    miss at a corner between two rays) and its bearing within δ. Measured (seed 0): at most
    0.40 % of d farther (a cylinder: 0.005 %), bearings within 0.0080 rad of the exact ones
    (δ = 0.0087 rad)."""
    obstacle = OBSTACLES[kind]
    rng = np.random.default_rng(0)
    compared = 0
    for _ in range(60):
        while True:
            x, y = rng.uniform(-1.5, 1.5, size=2)
            if disc_obstacle_gap(x, y, BURGER.body_radius, obstacle) > 0.0:
                break
        towards = math.atan2(obstacle.y - y, obstacle.x - x)
        pose = (x, y, towards + rng.uniform(-1.5, 1.5))
        half, reach = rng.uniform(0.2, 1.6), rng.uniform(1.0, 3.0)
        readings = {}
        for backend in ("kinematic", "mujoco"):
            sim = make_simulator(backend, [RobotPlacement(BURGER, *pose)], 0.02, obstacles=[obstacle])
            readings[backend] = sim.nearest_obstacle(0, -half, half, reach)
        (dk, bk), (dm, bm) = readings["kinematic"], readings["mujoco"]
        if math.isinf(dk):
            assert math.isinf(dm) and math.isnan(bm) and math.isnan(bk)
            continue
        if math.isinf(dm):  # the exact point sits between two rays at the edge of the range
            assert dk > reach * (1.0 - FAN_SPACING)
            continue
        compared += 1
        assert dm >= dk - 1e-6
        assert dm - dk <= FAN_SPACING * dk + 1e-6
        assert abs(bm - bk) <= FAN_SPACING + 1e-9
        assert -half - 1e-12 <= bk <= half + 1e-12
    assert compared >= 30


def test_nearest_obstacle_exact_values():
    """Robot at the origin facing +x. A wall's face at x = 0.98 (half thickness 0.02 about
    x = 1): straight ahead, or on the bounding ray of a sector that misses the foot point."""
    wall = Obstacle("wall", (1.0, 0.02, 0.2), 1.0, 0.0, math.pi / 2)
    sim = _two_robots("kinematic", [wall], leader=(-1.0, 0.0, 0.0))
    assert sim.nearest_obstacle(0, -0.5, 0.5, 2.0) == pytest.approx((0.98, 0.0))
    assert sim.nearest_obstacle(0, 0.2, 0.6, 2.0) == pytest.approx((0.98 / math.cos(0.2), 0.2))
    assert sim.nearest_obstacle(0, -0.6, -0.3, 2.0) == pytest.approx((0.98 / math.cos(0.3), -0.3))
    d, b = sim.nearest_obstacle(0, -0.5, 0.5, 0.9)  # out of range
    assert math.isinf(d) and math.isnan(b)
    d, b = sim.nearest_obstacle(0, 2.0, 3.0, 5.0)  # behind: the wall's ends at ±1 m are out of view
    assert math.isinf(d) and math.isnan(b)
    # the bounding ray of a sector beside the face: where it meets the face
    assert sim.nearest_obstacle(0, 0.7, 1.2, 5.0) == pytest.approx((0.98 / math.cos(0.7), 0.7))
    # a box's corner (0.7, 0.7) straight ahead of a robot facing it diagonally
    box = Obstacle("box", (0.3, 0.3, 0.2), 1.0, 1.0)
    sim = _two_robots("kinematic", [box], follower=(0.0, 0.0, math.pi / 4), leader=(-1.0, 0.0, 0.0))
    assert sim.nearest_obstacle(0, -0.3, 0.3, 2.0) == pytest.approx((0.7 * math.sqrt(2.0), 0.0))
    # a cylinder whose nearest point is outside the sector: where the bounding ray cuts it
    cylinder = Obstacle("cylinder", (0.5, 0.2), 2.0, 0.0)
    sim = _two_robots("kinematic", [cylinder], leader=(-1.0, 0.0, 0.0))
    assert sim.nearest_obstacle(0, -0.4, 0.4, 3.0) == pytest.approx((1.5, 0.0))
    a = 0.2  # the ray at bearing 0.2 first meets the circle at s = 2cos a − sqrt(0.25 − 4 sin² a)
    s = 2 * math.cos(a) - math.sqrt(0.25 - 4 * math.sin(a) ** 2)
    assert sim.nearest_obstacle(0, a, 0.5, 3.0) == pytest.approx((s, a))
    # a full turn of view sees the nearest point whatever its bearing
    sim = _two_robots("kinematic", [cylinder], follower=(0.0, 0.0, math.pi))
    assert sim.nearest_obstacle(0, -math.pi, math.pi, 3.0) == pytest.approx((1.5, math.pi))


def test_nearest_obstacle_sees_the_notch_of_a_u_not_its_hull():
    """From inside the U's notch (bottom at x = 1.4, sides at y = ±0.25) looking ahead."""
    obstacle = Obstacle("polygon", (0.2,), 1.0, 0.0, 0.0, U)
    for backend in ("kinematic", "mujoco"):
        sim = make_simulator(backend, [RobotPlacement(BURGER, 1.0, 0.0, 0.0)], 0.02, obstacles=[obstacle])
        d, b = sim.nearest_obstacle(0, -0.2, 0.2, 2.0)
        assert d == pytest.approx(0.4, abs=1e-5) and b == pytest.approx(0.0, abs=FAN_SPACING)
        d, b = sim.nearest_obstacle(0, -math.pi / 2, math.pi / 2, 2.0)
        assert d == pytest.approx(0.25, abs=1e-5) and abs(b) == pytest.approx(math.pi / 2, abs=1e-9)


# --- the camera ------------------------------------------------------------------------------
SPEC = CameraSpec(rho_min=0.3, rho_max=2.0, alpha_min=-0.6, alpha_max=0.5, obstacle_range=1.5)


def _camera(sim, spec=SPEC, seed=0, targets=(1, -1)):
    """A camera on ``sim``; by default robot 0 watches robot 1."""
    return Camera(spec, sim, 0.02, np.random.default_rng(seed), list(targets))


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_the_leader_is_seen_only_inside_the_field_of_view_and_range(backend):
    sim = _two_robots(backend)
    camera = _camera(sim, targets=(1, -1))  # robot 0 watches robot 1
    cases = [  # (ρ, α) of robot 1 in robot 0's frame, visible
        (1.0, 0.5 - 1e-3, True), (1.0, 0.5 + 1e-3, False), (1.0, -0.6 + 1e-3, True),
        (1.0, -0.6 - 1e-3, False), (2.0 - 1e-3, 0.0, True), (2.0 + 1e-3, 0.0, False),
        (0.3 + 1e-3, 0.1, True), (0.3 - 1e-3, 0.1, False), (1.0, math.pi, False),
    ]
    heading = 0.7  # robot 0's heading: bearings are in its frame
    for k, (rho, alpha, visible) in enumerate(cases):
        leader = (rho * math.cos(heading + alpha), rho * math.sin(heading + alpha), 0.0)
        sim.reset(np.array([[0.0, 0.0, heading], leader]))
        sample = camera.sample(0.02 * k)
        assert sample["target"].tolist() == [1, -1]
        assert sample["visible"].tolist() == [visible, False], (rho, alpha)
        if visible:
            assert sample["rho"][0] == pytest.approx(rho, abs=1e-9)
            assert sample["alpha"][0] == pytest.approx(alpha, abs=1e-9)
        else:
            assert math.isnan(sample["rho"][0]) and math.isnan(sample["alpha"][0])
        assert math.isnan(sample["rho"][1])  # robot 1 watches nobody
        assert not sample["obstacle_seen"].any() and np.isinf(sample["obstacle_distance"]).all()


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_an_obstacle_hides_the_leader_and_is_measured(backend):
    wall = Obstacle("wall", (0.4, 0.02, 0.2), 0.6, 0.0, math.pi / 2)  # across the view at x = 0.6
    sim = _two_robots(backend, [wall], leader=(1.2, 0.0, 0.0))
    wide = CameraSpec(rho_max=3.0, alpha_min=-1.0, alpha_max=1.0, obstacle_range=1.5)
    sample = _camera(sim, wide, targets=(1, -1)).sample(0.0)
    assert sample["visible"].tolist() == [False, False]  # in view and range, but occluded
    # robot 1 (at 1.2, facing +x) has the wall behind it; robot 0 sees its face at x = 0.58
    assert sample["obstacle_seen"].tolist() == [True, False]
    assert sample["obstacle_distance"][0] == pytest.approx(0.58, abs=1e-4)
    assert sample["obstacle_bearing"][0] == pytest.approx(0.0, abs=FAN_SPACING)
    assert math.isnan(sample["obstacle_bearing"][1])
    sim.reset(np.array([[0.0, 0.0, 0.0], [1.2, 0.9, 0.0]]))  # past the wall's end: seen again
    sample = _camera(sim, wide, targets=(1, -1)).sample(0.0)
    assert sample["visible"].tolist() == [True, False]
    assert sample["rho"][0] == pytest.approx(1.5)


def test_the_camera_holds_its_sample_between_rate_ticks():
    sim = _two_robots("kinematic")
    camera = _camera(sim, CameraSpec(rho_max=3.0, rate=10.0))  # every 5 control steps of 0.02 s
    assert camera.every == 5
    first = camera.sample(0.0)
    assert first["visible"][0]
    sim.reset(np.array([[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]))  # the leader behind: out of view
    for k in range(1, 5):
        held = camera.sample(0.02 * k)
        assert held["visible"][0] and held["rho"][0] == first["rho"][0]
    assert not camera.sample(0.1)["visible"][0]  # the next tick
    held = camera.sample(0.1)
    held["rho"][:] = 5.0  # a copy: the held sample is not changed through it
    assert math.isnan(camera.sample(0.12)["rho"][0])
    camera.reset()  # forgets: samples now
    sim.reset()
    assert camera.sample(0.14)["visible"][0]
    with pytest.raises(ConfigError, match=r"camera\.rate: the camera period 1/30 s must be a whole "
                                          r"multiple of control_dt = 0\.02 s"):
        _camera(sim, CameraSpec(rate=30.0))


def test_dropout_misses_about_its_probability():
    sim = _two_robots("kinematic")
    camera = _camera(sim, CameraSpec(dropout=0.25), seed=3)
    seen = np.array([camera.sample(0.02 * k)["visible"][0] for k in range(4000)])
    missed = 1.0 - seen.mean()
    # binomial standard deviation sqrt(0.25·0.75/4000) = 0.0068; measured 0.262 with seed 3
    assert abs(missed - 0.25) < 0.02


def test_noise_has_the_configured_spread():
    sim = _two_robots("kinematic")
    camera = _camera(sim, CameraSpec(noise_rho=0.02, noise_alpha=0.01), seed=5)
    samples = [camera.sample(0.02 * k) for k in range(4000)]
    rho = np.array([s["rho"][0] for s in samples]) - 1.0
    alpha = np.array([s["alpha"][0] for s in samples])
    assert rho.std() == pytest.approx(0.02, rel=0.05) and abs(rho.mean()) < 3 * 0.02 / math.sqrt(4000)
    assert alpha.std() == pytest.approx(0.01, rel=0.05) and abs(alpha.mean()) < 3 * 0.01 / math.sqrt(4000)


def test_the_same_seed_gives_bit_identical_samples():
    spec = CameraSpec(rho_max=3.0, rate=25.0, noise_rho=0.03, noise_alpha=0.02, dropout=0.3)

    def samples(seed):
        sim = _two_robots("kinematic", [OBSTACLES["cylinder"]], follower=(-1.2, 0.5, -0.2),
                          leader=(0.6, 0.6, 0.0))
        camera = _camera(sim, spec, seed=seed, targets=(1, 0))
        out = []
        for k in range(300):
            sim.step(np.array([[0.1, 0.3], [0.05, -0.2]]))
            out.append(camera.sample(0.02 * (k + 1)))
        return {key: np.array([s[key] for s in out]) for key in out[0]}

    a, b, c = samples(7), samples(7), samples(8)
    for key in a:
        assert a[key].tobytes() == b[key].tobytes(), key
    assert not np.array_equal(a["rho"], c["rho"], equal_nan=True)
    assert 0 < a["visible"].sum() < a["visible"].size  # both seen and missed along the way


def test_camera_targets_are_checked():
    sim = _two_robots("kinematic")
    with pytest.raises(ConfigError, match="robot 1 watches 1"):
        _camera(sim, targets=(-1, 1))
    with pytest.raises(ConfigError, match="one target per robot"):
        _camera(sim, targets=(-1,))


# --- [sensors.camera] ------------------------------------------------------------------------
def _consolini() -> dict:
    return tomllib.loads((REPO / "envs" / "s002_consolini.toml").read_text())


def test_sensors_camera_is_parsed_into_a_camera_spec():
    data = _consolini()
    data["sensors"] = {"camera": {"rho_min": 0.2, "rho_max": 4, "alpha_min": -0.7, "alpha_max": 0.8,
                                  "obstacle_range": 1.2, "rate": 20.0, "noise_rho": 0.01,
                                  "noise_alpha": 0.002, "dropout": 0.1}}
    spec = scenario_from_dict(data).camera
    assert spec == CameraSpec(0.2, 4.0, -0.7, 0.8, 1.2, 20.0, 0.01, 0.002, 0.1)
    assert scenario_from_dict(_consolini()).camera is None
    data["sensors"] = {"camera": {}}
    assert scenario_from_dict(data).camera == CameraSpec()


@pytest.mark.parametrize("camera, field, words", [
    ({"alpha_max": 0.0}, "sensors.camera.alpha_max", "outside the allowed range (0, 3.14159]"),
    ({"alpha_min": 0.1}, "sensors.camera.alpha_min", "outside the allowed range [-3.14159, 0)"),
    ({"alpha_max": 4.0}, "sensors.camera.alpha_max", "outside"),
    ({"rho_min": 2.0, "rho_max": 1.0}, "sensors.camera.rho_max", "must be above rho_min = 2 m"),
    ({"rho_min": -0.1}, "sensors.camera.rho_min", "outside"),
    ({"obstacle_range": 0.0}, "sensors.camera.obstacle_range", "outside"),
    ({"dropout": 1.5}, "sensors.camera.dropout", "outside the allowed range [0, 1]"),
    ({"noise_rho": -1.0}, "sensors.camera.noise_rho", "outside"),
    ({"rate": 30.0}, "sensors.camera.rate", "whole multiple of control_dt = 0.01 s"),
    ({"rate": "fast"}, "sensors.camera.rate", "expected a number"),
    ({"fov": 1.0}, "sensors.camera.fov", "unknown key"),
])
def test_bad_camera_tables_name_the_field(camera, field, words):
    data = _consolini()
    data["sensors"] = {"camera": camera}
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(data, source="x.toml")
    assert err.value.field == field and words in err.value.message
    assert str(err.value).startswith(f"x.toml: {field}: ")


def test_bad_sensors_tables_name_the_field():
    for sensors, field in (({"lidar": {}}, "sensors.lidar"), ({"camera": 3}, "sensors.camera"),
                           ([1], "sensors")):
        data = _consolini()
        data["sensors"] = sensors
        with pytest.raises(ConfigError) as err:
            scenario_from_dict(data)
        assert err.value.field == field


# --- the runner's wiring ---------------------------------------------------------------------
class _Watcher(Controller):
    """Stands still and keeps what its camera showed; robot 1 follows robot 0."""

    name = "watcher"
    needs_camera = True

    def __init__(self, spec):
        self.spec, self.seen = spec, []

    @classmethod
    def build(cls, table, params, reference, formation, robots, field):
        return cls(None)

    def leaders_of(self, i):
        return (0,) if i == 1 else ()

    def camera_spec(self):
        return self.spec

    def reset(self, n_robots, dt, observation):
        self.n = n_robots

    def compute(self, observation):
        self.seen.append(observation.extras["camera"])
        return ControlOutput(np.zeros((self.n, 2)), observation.poses[:, :2].copy())


def test_controllers_declare_no_camera_by_default():
    assert Controller.needs_camera is False
    controller = scenario_from_dict(_consolini()).make_controller()  # a real one: s002
    assert controller.needs_camera is False and controller.camera_spec() is None


def test_the_runner_gives_a_camera_controller_its_camera():
    from formation_mj.pipeline.runner import run

    data = _consolini()
    data["duration"] = 0.1
    scenario = scenario_from_dict(data)
    # R_1 at (3, 1.5, π/8) sees R_0 at (5, 2): ρ = 2.06 m, α = atan2(0.5, 2) − π/8 = −0.148 rad
    watcher = _Watcher(CameraSpec(rho_max=3.0, rate=50.0))
    run(scenario, controller=watcher, verbose=False, progress=False)
    assert len(watcher.seen) == 10
    first = watcher.seen[0]
    assert first["target"].tolist() == [-1, 0] and first["visible"].tolist() == [False, True]
    assert first["rho"][1] == pytest.approx(math.hypot(2.0, 0.5))
    assert first["alpha"][1] == pytest.approx(math.atan2(0.5, 2.0) - math.pi / 8)
    assert set(first) == {"target", "visible", "rho", "alpha", "obstacle_seen", "obstacle_distance",
                          "obstacle_bearing"}
    # the scenario's [sensors.camera] wins over the controller's: out of its 2 m range now
    data["sensors"] = {"camera": {"rho_max": 2.0}}
    watcher = _Watcher(CameraSpec(rho_max=3.0))
    run(scenario_from_dict(data), controller=watcher, verbose=False, progress=False)
    assert not watcher.seen[0]["visible"][1]
    # a controller that needs a camera and declares none, in a scenario without one
    with pytest.raises(ConfigError, match=r"sensors\.camera: controller 'watcher' needs a camera"):
        run(scenario, controller=_Watcher(None), verbose=False, progress=False)
