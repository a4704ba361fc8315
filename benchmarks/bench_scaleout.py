"""Scale-out of the study on Dask: the same small study on a local cluster of 1 worker and of N, side by side.

Prints the wall time of each run, rollouts per second, and the scale-out
efficiency ``T1 / (N * TN)`` (1.0 = perfect; the issue asks for >= 0.9 at 2
workers). The process pool (today's default executor) at N workers is run too,
as the baseline a cluster must not lose to. Every run uses the same protocol
and seeds, and the records are checked to be the same in every run.

The figure is only meaningful on an otherwise idle machine: another process
on one of the two cores halves the second worker's share.

Run: python benchmarks/bench_scaleout.py [--workers 2] [--maps 4] [--trials 2] [--periods 1,5,20,80]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from corobot.shared.cli_support import comma_list, positive_int
from corobot.sim.study.experiment import StudyConfig, run_study


def _comparable(records: list[dict]) -> list[str]:
    return sorted(json.dumps({k: v for k, v in r.items() if k != "seconds"}, sort_keys=True) for r in records)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", type=positive_int, default=2, help="workers of the larger cluster (default 2)")
    p.add_argument("--maps", type=positive_int, default=4, help="maps (default 4)")
    p.add_argument("--trials", type=positive_int, default=2, help="trials per map (default 2)")
    p.add_argument(
        "--periods",
        type=comma_list(float),
        default=(1.0, 5.0, 20.0, 80.0),
        help="labelling periods (default 1,5,20,80)",
    )
    args = p.parse_args()
    config = StudyConfig(experiments=("voronoi",), n_maps=args.maps, n_trials=args.trials, periods=args.periods)
    n = config.n_rollouts
    print(
        f"study: {config.n_maps} maps x {config.n_trials} trials x {len(config.periods)} periods x "
        f"{len(config.selectors)} selectors = {n} rollouts, {config.n_maps * config.n_trials} units"
    )
    runs = [
        ("dask local, 1 worker", 1, "local"),
        (f"dask local, {args.workers} workers", args.workers, "local"),
        (f"process pool, {args.workers} workers", args.workers, None),
    ]
    times: dict[str, float] = {}
    reference = None
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, workers, scheduler) in enumerate(runs):
            t0 = time.perf_counter()
            records = run_study(config, Path(tmp) / str(i), workers=workers, scheduler=scheduler, progress=False)
            times[name] = time.perf_counter() - t0
            same = reference is None or _comparable(records) == reference
            reference = reference or _comparable(records)
            print(
                f"{name:28s} {times[name]:7.1f} s  {n / times[name]:6.2f} rollouts/s"
                f"{'' if same else '  RECORDS DIFFER'}"
            )
    t1, tn = times[runs[0][0]], times[runs[1][0]]
    print(
        f"scale-out efficiency at {args.workers} workers: T1 / ({args.workers} x T{args.workers}) = "
        f"{t1 / (args.workers * tn):.3f}"
    )
    print(f"dask vs process pool at {args.workers} workers: {times[runs[2][0]] / tn:.3f} (> 1: dask faster)")


if __name__ == "__main__":
    main()
