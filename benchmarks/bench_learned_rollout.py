"""CPU seconds per learned rollout before and after the learned-mode speed-up, side by side, with an
equivalence check of every rollout.

Runs the same study points two ways, interleaved in one process (so whatever else loads the machine
loads both alike), as ``sim.study.experiment.run_unit`` runs them: per unit (map, trial) and
observation mode, every period's selectors in one :func:`sim.study.rollout.run_mission_groups` call
(selectors forked from a shared prefix, all rollouts in lockstep on one observation model while their
paths agree):

* ``before``: perception's ``implementation="reference"`` (numpy and scikit-image) and every mission
  building its own camera (each tile rendered by every rollout that visits it);
* ``after``: today's defaults -- the compiled descriptors and Lloyd steps
  (:mod:`vehicle.perception_kernel`, the step's images described in one batch) and one
  :class:`sim.study.tile_cache.TileCache` per unit shared by all its rollouts.

The figure is CPU seconds (process time) per rollout, each mode's: the points' CPU time over their
rollouts, so a unit's tile renders are spread over the rollouts that share them, as in a study. The
oracle mode runs beside for scale. Equivalence: every rollout's path, query steps and ids, reward
rate, label count, and, within ``--tolerance`` (absolute), cross-entropy, AMI and query utilities
are compared between the two ways; any difference is listed. With the words perception some learned
rollouts differ: the compiled path equals the reference to round-off, not to the bit, and a near tie in a
codebook's Lloyd step can go either way and the paths part later (docs/perception.md says how often).

With ``--before-rev REV`` "before" is instead the code at that git revision on its own defaults (its
compiled path and tile cache, extracted with git archive; the repository is only read) and "after" this
code's, each in a worker process of its own that compiles its kernels on warm-up rounds first; the points
alternate between the two, one at a time. That measures a speed-up of the compiled path itself, and the
equivalence check then says whether it changed any record.

Run: python benchmarks/bench_learned_rollout.py [--maps 2] [--trials 1] [--periods 5,20]
         [--selectors regret,uniform] [--observation oracle,seen,learned] [--camera underwater]
         [--interest khot:1 --regions 100 --smoothing-cells 1] [--steps 300]
         [--perception words|kmeans] [--spatial-predictor nearest|kernel] [--before-rev REV]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import math
import tempfile
import time
from types import SimpleNamespace

import numpy as np
from threadpoolctl import threadpool_limits

from corobot.shared.cli_support import comma_list, positive_int
from corobot.sim.study.experiment import StudyConfig, build_world, mission_config, trial_seed, unit_camera
from corobot.sim.study.rollout import run_mission_groups
from corobot.vehicle.perception import MODELS
from corobot.vehicle.spatial import PREDICTORS

WAYS = ("before", "after")


def way_config(config, way: str):
    if way == "after":
        return config
    return dataclasses.replace(config, perception=dataclasses.replace(config.perception, implementation="reference"))


def run_point(
    study: StudyConfig, topic_map, world, seed: int, observation: str, way: str, tiles
) -> tuple[list[dict], float]:
    """Every period's rollouts of one observation mode: ([selector -> result] per period, CPU seconds)."""
    groups = [
        {s: way_config(mission_config(study, s, period, observation=observation), way) for s in study.selectors}
        for period in study.periods
    ]
    camera = tiles() if way == "after" and observation not in ("oracle", "seen") else None
    c0 = time.process_time()
    results = run_mission_groups(topic_map.z, world.interest, groups, trial_seed=seed, camera=camera)
    return results, time.process_time() - c0


_units: dict = {}


def revision_point(task: tuple) -> tuple[list[dict], float]:
    """In a worker (--before-rev): one observation mode's rollouts of one unit, by that worker's code on its
    defaults; task = (study fields, map, trial seed, observation). Plain fields, not the dataclass, in and
    out: the worker may run another revision's code. The unit's camera is kept for its next mode."""
    fields, map_index, seed, observation = task
    known = {f.name for f in dataclasses.fields(StudyConfig)}
    study = StudyConfig(**{k: v for k, v in fields.items() if k in known})
    key = (map_index, seed, study.n_steps)
    if key not in _units:
        _units.clear()
        topic_map, world = build_world(study, "voronoi", map_index)
        _units[key] = (topic_map, world, unit_camera(study, topic_map, seed))
    topic_map, world, tiles = _units[key]
    results, cpu = run_point(study, topic_map, world, seed, observation, "after", tiles)
    return [{s: plain(r) for s, r in period.items()} for period in results], cpu


