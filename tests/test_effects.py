"""Seed 001's real-robot effects as scenario conditions: encoders and odometry (2.1)-(2.2),
the message channel, the controller's sample rate, wheel stiction and range sensors."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from formation_mj.control.effects import EncoderSpec
from formation_mj.control.sensing import MessageChannel, Odometry
from formation_mj.errors import ConfigError
from formation_mj.physics import make_simulator
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.world import Obstacle, RobotPlacement
from formation_mj.pipeline.runner import run
from formation_mj.pipeline.scenario import scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent
BURGER = ROBOTS["burger"]


def drive_with_odometry(spec: EncoderSpec, command, seconds=10.0, seed=0):
    sim = make_simulator("kinematic", [RobotPlacement(BURGER)], 0.01)
    odometry = Odometry(spec, sim.robots, np.random.default_rng(seed))
    odometry.reset(sim.robot_poses(), sim.wheel_angles())
    for _ in range(int(seconds / 0.01)):
        sim.step(np.array([command]))
        odometry.update(sim.wheel_angles(), 0.01)
    return sim.robot_poses()[0], odometry.pose[0]


def test_odometry_follows_the_truth_within_the_tick_resolution():
    """1.5 m on an arc: the odometry stays within 2 mm (the Euler step of (2.2) at 100 Hz
    and the 51 µm tick) and 1e-3 rad of the truth."""
    truth, odo = drive_with_odometry(EncoderSpec(ticks_per_rev=4096), [0.15, 0.3])
    assert np.linalg.norm(truth[:2] - odo[:2]) < 0.002
    assert abs(truth[2] - odo[2]) < 1e-3


def test_missing_ticks_ruin_the_odometry():
    """Seed 001 Fig. 4.7: 10 % of samples lose one tick on the left, two on the right."""
    exact_truth, exact = drive_with_odometry(EncoderSpec(ticks_per_rev=1024), [0.15, 0.0])
    truth, faulty = drive_with_odometry(EncoderSpec(ticks_per_rev=1024, missing_rate=(0.1, 0.1),
                                                    missing_size=(1, 2)), [0.15, 0.0])
    assert np.linalg.norm(exact[:2] - exact_truth[:2]) < 0.001
    # 1000 samples; the right side loses 0.1 x 2 - 0.1 x 1 = 0.1 tick more per sample than the
    # left: the heading drifts by about -100 ticks x 0.2 mm / 0.16 m = -0.13 rad.
    tick = 2 * np.pi * BURGER.wheel_radius / 1024
    assert faulty[2] == pytest.approx(-100 * tick / BURGER.wheel_separation, rel=0.25)
    assert np.linalg.norm(faulty[:2] - truth[:2]) > 0.05


def test_tick_noise_is_zero_mean():
    ends = [drive_with_odometry(EncoderSpec(ticks_per_rev=1024, noise=2), [0.15, 0.0], 5.0, s)[1]
            for s in range(8)]
    along = np.array([e[0] for e in ends])
    assert abs(along.mean() - 0.75) < 0.03 and along.std() > 1e-3


def test_channel_delays_and_loses_messages():
    rng = np.random.default_rng(0)
    channel = MessageChannel(3, delay=2, loss=0.0, rng=rng)
    states = [np.full((3, 5), float(k)) for k in range(6)]
    channel.reset(states[0])
    for k in range(1, 6):
        channel.exchange(states[k])
        if k >= 3:  # what robot 0 knows of robot 1 is two updates old
            assert channel.received[0, 1, 0] == k - 2 and channel.fresh[0, 1]
        assert channel.received[1, 1, 0] == k  # own state is never delayed
    lossy = MessageChannel(4, delay=0, loss=0.5, rng=rng)
    lossy.reset(np.zeros((4, 5)))
    fresh = []
    for _ in range(400):
        lossy.exchange(np.ones((4, 5)))
        fresh.append(lossy.fresh[~np.eye(4, dtype=bool)])
    assert np.mean(fresh) == pytest.approx(0.5, abs=0.03)


def pentagon(effects=None, duration=40.0, **changes):
    data = tomllib.loads((ROOT / "envs" / "s000_ex2_pentagon.toml").read_text())
    data["duration"] = duration
    if effects is not None:
        data["effects"] = effects
    data.update(changes)
    return scenario_from_dict(data, "s000_ex2_pentagon.toml")


def test_controller_rate_holds_the_output_between_samples():
    result = run(pentagon({"controller_rate": 2.0}, duration=5.0), progress=False, verbose=False)
    cmd = result.records["cmd"]  # control_dt 0.01 s: 50 steps per controller sample
    for start in range(0, len(cmd), 50):
        assert np.all(cmd[start:start + 50] == cmd[start])
    assert not np.all(cmd[0] == cmd[50])


def test_encoders_make_the_controller_see_odometry_and_missing_ticks_break_the_formation():
    ideal = run(pentagon({"odometry": {"ticks_per_rev": 1024}}, 100.0), progress=False, verbose=False)
    faulty = run(pentagon({"odometry": {"ticks_per_rev": 1024, "missing_rate": [0.1, 0.1],
                                        "missing_size": [1, 2]}}, 100.0), progress=False, verbose=False)
    truth = run(pentagon(duration=100.0), progress=False, verbose=False)
    assert "measured_pose" in ideal.records and "measured_pose" not in truth.records
    assert ideal.metrics["rms_error"] == pytest.approx(truth.metrics["rms_error"], abs=0.02)
    assert faulty.metrics["rms_error"] > 5 * truth.metrics["rms_error"]


@pytest.mark.parametrize("field, effects", [
    ("effects.message_loss", {"message_loss": 1.5}),
    ("effects.controller_rate", {"controller_rate": 30.0}),  # 1/30 s is not whole steps of 10 ms
    ("effects.odometry.missing_size[right]", {"odometry": {"missing_size": [1, 2.5]}}),
    ("effects.message_delay", {"message_delay": 0.015}),
    ("effects.command_delay", {"command_delay": 0.015}),
    ("effects.sensor_dropout", {"sensor_dropout": -0.1}),
    ("effects.channel", {"channel": {"delay": 0.1}}),          # renamed: says the new names
    ("effects.encoders", {"encoders": {}}),
    ("effects.jitter", {"jitter": 0.1}),
])
def test_bad_effects_name_the_field(field, effects):
    with pytest.raises(ConfigError) as info:
        pentagon(effects)
    assert info.value.field == field


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_wheel_stiction_delays_the_start(backend):
    """Static friction at the wheels: a slow ramp of the command starts the robot late
    (the slow start of seed 001 Fig. 5.1)."""
    starts = {}
    for stiction in (0.0, 0.3):
        sim = make_simulator(backend, [RobotPlacement(BURGER)], 0.01, Conditions(wheel_stiction=stiction))
        for k in range(300):
            v = 0.05 * k * 0.01  # 0.05 m/s²
            sim.step(np.array([[v, 0.0]]))
            if sim.robot_poses()[0, 0] > 0.002:
                starts[stiction] = k * 0.01
                break
    # measured: 0.28 -> 0.89 s kinematic (an open-loop dead band), 0.29 -> 0.45 s on MuJoCo
    # (the speed loop's integrator winds the voltage up until the wheel breaks free)
    assert starts[0.3] > starts[0.0] + 0.1


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_range_sensors_see_a_wall_and_another_robot(backend):
    wall = Obstacle("wall", (0.02, 1.0, 0.2), 0.5, 0.0)
    placements = [RobotPlacement(BURGER, 0.0, 0.0, 0.0), RobotPlacement(BURGER, 0.0, -0.5, 0.0)]
    sim = make_simulator(backend, placements, 0.02, obstacles=[wall], range_sensors=True)
    sim.step(np.zeros((2, 2)))
    ranges = sim.range_readings()
    assert ranges[0, 0] == pytest.approx(0.48 - 0.04, abs=0.005)  # wall face minus the site's x
    assert 0.25 < ranges[0, 2] < 0.40  # robot 1 on the right (its body, or its body circle)
    assert ranges[1, 2] == pytest.approx(0.8)  # nothing: the maximum range


def cli(*args):
    return subprocess.run([sys.executable, "-m", "formation_mj.cli", *args], capture_output=True,
                          text=True, cwd=ROOT)


def test_check_prints_the_report_and_fails_on_a_violated_condition():
    ok = cli("check", "envs/s000_ex2_pentagon.toml")
    bad = cli("check", "envs/s000_ex3_square.toml")
    assert ok.returncode == 0 and "[FAIL]" not in ok.stdout
    assert bad.returncode == 1 and "WARNING: seed 000 (16)" in bad.stdout


@pytest.mark.slow
def test_run_on_both_backends_writes_metrics_side_by_side(tmp_path):
    text = (ROOT / "envs" / "transport_pentagon.toml").read_text().replace("duration = 60.0",
                                                                          "duration = 2.0")
    path = tmp_path / "short.toml"
    path.write_text(text)
    result = cli("run", str(path), "--backend", "both", "--out", str(tmp_path / "out"), "--no-progress")
    assert result.returncode == 0, result.stderr
    comparison = json.loads((tmp_path / "out" / "comparison.json").read_text())
    assert set(comparison["rms_error"]) == {"kinematic", "mujoco"}
    assert comparison["payload_dropped"]["mujoco"] is False
    for backend in ("kinematic", "mujoco"):
        assert (tmp_path / "out" / backend / "trajectory.npz").exists()
