"""Calibration: which world regime reproduces the paper's lawnmower gains?

Theory of operation
-------------------
The paper reports what its adaptive planner gains over a lawnmower survey --
up to +230% reward at high bandwidth and +29.7% at very low bandwidth -- but
not how it drew its worlds. Those gains depend strongly on the world: with
interest ``p_k ~ U(0, 1)`` half of every map is interesting and a lawnmower
already collects half the reward there is. So the regime is a protocol
parameter, and this module finds the one the paper stood in from data:

1. a grid of regimes, interest prior x Voronoi regions x mixing smoothness
   (``CalibrationConfig``), every other protocol field fixed;
2. per regime, ``n_maps`` maps x ``n_trials`` trials of the study's own unit
   (:func:`sim.study.experiment.run_unit`: same worlds, seeds, planner and
   lawnmower as ``corobot experiment``) at two labelling periods only: the
   protocol's highest bandwidth (period 1) and its lowest *at which labels
   still arrive*: the longest period of the study's grid at which at least
   two labels reach the vehicle in ``n_steps`` steps
   (:func:`sim.study.rollout.longest_labelled_period`; 80 steps in a 300-step
   mission -- at 160 one label arrives and at 320 none, so no selector's
   choice could reach the reward model and the paper's "+29.7% at very low
   bandwidth" would be about a vehicle that learns nothing);
3. per regime and period, the gain ``G = mean_m A_m / mean_m L_m - 1`` (A_m:
   the adaptive reward rate of map m averaged over its trials, L_m: the
   lawnmower's, averaged over its 8 paths), with a 95% CI over maps from the
   linearised ratio estimator (:func:`sim.study.stats.ratio_gain`);
4. the regime nearest to the paper's two gains, distance measured on reward
   ratios: ``d = sqrt(ln((1+G1)/(1+2.30))^2 + ln((1+G_low)/(1+0.297))^2)``
   (a miss by a factor 1.1 counts the same at either end).

Which selector: the paper's, ``regret``. At period 1 a label arrives the
step after its request, so only one image is ever waiting and every
selector gives the same rollout (``tests/unit/test_calibrate.py`` checks
it); at the low period two or more labels arrive and the selector matters,
so the gain measured there is regret's, as the paper's figure is. (Before,
the low period was 320 steps, where no label arrives and any selector gave
the same rollout: the calibration ran ``uniform``; its results are not
comparable and a folder written so is refused by the protocol check.)

Files in the output folder: ``protocol.json`` (the fixed fields; resuming
with other ones is refused, growing the grid is not), ``results.jsonl``
(the study's records, each with its ``regime``; units on disk are skipped
on a rerun), ``calibration.csv`` / ``calibration.json`` (the table and the
nearest regime) and ``calibration_surface.png`` / ``calibration_gains.png``.
The command line (``corobot calibrate``) is :mod:`sim.study.calibrate_cli`;
this module is the calibration itself: the grid, the table, the files and the
figures. Invariants: nothing is fitted to the targets -- every number is a plain
estimate over maps; a regime whose lawnmower collects nothing has no gain
(nan), never an infinite one.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from corobot.shared import jsonl
from corobot.shared.errors import ConfigError
from corobot.sim.study.experiment import StudyConfig, is_study_record, run_unit
from corobot.sim.study.stats import Gain, clustered, per_map_means, ratio_gain
from corobot.sim.study.summary import MIN_LABELS  # labels that must arrive at the low period: the claims' rule

PAPER_GAINS = (2.30, 0.297)  # reward over the lawnmower at the highest and the lowest bandwidth
SELECTOR = "regret"  # the paper's: at the low period, where labels arrive, the selector matters (docstring)
RESULTS_FILE = "results.jsonl"
PROTOCOL_FILE = "protocol.json"
FIXED_FIELDS = (
    "n_maps",
    "n_trials",
    "n_topics",
    "n_steps",
    "map_size",
    "lane_spacing",
    "high_period",
    "low_period",
    "seed",
)


@dataclass(frozen=True, slots=True, kw_only=True)
class CalibrationConfig:
    interests: tuple[str, ...] = ("uniform", "bernoulli:0.25", "khot:2", "khot:1")
    regions: tuple[int, ...] = (10, 30, 100)
    smoothing: tuple[float, ...] = (1.0, 3.0)
    n_maps: int = 10
    n_trials: int = 1
    n_topics: int = 8
    n_steps: int = 300
    map_size: int = 100
    lane_spacing: int = 5
    high_period: float = 1.0
    low_period: float | None = None  # None: the longest of the study's periods where MIN_LABELS labels arrive
    seed: int = 0

    def regimes(self) -> list[StudyConfig]:
        """One validated voronoi-only StudyConfig per grid point (interest outermost, smoothing innermost)."""
        out = []
        for interest in self.interests:
            for regions in self.regions:
                for smoothing in self.smoothing:
                    c = StudyConfig(
                        experiments=("voronoi",),
                        n_maps=self.n_maps,
                        n_trials=self.n_trials,
                        periods=(float(self.high_period), self.low()),
                        selectors=(SELECTOR,),
                        n_steps=self.n_steps,
                        n_topics=self.n_topics,
                        map_size=self.map_size,
                        lane_spacing=self.lane_spacing,
                        seed=self.seed,
                        interest=interest,
                        n_regions=int(regions),
                        smoothing_cells=float(smoothing),
                    )
                    c.validate()
                    out.append(dataclasses.replace(c, interest=str(c.interest_prior())))
        return out

    def low(self) -> float:
        """The low-bandwidth period: ``low_period``, or by default the longest of the study's periods
        (:class:`sim.study.experiment.StudyConfig`) at which MIN_LABELS labels arrive in ``n_steps``."""
        if self.low_period is not None:
            return float(self.low_period)
        from corobot.sim.study.rollout import longest_labelled_period

        found = longest_labelled_period(StudyConfig().periods, self.n_steps, MIN_LABELS)
        if found is None:
            raise ConfigError(
                "n_steps",
                f"in {self.n_steps} steps fewer than {MIN_LABELS} labels arrive at every "
                f"period of the study; give --periods HIGH,LOW",
            )
        return found

    def validate(self) -> None:
        from corobot.sim.study.rollout import labels_arriving

        for name in ("interests", "regions", "smoothing"):
            if not getattr(self, name):
                raise ConfigError(name, "give at least one value")
            if len(set(getattr(self, name))) != len(getattr(self, name)):
                raise ConfigError(name, f"each value once, got {getattr(self, name)}")
        if not 0 < self.high_period < self.low():
            raise ConfigError(
                "periods",
                f"need 0 < high-bandwidth period < low-bandwidth period, got {self.high_period:g} and {self.low():g}",
            )
        if labels_arriving(self.low(), self.n_steps) < MIN_LABELS:
            raise ConfigError(
                "periods",
                f"at period {self.low():g} only {labels_arriving(self.low(), self.n_steps)} "
                f"label(s) arrive in {self.n_steps} steps: every selector would give the "
                f"same rollout; choose a low-bandwidth period where {MIN_LABELS} arrive "
                f"(at most {(self.n_steps - 1) // MIN_LABELS:g} steps)",
            )
        self.regimes()  # ConfigError naming interest, n_regions, smoothing_cells, n_maps, ...


def regime_label(config: StudyConfig) -> str:
    """``"khot:2 / 30 regions / 3 cells"``: the regime's key in results.jsonl and in the table."""
    return f"{config.interest} / {config.n_regions} regions / {config.smoothing_cells:g} cells"


