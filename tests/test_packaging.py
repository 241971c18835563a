"""A built wheel carries the assets and the shipped scenarios: installed without the source
tree (no editable install), `formation-mj run transport_pentagon` works from any folder."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_wheel_runs_a_shipped_scenario_by_name_from_any_folder(tmp_path):
    # build from a copy, so that the build leaves nothing in the repository
    source = tmp_path / "source"
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(
        ".git", ".venv", "runs", "build", "dist", "*.egg-info", "__pycache__", "*.mp4"))
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(wheels), str(source)], check=True, timeout=300,
                   capture_output=True)
    wheel = next(wheels.glob("formation_mj-*.whl"))
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    str(target), str(wheel)], check=True, timeout=300, capture_output=True)
    assert (target / "formation_mj" / "data" / "assets" / "burger" / "burger.xml").is_file()
    assert (target / "formation_mj" / "data" / "envs" / "transport_pentagon.toml").is_file()

    work = tmp_path / "elsewhere"
    work.mkdir()
    env = dict(os.environ, PYTHONPATH=str(target), MUJOCO_GL="egl")
    where = subprocess.run([sys.executable, "-c", "import formation_mj; print(formation_mj.__file__)"],
                           cwd=work, env=env, capture_output=True, text=True, check=True, timeout=60)
    assert where.stdout.strip().startswith(str(target))  # the wheel, not the source tree
    # a short kinematic run of the shipped scenario, found by its name
    scenario = (target / "formation_mj" / "data" / "envs" / "transport_pentagon.toml").read_text()
    assert "name = \"transport_pentagon\"" in scenario
    proc = subprocess.run([sys.executable, "-m", "formation_mj", "run", "transport_pentagon",
                           "--backend", "kinematic", "--out", "out", "--no-progress"],
                          cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((work / "out" / "metrics.json").read_text())
    assert metrics["scenario"] == "transport_pentagon"
    assert metrics["simulated_time"] == pytest.approx(metrics["duration"]) and metrics["duration"] > 0
