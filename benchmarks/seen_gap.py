"""Where the vehicle that knows the topics only where it has been loses to the clairvoyant oracle, step by step.

Runs the study's own rollouts (:func:`sim.study.rollout.run_mission_groups`, the worlds and trial seeds of
``corobot experiment``) in the calibrated regime for the oracle and the ``seen`` observation mode (true
topics at visited cells, the learned modes' spatial model elsewhere) and prints, averaged over maps, how
many interesting cells each has collected by step 50, 100, ... and the step of its first interesting cell.
Both start knowing nothing of what is interesting (the reward model learns from labels in every mode), so
the first discovery says whether the loss is in getting started or in what comes after it.

    python benchmarks/seen_gap.py [--maps 16] [--period 5] [--selector uniform] [--observation seen]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from corobot.sim.study.experiment import StudyConfig, build_world, mission_config, trial_seed  # noqa: E402
from corobot.sim.study.rollout import run_mission_groups  # noqa: E402

CHECKPOINTS = (50, 100, 150, 200, 250, 300)


def cumulative_hits(path: np.ndarray, interest: np.ndarray) -> np.ndarray:
    """(n_steps,) interesting cells collected so far, each counted once (the study's reward)."""
    seen: set[tuple[int, int]] = set()
    gains = []
    for ix, iy in path:
        cell = (int(ix), int(iy))
        gains.append(0 if cell in seen else int(interest[cell] > 0.5))
        seen.add(cell)
    return np.cumsum(gains)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--maps", type=int, default=16, help="maps 0..N-1 of the study's seed, one trial each")
    p.add_argument("--period", type=float, default=5.0, help="labelling period in steps")
    p.add_argument("--selector", default="uniform", help="query selector (random, uniform, entropy, infogain, regret)")
    p.add_argument("--observation", default="seen", help="the mode set against the oracle: seen or learned")
    a = p.parse_args(argv)
    modes = ("oracle", a.observation)
    config = StudyConfig(
        experiments=("voronoi",), n_maps=a.maps, n_trials=1, periods=(a.period,), selectors=(a.selector,),
        interest="khot:1", n_regions=100, smoothing_cells=1.0, observations=modes, camera="underwater",
        perception="kmeans", spatial_predictor="kernel",  # the settings of docs/exploration.md's figures
    )  # fmt: skip
    config.validate()
    curves: dict[str, list[np.ndarray]] = {m: [] for m in modes}
    first: dict[str, list[int]] = {m: [] for m in modes}
    for m in range(a.maps):
        topic_map, world = build_world(config, "voronoi", m)
        interest = np.asarray(world.interest)
        if not (interest > 0.5).any():
            continue  # nothing to find on this map: it says nothing about finding
        for mode in modes:
            camera = None
            if mode not in ("oracle", "seen"):
                from corobot.sim.study.experiment import unit_camera

                camera = unit_camera(config, topic_map, trial_seed(config, "voronoi", m, 0))()
            [results] = run_mission_groups(
                topic_map.z,
                world.interest,
                [{a.selector: mission_config(config, a.selector, a.period, None, mode)}],
                trial_seed=trial_seed(config, "voronoi", m, 0),
                camera=camera,
            )
            hits = cumulative_hits(np.asarray(results[a.selector].path), interest)
            curves[mode].append(hits)
            first[mode].append(int(np.argmax(hits > 0)) if hits[-1] else len(hits))
        print(f"  map {m}: " + ", ".join(f"{mode} {curves[mode][-1][-1]}" for mode in modes), file=sys.stderr)
    n = len(curves["oracle"])
    print(f"calibrated regime (khot:1, 100 regions, mixing 1), {n} maps with something to find, 1 trial, "
          f"period {a.period:g}, {a.selector}")  # fmt: skip
    print("| mode | first interesting cell, median step | " + " | ".join(f"by step {c}" for c in CHECKPOINTS) + " |")
    print("|---|---:|" + "---:|" * len(CHECKPOINTS))
    oracle = np.mean(curves["oracle"], 0)
    for mode in modes:
        mean = np.mean(curves[mode], 0)
        cells = " | ".join(f"{mean[c - 1]:.1f} ({mean[c - 1] / oracle[c - 1]:.2f})" for c in CHECKPOINTS)
        print(f"| {mode} | {np.median(first[mode]):.0f} | {cells} |")
    print("(interesting cells collected, mean over maps; in brackets: of the oracle's at the same step)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
