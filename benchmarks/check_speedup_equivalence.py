"""Same results after the speed-up? A fixed-seed small study run both ways, rollout by rollout.

Runs every rollout of a small study (default 2 maps x 2 trials x the full
study's 9 periods x 5 selectors, both experiments) "before" and "after" (see
benchmarks/bench_study.py: "before" = scikit-learn fit + reference planner, or
with ``--before-rev REV`` the code at that git revision on its defaults) and
compares each pair: the path (every cell visited, in order), the chosen images
(the image ids sent for labelling, in order), the reward rate and the map
cross-entropy. Prints how many rollouts are identical in all of them, how many
differ and by how much (first step where the path parts, reward-rate and
cross-entropy differences), and lists the differing ones. Exits 1 if any path or
chosen image differs, so it can gate a change.

Why differences can occur at all: the default reward fit is exact to ~1e-13,
scikit-learn's (tol 1e-8) to ~1e-10, and the selectors' arithmetic was
reordered (equal to rounding); a rollout can part only where two candidate
trajectories or images tie to within those last digits.

Run: python benchmarks/check_speedup_equivalence.py [--maps 2] [--trials 2] [--workers 2]
         [--experiments voronoi,image] [--before-rev REV]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

from bench_study import StudyConfig, make_tasks, open_pool, run_beside, run_tasks  # StudyConfig of either tree

from corobot.shared.cli_support import comma_list, positive_int


def compare(records: list[dict]) -> tuple[list[tuple], int]:
    """Pair before/after records of one rollout; returns (differences, pairs compared)."""
    key = lambda r: (r["experiment"], r["map"], r["trial"], r["period"], r["selector"])  # noqa: E731
    before = {key(r): r for r in records if r["way"] == "before"}
    after = {key(r): r for r in records if r["way"] == "after"}
    if before.keys() != after.keys():
        raise SystemExit("check: the two ways ran different rollouts")
    diffs = []
    for k in sorted(before):
        b, a = before[k], after[k]
        parted = next((t for t, (p, q) in enumerate(zip(b["path"], a["path"])) if p != q), None)
        same_queries = b["queries"] == a["queries"]
        d_rate, d_ce = a["reward_rate"] - b["reward_rate"], a["cross_entropy"] - b["cross_entropy"]
        if parted is not None or not same_queries or d_rate or d_ce:
            first = next((i for i, (p, q) in enumerate(zip(b["queries"], a["queries"])) if p != q), None)
            why = (
                None
                if first is None
                else (
                    b["query_steps"][first],
                    b["queries"][first],
                    a["queries"][first],
                    b["query_utilities"][first],
                    a["query_utilities"][first],
                )
            )
            diffs.append((k, parted, same_queries, d_rate, d_ce, why))
    return diffs, len(before)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--maps", type=positive_int, default=2, help="maps per experiment")
    p.add_argument("--trials", type=positive_int, default=2, help="trials per map")
    p.add_argument("--experiments", type=comma_list(), default=("voronoi", "image"), help="experiments to run")
    p.add_argument("--workers", type=positive_int, default=min(2, os.cpu_count() or 1), help="worker processes")
    p.add_argument(
        "--before-rev",
        default=None,
        metavar="REV",
        help="compare against the code at this git revision (its defaults) instead of this code's 'before' switches",
    )
    args = p.parse_args()
    study = dataclasses.replace(
        StudyConfig(), n_maps=args.maps, n_trials=args.trials, experiments=tuple(args.experiments)
    )
    study.validate()
    t0 = time.perf_counter()
    if args.before_rev is None:
        with open_pool(args.workers) as pool:
            records = run_tasks(make_tasks(study, ("before", "after")), pool)
    else:
        records = run_beside(study, "oracle", args.before_rev, args.workers)
    diffs, n = compare(records)
    against = f"the code at {args.before_rev}" if args.before_rev else "scikit-learn fit + reference planner"
    print(
        f"\n{n} rollout pairs ({', '.join(study.experiments)}; {study.n_maps} maps x {study.n_trials} trials x "
        f"{len(study.periods)} periods x {len(study.selectors)} selectors), after vs before = {against}, "
        f"{time.perf_counter() - t0:.0f} s"
    )
    parted = [d for d in diffs if d[1] is not None or not d[2]]
    print(f"identical (path, chosen images, reward rate, cross-entropy): {n - len(diffs)} of {n}")
    print(f"path or chosen images differ: {len(parted)}")
    print(
        f"only the cross-entropy differs (last digits of the final reward map): "
        f"{sum(1 for d in diffs if d[1] is None and d[2] and not d[3])}"
    )
    if diffs:
        print(
            f"max |d reward rate| {max(abs(d[3]) for d in diffs):.3g}, "
            f"max |d cross-entropy| {max(abs(d[4]) for d in diffs):.3g} nats; mean d reward rate over all "
            f"{n} pairs {sum(d[3] for d in diffs) / n:+.2g} (after - before)"
        )
    # the rollouts that parted first, all of them, with the first image chosen differently and the
    # utilities it was chosen by (before, after): near-equal utilities mean a tie decided by the last digits
    for (e, m, t, period, s), step, same_q, d_rate, d_ce, why in sorted(diffs, key=lambda d: d[1] is None and d[2])[
        :40
    ]:
        where = f"path parts at step {step}" if step is not None else "same path"
        line = (
            f"  {e} map {m} trial {t} period {period:g} {s}: {where}, "
            f"{'same' if same_q else 'different'} images, d rate {d_rate:+.4f}, d cross-entropy {d_ce:+.2e}"
        )
        if why is not None:
            line += (
                f"; first different image at step {why[0]}: {why[1]} by utility {why[3]:.3g} before, "
                f"{why[2]} by {why[4]:.3g} after"
            )
        print(line)
    sys.exit(1 if parted else 0)


if __name__ == "__main__":
    main()
