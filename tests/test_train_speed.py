"""benchmarks/train_speed.py measures what it says: its shares of a training run are shares
(the physics inside the env, the env inside training), over the copy-steps it ran."""

from __future__ import annotations

import pytest
from conftest import load_benchmark

pytest.importorskip("stable_baselines3")


@pytest.mark.slow
@pytest.mark.parametrize("task, agents", [("transport", 5), ("follow", 3)])
def test_the_shares_are_nested_and_the_steps_counted(task, agents):
    bench = load_benchmark("train_speed")
    r = bench.measure(task, copies=2, n_steps=32, rollouts=1)  # rollouts of whole mini-batches of 64
    assert r["agents"] == agents and r["copy_steps"] == 2 * 32
    assert 0.0 < r["physics_share"] < r["env_share"] < 1.0
    assert 0.0 < r["alone_physics_share"] < 1.0
    assert r["train_rate"] > 0 and r["alone_rate"] > 0
