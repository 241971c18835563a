"""baselines/compare_tables.py, which makes the comparison tables of docs/results/compare.md from comparison
folders: the grid tables carry every contestant's mean from cells.csv under the report's
tags, and every held-out condition is one the transport comparison accepts."""

from __future__ import annotations

import csv
import importlib.util
import re

import pytest

from formation_mj.resources import ASSETS_DIR
from formation_mj.studies.compare import compare, prepare

ROOT = ASSETS_DIR.parent


def _tables_module():
    spec = importlib.util.spec_from_file_location("compare_tables", ROOT / "baselines" / "compare_tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_grid_tables_carry_every_contestants_mean_under_its_tag(tmp_path):
    out = tmp_path / "cmp"
    compare("transport", ["s000_saturated_tracking", "tuned=s000_saturated_tracking_tuned"],
            [("floor_friction", [1.0, 0.1]), ("voltage_scale", [1.0])], out=out, episodes=2, max_steps=30)
    text = _tables_module().grid_tables(out)
    assert text.startswith("Tags: A1 `s000_saturated_tracking`, A2 `tuned`")
    for title in ("RMS place error [m]", "success rate", "energy [J]", "saturated fraction"):
        assert f"**{title}**" in text
    with (out / "cells.csv").open() as f:
        cells = [r for r in csv.DictReader(f) if r["metric"] == "energy"]
    energy = text.split("**energy [J]**")[1].split("**saturated fraction**")[0]
    rows = {line.split("|")[1].strip(): line for line in energy.splitlines() if line.startswith("| ")}
    assert set(rows) >= {"1.0", "0.1"}
    for r in cells:
        tag = "A1" if r["policy"] == "s000_saturated_tracking" else "A2"
        shown = re.search(rf"{tag} ([0-9.e+-]+)", rows[r["floor_friction"]]).group(1)
        assert float(shown) == pytest.approx(float(r["mean"]), rel=2e-3)


def test_every_held_out_condition_is_a_valid_transport_comparison(tmp_path):
    module = _tables_module()
    assert len(module.HELD_OUT) == 7
    for name, (grid, env_kwargs) in module.HELD_OUT.items():
        folder = tmp_path / name.replace(" ", "_")
        comparison = prepare("transport", [], grid, out=folder, env_kwargs=env_kwargs,
                             policy_file=ROOT / "baselines" / "compare_transport.toml")
        assert len(comparison.cells) == 1, name
        assert not folder.exists()  # prepare writes nothing
