"""Study speed before and after the speed-up, side by side, and the full study's wall time here.

Runs the same rollouts two ways in one run: ``before`` (the reward model fitted by
scikit-learn, the planner's reference implementation -- the code as it was) and
``after`` (today's defaults: the own Newton fit, the compiled planner, and the
five selectors of one labelling period run as one until their first real
choice, :func:`sim.study.rollout.run_missions`), interleaved in one process
pool so that whatever else loads the machine loads both alike. A task is a
point (experiment, map, trial, period: all its selectors), as the study runs
it. The primary figure is CPU seconds per rollout, measured inside the point
(process time, so other engineers' jobs on a shared machine do not count; a
rollout's own part plus an equal share of the prefix its point shared);
rollouts per second per core is its inverse. Printed: a table per selector and
period (before, after, speed-up), the means per selector, the study-weighted
mean (every period and selector equally, as the protocol runs them), and the
full protocol's (2 experiments x 30 maps x 36 trials x 9 periods x 5 selectors)
extrapolated wall time = rollouts x CPU-s per rollout / workers -- which assumes
the workers have the cores to themselves (this machine: 2 cores).

With ``--before-rev REV`` "before" is instead the code at that git revision
(extracted with git archive; the repository is only read) on its own
defaults: the honest "before", which also lacks the speed-ups that have no
switch (the selectors' arithmetic, the executive's caches).

Run: python benchmarks/bench_study.py [--maps 1] [--trials 1] [--workers 2]
         [--periods 1,2,5,...] [--selectors random,...] [--ways before,after]
         [--observation oracle] [--before-rev REV]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import io
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from multiprocessing import get_context
from pathlib import Path

from corobot.shared.cli_support import comma_list, positive_int

try:
    from corobot.sim.study.experiment import StudyConfig, build_world, mission_config, trial_seed
except ImportError:  # a worker running a revision from before sim/ had its rooms (--before-rev)
    from corobot.sim.experiment import StudyConfig, build_world, mission_config, trial_seed
try:
    from corobot.sim.study.rollout import run_mission, run_missions
except ImportError:  # --before-rev: a revision from before sim/study/mission.py was named rollout.py
    try:
        from corobot.sim.study.mission import run_mission
    except ImportError:  # ... or from before sim/ had its rooms
        from corobot.sim.mission import run_mission
    try:
        from corobot.sim.study.mission import run_missions
    except ImportError:  # ... or from before the selectors shared their prefix
        run_missions = None

WAYS = ("before", "after")


def way_config(config, way: str):
    """The MissionConfig of one rollout run ``way``: "after" is today's default, "before" the old code path."""
    if way == "after":
        return config
    if way != "before":
        raise ValueError(f"unknown way {way!r} (known: {', '.join(WAYS)})")
    executive = dataclasses.replace(
        config.executive,
        reward_solver="sklearn",
        planner=dataclasses.replace(config.executive.planner, implementation="reference"),
    )
    return dataclasses.replace(config, executive=executive)


_worlds: dict = {}


def run_point(task: tuple) -> list[dict]:
    """Every selector's rollout at one point, as the study runs them: task = (way, study config, experiment,
    map, trial, period, selectors, observation). "after" shares the selectors' common prefix
    (:func:`sim.study.rollout.run_missions`); "before", and a revision that has no ``run_missions``
    (--before-rev), runs each rollout alone. A rollout's ``cpu_s`` is its own CPU time plus an equal share
    of the shared prefix's, so a point's rollouts add up to what the point cost."""
    way, study_fields, experiment, map_index, trial, period, selectors, observation = task
    # plain fields, not the dataclass: a worker may run another revision's code (--before-rev)
    known = {f.name for f in dataclasses.fields(StudyConfig)}
    study = StudyConfig(**{k: v for k, v in study_fields.items() if k in known})
    key = (experiment, map_index)
    if key not in _worlds:
        _worlds.clear()  # one world at a time per worker: tasks come sorted by world
        _worlds[key] = build_world(study, experiment, map_index)
    topic_map, world = _worlds[key]
    seed = trial_seed(study, experiment, map_index, trial)
    configs = {s: way_config(mission_config(study, s, period, observation=observation), way) for s in selectors}
    results, cpu, wall = {}, {}, {}
    if run_missions is not None:
        wall0 = time.perf_counter()
        results = run_missions(topic_map.z, world.interest, configs, trial_seed=seed, share_prefix=way == "after")
        cpu = {s: r.cpu_seconds for s, r in results.items()}
        wall = {s: (time.perf_counter() - wall0) / len(selectors) for s in selectors}
    else:
        for s, config in configs.items():
            cpu0, wall0 = time.process_time(), time.perf_counter()
            results[s] = run_mission(topic_map.z, world.interest, config, trial_seed=seed)
            cpu[s], wall[s] = time.process_time() - cpu0, time.perf_counter() - wall0
    return [
        dict(
            way=way,
            experiment=experiment,
            map=map_index,
            trial=trial,
            period=period,
            selector=s,
            observation=observation,
            cpu_s=cpu[s],
            wall_s=wall[s],
            reward_rate=r.reward_rate,
            cross_entropy=r.cross_entropy,
            n_queries=r.n_queries,
            path=r.path.tolist(),
            queries=[q[1] for q in r.queries],
            query_steps=[q[0] for q in r.queries],
            query_utilities=[q[2] for q in r.queries],
        )
        for s, r in results.items()
    ]


