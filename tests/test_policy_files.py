"""Policies load without running code from the file (formation_mj.rl.policy_files): the safe
format acts as the SB3 model it came from, pickles are refused without --allow-pickle, and
three payloads — in vecnormalize.pkl, in model.zip's serialized entries, and in the safe
format's own files — leave no marker, with and without --allow-pickle on the safe format."""

from __future__ import annotations

import base64
import json
import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest

from formation_mj import cli
from formation_mj.errors import ConfigError
from formation_mj.rl.policy_files import SAFE_FILE, STATS_FILE, WEIGHTS_FILE, load_safe
from formation_mj.rl.training import load_policy, train_ppo


class Payload:
    """Unpickling it creates the marker file: proof that code from the file ran."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A real (short) training run on Tracking-v0, kinematic, with VecNormalize."""
    out = tmp_path_factory.mktemp("train") / "ppo"
    train_ppo("tracking", 512, out, n_envs=2, normalize=True, progress=False,
              env_kwargs={"backend": "kinematic"},
              ppo_kwargs={"n_steps": 128, "batch_size": 64, "n_epochs": 1})
    return out


def _copy(run: Path, tmp_path: Path, name: str = "policy") -> Path:
    import shutil

    folder = tmp_path / name
    shutil.copytree(run, folder)
    return folder


def test_train_writes_the_safe_format_and_it_acts_as_the_sb3_model(run):
    for name in (SAFE_FILE, WEIGHTS_FILE, STATS_FILE):
        assert (run / name).is_file()
    description = json.loads((run / SAFE_FILE).read_text())
    assert description["task"] == "tracking" and description["normalized_observations"] is True
    safe = load_policy(run)
    assert getattr(safe, "safe_format", False) and safe.train_config["env_name"] == "tracking"
    pickled = load_policy(run / "model.zip", allow_pickle=True)
    obs = np.random.default_rng(0).normal(0.0, 2.0, (256,) + safe.observation_space.shape).astype(np.float32)
    assert np.array_equal(safe.predict(obs, deterministic=True)[0],
                          pickled.predict(obs, deterministic=True)[0])


def test_an_sb3_zip_needs_allow_pickle(tmp_path, run):
    assert getattr(load_policy(run / "model.zip"), "safe_format", False)  # the safe files beside it win
    folder = _copy(run, tmp_path)
    for name in (SAFE_FILE, WEIGHTS_FILE, STATS_FILE):
        (folder / name).unlink()
    with pytest.raises(ConfigError) as err:
        load_policy(folder / "model.zip")
    assert "pickles" in err.value.message and "--allow-pickle" in err.value.message
    assert not getattr(load_policy(folder, allow_pickle=True), "safe_format", False)


def _evil_vecnormalize(folder: Path, marker: Path) -> None:
    with (folder / "vecnormalize.pkl").open("wb") as f:
        pickle.dump(Payload(marker), f)


def _evil_zip(folder: Path, marker: Path) -> None:
    """model.zip's observation_space entry replaced by a payload (SB3 unpickles
    ``:serialized:`` entries with cloudpickle on PPO.load)."""
    path = folder / "model.zip"
    with zipfile.ZipFile(path) as z:
        entries = {n: z.read(n) for n in z.namelist()}
    data = json.loads(entries["data"])
    data["observation_space"][":serialized:"] = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(path, "w") as z:
        for name, content in entries.items():
            z.writestr(name, content)


