"""formation-mj train --seeds: one run per seed through the task engine of the comparisons,
the same runs in this process, on local processes and on Ray."""

from __future__ import annotations

import json

import numpy as np
import pytest

from formation_mj import cli
from formation_mj.rl.training import load_policy, train_seeds

QUICK = dict(n_envs=2, env_kwargs={"backend": "kinematic", "max_cycles": 20}, checkpoint_every=10**6)


def _fingerprint(folder):
    """The learning curve and the actions of the trained policy on fixed observations."""
    policy = load_policy(folder / "model.zip")
    obs = np.random.default_rng(0).uniform(-1, 1, (8, policy.observation_space.shape[0])).astype(np.float32)
    return (folder / "learning_curve.csv").read_text(), policy.predict(obs, deterministic=True)[0]


@pytest.mark.slow
def test_seeds_in_this_process_and_on_processes_are_the_same_runs(tmp_path):
    local = train_seeds("transport", 400, tmp_path / "local", [0, 1], **QUICK)
    spawned = train_seeds("transport", 400, tmp_path / "spawned", [0, 1], parallel=2, **QUICK)
    assert [r["seed"] for r in local] == [0, 1] == [r["seed"] for r in spawned]
    for seed in (0, 1):
        a = _fingerprint(tmp_path / "local" / f"seed_{seed}")
        b = _fingerprint(tmp_path / "spawned" / f"seed_{seed}")
        assert a[0] == b[0] and np.array_equal(a[1], b[1])
    assert not np.array_equal(_fingerprint(tmp_path / "local" / "seed_0")[1],
                              _fingerprint(tmp_path / "local" / "seed_1")[1])
    summary = json.loads((tmp_path / "local" / "seeds.json").read_text())
    assert ([r["timesteps"] for r in summary] == [r["timesteps"] for r in local]
            and summary[0]["timesteps"] >= 400)


@pytest.mark.slow
def test_seeds_on_ray_are_the_same_runs(tmp_path):
    ray = pytest.importorskip("ray")
    local = tmp_path / "local"
    train_seeds("transport", 400, local, [3], **QUICK)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        train_seeds("transport", 400, tmp_path / "ray", [3], ray="auto", **QUICK)
    finally:
        ray.shutdown()
    a, b = _fingerprint(local / "seed_3"), _fingerprint(tmp_path / "ray" / "seed_3")
    assert a[0] == b[0] and np.array_equal(a[1], b[1])


def test_bad_seed_options_are_refused(tmp_path, capsys):
    out = tmp_path / "out"
    for args, field in ((["--seeds", "0,x"], "--seeds"), (["--seeds", "1,1"], "seeds"),
                        (["--seeds", "0,1", "--parallel", "2", "--ray"], "--parallel"),
                        (["--seeds", "0", "--resume"], "--resume")):
        assert cli.main(["train", "transport", "--backend", "kinematic", "--timesteps", "100",
                         "--out", str(out), *args]) == 2
        assert field in capsys.readouterr().err
    assert not out.exists()
