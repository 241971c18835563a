"""Small-sample statistics for comparing policies episode by episode.

A comparison runs few episodes per cell (K = 5 … 20) and, for a learned policy, a few
training seeds (S = 3 … 5), so every figure comes with an interval, and the intervals must
hold at those counts. What is used, and why (each measured by simulation in
``tests/test_stats.py``; 95 % nominal):

- **Means** — `mean_interval`: Student's t on the episodes with Hall's (1992) cubic
  correction for skewness: the studentized mean T = √n (x̄ − μ)/s is mapped through
  g(T) = T + γ̂T²/(3√n) + γ̂²T³/(27n) + γ̂/(6√n) (γ̂ the sample skewness), which removes the
  first-order skewness term of T's Edgeworth expansion; g is monotone, so the interval is
  {μ : |g(T(μ))| ≤ t_{n−1, 0.975}}, in closed form (below 5 episodes the skewness estimate
  is too noisy and plain t is used). Plain t covers a skewed (gamma, shape 2)
  mean 91.4 % at n = 5 and 92.5 % at n = 10; the corrected interval 93.3 % and 94.2 %, and
  the normal case stays at 95 %. (The percentile bootstrap this module used before covers
  83 % at n = 5; scipy's BCa 83 % at n = 5 and 90 % at n = 10, normal data.)
- **Paired differences** — `difference`: Student's t on the episode-wise differences
  a_j − b_j (same seeds: common random numbers, so the between-episode variance both
  policies share cancels), with its two-sided p-value. No skewness correction here: the
  difference of two policies' errors is far less skewed than either, and the noisy skewness
  estimate of 10 differences made equal policies look different (6.2 % of cells with a false
  mark with it, 3.9 % without; a skewed pair's difference is still covered 95 %).
- **Policy families** (a learned policy trained with S seeds, each run on the same K
  episodes): the values form an S × K crossed design (seed effect, episode effect, residual).
  The grand mean's variance is σ_seed²/S + (σ_episode² + σ_residual²/S)/K; it is estimated by
  the variance of the per-episode means over seeds (the episode part) plus the seed part
  var(seed means)/S − MS_residual/(KS) of the two-way layout (dropped when not positive),
  with Satterthwaite's degrees of freedom over the three terms (no skewness correction; never
  fewer than the smallest df of its positive terms: with the negative residual term the
  approximation can collapse towards 0 when the parts nearly cancel) —
  but never more than the seeds' S − 1 when the seed part is the larger: estimated from
  three seeds it is itself uncertain, and Satterthwaite alone covered 92 % at a seed sd twice
  the episode sd. With S = 1 this is exactly the paired/one-sample t. Measured at S = 3,
  K = 10 (episode sd 1, residual sd 0.5), seed sd 0 / 0.25 / 0.5 / 1 / 2: 95 / 95 / 96 / 95 /
  95 %. A difference involving a family takes the seeds' degrees of freedom whenever a seed
  part shows (equal policies, two of them families: 5.2 % of cells with a false mark with the rule
  above, 2.9 % with this one). rliable's and marl-eval's stratified bootstrap (seeds, then
  episodes within a seed) covers 77 % at seed sd 1 (measured in the test).
- **Rates** — `rate_interval`: Wilson's score interval (inside [0, 1], not degenerate at 0
  or K successes); for a family, at the effective sample size N/deff, the design effect
  deff ≥ 1 from the crossed design's variance. Paired rates of two single policies are
  compared by the exact McNemar test (`mcnemar`), families by the design-based t.
- **Multiplicity** — `holm`: Holm's step-down adjustment over the comparisons a cell makes,
  so that among equal policies a false "better" mark appears in at most 5 % of cells.

Missing values (NaN, None) are left out: a failed episode has no error metric, and a pair
with either side missing is left out of a difference; ``n`` says how many were used. With
fewer than two values an interval is NaN (nothing can be said), with n = 0 everything is.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as _scipy

DEFAULT_LEVEL = 0.95


@dataclass(frozen=True)
class Estimate:
    """A mean (or rate, or difference) with its interval [low, high] at ``level`` from ``n``
    values (episodes; for a family all its seeds' episodes), ``seeds`` the training seeds
    behind them, ``p`` the two-sided p-value against 0 (differences only) and ``df`` the t
    interval's degrees of freedom (NaN for Wilson)."""

    mean: float
    low: float
    high: float
    n: int
    seeds: int = 1
    p: float = math.nan
    df: float = math.nan

    def excludes(self, value: float) -> bool:
        """Whether ``value`` lies outside [low, high] (False when the interval is NaN)."""
        return bool(self.n > 0 and (value < self.low or value > self.high))


NAN = Estimate(math.nan, math.nan, math.nan, 0, 0)


def _check(level: float) -> None:
    if not 0.0 < level < 1.0:
        raise ValueError(f"level {level!r} must be in (0, 1)")


def as_matrix(values) -> np.ndarray:
    """Values as a float matrix [S, K] (seeds × episodes; a flat list is one seed), None and
    non-finite values as NaN."""
    rows = values if (len(values) and isinstance(values[0], (list, tuple, np.ndarray))) else [values]
    matrix = np.array([[np.nan if v is None else float(v) for v in row] for row in rows], dtype=float)
    matrix[~np.isfinite(matrix)] = np.nan
    return matrix


@dataclass(frozen=True)
class _Parts:
    """The pieces of a design-based interval: mean, standard error, degrees of freedom,
    the skewness of the per-episode values and their number."""

    mean: float
    se: float
    df: float
    skew: float
    n_episodes: int
    n: int
    seeds: int


def _seed_components(matrix: np.ndarray) -> list[tuple[float, float]]:
    """The seed part of the grand mean's variance of an S × K matrix with NaNs, as
    Satterthwaite components (value, degrees of freedom): var(seed means)/S with S − 1 and
    −MS_residual/(K̄ S) with the residual's — their sum estimates σ²_seed/S; [] with fewer
    than two seeds or when the estimate is not positive (no seed effect shown)."""
    used = matrix[np.isfinite(matrix).any(axis=1)]
    s = len(used)
    if s < 2:
        return []
    with warnings.catch_warnings():  # an episode no seed completed is a NaN column: expected
        warnings.simplefilter("ignore", RuntimeWarning)
        seed_means = np.nanmean(used, axis=1)
        episode_means = np.nanmean(used, axis=0)
    grand = float(np.nanmean(used))
    residual = used - seed_means[:, None] - episode_means[None, :] + grand
    finite = np.isfinite(residual)
    episodes = int(finite.any(axis=0).sum())
    dof = max(int(finite.sum()) - s - episodes + 1, 1)
    ms_residual = float(np.nansum(residual ** 2)) / dof
    per_seed = float(finite.sum(axis=1).mean())
    between = float(np.var(seed_means, ddof=1)) / s
    within = ms_residual / (per_seed * s)
    if between <= within:
        return []
    return [(between, float(s - 1)), (-within, float(dof))]


def _episode_values(matrix: np.ndarray) -> np.ndarray:
    """[K'] the per-episode means over seeds, episodes with no value left out."""
    keep = np.isfinite(matrix).any(axis=0)
    if not keep.any():
        return np.zeros(0)
    with np.errstate(all="ignore"):
        return np.nanmean(matrix[:, keep], axis=0)


def _skewness(x: np.ndarray) -> float:
    centred = x - x.mean()
    m2 = float(np.mean(centred ** 2))
    return 0.0 if m2 <= 0 else float(np.mean(centred ** 3)) / m2 ** 1.5


def _satterthwaite(components: Sequence[tuple[float, float]]) -> float:
    total = sum(c for c, _ in components)
    denominator = sum(c * c / d for c, d in components if c != 0 and math.isfinite(d))
    return total * total / denominator if denominator > 0 else math.inf


def _parts(episode_values: np.ndarray, seed_terms: Sequence[tuple[float, float]], n: int, seeds: int,
           skew: bool = False, seed_df: bool = False) -> _Parts:
    """The interval's pieces; ``skew``: correct for the values' skewness (single-policy
    means only); ``seed_df``: with any seed part, at most the seeds' degrees of freedom
    (differences involving a family; module docstring)."""
    k = len(episode_values)
    if k == 0:
        return _Parts(math.nan, math.nan, math.nan, 0.0, 0, n, seeds)
    mean = float(episode_values.mean())
    if k < 2:
        return _Parts(mean, math.nan, math.nan, 0.0, k, n, seeds)
    episode_term = (float(np.var(episode_values, ddof=1)) / k, float(k - 1))
    components = [episode_term, *seed_terms]
    se = math.sqrt(sum(c for c, _ in components))
    # Satterthwaite's df of a sum with a negative part (the residual correction) can fall far
    # below every part's own df when the parts nearly cancel (0.3 seen: a ±30× interval for a
    # mean known to 1 %); a sum of positive parts never has fewer than the smallest of theirs.
    df = max(min(_satterthwaite(components), 1e6), min(d for c, d in components if c > 0)) if se > 0 \
        else float(k - 1)
    seed_part = sum(c for c, _ in seed_terms)
    if seed_terms and (seed_df or seed_part >= episode_term[0]):  # the seeds' own few degrees of freedom
        df = min(df, min(d for c, d in seed_terms if c > 0))
    return _Parts(mean, se, df, _skewness(episode_values) if skew else 0.0, k, n, seeds)


# Below this many episodes the sample skewness is too noisy to correct for: plain t.
MIN_SKEW_EPISODES = 5


def _skew_used(parts: _Parts) -> float:
    return parts.skew if parts.n_episodes >= MIN_SKEW_EPISODES else 0.0


def _hall_interval(parts: _Parts, level: float) -> tuple[float, float]:
    """Hall's skewness-corrected t interval (module docstring) from the parts (plain t with
    fewer than `MIN_SKEW_EPISODES` episodes)."""
    if not math.isfinite(parts.se):
        return math.nan, math.nan
    if parts.se == 0.0:
        return parts.mean, parts.mean
    q = float(_scipy.t.ppf(0.5 + level / 2.0, parts.df))
    root = math.sqrt(parts.n_episodes)
    skew = _skew_used(parts)
    a = skew / (3.0 * root)
    b = skew / (6.0 * root)

    def inverse(y: float) -> float:  # g⁻¹(y), g(t) = ((1 + a t)³ − 1)/(3a) + b
        if abs(a) < 1e-12:
            return y - b
        return (math.copysign(abs(1.0 + 3.0 * a * (y - b)) ** (1.0 / 3.0), 1.0 + 3.0 * a * (y - b)) - 1.0) / a

    t_low, t_high = inverse(-q), inverse(q)
    return parts.mean - t_high * parts.se, parts.mean - t_low * parts.se


def _p_value(parts: _Parts) -> float:
    """Two-sided p-value of mean 0 by the same corrected statistic as the interval: 0 lies
    outside the level-L interval exactly when p < 1 − L."""
    if not math.isfinite(parts.mean) or not math.isfinite(parts.se):
        return math.nan
    if parts.se == 0.0:
        return 1.0 if parts.mean == 0.0 else 0.0
    t = parts.mean / parts.se
    skew, root = _skew_used(parts), math.sqrt(parts.n_episodes)
    g = t + skew * t * t / (3.0 * root) + skew ** 2 * t ** 3 / (27.0 * parts.n_episodes) + skew / (6.0 * root)
    return float(min(1.0, 2.0 * _scipy.t.sf(abs(g), parts.df)))


def mean_interval(values, level: float = DEFAULT_LEVEL) -> Estimate:
    """The mean of ``values`` — a list (one seed) or an S × K matrix (a family: row s seed s,
    column j episode j) — and its interval (module docstring). ``mean`` is the mean of the
    per-episode means (for one seed: the plain mean)."""
    _check(level)
    matrix = as_matrix(values)
    n = int(np.isfinite(matrix).sum())
    seeds = int(np.isfinite(matrix).any(axis=1).sum())
    components = _seed_components(matrix)
    parts = _parts(_episode_values(matrix), components, n, seeds, skew=seeds <= 1)
    low, high = _hall_interval(parts, level)
    return Estimate(parts.mean, low, high, n, seeds, math.nan, parts.df)


def difference(a, b, level: float = DEFAULT_LEVEL) -> Estimate:
    """Mean difference a − b over the episodes both have a value for (episode j of ``a``
    paired with episode j of ``b``: same seed), its interval and two-sided p-value. ``a`` and
    ``b`` are lists or S × K matrices (families: per-episode means over seeds are paired, and
    each side's seed variance component is added, module docstring)."""
    _check(level)
    ma, mb = as_matrix(a), as_matrix(b)
    if ma.shape[1] != mb.shape[1]:
        raise ValueError(f"paired samples differ in length: {ma.shape[1]} and {mb.shape[1]} episodes")
    both = np.isfinite(ma).any(axis=0) & np.isfinite(mb).any(axis=0)
    with np.errstate(all="ignore"):
        diffs = ((np.nanmean(ma[:, both], axis=0) - np.nanmean(mb[:, both], axis=0)) if both.any()
                 else np.zeros(0))
    seeds = int(np.isfinite(ma).any(axis=1).sum())
    n = int(both.sum())
    parts = _parts(diffs, _seed_components(ma[:, both]) + _seed_components(mb[:, both]), n, seeds,
                   seed_df=True)
    low, high = _hall_interval(parts, level)
    return Estimate(parts.mean, low, high, n, seeds, _p_value(parts), parts.df)


def wilson_interval(successes: float, n: float, level: float = DEFAULT_LEVEL) -> Estimate:
    """Rate successes/n and its Wilson score interval (NaN for n = 0). ``n`` may be an
    effective (non-integer) sample size."""
    _check(level)
    if n < 0 or not 0 <= successes <= max(n, 0) + 1e-9:
        raise ValueError(f"bad counts: {successes} successes of {n}")
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0, 0)
    z = float(_scipy.norm.ppf(0.5 + level / 2.0))
    p = min(successes / n, 1.0)
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denominator
    low = 0.0 if p == 0.0 else max(0.0, centre - half)  # exact ends, no rounding dust
    high = 1.0 if p == 1.0 else min(1.0, centre + half)
    return Estimate(p, low, high, int(round(n)))


