"""Two or more study folders (the same protocol, another ``--perception``) side by side: learned mode's reward
over the oracle's and the seen mode's, and the AMI over visited cells, per selector and period.

Each folder is a ``corobot experiment`` output (its results.jsonl); the figures are
:func:`sim.study.observation_summary.comparison_rows`' (the same as each study's summary.md), one row per
(folder, selector, period), learned mode only.

Run: python benchmarks/compare_perception_studies.py results/uw-kmeans results/uw-words [--experiment voronoi]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from corobot.shared import jsonl
from corobot.sim.study.observation_summary import comparison_rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folders", nargs="+", type=Path, help="study folders (each with results.jsonl)")
    p.add_argument("--experiment", default="voronoi", help="experiment name in the records (default voronoi)")
    p.add_argument("--mode", default="learned", help="observation mode to report (default learned)")
    args = p.parse_args()
    print(
        "| study | selector | period | oracle | seen | learned | learned/oracle | learned/seen | seen/oracle "
        "| AMI visited |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for folder in args.folders:
        records = jsonl.read(folder / "results.jsonl")
        rows = comparison_rows(records, args.experiment)
        by = {(r["selector"], r["period"], r["observation"]): r for r in rows}
        for (sel, period, mode), r in sorted(by.items()):
            if mode != args.mode:
                continue
            oracle = by.get((sel, period, "oracle"), {}).get("reward_rate_mean", float("nan"))
            seen = by.get((sel, period, "seen"), {}).get("reward_rate_mean", float("nan"))
            print(
                f"| {folder.name} | {sel} | {period:g} | {oracle:.3f} | {seen:.3f} | {r['reward_rate_mean']:.3f} | "
                f"{r['reward_ratio_vs_oracle']:.2f} | {r['reward_ratio_vs_seen']:.2f} | "
                f"{r['seen_ratio_vs_oracle']:.2f} | {r['ami_visited_mean']:.3f} ± {r['ami_visited_ci95']:.3f} |"
            )


if __name__ == "__main__":
    main()
