"""Small-sample statistics for comparing policies episode by episode.

A comparison runs few episodes per cell (K = 2 … 20), so every figure comes with an interval:

- `bootstrap_mean` — the mean and its percentile-bootstrap interval: the sample resampled
  with replacement ``resamples`` times (default 2000) from a seeded generator, so the same
  numbers give the same interval on every machine and every run;
- `paired_difference` — the mean of the differences a_j − b_j of two policies on the same
  episodes j (same seeds: common random numbers), with its bootstrap interval. Pairing
  removes the between-episode variance both policies share (the start perturbation, the
  drawn conditions), so a difference far smaller than either policy's spread can still be
  told from zero;
- `wilson_interval` — a success rate and its Wilson score interval, which stays inside
  [0, 1] and is not degenerate at 0 or K successes (where the normal interval is [p, p]).

Missing values (NaN, None) are left out of every statistic (pairs with either side missing
are left out of a difference); ``n`` says how many were used. With n = 1 a bootstrap
interval is the single value; with n = 0 everything is NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import Iterable

import numpy as np

DEFAULT_RESAMPLES = 2000
DEFAULT_LEVEL = 0.95


@dataclass(frozen=True)
class Estimate:
    """A mean (or rate) with its interval [low, high] at ``level`` from ``n`` values."""

    mean: float
    low: float
    high: float
    n: int

    def excludes(self, value: float) -> bool:
        """Whether ``value`` lies outside [low, high] (False when the interval is NaN)."""
        return bool(self.n > 0 and (value < self.low or value > self.high))


def _clean(values: Iterable) -> np.ndarray:
    array = np.array([np.nan if v is None else float(v) for v in values], dtype=float)
    return array[np.isfinite(array)]


def _check(level: float, resamples: int) -> None:
    if not 0.0 < level < 1.0:
        raise ValueError(f"level {level!r} must be in (0, 1)")
    if isinstance(resamples, bool) or not isinstance(resamples, int) or resamples < 1:
        raise ValueError(f"resamples {resamples!r} must be a positive integer")


def bootstrap_mean(values: Iterable, level: float = DEFAULT_LEVEL,
                   resamples: int = DEFAULT_RESAMPLES, seed: int = 0) -> Estimate:
    """Mean of ``values`` and its percentile-bootstrap interval (seeded: reproducible)."""
    _check(level, resamples)
    x = _clean(values)
    n = int(x.size)
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    mean = float(np.mean(x))
    if n == 1 or np.all(x == x[0]):
        return Estimate(mean, mean, mean, n)
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, n, size=(resamples, n))].mean(axis=1)
    alpha = (1.0 - level) / 2.0
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return Estimate(mean, float(low), float(high), n)


def paired_difference(a: Iterable, b: Iterable, level: float = DEFAULT_LEVEL,
                      resamples: int = DEFAULT_RESAMPLES, seed: int = 0) -> Estimate:
    """Mean of a_j − b_j over the pairs where both are known, with its bootstrap interval.
    ``a`` and ``b`` must be aligned episode by episode (same seeds, same order)."""
    a = np.array([np.nan if v is None else float(v) for v in a], dtype=float)
    b = np.array([np.nan if v is None else float(v) for v in b], dtype=float)
    if a.shape != b.shape:
        raise ValueError(f"paired samples differ in length: {a.size} and {b.size}")
    return bootstrap_mean(a - b, level, resamples, seed)


def wilson_interval(successes: int, n: int, level: float = DEFAULT_LEVEL) -> Estimate:
    """Rate successes/n and its Wilson score interval (NaN for n = 0)."""
    if n < 0 or not 0 <= successes <= max(n, 0):
        raise ValueError(f"bad counts: {successes} successes of {n}")
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    z = NormalDist().inv_cdf(0.5 + level / 2.0)
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denominator
    low = 0.0 if successes == 0 else max(0.0, centre - half)  # exact ends, no rounding dust
    high = 1.0 if successes == n else min(1.0, centre + half)
    return Estimate(p, low, high, n)


def rate(values: Iterable, level: float = DEFAULT_LEVEL) -> Estimate:
    """`wilson_interval` of booleans (None / NaN left out)."""
    x = _clean(values)
    return wilson_interval(int(np.sum(x != 0)), int(x.size), level)
