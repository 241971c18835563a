"""Bad input on the command line: one clear error line naming file and field, exit status 2,
and nothing written (the --out folder is not even created)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
BASE = (REPO / "envs" / "s000_ex2_pentagon.toml").read_text()


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "formation_mj.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def _edit(old: str, new: str) -> str:
    assert old in BASE, old
    return BASE.replace(old, new, 1)


_DURATION_LINE = BASE.splitlines().index("duration = 200.0") + 1

CASES = {
    # name: (scenario text, field that must be named)
    "malformed_toml": (BASE.replace("duration = 200.0", "duration = = 200.0", 1),
                       f"line {_DURATION_LINE}, column 12: malformed TOML"),
    "unknown_top_level_key": ('colour = "red"\n' + BASE, "colour"),
    "unknown_controller_key": (_edit("eta_v = 10.0", "eta_v = 10.0\neta_vv = 1.0"),
                               "controller.eta_vv"),
    "unknown_robot_key": (_edit("pose = [2.0, 0.0, 1.0]", "pose = [2.0, 0.0, 1.0]\nspeed = 1"),
                          "robots[0].speed"),
    "unknown_conditions_key": (BASE + "\n[conditions]\nfloor_frictoin = 0.5\n",
                               "conditions.floor_frictoin"),
    "out_of_range_condition": (BASE + "\n[conditions]\nfloor_friction = -1.0\n",
                               "conditions.floor_friction"),
    "out_of_range_duration": (_edit("duration = 200.0", "duration = -5.0"), "duration"),
    "wrong_type": (_edit("control_dt = 0.01", 'control_dt = "fast"'), "control_dt"),
    "unknown_robot_type": (_edit('type = "s000_small"', 'type = "roomba"'), "robots[0].type"),
    "unknown_controller": (_edit('name = "s000_saturated_tracking"', 'name = "pid_magic"'),
                           "controller.name"),
    "unknown_reference_kind": (_edit('kind = "circle"', 'kind = "lemniscate"'), "reference.kind"),
    "bad_pose_length": (_edit("pose = [2.0, 0.0, 1.0]", "pose = [2.0, 0.0]"), "robots[0].pose"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_scenario_file(case, tmp_path):
    text, field = CASES[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    out = tmp_path / "out"
    proc = _cli("run", str(path), "--out", str(out), "--no-progress", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    line = lines[0]
    assert line.startswith(f"error: {path}: {field}"), line
    assert len(line.split(": ", 3)[-1]) > 5  # a message follows the field
    assert not out.exists()
    assert "Traceback" not in proc.stderr


def test_missing_file(tmp_path):
    missing = tmp_path / "nope.toml"
    out = tmp_path / "out"
    proc = _cli("run", str(missing), "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"error: {missing}: file: no such scenario file, and no shipped "
                               "scenario of that name (shipped: s000_ex1_ellipse, ")
    assert not out.exists()


def test_default_out_dir_not_created(tmp_path):
    """Without --out the default runs/<name>/ must not appear either."""
    path = tmp_path / "bad.toml"
    path.write_text(BASE + "\n[conditions]\nfloor_friction = -1.0\n")
    proc = _cli("run", str(path), cwd=tmp_path)
    assert proc.returncode == 2
    assert "conditions.floor_friction" in proc.stderr
    assert "-1 is outside the allowed range" in proc.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("control_dt, speed_loop, period", [
    ("0.0125", None, "the physics timestep 0.005 s"),  # the loop runs every physics step
    ("0.015", "discrete", "the wheel-speed loop period 0.01 s"),  # 100 Hz in Python
])
def test_control_dt_not_a_multiple_of_the_loop_on_mujoco(tmp_path, control_dt, speed_loop, period):
    """On the mujoco backend control_dt must be a whole multiple of the physics step (the
    wheel-speed loop in the physics) or of the discrete loop's period."""
    path = tmp_path / "dt.toml"
    text = _edit("control_dt = 0.01", f"control_dt = {control_dt}")
    if speed_loop:
        text = text.replace("[conditions]", f'[conditions]\nspeed_loop = "{speed_loop}"') \
            if "[conditions]" in text else text + f'\n[conditions]\nspeed_loop = "{speed_loop}"\n'
    path.write_text(text)
    out = tmp_path / "out"
    proc = _cli("run", str(path), "--backend", "mujoco", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 2
    line, = proc.stderr.strip().splitlines()
    assert line.startswith(f"error: {path}: control_dt: {control_dt} s must be a whole multiple of {period}")
    assert not out.exists()


def test_unknown_backend_option(tmp_path):
    proc = _cli("run", str(REPO / "envs" / "s000_ex1_ellipse.toml"), "--backend", "bullet",
                "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "bullet" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_every_option_has_help():
    """formation-mj and each subcommand: no option without a help text (defaults are shown
    by the help formatter)."""
    from formation_mj.cli import _parser

    parser = _parser()
    missing = [(name, a.option_strings or a.dest) for action in parser._subparsers._group_actions
               for name, sub in action.choices.items() for a in sub._actions
               if a.help is None and a.dest != "help"]
    assert not missing, missing


def test_a_reader_that_leaves_early_gets_no_traceback(tmp_path):
    """``formation-mj list | head -1``: the pipe closes under the writer (here before it
    writes at all, so that it always does); it stops quietly with the shell's 128 + SIGPIPE,
    as other tools do."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "formation_mj.cli", "list"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # the reader is gone
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 141 and err == "", err


@pytest.mark.parametrize("command", [
    ["run", "s001_ll", "--backend", "kinematic", "--no-progress"],
    ["compare", "--task", "transport", "--policies", "s000_saturated_tracking", "--episodes", "1",
     "--max-steps", "5", "--no-progress"],
    ["train", "tracking", "--timesteps", "128", "--backend", "kinematic", "--no-progress"],
])
def test_an_out_that_is_a_dangling_link_is_named_so(tmp_path, command):
    """run, compare and train write into the folder a linked --out names; a link to nothing
    is one line saying so (not "File exists"), and nothing is made where it points."""
    link = tmp_path / "out"
    link.symlink_to(tmp_path / "nowhere")
    proc = _cli(*command, "--out", str(link), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    expected = f"{link}: is a symbolic link to {tmp_path / 'nowhere'}, which is not a folder"
    assert len(lines) == 1 and expected in lines[0], proc.stderr
    assert link.is_symlink() and not (tmp_path / "nowhere").exists()
