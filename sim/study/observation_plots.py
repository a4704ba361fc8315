"""Figure ``<experiment>_observation.png``: observation modes side by side over the labelling periods.

Theory of operation: one column per selector the study ran. Top row: reward
rate vs labelling period, one line per observation mode (oracle, seen, learned,
learned+prior) and the lawnmower as a horizontal line; bottom row: topic
recovery (AMI over the whole map, solid; over the visited cells, dotted) of
the learned modes. Statistics come from ``sim.study.observation_summary`` /
``sim.study.summary``: each map's trials are averaged first; points are means of
per-map means, error bars and the lawnmower band are 95% CIs over maps (none
with one map). Modes keep one colour and marker across every panel
(``MODE_STYLE``, in ``sim.study.figure_style``); the figure states its protocol like every other.
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping

import numpy as np

from corobot.sim.study import observation_summary as O
from corobot.sim.study import plots as P
from corobot.sim.study import summary as S
from corobot.sim.study.figure_style import MODE_STYLE as MODE_STYLE
from corobot.sim.study.figure_style import SELECTOR_ORDER, color, empty, log_x, mode_style, plt


def fig_observation(records: list[dict], experiment: str, protocol: Mapping, order: Iterable[str] = SELECTOR_ORDER):
    """Reward rate (top) and AMI (bottom) vs period per selector, one line per observation mode."""
    sels = S.selectors_in(records, experiment, order)
    modes = O.modes_in(records, experiment)
    periods = S.periods_in(records, experiment)
    n = max(len(sels), 1)
    # at least 9.5 in wide: the title and the protocol lines must fit even with a single selector
    fig, axes = plt.subplots(2, n, figsize=(max(9.5, 3.9 * n + 1.0), 8.2), sharex=True, sharey="row", squeeze=False)
    lm = S.lawnmower(records, experiment)
    learned = [m for m in modes if m != "oracle"]
    for j, sel in enumerate(sels):
        ax_r, ax_a = axes[0, j], axes[1, j]
        for i, mode in enumerate(modes):
            sub = O.only(records, mode)
            shift = 1.06 ** (i - (len(modes) - 1) / 2)  # modes side by side on the log axis
            _errorbar(ax_r, S.curve(sub, experiment, sel, "reward_rate"), shift, mode_style(mode), mode)
            if mode != "oracle":
                st = mode_style(mode)
                _errorbar(ax_a, S.curve(sub, experiment, sel, "ami_map"), shift, dict(st, ls="-"), f"{mode}: map")
                if mode != "seen":  # seen's visited cells carry the true topics: AMI 1 by construction
                    _errorbar(
                        ax_a,
                        S.curve(sub, experiment, sel, "ami_visited"),
                        shift,
                        dict(st, ls=":", mfc="white"),
                        f"{mode}: visited",
                    )
        if math.isfinite(lm.mean):
            ax_r.axhline(lm.mean, color=color("lawnmower"), ls="--", lw=1.3, label="lawnmower")
            if math.isfinite(lm.ci95):
                ax_r.axhspan(lm.lo, lm.hi, color=color("lawnmower"), alpha=0.08, lw=0)
        if not learned:
            empty(ax_a, "no learned mode in this study")
        ax_a.axhline(0.0, color="0.5", lw=0.8)
        ax_r.set_title(f"{sel}", fontsize=11, color=color(sel))
        for ax in (ax_r, ax_a):
            ax.grid(True, alpha=0.3)
        log_x(ax_a, periods, P._preset_names(records, experiment))
        ax_a.set_xlabel(P.PERIOD_LABEL)
    if not sels:
        empty(axes[0, 0], f"no rollouts for {experiment}")
    axes[0, 0].set_ylabel(P.REWARD_LABEL)
    axes[1, 0].set_ylabel("topic recovery: AMI (1 = recovered, 0 = chance)")
    for ax in (axes[0, 0], axes[1, 0]):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"Observation modes compared — {experiment}: what the vehicle sees with vs reward", fontsize=12)
    fig.text(
        0.5,
        0.945,
        P.protocol_text(protocol, experiment, records)
        + "\npoints: mean of per-map means (trials averaged per map); error bars and lawnmower band: "
        "95% CI over maps, t(0.975, n_maps−1)·SE (none with one map);"
        "\nevery mode on the same worlds and trial seeds; paired differences in summary.md",
        ha="center",
        va="top",
        fontsize=8,
        color="0.25",
    )
    fig.tight_layout(rect=(0, 0, 1, 0.885))
    return fig


def _errorbar(ax, cur: Mapping[float, S.Estimate], shift: float, st: dict, label: str) -> None:
    xs = [p for p, e in cur.items() if math.isfinite(e.mean)]
    if not xs:
        return
    m = np.array([cur[p].mean for p in xs])
    h = np.array([cur[p].ci95 for p in xs])
    ax.errorbar(
        np.array(xs) * shift, m, yerr=np.where(np.isfinite(h), h, 0.0), capsize=3, lw=1.5, ms=5, label=label, **st
    )
