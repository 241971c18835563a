"""What a comparison writes (`formation_mj.rl.compare`): the tidy tables, the report, the heatmaps.

- ``episodes.csv``: one row per policy × cell × episode (`formation_mj.rl.compare.ROW_TAIL`
  metrics, one column per grid axis named by its field);
- ``cells.csv``: one row per policy × cell × metric: n, mean and its 95 % interval
  (bootstrap; Wilson for 0/1 outcomes), the paired difference policy − baseline and its
  interval;
- ``report.md``: per metric a table, the first grid axis down and the second across (further
  axes: one table per combination of their values); each entry lists every policy's mean and
  interval, and the best policy is marked **bold ✓** when it is better than every other one
  beyond chance: for a 0/1 outcome its Wilson interval does not overlap theirs, otherwise the
  interval of its paired difference to each of them excludes 0;
- ``heatmaps/``: per policy other than the baseline and per headline metric, the paired
  difference policy − baseline over the first two axes (``*``: interval excludes 0), and per
  policy its success rate.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from formation_mj.rl import stats


@dataclass(frozen=True)
class Metric:
    """A per-episode metric: its column, unit, whether lower is better (None: neither),
    and whether it is a 0/1 outcome (then rates with Wilson intervals)."""

    name: str
    unit: str
    lower_is_better: bool | None
    binary: bool = False
    description: str = ""


METRICS: tuple[Metric, ...] = (
    Metric("rms_error", "m", True, description="RMS place error, last half"),
    Metric("max_error", "m", True, description="max place error, last half"),
    Metric("time_to_5cm", "s", True, description="time to come within 5 cm for good "
                                                 "(never: the episode's duration)"),
    Metric("success", "", False, True, "ran to the end (the box not dropped), no collision, no "
                                       "divergence"),
    Metric("payload_dropped", "", True, True, "box dropped"),
    Metric("drop_time", "s", None, description="time of the drop (dropped episodes only)"),
    Metric("collisions", "", True, True, "episode ended on a collision"),
    Metric("saturated_fraction", "", True, description="fraction of saturated motor steps"),
    Metric("control_effort", "", True, description="mean squared normalized action"),
    Metric("energy", "J", True, description="electrical energy ∫ V·I dt, all motors"),
    Metric("max_tilt", "rad", True, description="max box tilt"),
    Metric("return", "", False, description="team reward summed over the episode"),
)
def metric_values(rows: Sequence[Mapping[str, Any]], metric: str) -> list:
    if metric == "time_to_5cm":  # never: censored at the episode's duration
        return [r["duration"] if r["time_to_5cm"] is None else r["time_to_5cm"] for r in rows]
    return [r[metric] for r in rows]


def atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def rows_csv(columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> str:
    """CSV text of ``rows`` (None -> empty, floats by repr: exact)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow(["" if row.get(c) is None else
                         repr(row[c]) if isinstance(row[c], float) else row[c] for c in columns])
    return buffer.getvalue()


HEATMAP_METRICS = ("rms_error", "return", "energy", "saturated_fraction")
HEATMAP_DIR = "heatmaps"


def _fmt(value) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.3g}"


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", str(text)).strip("_") or "x"


def write_all(comparison, rows: Sequence[Mapping[str, Any]],
              cells: Sequence[Mapping[str, Any]]) -> list[Path]:
    """Write every output into ``comparison.out``; returns the paths written."""
    out = comparison.out
    episodes_path = out / "episodes.csv"
    atomic_write(episodes_path, rows_csv(comparison.row_columns, rows))
    cells_path = out / "cells.csv"
    cell_columns = (("policy", "cell") + comparison.grid.fields +
                    ("metric", "n", "mean", "ci_low", "ci_high", "baseline", "diff_n",
                     "diff_mean", "diff_low", "diff_high"))
    atomic_write(cells_path, rows_csv(cell_columns, cells))
    report_path = out / "report.md"
    atomic_write(report_path, report_markdown(comparison, rows, cells))
    return [episodes_path, cells_path, report_path] + write_heatmaps(comparison, cells)


# --- winners -------------------------------------------------------------------------------
def _index(cells: Sequence[Mapping[str, Any]]) -> dict[tuple[str, int, str], Mapping[str, Any]]:
    return {(c["policy"], c["cell"], c["metric"]): c for c in cells}


