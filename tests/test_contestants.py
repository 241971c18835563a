"""What a comparison compares (formation_mj.studies.contestants, verdicts, tune): policy families
of training seeds, policy files with parameters and what each side observes, failures
scored as failures, the video of one cell, tuning — and the bad input of each, refused in
one line before anything is written."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from formation_mj import cli
from formation_mj.errors import ConfigError
from formation_mj.studies import compare, contestants, tune

QUICK = {"episodes": 2, "max_steps": 20, "env_kwargs": {"backend": "kinematic"}}


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _cli(args, capsys):
    code = cli.main(args)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def family(tmp_path_factory) -> Path:
    """A folder of two untrained PPO seeds for transport (kinematic), as `train --seeds` lays
    them out."""
    from test_compare import _dummy_model

    root = tmp_path_factory.mktemp("family") / "ppo_fam"
    for seed in (0, 1):
        folder = _dummy_model("transport", root / f"seed_{seed}" / "model.zip")
        (folder / "train_config.json").write_text(json.dumps(
            {"env_name": "transport", "seed": seed, "env_kwargs": {"backend": "kinematic"},
             "total_timesteps": 1000, "agents_per_episode": 5, "physics_timestep": 0.005}))
        (folder / "learning_curve.csv").write_text(
            f"timesteps,episodes,mean_return,mean_length\n500,1,10,20\n1000,1,{12 + seed},20\n")
    return root


def test_a_family_is_one_row_with_every_seed_on_every_episode(tmp_path, family):
    out = tmp_path / "cmp"
    result = compare.compare("transport", ["s000_saturated_tracking", f"fam={family}"],
                             [("floor_friction", [1.0, 0.1])], out=out, **QUICK)
    rows = _read_csv(out / "episodes.csv")
    fam = [r for r in rows if r["policy"] == "fam"]
    assert sorted({r["train_seed"] for r in fam}) == ["0", "1"] and len(fam) == 2 * 2 * 2
    assert {(r["train_seed"], r["seed"]) for r in fam} == {(s, e) for s in "01" for e in "01"}
    cells = [r for r in _read_csv(out / "cells.csv") if r["policy"] == "fam" and r["metric"] == "rms_error"]
    assert {r["seeds"] for r in cells} == {"2"} and {r["n"] for r in cells} == {"4"}
    assert all(r["seed_mean_min"] != "" for r in cells)
    report = (out / "report.md").read_text()
    assert "n=4/2s" in report and "2 seeds (0, 1)" in report
    assert "trained on 5 ms physics, evaluated on 10 ms — **other physics than it was trained on**" in report
    assert "learning_curves.png" in [p.name for p in result.files]


@pytest.mark.parametrize("fault", ["missing", "corrupt", "same seed"])
def test_a_family_with_a_broken_seed_is_refused(tmp_path, capsys, family, fault):
    import shutil

    root = tmp_path / "fam"
    shutil.copytree(family, root)
    if fault == "missing":
        for name in ("model.zip", "policy.json"):
            (root / "seed_1" / name).unlink()
    elif fault == "corrupt":
        (root / "seed_1" / "policy_weights.pt").write_bytes(b"PK\x03\x04 not a tensor file")
    else:
        config = json.loads((root / "seed_1" / "train_config.json").read_text())
        (root / "seed_1" / "train_config.json").write_text(json.dumps({**config, "seed": 0}))
    out = tmp_path / "never"
    code, _, err = _cli(["compare", "--task", "transport", "--policies", f"fam={root}", "--backend",
                         "kinematic", "--max-steps", "5", "--out", str(out), "--no-progress"], capsys)
    words = {"missing": "seed_1 of the family has no policy", "corrupt": "not a tensor file",
             "same seed": "repeat a training seed"}[fault]
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_failed_episodes_are_failures_not_short_errors(tmp_path):
    """Tracking-v0 with a 5 cm leash ends every episode at its first step: no error metric,
    end_reason max_distance, success 0, and the success table says so."""
    result = compare.compare("tracking", ["s000_saturated_tracking"], [("floor_friction", [1.0])],
                             out=tmp_path / "t", episodes=3, max_steps=40,
                             env_kwargs={"backend": "kinematic", "max_distance": 0.05})
    rows = result.rows
    assert {r["end_reason"] for r in rows} == {"max_distance"}
    assert all(r["success"] == 0 and r["rms_error"] is None and r["time_to_5cm"] is None for r in rows)
    rms = next(c for c in result.cells if c["metric"] == "rms_error")
    assert rms["n"] == 0
    report = (tmp_path / "t" / "report.md").read_text()
    assert "| max_distance |" in report or "max_distance |" in report


def test_the_window_is_the_horizon_not_the_episode(tmp_path):
    """An episode's error is over the second half of the horizon: the same window for every
    completed episode (rms over t >= 1 s of a 2 s horizon)."""
    from formation_mj.studies.compare import window_errors

    t = np.arange(20) * 0.1
    pose = np.zeros((20, 1, 3))
    target = np.zeros((20, 1, 2))
    target[:10, 0, 0] = 1.0  # 1 m off in the first half only
    records = {"t": t, "pose": pose, "target": target}
    assert window_errors(records, 2.0)["rms_error"] == 0.0
    assert window_errors(records, 1.0)["rms_error"] == pytest.approx(np.sqrt(5 / 15))  # t >= 0.5 s
    assert window_errors(records, 4.0)["rms_error"] is None  # nothing recorded in t >= 2 s


POLICY_FILE = """
[[policy]]
label = "paper"
controller = "s000_saturated_tracking"