def _single_threaded_blas() -> None:
    from threadpoolctl import threadpool_limits

    # as the study's workers: tiny matrices, BLAS threads only fight each other (here, not
    # corobot.shared.threads: a worker may import an older tree, from before that module)
    threadpool_limits(1)


def open_pool(workers: int, tree: str | None = None):
    """``workers`` spawned processes with single-threaded BLAS, as the study runs them.

    tree : a source tree (see :func:`source_tree`) the workers import the project from instead of this one.
    """
    saved = list(sys.path)
    if tree is not None:
        sys.path.insert(0, tree)  # spawned workers start with the parent's sys.path
    try:
        return get_context("spawn").Pool(workers, initializer=_single_threaded_blas)
    finally:
        sys.path[:] = saved


def run_tasks(tasks: list[tuple], pool, progress: bool = True) -> list[dict]:
    """Every rollout record of the points ``tasks`` (a progress bar counts points)."""
    from tqdm import tqdm

    points = tqdm(pool.imap(run_point, tasks, chunksize=1), total=len(tasks), disable=not progress, unit="point")
    return [record for point in points for record in point]


def source_tree(rev: str, into: str) -> str:
    """The project's files at git revision ``rev`` (git archive, read-only on the repository) under ``into``."""
    root = Path(__file__).resolve().parent.parent
    try:
        archive = subprocess.run(["git", "-C", str(root), "archive", rev], check=True, capture_output=True).stdout
    except subprocess.CalledProcessError as exc:
        raise SystemExit(f"bench: git archive {rev} failed: {exc.stderr.decode().strip()}") from None
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    # Lay the tree out as the package installs (corobot.sim, corobot.shared, ...): its parts sit beside
    # corobot/ in a checkout, and an installed corobot would otherwise answer for them with this code.
    package = Path(into) / "corobot"
    for part in ("vehicle", "topside", "link", "shared", "sim"):
        if (Path(into) / part).is_dir() and not (package / part).exists():
            (package / part).symlink_to(Path("..") / part, target_is_directory=True)
    return into


def make_tasks(study: StudyConfig, ways, observation: str = "oracle") -> list[tuple]:
    """Every point (experiment, map, trial, period: all its selectors) of ``study`` once per way, the ways of
    one point next to each other."""
    fields = dataclasses.asdict(study)
    return [
        (way, fields, e, m, t, float(p), tuple(study.selectors), observation)
        for e in study.experiments
        for m in range(study.n_maps)
        for t in range(study.n_trials)
        for p in study.periods
        for way in ways
    ]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--maps", type=positive_int, default=1, help="maps per experiment in the timed sweep")
    p.add_argument("--trials", type=positive_int, default=1, help="trials per map in the timed sweep")
    p.add_argument(
        "--workers",
        type=positive_int,
        default=min(2, os.cpu_count() or 1),
        help="worker processes (also the divisor of the full-study extrapolation)",
    )
    p.add_argument(
        "--periods", type=comma_list(float), default=None, help="labelling periods (default: the full study's 9)"
    )
    p.add_argument("--selectors", type=comma_list(), default=None, help="selectors (default: all 5)")
    p.add_argument(
        "--ways",
        type=comma_list(),
        default=WAYS,
        help="before (scikit-learn fit + reference planner), after (today's defaults), or both",
    )
    p.add_argument("--observation", default="oracle", help="observation mode of every rollout")
    p.add_argument(
        "--before-rev",
        default=None,
        metavar="REV",
        help="time 'before' as the code at this git revision (e.g. the commit before the speed-up) "
        "runs by default, instead of this code's switches; half the workers each",
    )
    args = p.parse_args()
    if args.before_rev is not None:
        args.ways = WAYS
    for way in args.ways:
        if way not in WAYS:
            p.error(f"--ways: unknown way {way!r} (known: {', '.join(WAYS)})")
    overrides = {k: v for k, v in (("periods", args.periods), ("selectors", args.selectors)) if v}
    study = dataclasses.replace(StudyConfig(), n_maps=args.maps, n_trials=args.trials, **overrides)
    study.validate()
    t0 = time.perf_counter()
    if args.before_rev is None:
        with open_pool(args.workers) as pool:
            records = run_tasks(make_tasks(study, args.ways, args.observation), pool)
    else:  # the old code itself: its default path, in its own pool beside this code's
        records = run_beside(study, args.observation, args.before_rev, args.workers)
    wall = time.perf_counter() - t0
    report(records, study, args.ways, args.workers, wall)


