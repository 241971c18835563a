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