def winner(comparison, metric, cell_index: int, rows_by: Mapping, index: Mapping) -> tuple[str | None, bool]:
    """(best policy by mean, whether it beats every other one beyond chance) in one cell."""
    if metric.lower_is_better is None or len(comparison.policies) < 2:
        return None, False
    entries = [(p.label, index[(p.label, cell_index, metric.name)]) for p in comparison.policies]
    entries = [(label, e) for label, e in entries if e["n"] and math.isfinite(e["mean"])]
    if len(entries) < 2:
        return None, False
    sign = 1.0 if metric.lower_is_better else -1.0
    best_label, best = min(entries, key=lambda item: sign * item[1]["mean"])
    if sum(1 for _, e in entries if e["mean"] == best["mean"]) > 1:
        return None, False
    clear = True
    for label, other in entries:
        if label == best_label:
            continue
        if metric.binary:
            clear &= (best["ci_low"] > other["ci_high"]) if sign < 0 else (best["ci_high"] < other["ci_low"])
        else:
            a = metric_values(rows_by[(best_label, cell_index)], metric.name)
            b = metric_values(rows_by[(label, cell_index)], metric.name)
            diff = stats.paired_difference(a, b, resamples=comparison.resamples, seed=comparison.seed)
            clear &= diff.excludes(0.0)
    return best_label, bool(clear)


