"""The gap table (`formation_mj.studies.gap`): every scenario on both backends, one row
each, the mujoco − kinematic gap of the errors, gap.csv and gap.md written atomically, the
same rows with worker processes, bad input refused with one line and nothing written.

The runs are cut to 3 s (`SHORT`); the figures asserted below are those 3 s runs."""

from __future__ import annotations

import csv
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formation_mj.errors import ConfigError
from formation_mj.physics.robots import get_robot
from formation_mj.studies import gap

REPO = Path(__file__).resolve().parent.parent
SHORT = 3.0  # s
PAIR = ["s000_ex1_ellipse", "s001_ll"]
ERRORS = ("rms_error_m", "final_error_m")

# A leader–follower trio started 0.3 m from the floor's edge (x = 25 m): the leader drives
# off it at 0.1 m/s after 3 s on mujoco (a divergence: the arena is left), never on the
# kinematic backend's open plane.
EDGE = """\
name = "edge"
duration = 5.0
control_dt = 0.01

[[robots]]
type = "burger"
pose = [{x0}, 0.0, 0.0]

[[robots]]
type = "burger"
pose = [{x1}, -0.4, 0.0]

[[robots]]
type = "burger"
pose = [{x2}, 0.3, 0.0]

[controller]
name = "s001_ll"
c = 0.1
alpha1 = 1.0
alpha2 = 1.0
follower = 2
leaders = [0, 1]
l_d = [0.3, 0.4]
leader = {{kind = "line", v = 0.1}}
"""


def _row(scenario: str, backend: str, **values) -> dict:
    row = dict.fromkeys(gap.COLUMNS)
    row.update(scenario=scenario, file=f"{scenario}.toml", source=gap.source_of(scenario + "_"),
               backend=backend, n_robots=1, status="ok", duration_s=10.0, simulated_s=10.0,
               collisions=0, note="")
    row.update(values)
    return row


def _synthetic() -> list[dict]:
    rows = [_row("s000_a", "kinematic", rms_error_m=0.001, final_error_m=0.002),
            _row("s000_a", "mujoco", rms_error_m=0.011, final_error_m=0.032, collisions=2,
                 first_collision_s=1.5, saturated_fraction=0.25, time_to_5cm_s=4.0),
            _row("demo_b", "kinematic", rms_error_m=0.1, final_error_m=0.1),
            _row("demo_b", "mujoco", status="diverged", rms_error_m=0.2, final_error_m=0.3,
                 diverged_s=2.5, simulated_s=2.49, note="physics diverged at step 250")]
    gap._add_gaps(rows)
    return rows


# --- without physics --------------------------------------------------------------------
def test_source_names_the_paper_or_the_demo():
    assert gap.source_of("envs/s000_ex2_pentagon.toml") == "seed 000"
    assert gap.source_of("s002_consolini.toml") == "seed 002"
    assert gap.source_of("transport_pentagon.toml") == "demo"


def test_gap_is_mujoco_minus_kinematic_only_where_both_completed():
    rows = _synthetic()
    assert rows[1]["gap_rms_error_m"] == pytest.approx(0.010)
    assert rows[1]["gap_final_error_m"] == pytest.approx(0.030)
    assert rows[0]["gap_rms_error_m"] is None  # the kinematic row carries none
    assert rows[3]["gap_rms_error_m"] is None  # diverged: not the same window


def test_over_limit_fraction_counts_commands_beyond_the_wheel_limit():
    burger = get_robot("burger")  # r 0.033 m, L 0.16 m, limit 6.67 rad/s: 0.22 m/s straight
    cmd = np.zeros((4, 2, 2))
    cmd[:, 0] = [0.10, 0.0]  # robot 0: 3.0 rad/s a wheel, inside
    cmd[:2, 1] = [0.25, 0.0]  # robot 1: 7.6 rad/s for two steps of four
    cmd[2:, 1] = [0.0, 2.0]  # then spinning at 2 rad/s: 4.8 rad/s, inside
    assert gap.over_limit_fraction(cmd, [burger, burger]) == pytest.approx(0.25)


