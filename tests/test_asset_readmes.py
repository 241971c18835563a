"""Each robot's README (``assets/<name>/README.md``) agrees with `ROBOTS`: the table of the
numbers that live in ``robots.py`` rather than the MJCF gives the spec's values (the MJCF's
own numbers are checked against the spec by ``tests/test_robot_models.py``), and the README
points to the module where they are."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from formation_mj.physics.robots import ROBOTS

REPO = Path(__file__).resolve().parent.parent
TABLE_HEADING = "## Numbers in `robots.py` that the MJCF does not hold"
NUMBER = r"[-+]?\d+(?:\.\d+)?"


def _table(name: str) -> dict[str, str]:
    """field -> value cell of the README's table of ``robots.py`` numbers."""
    text = (REPO / "assets" / name / "README.md").read_text()
    assert TABLE_HEADING in text, name
    rows = {}
    for line in text[text.index(TABLE_HEADING):].splitlines()[1:]:
        if line.startswith("## "):
            break
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].startswith("`"):
            rows[cells[0].strip("`")] = cells[1]
    return rows


def _value(cell: str) -> float:
    """The cell's value: the number after its last ``=`` (``0.22 / 0.033 = 6.667 rad/s``), or
    its only number (``15 kg``)."""
    found = re.findall(NUMBER, cell.rsplit("=", 1)[-1])
    assert found, cell
    return float(found[0])


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_the_readme_gives_the_specs_numbers(name):
    spec, rows = ROBOTS[name], _table(name)
    for field in ("v_max", "omega_max", "wheel_speed_limit", "payload_max", "body_radius"):
        assert field in rows, (name, field)
        printed = _value(rows[field])
        digits = len(re.findall(NUMBER, rows[field].rsplit("=", 1)[-1])[0].partition(".")[2])
        assert printed == pytest.approx(getattr(spec, field), abs=0.5 * 10.0 ** -digits), (name, field)
    gains = dict(re.findall(rf"(K_[PI]) = ({NUMBER})", rows["speed_loop"]))
    assert float(gains["K_P"]) == spec.speed_loop.kp and float(gains["K_I"]) == spec.speed_loop.ki, name


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_the_readme_points_to_where_the_numbers_are(name):
    text = (REPO / "assets" / name / "README.md").read_text()
    named = set(re.findall(r"`(formation_mj/[\w/]+\.py)`", text))
    assert "formation_mj/physics/robots.py" in named
    assert all((REPO / path).is_file() for path in named), named
