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
    p.add_argument(
        "--per-map",
        action="store_true",
        help="also each map's mean reward per mode and period, over its trials and selectors, with the "
        "lawnmower's (for worlds where maps differ in how rare interest is, e.g. photo worlds)",
    )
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

    if args.per_map:
        for folder in args.folders:
            per_map(folder, args.experiment)
    if len(args.folders) >= 2:
        paired(args.folders[0], args.folders[1:], args.experiment, args.mode)


def per_map(folder: Path, experiment: str) -> None:
    """Each (map, period): oracle, seen, learned and lawnmower reward (means over trials and selectors)."""
    import numpy as np

    from corobot.sim.study.experiment import read_results  # each result once, a rerun unit's too

    records = [r for r in read_results(folder) if r.get("experiment") == experiment]
    lawn: dict[int, list[float]] = {}
    cells: dict[tuple, list[float]] = {}
    for r in records:
        if r.get("kind") == "lawnmower":
            lawn.setdefault(r["map"], []).append(r["reward_rate"])
        elif r.get("kind") == "rollout":
            cells.setdefault((r["map"], r["period"], r.get("observation", "oracle")), []).append(r["reward_rate"])
    print(f"\n{folder.name}, per map (means over trials and selectors):")
    print("| map | period | oracle | seen | learned | lawnmower | learned/seen | seen/oracle |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for m, period in sorted({(k[0], k[1]) for k in cells}):
        o, s, le = (float(np.mean(cells.get((m, period, mode), [np.nan]))) for mode in ("oracle", "seen", "learned"))
        lm = float(np.mean(lawn.get(m, [np.nan])))
        ratio = lambda a, b: f"{a / b:.2f}" if b else "—"  # noqa: E731 - a map where nothing was collected
        print(f"| {m} | {period:g} | {o:.3f} | {s:.3f} | {le:.3f} | {lm:.3f} | {ratio(le, s)} | {ratio(s, o)} |")


def paired(base: Path, others: list[Path], experiment: str, mode: str) -> None:
    """Each other folder's ``mode`` reward minus the first folder's, paired on (map, trial, selector,
    period) -- the same world and trial seed -- averaged per map, mean and 95% CI (t) over maps."""
    import numpy as np
    from scipy import stats

    def rates(folder: Path) -> dict[tuple, float]:
        return {
            (r["map"], r["trial"], r["selector"], r["period"]): r["reward_rate"]
            for r in jsonl.read(folder / "results.jsonl")
            if r.get("kind") == "rollout" and r.get("experiment") == experiment and r.get("observation") == mode
        }

    ref = rates(base)
    print(f"\n{mode} reward, paired difference against {base.name} (per-map means, 95% CI over maps):")
    for folder in others:
        other = rates(folder)
        by_sel: dict[tuple, dict[int, list[float]]] = {}
        for key, value in other.items():
            if key in ref:
                by_sel.setdefault((key[2], key[3]), {}).setdefault(key[0], []).append(value - ref[key])
        for (sel, period), maps in sorted(by_sel.items()):
            d = np.array([np.mean(v) for v in maps.values()])
            half = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
            print(
                f"  {folder.name} - {base.name}, {sel}, period {period:g}: {d.mean():+.3f} ± {half:.3f} ({len(d)} maps)"
            )


if __name__ == "__main__":
    main()
