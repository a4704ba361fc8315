"""What the first dull labels are worth: the reward model's two rules for labels of one class, paired per map.

While every label so far is "not interesting" the paper's reward model is the Laplace constant everywhere
(``one_class="constant"``), so the planner cannot tell a place like an image called dull from any other;
``"penalised"`` penalises the intercept as it does the weights and scores the dull images' topics below
the topics nobody was asked about (vehicle/reward.py). In the calibrated regime (one interesting topic in
eight) the first several answers are "no", so that phase lasts tens of steps.

Runs the study's own rollouts (:func:`sim.study.rollout.run_mission_groups`, the worlds, trial seeds and
underwater camera of ``corobot experiment``, trial 0 of each map) with each rule in each observation mode,
on 2 worker processes, and prints per selector and period each mode's reward over the paper's oracle (the
oracle with the constant rule, the issue's yardstick), the same mode's with the penalised rule over the
paper's oracle and over the penalised oracle (the same vehicle's yardstick), and the paired difference
penalised - constant in interesting cells per step (mean and 95 % CI over maps); with both regret and
uniform among the selectors, regret - uniform per mode and rule (issue 16's second target); with
``--save``, every map's reward rates as JSON (to pool seeds later).

    python benchmarks/one_class.py [--seed 2] [--first-map 0] [--maps 64] [--periods 5,10,20,40]
        [--selectors regret,uniform] [--observation oracle,seen,learned] [--regime calibrated|default]
        [--save rates.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from study_worlds import REGIMES, paired, unit_results, voronoi_study  # noqa: E402  (benchmarks/, this script's folder)

from corobot.shared.cli_support import comma_list, positive_int  # noqa: E402

RULES = ("constant", "penalised")


def study(args, rule: str):
    return voronoi_study(args, args.first_map + args.maps, args.regime, reward_one_class=rule)


def run_unit(job) -> tuple[str, str, int, dict[str, list[float]]]:
    """One map, one rule, one mode: every period's and selector's reward rate."""
    args, rule, observation, m = job
    results = unit_results(study(args, rule), m, observation)
    return rule, observation, m, {s: [r[s].reward_rate for r in results] for s in args.selectors}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=2, help="study seed (2: worlds no setting was chosen on)")
    p.add_argument("--first-map", type=int, default=0, help="first map index")
    p.add_argument("--maps", type=positive_int, default=64, help="how many maps from --first-map (trial 0 of each)")
    p.add_argument("--periods", type=comma_list(float), default=(5.0, 10.0, 20.0, 40.0), help="labelling periods")
    p.add_argument("--selectors", type=comma_list(), default=("regret", "uniform"), help="query selectors")
    p.add_argument("--observation", type=comma_list(), default=("oracle", "seen", "learned"), help="observation modes")
    p.add_argument("--regime", choices=tuple(REGIMES), default="calibrated", help="world regime of the maps")
    p.add_argument("--workers", type=positive_int, default=2, help="worker processes")
    p.add_argument("--save", type=Path, help="write every map's reward rate per rule, mode, selector, period here")
    args = p.parse_args(argv)
    if "oracle" not in args.observation:
        p.error("--observation must include oracle: the ratios are to it")
    for rule in RULES:
        study(args, rule)  # a bad setting is one error before any work
    maps = range(args.first_map, args.first_map + args.maps)
    jobs = [(args, rule, obs, m) for obs in reversed(args.observation) for m in maps for rule in RULES]
    from tqdm import tqdm

    rates: dict[tuple[str, str, int], dict[str, list[float]]] = {}
    with ProcessPoolExecutor(args.workers) as pool:
        for rule, obs, m, by_selector in tqdm(pool.map(run_unit, jobs), total=len(jobs), unit="unit"):
            rates[(rule, obs, m)] = by_selector

    def per_map(rule, obs, selector, i) -> np.ndarray:
        return np.array([rates[(rule, obs, m)][selector][i] for m in maps])

    if args.save:
        rows = [dict(rule=r, observation=o, map=m, rates=v) for (r, o, m), v in rates.items()]
        record = dict(seed=args.seed, regime=args.regime, periods=args.periods, units=rows)
        args.save.write_text(json.dumps(record) + "\n")

    print(
        f"seed {args.seed}, maps {maps[0]}-{maps[-1]}, trial 0; {args.regime} regime, underwater camera; "
        "x: over the oracle's mean reward; paired: penalised - constant, interesting cells/step, 95 % CI over maps"
    )
    for selector in args.selectors:
        print(f"\n{selector}:\n")
        head = "constant x paper oracle | penalised x paper oracle | penalised x penalised oracle"
        print(f"| mode | period | {head} | paired |")
        print("|---|---:|---:|---:|---:|---:|")
        for obs in args.observation:
            for i, period in enumerate(args.periods):
                paper = per_map("constant", "oracle", selector, i).mean()
                same = per_map("penalised", "oracle", selector, i).mean()
                a, b = per_map("constant", obs, selector, i), per_map("penalised", obs, selector, i)
                print(
                    f"| {obs} | {period:g} | {a.mean() / paper:.3f} | {b.mean() / paper:.3f} | "
                    f"{b.mean() / same:.3f} | {paired(b - a)} |"
                )
    if {"regret", "uniform"} <= set(args.selectors):
        print("\nregret - uniform, interesting cells/step, paired per map (95 % CI):\n")
        print(f"| mode | period | {' | '.join(RULES)} |")
        print("|---|---:|" + "---:|" * len(RULES))
        for obs in args.observation:
            for i, period in enumerate(args.periods):
                cells = [paired(per_map(rule, obs, "regret", i) - per_map(rule, obs, "uniform", i)) for rule in RULES]
                print(f"| {obs} | {period:g} | {' | '.join(cells)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
