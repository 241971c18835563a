"""Trustworthy run outputs: output folders never mix runs, bad --out paths and runs too long
for the memory give one line and exit 2 writing nothing, records grow with the steps taken,
collisions are found, reported and drawn, and the summary says what the numbers are."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import DivergesAt

from formation_mj.control.controllers.base import Controller, ControlOutput
from formation_mj.control.effects import EncoderSpec
from formation_mj.errors import ConfigError
from formation_mj.physics.kinematic_backend import KinematicSimulator
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.world import Collisions, Obstacle, RobotPlacement
from formation_mj.pipeline.plots import xy_figure
from formation_mj.pipeline.recorder import CHUNK_ROWS, CollisionLog, Recorder
from formation_mj.pipeline.runner import _significant, record_bytes, run
from formation_mj.pipeline.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
ENVS = REPO / "envs"
ELLIPSE = (ENVS / "s000_ex1_ellipse.toml").read_text()


def _cli(*args: str, cwd: Path, **popen) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "formation_mj.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300, **popen)


def _scenario_file(folder: Path, name: str = "tiny", duration: float = 2.0) -> Path:
    """The ellipse scenario (1 robot, kinematic) shortened to ``duration`` s."""
    text = ELLIPSE.replace("duration = 200.0", f"duration = {duration!r}")
    text = text.replace('name = "s000_ex1_ellipse"', f"name = {json.dumps(name)}")
    assert f"duration = {duration!r}" in text
    path = folder / f"{name if name.isidentifier() else 'odd'}.toml"
    path.write_text(text)
    return path


def _one_error_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ")
    return lines[0]


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


# --- output folders never mix runs -------------------------------------------------------
def test_a_folder_holding_a_run_is_refused_without_overwrite(tmp_path):
    path = _scenario_file(tmp_path)
    out = tmp_path / "out"
    run(path, out_dir=out, progress=False, verbose=False)
    before = _tree(out)
    line = _one_error_line(_cli("run", str(path), "--out", str(out), "--no-progress",
                                cwd=tmp_path))
    assert line.startswith(f"error: --out: {out}: holds an earlier run") and "--overwrite" in line
    assert _tree(out) == before  # untouched


def test_overwrite_replaces_the_earlier_run_whole(tmp_path):
    """The old video.mp4 and plots/payload.png of a longer, earlier run do not stay beside
    the new run's files."""
    out = tmp_path / "out"
    run(_scenario_file(tmp_path, duration=3.0), out_dir=out, progress=False, verbose=False)
    (out / "video.mp4").write_bytes(b"an earlier run's video")
    (out / "plots" / "payload.png").write_bytes(b"an earlier run's payload plot")
    proc = _cli("run", str(_scenario_file(tmp_path, duration=2.0)), "--out", str(out),
                "--overwrite", "--no-progress", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert set(_tree(out)) == {"trajectory.npz", "metrics.json", "plots/xy.png",
                               "plots/errors.png", "plots/velocities.png"}
    assert json.loads((out / "metrics.json").read_text())["n_steps"] == 200
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no staging left


def test_a_divergence_at_step_0_leaves_no_trajectory_of_the_earlier_run(tmp_path):
    scenario = dataclasses.replace(load_scenario(ENVS / "s000_ex2_pentagon.toml"), duration=1.5)
    run(scenario, out_dir=tmp_path / "out", progress=False, verbose=False)
    with np.load(tmp_path / "out" / "trajectory.npz") as z:
        assert z["t"].shape == (150,)
    sim = DivergesAt(scenario.placements, scenario.control_dt, at=0)
    result = run(scenario, out_dir=tmp_path / "out", progress=False, verbose=False,
                 simulator=sim, overwrite=True)
    assert result.diverged is not None and result.diverged.step == 0
    assert sorted(_tree(tmp_path / "out")) == ["metrics.json"]
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["simulated_time"] == 0.0 and m["diverged"]["step"] == 0


def test_the_current_folder_as_out_stays_the_same_folder(tmp_path, monkeypatch):
    """``--out .`` (or a mount point) cannot be renamed away: the run is moved into it."""
    here = tmp_path / "here"
    here.mkdir()
    monkeypatch.chdir(here)
    inode = here.stat().st_ino
    scenario = dataclasses.replace(load_scenario(ENVS / "s000_ex1_ellipse.toml"), duration=1.0)
    run(scenario, out_dir=".", progress=False, verbose=False)
    result = run(scenario, out_dir=".", progress=False, verbose=False, overwrite=True)
    assert here.stat().st_ino == inode and Path.cwd().samefile(here)
    assert sorted(_tree(here)) == sorted(str(p.relative_to(here)) for p in result.files.values())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["here"]  # nothing left beside it


def test_a_folder_of_other_files_is_refused_even_with_overwrite(tmp_path):
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "chapter1.tex").write_text("precious")
    line = _one_error_line(_cli("run", str(_scenario_file(tmp_path)), "--out", str(out),
                                "--overwrite", cwd=tmp_path))
    assert "is not empty and holds no run" in line
    assert _tree(out) == {"chapter1.tex": b"precious"}