def calibration_unit(unit: tuple[str, StudyConfig, int, int]) -> list[dict]:
    """The study's unit (one map, one trial) of one regime; its records tagged with the regime."""
    label, config, map_index, trial = unit
    return [dict(r, regime=label) for r in run_unit((config, "voronoi", map_index, trial))]


# ---------------------------------------------------------------- statistics


def distance_to_paper(high: Gain, low: Gain, targets: tuple[float, float] = PAPER_GAINS) -> float:
    """Euclidean distance of the two reward ratios to the paper's, in log ratio (nan if either is missing)."""
    if not (math.isfinite(high.gain) and math.isfinite(low.gain)) or min(1 + high.gain, 1 + low.gain) <= 0:
        return math.nan
    return math.hypot(math.log((1 + high.gain) / (1 + targets[0])), math.log((1 + low.gain) / (1 + targets[1])))


def table(config: CalibrationConfig, records: list[dict]) -> list[dict]:
    """One row per regime of the grid: lawnmower rate, both gains with CIs, distance to the paper."""
    by_regime: dict[str, list[dict]] = {}
    for r in records:
        regime = r.get("regime")
        if isinstance(regime, str):  # a regime_label; anything else belongs to no row
            by_regime.setdefault(regime, []).append(r)
    rows = []
    for regime in config.regimes():
        label = regime_label(regime)
        recs = by_regime.get(label, [])
        lawn = per_map_means(recs, "lawnmower")
        high = ratio_gain(per_map_means(recs, "rollout", period=config.high_period), lawn)
        low = ratio_gain(per_map_means(recs, "rollout", period=config.low()), lawn)
        lm = clustered({m: [v] for m, v in lawn.items()})
        rows.append(
            dict(
                regime=label,
                interest=regime.interest,
                n_regions=regime.n_regions,
                smoothing_cells=regime.smoothing_cells,
                n_maps=min(high.n_maps, low.n_maps),
                lawnmower_rate=lm.mean,
                lawnmower_ci95=lm.ci95,
                gain_high=high.gain,
                gain_high_ci95=high.ci95,
                gain_low=low.gain,
                gain_low_ci95=low.ci95,
                high_covers_paper=high.covers(PAPER_GAINS[0]),
                low_covers_paper=low.covers(PAPER_GAINS[1]),
                distance=distance_to_paper(high, low),
            )
        )
    return rows


