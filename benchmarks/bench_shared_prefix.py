"""CPU seconds per study unit with and without the shared prefix, and proof the records are the same.

A unit (one experiment, map and trial: every labelling period x selector of the default protocol) runs
two ways in one process, interleaved so whatever else loads the machine loads both alike: ``before``
runs every rollout alone (``run_unit(..., share_prefix=False)``, the loop as it was), ``after`` runs
the selectors of each period as one until their first real choice and forks there
(:func:`sim.study.rollout.run_missions`), every period's rollouts in lockstep on one observation model
while their paths agree (:func:`sim.study.rollout.run_mission_groups`). CPU time is this process's
(``time.process_time``), with BLAS held to one thread as the study's workers are. Printed: a table
(unit, before CPU-s, after CPU-s, ratio after/before) and the totals; the run fails, naming the first
difference, unless every record but ``seconds`` is equal.

Run: python benchmarks/bench_shared_prefix.py [--experiments voronoi,image] [--maps 2] [--trial 0]
         [--observation oracle]
"""

from __future__ import annotations

import argparse
import sys
import time

from corobot.shared.cli_support import comma_list, positive_int
from corobot.shared.errors import ConfigError
from corobot.sim.study.experiment import StudyConfig, run_unit
from corobot.vehicle.observation import OBSERVATION_MODES


def strip_seconds(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "seconds"} for r in records]


def cpu_run(unit, share_prefix: bool) -> tuple[float, list[dict]]:
    t0 = time.process_time()
    records = run_unit(unit, share_prefix=share_prefix)
    return time.process_time() - t0, records


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--experiments",
        type=comma_list(),
        default=("voronoi", "image"),
        help="experiments to run a unit of (default: voronoi,image)",
    )
    parser.add_argument("--maps", type=positive_int, default=2, help="maps 0..N-1 of each experiment (default 2)")
    parser.add_argument("--trial", type=int, default=0, help="trial index of every unit (default 0)")
    parser.add_argument(
        "--observation",
        default="oracle",
        choices=OBSERVATION_MODES,
        help="observation mode of the rollouts (default oracle)",
    )
    args = parser.parse_args(argv)
    from threadpoolctl import threadpool_limits

    config = StudyConfig(experiments=tuple(args.experiments), observations=(args.observation,))
    try:
        config.validate()
    except ConfigError as exc:
        parser.error(str(exc))
    print(
        f"default protocol: {config.n_steps} steps, periods {','.join(f'{p:g}' for p in config.periods)}, "
        f"selectors {','.join(config.selectors)}, observation {args.observation}"
    )
    print(f"{'unit':<22} {'before CPU-s':>12} {'after CPU-s':>12} {'ratio':>7}")
    totals = [0.0, 0.0]
    with threadpool_limits(1):
        for experiment in args.experiments:
            for map_index in range(args.maps):
                unit = (config, experiment, map_index, args.trial)
                before_s, before = cpu_run(unit, share_prefix=False)
                after_s, after = cpu_run(unit, share_prefix=True)
                for b, a in zip(strip_seconds(before), strip_seconds(after), strict=True):
                    if a != b:
                        print(f"records differ in unit {unit[1:]}: before {b} after {a}", file=sys.stderr)
                        return 1
                totals[0] += before_s
                totals[1] += after_s
                name = f"{experiment} map {map_index} trial {args.trial}"
                print(f"{name:<22} {before_s:12.2f} {after_s:12.2f} {after_s / before_s:7.3f}", flush=True)
    print(f"{'total':<22} {totals[0]:12.2f} {totals[1]:12.2f} {totals[1] / totals[0]:7.3f}")
    print("records (all but seconds) equal: yes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
