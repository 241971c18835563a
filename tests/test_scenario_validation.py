"""Scenario inputs that used to crash, hang, write in the wrong place or run silently.

Each refused one gives exactly one line ``error: <file>: <field>: <message>`` on stderr and
exit status 2 through the real CLI, run without ``--out`` in an empty working directory
that must stay empty (no ``runs/``). The accepted-but-doubtful ones carry a warning in
`Scenario.warnings`.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from formation_mj.cli import main
from formation_mj.errors import ConfigError
from formation_mj.physics import make_simulator
from formation_mj.pipeline.scenario import (
    MAX_CONTROL_STEPS,
    MAX_NAME_LENGTH,
    MAX_NESTING,
    load_scenario,
    scenario_from_dict,
)

REPO = Path(__file__).resolve().parent.parent
ENVS = REPO / "envs"
PENTAGON = (ENVS / "s000_ex2_pentagon.toml").read_text()   # kinematic, 5 s000_small
WALL = (ENVS / "s001_avoid_wall.toml").read_text()          # kinematic, 3 burgers, 2 walls
TRANSPORT = (ENVS / "transport_pentagon.toml").read_text()  # mujoco, 5 burgers and a box


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def _refused(tmp_path: Path, text: str, field: str, capsys, monkeypatch, *options: str) -> str:
    """Run ``formation-mj run FILE`` (no --out) in an empty folder; assert the one-line error
    naming ``field``, exit 2 and an untouched folder. Returns the message after the field."""
    path = tmp_path / "bad.toml"
    path.write_text(text)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    rc = main(["run", str(path), "--no-progress", *options])
    err = capsys.readouterr().err
    assert rc == 2, err
    line, = err.strip().splitlines()
    prefix = f"error: {path}: {field}: "
    assert line.startswith(prefix), line
    assert list(cwd.iterdir()) == []  # no runs/ folder, nothing written
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "cwd"]
    return line[len(prefix):]


# --- names: the default output folder runs/<name>/ ----------------------------------------
@pytest.mark.parametrize("name", ["..", ".", ".hidden", "a/b", "../../etc", "runs\\x",
                                  "x" * (MAX_NAME_LENGTH + 1), "x" * 10_000])
def test_unsafe_names_are_refused(name, tmp_path, capsys, monkeypatch):
    """'..' used to write into the working directory itself, '.' into runs/, and a
    10,000-character name failed with ENAMETOOLONG after the run."""
    text = _edit(PENTAGON, 'name = "s000_ex2_pentagon"', f'name = "{name}"'.replace("\\", "\\\\"))
    message = _refused(tmp_path, text, "name", capsys, monkeypatch)
    assert len(message) < 200  # a 10,000-character name is not echoed in full
    assert f"{MAX_NAME_LENGTH}" in message


def test_longest_and_dotted_names_are_accepted():
    base = _base()
    assert scenario_from_dict({**base, "name": "n" * MAX_NAME_LENGTH}).name == "n" * MAX_NAME_LENGTH
    assert scenario_from_dict({**base, "name": "run-1.v2_a"}).name == "run-1.v2_a"


# --- nesting: tomllib and copy.deepcopy recurse -------------------------------------------
def test_5000_deep_arrays_give_one_line(tmp_path, capsys, monkeypatch):
    """tomllib raised RecursionError (3,002 lines of traceback)."""
    text = PENTAGON + "\nx = " + "[" * 5000 + "]" * 5000 + "\n"
    message = _refused(tmp_path, text, "toml", capsys, monkeypatch)
    assert message.startswith("nested too deeply to parse")


def test_nesting_beyond_the_limit_names_the_value(tmp_path, capsys, monkeypatch):
    """100 levels parse, but would exhaust the recursion of copy.deepcopy further on."""
    text = _edit(PENTAGON, "[[robots]]", "x = " + "[" * 100 + "]" * 100 + "\n\n[[robots]]")
    message = _refused(tmp_path, text, "x" + "[0]" * (MAX_NESTING - 1), capsys, monkeypatch)
    assert message.startswith(f"nested more than {MAX_NESTING} arrays or tables deep")


def test_nesting_limit_is_exact():
    """MAX_NESTING levels (the document included) reach the ordinary checks; one more not."""
    def nested(levels):  # the top-level key's array is level 2
        value = []
        for _ in range(levels - 2):
            value = [value]
        return value

    with pytest.raises(ConfigError) as ok_depth:
        scenario_from_dict({**_base(), "x": nested(MAX_NESTING)})
    assert ok_depth.value.field == "x" and "unknown key" in ok_depth.value.message
    with pytest.raises(ConfigError) as too_deep:
        scenario_from_dict({**_base(), "x": nested(MAX_NESTING + 1)})
    assert too_deep.value.message.startswith("nested more than")


# --- run length -----------------------------------------------------------------------------
def test_too_many_control_steps(tmp_path, capsys, monkeypatch):
    """duration = 1e5 s at control_dt = 1e-6 s asked for 1e11 steps (MemoryError, 745 GiB)."""
    text = _edit(_edit(PENTAGON, "duration = 200.0", "duration = 1e5"),
                 "control_dt = 0.01", "control_dt = 1e-6")
    message = _refused(tmp_path, text, "control_dt", capsys, monkeypatch)
    assert "1e+11 control steps" in message and f"{MAX_CONTROL_STEPS:,} allowed" in message


def test_longest_run_is_accepted_and_one_more_step_is_not():
    s = scenario_from_dict({**_base(), "duration": 1.0e5, "control_dt": 0.01})
    assert s.n_steps == MAX_CONTROL_STEPS
    with pytest.raises(ConfigError, match="control_dt: .* at most 10,000,000 allowed"):
        scenario_from_dict({**_base(), "duration": 1.0e5, "control_dt": 0.009999999})


def test_smallest_float_step_is_refused_not_overflowing():
    """duration / 5e-324 is inf: the count must be refused, not floor()ed (OverflowError)."""
    with pytest.raises(ConfigError, match=r"control_dt: .* is inf control steps"):
        scenario_from_dict({**_base(), "duration": 1.0, "control_dt": 5e-324})


# --- poses and obstacle placement -------------------------------------------------------------
@pytest.mark.parametrize("old, new, field, says", [
    ("pose = [2.0, 0.0, 1.0]", "pose = [1e300, 0.0, 1.0]", "robots[0].pose[0]", "1e+300 m"),
    ("pose = [2.0, 0.0, 1.0]", "pose = [2.0, -2e4, 1.0]", "robots[0].pose[1]", "-20000 m"),
    ("pose = [2.0, 0.0, 1.0]", "pose = [2.0, 0.0, 90.0]", "robots[0].pose[2]", "1.5708 rad"),
])
def test_poses_out_of_the_world(old, new, field, says, tmp_path, capsys, monkeypatch):
    """x = 1e300 overflowed (settling_time 0.0 beside max_error null); θ = 90 is degrees."""
    message = _refused(tmp_path, _edit(PENTAGON, old, new), field, capsys, monkeypatch)
    assert says in message


@pytest.mark.parametrize("old, new, field", [
    ("position = [3.25, -0.32]", "position = [3.25, 1e300]", "obstacles[1].position[1]"),
    ("yaw = 0.148890", "yaw = 1e9", "obstacles[0].yaw"),
])
def test_obstacles_out_of_the_world(old, new, field, tmp_path, capsys, monkeypatch):
    _refused(tmp_path, _edit(WALL, old, new), field, capsys, monkeypatch)


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_robot_inside_an_obstacle_is_refused(backend, tmp_path, capsys, monkeypatch):
    """The leader placed on the straight wall (centre (3.25, -0.32)) used to run on both
    backends; on MuJoCo the contact solver threw it."""
    text = _edit(WALL, "pose = [0.0, 0.0, 0.0]", "pose = [3.25, -0.32, 0.0]")
    message = _refused(tmp_path, text, "robots[0].pose", capsys, monkeypatch, "--backend", backend)
    assert "starts inside obstacles[1] (a wall at (3.25, -0.32))" in message


def test_robot_inside_an_obstacle_on_a_mujoco_scenario():
    """A box under a carrier of the transport scenario: refused at load."""
    data = _toml(TRANSPORT)
    data["obstacles"] = [{"kind": "box", "size": [0.05, 0.05, 0.05], "position": [2.0, 0.0]}]
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(data, source="t.toml")
    assert info.value.field == "robots[0].pose"
    assert str(info.value).startswith("t.toml: robots[0].pose: robot 0 at (2, 0.075) starts inside")


def test_robot_just_clear_of_an_obstacle_is_accepted():
    """Body radius 0.125 m + wall half thickness 0.02 m: 1 mm more is clear."""
    data = _toml(WALL)
    data["robots"][0]["pose"] = [3.25, -0.32 + 0.02 + 0.125 + 0.001, 0.0]
    scenario_from_dict(data)
    data["robots"][0]["pose"] = [3.25, -0.32 + 0.02 + 0.125 - 0.001, 0.0]
    with pytest.raises(ConfigError, match="starts inside obstacles"):
        scenario_from_dict(data)


def test_replace_rechecks_the_start():
    s = load_scenario(ENVS / "s001_avoid_wall.toml")
    inside = s.placements[0].__class__(s.placements[0].spec, 3.25, -0.32, 0.0)
    with pytest.raises(ConfigError, match="robots\\[0\\].pose: robot 0 .* starts inside"):
        s.replace(placements=(inside, *s.placements[1:]))


# --- files that are not scenario files --------------------------------------------------------
def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "formation_mj.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=60)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_fifo_is_refused_without_blocking(tmp_path):
    """Reading a FIFO with no writer blocks forever (subprocess: a regression would time out
    instead of hanging the test session)."""
    fifo = tmp_path / "s.toml"
    os.mkfifo(fifo)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    proc = _cli("run", str(fifo), cwd=cwd)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"error: {fifo}: file: is not a regular file (a pipe, socket or device); expected a "
        ".toml scenario file"]
    assert list(cwd.iterdir()) == []


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="needs /dev/zero")
def test_endless_device_is_refused(tmp_path):
    proc = _cli("run", "/dev/zero", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    line, = proc.stderr.strip().splitlines()
    assert line.startswith("error: /dev/zero: file: is not a regular file")


def test_huge_file_is_refused_before_reading(tmp_path, capsys, monkeypatch):
    text = PENTAGON + "#" + "x" * (1 << 20) + "\n"
    message = _refused(tmp_path, text, "file", capsys, monkeypatch)
    assert "larger than a scenario file may be" in message


# --- accepted, with a warning ----------------------------------------------------------------
def test_payload_above_the_rated_payload_warns():
    """Five Burgers are rated for 5 x 15 kg = 75 kg together."""
    at_rating = _edit(TRANSPORT, "payload_mass = 3.0", "payload_mass = 75.0")
    assert scenario_from_dict(_toml(at_rating)).warnings == ()
    heavy = scenario_from_dict(_toml(_edit(TRANSPORT, "payload_mass = 3.0", "payload_mass = 80.0")))
    assert heavy.warnings == (
        "conditions.payload_mass: 80 kg is above the carriers' combined rated payload of 75 kg "
        "(5 x burger 15 kg): the robots carry more than their specification allows",)


def test_only_the_carriers_count_toward_the_rating():
    data = _toml(_edit(TRANSPORT, "payload_mass = 3.0", "payload_mass = 31.0"))
    data["payload"]["carriers"] = [0, 1]
    warning, = scenario_from_dict(data).warnings
    assert "rated payload of 30 kg (2 x burger 15 kg)" in warning


def test_overlapping_robots_on_kinematic_warn_and_show_in_the_collisions():
    """Refused on mujoco (the bodies would be pushed apart); on the kinematic backend, the
    papers' point robots, the run goes ahead and the collision report shows the overlap."""
    data = _toml(WALL)
    data["robots"][1]["pose"] = [-0.1, 0.0, 0.0]  # 0.1 m from robot 0; radii 2 x 0.125 m
    s = scenario_from_dict(data)
    assert s.warnings == (
        "robots[1].pose: robot 1 starts 0.100 m from robot 0, closer than their body radii "
        "allow (0.250 m): the kinematic backend runs them as points and the collision report "
        "will count the overlap",)
    sim = make_simulator("kinematic", s.placements, s.control_dt, s.conditions,
                         obstacles=s.obstacles)
    assert (0, 1) in sim.collisions().robots
    with pytest.raises(ConfigError, match="would overlap on the mujoco backend"):
        s.check_backend("mujoco")


