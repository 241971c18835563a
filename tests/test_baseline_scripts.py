"""The scripts in ``baselines/`` under a Python that lacks the project's dependencies (the
README shows them as ``python baselines/…``; the system's Python has no MuJoCo): one line
naming the venv's Python, exit status 1, no traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BASELINES = Path(__file__).resolve().parent.parent / "baselines"
SCRIPTS = sorted(p.name for p in BASELINES.glob("*.py") if not p.name.startswith("_"))
# runs the script as `python baselines/NAME --help` would, with mujoco made unimportable
WITHOUT_MUJOCO = """
import runpy, sys
class NoMujoco:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "mujoco":
            raise ModuleNotFoundError("No module named 'mujoco'", name="mujoco")
sys.meta_path.insert(0, NoMujoco())
script = sys.argv[1]
sys.argv = [script, "--help"]
sys.path.insert(0, str(__import__("pathlib").Path(script).parent))
runpy.run_path(script, run_name="__main__")
"""


def test_every_script_is_covered():
    assert {"compare_tables.py", "run_controller.py", "s004_figures.py", "train_ppo.py",
            "train_shipped_policies.py"} <= set(SCRIPTS)


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_python_without_the_package_gets_one_line_naming_the_venv(script):
    proc = subprocess.run([sys.executable, "-c", WITHOUT_MUJOCO, str(BASELINES / script)],
                          capture_output=True, text=True, timeout=120, cwd=BASELINES.parent)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.strip() == (f"{script}: mujoco is not installed for {sys.executable}; run it with "
                                   f"the project's venv: .venv/bin/python baselines/{script} "
                                   f"(make .venv makes it)")
