"""Statistics over a study's records, with the map as the unit of replication.

Theory of operation: rollouts within one map share the world, so they are
correlated; every estimate here first averages each map's values (over trials,
and for the lawnmower over its 8 paths), then takes the mean and the standard
error over those per-map means:

    mean = (1/M) sum_m  x_m          SE = sd(x_m, ddof=1) / sqrt(M)
    68% band = mean +- SE            95% CI = mean +- t(0.975, M-1) * SE

With one map, SE and CI are nan ("no CI"), never zero.

- :func:`per_map_values` / :func:`per_map_means`: the one grouping of records
  by map (kind, experiment, selector, period filters), used by the summary,
  the claims and the calibration alike;
- :func:`clustered`: an :class:`Estimate` from per-map values;
- :func:`paired`: differences selector - reference on the same (map, trial,
  period) -- common random numbers, so the map-to-map spread cancels;
  :func:`versus_lawnmower`: selector - lawnmower paired by map;
- :func:`ratio_gain`: ``mean(A)/mean(L) - 1`` over maps with the linearised
  ratio estimator's CI (:class:`Gain`).

This module is a leaf of ``corobot.sim.study``: it imports nothing else from
the package (``tests/unit/test_study_imports.py``), so every other module may
use it. The t quantile is scipy's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping

REFERENCE = "regret"  # the selector every paired difference is taken against by default


# ---------------------------------------------------------------- t quantile


def t_quantile(p: float, df: float) -> float:
    """Quantile of Student's t with ``df`` degrees of freedom (``scipy.stats.t.ppf``); nan if df < 1."""
    if not 0 < p < 1:
        raise ValueError(f"p must be in (0, 1), got {p}")
    if df is None or math.isnan(df) or not df >= 1:
        return math.nan
    from scipy.stats import t  # scipy costs a second to import: only when a CI is computed

    return float(t.ppf(p, df))


# ---------------------------------------------------------------- estimates


@dataclass(frozen=True, slots=True)
class Estimate:
    """Mean over per-map means with its spread. se/ci95 are nan with < 2 maps."""

    mean: float
    se: float
    ci95: float  # half-width of the 95% CI: t(0.975, n_maps-1) * se
    n_maps: int
    n: int  # number of underlying values (rollouts, or pairs for a difference)

    @property
    def lo(self) -> float:
        return self.mean - self.ci95

    @property
    def hi(self) -> float:
        return self.mean + self.ci95

    @property
    def excludes_zero(self) -> bool | None:
        """True/False if the 95% CI excludes 0; None when there is no CI."""
        if not math.isfinite(self.ci95):
            return None
        return self.lo > 0 or self.hi < 0


EMPTY = Estimate(math.nan, math.nan, math.nan, 0, 0)


def clustered(values_by_map: Mapping[int, Iterable[float]]) -> Estimate:
    """Estimate from {map: values}: average per map, then mean, SE, 95% CI over maps.

    Non-finite values are dropped; maps left with no value do not count.
    """
    means, n = [], 0
    for vals in values_by_map.values():
        v = [float(x) for x in vals if x is not None and math.isfinite(float(x))]
        if v:
            means.append(sum(v) / len(v))
            n += len(v)
    m = len(means)
    if m == 0:
        return EMPTY
    mean = sum(means) / m
    if m < 2:
        return Estimate(mean, math.nan, math.nan, 1, n)
    var = sum((x - mean) ** 2 for x in means) / (m - 1)
    se = math.sqrt(var / m)
    return Estimate(mean, se, t_quantile(0.975, m - 1) * se, m, n)


# ---------------------------------------------------------------- records by map


def rollouts(records: Iterable[dict], experiment: str) -> list[dict]:
    return [r for r in records if r.get("kind") == "rollout" and r.get("experiment") == experiment]


def per_map_values(
    records: Iterable[dict],
    kind: str,
    *,
    experiment: str | None = None,
    selector: str | None = None,
    period: float | None = None,
    metric: str = "reward_rate",
) -> dict[int, list[float]]:
    """{map: [metric of each matching record]}, maps in order of first appearance.

    A record matches when its ``kind`` is ``kind`` and, for each filter that is not None, its
    ``experiment``, ``selector`` and ``period`` (compared as floats) equal the filter's.
    """
    by: dict[int, list[float]] = {}
    for r in records:
        if r.get("kind") != kind:
            continue
        if experiment is not None and r.get("experiment") != experiment:
            continue
        if selector is not None and r.get("selector") != selector:
            continue
        if period is not None and float(r.get("period", math.nan)) != float(period):
            continue
        by.setdefault(int(r["map"]), []).append(float(r[metric]))
    return by


