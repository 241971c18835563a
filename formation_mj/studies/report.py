"""What a comparison writes (`formation_mj.studies.compare`): the tables, the report, the figures.

- ``episodes.csv``: one row per policy × training seed × cell × episode
  (`formation_mj.studies.compare.ROW_TAIL` metrics, one column per grid axis named by its field,
  ``train_seed`` and ``observe``);
- ``cells.csv``: one row per policy × cell × metric: ``n`` (episodes used), ``seeds``, mean
  and its 95 % interval, the lowest and highest per-seed mean of a family, and ``best`` (1
  where the report marks that policy best on that metric in that cell) —
  `formation_mj.studies.verdicts`;
- ``comparisons.csv``: one row per cell × metric × compared pair (learned vs analytical,
  learned vs learned): the paired difference, its interval, p, Holm-adjusted p and the
  verdict for the first policy (``better``, ``worse``, ``same``; ``withheld`` /
  ``worse_withheld``: it / the other was better but fails more often, so not marked);
- ``marl_eval.json``: the episodes in marl-eval's layout (`formation_mj.studies.marl_eval`);
- ``report.md``: who was compared and what each saw, what was held fixed, how to read it,
  the verdicts in brief, a table per metric (the first grid axis down, the second across;
  further axes: one table per combination), the end reasons, the learning curves;
- ``heatmaps/``: per metric, every policy's value over the first two axes with n and the
  interval (``abs_<metric>.png``), and the paired difference of every policy to the
  baseline (``diff_<metric>_<policy>.png``, ``*``: interval excludes 0);
- ``pareto.png``: error against energy, one panel per value of the first axis;
- ``learning_curves.png``: mean return and its spread over training seeds, for learned
  policies whose training records are beside their models.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import re
import shutil
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from formation_mj.pipeline.output import written_aside
from formation_mj.studies.marl_eval import marl_eval_json
from formation_mj.studies.verdicts import METRIC_BY_NAME, METRICS

HEATMAP_DIR = "heatmaps"
HEATMAP_METRICS = ("success", "rms_error", "energy", "saturated_fraction")
DIFF_METRICS = ("rms_error", "energy", "saturated_fraction")
HEADLINE_METRICS = ("success", "rms_error", "energy", "saturated_fraction")
SMALL_N = 5  # fewer episodes than this behind a mean: the report cautions
MARKS = {"better": "✓", "worse": "✗", "withheld": "(✓)"}


def atomic_write(path: Path, text: str) -> None:
    """``text`` into ``path`` all at once (a temporary file renamed over it; removed again if
    the rename fails, so nothing half-written is left)."""
    with written_aside(path) as partial:
        partial.write_text(text)


def rows_csv(columns: Sequence[str], rows) -> str:
    """CSV text of ``rows`` (None and NaN -> empty, floats by repr: exact)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        out = []
        for c in columns:
            v = row.get(c)
            if v is None or (isinstance(v, float) and not math.isfinite(v)):
                out.append("")
            else:
                out.append(repr(v) if isinstance(v, float) else v)
        writer.writerow(out)
    return buffer.getvalue()


def _fmt(value, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.{digits}g}"


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", str(text)).strip("_") or "x"


