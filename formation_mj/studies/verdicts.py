"""A comparison's statistics and verdicts: per-cell intervals, pairwise marks, the best policy.

Given the episode rows of a comparison (`formation_mj.studies.compare`), for every cell and metric:

- **estimates** (`cell_statistics`): each policy's mean (or rate) with its 95 % interval from
  `formation_mj.studies.stats` — over its episodes, and for a family of training seeds over seeds
  and episodes — with ``n`` (episodes used), ``seeds`` and the spread of the per-seed means;
- **pairwise verdicts** (`pair_verdicts`): each learned policy against each analytical one,
  and learned against learned (all pairs when there is no learned policy), by the paired
  difference over the episodes both have a value for (common random numbers), its p-value
  Holm-adjusted over the comparisons the cell makes for that metric. A pair's verdict, for
  its first policy, is ``better`` / ``worse`` when the adjusted p < 0.05, else ``same`` ("no
  difference shown"); on any metric but success itself the better one's mark is **withheld**
  when its success rate is below the other's beyond chance (unadjusted paired test,
  `formation_mj.studies.stats.rate_difference`) — ``withheld`` when the first policy was the
  better one, ``worse_withheld`` when the second was: a policy that fails more is not better,
  whatever its error over the episodes it finished;
- **best** (`best_policies`): the policy with the best mean that is better than every other
  one beyond chance (Holm over its comparisons), and whose success rate is below no other's
  beyond chance.

Which episodes count (`Metric.scope`): outcomes (success, drop, collision, return) over all
episodes; error and effort metrics over the **completed** episodes only (an episode that
ended early is a failure, counted in the success rate, not mixed into the errors).
``time_to_5cm`` is censored: a completed episode that never came within 5 cm counts as the
horizon (a restricted mean, a lower bound of its time), and ``reached_5cm`` gives how often it
came there.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from formation_mj.studies import stats

ALPHA = 0.05


@dataclass(frozen=True)
class Metric:
    """A per-episode metric: its column, unit, whether lower is better (None: neither), whether
    it is a 0/1 outcome (rates, Wilson intervals), which episodes it is over (``"all"`` or
    ``"completed"``) and what it is."""

    name: str
    unit: str
    lower_is_better: bool | None
    binary: bool = False
    scope: str = "completed"
    description: str = ""


METRICS: tuple[Metric, ...] = (
    Metric("success", "", False, True, "all", "the episode ran to its horizon: no collision, no flip, no "
                                              "divergence, box not dropped"),
    Metric("rms_error", "m", True, description="RMS place error over the second half of the horizon "
                                               "(all robots), completed episodes"),
    Metric("max_error", "m", True, description="max place error over the second half of the horizon, "
                                               "completed episodes"),
    Metric("time_to_5cm", "s", True, description="time after which every robot stays within 5 cm "
                                                 "(never: the horizon, a censored value), completed "
                                                 "episodes"),
    Metric("reached_5cm", "", False, True, description="came within 5 cm for good before the horizon, "
                                                       "completed episodes"),
    Metric("energy", "J", True, description="electrical energy ∫ V·I dt of all motors, completed episodes"),
    Metric("saturated_fraction", "", True, description="fraction of motor steps at the voltage clamp, "
                                                       "completed episodes"),
    Metric("control_effort", "", True, description="mean squared normalized action, completed episodes"),
    Metric("max_tilt", "rad", True, description="max box tilt, completed episodes"),
    Metric("payload_dropped", "", True, True, "all", "box dropped"),
    Metric("collisions", "", True, True, "all", "episode ended on a collision"),
    Metric("drop_time", "s", None, scope="dropped", description="time of the drop (dropped episodes only)"),
    Metric("return", "", False, scope="all", description="team reward summed over the episode"),
)
METRIC_BY_NAME = {m.name: m for m in METRICS}


def metric_values(rows: Sequence[Mapping[str, Any]], metric: Metric) -> list:
    """The values of ``metric`` the statistics use, one per row (None where the row does not
    count: a failed episode for a ``completed`` metric; ``time_to_5cm`` censored at the
    row's horizon when never reached)."""
    out: list[float | None] = []
    for r in rows:
        if metric.scope == "completed" and not r["success"]:
            out.append(None)
        elif metric.name == "time_to_5cm":
            out.append(r["horizon_s"] if r["time_to_5cm"] is None else r["time_to_5cm"])
        else:
            out.append(r.get(metric.name))
    return out


def matrix(rows: Sequence[Mapping[str, Any]], metric: Metric, episodes: int) -> np.ndarray:
    """[S, K] values of one policy in one cell: a row per training seed (in the order they
    appear; one row for a policy without seeds), column j episode j, NaN where it does not
    count."""
    seeds: dict[Any, int] = {}
    for r in rows:
        seeds.setdefault(r.get("train_seed"), len(seeds))
    out = np.full((max(len(seeds), 1), episodes), np.nan)
    for r, v in zip(rows, metric_values(rows, metric)):
        if v is not None:
            out[seeds[r.get("train_seed")], r["episode"]] = float(v)
    return out


# metrics that are fractions of steps or normalized squares: never above 1
AT_MOST_ONE = {"saturated_fraction", "control_effort"}


def estimate(values: np.ndarray, metric: Metric) -> stats.Estimate:
    """The mean (rate) and interval of ``metric``'s values; the interval of a metric that
    cannot be negative is cut at 0, of one that cannot exceed 1 (`AT_MOST_ONE`) at 1 (which
    only adds coverage)."""
    if metric.binary:
        return stats.rate_interval(values)
    est = stats.mean_interval(values)
    low, high = est.low, est.high
    if metric.name != "return" and math.isfinite(low):
        low = max(low, 0.0)
    if metric.name in AT_MOST_ONE and math.isfinite(high):
        high = min(high, 1.0)
    return stats.Estimate(est.mean, low, high, est.n, est.seeds, est.p, est.df)


def seed_spread(values: np.ndarray) -> tuple[float | None, float | None]:
    """(lowest, highest) per-seed mean of a family (None for fewer than two seeds)."""
    used = values[np.isfinite(values).any(axis=1)]
    if len(used) < 2:
        return None, None
    means = np.nanmean(used, axis=1)
    return float(means.min()), float(means.max())


def pairs_of(labels: Sequence[str], learned: Mapping[str, bool]) -> list[tuple[str, str]]:
    """The comparisons a cell makes: (learned, analytical) and (learned, learned) pairs; all
    pairs when no policy is learned."""
    learners = [a for a in labels if learned[a]]
    if not learners:
        return [(a, b) for i, a in enumerate(labels) for b in labels[i + 1:]]
    out = [(a, b) for a in learners for b in labels if not learned[b]]
    out += [(a, b) for i, a in enumerate(learners) for b in learners[i + 1:]]
    return out


def _difference(a: np.ndarray, b: np.ndarray, metric: Metric) -> stats.Estimate:
    return stats.rate_difference(a, b) if metric.binary else stats.difference(a, b)


class CellVerdicts:
    """Everything about one cell: the matrices of every (policy, metric), the success gate,
    and the verdicts. ``rows_by`` maps a label to its rows in this cell."""

    def __init__(self, rows_by: Mapping[str, Sequence[Mapping[str, Any]]], labels: Sequence[str],
                 learned: Mapping[str, bool], episodes: int):
        self.labels = list(labels)
        self.learned = dict(learned)
        self.values = {(label, m.name): matrix(rows_by.get(label, []), m, episodes)
                       for label in self.labels for m in METRICS}
        success = METRIC_BY_NAME["success"]
        self.fails_more: dict[tuple[str, str], bool] = {}
        for a in self.labels:
            for b in self.labels:
                if a != b:
                    d = _difference(self.values[(a, "success")], self.values[(b, "success")], success)
                    self.fails_more[(a, b)] = bool(math.isfinite(d.p) and d.p < ALPHA and d.mean < 0)

    def estimate(self, label: str, metric: Metric) -> stats.Estimate:
        return estimate(self.values[(label, metric.name)], metric)

    def _judged(self, pairs: Sequence[tuple[str, str]], metric: Metric) -> list[dict[str, Any]]:
        diffs = [_difference(self.values[(a, metric.name)], self.values[(b, metric.name)], metric)
                 for a, b in pairs]
        adjusted = stats.holm([d.p for d in diffs])
        out = []
        for (a, b), d, p_holm in zip(pairs, diffs, adjusted):
            verdict = "same"
            if (metric.lower_is_better is not None and math.isfinite(p_holm) and p_holm < ALPHA
                    and d.mean != 0):
                a_better = (d.mean < 0) == metric.lower_is_better
                winner, loser = (a, b) if a_better else (b, a)
                if metric.name != "success" and self.fails_more[(winner, loser)]:
                    verdict = "withheld" if a_better else "worse_withheld"
                else:
                    verdict = "better" if a_better else "worse"
            out.append({"policy": a, "other": b, "n": d.n, "diff_mean": d.mean, "diff_low": d.low,
                        "diff_high": d.high, "p": d.p, "p_holm": p_holm, "verdict": verdict})
        return out

    def pair_verdicts(self, metric: Metric) -> list[dict[str, Any]]:
        """The cell's comparisons (`pairs_of`) on ``metric``, Holm-adjusted (module docstring)."""
        return self._judged(pairs_of(self.labels, self.learned), metric)

    def best(self, metric: Metric) -> str | None:
        """The policy marked best on ``metric`` here, or None."""
        if metric.lower_is_better is None or len(self.labels) < 2:
            return None
        means = {label: self.estimate(label, metric).mean for label in self.labels}
        finite = {k: v for k, v in means.items() if math.isfinite(v)}
        if len(finite) < 2:
            return None
        sign = 1.0 if metric.lower_is_better else -1.0
        top = min(finite, key=lambda k: sign * finite[k])
        if sum(1 for v in finite.values() if v == finite[top]) > 1:
            return None
        if any(self.fails_more[(top, other)] for other in self.labels if other != top):
            return None
        judged = self._judged([(top, other) for other in self.labels if other != top], metric)
        return top if all(j["verdict"] == "better" for j in judged) else None


def cell_statistics(comparison, rows: Sequence[Mapping[str, Any]]) -> tuple[list[dict], list[dict]]:
    """(cells, comparisons): one record per (policy, cell, metric) with n, seeds, mean, the
    interval, the seed spread and ``best`` (1 where marked best); one per (cell, metric,
    pair) with the paired difference, its interval, p, Holm-adjusted p and the verdict."""
    labels = comparison.labels
    learned = comparison.learned
    by_key: dict[tuple[str, int], list] = {}
    for row in rows:
        by_key.setdefault((row["policy"], row["cell"]), []).append(row)
    cells, pairs = [], []
    for ci, cell in enumerate(comparison.cells):
        axes = comparison.axis_values(cell)
        verdicts = CellVerdicts({label: by_key.get((label, ci), []) for label in labels}, labels, learned,
                                comparison.episodes)
        for metric in METRICS:
            best = verdicts.best(metric)
            for label in labels:
                values = verdicts.values[(label, metric.name)]
                est = verdicts.estimate(label, metric)
                low, high = seed_spread(values)
                cells.append({"policy": label, "cell": ci, **axes, "metric": metric.name, "n": est.n,
                              "seeds": est.seeds, "mean": est.mean, "ci_low": est.low, "ci_high": est.high,
                              "seed_mean_min": low, "seed_mean_max": high, "best": int(best == label)})
            if metric.lower_is_better is not None:
                for record in verdicts.pair_verdicts(metric):
                    pairs.append({"cell": ci, **axes, "metric": metric.name, **record})
    return cells, pairs
