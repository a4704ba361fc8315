"""The study's figure style: matplotlib set up for files, one colour per selector and per mode, saving.

Theory of operation: every figure of ``corobot plot``, ``corobot experiment``
and ``corobot calibrate`` is a file, never a window, so matplotlib is switched
to its Agg backend here, before pyplot is imported, and every figure module
takes ``plt`` from this one. Colours are Okabe-Ito (distinguishable with the
common colour-vision deficiencies): a selector keeps its colour across every
figure (:func:`color`), an observation mode its colour, marker and dash
(:func:`mode_style`). :func:`save` writes a figure at the one resolution and
closes it, so a long run of figures does not accumulate open ones.

This module is a leaf of ``corobot.sim.study``: it imports nothing else from
the package (``tests/unit/test_study_imports.py``).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # figures are files; never open a window
import matplotlib.pyplot as plt  # noqa: E402

from corobot.shared.messages import KNOWN_SELECTORS  # noqa: E402

__all__ = [
    "DPI",
    "MODE_STYLE",
    "SELECTOR_COLORS",
    "SELECTOR_ORDER",
    "color",
    "empty",
    "log_x",
    "mode_style",
    "plt",
    "save",
]

DPI = 130
SELECTOR_ORDER = KNOWN_SELECTORS  # the one list (shared.messages)
SELECTOR_COLORS = {
    "random": "#999999",
    "uniform": "#E69F00",
    "entropy": "#56B4E9",
    "infogain": "#009E73",
    "regret": "#D55E00",
    "lawnmower": "#000000",
}
_EXTRA = ("#CC79A7", "#0072B2", "#F0E442", "#882255")
MODE_STYLE: dict[str, dict] = {  # Okabe-Ito colours the selector palette leaves free, plus marker and dash
    "oracle": dict(color="#0072B2", marker="o", ls="-"),
    "seen": dict(color="#882255", marker="v", ls=(0, (5, 1, 1, 1))),
    "learned": dict(color="#CC79A7", marker="s", ls="--"),
    "learned+prior": dict(color="#E69F00", marker="^", ls="-."),
}


def color(selector: str) -> str:
    """The selector's colour; a selector not in the palette gets a stable one of the spare colours."""
    if selector in SELECTOR_COLORS:
        return SELECTOR_COLORS[selector]
    return _EXTRA[sum(map(ord, selector)) % len(_EXTRA)]


def mode_style(mode: str) -> dict:
    """Colour, marker and dash of an observation mode (an unknown one: a stable colour, diamonds, dotted)."""
    return MODE_STYLE.get(mode, dict(color=color(mode), marker="D", ls=":"))


def log_x(ax, periods: list[float], names=None) -> None:
    """Log period axis with a tick at each period (labelled with its link preset's name, if given)."""
    ax.set_xscale("log")
    if periods:
        ax.set_xticks(periods)
        names = names or {}
        ax.set_xticklabels(
            [f"{p:g} {names[p]}" if p in names else f"{p:g}" for p in periods],
            **({"rotation": 30, "ha": "right", "fontsize": 8} if names else {}),
        )
        ax.minorticks_off()
        lo, hi = min(periods), max(periods)
        ax.set_xlim(lo / 1.4, hi * 1.4)


def empty(ax, text: str) -> None:
    """Say in the panel why it is empty (missing data never raises, it is shown as missing)."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4")


def save(fig, path: Path) -> Path:
    """Write ``fig`` to ``path`` at DPI and close it; returns ``path``."""
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path