def test_files_are_written_and_read_back(tmp_path):
    rows = _synthetic()
    out = tmp_path / "gap"
    files = gap.write_gap(rows, out)
    assert sorted(p.name for p in out.iterdir()) == ["gap.csv", "gap.md"]
    assert files == {"gap.csv": out / "gap.csv", "gap.md": out / "gap.md"}
    with open(out / "gap.csv", newline="") as f:
        read = list(csv.DictReader(f))
    assert list(read[0]) == list(gap.COLUMNS)
    assert [r["backend"] for r in read] == ["kinematic", "mujoco"] * 2
    assert float(read[1]["gap_final_error_m"]) == rows[1]["gap_final_error_m"]  # full precision
    assert read[0]["gap_rms_error_m"] == "" and read[3]["status"] == "diverged"
    md = (out / "gap.md").read_text()
    table = [line for line in md.splitlines() if line.startswith("| ")]
    assert len(table) == 2 + len(rows)  # header, rule, one line per row
    assert "RMS error [mm]" in table[0] and "gap final [mm]" in table[0]
    assert "| `s000_a` | seed 000 | mujoco | ok | 11.0 | 32.0 | 4.00 | 25.0 |" in md
    assert "2 (1.50)" in md and "| +10.0 | +30.0 |" in md
    assert "physics diverged at step 250" in md  # the notes


