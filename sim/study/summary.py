"""Statistics of a study and its summary table (``summary.md``, ``summary.csv``).

Theory of operation: rollouts within one map share the world, so they are
correlated; the unit of replication is the *map*. Every estimate here first
averages each map's values (over trials, and for the lawnmower over its 8
paths), then takes the mean and the standard error over those per-map means:

    mean = (1/M) sum_m  x_m          SE = sd(x_m, ddof=1) / sqrt(M)
    68% band = mean +- SE            95% CI = mean +- t(0.975, M-1) * SE

With one map, SE and CI are nan ("no CI"), never zero.

Paired differences use common random numbers: for each (experiment, map,
trial, period) present for both selectors, d = selector - reference; d is
averaged per map, then summarised over maps as above. These are what say
whether an ordering can be read: the map-to-map spread cancels in d.

Invariants: nothing here hard-codes a conclusion -- every sentence in the
summary is computed from the records, and a CI that includes 0 (or is missing)
is reported as "no ordering can be read". The t quantile is scipy's.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping

REFERENCE = "regret"
METRICS = {
    "reward_rate": "reward rate (interesting cells / step)",
    "cross_entropy": "map cross-entropy (nats/cell)",
}
STATS_NOTE = (
    "statistics over maps: each map's trials are averaged first, then mean and "
    "standard error (SE) over the per-map means; 68% band = ±1 SE, "
    "95% CI = ±t(0.975, n_maps−1)·SE; paired Δ = selector − reference on the same "
    "(map, trial, period), averaged per map, then mean ± 95% CI over maps"
)


# ---------------------------------------------------------------- t quantile


def t_quantile(p: float, df: float) -> float:
    """Quantile of Student's t with ``df`` degrees of freedom (``scipy.stats.t.ppf``); nan if df < 1."""
    if not 0 < p < 1:
        raise ValueError(f"p must be in (0, 1), got {p}")
    if df is None or math.isnan(df) or not df >= 1:
        return math.nan
    from scipy.stats import t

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


def rollouts(records: Iterable[dict], experiment: str) -> list[dict]:
    return [r for r in records if r.get("kind") == "rollout" and r.get("experiment") == experiment]


def selectors_in(records: Iterable[dict], experiment: str, order: Iterable[str] = ()) -> list[str]:
    """Selectors present for this experiment, in ``order`` first, then by name."""
    present = {r["selector"] for r in rollouts(records, experiment)}
    known = [s for s in order if s in present]
    return known + sorted(present - set(known))


def periods_in(records: Iterable[dict], experiment: str) -> list[float]:
    return sorted({float(r["period"]) for r in rollouts(records, experiment)})


def curve(records: Iterable[dict], experiment: str, selector: str, metric: str) -> dict[float, Estimate]:
    """{period: Estimate of ``metric``} for one selector, clustered by map."""
    by: dict[float, dict[int, list[float]]] = {}
    for r in rollouts(records, experiment):
        if r["selector"] == selector and metric in r:
            by.setdefault(float(r["period"]), {}).setdefault(int(r["map"]), []).append(r[metric])
    return {p: clustered(v) for p, v in sorted(by.items())}


def lawnmower(records: Iterable[dict], experiment: str) -> Estimate:
    """Lawnmower reward rate: the 8 paths averaged per map, then over maps."""
    by: dict[int, list[float]] = {}
    for r in records:
        if r.get("kind") == "lawnmower" and r.get("experiment") == experiment:
            by.setdefault(int(r["map"]), []).append(r["reward_rate"])
    return clustered(by)


def lawnmower_per_map(records: Iterable[dict], experiment: str) -> dict[int, float]:
    by: dict[int, list[float]] = {}
    for r in records:
        if r.get("kind") == "lawnmower" and r.get("experiment") == experiment:
            by.setdefault(int(r["map"]), []).append(float(r["reward_rate"]))
    return {m: sum(v) / len(v) for m, v in by.items()}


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
    lawn = lawnmower_per_map(records, experiment)
    by: dict[int, list[float]] = {}
    for r in rollouts(records, experiment):
        if r["selector"] == selector and float(r["period"]) == float(period):
            by.setdefault(int(r["map"]), []).append(float(r["reward_rate"]))
    diffs = {m: [sum(v) / len(v) - lawn[m]] for m, v in by.items() if m in lawn}
    est = clustered(diffs)
    return Estimate(est.mean, est.se, est.ci95, est.n_maps, sum(len(by[m]) for m in diffs))


# ---------------------------------------------------------------- wording


def fmt(x: float, digits: int = 4) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.{digits}f}"


