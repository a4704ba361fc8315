"""The paper's claims, checked against a study's results: ``claims.md`` / ``claims.json``.

Theory of operation
-------------------
Each claim of Jamieson, How & Girdhar (ICRA 2020) becomes a test on the
records of ``results.jsonl``, per experiment and observation mode, with the
map as the unit of replication (each map's trials averaged first, as in
:mod:`sim.study.summary`):

1. *Regret matches or beats every selector at every bandwidth.* For every
   other selector s and labelling period: the paired difference regret - s
   in reward rate (same map, trial, period), averaged per map, its 95% CI
   and a two-sided one-sample t-test over maps; the p-values of the whole
   family are Holm-corrected (:func:`holm`). A comparison is *better* or
   *worse* when its corrected p < 0.05, else *indistinguishable*. Periods at
   which the two gave identical rollouts on every map (period 1, and periods
   too long for a label to arrive) are not tests and are left out.
2. *Up to 17% more reward than the next best selector.* At each period, the
   next best is the other selector with the highest mean; the gain
   mean(regret)/mean(next best) - 1 over maps with a CI from the linearised
   ratio estimator, Bonferroni-widened over the periods (the largest of
   several gains is looked for, so each CI must hold simultaneously).
3. *+230% over the lawnmower at high bandwidth* (the shortest period) and
   *+29.7% at very low bandwidth*: regret's gain over the lawnmower, ratio of
   per-map means with its 95% CI. "Very low bandwidth" is the longest period
   at which at least two labels arrive (:func:`low_bandwidth_period`: every
   regret rollout there received two or more, by the records' ``n_labels``,
   or by :func:`sim.study.rollout.labels_arriving` for records without it):
   with one label or none every selector sends the same images and the
   claim would compare nothing the paper's algorithm does (in a 300-step
   mission that is period 80; at 160 one label arrives, at 320 none).
4. *Information gain learns the map best.* As claim 1, for infogain against
   every other selector, on the map cross-entropy (lower is better) and,
   where the study ran a learned observation mode, topic recovery
   (``ami_map``, higher is better).

Verdicts, decided by rules fixed here, never by the numbers' proximity to
what the paper said: claims 1 and 4 *hold* when no comparison is worse and
at least one is better, are *contradicted* when one is worse, and are *not
supported* when none can be told apart; claim 2 *holds* when some period's
gain is above 0 with a CI reaching 17%, is *contradicted* when every
period's CI lies below 17%, else *not supported*; claims 3 *hold* when the
CI covers the paper's figure and excludes 0, are *contradicted* when it
excludes the figure, and are *not supported* otherwise (no CI, or a CI so
wide it covers no gain at all too). Claims 3 depend on the world regime
(``corobot calibrate``), so every table states it.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from corobot.sim.study import summary as S
from corobot.sim.study.experiment import regime_text
from corobot.sim.study.observation_summary import is_learned, loss_split, loss_split_text, modes_in, only
from corobot.sim.study.stats import per_map_means, ratio_gain
from corobot.sim.study.summary import MIN_LABELS, low_bandwidth_period

ALPHA = 0.05
NEXT_BEST_GAIN = 0.17
LAWNMOWER_GAINS = {"high": 2.30, "low": 0.297}
HOLDS, NOT_SUPPORTED, CONTRADICTED, NO_DATA = "holds", "not supported", "contradicted", "no data"


@dataclass(frozen=True, slots=True)
class Claim:
    claim: str  # what the paper says
    measured: str  # the measured value(s), with CIs
    verdict: str  # HOLDS, NOT_SUPPORTED, CONTRADICTED or NO_DATA
    how: str  # what was checked, in one sentence


# ---------------------------------------------------------------- statistics


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (Holm 1979), in the input's order; each capped at 1.

    Sorted ascending, the i-th smallest (i from 0) becomes ``max_{j <= i} min(1, (m - j) p_(j))``; a
    hypothesis is rejected at level alpha when its adjusted p-value is <= alpha.
    """
    m = len(pvalues)
    order = sorted(range(m), key=lambda i: pvalues[i])
    adjusted = [1.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * float(pvalues[i])))
        adjusted[i] = running
    return adjusted