@pytest.mark.parametrize("name", ["..", "."])
def test_a_dot_name_never_writes_outside_runs(tmp_path, name):
    """Without --out a scenario named ".." would write into the current folder, "." into
    runs/ itself."""
    path = _scenario_file(tmp_path, name=name)
    (tmp_path / "runs").mkdir()
    line = _one_error_line(_cli("run", str(path), "--no-progress", cwd=tmp_path))
    assert ": name: " in line
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name, "runs"]
    assert list((tmp_path / "runs").iterdir()) == []


BAD_OUTS = {  # case: (--out relative to the test's folder or absolute, what the message says)
    "under_a_regular_file": ("a_file/out", "is a file, not a folder"),
    "a_file": ("a_file", "is a file, not a folder"),
    "proc": ("/proc/self/out", "cannot write there"),
    "sys": ("/sys/out", "cannot write there"),
    "name_too_long": ("n" * 10_000, "longer than the 255"),
    "path_too_long": ("/".join(["deep"] * 1200), "the path is too long"),
    "root": ("/", "the file-system root"),
}


@pytest.mark.parametrize("case", sorted(BAD_OUTS))
def test_an_unusable_out_is_one_line_and_writes_nothing(tmp_path, case):
    # (we run as root: permissions never fail here, these places really cannot be written)
    scenario = _scenario_file(tmp_path)
    (tmp_path / "a_file").write_text("x")
    out, message = BAD_OUTS[case]
    out = str(tmp_path / out)  # an absolute `out` stays as it is
    before = sorted(p.name for p in tmp_path.iterdir())
    proc = _cli("run", str(scenario), "--out", out, "--no-progress", cwd=tmp_path)
    line = _one_error_line(proc)
    assert line.startswith("error: --out: ") and message in line, line
    assert len(line) < 400  # readable, even for a path of 10,000 characters
    assert proc.stdout == ""  # refused before the run's header: the error is all there is
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_a_run_too_long_for_the_memory_is_refused_before_anything_exists(tmp_path):
    """1e5 s at control_dt = 1e-6 s: 1e11 steps (MemoryError "745 GiB" before, and an empty
    folder left behind)."""
    scenario = dataclasses.replace(load_scenario(ENVS / "s000_ex1_ellipse.toml"),
                                   duration=1e5, control_dt=1e-6)
    with pytest.raises(ConfigError) as err:
        run(scenario, out_dir=tmp_path / "out", progress=False, verbose=False)
    assert err.value.field == "duration"
    assert "is 100000000000 steps whose records need 24.2 TB" in str(err.value)
    assert "of memory available" in str(err.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name, encoders", [("s001_avoid_wall", False),
                                            ("s000_ex2_pentagon", False),
                                            ("s001_ll_real", True)])
def test_record_bytes_bounds_what_a_run_records(name, encoders):
    """The memory check's estimate covers the real records (with the most diagnostics of
    the shipped controllers, and with the odometry of the encoder model)."""
    scenario = dataclasses.replace(load_scenario(ENVS / f"{name}.toml"), duration=1.0)
    if encoders:
        scenario = dataclasses.replace(
            scenario, effects=dataclasses.replace(scenario.effects, odometry=EncoderSpec()))
    result = run(scenario, backend="kinematic", progress=False, verbose=False)
    assert ("measured_pose" in result.records) == encoders
    actual = sum(a.nbytes for a in result.records.values())
    estimate = record_bytes(scenario.n_steps, scenario.n_robots, False, encoders)
    assert actual <= estimate <= 2.0 * actual