def rate_interval(values, level: float = DEFAULT_LEVEL) -> Estimate:
    """The rate of 0/1 ``values`` (a list, or an S × K matrix for a family) and its Wilson
    interval; for a family at the effective sample size N/deff (module docstring)."""
    matrix = as_matrix(values)
    finite = matrix[np.isfinite(matrix)]
    n = int(finite.size)
    seeds = int(np.isfinite(matrix).any(axis=1).sum())
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0, 0)
    p = float(np.mean(finite != 0))
    effective = float(n)
    if seeds >= 2 and 0.0 < p < 1.0:
        parts = _parts(_episode_values(matrix), _seed_components(matrix), n, seeds)
        if math.isfinite(parts.se):
            deff = max(parts.se ** 2 / (p * (1.0 - p) / n), 1.0)
            effective = n / deff
    est = wilson_interval(p * effective, effective, level)
    return Estimate(p, est.low, est.high, n, seeds)


def mcnemar(a: Iterable, b: Iterable) -> float:
    """Exact two-sided McNemar p-value of paired 0/1 outcomes (pairs with a missing side
    left out): the binomial test of the discordant pairs; 1.0 without any."""
    x, y = as_matrix(list(a))[0], as_matrix(list(b))[0]
    if x.shape != y.shape:
        raise ValueError(f"paired samples differ in length: {x.size} and {y.size}")
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep] != 0, y[keep] != 0
    only_a, only_b = int(np.sum(x & ~y)), int(np.sum(~x & y))
    if only_a + only_b == 0:
        return 1.0
    return float(_scipy.binomtest(only_a, only_a + only_b, 0.5).pvalue)


def rate_difference(a, b) -> Estimate:
    """Paired difference of two 0/1 outcomes, rate(a) − rate(b) over the pairs, with its
    p-value: exact McNemar for two single policies, the design-based t for families."""
    ma, mb = as_matrix(a), as_matrix(b)
    if len(ma) == 1 and len(mb) == 1:
        both = np.isfinite(ma[0]) & np.isfinite(mb[0])
        d = (ma[0][both] != 0).astype(float) - (mb[0][both] != 0).astype(float)
        mean = float(d.mean()) if d.size else math.nan
        return Estimate(mean, math.nan, math.nan, int(both.sum()), 1, mcnemar(ma[0], mb[0]))
    return difference((ma != 0).astype(float) + np.where(np.isfinite(ma), 0.0, np.nan),
                      (mb != 0).astype(float) + np.where(np.isfinite(mb), 0.0, np.nan))


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (NaN stays NaN and takes no part)."""
    order = [i for i in np.argsort(p_values, kind="stable") if math.isfinite(p_values[i])]
    m = len(order)
    adjusted = [math.nan] * len(p_values)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * float(p_values[i])))
        adjusted[i] = running
    return adjusted
