"""A comparison's episodes in the marl-eval layout (``marl_eval.json``), for performance
profiles and probabilities of improvement drawn with marl-eval or BenchMARL's
``eval_results``.

The layout is the one BenchMARL's ``create_json`` writes (marl-eval's "usage" convention)::

    {"formation_mj": {TASK: {POLICY: {"seed_S": {
        "absolute_metrics": {METRIC: [one value per episode], ...},
        "step_0": {"step_count": 0, METRIC: [one value per episode], ...}}}}}}

- TASK is a grid cell: the comparison's task and the cell's values, e.g.
  ``transport[floor_friction=0.1,voltage_scale=0.35]`` (marl-eval aggregates over tasks);
- POLICY is the report's row label, S the training seed (0 for an analytical policy, which
  has none);
- the metrics are those every episode has, failed ones included (`METRICS`): ``return``,
  ``success`` (1/0: a failed episode counts as a failure here), ``energy`` [J],
  ``saturated_fraction``, ``control_effort``, ``collisions``. Place errors are left out: an
  episode that ended early has none, and marl-eval needs one value per episode in every
  metric;
- there is one evaluation step (``step_0``, ``step_count`` 0): the policies are evaluated
  after training, not along it; ``absolute_metrics`` holds the same values, as marl-eval's
  aggregate plots read them from there.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

ENVIRONMENT = "formation_mj"
METRICS = ("return", "success", "energy", "saturated_fraction", "control_effort", "collisions")


def task_name(task: str, fields: Sequence[str], row: Mapping[str, Any]) -> str:
    """The marl-eval task of ``row``'s cell: ``task[field=value,...]``."""
    values = ",".join(f"{f}={_value(row[f])}" for f in fields)
    return f"{task}[{values}]" if values else task


def _value(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return ":".join(_value(x) for x in v)
    return f"{v:g}" if isinstance(v, float) else str(v)


def marl_eval_dict(task: str, fields: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """The layout of the module docstring from a comparison's episode rows (in their order:
    episode k of a list is the k-th row of that policy, seed and cell)."""
    out: dict[str, Any] = {}
    for row in rows:
        seed = row["train_seed"] if row["train_seed"] is not None else 0
        run = (out.setdefault(task_name(task, fields, row), {})
               .setdefault(row["policy"], {})
               .setdefault(f"seed_{seed}", {"absolute_metrics": {m: [] for m in METRICS},
                                            "step_0": {"step_count": 0, **{m: [] for m in METRICS}}}))
        for metric in METRICS:
            value = float(row[metric])
            run["absolute_metrics"][metric].append(value)
            run["step_0"][metric].append(value)
    return {ENVIRONMENT: out}


def marl_eval_json(task: str, fields: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> str:
    """`marl_eval_dict` as JSON text (strict: a NaN or infinite value raises ``ValueError``)."""
    return json.dumps(marl_eval_dict(task, fields, rows), indent=1, allow_nan=False) + "\n"
