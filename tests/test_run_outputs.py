"""What a run writes: trajectory.npz shapes, metrics.json keys and values, plots; the
controller's command recorded before saturation; divergence reported, never NaN."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import DivergesAt

from formation_mj.control.controllers.base import Controller, ControlOutput, Observation
from formation_mj.physics.kinematic_backend import KinematicSimulator
from formation_mj.pipeline.runner import run
from formation_mj.pipeline.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
ENVS = REPO / "envs"
ROBOT_KEYS = {"max_error", "rms_error", "settling_time", "settling_band", "time_to_5cm",
              "saturated_fraction", "max_abs_v", "max_abs_omega", "max_abs_cmd_v",
              "max_abs_cmd_omega"}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def short(name: str, duration: float, **changes):
    """Load envs/<name>.toml and shorten it (a `dataclasses.replace` of the scenario)."""
    return dataclasses.replace(load_scenario(ENVS / f"{name}.toml"), duration=duration, **changes)


@pytest.fixture(scope="module")
def pentagon_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("pentagon")
    stream = io.StringIO()
    result = run(short("s000_ex2_pentagon", 60.0), out_dir=out, progress=False, stream=stream)
    return result, out, stream.getvalue()


def test_trajectory_npz_shapes(pentagon_run):
    result, out, _ = pentagon_run
    T, N = 6000, 5
    with np.load(out / "trajectory.npz") as z:
        assert z["t"].shape == (T,)
        assert z["pose"].shape == (T, N, 3)
        for key in ("cmd", "vel", "target", "wheel_speed", "voltage", "saturated"):
            assert z[key].shape == (T, N, 2), key
        assert z["saturated"].dtype == bool
        np.testing.assert_allclose(z["t"], np.arange(T) * 0.01, atol=1e-12)
        # robot order = scenario order: the first record is the file's initial poses
        np.testing.assert_allclose(z["pose"][0], [[2, 0, 1], [2, 2, -0.5], [0, 4, 0],
                                                  [0, -4, -1], [4, 0, 0]])
        for key in z.files:
            if z[key].dtype != bool:
                assert np.all(np.isfinite(z[key])), key
        # the kinematic robots converge towards their slots (6-11 m away at the start) to
        # within the controller's lag, D* < 0.3 m
        err = np.linalg.norm(z["pose"][..., :2] - z["target"], axis=-1)
        assert np.all(err[0] > 5.0) and np.all(err[-1] < 0.3)


def test_metrics_json(pentagon_run):
    result, out, _ = pentagon_run
    m = json.loads((out / "metrics.json").read_text())
    assert m["scenario"] == "s000_ex2_pentagon" and m["backend"] == "kinematic"
    assert m["diverged"] is None
    assert len(m["robots"]) == 5
    with np.load(out / "trajectory.npz") as z:
        err = np.linalg.norm(z["pose"][..., :2] - z["target"], axis=-1)
        t = z["t"]
        last = t >= t[-1] / 2
        vel = z["vel"]
    for i, r in enumerate(m["robots"]):
        assert ROBOT_KEYS <= set(r), set(r) ^ ROBOT_KEYS
        assert r["max_error"] == pytest.approx(err[last, i].max())
        assert r["rms_error"] == pytest.approx(math.sqrt(np.mean(err[last, i] ** 2)))
        assert r["max_abs_v"] == pytest.approx(np.abs(vel[:, i, 0]).max())
        assert r["max_abs_omega"] == pytest.approx(np.abs(vel[:, i, 1]).max())
        assert 0.0 <= r["saturated_fraction"] <= 1.0
        # settled: after settling_time the error never leaves the band
        ts = r["settling_time"]
        assert ts is not None and 0 < ts < 60
        assert np.all(err[t >= ts - 1e-9, i] <= r["settling_band"])
        assert err[t < ts, i].max() > r["settling_band"]
        assert r["max_abs_v"] <= 0.52 + 1e-9
    assert "payload_dropped" not in m  # no payload in this scenario


def test_plots_written(pentagon_run):
    _, out, _ = pentagon_run
    pngs = sorted((out / "plots").glob("*.png"))
    assert {p.name for p in pngs} >= {"xy.png", "errors.png", "velocities.png"}
    for p in pngs:
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, p


def test_feasibility_report_printed_first(pentagon_run):
    _, _, text = pentagon_run
    assert "Feasibility:" in text
    assert text.index("Feasibility:") < text.index("max error")
    assert "seed 000 (16)" in text


def test_cmd_is_the_controllers_output(pentagon_run):
    """Replaying the recorded observations through a fresh controller gives exactly the
    recorded cmd and target: cmd is the controller's output, nothing else."""
    result, _, _ = pentagon_run
    rec = result.records
    ctrl = result.scenario.make_controller()
    ctrl.reset(5, 0.01, Observation(0.0, rec["pose"][0].copy(), rec["vel"][0].copy()))
    for k in range(0, 400):
        out = ctrl.compute(Observation(float(rec["t"][k]), rec["pose"][k].copy(),
                                       rec["vel"][k].copy()))
        np.testing.assert_array_equal(out.cmd, rec["cmd"][k])
        np.testing.assert_array_equal(out.target, rec["target"][k])