# --- report.md -----------------------------------------------------------------------------
def _value_text(value) -> str:
    if isinstance(value, tuple):
        return ":".join(f"{v:g}" for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def _cell_text(comparison, metric, ci: int, rows_by, index) -> str:
    best, clear = winner(comparison, metric, ci, rows_by, index)
    parts = []
    for ref in comparison.policies:
        entry = index[(ref.label, ci, metric.name)]
        figure = f"{_fmt(entry['mean'])} [{_fmt(entry['ci_low'])}, {_fmt(entry['ci_high'])}]"
        if entry["n"] != comparison.episodes:
            figure += f" (n={entry['n']})"
        if ref.label == best and clear:
            parts.append(f"**{ref.label} {figure} ✓**")
        else:
            parts.append(f"{ref.label} {figure}")
    return "<br>".join(parts)


def report_markdown(comparison, rows: Sequence[Mapping[str, Any]],
                    cells: Sequence[Mapping[str, Any]]) -> str:
    """The report's text (module docstring)."""
    index = _index(cells)
    rows_by: dict[tuple[str, int], list] = {}
    for row in rows:
        rows_by.setdefault((row["policy"], row["cell"]), []).append(row)
    for key in rows_by:
        rows_by[key].sort(key=lambda r: r["episode"])
    grid = comparison.grid
    cell_list = comparison.cells
    cell_of = {tuple(_value_text(c[f]) for f in grid.fields): i for i, c in enumerate(cell_list)}
    down_field, down_values = grid.axes[0]
    across = grid.axes[1] if len(grid.axes) > 1 else None
    rest = grid.axes[2:]
    lines = [f"# Comparison on {comparison.task}", "",
             f"Policies: {', '.join(f'`{p.label}`' for p in comparison.policies)}; baseline for "
             f"differences: `{comparison.baseline}`. {comparison.episodes} episodes per cell, "
             f"episode j seeded {comparison.seed} + j in every cell and for every policy "
             f"(paired); max_steps = {comparison.max_steps}; env keywords "
             f"`{comparison.env_kwargs}`.", "",
             "Each entry: mean [95 % interval] per policy (bootstrap of the mean, "
             f"{comparison.resamples} resamples; 0/1 outcomes: rate and Wilson interval). "
             "**bold ✓**: the best policy, better than every other beyond chance (paired "
             "difference interval excludes 0; for rates, non-overlapping Wilson intervals).", ""]
    if comparison.episodes < 5:
        lines += [f"Caution: with {comparison.episodes} episodes per cell the bootstrap intervals "
                  "are far too narrow (with 2, any two differences of one sign exclude 0); "
                  "read the marks as indicative only.", ""]
    for metric in METRICS:
        if all(entry["n"] == 0 for (_, _, name), entry in index.items() if name == metric.name):
            continue  # a metric this task does not have (no payload: drops, tilt)
        unit = f" [{metric.unit}]" if metric.unit else ""
        better = {True: "lower is better", False: "higher is better", None: ""}[metric.lower_is_better]
        lines += [f"## {metric.name}{unit}", "", f"{metric.description}" +
                  (f" ({better})." if better else "."), ""]
        for extra in itertools.product(*(v for _, v in rest)):
            if rest:
                lines += ["### " + ", ".join(f"{f} = {_value_text(v)}" for (f, _), v in zip(rest, extra)), ""]
            columns = across[1] if across else ("",)
            head = f"{down_field} \\ {across[0]}" if across else down_field
            lines.append(f"| {head} | " + " | ".join(
                f"{across[0]} = {_value_text(c)}" if across else "all" for c in columns) + " |")
            lines.append("| --- |" + " --- |" * len(columns))
            for d in down_values:
                entries = []
                for c in columns:
                    key = (_value_text(d),) + ((_value_text(c),) if across else ()) + \
                          tuple(_value_text(v) for v in extra)
                    entries.append(_cell_text(comparison, metric, cell_of[key], rows_by, index))
                lines.append(f"| {_value_text(d)} | " + " | ".join(entries) + " |")
            lines.append("")
    return "\n".join(lines)


# --- heatmaps ------------------------------------------------------------------------------
def _matrix(comparison, cells_index, label: str, metric: str, key: str, extra) -> tuple[np.ndarray, np.ndarray]:
    grid = comparison.grid
    down = grid.axes[0][1]
    across = grid.axes[1][1] if len(grid.axes) > 1 else (None,)
    cell_of = {tuple(_value_text(c[f]) for f in grid.fields): i for i, c in enumerate(comparison.cells)}
    values = np.full((len(down), len(across)), np.nan)
    marked = np.zeros_like(values, dtype=bool)
    for i, d in enumerate(down):
        for j, c in enumerate(across):
            k = (_value_text(d),) + ((_value_text(c),) if c is not None else ()) + \
                tuple(_value_text(v) for v in extra)
            entry = cells_index[(label, cell_of[k], metric)]
            if key == "diff":
                if entry["diff_mean"] is not None and entry["diff_n"]:
                    values[i, j] = entry["diff_mean"]
                    marked[i, j] = entry["diff_low"] > 0 or entry["diff_high"] < 0
            else:
                values[i, j] = entry["mean"]
    return values, marked


def _draw(path: Path, values: np.ndarray, marked: np.ndarray, comparison, title: str,
          label: str, diverging: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = comparison.grid
    down_field, down = grid.axes[0]
    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * values.shape[1], 1.4 + 0.8 * values.shape[0]))
    finite = values[np.isfinite(values)]
    if diverging:
        limit = float(np.max(np.abs(finite))) if finite.size else 1.0
        limit = limit or 1.0
        image = ax.imshow(values, cmap="RdBu_r", vmin=-limit, vmax=limit, aspect="auto")
    else:
        image = ax.imshow(values, cmap="viridis", vmin=0.0, vmax=1.0, aspect="auto")
    fig.colorbar(image, ax=ax, label=label)
    for (i, j), v in np.ndenumerate(values):
        text = _fmt(float(v)) + ("*" if marked[i, j] else "")
        ax.text(j, i, text, ha="center", va="center", fontsize=8,
                color="black" if diverging or (math.isfinite(v) and v > 0.5) else "white")
    ax.set_yticks(range(len(down)), [_value_text(v) for v in down])
    ax.set_ylabel(down_field)
    if len(grid.axes) > 1:
        across_field, across = grid.axes[1]
        ax.set_xticks(range(len(across)), [_value_text(v) for v in across])
        ax.set_xlabel(across_field)
    else:
        ax.set_xticks([])
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_heatmaps(comparison, cells: Sequence[Mapping[str, Any]]) -> list[Path]:
    """PNG heatmaps into ``DIR/heatmaps/`` (module docstring); returns their paths."""
    folder = comparison.out / HEATMAP_DIR
    folder.mkdir(exist_ok=True)
    index = _index(cells)
    metrics = {m.name: m for m in METRICS}
    rest = comparison.grid.axes[2:]
    written = []
    for extra in itertools.product(*(v for _, v in rest)):
        suffix = "".join(f"_{_safe(f)}={_safe(_value_text(v))}" for (f, _), v in zip(rest, extra))
        where = (", " + ", ".join(f"{f} = {_value_text(v)}" for (f, _), v in zip(rest, extra))) if rest else ""
        for ref in comparison.policies:
            values, marked = _matrix(comparison, index, ref.label, "success", "mean", extra)
            path = folder / f"success_{_safe(ref.label)}{suffix}.png"
            _draw(path, values, marked, comparison, f"success rate of {ref.label}{where}",
                  "success rate", diverging=False)
            written.append(path)
            if ref.label == comparison.baseline:
                continue
            for name in HEATMAP_METRICS:
                metric = metrics[name]
                values, marked = _matrix(comparison, index, ref.label, name, "diff", extra)
                better = "lower is better" if metric.lower_is_better else "higher is better"
                unit = f" [{metric.unit}]" if metric.unit else ""
                path = folder / f"diff_{name}_{_safe(ref.label)}{suffix}.png"
                _draw(path, values, marked, comparison,
                      f"{name}: {ref.label} − {comparison.baseline}{where}\n(* interval excludes 0; "
                      f"{better})", f"paired difference{unit}", diverging=True)
                written.append(path)
    return written
