"""FORMATION_MJ_PLUGINS: a user's own controllers and robots, registered in their own module,
reach the command line and the worker processes of a study (which import the package afresh)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

PLUGIN = textwrap.dedent('''
    from formation_mj.control.controllers import register_controller
    from formation_mj.control.controllers.s000_saturated import SaturatedTracking


    @register_controller
    class PluginTracking(SaturatedTracking):
        """Seed 000's law under another name: a user's controller."""

        name = "plugin_saturated_tracking"
''')


def _registered(spec: dict) -> dict:
    """A study's task: the controllers its worker process knows."""
    from formation_mj.control.controllers import CONTROLLERS

    return {"names": sorted(CONTROLLERS)}


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    (tmp_path / "my_lab_plugin.py").write_text(PLUGIN)
    path = os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    monkeypatch.setenv("PYTHONPATH", path)
    monkeypatch.syspath_prepend(str(tmp_path))  # spawned workers start from this process's sys.path
    monkeypatch.setenv("FORMATION_MJ_PLUGINS", "my_lab_plugin")
    return dict(os.environ)


def test_the_command_line_knows_a_plugin_controller(plugin):
    out = subprocess.run([sys.executable, "-m", "formation_mj", "list"], env=plugin,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "plugin_saturated_tracking" in out.stdout


def test_a_study_worker_knows_a_plugin_controller(plugin):
    from formation_mj.processes import run_tasks

    results: list[dict] = []
    run_tasks(_registered, [{}], results.append, workers=1)
    assert "plugin_saturated_tracking" in results[0]["names"]
    assert "s000_saturated_tracking" in results[0]["names"]


def test_a_plugin_that_cannot_be_imported_is_named(tmp_path):
    env = dict(os.environ, FORMATION_MJ_PLUGINS="my_lab_plugin_missing")
    out = subprocess.run([sys.executable, "-c", "import formation_mj"], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "FORMATION_MJ_PLUGINS: cannot import 'my_lab_plugin_missing'" in out.stderr