@pytest.mark.parametrize("where", ["vecnormalize", "zip"])
def test_pickled_payloads_run_nowhere_without_allow_pickle(tmp_path, capsys, run, where):
    """A user's policy folder with a payload in vecnormalize.pkl or model.zip and no safe
    format: evaluate and compare refuse it in one line (exit 2), and no marker appears."""
    folder = _copy(run, tmp_path)
    for name in (SAFE_FILE, WEIGHTS_FILE, STATS_FILE):
        (folder / name).unlink()
    marker = tmp_path / "marker"
    (_evil_vecnormalize if where == "vecnormalize" else _evil_zip)(folder, marker)
    for args in (["evaluate", str(folder), "--episodes", "1", "--out", str(tmp_path / "e.json")],
                 ["compare", "--task", "tracking", "--policies", f"evil={folder}", "--max-steps", "5",
                  "--backend", "kinematic", "--out", str(tmp_path / "cmp"), "--no-progress"]):
        code = cli.main(args)
        err = capsys.readouterr().err
        assert code == 2 and "pickle" in err and len(err.strip().splitlines()) == 1, err
    assert not marker.exists()
    assert not (tmp_path / "cmp").exists() and not (tmp_path / "e.json").exists()


@pytest.mark.parametrize("allow", [False, True])
def test_the_safe_format_never_touches_the_pickles_beside_it(tmp_path, capsys, run, allow):
    """Payloads in both pickles beside a safe-format policy: it loads and runs from the safe
    files, with and without --allow-pickle, and no marker appears."""
    folder = _copy(run, tmp_path)
    marker = tmp_path / "marker"
    _evil_vecnormalize(folder, marker)
    _evil_zip(folder, marker)
    code = cli.main(["evaluate", str(folder), "--episodes", "1", "--out", str(tmp_path / "e.json"),
                     *(["--allow-pickle"] if allow else [])])
    assert code == 0, capsys.readouterr().err
    assert not marker.exists() and (tmp_path / "e.json").is_file()


def test_a_payload_in_the_safe_files_runs_nothing(tmp_path, capsys, run):
    """The weights file replaced by a pickle payload (torch.load's restricted loader refuses
    it), and code in the JSON (read as data): one line, exit 2, no marker."""
    folder = _copy(run, tmp_path)
    marker = tmp_path / "marker"
    with (folder / WEIGHTS_FILE).open("wb") as f:
        pickle.dump(Payload(marker), f)
    code = cli.main(["evaluate", str(folder), "--episodes", "1", "--allow-pickle", "--out",
                     str(tmp_path / "e.json")])
    err = capsys.readouterr().err
    assert code == 2 and "not a tensor file" in err and not marker.exists()
    assert len(err.strip().splitlines()) == 1, err  # torch's warning about the pickle is not shown
    other = _copy(run, tmp_path, "other")
    description = json.loads((other / SAFE_FILE).read_text())
    description["activation_fn"] = f"__import__('os').system('touch {marker}')"
    (other / SAFE_FILE).write_text(json.dumps(description))
    code = cli.main(["evaluate", str(other), "--episodes", "1", "--out", str(tmp_path / "e.json")])
    err = capsys.readouterr().err
    assert code == 2 and "activation_fn" in err and not marker.exists()
    assert not (tmp_path / "e.json").exists()


@pytest.mark.parametrize("fault, words", [
    ("json list", "expected a JSON object"),
    ("json truncated", "not JSON"),
    ("weights truncated", "not a tensor file"),
    ("weights wrong shape", "expected a tensor of shape"),
    ("stats wrong shape", "obs_normalization.npz: mean"),
    ("stats missing", "missing"),
    ("space", "observation_space"),
    ("task not a name", "env_name: expected a task name"),
    ("env keywords a list", "env_kwargs: expected a JSON object of env keywords"),
])
def test_broken_safe_files_are_one_line(tmp_path, run, fault, words):
    import torch

    folder = _copy(run, tmp_path)
    if fault == "json list":
        (folder / SAFE_FILE).write_text("[1, 2]")
    elif fault == "json truncated":
        (folder / SAFE_FILE).write_text((run / SAFE_FILE).read_text()[:40])
    elif fault == "weights truncated":
        (folder / WEIGHTS_FILE).write_bytes((run / WEIGHTS_FILE).read_bytes()[:100])
    elif fault == "weights wrong shape":
        weights = torch.load(run / WEIGHTS_FILE, weights_only=True)
        weights["action_net.bias"] = torch.zeros(5)
        torch.save(weights, folder / WEIGHTS_FILE)
    elif fault == "stats wrong shape":
        np.savez(folder / STATS_FILE, mean=np.zeros(3), var=np.ones(3), clip_obs=np.float64(10),
                 epsilon=np.float64(1e-8))
    elif fault == "stats missing":
        (folder / STATS_FILE).unlink()
    else:
        description = json.loads((run / SAFE_FILE).read_text())
        if fault == "space":
            description["observation_space"]["shape"] = [-1]
        elif fault == "task not a name":
            description["task"] = 5
        else:
            description["env_kwargs"] = [1]
        (folder / SAFE_FILE).write_text(json.dumps(description))
    with pytest.raises(ConfigError) as err:
        load_safe(folder)
    assert words in str(err.value) and str(folder) in str(err.value)


