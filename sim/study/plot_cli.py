"""Regenerate a study's figures (OUT/figures/*.png), summary (OUT/summary.md, .csv) and the paper's claims
checked against it (OUT/claims.md, .json) from its saved results."""

from __future__ import annotations

import argparse
from pathlib import Path

from corobot.shared.errors import ConfigError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("study", type=Path, help="study folder written by 'corobot experiment'")
    p.add_argument(
        "--claims",
        action="store_true",
        help="only check the paper's claims against the results and print them (writes claims.md, .json; no figures)",
    )


def suggest_experiment(study: Path) -> str:
    """The command that writes ``study``: a folder named for the full protocol (results/full, full_...)
    needs --full, or 'corobot experiment' would run the quick protocol into it."""
    protocol = "--full" if study.name == "full" or study.name.startswith("full_") else "--quick"
    return f"corobot experiment {protocol} --out {study}"


def plot_and_report(study: Path) -> list[Path]:
    """The whole report (:func:`sim.study.report.write_report`), printed."""
    from corobot.sim.study.report import print_report, write_report

    files = write_report(study)
    print_report(study, files)
    return files


def claims_only(study: Path) -> list[Path]:
    from corobot.sim.study.report import write_claims_only

    files = write_claims_only(study)
    print(files[0].read_text())
    for f in files:
        print(f"wrote {f}")
    return files


def run(args: argparse.Namespace) -> int:
    if not (args.study / "results.jsonl").exists():
        raise ConfigError("study", f"{args.study} holds no results.jsonl: run '{suggest_experiment(args.study)}'")
    from corobot.sim.study.experiment import read_results

    if not read_results(args.study):
        raise ConfigError("study", f"{args.study}/results.jsonl holds no study records")
    if args.claims:
        claims_only(args.study)
    else:
        plot_and_report(args.study)
    return 0
