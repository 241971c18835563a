"""formation_mj — a MuJoCo testbed for formation control of differential-drive robots.

TurtleBot3-class robots with DC motors, castor friction and a box payload. The package
reads as rooms, imports pointing down this list only:

- `formation_mj.cli` — the ``formation-mj`` command line;
- `formation_mj.rl` — policies, evaluation, the SB3 VecEnv adapter, PPO training;
- `formation_mj.envs` — Gymnasium ``formation_mj/Tracking-v0`` and PettingZoo
  ``transport_v0``, condition presets;
- `formation_mj.pipeline` — scenario files, the run loop, recorder, metrics, plots, outputs;
- `formation_mj.control` — the papers' controllers, formation, references, leaders,
  feasibility, what robots sense;
- `formation_mj.physics` — world description, the MuJoCo and kinematic backends behind one
  interface, scene composition, ray casting, rendering, plausibility monitor;
- `formation_mj.maths`, `formation_mj.validation`, `formation_mj.errors`,
  `formation_mj.resources` — pure helpers at the bottom.

Importing the package registers the environment ids (``gymnasium.make(
"formation_mj/Tracking-v0")``, ``pettingzoo.make("parallel", "formation_mj/Transport-v0")``)
and stays light: MuJoCo is only imported by the modules that need it.
"""

import importlib.metadata
import os

# Off-screen rendering by default on machines without a display (MuJoCo reads MUJOCO_GL when
# it is first imported, so this must happen before any module imports mujoco).
if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("MUJOCO_GL", "egl")

try:  # one version, pyproject.toml's, as the installed metadata gives it
    __version__ = importlib.metadata.version("formation-mj")
except importlib.metadata.PackageNotFoundError:  # a source tree on sys.path, never installed
    __version__ = "0+unknown"

import formation_mj.envs  # noqa: E402,F401 — registers the env ids (after MUJOCO_GL is set)

__all__ = ["__version__"]
