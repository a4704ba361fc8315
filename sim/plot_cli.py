"""Regenerate a study's figures (OUT/figures/*.png) and summary (OUT/summary.md, .csv) from its saved results."""

from __future__ import annotations

import argparse
from pathlib import Path

from shared.errors import ConfigError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("study", type=Path, help="study folder written by 'corobot experiment'")


def plot_and_report(study: Path) -> list[Path]:
    from sim.plots import plot_study
    files = plot_study(study)
    for f in files:
        print(f"wrote {f}")
    summary = study / "summary.md"
    if summary.exists():
        print()
        print(summary.read_text())
    return files


def run(args: argparse.Namespace) -> int:
    if not (args.study / "results.jsonl").exists():
        raise ConfigError("study", f"{args.study} holds no results.jsonl: run 'corobot experiment --out {args.study}'")
    plot_and_report(args.study)
    return 0
