"""Settling-time definition of formation_mj.pipeline.metrics on error curves of known shape."""

import numpy as np
import pytest

from formation_mj.pipeline.metrics import settling_time

T = np.linspace(0.0, 100.0, 1001)


def test_converging_error_settles_where_it_enters_its_ultimate_band():
    error = 0.16 + 2.0 * np.exp(-T / 5.0)  # lags by 0.16 m in the end, like seed 000's D*
    settle = settling_time(T, error)
    # band = 1.05 * 0.16 (the last half's max, practically 0.16): 2 exp(-t/5) <= 0.008
    assert settle == pytest.approx(-5.0 * np.log(0.008 / 2.0), abs=0.11)


def test_growing_error_never_settles():
    assert settling_time(T, 0.06 + 0.004 * T) is None


def test_flat_error_inside_the_band_settles_at_once():
    assert settling_time(T, np.full_like(T, 0.02)) == 0.0


def test_run_level_times_name_both_bands():
    """One robot converges into 5 cm, the other lags by 0.16 m for good: the run settles into
    its final band, but never comes within 5 cm (the demo's case)."""
    from formation_mj.pipeline.metrics import compute_metrics

    err = np.stack([2.0 * np.exp(-T / 5.0), 0.16 + 2.0 * np.exp(-T / 5.0)], axis=1)
    target = np.zeros((len(T), 2, 2))
    pose = np.zeros((len(T), 2, 3))
    pose[..., 0] = err
    m = compute_metrics({"t": T, "pose": pose, "target": target, "cmd": np.zeros((len(T), 2, 2)),
                         "vel": np.zeros((len(T), 2, 2))})
    first, second = m["robots"]
    assert first["time_to_5cm"] == pytest.approx(-5.0 * np.log(0.05 / 2.0), abs=0.11)
    assert second["time_to_5cm"] is None and m["time_to_5cm"] is None
    assert m["settling_band"] == second["settling_band"] == pytest.approx(1.05 * 0.16, rel=1e-3)
    assert m["settling_time"] == max(first["settling_time"], second["settling_time"])