def plain(result) -> SimpleNamespace:
    """What :func:`differences` compares of a MissionResult, as plain values (picklable across revisions)."""
    names = ("reward_rate", "n_queries", "n_labels", "cross_entropy", "ami_visited", "ami_map")
    return SimpleNamespace(
        path=np.asarray(result.path),
        queries=[tuple(q[:3]) for q in result.queries],
        **{n: getattr(result, n) for n in names},
    )


def differences(a, b, tolerance: float) -> list[str]:
    """What differs between two MissionResults (empty: equivalent)."""
    out = []
    if not np.array_equal(a.path, b.path):
        first = int(np.flatnonzero((a.path != b.path).any(1))[0])
        out.append(f"path from step {first}")
    for name in ("reward_rate", "n_queries", "n_labels"):
        if getattr(a, name) != getattr(b, name):
            out.append(f"{name} {getattr(a, name)} vs {getattr(b, name)}")
    if [q[:2] for q in a.queries] != [q[:2] for q in b.queries]:
        out.append("queries")
    else:
        ua, ub = np.array([q[2] for q in a.queries], float), np.array([q[2] for q in b.queries], float)
        both = np.isfinite(ua) & np.isfinite(ub)
        if (np.isfinite(ua) != np.isfinite(ub)).any() or (both.any() and np.abs(ua - ub)[both].max() > tolerance):
            out.append("query utilities")
    for name in ("cross_entropy", "ami_visited", "ami_map"):
        va, vb = getattr(a, name), getattr(b, name)
        if (va is None) != (vb is None) or (va is not None and not abs(va - vb) <= tolerance):
            out.append(f"{name} {va} vs {vb}")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--maps", type=positive_int, default=2, help="Voronoi maps")
    p.add_argument("--trials", type=positive_int, default=1, help="trials per map")
    p.add_argument("--periods", type=comma_list(float), default=(5.0, 20.0), help="labelling periods")
    p.add_argument("--selectors", type=comma_list(), default=("regret", "uniform"), help="selectors")
    p.add_argument(
        "--observation",
        type=comma_list(),
        default=("oracle", "learned"),
        help="observation modes (oracle for scale; seen; learned; learned+prior)",
    )
    p.add_argument("--camera", default="underwater", help="camera preset")
    p.add_argument("--interest", default="khot:1", help="interest prior (default: the calibrated regime's)")
    p.add_argument("--regions", type=positive_int, default=100, help="Voronoi regions")
    p.add_argument("--smoothing-cells", type=float, default=1.0, help="Voronoi mixing width")
    p.add_argument("--steps", type=positive_int, default=300, help="steps per mission")
    p.add_argument("--tolerance", type=float, default=1e-9, help="absolute tolerance on float metrics")
    p.add_argument(
        "--perception", choices=MODELS, default=StudyConfig().perception, help="the learned modes' perception"
    )
    p.add_argument(
        "--spatial-predictor",
        choices=PREDICTORS,
        default=StudyConfig().spatial_predictor,
        help="the seen and learned modes' spatial predictor",
    )
    p.add_argument(
        "--before-rev",
        default=None,
        metavar="REV",
        help="time 'before' as the code at this git revision on its defaults (compiled path, tile cache), in a "
        "worker beside one running this code, instead of this code's numpy-and-scikit-image reference",
    )
    args = p.parse_args()
    threadpool_limits(1)
    study = StudyConfig(
        experiments=("voronoi",),
        n_maps=args.maps,
        n_trials=args.trials,
        periods=tuple(args.periods),
        selectors=tuple(args.selectors),
        observations=tuple(args.observation),
        camera=args.camera,
        interest=args.interest,
        n_regions=args.regions,
        smoothing_cells=args.smoothing_cells,
        n_steps=args.steps,
        perception=args.perception,
        spatial_predictor=args.spatial_predictor,
    )
    study.validate()
    if args.before_rev is None:
        diffs, cpu, count, wall = run_in_process(study, args.tolerance)
        where = "one process"
    else:
        with tempfile.TemporaryDirectory() as tmp:
            diffs, cpu, count, wall = run_beside_revision(study, args.tolerance, args.before_rev, tmp)
        where = f"'before' is revision {args.before_rev}, each way in a worker of its own"
    n = count[("after", study.observations[0])]
    print(
        f"\n{study.n_maps} maps x {study.n_trials} trials x {len(study.periods)} periods x "
        f"{len(study.selectors)} selectors per mode ({n} rollouts a mode and way), {study.n_steps} steps, "
        f"camera {study.camera}, interest {study.interest}, {study.n_regions} regions, smoothing "
        f"{study.smoothing_cells:g}; {wall:.0f} s wall, {where}"
    )
    print(f"{'mode':14s} {'before CPU-s':>13s} {'after CPU-s':>12s} {'speed-up':>9s}   (per rollout)")
    for obs in study.observations:
        b, a = (cpu[(w, obs)] / max(count[(w, obs)], 1) for w in WAYS)
        print(f"{obs:14s} {b:13.3f} {a:12.3f} {b / a if a else math.nan:8.2f}x")
    if "oracle" in study.observations:
        o = cpu[("after", "oracle")] / max(count[("after", "oracle")], 1)
        for obs in study.observations:
            if obs != "oracle":
                print(f"  {obs} after / oracle after: {cpu[('after', obs)] / max(count[('after', obs)], 1) / o:.2f}x")
    total = sum(count[("after", o)] for o in study.observations)
    print(
        f"\nequivalence (paths, queries, rewards equal; floats within {args.tolerance:g}): "
        f"{total - len(diffs)} of {total} rollouts equal"
    )
    for d in diffs:
        print("  differs:", d)