class OverLimit(Controller):
    """Asks for twice the robot's v_max and omega_max in alternating steps."""

    name = "over_limit"

    def __init__(self, v, w):
        self.v, self.w = v, w

    @classmethod
    def build(cls, table, params, reference, formation, robots, field):
        return cls(robots[0].v_max, robots[0].omega_max)

    def reset(self, n_robots, dt, observation):
        self.n, self.k = n_robots, 0

    def compute(self, observation):
        self.k += 1
        sign = 1.0 if self.k % 2 else -1.0
        cmd = np.tile([2.0 * self.v, sign * 2.0 * self.w], (self.n, 1))
        return ControlOutput(cmd=cmd, target=observation.poses[:, :2].copy())


def test_cmd_recorded_before_saturation(tmp_path):
    """With a saturating backend the robot moves at its limit but cmd keeps the request."""
    scenario = short("s000_ex1_ellipse", 1.0)
    spec = scenario.robots[0]
    sim = KinematicSimulator(scenario.placements, scenario.control_dt, saturate=True)
    result = run(scenario, out_dir=tmp_path, progress=False, verbose=False,
                 controller=OverLimit(spec.v_max, spec.omega_max), simulator=sim)
    rec = result.records
    np.testing.assert_allclose(rec["cmd"][:, 0, 0], 2 * spec.v_max)
    np.testing.assert_allclose(np.abs(rec["cmd"][:, 0, 1]), 2 * spec.omega_max)
    # measured wheel speeds stay at the 52 rad/s limit while the command asked for more
    assert np.abs(rec["wheel_speed"]).max() <= spec.wheel_speed_limit + 1e-9
    assert np.abs(rec["vel"][1:, 0, 0]).max() < 2 * spec.v_max
    # every step one wheel or the other is over its limit (ω alternates in sign)
    assert rec["saturated"].any(axis=-1).all() and not rec["saturated"].all()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["robots"][0]["saturated_fraction"] == 1.0
    assert m["robots"][0]["max_abs_cmd_v"] == pytest.approx(2 * spec.v_max)
    with np.load(tmp_path / "trajectory.npz") as z:
        np.testing.assert_allclose(z["cmd"][:, 0, 0], 2 * spec.v_max)


def test_divergence_reported_not_written_as_nan(tmp_path):
    scenario = short("s000_ex2_pentagon", 2.0)
    sim = DivergesAt(scenario.placements, scenario.control_dt, at=50)
    stream = io.StringIO()
    result = run(scenario, out_dir=tmp_path, progress=False, simulator=sim, stream=stream)
    assert result.diverged is not None and result.diverged.step == 50
    assert "DIVERGED: physics diverged at step 50 (t = 0.5000 s)" in stream.getvalue()
    def no_nan(constant):
        raise AssertionError(f"{constant} in metrics.json")

    m = json.loads((tmp_path / "metrics.json").read_text(), parse_constant=no_nan)
    assert m["diverged"]["step"] == 50 and m["diverged"]["time"] == pytest.approx(0.5)
    assert m["n_steps"] == 50
    with np.load(tmp_path / "trajectory.npz") as z:
        assert z["t"].shape == (50,) and z["pose"].shape == (50, 5, 3)
        for key in z.files:
            if z[key].dtype != bool:
                assert np.all(np.isfinite(z[key])), key


def test_cli_run_writes_default_out_dir(tmp_path):
    """`python -m formation_mj.cli run` end to end, default out runs/<name>/ under the cwd."""
    path = tmp_path / "tiny.toml"
    text = (ENVS / "s000_ex1_ellipse.toml").read_text().replace("duration = 200.0",
                                                                "duration = 2.0")
    path.write_text(text.replace('name = "s000_ex1_ellipse"', 'name = "tiny"'))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", "formation_mj.cli", "run", str(path),
                           "--no-progress"], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "runs" / "tiny"
    assert "Feasibility:" in proc.stdout
    with np.load(out / "trajectory.npz") as z:
        assert z["pose"].shape == (200, 1, 3)
    assert json.loads((out / "metrics.json").read_text())["n_steps"] == 200
    assert (out / "plots" / "xy.png").stat().st_size > 10_000
    assert not (out / "video.mp4").exists()


def test_baselines_script_is_the_run_subcommand(tmp_path):
    proc = subprocess.run([sys.executable, str(REPO / "baselines" / "run_controller.py"),
                           str(tmp_path / "missing.toml")], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith(f"error: {tmp_path / 'missing.toml'}: file: no such "
                                          "scenario file")


@pytest.mark.slow
def test_mujoco_transport_short_run_with_video(tmp_path):
    """Two seconds of the demo scene on MuJoCo: outputs, payload metrics and the video."""
    scenario = short("transport_pentagon", 2.0)
    result = run(scenario, out_dir=tmp_path, video=True, progress=False, verbose=False)
    assert result.diverged is None
    T = 100  # 2 s at 0.02 s
    with np.load(tmp_path / "trajectory.npz") as z:
        assert z["pose"].shape == (T, 5, 3)
        assert z["payload_pose"].shape == (T, 7)
        assert z["payload_contact"].shape == (T, 5)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["payload_dropped"] is False and m["payload_drop_time"] is None
    assert m["payload_max_tilt"] < 0.1
    assert (tmp_path / "plots" / "payload.png").stat().st_size > 10_000
    assert result.frames == m["video_frames"] and 55 <= result.frames <= 62
    assert (tmp_path / "video.mp4").stat().st_size > 10_000
