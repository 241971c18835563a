"""compare writes marl_eval.json (`formation_mj.studies.marl_eval`): the episodes of
episodes.csv in marl-eval's layout, one list per policy × seed × cell × metric. marl-eval is
not on the package index, so the file is checked against the layout, and read back through
BenchMARL's own loader (``benchmarl.eval_results.load_and_merge_json_dicts``) where the
benchmarl extra is installed."""

from __future__ import annotations

import csv
import importlib.util
import json
import math

import pytest

from formation_mj.studies import compare
from formation_mj.studies.marl_eval import ENVIRONMENT, METRICS, marl_eval_dict, marl_eval_json

GRID = [("floor_friction", [1.0, 0.1]), ("randomize.voltage_scale", [(0.35, 1.0)])]


@pytest.fixture(scope="module")
def comparison(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp") / "cmp"
    compare.compare("transport", ["s000_saturated_tracking", "ppo_transport_nominal"], GRID, out=out,
                    episodes=2, seed=3, max_steps=30, env_kwargs={"backend": "kinematic"}, workers=0)
    return out


def test_the_file_holds_every_episode_in_the_layout(comparison):
    data = json.loads((comparison / "marl_eval.json").read_text())
    rows = list(csv.DictReader((comparison / "episodes.csv").open()))
    assert list(data) == [ENVIRONMENT]
    tasks = data[ENVIRONMENT]
    assert sorted(tasks) == ["transport[floor_friction=0.1,randomize.voltage_scale=0.35:1]",
                             "transport[floor_friction=1,randomize.voltage_scale=0.35:1]"]
    seen = 0
    for task, policies in tasks.items():
        cell = [r for r in rows if f"floor_friction={float(r['floor_friction']):g}," in task]
        for policy, seeds in policies.items():
            for seed, run in seeds.items():
                train_seed = int(seed.removeprefix("seed_"))
                mine = [r for r in cell if r["policy"] == policy
                        and (r["train_seed"] or "0") == str(train_seed)]
                assert set(run) == {"absolute_metrics", "step_0"}
                assert run["step_0"]["step_count"] == 0
                for metric in METRICS:
                    values = [float(r[metric]) for r in mine]
                    assert run["step_0"][metric] == values == run["absolute_metrics"][metric]
                    assert all(math.isfinite(v) for v in values)
                seen += len(mine)
    assert seen == len(rows) == 2 * 2 * (1 + 5)  # 2 cells × 2 episodes × (s000 + PPO's 5 seeds)


def test_benchmarls_loader_reads_it_back(comparison, tmp_path):
    if importlib.util.find_spec("benchmarl") is None:
        pytest.skip("the benchmarl extra is not installed")
    from benchmarl.eval_results import load_and_merge_json_dicts

    merged = load_and_merge_json_dicts([str(comparison / "marl_eval.json")], str(tmp_path / "merged.json"))
    assert merged == json.loads((comparison / "marl_eval.json").read_text())


def test_a_non_finite_value_is_refused():
    row = {"policy": "p", "train_seed": None, "cell": 0, "floor_friction": 1.0,
           **{m: 0.0 for m in METRICS}}
    assert marl_eval_dict("transport", ["floor_friction"], [row])[ENVIRONMENT]["transport[floor_friction=1]"]
    with pytest.raises(ValueError):
        marl_eval_json("transport", ["floor_friction"], [{**row, "energy": math.nan}])