def run_in_process(study: StudyConfig, tolerance: float):
    """Both ways (numpy and scikit-image reference, compiled) in this process, point by point."""
    # compile and load the kernels (and the imports) outside the timed points
    warm = dataclasses.replace(study, n_steps=12)
    tm, world = build_world(warm, "voronoi", 0)
    for way in WAYS:
        for obs in study.observations:
            run_point(warm, tm, world, 1, obs, way, unit_camera(warm, tm, 1))

    def measure(way, obs, map_index, topic_map, world, seed, tiles):
        return run_point(study, topic_map, world, seed, obs, way, tiles)

    return sweep(study, tolerance, measure)


def run_beside_revision(study: StudyConfig, tolerance: float, rev: str, tmp: str):
    """'before' by the code at ``rev``, 'after' by this code, each in a worker of its own, point by point."""
    from bench_study import open_pool, source_tree  # benchmarks/, this script's folder

    fields = dataclasses.asdict(study)
    warm = dict(fields, n_steps=12)
    pools = {"before": open_pool(1, source_tree(rev, tmp)), "after": open_pool(1)}
    try:
        for pool in pools.values():  # each worker compiles its own kernels outside the timed points
            for obs in study.observations:
                pool.apply(revision_point, ((warm, 0, 1, obs),))

        def measure(way, obs, map_index, topic_map, world, seed, tiles):  # the worker builds its own unit
            return pools[way].apply(revision_point, ((fields, map_index, seed, obs),))

        return sweep(study, tolerance, measure)
    finally:
        for pool in pools.values():
            pool.terminate()


def sweep(study: StudyConfig, tolerance: float, measure):
    """Every unit and mode both ways (``measure(way, obs, map, topic_map, world, seed, tiles)`` -> (results
    per period, CPU seconds)): (differences, CPU per (way, mode), rollouts per (way, mode), wall seconds)."""
    cpu: collections.defaultdict = collections.defaultdict(float)
    count: collections.Counter = collections.Counter()
    diffs = []
    t0 = time.perf_counter()
    for m in range(study.n_maps):
        topic_map, world = build_world(study, "voronoi", m)
        for t in range(study.n_trials):
            seed = trial_seed(study, "voronoi", m, t)
            tiles = unit_camera(study, topic_map, seed)
            for obs in study.observations:
                res = {}
                for way in WAYS:
                    res[way], c = measure(way, obs, m, topic_map, world, seed, tiles)
                    cpu[(way, obs)] += c
                    count[(way, obs)] += sum(len(r) for r in res[way])
                for period, before, after in zip(study.periods, res["before"], res["after"]):
                    for s in study.selectors:
                        d = differences(before[s], after[s], tolerance)
                        if d:
                            diffs.append(f"map {m} trial {t} {obs} period {period:g} {s}: " + "; ".join(d))
    return diffs, cpu, count, time.perf_counter() - t0


if __name__ == "__main__":
    main()