def fmt_pm(e: Estimate, digits: int = 4, signed: bool = False) -> str:
    if not math.isfinite(e.mean):
        return "—"
    m = f"{e.mean:+.{digits}f}" if signed else f"{e.mean:.{digits}f}"
    return f"{m} ± {fmt(e.ci95, digits)}" if math.isfinite(e.ci95) else f"{m} (no CI)"


def verdict(e: Estimate, a: str, b: str, higher_is_better: bool = True) -> str:
    """What the 95% CI of a paired difference a − b allows one to read."""
    if e.n_maps == 0:
        return "no paired data"
    if e.n_maps < 2:
        return "one map only, no CI: no ordering can be read"
    if e.mean == 0 and e.se == 0:
        return f"identical on every map: {a} and {b} behave the same here"
    if not e.excludes_zero:
        return "95% CI includes 0: no ordering can be read"
    higher = e.mean > 0
    better = higher == higher_is_better
    return f"95% CI excludes 0: {a} {'higher' if higher else 'lower'} ({'better' if better else 'worse'}) than {b}"


def _pct(diff: float, base: float) -> float:
    return 100.0 * diff / base if math.isfinite(base) and base != 0 else math.nan


def _period(p: float) -> str:
    return f"{p:g}"


# ---------------------------------------------------------------- the summary


def summary_rows(
    records: list[dict], experiments: Iterable[str], order: Iterable[str] = (), reference: str = REFERENCE
) -> list[dict]:
    """One row per (experiment, period, selector), plus one lawnmower row per experiment."""
    rows = []
    for exp in experiments:
        sels = selectors_in(records, exp, order)
        curves = {s: {m: curve(records, exp, s, m) for m in METRICS} for s in sels}
        diffs = {s: {m: paired(records, exp, s, reference, m) for m in METRICS} for s in sels}
        for p in periods_in(records, exp):
            for s in sels:
                rr = curves[s]["reward_rate"].get(p, EMPTY)
                ce = curves[s]["cross_entropy"].get(p, EMPTY)
                dr = diffs[s]["reward_rate"].get(p, EMPTY) if s != reference else EMPTY
                dc = diffs[s]["cross_entropy"].get(p, EMPTY) if s != reference else EMPTY
                if rr.n == 0 and ce.n == 0:
                    continue
                rows.append(
                    dict(
                        experiment=exp,
                        period=p,
                        selector=s,
                        n_maps=max(rr.n_maps, ce.n_maps),
                        n_rollouts=max(rr.n, ce.n),
                        reward_rate_mean=rr.mean,
                        reward_rate_ci95=rr.ci95,
                        cross_entropy_mean=ce.mean,
                        cross_entropy_ci95=ce.ci95,
                        d_reward_vs_ref_mean=dr.mean,
                        d_reward_vs_ref_ci95=dr.ci95,
                        d_reward_ci_excludes_0=dr.excludes_zero,
                        d_cross_entropy_vs_ref_mean=dc.mean,
                        d_cross_entropy_vs_ref_ci95=dc.ci95,
                        d_cross_entropy_ci_excludes_0=dc.excludes_zero,
                    )
                )
        lm = lawnmower(records, exp)
        if lm.n:
            rows.append(
                dict(
                    experiment=exp,
                    period=None,
                    selector="lawnmower",
                    n_maps=lm.n_maps,
                    n_rollouts=lm.n,
                    reward_rate_mean=lm.mean,
                    reward_rate_ci95=lm.ci95,
                    cross_entropy_mean=math.nan,
                    cross_entropy_ci95=math.nan,
                    d_reward_vs_ref_mean=math.nan,
                    d_reward_vs_ref_ci95=math.nan,
                    d_reward_ci_excludes_0=None,
                    d_cross_entropy_vs_ref_mean=math.nan,
                    d_cross_entropy_vs_ref_ci95=math.nan,
                    d_cross_entropy_ci_excludes_0=None,
                )
            )
    return rows


CSV_FIELDS = [
    "experiment",
    "period",
    "selector",
    "n_maps",
    "n_rollouts",
    "reward_rate_mean",
    "reward_rate_ci95",
    "cross_entropy_mean",
    "cross_entropy_ci95",
    "d_reward_vs_ref_mean",
    "d_reward_vs_ref_ci95",
    "d_reward_ci_excludes_0",
    "d_cross_entropy_vs_ref_mean",
    "d_cross_entropy_vs_ref_ci95",
    "d_cross_entropy_ci_excludes_0",
]