[[policy]]
label = "eta40"
controller = "s000_saturated_tracking"
params = {eta_v = 40}
observe = "observations"
"""


def test_policy_file_parameters_and_observe(tmp_path):
    path = tmp_path / "policies.toml"
    path.write_text(POLICY_FILE)
    result = compare.compare("transport", [], [("floor_friction", [1.0])], out=tmp_path / "c",
                             policy_file=path, **QUICK)
    by = {}
    for r in result.rows:
        by.setdefault(r["policy"], []).append(r)
    assert {r["observe"] for r in by["eta40"]} == {"observations"}
    assert {r["observe"] for r in by["paper"]} == {"truth"}
    assert [r["rms_error"] for r in by["eta40"]] != [r["rms_error"] for r in by["paper"]]
    report = (tmp_path / "c" / "report.md").read_text()
    assert "eta_v=40" in report and "eta_v=6.2" in report
    assert "**leaves the paper's guarantee**" in report  # η_v = 40 breaks seed 000 (9)
    assert "the paper's sufficient conditions hold" in report
    assert "rebuilt from its own observation" in report


def test_observation_controller_equals_truth_without_noise():
    """Noise-free observations rebuild the truth (up to float32): the same episode."""
    from formation_mj.rl.evaluation import evaluate, make_env
    from formation_mj.rl.policies import make

    results = []
    for source in ("state", "observations"):
        env = make_env("follow", controller="s001_lpsi", backend="kinematic")
        results.append(evaluate(make("s001_lpsi", env, source=source), episodes=1, seed=2, max_steps=60,
                                keep_records=False)["mean_rms_error"])
    assert results[0] == pytest.approx(results[1], abs=1e-5)


@pytest.mark.parametrize("text, field, words", [
    ('[[policy]]\ncontroller = "s000_saturated_tracking"\nparams = {eta_vv = 4}\n', "policy[0].params.eta_vv",
     "not a parameter"),
    ('[[policy]]\ncontroller = "s000_saturated_tracking"\nparams = {eta_v = -4}\n', "policy[0].params.eta_v",
     ""),
    ('[[policy]]\ncontroller = "s000_saturated_tracking"\nobserve = "everything"\n', "policy[0].observe",
     "allowed: truth, observations"),
    ('[[policy]]\nmodel = "ppo_transport_nominal"\nparams = {eta_v = 4}\n', "policy[0].params",
     "only an analytical controller"),
    ('[[policy]]\nmodel = "ppo_transport_nominal"\nobserve = "truth"\n', "policy[0].observe",
     "own observations"),
    ('[[policy]]\nlabel = "x"\n', "policy[0]", "exactly one of controller"),
    ('[[policy]]\ncontroller = "s001_lpsi"\n', "p.toml: policy[0]", "does not apply"),
    ('[[polcy]]\ncontroller = "s001_lpsi"\n', "polcy", "unknown key"),
    ("not toml = = 1", "--policy-file", "not TOML"),
])
def test_policy_file_bad_input(tmp_path, capsys, text, field, words):
    path = tmp_path / "p.toml"
    path.write_text(text)
    out = tmp_path / "never"
    code, _, err = _cli(["compare", "--task", "transport", "--policy-file", str(path), "--backend",
                         "kinematic", "--max-steps", "5", "--out", str(out), "--no-progress"], capsys)
    assert code == 2 and err.startswith("error: ") and field in err and words in err, err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_policy_file_of_binary_bytes(tmp_path, capsys):
    path = tmp_path / "p.toml"
    path.write_bytes(bytes(range(256)))
    code, _, err = _cli(["compare", "--task", "transport", "--policy-file", str(path), "--out",
                         str(tmp_path / "never")], capsys)
    assert code == 2 and "not UTF-8" in err and not (tmp_path / "never").exists()


@pytest.mark.parametrize("video, extra, field", [
    ("floor_friction=0.2", [], "--video"),
    ("7", [], "--video"),
    ("0", ["--video-policies", "s000_saturated_tracking,nobody"], "--video-policies"),
    ("0", ["--video-episode", "5"], "--video-episode"),
])
def test_video_cell_bad_input(tmp_path, capsys, video, extra, field):
    out = tmp_path / "never"
    code, _, err = _cli(["compare", "--task", "transport", "--policies", "s000_saturated_tracking,paper2="
                         "s000_saturated_tracking", "--grid", "floor_friction=1.0,0.1", "--backend",
                         "kinematic", "--episodes", "2", "--max-steps", "5", "--out", str(out), "--video",
                         video, *extra, "--no-progress"], capsys)
    assert code == 2 and err.startswith(f"error: {field}:"), err
    assert not out.exists()


@pytest.mark.slow
def test_video_of_one_cell(tmp_path, capsys):
    """--video renders the chosen cell's episode for both policies on MuJoCo."""
    import imageio.v3 as iio

    out = tmp_path / "cmp"
    code, stdout, err = _cli(["compare", "--task", "transport", "--policies", "s000_saturated_tracking,eta40="
                              "s000_saturated_tracking", "--grid", "floor_friction=1.0,0.1", "--episodes",
                              "1", "--max-steps", "20", "--out", str(out), "--video", "floor_friction=0.1",
                              "--no-progress"], capsys)
    assert code == 0, err
    video = out / "video_c001.mp4"
    frames = iio.imread(video)
    assert frames.shape[1:] == (480, 1280, 3) and len(frames) >= 30
    assert float(frames[-1].std()) > 5.0  # a picture, not a blank frame
    assert "wrote" in stdout and str(video) in stdout