def t_test_p(est: S.Estimate) -> float:
    """Two-sided p-value of mean = 0 for an Estimate over maps (one-sample t, n_maps - 1 df); nan without a CI."""
    if est.n_maps < 2 or not math.isfinite(est.se):
        return math.nan
    if est.se == 0:
        return 1.0 if est.mean == 0 else 0.0
    from scipy.stats import t

    return float(2 * t.sf(abs(est.mean / est.se), est.n_maps - 1))


def _identical(est: S.Estimate) -> bool:
    return est.n_maps > 0 and est.mean == 0 and (est.se == 0 or not math.isfinite(est.se))


@dataclass(frozen=True, slots=True)
class Comparison:
    other: str
    period: float
    est: S.Estimate  # focus - other, sign flipped so that > 0 is better for the focus selector
    p: float
    p_holm: float

    @property
    def outcome(self) -> str:
        if not self.p_holm <= ALPHA:
            return "indistinguishable"
        return "better" if self.est.mean > 0 else "worse"


def comparisons(
    records: list[dict], experiment: str, focus: str, metric: str, higher_is_better: bool = True
) -> list[Comparison]:
    """focus vs every other selector at every period where they differ, Holm-corrected over the family."""
    sign = 1.0 if higher_is_better else -1.0
    found = []
    for other in S.selectors_in(records, experiment):
        if other == focus:
            continue
        for period, est in S.paired(records, experiment, focus, other, metric).items():
            if est.n_maps == 0 or _identical(est):
                continue
            flipped = S.Estimate(sign * est.mean, est.se, est.ci95, est.n_maps, est.n)
            found.append((other, period, flipped, t_test_p(est)))
    tested = [f for f in found if math.isfinite(f[3])]
    adjusted = holm([f[3] for f in tested])
    out = [Comparison(o, p, e, pv, pa) for (o, p, e, pv), pa in zip(tested, adjusted)]
    return out + [Comparison(o, p, e, pv, math.nan) for o, p, e, pv in found if not math.isfinite(pv)]


def _rates(records: Iterable[dict], experiment: str, selector: str, period: float) -> dict[int, float]:
    """{map: mean reward rate of the selector's rollouts at the period}."""
    return per_map_means(records, "rollout", experiment=experiment, selector=selector, period=period)


def _pct(g: float, ci: float) -> str:
    if not math.isfinite(g):
        return "—"
    return f"{100 * g:+.1f}%" + (f" ± {100 * ci:.1f}%" if math.isfinite(ci) else " (no CI)")


def _widen(gain, level_quantile: float):
    """The ratio gain's CI re-scaled from t(0.975) to another t quantile (same df)."""
    if gain.n_maps < 2 or not math.isfinite(gain.ci95):
        return gain.ci95
    from scipy.stats import t

    return gain.ci95 * float(t.ppf(level_quantile, gain.n_maps - 1) / t.ppf(0.975, gain.n_maps - 1))


# ---------------------------------------------------------------- the claims


def _ordering_claim(claim: str, cs: list[Comparison], focus: str, metric_words: str) -> Claim:
    if not cs:
        return Claim(claim, "no comparison with data", NO_DATA, f"{focus} paired against each selector")
    n = len(cs)
    better = [c for c in cs if c.outcome == "better"]
    worse = [c for c in cs if c.outcome == "worse"]
    worst = min(cs, key=lambda c: c.est.mean)
    measured = (
        f"{focus} better in {len(better)}, worse in {len(worse)}, indistinguishable in "
        f"{n - len(better) - len(worse)} of {n} comparisons; closest to losing: vs {worst.other} at period "
        f"{worst.period:g}, {S.fmt_pm(worst.est, signed=True)} (Holm p = {S.fmt(worst.p_holm, 3)})"
    )
    for name, group in (("better than", better), ("worse than", worse)):
        if group:
            measured += f"; {name}: " + ", ".join(
                f"{c.other} at {c.period:g} ({S.fmt_pm(c.est, signed=True)})" for c in group
            )
    verdict = CONTRADICTED if worse else HOLDS if better else NOT_SUPPORTED
    how = (
        f"{metric_words}: paired {focus} − selector per (map, trial, period), averaged per map; two-sided "
        f"t-test over maps, Holm-corrected over the {n} comparisons, α = {ALPHA:g}; periods with identical "
        f"rollouts left out"
    )
    return Claim(claim, measured, verdict, how)


