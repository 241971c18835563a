"""The comparison's statistics hold at the episode counts people use: coverage and false
marks measured by simulation with the project's own functions (formation_mj.studies.stats and
formation_mj.studies.verdicts), against nominal 95 % / 5 %.

Figures at the seeds below (printed with -s): Hall-corrected t on gamma(2) data 0.937 (n = 5)
and 0.943 (n = 10), normal 0.95; the percentile bootstrap the comparison used before 0.83 on
normal data at n = 5; a family of 3 seeds × 10 episodes 0.94-0.96, the stratified (seeds,
then episodes) bootstrap 0.77; three equal policies: a false mark in 4.0 % of cells (2.9 %
with two of them families of 3 seeds).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation_mj.studies import stats
from formation_mj.studies.verdicts import METRIC_BY_NAME, CellVerdicts

REPS = 3000


def _coverage(draw, truth: float, interval, reps: int = REPS) -> float:
    hits = 0
    for _ in range(reps):
        est = interval(draw())
        hits += est.low <= truth <= est.high
    return hits / reps


@pytest.mark.parametrize("n", [5, 10])
@pytest.mark.parametrize("name", ["normal", "gamma2"])
def test_mean_interval_covers(name, n):
    rng = np.random.default_rng(100 + n)
    draw, truth = {"normal": (lambda: rng.normal(0.2, 0.05, n), 0.2),
                   "gamma2": (lambda: rng.gamma(2.0, 0.05, n), 0.1)}[name]
    coverage = _coverage(draw, truth, stats.mean_interval)
    print(f"{name} n={n}: coverage {coverage:.3f}")
    assert coverage >= 0.93
    assert coverage <= 0.975  # not bought by intervals far too wide


@pytest.mark.parametrize("n", [5, 10])
def test_paired_difference_covers_skewed_differences(n):
    """Two policies on the same episodes: a shared episode effect (it cancels in the pair)
    and a skewed policy-specific part."""
    rng = np.random.default_rng(7 + n)

    def draw():
        episode = rng.normal(0.0, 1.0, n)
        return episode + rng.gamma(2.0, 0.1, n), episode + rng.gamma(2.0, 0.05, n)

    hits = 0
    for _ in range(REPS):
        a, b = draw()
        est = stats.difference(a, b)
        hits += est.low <= 0.1 <= est.high  # E[a − b] = 0.2 − 0.1
    assert hits / REPS >= 0.93


def test_percentile_bootstrap_would_fail_this_test():
    """The reason for the change: the percentile bootstrap (2000 resamples) undercovers at
    n = 5 on normal data, so the coverage test above can fail."""
    rng = np.random.default_rng(3)

    def bootstrap(x):
        means = x[rng.integers(0, len(x), (2000, len(x)))].mean(axis=1)
        low, high = np.quantile(means, [0.025, 0.975])
        return stats.Estimate(float(x.mean()), float(low), float(high), len(x))

    coverage = _coverage(lambda: rng.normal(0.0, 1.0, 5), 0.0, bootstrap, reps=1500)
    print(f"percentile bootstrap n=5: {coverage:.3f}")
    assert coverage < 0.9


def _family(rng, seeds: int = 3, episodes: int = 10, seed_sd: float = 1.0):
    return (1.0 + rng.normal(0, seed_sd, (seeds, 1)) + rng.normal(0, 1.0, (1, episodes))
            + rng.normal(0, 0.5, (seeds, episodes)))


@pytest.mark.parametrize("seed_sd", [0.0, 0.5, 1.0])
def test_family_interval_covers_over_seeds_and_episodes(seed_sd):
    """3 seeds x 10 episodes, the seed effect up to the episode effect's size (at twice its
    size the coverage is 0.92: stats' docstring)."""
    rng = np.random.default_rng(11)
    coverage = _coverage(lambda: _family(rng, seed_sd=seed_sd), 1.0, stats.mean_interval, reps=2000)
    print(f"family 3x10, seed sd {seed_sd}: {coverage:.3f}")
    assert coverage >= 0.93


def test_stratified_bootstrap_undercovers_families():
    """rliable's stratified bootstrap (resample seeds, then episodes within a seed) at 3
    seeds: far below 95 %, which is why families get the design-based t."""
    rng = np.random.default_rng(12)

    def stratified(x):
        s, k = x.shape
        pick_s = rng.integers(0, s, (1000, s))
        pick_e = rng.integers(0, k, (1000, s, k))
        means = x[pick_s[:, :, None], pick_e].mean(axis=(1, 2))
        low, high = np.quantile(means, [0.025, 0.975])
        return stats.Estimate(float(x.mean()), float(low), float(high), x.size)

    coverage = _coverage(lambda: _family(rng), 1.0, stratified, reps=1000)
    print(f"stratified bootstrap 3x10: {coverage:.3f}")
    assert coverage < 0.85