def per_map_means(
    records: Iterable[dict],
    kind: str,
    *,
    experiment: str | None = None,
    selector: str | None = None,
    period: float | None = None,
    metric: str = "reward_rate",
) -> dict[int, float]:
    """{map: mean of :func:`per_map_values`}: each map's trials (or lawnmower paths) averaged."""
    values = per_map_values(records, kind, experiment=experiment, selector=selector, period=period, metric=metric)
    return {m: sum(v) / len(v) for m, v in values.items()}


# ---------------------------------------------------------------- paired differences


def paired(
    records: Iterable[dict], experiment: str, selector: str, reference: str = REFERENCE, metric: str = "reward_rate"
) -> dict[float, Estimate]:
    """{period: Estimate of (selector - reference)} paired on (map, trial, period)."""
    table: dict[tuple[str, int, int, float], float] = {}
    for r in rollouts(records, experiment):
        if r["selector"] in (selector, reference) and metric in r:
            table[(r["selector"], int(r["map"]), int(r["trial"]), float(r["period"]))] = r[metric]
    by: dict[float, dict[int, list[float]]] = {}
    for (sel, m, t, p), v in table.items():
        if sel == selector and (reference, m, t, p) in table:
            by.setdefault(p, {}).setdefault(m, []).append(v - table[(reference, m, t, p)])
    return {p: clustered(v) for p, v in sorted(by.items())}


def versus_lawnmower(records: Iterable[dict], experiment: str, selector: str, period: float) -> Estimate:
    """Selector − lawnmower reward rate, paired by map (both averaged per map first)."""
    records = list(records)
    lawn = per_map_means(records, "lawnmower", experiment=experiment)
    by = per_map_values(records, "rollout", experiment=experiment, selector=selector, period=period)
    diffs = {m: [sum(v) / len(v) - lawn[m]] for m, v in by.items() if m in lawn}
    est = clustered(diffs)
    return Estimate(est.mean, est.se, est.ci95, est.n_maps, sum(len(by[m]) for m in diffs))


# ---------------------------------------------------------------- ratio of means


@dataclass(frozen=True, slots=True)
class Gain:
    """Reward ratio minus one, with the 95% CI half-width over maps (nan with < 2 maps or no reward)."""

    gain: float
    ci95: float
    n_maps: int

    @property
    def lo(self) -> float:
        return self.gain - self.ci95

    @property
    def hi(self) -> float:
        return self.gain + self.ci95

    def covers(self, target: float) -> bool | None:
        return None if not math.isfinite(self.ci95) else self.lo <= target <= self.hi


def ratio_gain(adaptive: Mapping[int, float], lawnmower: Mapping[int, float]) -> Gain:
    """``mean(A)/mean(L) - 1`` over the maps present in both, 95% CI by the linearised ratio estimator.

    With ``R = mean(A)/mean(L)`` and residuals ``e_m = A_m - R L_m``, ``SE(R) = sd(e) / (sqrt(M) mean(L))``
    (Cochran, *Sampling Techniques*, 6.9): the map-to-map spread of A and L cancels where they move
    together. CI half-width ``t(0.975, M-1) SE``.
    """
    maps = sorted(set(adaptive) & set(lawnmower))
    m = len(maps)
    if m == 0:
        return Gain(math.nan, math.nan, 0)
    a = [float(adaptive[k]) for k in maps]
    b = [float(lawnmower[k]) for k in maps]
    mean_b = sum(b) / m
    if not mean_b > 0:
        return Gain(math.nan, math.nan, m)
    r = (sum(a) / m) / mean_b
    if m < 2:
        return Gain(r - 1, math.nan, 1)
    e = [x - r * y for x, y in zip(a, b)]
    mean_e = sum(e) / m  # zero up to rounding; subtracted so the sd is a proper one
    sd = math.sqrt(sum((x - mean_e) ** 2 for x in e) / (m - 1))
    return Gain(r - 1, t_quantile(0.975, m - 1) * sd / (math.sqrt(m) * mean_b), m)