def _value_text(value) -> str:
    if isinstance(value, tuple):
        return ":".join(f"{v:g}" for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


# --- contestants ----------------------------------------------------------------------------
def tags(comparison) -> dict[str, str]:
    """Short names for the table: A1, A2 … analytical, L1, L2 … learned, in order."""
    out: dict[str, str] = {}
    counts: Counter[str] = Counter()
    for label in comparison.labels:
        kind = "L" if comparison.learned[label] else "A"
        counts[kind] += 1
        out[label] = f"{kind}{counts[kind]}"
    return out


def _run_records(model_path: str) -> dict[str, Any]:
    """What the run folder of a model says about its training (manifest.json,
    train_config.json, learning_curve.csv), as far as it is there and readable."""
    folder = Path(model_path).parent
    out: dict[str, Any] = {}
    for name in ("manifest.json", "train_config.json"):
        try:
            value = json.loads((folder / name).read_text())
            if isinstance(value, dict):
                out[name] = value
        except (OSError, ValueError):
            pass
    try:
        with (folder / "learning_curve.csv").open() as f:
            out["curve"] = [(float(r["timesteps"]), float(r["mean_return"])) for r in csv.DictReader(f)]
    except (OSError, ValueError, KeyError):
        pass
    return out


def describe(comparison) -> list[dict[str, Any]]:
    """One record per report row: tag, label, kind, what it is, parameters or training,
    what it observes, the paper's guarantee or the physics it was trained on."""
    from formation_mj.studies.contestants import OBSERVE_NOTES, group, params_json

    env_step = comparison.physics_timestep()
    names = tags(comparison)
    out = []
    for label, members in group(comparison.policies).items():
        ref = members[0]
        record: dict[str, Any] = {"tag": names[label], "label": label, "observe": ref.observe}
        if ref.kind == "controller":
            full, guarantee = comparison.controller_facts(ref)
            origin = (f"the shipped tuned set `{ref.param_set}`" if ref.param_set else
                      "the paper's set" + (" with overrides" if ref.params else ""))
            record.update(kind="analytical", what=f"`{ref.target}`, {origin}",
                          setup=params_json(full),
                          guarantee=guarantee.replace("leaves the paper's guarantee",
                                                      "**leaves the paper's guarantee**"))
        else:
            records = [_run_records(m.target) for m in members]
            steps = [r.get("train_config.json", {}).get("total_timesteps") for r in records]
            walls = [r.get("manifest.json", {}).get("wall_time_s") for r in records]
            seeds = [m.train_seed for m in members]
            train = (f"{len(members)} seed{'s' if len(members) > 1 else ''} "
                     f"({', '.join(str(s) for s in seeds)})")
            if all(isinstance(s, (int, float)) for s in steps):
                train += f", {_fmt(steps[0] / 1e6, 3)} M timesteps each"
            if all(isinstance(w, (int, float)) for w in walls):
                train += f", {sum(walls) / 60:.0f} min of training in all"
            trained = {m.physics_timestep for m in members}
            physics = ", ".join("unknown" if t is None else f"{t * 1000:g} ms" for t in sorted(
                trained, key=lambda t: -1 if t is None else t))
            note = f"trained on {physics} physics, evaluated on {env_step * 1000:g} ms"
            if any(t is not None and not math.isclose(t, env_step) for t in trained):
                note += " — **other physics than it was trained on**"
            folder = Path(ref.target).parent
            record.update(kind="learned", what=f"PPO, the family `{folder.parent.name}/seed_*`"
                          if len(members) > 1 else f"PPO `{folder.name}`",
                          setup=train, guarantee=note, curves=[r.get("curve") for r in records])
        sees = ("`env.state()`: every robot's true pose and velocity (noise-free)" if ref.observe == "truth"
                else "its own observations (with the env's noise, delay and loss)")
        if ref.kind == "controller" and ref.observe == "observations":
            sees += "; " + OBSERVE_NOTES[comparison.task]
        record["sees"] = sees
        out.append(record)
    return out


# --- the report -----------------------------------------------------------------------------
def _index(cells: Sequence[Mapping[str, Any]]) -> dict[tuple[str, int, str], Mapping[str, Any]]:
    return {(c["policy"], c["cell"], c["metric"]): c for c in cells}


def _pair_index(pairs: Sequence[Mapping[str, Any]]) -> dict[tuple[int, str], list[Mapping[str, Any]]]:
    out: dict[tuple[int, str], list] = {}
    for p in pairs:
        out.setdefault((p["cell"], p["metric"]), []).append(p)
    return out


# a verdict seen from the pair's second policy
FLIPPED = {"better": "worse", "worse": "better", "withheld": "worse_withheld", "worse_withheld": "withheld",
           "same": "same"}


def cell_marks(label: str, judged: Sequence[Mapping[str, Any]], names: Mapping[str, str]) -> str:
    """The marks of ``label`` in one cell: ✓X better than X, ✗X worse, (✓X) better but
    withheld (it fails more than X)."""
    out = []
    for p in judged:
        if p["policy"] == label:
            verdict, other = p["verdict"], p["other"]
        elif p["other"] == label:
            verdict, other = FLIPPED[p["verdict"]], p["policy"]
        else:
            continue
        if verdict in MARKS:
            out.append(MARKS[verdict] + names[other])
    return " ".join(out)


def _entry(comparison, metric, ci: int, index, pair_index, names) -> str:
    parts = []
    for label in comparison.labels:
        entry = index[(label, ci, metric.name)]
        n = entry["n"]
        if metric.binary:
            figure = f"{_fmt(entry['mean'], 2)} [{_fmt(entry['ci_low'], 2)}, {_fmt(entry['ci_high'], 2)}]"
        else:
            figure = f"{_fmt(entry['mean'])} [{_fmt(entry['ci_low'])}, {_fmt(entry['ci_high'])}]"
        figure += f" n={n}" + (f"/{entry['seeds']}s" if entry["seeds"] > 1 else "")
        if entry["seed_mean_min"] is not None:
            figure += f" (seeds {_fmt(entry['seed_mean_min'])}–{_fmt(entry['seed_mean_max'])})"
        if 0 < n < SMALL_N and not metric.binary:
            figure += " ⚠"
        marks = cell_marks(label, pair_index.get((ci, metric.name), []), names)
        text = f"{names[label]} {figure}" + (f" {marks}" if marks else "")
        parts.append(f"**{text}**" if entry["best"] else text)
    return "<br>".join(parts)


def _tables(comparison, metric, index, pair_index, names) -> list[str]:
    grid = comparison.grid
    cell_of = {tuple(_value_text(c[f]) for f in grid.fields): i for i, c in enumerate(comparison.cells)}
    down_field, down_values = grid.axes[0]
    across = grid.axes[1] if len(grid.axes) > 1 else None
    rest = grid.axes[2:]
    lines = []
    for extra in itertools.product(*(v for _, v in rest)):
        if rest:
            lines += ["#### " + ", ".join(f"{f} = {_value_text(v)}" for (f, _), v in zip(rest, extra)), ""]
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
                entries.append(_entry(comparison, metric, cell_of[key], index, pair_index, names))
            lines.append(f"| {_value_text(d)} | " + " | ".join(entries) + " |")
        lines.append("")
    return lines


def _brief(comparison, pairs, names) -> list[str]:
    """Per headline metric and compared pair: in how many cells the first is better, worse,
    withheld, or no difference shown."""
    counts: dict[tuple[str, str, str], Counter] = {}
    for p in pairs:
        if p["metric"] in HEADLINE_METRICS:
            verdict = "withheld" if p["verdict"] == "worse_withheld" else p["verdict"]
            counts.setdefault((p["metric"], p["policy"], p["other"]), Counter())[verdict] += 1
    if not counts:
        return []
    cells = len(comparison.cells)
    lines = ["## Verdicts in brief", "",
             f"Of the {cells} cells, where the first policy of each pair is better / worse beyond "
             "chance (Holm-adjusted), where the better one's mark was withheld (it fails more often), "
             "or no difference was shown:",
             "", "| metric | pair | better | worse | withheld | no difference shown |",
             "| --- | --- | --- | --- | --- | --- |"]
    for metric in HEADLINE_METRICS:
        for (name, a, b), c in counts.items():
            if name == metric:
                lines.append(f"| {metric} | {names[a]} `{a}` vs {names[b]} `{b}` | {c['better']} | "
                             f"{c['worse']} | {c['withheld']} | {c['same']} |")
    return lines + [""]


def _end_reasons(comparison, rows) -> list[str]:
    counts: dict[str, Counter] = {label: Counter() for label in comparison.labels}
    for r in rows:
        counts[r["policy"]][r["end_reason"]] += 1
    reasons = sorted({k for c in counts.values() for k in c}, key=lambda k: (k != "ran_to_end", k))
    names = tags(comparison)
    lines = ["## End reasons", "", "Episodes over the whole grid (every seed of a family):", "",
             "| policy | " + " | ".join(reasons) + " |", "| --- |" + " --- |" * len(reasons)]
    for label in comparison.labels:
        lines.append(f"| {names[label]} `{label}` | " + " | ".join(str(counts[label][k]) for k in reasons)
                     + " |")
    return lines + [""]


def _cautions(comparison, cells) -> list[str]:
    notes = []
    small = sorted({(c["policy"], c["cell"]) for c in cells
                    if c["metric"] == "rms_error" and 0 < c["n"] < SMALL_N})
    if small:
        notes.append(f"- ⚠ marks a mean from fewer than {SMALL_N} completed episodes ({len(small)} "
                     f"policy-cell pairs): its interval rests on the t approximation alone; read it as "
                     f"indicative.")
    never = sorted({c["policy"] for c in cells if c["metric"] == "rms_error" and c["n"] == 0})
    if never:
        notes.append(f"- No completed episode in some cells for: {', '.join(f'`{p}`' for p in never)} "
                     "(their error entries are –).")
    if comparison.episodes < 6:
        notes.append(f"- With {comparison.episodes} paired episodes per cell a success-rate difference "
                     "between two single policies cannot reach p < 0.05 (McNemar's exact test needs at "
                     "least 6 discordant pairs): success verdicts are not possible at this n.")
    return (["## Cautions", "", *notes, ""]) if notes else []


def report_markdown(comparison, rows: Sequence[Mapping[str, Any]], cells: Sequence[Mapping[str, Any]],
                    pairs: Sequence[Mapping[str, Any]], figures: Sequence[str] = ()) -> str:
    """The report's text (module docstring)."""
    index = _index(cells)
    pair_index = _pair_index(pairs)
    names = tags(comparison)
    contestants = describe(comparison)
    grid = comparison.grid
    lines = [f"# Comparison on {comparison.task}", "", "## Contestants", "",
             "| tag | policy | kind | what | parameters / training | sees | guarantee / physics |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for c in contestants:
        lines.append(f"| {c['tag']} | `{c['label']}` | {c['kind']} | {c['what']} | {c['setup']} | "
                     f"{c['observe']}: {c['sees']} | {c['guarantee']} |")
    effort = comparison.effort_lines()
    if effort:
        lines += ["", *effort]
    fixed = comparison.fixed_conditions()
    lines += ["", "## Set-up", "",
              f"Task `{comparison.task}`; held fixed under the grid: {fixed}. Grid: " +
              " × ".join(f"`{f}` ∈ {{{', '.join(_value_text(v) for v in values)}}}"
                         for f, values in grid.axes) +
              f" ({len(comparison.cells)} cells). {comparison.episodes} episodes per cell, episode j "
              f"seeded {comparison.seed} + j in every cell, for every policy and every seed of a family "
              f"(paired: common random numbers). Horizon: {comparison.horizon_text()}.", "",
              "## How to read it", "",
              "Each entry: per policy (tags above) the mean [95 % interval], n = episodes behind it "
              "(`/Ns`: over N training seeds, with the lowest–highest per-seed mean). Means: Student's t "
              "with Hall's skewness correction; families: a design-based t over seeds and episodes; rates: "
              "Wilson (`formation_mj.studies.stats`, coverage measured in tests/test_stats.py). Error and "
              "effort metrics are over the **completed** episodes only — a failed episode counts in the "
              "success rate, not in the errors; `time_to_5cm` counts a completed episode that never got "
              "within 5 cm as the horizon (censored).", "",
              "Marks answer *learned or analytical?*: `✓A1` after a policy: better than A1 beyond chance, "
              "`✗A1` worse — paired over the same episodes, Holm-adjusted over the comparisons the cell "
              "makes (learned vs analytical, learned vs learned), 5 %; `(✓A1)` better but withheld because "
              "its success rate is below A1's beyond chance. **Bold**: the best policy, better than every "
              "other beyond chance and failing no more often (`best` = 1 in `cells.csv`; every verdict "
              "is in `comparisons.csv`).", ""]
    versions = comparison.versions()
    if versions:
        shown = "; ".join(", ".join(f"{k} {v}" for k, v in sorted(entry.items())) for entry in versions)
        lines += [f"Software (`versions.json`"
                  f"{', every run that computed tasks here' if len(versions) > 1 else ''}): "
                  f"{shown}.", ""]
    lines += _cautions(comparison, cells)
    lines += _brief(comparison, pairs, names)
    for metric in METRICS:
        if all(entry["n"] == 0 for (_, _, name), entry in index.items() if name == metric.name):
            continue  # a metric this task does not have (no payload: drops, tilt)
        unit = f" [{metric.unit}]" if metric.unit else ""
        better = {True: "lower is better", False: "higher is better", None: ""}[metric.lower_is_better]
        lines += [f"## {metric.name}{unit}", "",
                  f"{metric.description}" + (f" ({better})." if better else "."), ""]
        lines += _tables(comparison, metric, index, pair_index, names)
    lines += _end_reasons(comparison, rows)
    if figures:
        lines += ["## Figures", ""] + [f"![{Path(f).stem}]({f})" for f in figures] + [""]
    return "\n".join(lines)


# --- figures --------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _text_color(rgba) -> str:
    r, g, b = rgba[:3]
    return "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"


def _matrix(comparison, index, label: str, metric: str, key: Callable[[str, int, str], Any], extra):
    grid = comparison.grid
    down = grid.axes[0][1]
    across = grid.axes[1][1] if len(grid.axes) > 1 else (None,)
    cell_of = {tuple(_value_text(c[f]) for f in grid.fields): i for i, c in enumerate(comparison.cells)}
    shape = (len(down), len(across))
    out = {k: np.full(shape, np.nan) for k in ("mean", "low", "high", "n")}
    for i, d in enumerate(down):
        for j, c in enumerate(across):
            k = ((_value_text(d),) + ((_value_text(c),) if c is not None else ())
                 + tuple(_value_text(v) for v in extra))
            entry = index[key(label, cell_of[k], metric)]
            for name in out:
                value = entry.get({"mean": "mean", "low": "ci_low", "high": "ci_high", "n": "n"}[name])
                out[name][i, j] = np.nan if value is None else float(value)
    return out


def _axes_labels(ax, comparison) -> None:
    grid = comparison.grid
    down_field, down = grid.axes[0]
    ax.set_yticks(range(len(down)), [_value_text(v) for v in down])
    ax.set_ylabel(down_field)
    if len(grid.axes) > 1:
        across_field, across = grid.axes[1]
        ax.set_xticks(range(len(across)), [_value_text(v) for v in across])
        ax.set_xlabel(across_field)
    else:
        ax.set_xticks([])


def _absolute_heatmap(path: Path, comparison, index, metric, extra, where: str) -> None:
    plt = _plt()
    labels = comparison.labels
    names = tags(comparison)
    data = [_matrix(comparison, index, label, metric.name, lambda a, b, c: (a, b, c), extra)
            for label in labels]
    finite = np.concatenate([d["mean"][np.isfinite(d["mean"])] for d in data])
    low, high = (0.0, 1.0) if metric.binary else ((float(finite.min()), float(finite.max()))
                                                  if finite.size else (0, 1))
    if high <= low:
        high = low + (abs(low) or 1.0) * 1e-3
    rows, cols = data[0]["mean"].shape
    fig, axes = plt.subplots(1, len(labels), figsize=(max(4.0, 0.4 + (1.45 * cols + 0.5) * len(labels)),
                                                      max(2.6, 1.3 + 0.75 * rows)),
                             squeeze=False, constrained_layout=True)
    cmap = plt.get_cmap("viridis_r" if metric.lower_is_better else "viridis")
    from matplotlib.colors import LogNorm, Normalize

    # values over more than a decade and a half: a log scale, so small ones stay apart
    norm = LogNorm(low, high) if not metric.binary and low > 0 and high / low > 30 else Normalize(low, high)
    image = None
    for ax, label, d in zip(axes[0], labels, data):
        image = ax.imshow(d["mean"], cmap=cmap, norm=norm, aspect="auto")
        for (i, j), v in np.ndenumerate(d["mean"]):
            n = d["n"][i, j]
            digits = 2 if metric.binary else 3
            text = (f"{_fmt(float(v), digits)}\n[{_fmt(float(d['low'][i, j]), 2)}, "
                    f"{_fmt(float(d['high'][i, j]), 2)}]"
                    f"\nn={0 if not np.isfinite(n) else int(n)}")
            color = _text_color(cmap(float(norm(v)))) if np.isfinite(v) else "black"
            ax.text(j, i, text, ha="center", va="center", fontsize=6.5, color=color, linespacing=1.1)
        _axes_labels(ax, comparison)
        ax.set_title(f"{names[label]} {label}", fontsize=8)
    unit = f" [{metric.unit}]" if metric.unit else ""
    fig.colorbar(image, ax=axes[0].tolist(),
                 label=f"{metric.name}{unit}" + (" (log)" if isinstance(norm, LogNorm) else ""),
                 shrink=0.9)
    fig.suptitle(f"{metric.name}{unit}{where} (mean, 95 % interval, n)", fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _diff_heatmap(path: Path, comparison, pair_lookup, label: str, metric, extra, where: str) -> None:
    """The paired difference label − baseline over the first two axes (``*``: excludes 0)."""
    plt = _plt()
    base = comparison.baseline

    def key(a, ci, m):
        return (a, ci, m)

    d = _matrix(comparison, pair_lookup, label, metric.name, key, extra)
    finite = d["mean"][np.isfinite(d["mean"])]
    limit = float(np.max(np.abs(finite))) if finite.size else 1.0
    limit = limit or 1.0
    rows, cols = d["mean"].shape
    fig, ax = plt.subplots(figsize=(max(4.2, 1.9 + 1.35 * cols), max(2.8, 1.5 + 0.75 * rows)),
                           constrained_layout=True)
    cmap = plt.get_cmap("RdBu_r" if metric.lower_is_better else "RdBu")
    image = ax.imshow(d["mean"], cmap=cmap, vmin=-limit, vmax=limit, aspect="auto")
    for (i, j), v in np.ndenumerate(d["mean"]):
        star = "*" if np.isfinite(v) and (d["low"][i, j] > 0 or d["high"][i, j] < 0) else ""
        n = d["n"][i, j]
        text = f"{_fmt(float(v))}{star}\nn={0 if not np.isfinite(n) else int(n)}"
        color = _text_color(cmap((v + limit) / (2 * limit))) if np.isfinite(v) else "black"
        ax.text(j, i, text, ha="center", va="center", fontsize=7, color=color)
    _axes_labels(ax, comparison)
    unit = f" [{metric.unit}]" if metric.unit else ""
    fig.colorbar(image, ax=ax, label=f"paired difference{unit}")
    ax.set_title(f"{metric.name}: {label} − {base}{where}\n(* interval excludes 0; blue: {label} better)",
                 fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _pareto(path: Path, comparison, index) -> bool:
    """Error against energy per value of the first axis (points: the other axes' cells)."""
    if all(index[(label, ci, "energy")]["n"] == 0
           for label in comparison.labels for ci in range(len(comparison.cells))):
        return False
    plt = _plt()
    grid = comparison.grid
    down_field, down = grid.axes[0]
    names = tags(comparison)
    fig, axes = plt.subplots(1, len(down), figsize=(3.2 * len(down), 3.2), squeeze=False,
                             constrained_layout=True, sharey=True)
    colors = plt.get_cmap("tab10")
    for k, d in enumerate(down):
        ax = axes[0][k]
        for p, label in enumerate(comparison.labels):
            xerr: list[list[float]]  # [below, above] of each point
            yerr: list[list[float]]
            xs, ys, xerr, yerr, names_at = [], [], [[], []], [[], []], []
            for ci, cell in enumerate(comparison.cells):
                if _value_text(cell[down_field]) != _value_text(d):
                    continue
                e, r = index[(label, ci, "energy")], index[(label, ci, "rms_error")]
                if not (e["n"] and r["n"]):
                    continue
                xs.append(e["mean"])
                ys.append(r["mean"])
                names_at.append(", ".join(_value_text(cell[f]) for f in grid.fields[1:]))
                for err, entry in ((xerr, e), (yerr, r)):
                    low, high = entry["ci_low"], entry["ci_high"]
                    err[0].append(max(entry["mean"] - low, 0)
                                  if low is not None and math.isfinite(low) else 0)
                    err[1].append(max(high - entry["mean"], 0)
                                  if high is not None and math.isfinite(high) else 0)
            if xs:
                ax.errorbar(xs, ys, xerr=xerr, yerr=yerr, fmt="o", ms=4, capsize=2, lw=0.8,
                            color=colors(p % 10), label=f"{names[label]} {label}")
                for x, y, text in zip(xs, ys, names_at):  # which cell of the other axes
                    if text:
                        ax.annotate(text, (x, y), xytext=(3, 3), textcoords="offset points", fontsize=5.5,
                                    color=colors(p % 10))
        positive = all(index[(label, ci, "energy")]["mean"] > 0 for label in comparison.labels
                       for ci in range(len(comparison.cells)) if index[(label, ci, "energy")]["n"])
        if positive:
            from matplotlib.ticker import FuncFormatter, LogLocator

            ax.set_xscale("log")
            plain = FuncFormatter(lambda v, _: f"{v:g}")
            ax.xaxis.set_major_formatter(plain)
            ax.xaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
            ax.xaxis.set_minor_formatter(plain)
            ax.tick_params(axis="x", which="both", labelsize=7)
        ax.set_title(f"{down_field} = {_value_text(d)}", fontsize=8)
        ax.set_xlabel("energy [J]" + (" (log)" if positive else ""))
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("RMS place error [m], completed episodes")
    axes[0][-1].legend(fontsize=6, loc="best")
    others = ", ".join(f for f in grid.fields[1:])
    fig.suptitle(f"error against energy, 95 % intervals; each point one cell"
                 f"{f' (labelled {others})' if others else ''}; "
                 "lower left is better", fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _learning_curves(path: Path, comparison) -> bool:
    curves = [(c["tag"], c["label"], [k for k in c.get("curves", []) if k]) for c in describe(comparison)
              if c["kind"] == "learned"]
    curves = [c for c in curves if c[2]]
    if not curves:
        return False
    plt = _plt()
    fig, axes = plt.subplots(1, len(curves), figsize=(3.6 * len(curves), 3.0), squeeze=False,
                             constrained_layout=True)
    for ax, (tag, label, runs) in zip(axes[0], curves):
        top = min(max(x for x, _ in run) for run in runs)
        grid = np.linspace(0.0, top, 200)

        def smooth(ys, k: int = 9):  # a running mean over k rollouts: the trend, not the noise
            ys = np.asarray(ys, dtype=float)
            if len(ys) < k:
                return ys
            kernel = np.ones(k) / k
            return np.convolve(np.pad(ys, (k // 2, k - 1 - k // 2), mode="edge"), kernel, mode="valid")

        values = np.array([np.interp(grid, [x for x, _ in run], smooth([y for _, y in run])) for run in runs])
        for run in values:
            ax.plot(grid / 1e6, run, lw=0.6, alpha=0.4, color="gray")
        ax.plot(grid / 1e6, values.mean(axis=0), lw=1.6, color="C0", label="mean over seeds")
        if len(values) > 1:
            ax.fill_between(grid / 1e6, values.min(axis=0), values.max(axis=0), alpha=0.25, color="C0",
                            label="min–max over seeds")
        ax.set_title(f"{tag} {label} ({len(runs)} seed{'s' if len(runs) > 1 else ''})", fontsize=8)
        ax.set_xlabel("timesteps [M]")
        ax.set_ylabel("episode return\n(running mean of 9 rollouts)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def write_figures(comparison, cells, pairs) -> list[Path]:
    """Every figure (module docstring) into ``comparison.out``; returns their paths."""
    out = comparison.out
    folder = out / HEATMAP_DIR
    folder.mkdir(exist_ok=True)
    index = _index(cells)
    pair_lookup = {}
    for p in pairs:  # the differences to the baseline, as if they were cell records
        if p["other"] == comparison.baseline:
            pair_lookup[(p["policy"], p["cell"], p["metric"])] = {"mean": p["diff_mean"],
                                                                  "ci_low": p["diff_low"],
                                                                  "ci_high": p["diff_high"], "n": p["n"]}
        elif p["policy"] == comparison.baseline:
            pair_lookup[(p["other"], p["cell"], p["metric"])] = {
                "mean": None if p["diff_mean"] is None else -p["diff_mean"],
                "ci_low": None if p["diff_high"] is None else -p["diff_high"],
                "ci_high": None if p["diff_low"] is None else -p["diff_low"], "n": p["n"]}
    rest = comparison.grid.axes[2:]
    written = []
    for extra in itertools.product(*(v for _, v in rest)):
        suffix = "".join(f"_{_safe(f)}={_safe(_value_text(v))}" for (f, _), v in zip(rest, extra))
        where = ((", " + ", ".join(f"{f} = {_value_text(v)}" for (f, _), v in zip(rest, extra)))
                 if rest else "")
        for name in HEATMAP_METRICS:
            metric = METRIC_BY_NAME[name]
            if all(index[(label, ci, name)]["n"] == 0 for label in comparison.labels
                   for ci in range(len(comparison.cells))):
                continue
            path = folder / f"abs_{name}{suffix}.png"
            _absolute_heatmap(path, comparison, index, metric, extra, where)
            written.append(path)
        for label in comparison.labels:
            if label == comparison.baseline:
                continue
            for name in DIFF_METRICS:
                keys = [(label, ci, name) for ci in range(len(comparison.cells))]
                if not all(k in pair_lookup for k in keys):
                    continue  # the pair is not one the cells compare
                path = folder / f"diff_{name}_{_safe(label)}{suffix}.png"
                _diff_heatmap(path, comparison, pair_lookup, label, METRIC_BY_NAME[name], extra, where)
                written.append(path)
    pareto, curves = (out / name for name in FIGURE_FILES)
    if _pareto(pareto, comparison, index):
        written.append(pareto)
    if _learning_curves(curves, comparison):
        written.append(curves)
    return written


REPORT_FILES = ("episodes.csv", "cells.csv", "comparisons.csv", "report.md", "marl_eval.json")
FIGURE_FILES = ("pareto.png", "learning_curves.png")  # beside the heatmaps' folder


def write_all(comparison, rows, cells, pairs) -> list[Path]:
    """Write every output into ``comparison.out``; returns the paths written. On an
    `OSError` (a full disk) every output is removed again before it is raised: the folder
    then holds what a resume needs (the task files), never half a report."""
    try:
        return _write_all(comparison, rows, cells, pairs)
    except OSError:
        remove_outputs(comparison.out)
        raise


def remove_outputs(out: Path) -> None:
    """The report's files and figures in ``out`` (not the task files), where there."""
    shutil.rmtree(out / HEATMAP_DIR, ignore_errors=True)
    for name in REPORT_FILES + FIGURE_FILES:
        (out / name).unlink(missing_ok=True)


def _write_all(comparison, rows, cells, pairs) -> list[Path]:
    out = comparison.out
    paths = [out / name for name in REPORT_FILES]
    atomic_write(paths[0], rows_csv(comparison.row_columns, rows))
    cell_columns = (("policy", "cell") + comparison.grid.fields +
                    ("metric", "n", "seeds", "mean", "ci_low", "ci_high", "seed_mean_min", "seed_mean_max",
                     "best"))
    atomic_write(paths[1], rows_csv(cell_columns, cells))
    pair_columns = (("cell",) + comparison.grid.fields +
                    ("metric", "policy", "other", "n", "diff_mean", "diff_low", "diff_high", "p", "p_holm",
                     "verdict"))
    atomic_write(paths[2], rows_csv(pair_columns, pairs))
    figures = write_figures(comparison, cells, pairs)
    shown = [str(p.relative_to(out)) for p in figures if p.parent == out or p.name.startswith("abs_")]
    atomic_write(paths[3], report_markdown(comparison, rows, cells, pairs, shown))
    atomic_write(paths[4], marl_eval_json(comparison.task, comparison.grid.fields, rows))
    return paths + figures
