"""One selector of one study against one selector of another, paired on the same worlds and trial seeds.

Both folders are ``corobot experiment`` outputs of the same worlds (same ``--seed``, regime and camera): a
rollout of study A is paired with B's rollout of the same (map, trial, period) in the same observation mode,
the differences are averaged per map, and the mean over maps is given with its 95 % CI (t over maps) --
the summary's paired statistic, across two studies. Used for a setting one study changed, e.g. a narrower
selection (``--candidates 5``) against the study it was added beside.

Run: python benchmarks/paired_studies.py results/A results/B [--mode learned] [--a regret] [--b regret]
         [--experiment voronoi]
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

from corobot.shared import jsonl
from corobot.sim.study.stats import clustered


def rewards(folder: Path, experiment: str, mode: str, selector: str) -> dict[tuple[int, int, float], float]:
    """(map, trial, period) -> reward rate of ``selector``'s rollouts in ``mode``."""
    return {
        (r["map"], r["trial"], float(r["period"])): float(r["reward_rate"])
        for r in jsonl.read(folder / "results.jsonl")
        if r.get("kind") == "rollout"
        and r.get("experiment") == experiment
        and r.get("observation") == mode
        and r.get("selector") == selector
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("a", type=Path, help="study folder A (its results.jsonl)")
    p.add_argument("b", type=Path, help="study folder B, the reference")
    p.add_argument("--mode", default="learned", help="observation mode (default learned)")
    p.add_argument("--a", dest="selector_a", default="regret", help="A's selector (default regret)")
    p.add_argument("--b", dest="selector_b", default="regret", help="B's selector (default regret)")
    p.add_argument("--experiment", default="voronoi", help="experiment name in the records (default voronoi)")
    args = p.parse_args(argv)
    a = rewards(args.a, args.experiment, args.mode, args.selector_a)
    b = rewards(args.b, args.experiment, args.mode, args.selector_b)
    common = sorted(set(a) & set(b))
    if not common:
        p.error("the two studies share no (map, trial, period) in that mode and those selectors")
    by_period: dict[float, dict[int, list[float]]] = collections.defaultdict(lambda: collections.defaultdict(list))
    for key in common:
        by_period[key[2]][key[0]].append(a[key] - b[key])
    print(f"{args.a.name} {args.selector_a} − {args.b.name} {args.selector_b}, {args.mode} mode, reward rate")
    print("| period | maps | A | B | A − B ± 95 % CI |")
    print("|---:|---:|---:|---:|---:|")
    for period, per_map in sorted(by_period.items()):
        keys = [k for k in common if k[2] == period]
        d = clustered(per_map)  # each map's differences averaged, then mean and CI over maps
        mean_a = sum(a[k] for k in keys) / len(keys)
        mean_b = sum(b[k] for k in keys) / len(keys)
        print(f"| {period:g} | {len(per_map)} | {mean_a:.3f} | {mean_b:.3f} | {d.mean:+.4f} ± {d.ci95:.4f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
