"""What one perception setting is worth in reward: the learned vehicle with a PerceptionConfig override beside
the same vehicle with today's defaults, paired per map, on worlds the setting was not chosen on.

A setting chosen on a yardstick (``benchmarks/bench_words.py``: AMI or readout on fixed paths, on a
development camera) still has to pay where it matters, in interesting cells per step through the
underwater camera in the calibrated regime, with the planner and the selectors in the loop. This runs the
study's own rollouts (:func:`sim.study.rollout.run_mission_groups`, the worlds, trial seeds and camera of
``corobot experiment``, trial 0 of each map) in learned mode with and without the override, and the
oracle once for scale, on 2 worker processes, and prints per selector and period: both vehicles' reward
over the oracle's, the paired difference (override - default) in interesting cells per step with its 95 %
CI over maps, and both AMIs over the visited cells.

    python benchmarks/perception_setting.py --set birth_tokens=3 [--set ...] [--seed 5] [--first-map 0]
        [--maps 40] [--periods 5,10,20,40] [--selectors regret,uniform] [--regime calibrated|default]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from study_worlds import REGIMES, paired, perception_overrides, unit_results, voronoi_study  # noqa: E402  (benchmarks/, this script's folder)

from corobot.shared.cli_support import comma_list, positive_int  # noqa: E402
from corobot.shared.errors import ConfigError  # noqa: E402

WAYS = ("default", "override")


def run_unit(job) -> tuple[str, str, int, dict]:
    """One map, one way, one mode: every period's and selector's (reward rate, AMI visited)."""
    args, way, observation, m = job
    from corobot.sim.study.experiment import mission_config

    config = voronoi_study(args, args.first_map + args.maps, args.regime)

    def mission(selector, period):
        c = mission_config(config, selector, period, None, observation)
        if way == "override":
            c = dataclasses.replace(c, perception=dataclasses.replace(c.perception, **args.changes))
        return c

    results = unit_results(config, m, observation, mission)
    return way, observation, m, {s: [(r[s].reward_rate, r[s].ami_visited) for r in results] for s in config.selectors}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="a PerceptionConfig change")
    p.add_argument(
        "--seed", type=int, default=5, help="study seed (seeds 0-6 have chosen or judged settings already; docs/)"
    )
    p.add_argument("--first-map", type=int, default=0, help="first map index")
    p.add_argument("--maps", type=positive_int, default=40, help="how many maps from --first-map (trial 0 of each)")
    p.add_argument("--periods", type=comma_list(float), default=(5.0, 10.0, 20.0, 40.0), help="labelling periods")
    p.add_argument("--selectors", type=comma_list(), default=("regret", "uniform"), help="query selectors")
    p.add_argument("--regime", choices=tuple(REGIMES), default="calibrated", help="world regime of the maps")
    p.add_argument("--workers", type=positive_int, default=2, help="worker processes")
    args = p.parse_args(argv)
    if not args.set:
        p.error("give at least one --set FIELD=VALUE")
    try:
        args.changes = perception_overrides(args.set)
    except (ValueError, ConfigError) as e:
        p.error(str(e))
    args.observation = ("oracle", "learned")
    voronoi_study(args, args.first_map + args.maps, args.regime)  # a bad setting is one error before any work
    maps = range(args.first_map, args.first_map + args.maps)
    jobs = [(args, way, "learned", m) for m in maps for way in WAYS] + [(args, "default", "oracle", m) for m in maps]
    from tqdm import tqdm

    out: dict[tuple[str, str, int], dict] = {}
    with ProcessPoolExecutor(args.workers) as pool:
        for way, obs, m, by_selector in tqdm(pool.map(run_unit, jobs), total=len(jobs), unit="unit"):
            out[(way, obs, m)] = by_selector

    def per_map(way, obs, selector, i, field=0) -> np.ndarray:
        return np.array([out[(way, obs, m)][selector][i][field] for m in maps], dtype=float)

    changes = ", ".join(f"{k}={v!r}" for k, v in args.changes.items())
    print(
        f"seed {args.seed}, maps {maps[0]}-{maps[-1]}, trial 0; {args.regime} regime, underwater camera; learned mode, "
        f"override: {changes}; x: over the oracle's mean reward; paired: override - default, cells/step, 95 % CI"
    )
    print("\n| selector | period | default x oracle | override x oracle | paired | AMI visited: default | override |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for selector in args.selectors:
        for i, period in enumerate(args.periods):
            oracle = per_map("default", "oracle", selector, i).mean()
            a, b = per_map("default", "learned", selector, i), per_map("override", "learned", selector, i)
            ami_a, ami_b = (per_map(w, "learned", selector, i, 1).mean() for w in WAYS)
            print(
                f"| {selector} | {period:g} | {a.mean() / oracle:.3f} | {b.mean() / oracle:.3f} | "
                f"{paired(b - a)} | {ami_a:.3f} | {ami_b:.3f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