def test_tune_writes_a_parameter_set_that_compare_takes(tmp_path, capsys):
    out = tmp_path / "tune"
    record = tune.tune("s000_saturated_tracking", "transport", out=out, trials=3, episodes=1, max_steps=20,
                       grid=[("floor_friction", [1.0])], env_kwargs={"backend": "kinematic"},
                       params=["eta_v"], progress=False)
    assert record["trials"] == 3 and record["paper"]["params"]["eta_v"] == 6.2
    trials = _read_csv(out / "trials.csv")
    assert len(trials) == 3 and float(trials[0]["eta_v"]) == pytest.approx(6.2)  # trial 0: the paper's
    assert record["best"]["score"] == min(float(t["score"]) for t in trials)
    assert record["seeds"] == [10_000, 10_000]
    table = contestants.load_param_set(out / "params.toml")
    assert table["controller"] == "s000_saturated_tracking" and set(table["params"]) == {"eta_v"}
    again = tune.tune("s000_saturated_tracking", "transport", out=tmp_path / "tune2", trials=3, episodes=1,
                      max_steps=20, grid=[("floor_friction", [1.0])], env_kwargs={"backend": "kinematic"},
                      params=["eta_v"], progress=False)
    assert again["best"]["params"] == record["best"]["params"]  # seeded: the same study


@pytest.mark.parametrize("args, field", [
    (["no_such_controller", "--task", "transport"], "CONTROLLER"),
    (["s000_saturated_tracking", "--task", "transport", "--params", "eta_vv"], "--params"),
    (["s000_saturated_tracking", "--task", "transport", "--trials", "0"], "--trials"),
    (["s001_lpsi", "--task", "transport"], "CONTROLLER"),
    (["s000_saturated_tracking", "--task", "transport", "--grid", "floor_friction=9"],
     "--grid floor_friction"),
])
def test_tune_bad_input(tmp_path, capsys, args, field):
    out = tmp_path / "never"
    code, _, err = _cli(["tune", *args, "--backend", "kinematic", "--max-steps", "5", "--out", str(out),
                         "--no-progress"], capsys)
    assert code == 2 and err.startswith(f"error: {field}"), err
    assert not out.exists()


