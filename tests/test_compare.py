"""`formation-mj compare` and its engine (formation_mj.studies.compare, stats, report):
the grid's shape and columns, paired seeds, a condition that changes the result, resume
after an interruption, worker processes and Ray equal to in-process, bad input refused
before anything is written, shipped policies by name, and `evaluate`'s result file."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from formation_mj import cli, resources
from formation_mj.errors import ConfigError
from formation_mj.physics.robots import get_robot
from formation_mj.rl.policy_files import SAFE_FILES, save_safe
from formation_mj.studies import compare, contestants, stats

QUICK = {"episodes": 2, "max_steps": 20, "env_kwargs": {"backend": "kinematic"}}
GRID_2x2 = [("floor_friction", [1.0, 0.1]), ("voltage_scale", [1.0, 0.35])]


def _dummy_model(task: str, path: Path, env_kwargs=None) -> Path:
    """An untrained PPO with the task's spaces, saved at ``path`` (an SB3 zip) and in the safe
    format beside it (with a train_config.json when ``env_kwargs`` is given); returns the
    run folder."""
    import gymnasium as gym
    from stable_baselines3 import PPO

    from formation_mj.rl.evaluation import make_env

    env = make_env(task, backend="kinematic")
    if task == "transport":
        obs_space, act_space = (env.observation_space(env.possible_agents[0]),
                                env.action_space(env.possible_agents[0]))
    else:
        obs_space, act_space = env.observation_space, env.action_space
    env.close()

    class Spaces(gym.Env):
        observation_space = obs_space
        action_space = act_space

        def reset(self, seed=None, options=None):
            return np.zeros(obs_space.shape, np.float32), {}

        def step(self, action):
            return np.zeros(obs_space.shape, np.float32), 0.0, False, False, {}

    path.parent.mkdir(parents=True, exist_ok=True)
    model = PPO("MlpPolicy", Spaces(), seed=0, device="cpu", n_steps=64, batch_size=32)
    model.save(str(path))
    save_safe(model, path.parent, config={"env_name": task, "env_kwargs": env_kwargs or {}})
    if env_kwargs is not None:
        (path.parent / "train_config.json").write_text(json.dumps(
            {"env_name": task, "env_kwargs": env_kwargs}))
    return path.parent


@pytest.fixture(scope="module")
def transport_model(tmp_path_factory) -> Path:
    return _dummy_model("transport", tmp_path_factory.mktemp("model") / "ppo_dummy" / "model.zip",
                        {"backend": "kinematic", "max_cycles": 300})


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


# --- statistics (the coverage figures: tests/test_stats.py) -------------------------------
def test_paired_difference_removes_the_shared_spread():
    rng = np.random.default_rng(0)
    shared = rng.normal(0.0, 10.0, 12)  # far larger than the difference
    a, b = shared + 0.5 + rng.normal(0, 0.01, 12), shared
    diff = stats.difference(a, b)
    assert diff.excludes(0.0) and diff.mean == pytest.approx(0.5, abs=0.02) and diff.p < 1e-6
    assert not (stats.mean_interval(a).low > stats.mean_interval(b).high)  # unpaired: overlap


def test_wilson_interval_known_values():
    zero = stats.wilson_interval(0, 10)
    assert zero.mean == 0.0 and zero.low == 0.0 and zero.high == pytest.approx(0.2775, abs=1e-4)
    half = stats.wilson_interval(5, 10)
    assert half.low == pytest.approx(0.2366, abs=1e-4) and half.high == pytest.approx(0.7634, abs=1e-4)
    assert stats.rate_interval([1, 0, None, 1]).n == 3


def test_energy_of_a_motor_against_its_model():
    """One motor held at V with the wheel at ω: P = V (V − K ω)/(R/torque_scale)."""
    motor = get_robot("burger").motor
    k, r = motor.motor_constant, motor.resistance
    records = {"t": np.array([0.0, 0.1]), "final_t": np.array(0.2),
               "voltage": np.full((2, 1, 2), 6.0), "wheel_speed": np.full((2, 1, 2), 2.0)}
    energy = compare.episode_energy(records, motor, 0.5, np.full((1, 2), 2.0))
    assert energy == pytest.approx(2 * 2 * 6.0 * (6.0 - k * 2.0) / (r / 0.5) * 0.1)


# --- the grid, seeds, outputs --------------------------------------------------------------
def test_grid_shape_columns_and_paired_seeds(tmp_path, transport_model):
    out = tmp_path / "cmp"
    result = compare.compare("transport", ["s000_saturated_tracking", f"ppo={transport_model}"],
                             GRID_2x2, out=out, seed=5, **QUICK)
    assert len(result.computed) == 2 * 4 and not result.reused
    rows = _read_csv(out / "episodes.csv")
    assert len(rows) == 2 * 4 * 2  # policies × cells × episodes
    for column in ("policy", "episode", "seed", "floor_friction", "voltage_scale", "rms_error",
                   "success", "payload_dropped", "saturated_fraction", "energy", "return",
                   "max_error", "time_to_5cm", "drop_time", "collisions", "control_effort",
                   "max_tilt"):
        assert column in rows[0], column
    cells = {(r["floor_friction"], r["voltage_scale"]) for r in rows}
    assert cells == {("1.0", "1.0"), ("1.0", "0.35"), ("0.1", "1.0"), ("0.1", "0.35")}
    seeds = {}
    for r in rows:  # common random numbers: the same seeds for every policy and cell
        seeds.setdefault((r["policy"], r["cell"]), []).append(int(r["seed"]))
    assert set(map(tuple, seeds.values())) == {(5, 6)}
    # same seed, same episode start: the analytical policy's two cells without a physical
    # difference on the kinematic backend give the same numbers
    assert {r["end_reason"] for r in rows} <= set(compare.END_REASONS.values())
    assert {r["train_seed"] for r in rows if r["policy"] == "s000_saturated_tracking"} == {""}
    assert {r["observe"] for r in rows} == {"truth", "observations"}
    cell_rows = _read_csv(out / "cells.csv")
    assert {r["metric"] for r in cell_rows} == set(compare.METRIC_NAMES)
    assert {r["best"] for r in cell_rows} <= {"0", "1"}
    pairs = _read_csv(out / "comparisons.csv")
    rms = [r for r in pairs if r["metric"] == "rms_error"]
    assert len(rms) == 4 and all(r["policy"] == "ppo" and r["other"] == "s000_saturated_tracking"
                                 for r in rms)
    assert {r["verdict"] for r in pairs} <= {"better", "worse", "same", "withheld", "worse_withheld"}
    report = (out / "report.md").read_text()
    assert "## rms_error [m]" in report and "| floor_friction \\ voltage_scale |" in report
    assert "## Contestants" in report and "| L1 | `ppo` | learned" in report and "| A1 |" in report
    assert "n=2" in report and "## End reasons" in report
    pngs = sorted(p.name for p in (out / "heatmaps").glob("*.png"))
    assert "abs_rms_error.png" in pngs and "abs_success.png" in pngs and "diff_rms_error_ppo.png" in pngs
    assert (out / "heatmaps" / "abs_success.png").read_bytes()[:4] == b"\x89PNG"


def test_tracking_task_and_randomized_axis_from_a_toml_file(tmp_path):
    grid_file = tmp_path / "grid.toml"
    grid_file.write_text('[grid]\nsensor_noise = [0.0, 0.05]\n[grid.randomize]\n'
                         'floor_friction = [[0.5, 1.0], [0.05, 1.0]]\n')
    axes = compare.load_grid_file(grid_file)
    grid = compare.make_grid(axes)
    assert grid.shape == (2, 2) and grid.fields == ("sensor_noise", "randomize.floor_friction")
    result = compare.compare("tracking", ["s000_saturated_tracking"], grid, out=tmp_path / "t",
                             **QUICK)
    rows = _read_csv(tmp_path / "t" / "episodes.csv")
    assert len(rows) == 4 * 2 and {r["randomize.floor_friction"] for r in rows} == {"0.5:1", "0.05:1"}
    rows = [{k: (float(v) if v not in ("",) and k in ("energy", "return") else v) for k, v in r.items()}
            for r in rows]
    noisy = [r["energy"] + r["return"] for r in rows if r["sensor_noise"] == "0.05"]
    clean = [r["energy"] + r["return"] for r in rows if r["sensor_noise"] == "0.0"]
    assert noisy != clean  # the analytical policy reads the noisy observation
    assert {r["observe"] for r in rows} == {"observations"}  # Tracking-v0 has no global state
    assert len(result.cells) == 4 * len(compare.METRICS)


@pytest.mark.slow
def test_friction_changes_the_analytical_result(tmp_path):
    result = compare.compare("transport", ["s000_saturated_tracking"],
                             [("floor_friction", [1.0, 0.05])], out=tmp_path / "mu",
                             episodes=2, max_steps=30)
    by_mu = {}
    for row in result.rows:
        by_mu.setdefault(row["floor_friction"], []).append(row)
    assert [r["seed"] for r in by_mu[1.0]] == [r["seed"] for r in by_mu[0.05]]
    for key in ("rms_error", "energy", "return"):
        assert [r[key] for r in by_mu[1.0]] != [r[key] for r in by_mu[0.05]], key
    assert all(r["energy"] > 0 and r["max_tilt"] is not None for r in result.rows)


# --- resume --------------------------------------------------------------------------------
def test_resume_recomputes_only_missing_tasks(tmp_path):
    out = tmp_path / "cmp"
    args = dict(out=out, **QUICK)
    first = compare.compare("transport", ["s000_saturated_tracking"], GRID_2x2, **args)
    episodes_csv = (out / "episodes.csv").read_text()
    tasks = sorted((out / "tasks").glob("*.json"))
    assert len(tasks) == 4 and len(first.computed) == 4
    stamps = {p.name: p.stat().st_mtime_ns for p in tasks}
    (out / "tasks" / "p00_c002.json").unlink()
    second = compare.compare("transport", ["s000_saturated_tracking"], GRID_2x2, **args)
    assert second.computed == ["p00_c002"]
    assert sorted(second.reused) == ["p00_c000", "p00_c001", "p00_c003"]
    for p in tasks:
        if p.name != "p00_c002.json":
            assert p.stat().st_mtime_ns == stamps[p.name]
    assert (out / "episodes.csv").read_text() == episodes_csv
    log = (out / "log.txt").read_text().splitlines()
    assert sum("computed p00_c002" in line for line in log) == 2 and len(log) == 5
    third = compare.compare("transport", ["s000_saturated_tracking"], GRID_2x2, **args)
    assert third.computed == []
    with pytest.raises(ConfigError) as err:  # other arguments into the same folder
        compare.compare("transport", ["s000_saturated_tracking"], GRID_2x2, out=out,
                        episodes=3, max_steps=20, env_kwargs={"backend": "kinematic"})
    assert err.value.field == "--out" and "episodes" in err.value.message


def test_a_folder_of_other_files_is_refused(tmp_path):
    (tmp_path / "x.txt").write_text("mine")
    with pytest.raises(ConfigError) as err:
        compare.prepare("transport", ["s000_saturated_tracking"], GRID_2x2, out=tmp_path, **QUICK)
    assert err.value.field == "--out"


# --- workers and Ray -----------------------------------------------------------------------
@pytest.mark.slow
def test_worker_processes_equal_in_process(tmp_path, transport_model):
    policies = ["s000_saturated_tracking", f"ppo={transport_model}"]
    grid = [("floor_friction", [1.0, 0.1])]
    compare.compare("transport", policies, grid, out=tmp_path / "a", **QUICK)
    compare.compare("transport", policies, grid, out=tmp_path / "b", workers=2, **QUICK)
    assert (tmp_path / "a" / "episodes.csv").read_text() == (tmp_path / "b" / "episodes.csv").read_text()


@pytest.mark.slow  # starting a local Ray takes about 10 s
def test_ray_equals_in_process(tmp_path, transport_model):
    ray = pytest.importorskip("ray")
    policies = ["s000_saturated_tracking", f"ppo={transport_model}"]
    grid = [("floor_friction", [1.0, 0.1])]
    compare.compare("transport", policies, grid, out=tmp_path / "local", **QUICK)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        compare.compare("transport", policies, grid, out=tmp_path / "ray", ray="auto", **QUICK)
    finally:
        ray.shutdown()
    assert (tmp_path / "local" / "episodes.csv").read_text() == \
        (tmp_path / "ray" / "episodes.csv").read_text()


# --- the command line ----------------------------------------------------------------------
def _cli(args, capsys):
    code = cli.main(args)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_cli_compare_runs_and_resumes(tmp_path, capsys):
    out = tmp_path / "cmp"
    args = ["compare", "--task", "transport", "--policies", "s000_saturated_tracking",
            "--grid", "floor_friction=1.0,0.1", "--grid", "voltage_scale=1.0,0.35",
            "--episodes", "2", "--max-steps", "20", "--backend", "kinematic", "--out", str(out),
            "--no-progress"]
    code, stdout, _ = _cli(args, capsys)
    assert code == 0 and "computed 4 tasks, reused 0" in stdout
    code, stdout, _ = _cli(args, capsys)
    assert code == 0 and "computed 0 tasks, reused 4" in stdout
    other = list(args)
    other[other.index("--episodes") + 1] = "3"
    code, _, err = _cli(other, capsys)
    assert code == 2 and "--out" in err and "episodes" in err


@pytest.mark.parametrize("bad, field", [
    (["--policies", "s000_saturated_tracking,no_such_policy"], "--policies no_such_policy"),
    (["--grid", "floor_frction=1.0,0.1"], "--grid floor_frction"),
    (["--grid", "floor_friction=1.0,abc"], "--grid floor_friction"),
    (["--grid", "floor_friction=1.0,-1"], "--grid floor_friction"),
    (["--grid", "command_loss=2"], "--grid command_loss"),
    (["--grid", "floor_friction"], "--grid"),
    (["--grid", "randomize.payload_mass=1"], "--grid randomize.payload_mass"),
    (["--baseline", "nobody"], "--baseline"),
    (["--episodes", "0"], "--episodes"),
])
def test_cli_compare_bad_input(tmp_path, capsys, bad, field):
    out = tmp_path / "never"
    code, stdout, err = _cli(["compare", "--task", "transport", "--backend", "kinematic",
                              "--max-steps", "5", "--out", str(out), "--no-progress"] + bad, capsys)
    assert code == 2
    assert err.startswith(f"error: {field}:"), err
    assert not out.exists()


def test_shipped_policy_by_name(tmp_path, monkeypatch, transport_model):
    shipped = tmp_path / "policies" / "ppo_transport" / "policy.json"
    shipped.parent.mkdir(parents=True)
    for name in SAFE_FILES:
        if (transport_model / name).is_file():  # (an untrained dummy has no observation statistics)
            (shipped.parent / name).write_bytes((transport_model / name).read_bytes())
    monkeypatch.setattr(resources, "POLICY_DIRS", (tmp_path / "none", tmp_path / "policies"))
    assert resources.shipped_policy_path("ppo_transport") == shipped
    assert resources.shipped_policies() == ["ppo_transport"]
    for name in ("missing", "", "../policies/ppo_transport", ".hidden"):
        assert resources.shipped_policy_path(name) is None
    (ref,) = contestants.resolve({"target": "ppo_transport", "where": "--policies ppo_transport"},
                                 "transport")
    assert ref.kind == "model" and ref.label == "ppo_transport" and Path(ref.target) == shipped


def test_model_trained_on_another_task_is_refused(tmp_path):
    model = _dummy_model("tracking", tmp_path / "trk" / "model.zip", {"backend": "kinematic"})
    with pytest.raises(ConfigError) as err:
        contestants.resolve({"target": str(model), "where": f"--policies {model}"}, "transport")
    assert err.value.field == f"--policies {model}" and "tracking" in err.value.message


def test_cli_evaluate_writes_its_result_into_the_run_folder(tmp_path, capsys):
    model = _dummy_model("transport", tmp_path / "run" / "model.zip",
                         {"backend": "kinematic", "max_cycles": 10})
    code, stdout, _ = _cli(["evaluate", str(model), "--episodes", "2", "--seed", "3"], capsys)
    assert code == 0
    path = tmp_path / "run" / "evaluation_nominal_3.json"  # (the model: the run folder, safe format)
    result = json.loads(path.read_text())
    assert result["episodes"] == 2 and len(result["per_episode"]) == 2
    assert len(stdout.splitlines()) < 15 and "mean return" in stdout and str(path) in stdout
    other = tmp_path / "elsewhere" / "e.json"
    code, _, _ = _cli(["evaluate", str(model), "--episodes", "1", "--out", str(other)], capsys)
    assert code == 0 and json.loads(other.read_text())["episodes"] == 1
