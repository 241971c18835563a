"""The five scripts of examples/ run as written, shortened only by the environment variables
their docstrings name (each in a fresh process, from a temporary folder)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
EXAMPLES = REPO / "examples"
SHORT = {"FORMATION_MJ_EXAMPLE_STEPS": "20", "FORMATION_MJ_EXAMPLE_TIMESTEPS": "1000",
         "FORMATION_MJ_EXAMPLE_EPISODES": "2"}


def _run(name: str, *args: str, cwd: Path) -> str:
    env = {**os.environ, **SHORT, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_there_are_five_and_each_documents_its_variables():
    scripts = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert scripts == ["add_controller.py", "compare_two_policies.py", "evaluate_own_policy.py",
                       "run_baseline.py", "train_ppo_transport.py"]
    for name in scripts:
        text = (EXAMPLES / name).read_text()
        for variable in SHORT:
            if variable in text.split('"""', 2)[2]:  # used by the code: named in the docstring
                assert variable in text.split('"""', 2)[1], (name, variable)


def test_run_baseline(tmp_path):
    out = _run("run_baseline.py", cwd=tmp_path).splitlines()
    assert out[0].startswith("transport_v0, slippery: return ") and "over 20 steps" in out[0]
    assert [line.split(":")[0] for line in out[1:]] == ["s000_ex2_pentagon on kinematic",
                                                       "s000_ex2_pentagon on mujoco"]
    assert all("20 s simulated" in line for line in out[1:])


def test_evaluate_own_policy(tmp_path):
    video = tmp_path / "own.mp4"
    out = _run("evaluate_own_policy.py", str(video), cwd=tmp_path)
    assert "ends ['max_steps', 'max_steps']" in out and f"wrote {video}: 20 steps" in out
    import imageio.v2 as imageio

    assert imageio.get_reader(video).count_frames() >= 20


def test_add_controller(tmp_path):
    out = _run("add_controller.py", cwd=tmp_path).splitlines()
    assert len(out) == 2
    for line, backend in zip(out, ("kinematic", "mujoco")):
        assert line.startswith(f"example_go_to_reference on {backend}: RMS error ")
        assert 0.0 <= float(line.split("RMS error ")[1].split(" m")[0]) < 0.5


@pytest.mark.slow
def test_train_ppo_transport(tmp_path):
    out = _run("train_ppo_transport.py", str(tmp_path / "ppo"), cwd=tmp_path)
    assert "trained 1000 timesteps" in out
    assert (tmp_path / "ppo" / "policy.json").is_file()
    assert (tmp_path / "ppo" / "learning_curve.csv").is_file()


@pytest.mark.slow
def test_compare_two_policies(tmp_path):
    out = _run("compare_two_policies.py", str(tmp_path / "cmp"), cwd=tmp_path)
    assert (tmp_path / "cmp" / "report.md").is_file() and "report: " in out
    rows = (tmp_path / "cmp" / "episodes.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 2 * 2  # two policies x two cells x two episodes