def nearest(rows: list[dict]) -> dict | None:
    """The row with the smallest distance to the paper's gains (None if no row has both gains)."""
    scored = [r for r in rows if math.isfinite(r["distance"])]
    return min(scored, key=lambda r: r["distance"]) if scored else None


# ---------------------------------------------------------------- running


def _protocol(config: CalibrationConfig) -> dict:
    """The fixed fields (the low period resolved) and the selector: a folder made otherwise is refused."""
    fields = {k: config.low() if k == "low_period" else getattr(config, k) for k in FIXED_FIELDS}
    return {**fields, "selector": SELECTOR}


def _check_protocol(out: Path, config: CalibrationConfig) -> None:
    path = out / PROTOCOL_FILE
    protocol = _protocol(config)
    if not path.exists():
        path.write_text(json.dumps(protocol, indent=2) + "\n")
        return
    try:
        saved = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError(str(path), f"unreadable calibration protocol ({exc}); use a new --out folder") from None
    for key, value in protocol.items():
        if saved.get(key) != value:
            raise ConfigError(
                key,
                f"{out} holds a calibration made with {key}={saved.get(key)!r}, not {value!r}: "
                f"use a new --out folder or the same settings",
            )


def read_records(out: Path) -> list[dict]:
    """Every record of results.jsonl once (a unit rerun after a torn write supersedes its first copy)."""
    latest: dict[tuple, dict] = {}
    for r in jsonl.read(Path(out) / RESULTS_FILE):
        # a calibration record is a study record tagged with its regime; anything else (a hand-edited line, a
        # list where an id belongs) is ignored, never fatal, so done_units and table read only fields that are there
        if not (is_study_record(r) and isinstance(r.get("regime"), str)):
            continue
        latest[(r["regime"], r["kind"], r["map"], r.get("trial"), r.get("period"), r.get("path"))] = r
    return list(latest.values())


def done_units(records: Iterable[dict]) -> set[tuple[str, int, int]]:
    """(regime, map, trial) whose two rollouts (and, for trial 0, the lawnmower paths) are on disk."""
    periods: dict[tuple[str, int, int], set] = {}
    lawn = set()
    for r in records:
        if r.get("kind") == "rollout":
            periods.setdefault((r["regime"], r["map"], r["trial"]), set()).add(r["period"])
        elif r.get("kind") == "lawnmower":
            lawn.add((r["regime"], r["map"], 0))
    return {k for k, p in periods.items() if len(p) >= 2 and (k[2] != 0 or k in lawn)}


