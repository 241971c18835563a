"""Off-screen rendering through EGL/OSMesa: a short transport run writes a real mp4; the
video file appears only when finished, and its ffmpeg child is gone after it."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from formation_mj.physics.render import FrameRenderer, VideoWriter
from formation_mj.pipeline.runner import run
from formation_mj.pipeline.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_short_run_writes_a_readable_video(tmp_path):
    scenario = replace(load_scenario(ROOT / "envs" / "transport_pentagon.toml"), duration=2.0)
    result = run(scenario, out_dir=tmp_path, video=True, progress=False, verbose=False)
    frames = iio.imread(tmp_path / "video.mp4")
    # 30 frames per simulated second, the first at t = 0: frames at 0, 1/30, ..., <= the last
    # recorded time (the state after the last control step is 2.0 s).
    assert frames.shape[1:] == (480, 640, 3)
    assert frames.shape[0] == result.frames == 61
    assert all(frame.std() > 10 for frame in frames)  # not blank: floor, robots and box
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean() > 0.5  # the scene moved


def test_kinematic_run_renders_in_the_same_scene():
    """The kinematic backend has no MuJoCo model of its own: its robots are posed in the
    composed scene, so the picture changes as they move."""
    from formation_mj.physics import make_simulator

    scenario = load_scenario(ROOT / "envs" / "s000_ex1_ellipse.toml")
    sim = make_simulator("kinematic", scenario.placements, scenario.control_dt, scenario.conditions)
    renderer = FrameRenderer(sim, 320, 240, distance=1.0)
    first = renderer.render().astype(int)
    for _ in range(100):
        sim.step(np.array([[0.3, 1.0]]))
    second = renderer.render().astype(int)
    renderer.close()
    assert first.shape == (240, 320, 3)
    assert first.std() > 5  # floor texture and robot, not a blank image
    assert np.abs(second - first).max() > 50  # the robot drove off: pixels changed strongly


def _kinematic_sim():
    from formation_mj.physics import make_simulator

    scenario = load_scenario(ROOT / "envs" / "s000_ex1_ellipse.toml")
    return make_simulator("kinematic", scenario.placements, scenario.control_dt,
                          scenario.conditions)


def _ffmpeg(live_children) -> list[int]:
    """PIDs of this process's live ffmpeg children."""
    return [pid for pid, name in live_children(os.getpid()) if "ffmpeg" in name]


def test_video_appears_only_when_finished_and_ffmpeg_is_gone(tmp_path, live_children):
    sim = _kinematic_sim()
    path = tmp_path / "video.mp4"
    with VideoWriter(sim, path, fps=10, width=160, height=128) as writer:
        for _ in range(100):  # 1 s at control_dt = 0.01 s: a frame due at 0, 0.1, ..., 1.0 s: 11
            sim.step(np.array([[0.3, 1.0]]))
            writer.capture()
        assert writer.frames == 11
        assert not path.exists()  # still being written, under another name
        assert _ffmpeg(live_children)  # the encoder runs
    assert not _ffmpeg(live_children) and not writer.partial.exists()
    assert iio.imread(path).shape == (11, 128, 160, 3)


def test_a_discarded_or_empty_video_leaves_nothing(tmp_path, live_children):
    sim = _kinematic_sim()
    with pytest.raises(RuntimeError):
        with VideoWriter(sim, tmp_path / "a.mp4", width=160, height=128) as writer:
            writer.capture()
            raise RuntimeError("the run failed")
    assert VideoWriter(sim, tmp_path / "b.mp4", width=160, height=128).close() == 0
    assert list(tmp_path.iterdir()) == [] and not _ffmpeg(live_children)