def test_a_shipped_parameter_set_by_name(tmp_path, monkeypatch):
    from formation_mj import resources

    folder = tmp_path / "params" / "s000_test_set"
    folder.mkdir(parents=True)
    (folder / "params.toml").write_text('controller = "s000_saturated_tracking"\ntask = "transport"\n'
                                        '[params]\neta_v = 20.0\n')
    monkeypatch.setattr(resources, "PARAMS_DIR", tmp_path / "params")
    monkeypatch.setattr(contestants, "shipped_param_set", resources.shipped_param_set)
    (ref,) = contestants.resolve({"target": "s000_test_set", "where": "--policies s000_test_set"},
                                 "transport")
    assert ref.kind == "controller" and ref.target == "s000_saturated_tracking"
    assert ref.params == {"eta_v": 20.0} and ref.param_set == "s000_test_set"
    with pytest.raises(ConfigError) as err:
        contestants.resolve({"target": "s000_test_set", "where": "--policies s000_test_set"}, "tracking")
    assert "tuned for 'transport'" in err.value.message


@pytest.mark.parametrize("content, words", [
    ("/dev/zero", "not a regular file"),
    (bytes(range(256)), "not UTF-8"),
    ("[grid]\n", "no grid axis"),
    ("\ufeff[grid]\nfloor_friction = [1.0]\n", None),  # a byte-order mark is fine
    ("[grid]\nfloor_friction = [1.0]\n[other]\nx = 1\n", "other: unknown key beside [grid]"),  # strict keys
    ("[grid]\nflor_friction = [1.0]\n", "grid.flor_friction: unknown grid field"),  # named in its file
])
def test_grid_files_get_the_guards_of_scenario_files(tmp_path, capsys, content, words):
    if content == "/dev/zero":
        path = Path(content)
    else:
        path = tmp_path / "grid.toml"
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    out = tmp_path / "cmp"
    args = ["compare", "--task", "transport", "--grid-file", str(path), "--backend", "kinematic",
            "--max-steps", "5", "--episodes", "1", "--out", str(out), "--no-progress"]
    code, _, err = _cli(args, capsys)
    if words is None:
        assert code == 0 and out.is_dir()
    else:
        assert code == 2 and f"--grid-file {path}" in err and words in err, err
        assert not out.exists()


def test_a_payload_axis_on_a_task_without_a_box_is_refused(tmp_path, capsys):
    out = tmp_path / "never"
    code, _, err = _cli(["compare", "--task", "tracking", "--grid", "payload_mass=3,8", "--backend",
                         "kinematic", "--max-steps", "5", "--out", str(out), "--no-progress"], capsys)
    assert code == 2 and err.startswith("error: --grid payload_mass: tracking carries no payload"), err
    assert not out.exists()


def test_whole_numbers_stay_whole():
    from formation_mj.physics.conditions import Conditions

    with pytest.raises(ConfigError) as err:
        Conditions(solver_iterations=20.5)
    assert err.value.field == "conditions.solver_iterations" and "whole number" in err.value.message
    assert Conditions(solver_iterations=30.0).solver_iterations == 30


def test_a_missing_extra_is_named_in_one_line(tmp_path, capsys, monkeypatch):
    """The base install (no rl extra): compare with a learned policy says which extra to
    install instead of a ModuleNotFoundError traceback."""
    import builtins
    import sys

    real_import = builtins.__import__

    def no_sb3(name, *args, **kwargs):
        if name.split(".")[0] == "stable_baselines3":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return real_import(name, *args, **kwargs)

    for module in [m for m in sys.modules if m.startswith("formation_mj.rl.training")]:
        monkeypatch.delitem(sys.modules, module)
    monkeypatch.setattr(builtins, "__import__", no_sb3)
    code, _, err = _cli(["compare", "--task", "transport", "--policies", "ppo_transport_nominal", "--out",
                         str(tmp_path / "never"), "--no-progress"], capsys)
    assert code == 2 and "'rl' extra" in err and "pip install 'formation-mj[rl]'" in err, err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "never").exists()


