"""formation_mj — a MuJoCo testbed for formation control of differential-drive robots.

TurtleBot3-class robots with DC motors, castor friction and a box payload. The package
reads as rooms, imports pointing down this list only:

- `formation_mj.cli` — the ``formation-mj`` command line;
- `formation_mj.studies` — the comparison, tuning, the gap table, side-by-side videos;
- `formation_mj.rl` — policies, evaluation, the SB3 VecEnv adapter, PPO training;
- `formation_mj.envs` — the env core and its tasks: Gymnasium ``formation_mj/Tracking-v0``,
  PettingZoo ``transport_v0`` and ``follow_v0``, condition presets;
- `formation_mj.pipeline` — scenario files, the run loop, recorder, metrics, plots, outputs;
- `formation_mj.control` — the papers' controllers, formation, references, leaders,
  feasibility, what robots sense;
- `formation_mj.media` — videos and the text on their frames;
- `formation_mj.physics` — world description, the MuJoCo and kinematic backends behind one
  interface, scene composition, ray casting, frames, plausibility monitor;
- `formation_mj.processes`, `formation_mj.maths`, `formation_mj.validation`,
  `formation_mj.errors`, `formation_mj.resources` — helpers at the bottom.

Importing the package registers the environment ids (``gymnasium.make(
"formation_mj/Tracking-v0")``, ``pettingzoo.make("parallel", "formation_mj/Transport-v0")``)
and stays light: MuJoCo is only imported by the modules that need it. It then imports the
modules named in ``FORMATION_MJ_PLUGINS`` (comma-separated, e.g. ``my_lab.robots,my_lab.laws``):
a user's own controllers and robots (`formation_mj.control.controllers.register_controller`,
`formation_mj.physics.robots.register_robot`) register there, so that the command line and
the worker processes of a study — which import the package afresh — know them too.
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

__all__ = ["PLUGINS_VARIABLE", "__version__"]

PLUGINS_VARIABLE = "FORMATION_MJ_PLUGINS"


def _import_plugins() -> None:
    """Import every module ``FORMATION_MJ_PLUGINS`` names; one that cannot be imported is an
    ``ImportError`` that names the variable and the module."""
    import importlib

    for name in filter(None, (n.strip() for n in os.environ.get(PLUGINS_VARIABLE, "").split(","))):
        try:
            importlib.import_module(name)
        except ImportError as err:
            raise ImportError(f"{PLUGINS_VARIABLE}: cannot import {name!r}: {err}") from err


_import_plugins()