def run_calibration(
    config: CalibrationConfig,
    out: str | Path,
    *,
    workers: int | None = None,
    progress: bool = True,
    scheduler: str | None = None,
) -> list[dict]:
    """Run (or resume) the grid into ``out``; returns the table (see :func:`table`)."""
    from tqdm import tqdm

    from corobot.sim.study.executors import unit_results

    config.validate()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _check_protocol(out, config)
    records = read_records(out)
    done = done_units(records)
    todo = [
        (regime_label(c), c, m, t)
        for c in config.regimes()
        for m in range(config.n_maps)
        for t in range(config.n_trials)
        if (regime_label(c), m, t) not in done
    ]
    bar = tqdm(
        total=len(todo),
        unit="unit",
        desc=f"calibration ({len(done)} units already done)",
        disable=not (progress and sys.stderr.isatty()),
    )
    with (
        jsonl.Appender(out / RESULTS_FILE) as sink,
        unit_results(calibration_unit, todo, workers=workers, scheduler=scheduler) as results,
    ):
        try:
            for unit_records in results:
                sink.append_many(unit_records)  # one unit, one fsynced write
                records.extend(unit_records)
                bar.update(1)
        finally:
            bar.close()
    rows = table(config, records)
    write_outputs(out, config, rows)
    return rows


# ---------------------------------------------------------------- reporting

CSV_FIELDS = [
    "regime",
    "interest",
    "n_regions",
    "smoothing_cells",
    "n_maps",
    "lawnmower_rate",
    "lawnmower_ci95",
    "gain_high",
    "gain_high_ci95",
    "gain_low",
    "gain_low_ci95",
    "high_covers_paper",
    "low_covers_paper",
    "distance",
]


def _pct(g: float, ci: float) -> str:
    if not math.isfinite(g):
        return "—"
    return f"{100 * g:+.0f}%" + (f" ± {100 * ci:.0f}%" if math.isfinite(ci) else " (no CI)")


def protocol_caption(config: CalibrationConfig) -> str:
    return (
        f"{config.n_maps} maps × {config.n_trials} trials per regime, {config.n_steps} steps, "
        f"{config.map_size}×{config.map_size} cells, {config.n_topics} topics, lanes {config.lane_spacing} cells "
        f"apart, seed {config.seed};\n"
        f"selector {SELECTOR}, the paper's; low period: the longest where ≥ {MIN_LABELS} labels arrive"
    )


def verdict_text(config: CalibrationConfig, rows: list[dict]) -> list[str]:
    best = nearest(rows)
    t_hi, t_lo = PAPER_GAINS
    if best is None:
        return ["No regime has both gains: nothing to compare with the paper."]
    hi = "inside" if best["high_covers_paper"] else "outside"
    lo = "inside" if best["low_covers_paper"] else "outside"
    return [
        f"Nearest to the paper (+{100 * t_hi:.0f}% at period {config.high_period:g}, +{100 * t_lo:.1f}% at "
        f"period {config.low():g}): {best['regime']} — {_pct(best['gain_high'], best['gain_high_ci95'])} "
        f"(paper {hi} the 95% CI) and {_pct(best['gain_low'], best['gain_low_ci95'])} (paper {lo}); "
        f"distance {best['distance']:.2f} in log reward ratio (0 = both reproduced; 0.1 ≈ a 10% miss)."
    ]


