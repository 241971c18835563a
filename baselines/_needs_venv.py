"""Imported first by every script in this folder: under a Python that lacks the project's
dependencies (the system's, say, not ``.venv/bin/python``), the script stops with one line
naming the Python to use instead of a traceback."""

import sys
from pathlib import Path

try:
    import mujoco  # noqa: F401  (what the package needs: a Python without them is not the venv's)
    import numpy  # noqa: F401
except ModuleNotFoundError as err:
    script = Path(sys.argv[0]).name
    raise SystemExit(f"{script}: {err.name} is not installed for {sys.executable}; run it with the project's "
                     f"venv: .venv/bin/python baselines/{script} (make .venv makes it)") from err
