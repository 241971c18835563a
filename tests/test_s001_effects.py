"""Seed 001 §4.2.2 on the kinematic backend, through the scenario runner: packet loss and
missing encoder ticks against the l–ψ and l–l formations. Errors are measured on the TRUE
poses (the controllers see messages and odometry)."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from formation_mj.pipeline.runner import run
from formation_mj.pipeline.scenario import scenario_from_dict

ENVS = Path(__file__).resolve().parent.parent / "envs"
C = 0.1  # the controllers' offset c [m] in both scenario files


def scenario(name: str, effects: dict, seed: int = 0):
    data = tomllib.loads((ENVS / f"{name}.toml").read_text())
    data["effects"], data["seed"] = copy.deepcopy(effects), seed
    return scenario_from_dict(data, f"{name}.toml")


def offset_points(pose: np.ndarray, robot: int) -> np.ndarray:
    return pose[:, robot, :2] + C * np.stack([np.cos(pose[:, robot, 2]), np.sin(pose[:, robot, 2])], axis=1)


def lpsi_place_error(records) -> np.ndarray:
    """[T] worst distance of a follower's offset point from its place l^d, ψ^d behind the
    leader (robot 0): followers 1 (0.3 m, 210°) and 2 (0.3 m, 150°) of envs/s001_lpsi.toml."""
    pose = records["pose"]
    errors = []
    for follower, l_d, psi_d in ((1, 0.3, 210.0), (2, 0.3, 150.0)):
        angle = pose[:, 0, 2] + np.radians(psi_d)
        place = pose[:, 0, :2] + l_d * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        errors.append(np.linalg.norm(offset_points(pose, follower) - place, axis=1))
    return np.max(errors, axis=0)


def ll_length_error(records) -> np.ndarray:
    """[T] worst |l13 − 0.3|, |l23 − 0.4| of envs/s001_ll.toml (follower 2, leaders 0 and 1)."""
    pose = records["pose"]
    point = offset_points(pose, 2)
    return np.maximum(np.abs(np.linalg.norm(point - pose[:, 0, :2], axis=1) - 0.3),
                      np.abs(np.linalg.norm(point - pose[:, 1, :2], axis=1) - 0.4))


def rms_last_half(records, error) -> float:
    t = records["t"]
    return float(np.sqrt(np.mean(error[t >= t[-1] / 2] ** 2)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lpsi_on_a_curving_leader_tolerates_80_percent_loss_and_fails_at_90(seed):
    """Seed 001: stable unless the loss is very high ("beyond 80 %"). Measured at 10 Hz on the
    v = 0.1 m/s, ω = 0.1 rad/s leader, RMS place error over the last half (seeds 0-2):
    0 % 0.000 m, 50 % 0.016-0.017, 80 % 0.047-0.053, 90 % 0.95-1.74, 95 % 0.9-2.2."""
    rms = {}
    for loss in (0.0, 0.5, 0.8, 0.9):
        result = run(scenario("s001_lpsi", {"controller_rate": 10.0, "message_loss": loss}, seed),
                     progress=False, verbose=False)
        rms[loss] = rms_last_half(result.records, lpsi_place_error(result.records))
    assert rms[0.0] < 0.005
    assert rms[0.5] < 0.04  # still converges at 50 % loss
    assert rms[0.8] < 0.12  # and at 80 %
    assert rms[0.9] > 0.4  # beyond 80 %: the formation is lost


@pytest.mark.slow
def test_more_loss_slows_the_ll_formation():
    """Mean length error over the first 20 s, averaged over 4 seeds (measured: 0 % 0.021 m,
    25 % 0.021, 50 % 0.027, 75 % 1.5)."""
    mean_error = {}
    for loss in (0.0, 0.5, 0.75):
        errors = []
        for seed in range(4):
            result = run(scenario("s001_ll", {"controller_rate": 10.0, "message_loss": loss}, seed),
                         progress=False, verbose=False)
            t = result.records["t"]
            errors.append(float(np.mean(ll_length_error(result.records)[t < 20.0])))
        mean_error[loss] = np.mean(errors)
    assert mean_error[0.5] > 1.1 * mean_error[0.0]
    assert mean_error[0.75] > 10 * mean_error[0.5]


@pytest.mark.slow
def test_missing_ticks_ruin_the_lpsi_formation_that_exact_encoders_keep():
    """Seed 001 Fig. 4.7: 10 % of the samples lose 1 tick (left) and 2 ticks (right). Measured
    with 1024 ticks per revolution: worst true place error over the last half 0.0008 m with
    exact encoders, 0.13 m with missing ticks (and growing), 0 on the truth."""
    exact = run(scenario("s001_lpsi", {"odometry": {"ticks_per_rev": 1024}}), progress=False, verbose=False)
    faulty = run(scenario("s001_lpsi", {"odometry": {"ticks_per_rev": 1024, "missing_rate": [0.1, 0.1],
                                                      "missing_size": [1, 2]}}),
                 progress=False, verbose=False)
    truth = run(scenario("s001_lpsi", {}), progress=False, verbose=False)
    t = truth.records["t"]
    late = t >= t[-1] / 2
    assert lpsi_place_error(truth.records)[late].max() < 1e-3
    assert lpsi_place_error(exact.records)[late].max() < 0.003
    ruined = lpsi_place_error(faulty.records)[late]
    assert ruined.max() > 0.1 and ruined[-1] > 0.05