def summary_csv(rows: list[dict], fields: list[str] = CSV_FIELDS) -> str:
    """CSV text; empty cells for missing values (nan, no CI, lawnmower period/cross-entropy)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for row in rows:
        out = {}
        for k in fields:
            v = row[k]
            if v is None or (isinstance(v, float) and not math.isfinite(v)):
                out[k] = ""
            elif isinstance(v, bool):
                out[k] = "yes" if v else "no"
            elif isinstance(v, float):
                out[k] = f"{v:.6g}"
            else:
                out[k] = v
        w.writerow(out)
    return buf.getvalue()


def relative_gains(
    records: list[dict], experiment: str, order: Iterable[str] = (), reference: str = REFERENCE
) -> list[str]:
    """Sentences computed from the data: reference vs next best, adaptive vs lawnmower."""
    out: list[str] = []
    sels = selectors_in(records, experiment, order)
    periods = periods_in(records, experiment)
    rr = {s: curve(records, experiment, s, "reward_rate") for s in sels}
    if reference not in sels:
        out.append(f"Reference selector {reference!r} has no rollouts: no paired comparison.")
    else:
        out.append(
            f"(a) {reference} vs the next best selector (highest mean reward rate among the others) "
            f"at each period, paired Δ reward rate ± 95% CI:"
        )
        for p in periods:
            others = [
                (rr[s][p].mean, s) for s in sels if s != reference and p in rr[s] and math.isfinite(rr[s][p].mean)
            ]
            if not others or p not in rr[reference]:
                out.append(f"- period {_period(p)}: no other selector to compare.")
                continue
            top = max(m for m, _ in others)
            tied = [s for m, s in others if m == top]
            best = tied[0]
            d = paired(records, experiment, reference, best, "reward_rate").get(p, EMPTY)
            base = rr[best][p].mean
            rel = _pct(d.mean, base)
            rel_ci = _pct(d.ci95, base)
            rel_s = f"{rel:+.1f}%" + (f" ± {rel_ci:.1f}%" if math.isfinite(rel_ci) else "")
            tie_s = f" (tied with {', '.join(tied[1:])})" if len(tied) > 1 else ""
            out.append(
                f"- {reference} − {best}{tie_s} at period {_period(p)}: {fmt_pm(d, signed=True)} "
                f"interesting cells/step ({rel_s} of {best}'s mean {fmt(base)}; "
                f"{d.n_maps} maps, {d.n} pairs) — {verdict(d, reference, best)}."
            )
    lm = lawnmower(records, experiment)
    if lm.n == 0:
        out.append("(b) No lawnmower records: adaptive vs lawnmower cannot be computed.")
        return out
    if not periods:
        return out
    out.append(
        f"(b) adaptive vs lawnmower (lawnmower mean {fmt_pm(lm)} interesting cells/step over "
        f"{lm.n_maps} maps; difference paired by map):"
    )
    ends = [(min(periods), "lowest period (highest bandwidth)"), (max(periods), "highest period (lowest bandwidth)")]
    if len(periods) == 1:
        ends = ends[:1]
    from corobot.sim.study.claims import MIN_LABELS, low_bandwidth_period

    labelled = low_bandwidth_period(records, experiment)
    if labelled is not None and labelled not in (min(periods), max(periods)):  # where fewer arrive, selectors agree
        ends.insert(1, (labelled, f"longest period where at least {MIN_LABELS} labels arrive"))
    for p, what in ends:
        present = [(rr[s][p].mean, s) for s in sels if p in rr[s] and math.isfinite(rr[s][p].mean)]
        if not present:
            continue
        # the best mean; on a tie the reference counts as best (no duplicate line)
        _, _, best = max((m, s == reference, s) for m, s in present)
        cands = [reference] if reference in sels else []
        if best not in cands:
            cands.append(best)
        for s in cands:
            d = versus_lawnmower(records, experiment, s, p)
            label = s + (" (best mean at this period)" if s == best else "")
            rel = _pct(d.mean, lm.mean)
            rel_ci = _pct(d.ci95, lm.mean)
            rel_s = f"{rel:+.1f}%" + (f" ± {rel_ci:.1f}%" if math.isfinite(rel_ci) else "")
            out.append(
                f"- {label} − lawnmower at the {what}, period {_period(p)}: {fmt_pm(d, signed=True)} "
                f"interesting cells/step ({rel_s} of lawnmower; {d.n_maps} maps) — "
                f"{verdict(d, s, 'lawnmower')}."
            )
    return out


def _protocol_line(protocol: Mapping) -> str:
    keys = [
        "experiments",
        "n_maps",
        "n_trials",
        "n_steps",
        "periods",
        "selectors",
        "n_topics",
        "map_size",
        "seed",
        "observations",
        "camera",
        "interest",
        "n_regions",
        "smoothing_cells",
    ]
    defaults = {"observations": ["oracle"], "camera": "procedural"}  # said only when not the paper's
    parts = []
    for k in keys:
        if k in protocol and not (k in defaults and protocol[k] == defaults[k]):
            v = protocol[k]
            if isinstance(v, (list, tuple)):
                v = ", ".join(_period(x) if isinstance(x, (int, float)) else str(x) for x in v)
            parts.append(f"{k}: {v}")
    return "; ".join(parts)


def summary_header(protocol: Mapping, reference: str = REFERENCE) -> list[str]:
    return [
        "# Study summary",
        "",
        f"Protocol — {_protocol_line(protocol)}.",
        "",
        f"Statistics — {STATS_NOTE} (reference: {reference}). Values are mean ± 95% CI "
        f'half-width; "no CI" means a single map. Reward rate in interesting cells / step '
        f"(higher is better); cross-entropy in nats/cell (lower is better).",
        "",
    ]


def tidy(lines: list[str]) -> str:
    text = "\n".join(lines)
    while "\n\n\n" in text:
        text = text.replace("\n\n\n", "\n\n")
    return text


def summary_markdown(
    records: list[dict],
    protocol: Mapping,
    experiments: Iterable[str],
    order: Iterable[str] = (),
    reference: str = REFERENCE,
) -> str:
    return tidy(summary_header(protocol, reference) + experiment_sections(records, experiments, order, reference))


def experiment_sections(
    records: list[dict],
    experiments: Iterable[str],
    order: Iterable[str] = (),
    reference: str = REFERENCE,
    heading: str = "{exp}",
) -> list[str]:
    """Markdown lines: per experiment, the table and the relative gains (``heading`` formats its title)."""
    experiments = list(experiments)
    rows = summary_rows(records, experiments, order, reference)
    lines: list[str] = []
    for exp in experiments:
        er = [r for r in rows if r["experiment"] == exp]
        lines += [f"## {heading.format(exp=exp)}", ""]
        if not er:
            lines += ["No records for this experiment.", ""]
            continue
        lines += [
            f"| period (steps) | selector | n_maps | n_rollouts | reward rate ± 95% CI "
            f"| cross-entropy ± 95% CI | Δreward vs {reference} ± 95% CI | CI excludes 0 |",
            "|---:|---|---:|---:|---:|---:|---:|:---:|",
        ]
        for r in er:
            rr = Estimate(r["reward_rate_mean"], math.nan, r["reward_rate_ci95"], r["n_maps"], r["n_rollouts"])
            ce = Estimate(r["cross_entropy_mean"], math.nan, r["cross_entropy_ci95"], r["n_maps"], 0)
            dr = Estimate(r["d_reward_vs_ref_mean"], math.nan, r["d_reward_vs_ref_ci95"], r["n_maps"], 0)
            ex = r["d_reward_ci_excludes_0"]
            ex_s = "—" if ex is None else ("yes" if ex else "no")
            period = "—" if r["period"] is None else _period(r["period"])
            lines.append(
                f"| {period} | {r['selector']} | {r['n_maps']} | {r['n_rollouts']} | {fmt_pm(rr)} "
                f"| {fmt_pm(ce)} | {fmt_pm(dr, signed=True)} | {ex_s} |"
            )
        lines += ["", "### Relative gains computed from the data", ""]
        for sentence in relative_gains(records, exp, order, reference):
            # a paragraph between lists needs blank lines around it in Markdown
            lines += [sentence] if sentence.startswith("- ") else ["", sentence, ""]
        lines.append("")
    return lines


def write_summary(
    study_dir: str | Path,
    records: list[dict],
    protocol: Mapping,
    experiments: Iterable[str],
    order: Iterable[str] = (),
    reference: str = REFERENCE,
) -> list[Path]:
    """Write ``summary.md`` and ``summary.csv`` into ``study_dir``; returns both paths.

    A study with more than one observation mode gets the per-mode tables and the mode comparison
    of ``sim.study.observation_summary`` instead.
    """
    from corobot.sim.study import observation_summary as O

    study_dir = Path(study_dir)
    experiments = list(experiments)
    if len(O.modes_in(records)) > 1:
        return O.write_summary(study_dir, records, protocol, experiments, order, reference)
    md = study_dir / "summary.md"
    cs = study_dir / "summary.csv"
    md.write_text(summary_markdown(records, protocol, experiments, order, reference))
    cs.write_text(summary_csv(summary_rows(records, experiments, order, reference)))
    return [md, cs]
