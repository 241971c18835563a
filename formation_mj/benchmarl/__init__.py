"""The formation tasks in BenchMARL (TorchRL): MAPPO, IPPO and the rest of its algorithms on
this project's batched envs, with marl-eval output.

- `formation_mj.benchmarl.env`: `FormationTorchEnv`, a task's vector env (B copies, C physics
  threads) as a batched TorchRL `EnvBase` with one agent group ``"agents"`` and a global
  ``state``;
- `formation_mj.benchmarl.task`: the BenchMARL task family `FormationTask` (``TRANSPORT``,
  ``FOLLOW``; configs in ``conf/<task>.yaml``);
- `formation_mj.benchmarl.train`: BenchMARL `Experiment` runs into a run folder
  (``formation-mj train transport --library benchmarl --algorithm mappo``).

Needs the ``benchmarl`` extra (``pip install 'formation-mj[benchmarl]'``: benchmarl, torchrl,
tensordict); the rest of the package never imports this room, so it works without it.
"""

from formation_mj.benchmarl.env import GROUP, FormationTorchEnv
from formation_mj.benchmarl.task import FormationTask, FormationTaskClass

__all__ = ["GROUP", "FormationTask", "FormationTaskClass", "FormationTorchEnv"]
