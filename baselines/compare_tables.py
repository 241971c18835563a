#!/usr/bin/env python3
"""The comparison tables of docs/results/compare.md, made from comparison folders (nothing typed by hand).

    python baselines/compare_tables.py grid runs/compare_transport          # the default grid
    python baselines/compare_tables.py held-out --task transport \\
        --policy-file baselines/compare_transport.toml --out runs/compare_held_out --workers 2

``grid DIR`` prints, from DIR's ``cells.csv`` and ``comparisons.csv``, one markdown table per
headline metric (RMS error, success, energy, saturated fraction): the first grid axis down,
the second across, each entry every policy's mean with its marks against the analytical
rows (✓ better, ✗ worse beyond chance, Holm-adjusted; (✓) withheld: it fails more).

``held-out`` runs one comparison per held-out condition — payload 10 kg, castor friction
0.5, sensor noise 0.02, command delay 0.3 s (3 steps), command loss 0.5, 4 and 6 robots — each one
cell on top of nominal conditions, into ``OUT/<condition>/`` (resumable, like any
comparison), and prints one table: a row per condition, per policy the RMS error [m] over
completed episodes, the success rate, energy [J] and saturated fraction, with the marks.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import _needs_venv  # noqa: F401  (first: one line, not a traceback, under a Python without the package)

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout too

HELD_OUT = {  # name -> (grid axes, env keywords)
    "payload 10 kg": ([("payload_mass", [10.0])], {}),
    "castor friction 0.5": ([("castor_friction", [0.5])], {}),
    "sensor noise 0.02": ([("sensor_noise", [0.02])], {}),
    "command delay 0.3 s": ([("command_delay", [0.3])], {}),
    "command loss 0.5": ([("command_loss", [0.5])], {}),
    "4 robots": ([("floor_friction", [1.0])], {"n_robots": 4}),
    "6 robots": ([("floor_friction", [1.0])], {"n_robots": 6}),
}
METRICS = (("rms_error", "RMS place error [m]", 3), ("success", "success rate", 2),
           ("energy", "energy [J]", 3), ("saturated_fraction", "saturated fraction", 2))


def _read(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _num(text: str, digits: int) -> str:
    return "–" if text == "" else f"{float(text):.{digits}g}"


def _marks(pairs, cell: str, metric: str, label: str, short) -> str:
    """``label``'s marks in one cell, as the report writes them (`formation_mj.studies.report.cell_marks`)."""
    from formation_mj.studies.report import cell_marks

    marks = cell_marks(label, [p for p in pairs if p["cell"] == cell and p["metric"] == metric], short)
    return f" {marks}" if marks else ""


def _short_names(folder: Path) -> dict[str, str]:
    """label -> tag as the report prints them (read from its contestants table)."""
    out = {}
    for line in (folder / "report.md").read_text().splitlines():
        parts = [p.strip() for p in line.split("|")]
        if len(parts) > 3 and parts[1][:1] in "AL" and parts[1][1:].isdigit() and parts[2].startswith("`"):
            out[parts[2].strip("`")] = parts[1]
    return out


def _entry(cells, pairs, cell: str, metric: str, digits: int, short) -> str:
    rows = [r for r in cells if r["cell"] == cell and r["metric"] == metric]
    parts = []
    for r in rows:
        text = (f"{short[r['policy']]} {_num(r['mean'], digits)}"
                + _marks(pairs, cell, metric, r["policy"], short))
        parts.append(f"**{text}**" if r["best"] == "1" else text)
    return " · ".join(parts)


def grid_tables(folder: Path) -> str:
    cells, pairs = _read(folder / "cells.csv"), _read(folder / "comparisons.csv")
    short = _short_names(folder)
    fields = [k for k in cells[0] if k not in ("policy", "cell", "metric", "n", "seeds", "mean", "ci_low",
                                                "ci_high", "seed_mean_min", "seed_mean_max", "best")]
    down, across = fields[0], fields[1] if len(fields) > 1 else None
    out = ["Tags: " + ", ".join(f"{tag} `{label}`" for label, tag in short.items()), ""]
    for metric, title, digits in METRICS:
        out += [f"**{title}**", ""]
        rows = {}
        for r in cells:
            if r["metric"] == metric:
                rows.setdefault(r[down], {})[r[across] if across else ""] = r["cell"]
        columns = list(next(iter(rows.values())))
        head = f"{down} \\ {across}" if across else down
        out.append(f"| {head} | " + " | ".join(columns if across else ["all"]) + " |")
        out.append("| --- |" + " --- |" * len(columns))
        for d, by in rows.items():
            out.append(f"| {d} | " + " | ".join(_entry(cells, pairs, by[c], metric, digits, short)
                                                  for c in columns) + " |")
        out.append("")
    return "\n".join(out)


def held_out(task: str, policy_file: str, out: Path, episodes: int, workers: int) -> str:
    from formation_mj.studies.compare import compare

    lines, short = [], None
    for name, (grid, env_kwargs) in HELD_OUT.items():
        folder = out / name.replace(" ", "_")
        compare(task, [], grid, out=folder, episodes=episodes, env_kwargs=env_kwargs, workers=workers,
                policy_file=policy_file, progress=False)
        cells, pairs = _read(folder / "cells.csv"), _read(folder / "comparisons.csv")
        short = short or _short_names(folder)
        entries = [_entry(cells, pairs, "0", metric, digits, short) for metric, _, digits in METRICS]
        lines.append(f"| {name} | " + " | ".join(entries) + " |")
        print(f"{name}: done", file=sys.stderr, flush=True)
    head = ["Tags: " + ", ".join(f"{tag} `{label}`" for label, tag in short.items()), "",
            "| held out | " + " | ".join(title for _, title, _ in METRICS) + " |",
            "| --- |" + " --- |" * len(METRICS)]
    return "\n".join(head + lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    grid = sub.add_parser("grid", help="tables of one comparison folder")
    grid.add_argument("folder")
    held = sub.add_parser("held-out", help="run the held-out conditions and print their table")
    held.add_argument("--task", default="transport", choices=("transport",))
    held.add_argument("--policy-file", default=str(ROOT / "baselines" / "compare_transport.toml"))
    held.add_argument("--out", default="runs/compare_held_out")
    held.add_argument("--episodes", type=int, default=10)
    held.add_argument("--workers", type=int, default=0)
    args = parser.parse_args(argv)
    if args.what == "grid":
        print(grid_tables(Path(args.folder)))
    else:
        print(held_out(args.task, args.policy_file, Path(args.out), args.episodes, args.workers))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