def claim_regret_best(records: list[dict], experiment: str) -> Claim:
    cs = comparisons(records, experiment, "regret", "reward_rate")
    return _ordering_claim(
        "regret matches or beats every selector at every bandwidth", cs, "regret", "reward rate (> 0 = regret better)"
    )


def claim_next_best(records: list[dict], experiment: str) -> Claim:
    claim = f"regret collects up to {100 * NEXT_BEST_GAIN:.0f}% more reward than the next best selector"
    gains = []
    curves = {s: S.curve(records, experiment, s, "reward_rate") for s in S.selectors_in(records, experiment)}
    if "regret" not in curves or len(curves) < 2:
        return Claim(claim, "needs regret and another selector", NO_DATA, "")
    for period in S.periods_in(records, experiment):
        others = [
            (curves[s][period].mean, s)
            for s in curves
            if s != "regret" and period in curves[s] and math.isfinite(curves[s][period].mean)
        ]
        if not others or period not in curves["regret"]:
            continue
        best = max(others)[1]
        if _identical(S.paired(records, experiment, "regret", best).get(period, S.EMPTY)):
            continue
        gains.append(
            (
                period,
                best,
                ratio_gain(_rates(records, experiment, "regret", period), _rates(records, experiment, best, period)),
            )
        )
    if not gains:
        return Claim(claim, "no period where the selectors differ", NO_DATA, "")
    k = len(gains)
    q = 1 - ALPHA / (2 * k)  # Bonferroni over the k periods: every CI holds at once
    rows = [(p, b, g, _widen(g, q)) for p, b, g in gains]
    top = max(rows, key=lambda r: r[2].gain if math.isfinite(r[2].gain) else -math.inf)
    measured = f"largest: {_pct(top[2].gain, top[3])} vs {top[1]} at period {top[0]:g}; all periods: " + "; ".join(
        f"{p:g}: {_pct(g.gain, ci)} vs {b}" for p, b, g, ci in rows
    )
    finite = [(g.gain, ci) for _, _, g, ci in rows if math.isfinite(ci)]
    if any(g - ci > 0 and g + ci >= NEXT_BEST_GAIN for g, ci in finite):
        verdict = HOLDS
    elif finite and len(finite) == len(rows) and all(g + ci < NEXT_BEST_GAIN for g, ci in finite):
        verdict = CONTRADICTED
    else:
        verdict = NOT_SUPPORTED
    how = (
        f"per period: mean(regret)/mean(next best) − 1 over maps, CI by the linearised ratio estimator, "
        f"Bonferroni-widened over {k} periods (simultaneous 95%); periods with identical rollouts left out"
    )
    return Claim(claim, measured, verdict, how)


def claim_lawnmower(records: list[dict], experiment: str, end: str, n_steps: int | None = None) -> Claim:
    target = LAWNMOWER_GAINS[end]
    words = (
        "high bandwidth (the shortest period)"
        if end == "high"
        else f"very low bandwidth (the longest period where at least {MIN_LABELS} labels arrive)"
    )
    claim = f"+{100 * target:g}% reward over the lawnmower at {words}"
    periods = S.periods_in(records, experiment)
    lawn = per_map_means(records, "lawnmower", experiment=experiment)
    if not periods or not lawn or "regret" not in S.selectors_in(records, experiment):
        return Claim(claim, "needs regret rollouts and lawnmower paths", NO_DATA, "")
    note = ""
    period: float | None
    if end == "high":
        period = min(periods)
    else:
        period = low_bandwidth_period(records, experiment, n_steps)
        if period is None:
            return Claim(
                claim,
                f"at no period of this study did {MIN_LABELS} labels arrive",
                NO_DATA,
                "the claim needs a period where labels still arrive",
            )
        longer = [p for p in periods if p > period]
        if longer:
            note = (
                f"; the longest period where ≥ {MIN_LABELS} labels arrive — at "
                f"{', '.join(f'{p:g}' for p in longer)} fewer do and every selector gives the same rollout"
            )
    g = ratio_gain(_rates(records, experiment, "regret", period), lawn)
    covers = g.covers(target)
    if covers is None:
        verdict, where = NOT_SUPPORTED, "no CI"
    elif not covers:
        verdict, where = CONTRADICTED, f"the paper's figure lies {'above' if target > g.hi else 'below'} the CI"
    elif g.lo > 0:
        verdict, where = HOLDS, "the CI covers the paper's figure and excludes 0"
    else:
        verdict, where = NOT_SUPPORTED, "the CI covers the paper's figure but also 0"
    measured = f"regret at period {period:g}: {_pct(g.gain, g.ci95)} ({g.n_maps} maps; {where}{note})"
    how = (
        "mean(regret)/mean(lawnmower) − 1 over per-map means (lawnmower: its 8 paths averaged per map), 95% CI "
        "by the linearised ratio estimator; depends on the world regime"
    )
    return Claim(claim, measured, verdict, how)