def run_beside(study: StudyConfig, observation: str, rev: str, workers: int) -> list[dict]:
    """'before' = the code at ``rev`` on its defaults, 'after' = this code, two pools at once (same load on both)."""
    from concurrent.futures import ThreadPoolExecutor

    half = max(1, workers // 2)
    tasks = make_tasks(study, ("after",), observation)
    with tempfile.TemporaryDirectory() as tmp:
        with (
            open_pool(half, source_tree(rev, tmp)) as old_pool,
            open_pool(half) as new_pool,
            ThreadPoolExecutor(2) as threads,
        ):
            old = threads.submit(run_tasks, tasks, old_pool, False)
            new = threads.submit(run_tasks, tasks, new_pool, True)
            return [dict(r, way="before") for r in old.result()] + new.result()


def report(records: list[dict], study: StudyConfig, ways, workers: int, wall: float) -> None:
    cpu = collections.defaultdict(list)
    for r in records:
        cpu[(r["way"], r["selector"], r["period"])].append(r["cpu_s"])
    mean = {k: sum(v) / len(v) for k, v in cpu.items()}
    print(
        f"\n{len(records)} rollouts ({', '.join(study.experiments)}; {study.n_maps} maps x {study.n_trials} trials "
        f"x {len(study.periods)} periods x {len(study.selectors)} selectors x {len(ways)} ways), "
        f"{workers} workers, {wall:.0f} s wall"
    )
    print("CPU seconds per rollout (inside each rollout)" + ("; speed-up = before / after" if len(ways) == 2 else ""))
    head = f"{'selector':9s} {'period':>6s} " + " ".join(f"{w:>8s}" for w in ways)
    print(head + ("  speed-up" if len(ways) == 2 else ""))
    for s in study.selectors:
        for period in study.periods:
            row = [mean[(w, s, float(period))] for w in ways]
            line = f"{s:9s} {period:6g} " + " ".join(f"{v:8.3f}" for v in row)
            print(line + (f"  {row[0] / row[1]:7.2f}x" if len(ways) == 2 else ""))
    print(f"\n{'selector':9s} " + " ".join(f"{w + ' CPU-s':>12s} {w + ' /s/core':>14s}" for w in ways))
    overall = {}
    for s in study.selectors + ("(study)",):
        cells = (
            [(s2, p2) for s2 in study.selectors for p2 in study.periods]
            if s == "(study)"
            else [(s, p2) for p2 in study.periods]
        )
        vals = [sum(mean[(w, s2, float(p2))] for s2, p2 in cells) / len(cells) for w in ways]
        if s == "(study)":
            overall = dict(zip(ways, vals))
        print(f"{s:9s} " + " ".join(f"{v:12.3f} {1 / v:14.2f}" for v in vals))
    full = StudyConfig()
    print(
        f"\nfull study: {full.n_rollouts} rollouts (2 experiments x 30 maps x 36 trials x 9 periods x 5 selectors; "
        f"the lawnmower is closed-form); extrapolated wall time with {workers} workers, each with a core "
        f"to itself:"
    )
    for w, v in overall.items():
        print(f"  {w:6s}: {full.n_rollouts * v / workers / 3600:5.2f} h  ({v:.3f} CPU-s per rollout)")
    if len(overall) == 2:
        print(f"  speed-up: {overall['before'] / overall['after']:.2f}x")


if __name__ == "__main__":
    main()