def text_table(config: CalibrationConfig, rows: list[dict]) -> str:
    head = (
        f"| regime (interest / regions / mixing) | maps | lawnmower rate | gain at period {config.high_period:g} "
        f"(paper +{100 * PAPER_GAINS[0]:.0f}%) | gain at period {config.low():g} "
        f"(paper +{100 * PAPER_GAINS[1]:.1f}%) | distance |"
    )
    lines = [head, "|---|---:|---:|---:|---:|---:|"]
    best = nearest(rows)
    for r in rows:
        mark = " **(nearest)**" if best is r else ""
        lm = "—" if not math.isfinite(r["lawnmower_rate"]) else f"{r['lawnmower_rate']:.3f}"
        d = "—" if not math.isfinite(r["distance"]) else f"{r['distance']:.2f}"
        lines.append(
            f"| {r['regime']}{mark} | {r['n_maps']} | {lm} | {_pct(r['gain_high'], r['gain_high_ci95'])} "
            f"| {_pct(r['gain_low'], r['gain_low_ci95'])} | {d} |"
        )
    return "\n".join(lines)


def write_outputs(out: Path, config: CalibrationConfig, rows: list[dict]) -> list[Path]:
    """calibration.csv, calibration.json and the two figures; returns their paths."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    w.writeheader()

    def cell(v):
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            return ""
        return f"{v:.6g}" if isinstance(v, float) else v

    for r in rows:
        w.writerow({k: cell(r[k]) for k in CSV_FIELDS})
    clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()} for r in rows]
    best = nearest(rows)
    paths = [out / "calibration.csv", out / "calibration.json"]
    paths[0].write_text(buf.getvalue())
    paths[1].write_text(
        json.dumps(
            dict(
                protocol=_protocol(config),
                paper_gains=PAPER_GAINS,
                selector=SELECTOR,
                nearest=None if best is None else best["regime"],
                verdict=verdict_text(config, rows),
                rows=clean,
            ),
            indent=2,
        )
        + "\n"
    )
    from corobot.sim.study.figure_style import save  # matplotlib: only when the figures are drawn

    paths.append(save(fig_surface(config, rows), out / "calibration_surface.png"))
    paths.append(save(fig_gains(config, rows), out / "calibration_gains.png"))
    return paths


# ---------------------------------------------------------------- figures


def fig_surface(config: CalibrationConfig, rows: list[dict]):
    """Gain heat maps: rows = the two periods, columns = smoothing; cells = interest prior x regions."""
    import numpy as np

    from corobot.sim.study.figure_style import plt

    interests = [str(c) for c in dict.fromkeys(r["interest"] for r in rows)]
    regions = sorted({r["n_regions"] for r in rows})
    smooth = sorted({r["smoothing_cells"] for r in rows})
    at = {(r["interest"], r["n_regions"], r["smoothing_cells"]): r for r in rows}
    best = nearest(rows)
    size = (max(7.0, 3.6 * len(smooth) + 2.2), 2 * (1.1 + 0.55 * len(interests)) + 1.8)
    fig, axes = plt.subplots(2, len(smooth), figsize=size, squeeze=False, layout="constrained")
    for i, (key, period, target) in enumerate(
        (("gain_high", config.high_period, PAPER_GAINS[0]), ("gain_low", config.low(), PAPER_GAINS[1]))
    ):
        values = np.array([[[at[(q, n, s)][key] for n in regions] for q in interests] for s in smooth]) * 100
        finite = values[np.isfinite(values)]
        span = max([abs(target) * 100, *np.abs(finite)]) if finite.size else 1.0
        im = None
        for j, s in enumerate(smooth):
            ax = axes[i, j]
            im = ax.imshow(values[j], cmap="RdBu", vmin=-span, vmax=span, aspect="auto")
            for yi, q in enumerate(interests):
                for xi, n in enumerate(regions):
                    r = at[(q, n, s)]
                    dark = math.isfinite(r[key]) and abs(100 * r[key]) > 0.6 * span  # white on a dark cell
                    ax.text(
                        xi,
                        yi,
                        _pct(r[key], r[key + "_ci95"]).replace(" ± ", "\n± "),
                        ha="center",
                        va="center",
                        fontsize=7,
                        color="w" if dark else "k",
                    )
                    if best is r:
                        ax.add_patch(plt.Rectangle((xi - 0.5, yi - 0.5), 1, 1, fill=False, ec="k", lw=2.5))
            ax.set_xticks(range(len(regions)), [str(n) for n in regions])
            ax.set_yticks(range(len(interests)), interests if j == 0 else [""] * len(interests))
            ax.set_xlabel("Voronoi regions")
            ax.set_title(f"period {period:g}, mixing {s:g} cell{'s' if s != 1 else ''}", fontsize=9)
        if im is not None:  # a grid has one smoothing value at least (CalibrationConfig)
            cb = fig.colorbar(im, ax=list(axes[i]), shrink=0.9)
            cb.set_label(f"gain over lawnmower, % (paper {100 * target:+.1f}%)", fontsize=8)
    fig.suptitle(
        "Calibration: adaptive gain over the lawnmower by world regime (black box: nearest to the paper)\n"
        + protocol_caption(config)
        + "\ncells: mean(adaptive)/mean(lawnmower) − 1 over maps ± 95% CI "
        "(linearised ratio estimator)",
        fontsize=9,
    )
    return fig


def fig_gains(config: CalibrationConfig, rows: list[dict]):
    """Each regime's (gain at high bandwidth, gain at low bandwidth) with 95% CIs, beside the paper's point."""
    from corobot.sim.study.figure_style import plt

    fig, ax = plt.subplots(figsize=(8.5, 6.2), layout="constrained")
    interests = list(dict.fromkeys(r["interest"] for r in rows))
    regions = sorted({r["n_regions"] for r in rows})
    markers = "osD^vP*X"
    cmap = plt.get_cmap("viridis")
    for r in rows:
        if not (math.isfinite(r["gain_high"]) and math.isfinite(r["gain_low"])):
            continue
        c = cmap(0.85 * regions.index(r["n_regions"]) / max(1, len(regions) - 1))  # no pale yellow on white
        xerr = 100 * r["gain_high_ci95"] if math.isfinite(r["gain_high_ci95"]) else None
        yerr = 100 * r["gain_low_ci95"] if math.isfinite(r["gain_low_ci95"]) else None
        ax.errorbar(
            100 * r["gain_high"],
            100 * r["gain_low"],
            xerr=xerr,
            yerr=yerr,
            color=c,
            alpha=0.8,
            capsize=2,
            marker=markers[interests.index(r["interest"]) % len(markers)],
            ms=7 if r["smoothing_cells"] >= 3 else 5,
            mfc=c if r["smoothing_cells"] >= 3 else "white",
            lw=0.8,
            ls="none",
        )
    ax.plot(
        100 * PAPER_GAINS[0],
        100 * PAPER_GAINS[1],
        marker="*",
        color="#D55E00",
        ms=18,
        mec="k",
        ls="none",
        label="the paper",
    )
    best = nearest(rows)
    if best is not None:
        ax.annotate(
            f"nearest: {best['regime']}",
            (100 * best["gain_high"], 100 * best["gain_low"]),
            xytext=(10, -18),
            textcoords="offset points",
            fontsize=8,
            arrowprops=dict(arrowstyle="-", lw=0.6),
        )
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], marker="*", color="#D55E00", mec="k", ms=14, ls="none", label="the paper")]
    handles += [
        Line2D([], [], marker=markers[i % len(markers)], color="0.3", ls="none", label=q)
        for i, q in enumerate(interests)
    ]
    handles += [
        Line2D([], [], marker="s", color=cmap(0.85 * i / max(1, len(regions) - 1)), ls="none", label=f"{n} regions")
        for i, n in enumerate(regions)
    ]
    handles += [Line2D([], [], marker="o", color="0.3", mfc="white", ls="none", label="hollow: mixing < 3 cells")]
    ax.legend(handles=handles, fontsize=7, loc="best")
    ax.axhline(0, color="0.5", lw=0.8)
    ax.axvline(0, color="0.5", lw=0.8)
    ax.set_xlabel(f"gain over lawnmower at period {config.high_period:g} (highest bandwidth), %")
    ax.set_ylabel(f"gain over lawnmower at period {config.low():g} (lowest bandwidth), %")
    ax.grid(True, alpha=0.3)
    ax.set_title(
        "Which world regime reproduces the paper's lawnmower gains?\n"
        + protocol_caption(config)
        + "\nerror bars: 95% CI over maps (linearised ratio estimator)",
        fontsize=8,
    )
    return fig
