"""Interrupted runs: SIGINT and SIGTERM stop the loop and write what was recorded (exit
130 / 143, no traceback, a playable video, no ffmpeg left behind); SIGKILL leaves the output
folder as it was. Real subprocesses and real signals."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from formation_mj.physics.kinematic_backend import KinematicSimulator
from formation_mj.pipeline.runner import run
from formation_mj.pipeline.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
ENVS = REPO / "envs"


def _long_scenario(folder: Path, name: str, duration: float = 600.0) -> Path:
    """A shipped scenario lengthened to ``duration`` s (so that a signal lands mid-run)."""
    text = (ENVS / f"{name}.toml").read_text()
    for line in text.splitlines():
        if line.startswith("duration = "):
            text = text.replace(line, f"duration = {duration!r}", 1)
            break
    path = folder / f"{name}_long.toml"
    path.write_text(text)
    return path


def _start(*args: str, cwd: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "formation_mj.cli", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_the_loop(proc: subprocess.Popen, then: float) -> str:
    """Read the header up to the feasibility verdict (printed just before the loop), then
    let the loop run ``then`` seconds; returns the header."""
    header = []
    for line in proc.stdout:
        header.append(line)
        if line.startswith("all ") and "conditions hold" in line:
            break
    else:
        raise AssertionError("the run ended before its loop: " + proc.stderr.read())
    time.sleep(then)
    assert proc.poll() is None, "the run finished before the signal"
    return "".join(header)


def _processes_mentioning(text: str) -> list[str]:
    """Command lines of live processes that contain ``text``."""
    found = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            args = cmdline.read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in args and cmdline.parent.name != str(os.getpid()):
            found.append(args)
    return found


@pytest.mark.slow
@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_the_run_and_writes_what_was_recorded(tmp_path, signum, status):
    out = tmp_path / "out"
    proc = _start("run", str(_long_scenario(tmp_path, "s000_ex1_ellipse")), "--out", str(out),
                  "--no-progress", cwd=tmp_path)
    _wait_for_the_loop(proc, then=1.0)
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == status, stderr
    assert "Traceback" not in stderr
    name = signal.Signals(signum).name
    assert stderr.strip().splitlines()[-1].startswith(f"interrupted by {name} at t = ")
    assert f"INTERRUPTED by {name}" in stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"] is True and m["interrupted_by"] == name
    assert 0.0 < m["simulated_time"] < 600.0 and m["diverged"] is None
    with np.load(out / "trajectory.npz") as z:
        assert len(z["t"]) == m["n_steps"] == round(m["simulated_time"] / m["control_dt"])
        assert np.isfinite(z["pose"]).all()
    assert (out / "plots" / "xy.png").stat().st_size > 10_000


@pytest.mark.slow
def test_sigterm_closes_the_video_and_leaves_no_ffmpeg(tmp_path, live_children):
    """Before: a truncated video.mp4 only, and the ffmpeg child still alive 2 s later."""
    out = tmp_path / "out"
    proc = _start("run", str(_long_scenario(tmp_path, "transport_pentagon")), "--backend",
                  "kinematic", "--video", "--out", str(out), "--no-progress", cwd=tmp_path)
    _wait_for_the_loop(proc, then=0.0)
    # the encoder starts with the first frame; once it runs, the check below means something
    deadline = time.monotonic() + 60.0
    while not (ffmpeg := [c for c in live_children(proc.pid) if "ffmpeg" in c[1]]):
        assert time.monotonic() < deadline and proc.poll() is None, "no ffmpeg child"
        time.sleep(0.1)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143, stderr
    assert not _processes_mentioning(str(tmp_path))  # ffmpeg's command line names its output
    assert not Path(f"/proc/{ffmpeg[0][0]}").exists()
    m = json.loads((out / "metrics.json").read_text())
    frames = iio.imread(out / "video.mp4")  # a finished, playable mp4
    assert frames.shape[0] == m["video_frames"] >= 2 and frames.shape[1:] == (480, 640, 3)
    # 30 frames per simulated second, the first at t = 0
    assert m["video_frames"] == pytest.approx(30 * m["simulated_time"], abs=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "transport_pentagon_long.toml"]


@pytest.mark.slow
def test_sigkill_leaves_the_earlier_run_as_it_was(tmp_path):
    out = tmp_path / "out"
    short = dataclasses.replace(load_scenario(ENVS / "s000_ex1_ellipse.toml"), duration=2.0)
    run(short, out_dir=out, progress=False, verbose=False)
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    proc = _start("run", str(_long_scenario(tmp_path, "s000_ex1_ellipse")), "--out", str(out),
                  "--overwrite", "--no-progress", cwd=tmp_path)
    _wait_for_the_loop(proc, then=1.0)
    proc.kill()
    proc.communicate(timeout=60)
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    staging = tmp_path / f".out.partial-{proc.pid}"
    assert staging.is_dir()  # what the killed run had: beside the folder, hidden
    # the next run into the folder replaces it and removes what the killed run left
    run(short, out_dir=out, progress=False, verbose=False, overwrite=True)
    assert not staging.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "s000_ex1_ellipse_long.toml"]


class SignalsItselfAt(KinematicSimulator):
    """Sends ``signum`` to its own process during control step ``at`` (a real signal, at a
    known step)."""

    def __init__(self, *args, at: int, signum: int, **kwargs):
        super().__init__(*args, **kwargs)
        self.at, self.signum = at, signum

    def step(self, command, mode="unicycle"):
        super().step(command, mode)
        if self.steps == self.at + 1:
            os.kill(os.getpid(), self.signum)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_the_handlers_are_the_runs_only_while_it_runs(tmp_path, signum):
    """In-process: a signal during run() stops it after the step it arrived in (no
    KeyboardInterrupt, no termination), and the previous handlers are back afterwards."""
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    scenario = dataclasses.replace(load_scenario(ENVS / "s000_ex1_ellipse.toml"), duration=60.0)
    sim = SignalsItselfAt(scenario.placements, scenario.control_dt, at=100, signum=signum)
    result = run(scenario, out_dir=tmp_path / "out", progress=False, verbose=False,
                 simulator=sim)
    assert result.interrupted == signum and not result.ok
    assert len(result.records["t"]) == 101  # steps 0..100: the one the signal came in ran
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["interrupted"] is True and m["simulated_time"] == pytest.approx(1.01)


@pytest.mark.slow
def test_sigkill_during_a_video_run_leaves_the_earlier_run_and_no_ffmpeg(tmp_path):
    """The same with --video: the earlier run (its video included) is as it was, and no
    ffmpeg is left running."""
    out = tmp_path / "out"
    short = dataclasses.replace(load_scenario(ENVS / "s000_ex1_ellipse.toml"), duration=2.0)
    run(short, backend="mujoco", out_dir=out, progress=False, verbose=False, video=True)
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert "video.mp4" in before
    proc = _start("run", str(_long_scenario(tmp_path, "s000_ex1_ellipse")), "--backend", "mujoco", "--video",
                  "--out", str(out), "--overwrite", "--no-progress", cwd=tmp_path)
    _wait_for_the_loop(proc, then=2.0)
    proc.kill()
    proc.communicate(timeout=60)
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    deadline = time.time() + 10
    while _processes_mentioning(str(tmp_path / f".out.partial-{proc.pid}")) and time.time() < deadline:
        time.sleep(0.5)  # ffmpeg ends when its pipe closes
    assert not _processes_mentioning(str(tmp_path / f".out.partial-{proc.pid}"))


@pytest.mark.slow
def test_two_runs_into_the_same_out_at_once(tmp_path):
    """Both start into the same new folder: the first to finish puts its run there; the
    other says the folder was filled by someone else and keeps its run aside (nothing
    mixed, nothing lost)."""
    out = tmp_path / "out"
    scenario = _long_scenario(tmp_path, "s000_ex1_ellipse", duration=20.0)
    first = _start("run", str(scenario), "--backend", "kinematic", "--out", str(out), "--no-progress",
                   cwd=tmp_path)
    second = _start("run", str(scenario), "--backend", "kinematic", "--out", str(out), "--no-progress",
                    cwd=tmp_path)
    results = [p.communicate(timeout=300) for p in (first, second)]
    codes = sorted(p.returncode for p in (first, second))
    assert codes == [0, 2], results
    loser = results[[first.returncode, second.returncode].index(2)]
    assert "was filled by someone else during the run; this run is kept in" in loser[1]
    assert (out / "metrics.json").is_file() and not list(out.glob(".*partial*"))
    kept = loser[1].split("this run is kept in ")[1].strip()
    assert (Path(kept) / "metrics.json").is_file()
