"""A study folder's report: its figures, its summary and the paper's claims checked against it.

Theory of operation: everything in the report is a pure function of what the
study saved (``study.json``, ``results.jsonl``, ``examples.npz``), so
:func:`write_report` reads the folder once and writes, in this order,

1. ``figures/*.png`` (:mod:`sim.study.plots`; a study run in more than one
   observation mode gets each figure once per mode -- oracle's under the
   usual names, the others' as ``<exp>_<mode>_...`` -- plus
   ``<exp>_observation.png`` from :mod:`sim.study.observation_plots`);
2. ``summary.md`` / ``summary.csv`` (:mod:`sim.study.summary` for one
   observation mode, :mod:`sim.study.observation_summary` for several);
3. ``claims.md`` / ``claims.json`` (:mod:`sim.study.claims`).

This is the one place that knows which module writes which part: ``corobot
plot`` (:mod:`sim.study.plot_cli`) and ``corobot experiment``
(:mod:`sim.study.experiment_cli`) call it, and the figure, summary and claims
modules never call one another to write a report. Invariants: a missing
``examples.npz`` skips the trajectory and map figures, never the rest; modes
are never pooled.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from corobot.sim.study import observation_summary, summary
from corobot.sim.study import plots as P
from corobot.sim.study.claims import write_claims
from corobot.sim.study.experiment import EXAMPLES_FILE, load_study
from corobot.sim.study.figure_style import SELECTOR_ORDER, save
from corobot.sim.study.observation_plots import fig_observation
from corobot.sim.study.stats import REFERENCE

SHOWN = ("summary.md", "claims.md")  # printed after the report is written


def write_figures(
    study_dir: Path, records: list[dict], protocol: Mapping, experiments: list[str], reference: str = REFERENCE
) -> list[Path]:
    """Every figure of the study into ``study_dir/figures/``; returns the paths written."""
    fig_dir = study_dir / "figures"
    fig_dir.mkdir(exist_ok=True)
    written: list[Path] = []
    modes = observation_summary.modes_in(records)
    for exp in experiments:
        for mode in modes if len(modes) > 1 else [None]:
            sub = records if mode is None else observation_summary.only(records, mode)
            if mode is not None and not summary.rollouts(sub, exp):
                continue
            name = exp if mode in (None, "oracle") else f"{exp}_{mode}"
            written.append(
                save(P.fig_reward_and_cross_entropy(sub, exp, protocol), fig_dir / f"{name}_reward_cross_entropy.png")
            )
            written.append(
                save(
                    P.fig_paired_differences(sub, exp, protocol, reference),
                    fig_dir / f"{name}_paired_vs_{reference}.png",
                )
            )
        if len(observation_summary.modes_in(records, exp)) > 1:
            written.append(
                save(fig_observation(records, exp, protocol, SELECTOR_ORDER), fig_dir / f"{exp}_observation.png")
            )
    efile = study_dir / EXAMPLES_FILE
    if efile.exists():
        with np.load(efile) as npz:
            examples = {k: npz[k] for k in npz.files}
        ex_exps = sorted({k.split("/")[0] for k in examples if "/" in k})
        for exp in [e for e in experiments if e in ex_exps] + [e for e in ex_exps if e not in experiments]:
            if P.example_selectors(examples, exp):
                written.append(save(P.fig_trajectories(examples, exp, protocol), fig_dir / f"{exp}_trajectories.png"))
            if f"{exp}/topic_z" in examples or f"{exp}/interest" in examples:
                written.append(save(P.fig_maps(examples, exp, protocol), fig_dir / f"{exp}_maps.png"))
    return written


def write_summary(
    study_dir: Path,
    records: list[dict],
    protocol: Mapping,
    experiments: Iterable[str],
    order: Iterable[str] = SELECTOR_ORDER,
    reference: str = REFERENCE,
) -> list[Path]:
    """``summary.md`` / ``summary.csv``: per mode and compared when the study ran several modes."""
    writer = observation_summary if len(observation_summary.modes_in(records)) > 1 else summary
    return writer.write_summary(study_dir, records, protocol, list(experiments), order, reference)


def write_report(study_dir: str | Path, reference: str = REFERENCE) -> list[Path]:
    """Write every figure into ``study_dir/figures/``, summary.md/.csv and claims.md/.json into ``study_dir``.

    Reads ``study.json`` (optional), ``results.jsonl`` and ``examples.npz``
    (optional: without it the trajectory and map figures are skipped).
    Returns the paths written.
    """
    study_dir = Path(study_dir)
    if not study_dir.is_dir():
        raise FileNotFoundError(f"study folder {study_dir} does not exist")
    protocol, records, experiments = load_study(study_dir)
    written = write_figures(study_dir, records, protocol, experiments, reference)
    written += write_summary(study_dir, records, protocol, experiments, SELECTOR_ORDER, reference)
    written += write_claims(study_dir, records, protocol, experiments)
    return written


plot_study = write_report  # its name in sim.study.plots before the report moved here; the tests call it so


def write_claims_only(study_dir: str | Path) -> list[Path]:
    """Only claims.md and claims.json (no figures, no summary); returns their paths."""
    study_dir = Path(study_dir)
    protocol, records, experiments = load_study(study_dir)
    return write_claims(study_dir, records, protocol, experiments)


def print_report(study_dir: Path, files: Iterable[Path]) -> None:
    """What ``corobot plot`` and ``corobot experiment`` print: the files written, then the summary and claims."""
    for f in files:
        print(f"wrote {f}")
    for name in SHOWN:
        if (study_dir / name).exists():
            print()
            print((study_dir / name).read_text())