def test_many_overlaps_make_one_warning():
    data = _base()
    data["robots"] = [{"type": "s000_small", "pose": [0.01 * i, 0.0, 0.0]} for i in range(5)]
    warning, = scenario_from_dict(data).warnings
    assert warning.startswith("robots[1].pose: robot 1 starts 0.010 m from robot 0")
    assert "(and 9 more pair(s))" in warning


def test_replace_recomputes_the_warnings():
    heavy = scenario_from_dict(_toml(_edit(TRANSPORT, "payload_mass = 3.0", "payload_mass = 80.0")))
    assert len(heavy.warnings) == 1
    light = heavy.replace(conditions=heavy.conditions.replace(payload_mass=10.0))
    assert light.warnings == ()


def test_shipped_scenarios_have_no_warnings():
    for path in sorted(ENVS.glob("*.toml")):
        assert load_scenario(path).warnings == (), path.name


# --- helpers ------------------------------------------------------------------------------------
def _toml(text: str) -> dict:
    import tomllib

    return tomllib.loads(text)


def _base() -> dict:
    return {"name": "t", "duration": 1.0, "control_dt": 0.01,
            "robots": [{"type": "s000_small", "pose": [0.0, 0.0, 0.0]}],
            "reference": {"kind": "circle", "radius": 5.0, "period": 100.0},
            "controller": {"name": "s000_saturated_tracking"}}