@pytest.mark.parametrize("content", ["{}", "null", '{"id": "p00_c001", "rows": [[1, 2]]}', "[1, 2", "folder",
                                     "a metric not a number", "another episode's row", "an unknown end"])
def test_resume_recomputes_a_task_file_that_does_not_validate(tmp_path, capsys, content):
    out = tmp_path / "cmp"
    grid = [("floor_friction", [1.0, 0.1])]
    first = compare.compare("transport", ["s000_saturated_tracking"], grid, out=out, **QUICK)
    episodes_csv = (out / "episodes.csv").read_text()
    task = out / "tasks" / "p00_c001.json"
    result = json.loads(task.read_text())
    edits = {"a metric not a number": ("rms_error", "abc"), "another episode's row": ("episode", 5),
             "an unknown end": ("end_reason", "exploded")}
    if content in edits:  # rows of the right shape whose values cannot be this task's
        key, value = edits[content]
        result["rows"][0][key] = value
        content = json.dumps(result)
    task.unlink()
    if content == "folder":
        task.mkdir()
        with pytest.raises(ConfigError) as err:
            compare.compare("transport", ["s000_saturated_tracking"], grid, out=out, **QUICK)
        assert "is a folder where a task's result file belongs" in err.value.message
        return
    task.write_text(content)
    second = compare.compare("transport", ["s000_saturated_tracking"], grid, out=out, **QUICK)
    assert second.computed == ["p00_c001"] and len(first.computed) == 2
    assert (out / "episodes.csv").read_text() == episodes_csv
    assert "does not hold a valid task result: recomputing it" in capsys.readouterr().err
    assert not list((out / "tasks").glob(".*tmp*")) and not list((out / "tasks").glob(".*partial*"))


def test_a_parameter_far_outside_any_value_is_refused_at_load(tmp_path):
    """Omega_max = 1e308 fits the open range (0, inf] but overflows in the law: refused."""
    path = tmp_path / "p.toml"
    path.write_text('[[policy]]\ncontroller = "s000_saturated_tracking"\nparams = {Omega_max = 1e308}\n')
    with pytest.raises(ConfigError) as err:
        compare.prepare("transport", [], [("floor_friction", [1.0])], out=tmp_path / "never",
                        policy_file=path, **QUICK)
    assert err.value.field.endswith("policy[0].params.Omega_max") and "far outside" in err.value.message


WORKER_POOLS = {
    "compare": ["compare", "--task", "transport", "--grid", "floor_friction=1.0,0.3,0.1,0.05",
                "--episodes", "4", "--workers", "2", "--out", "{out}", "--no-progress"],
    "gap": ["gap", "--out", "{out}", "--workers", "2", "--duration", "30"],
    "train --parallel": ["train", "tracking", "--seeds", "0,1", "--parallel", "2", "--timesteps", "200000",
                         "--backend", "kinematic", "--out", "{out}", "--no-progress"],
}


@pytest.mark.slow
@pytest.mark.parametrize("command", sorted(WORKER_POOLS))
def test_workers_end_when_their_parent_is_killed(tmp_path, command):
    """SIGKILL of a command running worker processes: they end too, and so does
    multiprocessing's resource tracker (no orphans reparented to init). The gap study's
    workers once outlived it: the runner's SIGTERM handler ended their run, not them."""
    import signal
    import subprocess
    import sys
    import time

    args = [a.replace("{out}", str(tmp_path / "out")) for a in WORKER_POOLS[command]]
    proc = subprocess.Popen([sys.executable, "-m", "formation_mj.cli", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    children: list[int] = []
    deadline = time.time() + 120
    while time.time() < deadline and len([c for c, a in children if "resource_tracker" not in a]) < 2:
        time.sleep(0.5)
        listed = subprocess.run(["ps", "--ppid", str(proc.pid), "-o", "pid=,args="], capture_output=True,
                                text=True).stdout
        children = [(int(line.split()[0]), line) for line in listed.splitlines() if "multiprocessing" in line]
    assert len([c for c, a in children if "resource_tracker" not in a]) >= 2, "the workers did not start"
    time.sleep(3.0)  # into their first jobs
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 30
    alive = [pid for pid, _ in children]
    while alive and time.time() < deadline:
        time.sleep(0.5)
        alive = [pid for pid in alive
                 if subprocess.run(["ps", "-p", str(pid)], capture_output=True).returncode == 0]
    assert not alive, f"processes {alive} outlived their parent"