@pytest.mark.parametrize("where", ["vecnormalize", "zip"])
def test_the_payloads_are_real(tmp_path, run, where):
    """The control: with --allow-pickle on the pickle-only folder, the payload does run (so the
    tests above would see a marker if anything unpickled it)."""
    folder = _copy(run, tmp_path)
    for name in (SAFE_FILE, WEIGHTS_FILE, STATS_FILE):
        (folder / name).unlink()
    marker = tmp_path / "marker"
    (_evil_vecnormalize if where == "vecnormalize" else _evil_zip)(folder, marker)
    try:
        load_policy(folder, allow_pickle=True)
    except ConfigError:
        pass  # the payload's return value is no VecNormalize / space: refused after it ran
    assert marker.exists()


@pytest.mark.slow
def test_evaluate_renders_a_users_policy(tmp_path, capsys):
    """evaluate --video: the first episode of a policy folder as an mp4 (MuJoCo, off-screen)."""
    import imageio.v3 as iio

    from formation_mj.resources import shipped_policy_path

    folder = shipped_policy_path("ppo_tracking").parent
    video = tmp_path / "episode.mp4"
    code = cli.main(["evaluate", str(folder), "--episodes", "1", "--out", str(tmp_path / "e.json"),
                     "--video", str(video)])
    assert code == 0, capsys.readouterr().err
    frames = iio.imread(video)
    assert len(frames) > 300 and float(frames[len(frames) // 2].std()) > 5.0
    assert json.loads((tmp_path / "e.json").read_text())["video"] == str(video)


@pytest.mark.parametrize("config, words", [
    ('["tracking"]', "expected a JSON object"),
    ('{"env_name": 5}', "env_name: expected a task name"),
    ('{"env_name": "tracking", "env_kwargs": [1]}', "env_kwargs: expected a JSON object"),
    ('{"env_name": "tra', "unreadable"),
])
def test_a_broken_train_config_is_one_line(tmp_path, capsys, run, config, words):
    """``train_config.json`` beside a policy (what evaluate rebuilds the env from): any other
    shape than an object with a task name and keywords is one line naming it, exit 2."""
    folder = _copy(run, tmp_path)
    (folder / "train_config.json").write_text(config)
    code = cli.main(["evaluate", str(folder), "--episodes", "1", "--out", str(tmp_path / "e.json")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"error: {folder / 'train_config.json'}") and words in err, err
    assert not (tmp_path / "e.json").exists()


def test_a_truncated_vecnormalize_pickle_is_one_line(tmp_path, capsys, run):
    """With --allow-pickle, a pickle-only folder whose vecnormalize.pkl was cut short."""
    folder = _copy(run, tmp_path)
    for name in (SAFE_FILE, WEIGHTS_FILE, STATS_FILE):
        (folder / name).unlink(missing_ok=True)
    path = folder / "vecnormalize.pkl"
    assert path.is_file()  # the run is trained with VecNormalize
    path.write_bytes(path.read_bytes()[:50])
    code = cli.main(["evaluate", str(folder), "--episodes", "1", "--allow-pickle",
                     "--out", str(tmp_path / "e.json")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "not VecNormalize statistics" in err, err