def _rows(values, successes=None, seeds=None):
    """Episode rows of one policy in one cell: an S x K matrix of rms_error values."""
    values = np.atleast_2d(values)
    rows = []
    for s, row in enumerate(values):
        for j, v in enumerate(row):
            ok = 1 if successes is None else int(successes[s][j])
            rows.append({"episode": j, "train_seed": None if seeds is None else seeds[s], "success": ok,
                         "rms_error": float(v) if ok else None, "horizon_s": 30.0, "time_to_5cm": None})
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("families", [False, True])
def test_equal_policies_get_no_mark_in_at_least_95_percent_of_cells(families):
    """Three equal policies (two learned, one analytical: three comparisons a cell), common
    random numbers between them: a false ✓ or ✗ on rms_error in at most 5 % of cells."""
    rng = np.random.default_rng(21 + families)
    metric = METRIC_BY_NAME["rms_error"]
    labels = ["A1", "L1", "L2"]
    learned = {"A1": False, "L1": True, "L2": True}
    marked, cells = 0, 1500 if families else 2500
    for _ in range(cells):
        episode = rng.gamma(4.0, 0.02, 10)
        by = {}
        for label in labels:  # a family's seeds differ by a random seed effect
            s = 3 if families and learned[label] else 1
            seed_effect = rng.normal(0, 0.01, (s, 1)) if s > 1 else 0.0
            by[label] = _rows(episode[None, :] + seed_effect + rng.gamma(2.0, 0.005, (s, 10)),
                              seeds=list(range(s)) if s > 1 else None)
        verdicts = CellVerdicts(by, labels, learned, 10)
        marked += any(v["verdict"] != "same" for v in verdicts.pair_verdicts(metric))
    rate = marked / cells
    print(f"false marks ({'families' if families else 'single seeds'}): {rate:.3f}")
    assert rate <= 0.05


def test_a_policy_that_fails_more_is_never_marked_better():
    """L1 has the lower error on the episodes it finished but finished 3 of 10 against 10 of
    10: its ✓ is withheld and it is not best."""
    metric = METRIC_BY_NAME["rms_error"]
    a = _rows(np.full(10, 0.2) + np.linspace(0, 0.01, 10))
    fails = [[1, 1, 1, 0, 0, 0, 0, 0, 0, 0]]
    l1 = _rows(np.full(10, 0.02) + np.linspace(0, 0.001, 10), successes=fails)
    verdicts = CellVerdicts({"A1": a, "L1": l1}, ["A1", "L1"], {"A1": False, "L1": True}, 10)
    (pair,) = verdicts.pair_verdicts(metric)
    assert pair["p_holm"] < 0.05 and pair["diff_mean"] < 0  # beyond chance on its own
    assert pair["verdict"] == "withheld"
    assert verdicts.best(metric) is None
    assert verdicts.best(METRIC_BY_NAME["success"]) == "A1"


def test_a_clearly_better_policy_is_marked():
    metric = METRIC_BY_NAME["rms_error"]
    base = np.linspace(0.0, 0.02, 10)
    verdicts = CellVerdicts({"A1": _rows(0.18 + base), "L1": _rows(0.03 + base * 1.1)}, ["A1", "L1"],
                            {"A1": False, "L1": True}, 10)
    assert verdicts.pair_verdicts(metric)[0]["verdict"] == "better"
    assert verdicts.best(metric) == "L1"


def test_holm_adjustment():
    assert stats.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    adjusted = stats.holm([0.2, math.nan, 0.01])
    assert (adjusted[0] == pytest.approx(0.2) and math.isnan(adjusted[1])
            and adjusted[2] == pytest.approx(0.02))


def test_wilson_and_mcnemar_edges():
    assert stats.wilson_interval(0, 10).low == 0.0
    assert stats.wilson_interval(10, 10).high == 1.0
    assert stats.mcnemar([1] * 10, [1] * 10) == 1.0
    assert stats.mcnemar([1] * 6 + [0] * 4, [0] * 10) == pytest.approx(2 * 0.5 ** 6)
    assert stats.mean_interval([]).n == 0 and math.isnan(stats.mean_interval([]).mean)
    one = stats.mean_interval([0.3])
    assert one.mean == 0.3 and math.isnan(one.low)


def test_a_withheld_mark_is_shown_on_the_side_that_earned_it():
    """The second policy of a pair fails more and has the lower error: the verdict reads
    worse_withheld for the first, and the report marks (✓) on the second, nothing on the first."""
    from formation_mj.studies.report import cell_marks

    metric = METRIC_BY_NAME["rms_error"]
    a = _rows(np.full(10, 0.2) + np.linspace(0, 0.01, 10))
    l1 = _rows(np.full(10, 0.02) + np.linspace(0, 0.001, 10), successes=[[1, 1, 1, 0, 0, 0, 0, 0, 0, 0]])
    verdicts = CellVerdicts({"L1": a, "L2": l1}, ["L1", "L2"], {"L1": True, "L2": True}, 10)
    (pair,) = verdicts.pair_verdicts(metric)
    assert pair["policy"] == "L1" and pair["verdict"] == "worse_withheld"
    names = {"L1": "L1", "L2": "L2"}
    assert cell_marks("L2", [pair], names) == "(✓)L1" and cell_marks("L1", [pair], names) == ""


def test_a_family_whose_seed_parts_nearly_cancel_keeps_a_sane_interval():
    """Energy [J] of three seeds on one cell of the comparison (docs/results/compare.md): the seed part of the
    variance is positive but almost cancelled by the residual correction, where
    Satterthwaite's df alone fell to 0.31 and gave [−324, 344] J around a mean of 10.1 J. The
    df is never below its positive parts' smallest (here the seeds' 2)."""
    energy = [[9.97, 9.83, 10.23, 10.4, 10.23, 10.14, 10.17, 10.07, 10.15, 9.85],
              [9.82, 9.47, 10.01, 9.63, 10.0, 9.98, 10.08, 9.86, 9.19, 10.56],
              [10.73, 12.17, 10.08, 9.58, 9.96, 10.14, 9.81, 10.13, 10.53, 9.59]]
    est = stats.mean_interval(energy)
    assert est.df >= 2.0
    assert 9.5 < est.low < est.mean < est.high < 10.7
