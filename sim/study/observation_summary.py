"""Observation modes compared: oracle, seen, learned, learned+prior and the lawnmower, per period.

Theory of operation: a study may run each unit in several observation modes
(``StudyConfig.observations``) on the same worlds with the same trial seeds.
Everything in ``sim.study.summary`` is per experiment and knows nothing of modes, so
it is applied to one mode at a time through ``only(records, mode)`` (that
mode's rollouts plus the lawnmower records, which every mode shares). The
comparison itself, per (experiment, selector, period, mode):

- reward rate: mean of per-map means ± 95% CI over maps (``sim.study.summary.curve``);
- ×oracle: the mode's mean / oracle's mean at the same (selector, period), with a 95% CI
  over maps by the linearised ratio estimator on per-map means (:func:`sim.study.stats.ratio_gain`:
  the modes share each map, so what moves both cancels); ×seen and seen/oracle alike;
- ×seen: a learned mode's mean / the ``seen`` mode's (true z at visited cells,
  the same spatial model): since learned/oracle = (seen/oracle) × (learned/seen),
  seen/oracle is what not knowing the unvisited map costs and learned/seen what
  perception costs (:func:`loss_split`);
- Δ vs oracle, Δ vs seen: mode − oracle (− seen) paired on (map, trial, period) -- the
  same world and trial seed -- with ``sim.study.summary.paired`` (per-map means, then 95% CI);
- Δ vs lawnmower: paired by map with ``sim.study.summary.versus_lawnmower``;
- AMI visited / map: adjusted mutual information between learned and true
  dominant topic over the visited cells / over the whole predicted map,
  mean ± 95% CI over per-map means (learned modes only).

A record without an ``observation`` field is an oracle rollout (written
before modes existed). Invariants: no mode's numbers are ever pooled with
another's; a missing partner (no oracle, no lawnmower) gives an empty cell,
never a made-up number.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Mapping

from corobot.sim.study import summary as S
from corobot.sim.study.experiment import observation_of
from corobot.sim.study.stats import per_map_means, ratio_gain
from corobot.vehicle.observation import STUDY_OBSERVATION_MODES as OBSERVATION_MODES

AMI = {"ami_visited": "AMI visited", "ami_map": "AMI map"}
OBS_NOTE = (
    "every mode ran on the same worlds and trial seeds; ×oracle = the mode's mean reward / oracle's at "
    "the same (selector, period); ×seen = a learned mode's / seen's (seen: the true topics at visited "
    "cells only, the learned modes' spatial model elsewhere; so ×oracle = seen's ×oracle × ×seen, the "
    "map's share of the loss times perception's); a ratio's 95% CI is over maps, by the linearised ratio "
    "estimator on per-map means (Cochran 6.9); Δ vs oracle and Δ vs seen paired on (map, trial, "
    "period); Δ vs lawnmower paired by "
    "map; AMI = adjusted mutual information between the learned and the true dominant topic "
    "(1 = recovered, 0 = chance level), over the visited cells and over the whole predicted map"
)
OBS_FIELDS = [
    "reward_ratio_vs_oracle",
    "reward_ratio_vs_oracle_ci95",
    "reward_ratio_vs_seen",
    "reward_ratio_vs_seen_ci95",
    "seen_ratio_vs_oracle",
    "seen_ratio_vs_oracle_ci95",
    "d_reward_vs_oracle_mean",
    "d_reward_vs_oracle_ci95",
    "d_reward_vs_oracle_ci_excludes_0",
    "d_reward_vs_seen_mean",
    "d_reward_vs_seen_ci95",
    "d_reward_vs_seen_ci_excludes_0",
    "d_reward_vs_lawnmower_mean",
    "d_reward_vs_lawnmower_ci95",
    "d_reward_vs_lawnmower_ci_excludes_0",
    "ami_visited_mean",
    "ami_visited_ci95",
    "ami_map_mean",
    "ami_map_ci95",
]
CSV_FIELDS = S.CSV_FIELDS[:3] + ["observation"] + S.CSV_FIELDS[3:] + OBS_FIELDS


def modes_in(records: Iterable[dict], experiment: str | None = None) -> list[str]:
    """Observation modes with rollouts (for ``experiment``, or any), in OBSERVATION_MODES order."""
    present = {
        observation_of(r)
        for r in records
        if r.get("kind") == "rollout" and (experiment is None or r.get("experiment") == experiment)
    }
    return [m for m in OBSERVATION_MODES if m in present] + sorted(present - set(OBSERVATION_MODES))


def only(records: Iterable[dict], mode: str) -> list[dict]:
    """The rollouts of one mode, plus every non-rollout record (the shared lawnmower)."""
    return [r for r in records if r.get("kind") != "rollout" or observation_of(r) == mode]


def versus_mode(
    records: Iterable[dict], experiment: str, selector: str, mode: str, base: str, metric: str = "reward_rate"
) -> dict[float, S.Estimate]:
    """{period: Estimate of (mode − base)} for one selector, paired on (map, trial, period)."""
    relabelled = [
        dict(r, selector=observation_of(r))
        for r in S.rollouts(records, experiment)
        if r["selector"] == selector and observation_of(r) in (mode, base)
    ]
    return S.paired(relabelled, experiment, mode, base, metric)


def versus_oracle(
    records: Iterable[dict], experiment: str, selector: str, mode: str, metric: str = "reward_rate"
) -> dict[float, S.Estimate]:
    """{period: Estimate of (mode − oracle)} for one selector, paired on (map, trial, period)."""
    return versus_mode(records, experiment, selector, mode, "oracle", metric)


def _ratio(a: float, b: float) -> float:
    return a / b if math.isfinite(a) and math.isfinite(b) and b != 0 else math.nan


def ratio_ci(subsets: Mapping[str, list[dict]], experiment: str, selector: str, period: float, mode: str, base: str):
    """95% CI half-width of ``mode``'s mean reward / ``base``'s for one (selector, period), over the maps
    both ran (:func:`sim.study.stats.ratio_gain`); NaN with a mode missing or fewer than 2 maps."""
    if mode not in subsets or base not in subsets:
        return math.nan
    means = [
        per_map_means(subsets[m], "rollout", experiment=experiment, selector=selector, period=period)
        for m in (mode, base)
    ]
    return ratio_gain(*means).ci95


def is_learned(mode: str) -> bool:
    """A mode that sees through perception (not the oracle, not seen's true z)."""
    return mode not in ("oracle", "seen")


def loss_split(records: list[dict], experiment: str, selector: str, mode: str) -> dict[float, dict[str, float]]:
    """{period: {"vs_oracle", "seen_vs_oracle", "vs_seen"}}: ratios of ``mode``'s, seen's and oracle's mean
    reward (mean of per-map means) for one selector; NaN where a partner mode is missing. vs_oracle equals
    seen_vs_oracle × vs_seen whenever all three are finite."""
    curves = {m: S.curve(only(records, m), experiment, selector, "reward_rate") for m in (mode, "seen", "oracle")}
    out = {}
    for p, est in curves[mode].items():
        if est.n == 0:
            continue
        seen, oracle = curves["seen"].get(p, S.EMPTY).mean, curves["oracle"].get(p, S.EMPTY).mean
        out[p] = dict(
            vs_oracle=_ratio(est.mean, oracle), seen_vs_oracle=_ratio(seen, oracle), vs_seen=_ratio(est.mean, seen)
        )
    return out


def loss_split_text(records: list[dict], experiment: str, selector: str, mode: str) -> str:
    """One sentence: per period, mode/oracle = seen/oracle × mode/seen ('' when seen or oracle is missing)."""
    parts = [
        f"period {p:g}: {r['vs_oracle']:.2f} = {r['seen_vs_oracle']:.2f} × {r['vs_seen']:.2f}"
        for p, r in sorted(loss_split(records, experiment, selector, mode).items())
        if all(math.isfinite(v) for v in r.values())
    ]
    if not parts:
        return ""
    return (
        f"{selector}, {mode}/oracle = seen/oracle (the unvisited map's share) × {mode}/seen (perception's "
        f"share) — " + "; ".join(parts)
    )


def comparison_rows(records: list[dict], experiment: str, order: Iterable[str] = ()) -> list[dict]:
    """One row per (selector, period, mode) of ``experiment``: the numbers of the module docstring."""
    modes = modes_in(records, experiment)
    subsets = {m: only(records, m) for m in modes}
    rows = []
    for sel in S.selectors_in(records, experiment, order):
        curves = {m: {k: S.curve(subsets[m], experiment, sel, k) for k in ("reward_rate", *AMI)} for m in modes}
        vs_oracle = {m: versus_oracle(records, experiment, sel, m) for m in modes if m != "oracle"}
        vs_seen = {m: versus_mode(records, experiment, sel, m, "seen") for m in modes if is_learned(m)}
        for p in S.periods_in(records, experiment):
            oracle = curves["oracle"]["reward_rate"].get(p, S.EMPTY) if "oracle" in curves else S.EMPTY
            seen = curves["seen"]["reward_rate"].get(p, S.EMPTY) if "seen" in curves else S.EMPTY
            ci = lambda mode, base: ratio_ci(subsets, experiment, sel, p, mode, base)  # noqa: E731
            for m in modes:
                rr = curves[m]["reward_rate"].get(p, S.EMPTY)
                if rr.n == 0:
                    continue
                do = vs_oracle[m].get(p, S.EMPTY) if m in vs_oracle else S.EMPTY
                ds = vs_seen[m].get(p, S.EMPTY) if m in vs_seen and "seen" in curves else S.EMPTY
                dl = S.versus_lawnmower(subsets[m], experiment, sel, p)
                av = curves[m]["ami_visited"].get(p, S.EMPTY)
                am = curves[m]["ami_map"].get(p, S.EMPTY)
                rows.append(
                    dict(
                        experiment=experiment,
                        period=p,
                        selector=sel,
                        observation=m,
                        n_maps=rr.n_maps,
                        n_rollouts=rr.n,
                        reward_rate_mean=rr.mean,
                        reward_rate_ci95=rr.ci95,
                        reward_ratio_vs_oracle=_ratio(rr.mean, oracle.mean) if m != "oracle" else math.nan,
                        reward_ratio_vs_oracle_ci95=ci(m, "oracle") if m != "oracle" else math.nan,
                        reward_ratio_vs_seen=_ratio(rr.mean, seen.mean) if is_learned(m) else math.nan,
                        reward_ratio_vs_seen_ci95=ci(m, "seen") if is_learned(m) else math.nan,
                        seen_ratio_vs_oracle=_ratio(seen.mean, oracle.mean) if is_learned(m) else math.nan,
                        seen_ratio_vs_oracle_ci95=ci("seen", "oracle") if is_learned(m) else math.nan,
                        d_reward_vs_oracle_mean=do.mean,
                        d_reward_vs_oracle_ci95=do.ci95,
                        d_reward_vs_oracle_ci_excludes_0=do.excludes_zero,
                        d_reward_vs_seen_mean=ds.mean,
                        d_reward_vs_seen_ci95=ds.ci95,
                        d_reward_vs_seen_ci_excludes_0=ds.excludes_zero,
                        d_reward_vs_lawnmower_mean=dl.mean,
                        d_reward_vs_lawnmower_ci95=dl.ci95,
                        d_reward_vs_lawnmower_ci_excludes_0=dl.excludes_zero,
                        ami_visited_mean=av.mean,
                        ami_visited_ci95=av.ci95,
                        ami_map_mean=am.mean,
                        ami_map_ci95=am.ci95,
                        _d_oracle=do,
                        _d_seen=ds,
                        _d_lawn=dl,
                    )
                )
    return rows


def summary_rows(
    records: list[dict], experiments: Iterable[str], order: Iterable[str] = (), reference: str = S.REFERENCE
) -> list[dict]:
    """The summary.csv rows of a multi-mode study: sim.study.summary's rows per mode + the comparison columns."""
    rows = []
    for exp in experiments:
        extra = {(r["period"], r["selector"], r["observation"]): r for r in comparison_rows(records, exp, order)}
        for i, mode in enumerate(modes_in(records, exp) or ["oracle"]):
            for row in S.summary_rows(only(records, mode), [exp], order, reference):
                if row["selector"] == "lawnmower":
                    if i > 0:
                        continue  # one lawnmower row: every mode shares it
                    row["observation"] = None
                else:
                    row["observation"] = mode
                ex = extra.get((row["period"], row["selector"], mode), {})
                rows.append(
                    {**{k: ex.get(k, math.nan if not k.endswith("excludes_0") else None) for k in OBS_FIELDS}, **row}
                )
    return rows


def _est(mean: float, ci95: float) -> S.Estimate:
    return S.Estimate(mean, math.nan, ci95, 0, 0)


def comparison_section(
    records: list[dict], experiment: str, order: Iterable[str] = (), reference: str = S.REFERENCE
) -> list[str]:
    """Markdown lines: the mode comparison table of one experiment and what it allows one to read."""
    rows = comparison_rows(records, experiment, order)
    lines = [f"## {experiment} — observation modes compared", "", f"{OBS_NOTE[0].upper()}{OBS_NOTE[1:]}.", ""]
    if not rows:
        return lines + ["No rollouts for this experiment.", ""]
    lines += [
        "| selector | period (steps) | observation | n_maps | reward rate ± 95% CI | ×oracle ± 95% CI | ×seen ± 95% CI "
        "| Δ vs oracle ± 95% CI | Δ vs seen ± 95% CI | Δ vs lawnmower ± 95% CI | AMI visited ± 95% CI "
        "| AMI map ± 95% CI |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def ratio(r: dict, name: str) -> str:
        v, ci = r[name], r[f"{name}_ci95"]
        if not math.isfinite(v):
            return "—"
        return f"{v:.3f}" if not math.isfinite(ci) else f"{v:.3f} ± {ci:.3f}"

    for r in rows:
        lines.append(
            f"| {r['selector']} | {r['period']:g} | {r['observation']} | {r['n_maps']} "
            f"| {S.fmt_pm(_est(r['reward_rate_mean'], r['reward_rate_ci95']))} "
            f"| {ratio(r, 'reward_ratio_vs_oracle')} | {ratio(r, 'reward_ratio_vs_seen')} "
            f"| {S.fmt_pm(r['_d_oracle'], signed=True)} | {S.fmt_pm(r['_d_seen'], signed=True)} "
            f"| {S.fmt_pm(r['_d_lawn'], signed=True)} "
            f"| {S.fmt_pm(_est(r['ami_visited_mean'], r['ami_visited_ci95']), 3)} "
            f"| {S.fmt_pm(_est(r['ami_map_mean'], r['ami_map_ci95']), 3)} |"
        )
    lm = S.lawnmower(records, experiment)
    lines += [
        "",
        f"Lawnmower (shared by every mode): {S.fmt_pm(lm)} interesting cells/step over {lm.n_maps} maps."
        if lm.n
        else "No lawnmower records: Δ vs lawnmower cannot be computed.",
        "",
    ]
    sels = S.selectors_in(records, experiment, order)
    sel = reference if reference in sels else sels[0]
    periods = sorted({r["period"] for r in rows if r["selector"] == sel})
    if not periods:
        return lines
    ends = sorted({periods[0], periods[-1]})
    lines += [f"What can be read ({sel}, at the lowest and highest period):", ""]
    for m in modes_in(records, experiment):
        split = loss_split_text(records, experiment, sel, m) if is_learned(m) else ""
        if split:
            lines.append(f"- {split}.")
    for r in rows:
        if r["selector"] != sel or r["period"] not in ends:
            continue
        if r["observation"] != "oracle":
            lines.append(
                f"- {r['observation']} − oracle at period {r['period']:g}: "
                f"{S.fmt_pm(r['_d_oracle'], signed=True)} — "
                f"{S.verdict(r['_d_oracle'], r['observation'], 'oracle')}."
            )
        if is_learned(r["observation"]) and r["_d_seen"].n:
            lines.append(
                f"- {r['observation']} − seen at period {r['period']:g}: "
                f"{S.fmt_pm(r['_d_seen'], signed=True)} — "
                f"{S.verdict(r['_d_seen'], r['observation'], 'seen')}."
            )
        lines.append(
            f"- {r['observation']} − lawnmower at period {r['period']:g}: "
            f"{S.fmt_pm(r['_d_lawn'], signed=True)} — "
            f"{S.verdict(r['_d_lawn'], r['observation'], 'lawnmower')}."
        )
    return lines + [""]


def summary_markdown(
    records: list[dict],
    protocol: Mapping,
    experiments: Iterable[str],
    order: Iterable[str] = (),
    reference: str = S.REFERENCE,
) -> str:
    """The comparison per experiment first, then sim.study.summary's tables and sentences for each mode alone."""
    experiments = list(experiments)
    lines = S.summary_header(protocol, reference)
    for exp in experiments:
        lines += comparison_section(records, exp, order, reference)
    for mode in modes_in(records):
        lines += S.experiment_sections(
            only(records, mode), experiments, order, reference, heading="{exp} — " + mode + " observation"
        )
    return S.tidy(lines)


def write_summary(
    study_dir: str | Path,
    records: list[dict],
    protocol: Mapping,
    experiments: Iterable[str],
    order: Iterable[str] = (),
    reference: str = S.REFERENCE,
) -> list[Path]:
    """``summary.md`` and ``summary.csv`` of a multi-mode study (the files sim.study.summary writes otherwise)."""
    study_dir = Path(study_dir)
    experiments = list(experiments)
    md, cs = study_dir / "summary.md", study_dir / "summary.csv"
    md.write_text(summary_markdown(records, protocol, experiments, order, reference))
    cs.write_text(S.summary_csv(summary_rows(records, experiments, order, reference), CSV_FIELDS))
    return [md, cs]
