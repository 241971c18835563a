"""Shared set-up of the test suite."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True, scope="session")
def mujoco_log_file(tmp_path_factory):
    """MuJoCo appends its warnings (the divergence tests provoke some) to MUJOCO_LOG.TXT in
    the current folder — the repository root under pytest. Point it into the session's
    temporary folder instead; yields that file's path."""
    import mujoco

    log = mujoco.MjLogConfig.get()
    previous = log.logfile
    path = tmp_path_factory.mktemp("mujoco") / "MUJOCO_LOG.TXT"
    log.logfile = str(path)
    log.set()
    yield path
    log = mujoco.MjLogConfig.get()
    log.logfile = previous
    log.set()
