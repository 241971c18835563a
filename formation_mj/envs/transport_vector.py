"""``transport_v0.vector_env``: B copies of the transport task stepped together.

`TransportVectorEnv` (defined in `formation_mj.envs.transport_v0`, beside the parallel env
it copies) takes the keywords of `formation_mj.envs.transport_v0.parallel_env` plus
``num_envs`` and ``threads``, and returns arrays shaped ``[B, N, …]``: the env core
(`formation_mj.envs.core.TaskVectorEnv`) at B copies of `TransportTask`, so copy b equals
``parallel_env(**kwargs)`` reset with seed ``seed + b`` bit for bit, auto-resets included.
This module keeps the name importable from where it has always been.
"""

from __future__ import annotations

from formation_mj.envs.transport_task import TransportTask
from formation_mj.envs.transport_v0 import TransportVectorEnv

__all__ = ["TransportTask", "TransportVectorEnv"]
