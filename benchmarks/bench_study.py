"""Study throughput: rollouts per second per selector, and the full study's wall time on this machine.

Runs a small sweep (default 2 maps x 2 trials x the full study's 9 periods, both
experiments) with all cores, then reports the measured CPU seconds per
rollout for each selector, the sweep's wall time and parallel speed-up, and the
wall time the paper's full protocol (30 maps x 36 trials) would take here,
extrapolated from those measurements.

Run: python benchmarks/bench_study.py [--maps N] [--trials N] [--workers N]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import os
import tempfile
import time

from sim.experiment import StudyConfig, run_study


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--maps", type=int, default=2, help="maps per point in the timed sweep")
    p.add_argument("--trials", type=int, default=2, help="trials per map in the timed sweep")
    p.add_argument("--workers", type=int, default=os.cpu_count(), help="worker processes")
    args = p.parse_args()
    config = dataclasses.replace(StudyConfig(), n_maps=args.maps, n_trials=args.trials)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        records = run_study(config, out, workers=args.workers, progress=True)
        wall = time.perf_counter() - t0
    rollouts = [r for r in records if r["kind"] == "rollout"]
    per_selector = collections.defaultdict(list)
    for r in rollouts:
        per_selector[r["selector"]].append(r["seconds"])
    cpu = sum(r["seconds"] for r in rollouts)
    print(f"timed sweep: {len(rollouts)} rollouts in {wall:.1f} s wall on {args.workers} workers "
          f"({len(rollouts) / wall:.2f} rollouts/s; parallel efficiency {cpu / wall / args.workers:.2f})")
    for selector, seconds in per_selector.items():
        mean = sum(seconds) / len(seconds)
        print(f"  {selector:9s} {mean:.3f} CPU-s per rollout = {1 / mean:.2f} rollouts/s per core")
    full = StudyConfig()
    estimate = full.n_rollouts * (cpu / len(rollouts)) / (cpu / wall)
    print(f"full study ({full.n_rollouts} rollouts: 2 experiments x 30 maps x 36 trials x 9 periods x 5 selectors): "
          f"about {estimate / 3600:.1f} h wall here")


if __name__ == "__main__":
    main()
