"""Learned vs oracle reward with the exploring planner, on chosen maps (choose kappa on some, judge on others).

Runs the study's own units (:func:`sim.study.experiment.run_unit`: same worlds, trial seeds, camera and
common random numbers as ``corobot experiment``) for the map indices given, once for the oracle and
once per exploration weight kappa for the learned mode, and prints per period and selector the mean
reward rate over the maps, learned / oracle (ratio of the means), and the paired per-map ratio's spread.

    .venv/bin/python benchmarks/explore_weight.py --maps 0-3 --explore-sd 0,0.5,1,2
    .venv/bin/python benchmarks/explore_weight.py --maps 10-15 --explore-sd 0,1

Defaults: the calibrated regime (khot:1, 100 regions, 1-cell mixing), underwater camera, 1 trial
(trial 0), periods 5 and 20, selectors uniform and regret.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def map_range(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def _unit(args):
    from corobot.sim.study.experiment import run_unit

    config, m, trial = args
    return run_unit((config, "voronoi", m, trial))


def main(argv=None) -> int:
    from corobot.sim.study.experiment import StudyConfig

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--maps", type=map_range, default=map_range("0-3"), help="map indices, e.g. 0-3 or 10-15")
    p.add_argument("--trials", type=int, default=1, help="trials per map (trial indices 0..n-1)")
    p.add_argument("--explore-sd", default="0,1", help="comma list of kappa values for the learned mode")
    p.add_argument("--periods", default="5,20", help="comma list of labelling periods (steps)")
    p.add_argument("--selectors", default="uniform,regret")
    p.add_argument("--camera", default="underwater")
    p.add_argument("--interest", default="khot:1")
    p.add_argument("--regions", type=int, default=100)
    p.add_argument("--smoothing-cells", type=float, default=1.0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="append each finished unit's records to this JSONL file and reuse what it holds "
        "(a rerun resumes; prints what is there so far if interrupted)",
    )
    a = p.parse_args(argv)
    base = StudyConfig(
        experiments=("voronoi",),
        n_maps=max(a.maps) + 1,
        n_trials=a.trials,
        periods=tuple(float(x) for x in a.periods.split(",")),
        selectors=tuple(a.selectors.split(",")),
        camera=a.camera,
        interest=a.interest,
        n_regions=a.regions,
        smoothing_cells=a.smoothing_cells,
        perception="kmeans",  # the settings of docs/exploration.md's figures
        spatial_predictor="kernel",
    )
    kappas = [float(k) for k in a.explore_sd.split(",")]
    configs = {"oracle": dataclasses.replace(base, observations=("oracle",))}
    for k in kappas:
        configs[f"learned k={k:g}"] = dataclasses.replace(base, observations=("learned",), explore_sd=k)
    for c in configs.values():
        c.validate()
    jobs = [(name, (c, m, t)) for name, c in configs.items() for m in a.maps for t in range(a.trials)]
    t0 = time.monotonic()
    rate: dict[tuple, float] = {}
    done: set[tuple] = set()

    def take(name, m, t, records):
        for r in records:
            if r["kind"] == "rollout":
                rate[(name, r["selector"], r["period"], m, t)] = r["reward_rate"]
        done.add((name, m, t))

    def key(name, c):  # what a cached unit was made with (the name alone could hide a changed protocol)
        return json.dumps(
            [name, c.camera, c.interest, c.n_regions, c.smoothing_cells, list(c.periods), list(c.selectors)]
        )

    if a.cache is not None and a.cache.exists():
        for line in a.cache.read_text().splitlines():
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn last line
            name = entry.get("name")
            if name in configs and entry.get("key") == key(name, configs[name]):
                take(name, entry["map"], entry["trial"], entry["records"])
    todo = [(name, job) for name, job in jobs if (name, job[1], job[2]) not in done]
    pool = ProcessPoolExecutor(a.workers)
    try:
        futures = {pool.submit(_unit, job): (name, job) for name, job in todo}
        for future in as_completed(futures):
            name, (c, m, t) = futures[future]
            records = future.result()
            take(name, m, t, records)
            if a.cache is not None:
                with a.cache.open("a") as f:
                    f.write(json.dumps(dict(name=name, key=key(name, c), map=m, trial=t, records=records)) + "\n")
            print(f"  done {name} map {m} trial {t} ({len(done)}/{len(jobs)})", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        print("interrupted: the table holds the units finished so far", file=sys.stderr)
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
    print(
        f"maps {a.maps}, {a.trials} trial(s); {a.interest}, {a.regions} regions, mixing {a.smoothing_cells:g}; "
        f"camera {a.camera}"
    )
    print("| mode | selector | period | maps | mean reward/step | x oracle | per-map ratio mean ± sd |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for period in base.periods:
        for s in base.selectors:
            for name in configs:
                keys = [
                    (m, t)
                    for m in a.maps
                    for t in range(a.trials)
                    if (name, s, period, m, t) in rate and ("oracle", s, period, m, t) in rate
                ]
                if not keys:
                    continue
                orc = np.array([rate[("oracle", s, period, m, t)] for m, t in keys])
                v = np.array([rate[(name, s, period, m, t)] for m, t in keys])
                ratio = v / np.maximum(orc, 1e-9)
                sd = ratio.std(ddof=1) if len(ratio) > 1 else 0.0
                print(
                    f"| {name} | {s} | {period:g} | {len(keys)} | {v.mean():.3f} | {v.mean() / orc.mean():.2f} | "
                    f"{ratio.mean():.2f} ± {sd:.2f} |"
                )
    print(f"({time.monotonic() - t0:.0f} s wall for the units not in the cache)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
