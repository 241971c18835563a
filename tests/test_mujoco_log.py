"""The test suite leaves no MUJOCO_LOG.TXT in the repository (MuJoCo writes its warnings to
that file in the current folder; tests/conftest.py points it elsewhere)."""

from __future__ import annotations

from pathlib import Path

import mujoco

FREE_BALL = ('<mujoco><worldbody><body><freejoint/><geom size="0.1"/></body></worldbody>'
             '</mujoco>')


def _state(path: Path):
    return (path.stat().st_size, path.stat().st_mtime_ns) if path.exists() else None


def test_a_mujoco_warning_is_logged_outside_the_repository(mujoco_log_file):
    here = Path.cwd() / "MUJOCO_LOG.TXT"
    repo = Path(__file__).resolve().parent.parent / "MUJOCO_LOG.TXT"
    before = _state(here), _state(repo)
    model = mujoco.MjModel.from_xml_string(FREE_BALL)
    data = mujoco.MjData(model)
    data.qvel[0] = 1e300  # MuJoCo resets the state and warns
    mujoco.mj_step(model, data)
    assert data.warning[mujoco.mjtWarning.mjWARN_BADQVEL].number == 1
    assert (_state(here), _state(repo)) == before
    assert "Nan, Inf or huge value in QVEL" in mujoco_log_file.read_text()
