"""Off-screen rendering through EGL/OSMesa, real frames and real ffmpeg (no mocks): a short
transport run writes a real mp4 and the same physics as without a video; the pipelined
writer gives the serial path's frames; the video file appears only when finished, and its
ffmpeg child and writer thread are gone after it, whichever way it ends."""

from __future__ import annotations

import os
import threading
from dataclasses import replace
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from formation_mj.media.video import ENCODER_THREAD, VideoWriter, frames_due
from formation_mj.physics.render import FrameRenderer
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
    assert frames_due(scenario.n_steps, scenario.control_dt, 30) == 61
    # rendering reads the simulation and changes nothing in it: the same run without a
    # video gives the same records, bit for bit
    plain = run(scenario, out_dir=None, video=False, progress=False, verbose=False)
    assert result.records.keys() == plain.records.keys()
    for name, values in plain.records.items():
        assert np.array_equal(result.records[name], values, equal_nan=True), name


@pytest.mark.slow
def test_the_run_video_draws_the_targets_and_the_reference_with_a_legend(tmp_path):
    """The demo's video shows what the formation is asked to do: each robot's target place
    as a red disc, the reference path as a blue line, and a legend saying so (issue 18:
    the main video had neither)."""
    from formation_mj.media.overlay import LEGEND

    scenario = replace(load_scenario(ROOT / "envs" / "transport_pentagon.toml"), duration=8.0)
    run(scenario, out_dir=tmp_path, video=True, progress=False, verbose=False)
    frame = iio.imread(tmp_path / "video.mp4", index=0).astype(int)
    r, b = frame[..., 0], frame[..., 2]
    # nothing else in the scene is reddish or bluish: grey floor, cream robots, olive box
    red = (r - b > 80) & (r > 180)  # the discs, also seen through the translucent box
    blue = b - r > 50  # the 8 s of path, under the box
    assert red.sum() > 500 and blue.sum() > 50, (red.sum(), blue.sum())
    assert "red discs" in LEGEND and "blue line" in LEGEND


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
    assert not _encoder_threads()
    assert iio.imread(path).shape == (11, 128, 160, 3)
    assert frames_due(100, 0.01, 10) == 11


def test_a_discarded_or_empty_video_leaves_nothing(tmp_path, live_children):
    sim = _kinematic_sim()
    with pytest.raises(RuntimeError):
        with VideoWriter(sim, tmp_path / "a.mp4", width=160, height=128) as writer:
            writer.capture()
            raise RuntimeError("the run failed")
    assert VideoWriter(sim, tmp_path / "b.mp4", width=160, height=128).close() == 0
    assert list(tmp_path.iterdir()) == [] and not _ffmpeg(live_children)


def _encoder_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == ENCODER_THREAD]


def _film(path, pipelined: bool, frames: int = 30) -> int:
    """``frames`` frames of a kinematic robot driving a curve, at 320x240."""
    sim = _kinematic_sim()
    with VideoWriter(sim, path, fps=10, width=320, height=240, pipelined=pipelined) as writer:
        while writer.frames < frames:
            sim.step(np.array([[0.3, 1.0]]))
            writer.capture()
    return writer.frames


def test_pipelined_frames_are_the_serial_paths(tmp_path, live_children):
    """Same states, same settings: the writer thread (``pipelined=True``) changes only when
    a frame is piped to ffmpeg, not what is piped, and x264 is deterministic (its frame threads are built to
    give the single-threaded result), so the decoded videos are identical, pixel for
    pixel — no tolerance needed."""
    assert _film(tmp_path / "serial.mp4", pipelined=False) == 30
    assert _film(tmp_path / "pipelined.mp4", pipelined=True) == 30
    serial = iio.imread(tmp_path / "serial.mp4")
    pipelined = iio.imread(tmp_path / "pipelined.mp4")
    assert serial.shape == pipelined.shape == (30, 240, 320, 3)
    assert np.array_equal(serial, pipelined)
    assert np.abs(serial[-1].astype(int) - serial[0].astype(int)).max() > 50  # it moved
    assert not _encoder_threads() and not _ffmpeg(live_children)


def test_encoded_frames_stay_close_to_the_rendered_ones(tmp_path):
    """The chosen x264 settings keep the picture: each decoded frame within a few grey
    levels of what was rendered (mean absolute difference; yuv420p halves the colour
    resolution, so edges differ most)."""
    sim = _kinematic_sim()
    renderer = FrameRenderer(sim, 320, 240)
    rendered = []
    with VideoWriter(sim, tmp_path / "v.mp4", fps=10, width=320, height=240) as writer:
        while writer.frames < 10:
            sim.step(np.array([[0.3, 1.0]]))
            if writer.capture():
                rendered.append(renderer.render())
    renderer.close()
    decoded = iio.imread(tmp_path / "v.mp4")
    for got, want in zip(decoded, rendered):
        assert np.abs(got.astype(int) - want.astype(int)).mean() < 3.0


@pytest.mark.parametrize("pipelined", [True, False])
def test_an_interrupted_writer_leaves_no_thread_no_ffmpeg_no_file(tmp_path, live_children,
                                                                 pipelined):
    sim = _kinematic_sim()
    with pytest.raises(KeyboardInterrupt):
        with VideoWriter(sim, tmp_path / "v.mp4", fps=10, width=160, height=128,
                         pipelined=pipelined) as writer:
            for _ in range(50):
                sim.step(np.array([[0.3, 1.0]]))
                writer.capture()
            assert _ffmpeg(live_children)  # the encoder was running
            assert bool(_encoder_threads()) == pipelined  # and the writer thread
            raise KeyboardInterrupt
    assert not _encoder_threads() and not _ffmpeg(live_children)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("pipelined", [True, False])
def test_an_encoder_that_dies_is_an_error_and_cleans_up(tmp_path, live_children, pipelined):
    """ffmpeg killed mid-video: the broken pipe reaches the caller (from the writer thread:
    no hang on its full queue), and the writer still leaves nothing behind."""
    import signal

    sim = _kinematic_sim()
    with pytest.raises(OSError):
        with VideoWriter(sim, tmp_path / "v.mp4", fps=100, width=160, height=128,
                         pipelined=pipelined) as writer:
            sim.step(np.array([[0.3, 1.0]]))
            writer.capture()
            os.kill(_ffmpeg(live_children)[0], signal.SIGKILL)
            for _ in range(1000):
                sim.step(np.array([[0.3, 1.0]]))
                writer.capture()
    assert not _encoder_threads() and not _ffmpeg(live_children)
    assert list(tmp_path.iterdir()) == []


def test_a_video_into_a_folder_not_made_yet_makes_it(tmp_path):
    """``evaluate --video runs/new/x.mp4``: the writer makes the missing folders, as writing
    any file there would (it used to end in ffmpeg's broken pipe)."""
    import numpy as np

    from formation_mj.media.video import Mp4Writer

    path = tmp_path / "new" / "deeper" / "x.mp4"
    with Mp4Writer(path, (64, 48), fps=10) as video:
        for k in range(3):
            video.write(np.full((48, 64, 3), 40 * k, dtype=np.uint8))
    assert path.stat().st_size > 0 and sorted(p.name for p in path.parent.iterdir()) == ["x.mp4"]