def test_an_earlier_table_is_replaced_whole_with_overwrite_only_and_nothing_else_is_touched(tmp_path):
    """As a run folder: an earlier table is refused without --overwrite (the same words as
    ``run``), replaced whole with it; a folder holding anything else is never touched."""
    out = tmp_path / "gap"
    gap.write_gap(_synthetic(), out)
    rows = _synthetic()[:2]
    before = (out / "gap.csv").read_text()
    with pytest.raises(ConfigError, match="--out.*holds an earlier gap table; choose another folder or "
                                          "add --overwrite to replace it"):
        gap.write_gap(rows, out)
    assert (out / "gap.csv").read_text() == before
    gap.write_gap(rows, out, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == ["gap.csv", "gap.md"]  # no partial files
    assert len((out / "gap.csv").read_text().splitlines()) == 1 + 2
    (out / "other.txt").write_text("mine")
    with pytest.raises(ConfigError, match="--out.*not empty and holds no gap table"):
        gap.write_gap(rows, out, overwrite=True)
    assert len((out / "gap.csv").read_text().splitlines()) == 1 + 2


def _gap_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "formation_mj.studies.gap", *args], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args, message", [
    (["--workers", "-1"], "--workers: -1 is not a whole number of processes"),
    (["--workers", "two"], "argument --workers: invalid int value"),
    (["--duration", "0"], "--duration: 0.0 is not a time in (0, 100000] s"),
    (["--duration", "nan"], "--duration: nan is not a time"),
    (["--duration", "-3"], "--duration: -3.0 is not a time"),
    (["no_such_scenario"], "no such scenario file, and no shipped scenario of that name"),
    (["--physics-timestep", "0.02"], "--physics-timestep: "),
    (["--physics-timestep", "0.004"], "--physics-timestep: the speed-loop period 1/100 s must be a whole"),
])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, args, message):
    out = tmp_path / "gap"
    proc = _gap_cli("--out", str(out), *args, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines
    assert not out.exists()


def test_a_bad_out_folder_is_refused_before_any_run(tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    earlier = tmp_path / "earlier"
    gap.write_gap(_synthetic(), earlier)
    for out, message in ((a_file, "is a file, not a folder"), (a_file / "sub", "is a file"),
                         (busy, "not empty and holds no gap table"),
                         (earlier, "holds an earlier gap table; choose another folder or add --overwrite")):
        assert gap.main(["--out", str(out), "--duration", "1"]) == 2
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and err[0].startswith("error: --out: ") and message in err[0], err
    assert sorted(p.name for p in busy.iterdir()) == ["notes.txt"]
    assert _gap_cli("--duration", "1", cwd=tmp_path).returncode == 2  # --out is required


def test_gap_table_refuses_bad_arguments_before_any_run():
    with pytest.raises(ConfigError, match="--workers"):
        gap.gap_table(PAIR, SHORT, workers=1.5)
    with pytest.raises(ConfigError, match="--duration"):
        gap.gap_table(PAIR, math.inf)
    with pytest.raises(ConfigError, match="no scenario to run"):
        gap.gap_table([], SHORT)


# --- with physics: 3 s runs -------------------------------------------------------------
@pytest.fixture(scope="module")
def short_rows():
    return gap.gap_table(PAIR, duration=SHORT, workers=0)


@pytest.mark.slow
def test_physics_timestep_changes_the_mujoco_rows_only(short_rows):
    """At the envs' 10 ms step the kinematic rows are the same; the mujoco rows run, at the
    new step, to figures within millimetres of the 5 ms ones over these 3 s runs."""
    coarse = gap.gap_table(PAIR, duration=SHORT, physics_timestep=0.01)
    for fine, row in zip(short_rows, coarse):
        assert (row["scenario"], row["backend"], row["status"]) == (fine["scenario"], fine["backend"], "ok")
        if row["backend"] == "kinematic":
            assert row == fine
        else:
            assert row != fine
            assert row["rms_error_m"] == pytest.approx(fine["rms_error_m"], abs=0.002)


@pytest.mark.slow
def test_rows_cover_both_backends_for_each_scenario(short_rows):
    assert [(r["scenario"], r["backend"]) for r in short_rows] == [
        ("s000_ex1_ellipse", "kinematic"), ("s000_ex1_ellipse", "mujoco"),
        ("s001_ll", "kinematic"), ("s001_ll", "mujoco")]
    for row in short_rows:
        assert set(row) == set(gap.COLUMNS)
        assert row["status"] == "ok" and row["simulated_s"] == SHORT == row["duration_s"]
        assert row["diverged_s"] is None and row["collisions"] == 0
        assert 0.0 <= row["saturated_fraction"] <= 1.0
    assert [r["source"] for r in short_rows] == ["seed 000"] * 2 + ["seed 001"] * 2


@pytest.mark.slow
def test_kinematic_and_mujoco_errors_differ_by_the_gap(short_rows):
    ex1_k, ex1_m, ll_k, ll_m = short_rows
    # seed 000 Ex. 1 starts 10 m from its ellipse: after 3 s the robot is ~8.5 m away on both
    assert ex1_k["final_error_m"] == pytest.approx(8.543, abs=0.01)
    assert ex1_m["final_error_m"] == pytest.approx(8.577, abs=0.02)
    # l-l on Burgers: the unicycle is within 5 cm at 2.1 s; the motors are not at 3 s
    assert ll_k["rms_error_m"] == pytest.approx(0.0296, abs=0.002)
    assert ll_k["time_to_5cm_s"] == pytest.approx(2.1, abs=0.05)
    assert ll_m["rms_error_m"] == pytest.approx(0.0855, abs=0.01)
    assert ll_m["time_to_5cm_s"] is None
    # the Burger's wheel limit caps |ω| on mujoco (6.67·0.033/0.08 = 2.75 rad/s); the
    # unicycle turns at the commanded 5.7 rad/s
    assert ll_k["max_abs_omega_rad_s"] == pytest.approx(5.69, abs=0.05)
    assert ll_m["max_abs_omega_rad_s"] < 2.76 < ll_m["max_abs_cmd_omega_rad_s"]
    assert ll_k["over_limit_fraction"] == pytest.approx(ll_k["saturated_fraction"])
    for k, m in ((ex1_k, ex1_m), (ll_k, ll_m)):
        for key in ERRORS:
            assert abs(m[key] - k[key]) > 5e-3
            assert m[f"gap_{key}"] == m[key] - k[key]
            assert k[f"gap_{key}"] is None


@pytest.mark.slow
def test_workers_give_the_same_rows(short_rows):
    assert gap.gap_table(PAIR, duration=SHORT, workers=2) == short_rows


@pytest.mark.slow
def test_a_scenario_that_cannot_run_or_diverges_gets_a_row(tmp_path):
    edge = tmp_path / "edge.toml"
    edge.write_text(EDGE.format(x0=24.7, x1=24.7, x2=24.2))
    overlap = tmp_path / "overlap.toml"  # robots 0 and 1 start 5 cm apart
    overlap.write_text(EDGE.format(x0=0.0, x1=0.05, x2=-0.5).replace("-0.4, 0.0]", "0.0, 0.0]")
                       .replace('"edge"', '"overlap"'))
    rows = gap.gap_table([edge, overlap])
    by = {(r["scenario"], r["backend"]): r for r in rows}
    k, m = by["edge", "kinematic"], by["edge", "mujoco"]
    assert k["status"] == "ok" and k["simulated_s"] == 5.0
    assert m["status"] == "diverged" and m["diverged_s"] == pytest.approx(3.02, abs=0.05)
    assert "left the arena" in m["note"] and m["gap_rms_error_m"] is None
    assert m["simulated_s"] < 5.0 and m["rms_error_m"] is not None
    assert by["overlap", "kinematic"]["status"] == "ok"
    assert "the kinematic backend runs them as points" in by["overlap", "kinematic"]["note"]
    refused = by["overlap", "mujoco"]
    assert refused["status"] == "cannot run" and refused["rms_error_m"] is None
    assert "would overlap on the mujoco backend" in refused["note"]
    out = tmp_path / "gap"
    gap.write_gap(rows, out)  # and the table shows them
    md = (out / "gap.md").read_text()
    assert "| `overlap` | demo | mujoco | cannot run | — |" in md
    assert "| `edge` | demo | mujoco | diverged |" in md and "| 3.02 |" in md


@pytest.mark.slow
def test_the_command_writes_both_files(tmp_path):
    out = tmp_path / "gap"
    proc = _gap_cli("--out", str(out), "--duration", "1", "--workers", "2", "s001_ll",
                    cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["gap.csv", "gap.md"]
    assert len((out / "gap.csv").read_text().splitlines()) == 1 + 2
    assert "[2/2] s001_ll on" in proc.stderr and "wrote " in proc.stdout


GAP_PAGE = REPO / "docs" / "results" / "gap.md"


TIMESTEP_HEADING = "## At the envs' 10 ms physics"


def _gap_section() -> str:
    """The page's main table and its text (before the 10 ms section)."""
    return GAP_PAGE.read_text().split(TIMESTEP_HEADING)[0]


def test_the_gap_page_says_which_scenarios_hold_at_10_ms():
    """The 10 ms section (baselines/gap_timesteps.py) has one row per shipped scenario and its
    count of those that hold agrees with the rows."""
    from formation_mj.resources import shipped_scenarios

    section = GAP_PAGE.read_text().split(TIMESTEP_HEADING)[1]
    assert "python baselines/gap_timesteps.py --out runs/gap_timesteps --workers 2" in section
    rows = [[c.strip() for c in line.strip("|").split(" | ")] for line in section.splitlines()
            if line.startswith("| `")]
    assert [r[0] for r in rows] == [f"`{p.stem}`" for p in shipped_scenarios()]
    held = sum(r[-1] == "yes" for r in rows)
    assert f"{held} of the {len(rows)} hold" in section
    assert [r[0] for r in rows if r[-1] != "yes"] == ["`s000_ex2_pentagon`"]


def test_the_gap_page_holds_the_full_table():
    """docs/results/gap.md holds one row per shipped scenario × backend, in this module's
    columns (regenerate it with the command the page gives)."""
    from formation_mj.resources import shipped_scenarios

    section = _gap_section()
    assert "formation-mj gap --out runs/gap --workers 2" in section
    table = [line for line in section.splitlines() if line.startswith("| ")]
    assert table[0] == "| " + " | ".join(gap.MD_HEADER) + " |"
    rows = [[c.strip() for c in line.strip("|").split(" | ")] for line in table[2:]]
    assert [(r[0], r[2]) for r in rows] == [(f"`{p.stem}`", b) for p in shipped_scenarios()
                                            for b in gap.BACKENDS_COMPARED]
    # every run ok but seed 004 Study A at the thesis's speeds on MuJoCo, whose leader leaves
    # the floor (the page says why)
    assert [(r[0], r[2]) for r in rows if r[3] != "ok"] == [("`s004_study_a`", "mujoco")]
    assert all(r[3] in ("ok", "diverged") for r in rows)
    demo = [r[1] for r in rows if r[0] == "`transport_pentagon`"]
    assert demo == ["demo", "demo"]


_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?")


def _cells_agree(printed: str, fresh: str) -> bool:
    """The same text, or the same text around numbers that agree to within 1 % or, for a
    number printed with decimals, 2 units of its last digit; counts must be equal. A maximum
    over one contact event (max |ω| at a crash) moves by that much from one x86-64 CPU to
    another, as MuJoCo's solver rounds differently: seen 2026-12-25 between this project's CI
    machine and an AMD EPYC one, with the same mujoco 4.2.0 wheel, in s000_ex3_square's max |ω|
    (22.6 / 22.4 rad/s) and s003_crossing's over-limit share (0.2 / 0.3 %); every other cell
    of the 40 rows was equal."""
    if printed == fresh:
        return True
    if _NUMBER.sub("#", printed) != _NUMBER.sub("#", fresh):
        return False
    for a, b in zip(_NUMBER.findall(printed), _NUMBER.findall(fresh)):
        decimals = max(len(x.split(".")[1]) if "." in x else 0 for x in (a, b))
        last_digits = 2 * 10.0 ** -decimals if decimals else 0.0
        if abs(float(a) - float(b)) > max(last_digits, 0.01 * abs(float(a))) + 1e-12:
            return False
    return True


@pytest.mark.slow
def test_a_fresh_run_gives_the_gap_page_row_for_row():
    """The gap page's table is what the pinned versions give today: every shipped scenario on
    both backends, rendered as the command renders it (40 runs, about a minute on two
    workers), cell for cell (`_cells_agree`: last-digit moves between CPUs allowed)."""
    section = _gap_section()
    printed = [line for line in section.splitlines() if line.startswith("| `")]
    fresh = [line for line in gap.markdown_table(gap.gap_table(None, workers=2)).splitlines()
             if line.startswith("| `")]
    assert len(fresh) == len(printed) == 40
    differ = [(p, f) for p, f in zip(printed, fresh)
              if len(p.split("|")) != len(f.split("|"))
              or not all(_cells_agree(a.strip(), b.strip()) for a, b in zip(p.split("|"), f.split("|")))]
    assert differ == []


def test_cells_agree_within_a_last_digit_and_no_further():
    assert _cells_agree("22.6", "22.4") and _cells_agree("0.2", "0.3")
    assert _cells_agree("1 (2.84)", "1 (2.85)") and _cells_agree("281", "283")
    assert not _cells_agree("22.6", "23.1") and not _cells_agree("0.2", "0.5")
    assert not _cells_agree("ok", "diverged") and not _cells_agree("1 (2.84)", "2 (2.84)")
    assert not _cells_agree("held", "dropped at 3.00 s")


def test_formation_mj_gap_is_the_same_command(tmp_path):
    """``formation-mj gap`` hands its arguments to this module's main (bad input: exit 2)."""
    from formation_mj import cli

    assert cli.main(["gap", "--out", str(tmp_path / "g"), "--workers", "-1"]) == 2
    assert not (tmp_path / "g").exists()
