#!/usr/bin/env python3
"""Run a scenario with its baseline controller: the same as ``formation-mj run``.

    python baselines/run_controller.py envs/s000_ex1_ellipse.toml [--backend mujoco] [--out DIR] [--video]
"""

import sys
from pathlib import Path

import _needs_venv  # noqa: F401  (first: one line, not a traceback, under a Python without the package)

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout too

from formation_mj.cli import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main(["run", *sys.argv[1:]]))