def _peak_rss_after(path: Path, cwd: Path, seconds: float) -> tuple[int, subprocess.Popen]:
    """Start `formation-mj run path`, wait for the loop, return VmHWM [kB] after
    ``seconds`` of it (the process is then interrupted and reaped)."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "formation_mj.cli", "run", str(path),
                             "--out", str(cwd / path.stem), "--no-progress"], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in proc.stdout:
        if line.startswith("all ") and "conditions hold" in line:  # the loop starts now
            break
    time.sleep(seconds)
    status = Path(f"/proc/{proc.pid}/status").read_text()
    peak = int(next(l for l in status.splitlines() if l.startswith("VmHWM:")).split()[1])
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=120)
    return peak, proc


@pytest.mark.slow
def test_a_long_run_does_not_claim_its_memory_at_the_start(tmp_path):
    """duration = 1e5 s at control_dt = 0.01 s (10^7 steps, ~2.4 GB of records) is accepted;
    a few seconds in it holds no more memory than the same run of 600 s (the preallocated
    arrays took about 0.5 GB at once before)."""
    long = _scenario_file(tmp_path, name="long", duration=1e5)
    short = _scenario_file(tmp_path, name="short", duration=600.0)
    peak_long, proc = _peak_rss_after(long, tmp_path, 2.0)
    assert proc.returncode == 130
    peak_short, _ = _peak_rss_after(short, tmp_path, 2.0)
    assert peak_long - peak_short < 60_000, (peak_long, peak_short)  # kB
    m = json.loads((tmp_path / "long" / "metrics.json").read_text())
    assert m["interrupted"] and 0 < m["simulated_time"] < 1e5


# --- the recorder -------------------------------------------------------------------------
def test_recorder_rows_across_chunks_and_late_columns():
    rec = Recorder()
    n = CHUNK_ROWS * 2 + 10
    for k in range(n):
        rec.new_row()
        rec.put("t", 0.5 * k)
        rec.put("pose", np.full((2, 3), k))
        rec.put("saturated", np.array([k % 2 == 0, True]))
        if k >= CHUNK_ROWS + 3:  # a column that appears late
            rec.put("late", [k, -k])
    out = rec.finish(n - 1)
    assert out["t"].shape == (n - 1,) and out["t"][-1] == 0.5 * (n - 2)
    np.testing.assert_array_equal(out["pose"][:, 0, 0], np.arange(n - 1))
    assert out["saturated"].dtype == bool and out["saturated"][:, 0].sum() == (n - 1 + 1) // 2
    assert np.isnan(out["late"][:CHUNK_ROWS + 3]).all()
    np.testing.assert_array_equal(out["late"][CHUNK_ROWS + 3:, 1],
                                  -np.arange(CHUNK_ROWS + 3, n - 1))
    assert rec.length == 0 and rec.finish() == {}  # handed over


def test_collision_log_intervals():
    log = CollisionLog(merge_gap=0.25)
    timeline = [  # t, robot pairs, (robot, obstacle) pairs
        (0.0, (), ()), (0.1, ((0, 1),), ()), (0.2, ((0, 1),), ((2, 0),)),
        (0.3, (), ((2, 0),)),            # 0-1 breaks off ...
        (0.4, ((0, 1),), ()),            # ... and resumes within 0.25 s: the same collision
        (0.5, (), ()), (0.9, ((0, 1),), ()),  # resumes 0.4 s later: a new one, until the end
    ]
    for t, robots, obstacles in timeline:
        log.update(t, Collisions(robots, obstacles))
    assert log.intervals(1.0) == [
        {"robots": [0, 1], "t_start": 0.1, "t_end": 0.5, "until_end": False},
        {"robot": 2, "obstacle": 0, "t_start": 0.2, "t_end": 0.4, "until_end": False},
        {"robots": [0, 1], "t_start": 0.9, "t_end": 1.0, "until_end": True},
    ]


# --- collisions in a run ------------------------------------------------------------------
class Straight(Controller):
    """Every robot drives straight ahead at ``v`` [m/s]."""

    name = "straight"

    def __init__(self, v: float):
        self.v = v

    @classmethod
    def build(cls, table, params, reference, formation, robots, field):
        return cls(0.1)

    def reset(self, n_robots, dt, observation):
        self.n = n_robots

    def compute(self, observation):
        cmd = np.tile([self.v, 0.0], (self.n, 1))
        return ControlOutput(cmd=cmd, target=observation.poses[:, :2].copy())


@pytest.fixture(scope="module")
def head_on(tmp_path_factory):
    """Robots 0 and 1 drive head on into each other (the kinematic robots pass through),
    robot 2 drives through a cylinder."""
    spec = ROBOTS["s000_small"]
    placements = (RobotPlacement(spec, -0.5, 0.0, 0.0), RobotPlacement(spec, 0.5, 0.0, math.pi),
                  RobotPlacement(spec, 0.0, 0.5, math.pi / 2))
    cylinder = Obstacle("cylinder", (0.1, 0.2), 0.0, 1.2)
    scenario = dataclasses.replace(load_scenario(ENVS / "s000_ex1_ellipse.toml"),
                                   duration=12.0, placements=placements, obstacles=(cylinder,))
    sim = KinematicSimulator(placements, scenario.control_dt, obstacles=(cylinder,))
    out = tmp_path_factory.mktemp("head_on") / "out"
    stream = io.StringIO()
    result = run(scenario, out_dir=out, progress=False, controller=Straight(0.1), simulator=sim,
                 stream=stream)
    return result, out, stream.getvalue(), spec.body_radius, cylinder


def test_collisions_are_recorded_with_their_intervals(head_on):
    result, out, _, radius, cylinder = head_on
    collisions = json.loads((out / "metrics.json").read_text())["collisions"]
    assert collisions == result.collisions and len(collisions) == 2
    pair, wall = collisions
    dt = result.scenario.control_dt
    # 0 and 1 approach at 0.2 m/s from 1 m apart: their discs overlap while |1 - 0.2 t| < 2r
    assert pair["robots"] == [0, 1] and not pair["until_end"]
    assert pair["t_start"] == pytest.approx((1 - 2 * radius) / 0.2, abs=dt + 1e-9)
    assert pair["t_end"] == pytest.approx((1 + 2 * radius) / 0.2, abs=dt + 1e-9)
    # robot 2 (from y = 0.5 at 0.1 m/s) overlaps the cylinder while |y - 1.2| < 0.1 + r
    assert (wall["robot"], wall["obstacle"]) == (2, 0) and not wall["until_end"]
    assert wall["t_start"] == pytest.approx((0.7 - 0.1 - radius) / 0.1, abs=dt + 1e-9)
    assert wall["t_end"] == pytest.approx((0.7 + 0.1 + radius) / 0.1, abs=dt + 1e-9)


def test_collisions_are_one_summary_line(head_on):
    result, _, text, _, _ = head_on
    line, = [l for l in text.splitlines() if l.startswith("COLLISIONS")]
    pair, wall = result.collisions
    assert line == (f"COLLISIONS: robots 0-1 from {pair['t_start']:.2f} s to "
                    f"{pair['t_end']:.2f} s; robot 2-obstacle 0 from {wall['t_start']:.2f} s "
                    f"to {wall['t_end']:.2f} s")


def test_the_xy_plot_draws_obstacles_and_marks_collisions(head_on):
    result, out, _, _, cylinder = head_on
    rec = result.records
    fig = xy_figure(rec["t"], rec["pose"], rec["target"], obstacles=(cylinder,),
                    collisions=result.collisions)
    ax = fig.axes[0]
    (disc,) = ax.patches
    assert disc.center == (0.0, 1.2) and disc.radius == 0.1
    (marks,) = [line for line in ax.lines if line.get_label() == "collision (2)"]
    k0 = int(np.searchsorted(rec["t"], result.collisions[0]["t_start"] - 1e-9))
    k1 = int(np.searchsorted(rec["t"], result.collisions[1]["t_start"] - 1e-9))
    np.testing.assert_allclose(np.c_[marks.get_xdata(), marks.get_ydata()],
                               [rec["pose"][k0, :2, :2].mean(axis=0), rec["pose"][k1, 2, :2]])
    assert (out / "plots" / "xy.png").stat().st_size > 10_000


def test_a_run_without_contact_reports_none(tmp_path):
    stream = io.StringIO()
    result = run(dataclasses.replace(load_scenario(ENVS / "s000_ex1_ellipse.toml"), duration=2.0),
                 out_dir=tmp_path / "out", progress=False, stream=stream)
    assert result.metrics["collisions"] == [] and "collisions: none" in stream.getvalue()


# --- summaries that say what they measure --------------------------------------------------
def test_real_time_factor_keeps_two_significant_digits():
    assert [_significant(x) for x in (0.0342, 0.5, 2.54, 117.4, 3000.0)] == [
        "0.034", "0.50", "2.5", "117", "3000"]


def test_warnings_are_printed_before_the_run_and_kept(tmp_path):
    scenario = dataclasses.replace(load_scenario(ENVS / "s000_ex1_ellipse.toml"), duration=1.0,
                                   warnings=("robots[0]: something a user should hear about",))
    stream = io.StringIO()
    run(scenario, out_dir=tmp_path / "out", progress=False, stream=stream)
    text = stream.getvalue()
    assert text.index("warning: robots[0]: something a user should hear about") < \
        text.index("Feasibility:")
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["warnings"] == ["robots[0]: something a user should hear about"]


def test_kinematic_transport_claims_no_payload_and_names_its_settling_band(tmp_path):
    """The transport robots lag their places by about 0.2 m and never come within 5 cm: the
    summary must not call 0.6 s a settling time on its own, nor say "payload held" on a
    backend without payload physics."""
    scenario = dataclasses.replace(load_scenario(ENVS / "transport_pentagon.toml"), duration=10.0)
    stream = io.StringIO()
    result = run(scenario, backend="kinematic", out_dir=tmp_path / "out", progress=False,
                 stream=stream)
    text, m = stream.getvalue(), result.metrics
    assert "payload held" not in text
    assert "payload: not simulated on the kinematic backend" in text
    assert "payload_dropped" not in m and m["payload_simulated"] is False
    assert "payload_pose" not in result.records
    assert m["time_to_5cm"] is None and m["settling_time"] is not None
    band = m["settling_band"]
    assert band > 0.1
    assert f"not within 5 cm at the end (the law's steady band is {band:.3f} m); it settled into its " \
           f"final band of {band:.3f} m after {m['settling_time']:.2f} s" in text


@pytest.mark.slow
def test_both_backends_print_their_own_header_and_report(tmp_path):
    path = tmp_path / "pentagon.toml"
    path.write_text((ENVS / "s000_ex2_pentagon.toml").read_text()
                    .replace("duration = 200.0", "duration = 1.0"))
    proc = _cli("run", str(path), "--backend", "both", "--out", str(tmp_path / "out"),
                "--no-progress", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "on the kinematic backend" in out and "on the mujoco backend" in out
    assert out.count("Feasibility:") == 2
    assert out.index("on the mujoco backend") < out.rindex("Feasibility:")
    assert sorted(_tree(tmp_path / "out"))[0] == "comparison.json"
    for backend in ("kinematic", "mujoco"):
        m = json.loads((tmp_path / "out" / backend / "metrics.json").read_text())
        assert m["backend"] == backend and m["n_steps"] == 100


def test_a_symlinked_out_writes_into_the_folder_it_links_to(tmp_path, capsys):
    """--out a symbolic link to an empty folder: the run goes into that folder and the link
    stays; a link to nothing is refused in one line, naming where it points."""
    from formation_mj import cli

    folder = tmp_path / "real"
    folder.mkdir()
    link = tmp_path / "link"
    link.symlink_to(folder)
    code = cli.main(["run", "s000_ex1_ellipse", "--backend", "kinematic", "--out", str(link),
                     "--no-progress"])
    assert code == 0 and link.is_symlink() and (folder / "metrics.json").is_file()
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "nowhere")
    capsys.readouterr()
    code = cli.main(["run", "s000_ex1_ellipse", "--backend", "kinematic", "--out", str(dangling),
                     "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "is a symbolic link to" in err and "not a folder" in err
    assert not (tmp_path / "nowhere").exists()


def test_a_scenario_with_a_byte_order_mark_and_a_name_with_a_newline(tmp_path):
    from formation_mj.pipeline.scenario import load_scenario
    from formation_mj.resources import shipped_scenario

    text = shipped_scenario("s000_ex1_ellipse").read_text()
    bom = tmp_path / "bom.toml"
    bom.write_bytes("\ufeff".encode() + text.encode())
    assert load_scenario(bom).name == load_scenario(shipped_scenario("s000_ex1_ellipse")).name
    newline = tmp_path / "newline.toml"
    import re

    newline.write_text(re.sub(r'(?m)^name = "([^"]*)"', r'name = "\1\\n"', text, count=1))
    with pytest.raises(ConfigError) as err:
        load_scenario(newline)
    assert err.value.field == "name"