def claim_infogain_map(records: list[dict], experiment: str) -> list[Claim]:
    out = [
        _ordering_claim(
            "information gain learns the map best (map cross-entropy)",
            comparisons(records, experiment, "infogain", "cross_entropy", higher_is_better=False),
            "infogain",
            "map cross-entropy (> 0 = infogain lower, better)",
        )
    ]
    if any("ami_map" in r for r in S.rollouts(records, experiment)):
        out.append(
            _ordering_claim(
                "information gain learns the map best (topic recovery, AMI)",
                comparisons(records, experiment, "infogain", "ami_map"),
                "infogain",
                "AMI of the learned map (> 0 = infogain higher, better)",
            )
        )
    return out


def evaluate(records: list[dict], experiment: str, n_steps: int | None = None) -> list[Claim]:
    """Every claim for one experiment, on records of one observation mode (``n_steps``: the protocol's)."""
    return [
        claim_regret_best(records, experiment),
        claim_next_best(records, experiment),
        claim_lawnmower(records, experiment, "high"),
        claim_lawnmower(records, experiment, "low", n_steps),
        *claim_infogain_map(records, experiment),
    ]


# ---------------------------------------------------------------- the report


def claims_markdown(records: list[dict], protocol: Mapping, experiments: Iterable[str]) -> tuple[str, dict]:
    """(claims.md text, the same as a JSON-able dict)."""
    lines = [
        "# The paper's claims against this study",
        "",
        f"Protocol — {S._protocol_line(protocol)}.",
        "",
        "Verdicts follow fixed rules (sim/study/claims.py): *holds* / *not supported* (the data cannot tell) / "
        "*contradicted*. Gains over the lawnmower depend on the world regime stated for each experiment.",
        "",
    ]
    data: dict = {"protocol": dict(protocol), "experiments": []}
    for exp in experiments:
        modes = modes_in(records, exp)
        for mode in modes:
            sub = only(records, mode)
            claims = evaluate(sub, exp, protocol.get("n_steps"))
            title = exp if mode == "oracle" else f"{exp}, {mode} observation"
            lines += [
                f"## {title}",
                "",
                f"{regime_text(protocol, exp)}.",
                "",
                "| claim | measured (95% CI) | verdict | how it was checked |",
                "|---|---|---|---|",
            ]
            lines += [f"| {c.claim} | {c.measured} | **{c.verdict}** | {c.how} |" for c in claims]
            lines.append("")
            entry: dict[str, Any] = dict(
                experiment=exp, observation=mode, regime=regime_text(protocol, exp), claims=[asdict(c) for c in claims]
            )
            if is_learned(mode):  # where the learned vehicle's loss comes from: the map's share, perception's
                split = loss_split_text(records, exp, "regret", mode)
                lines += [
                    f"Reward ratios: {split}."
                    if split
                    else "Reward ratios: this study ran no seen (or no oracle) mode beside it: learned/seen and "
                    "seen/oracle cannot be given.",
                    "",
                ]
                entry["reward_ratios"] = {
                    f"{p:g}": {k: v if math.isfinite(v) else None for k, v in r.items()}
                    for p, r in sorted(loss_split(records, exp, "regret", mode).items())
                }
            data["experiments"].append(entry)
    return S.tidy(lines), data


def write_claims(
    study_dir: str | Path, records: list[dict], protocol: Mapping, experiments: Iterable[str]
) -> list[Path]:
    """Write claims.md and claims.json into ``study_dir``; returns both paths."""
    study_dir = Path(study_dir)
    text, data = claims_markdown(records, protocol, list(experiments))
    md, js = study_dir / "claims.md", study_dir / "claims.json"
    md.write_text(text)
    js.write_text(json.dumps(data, indent=2) + "\n")
    return [md, js]
