"""What each selector sends for labelling, and what that earns, in the seen and learned modes.

Runs the study's own rollouts (:func:`sim.study.rollout.run_mission_groups`, the worlds and trial seeds of
``corobot experiment``, calibrated regime, underwater camera, trial 0) and prints, per (mode, selector,
period), averaged over maps: the reward rate; of the images sent, the share whose cell is interesting
(what the oracle operator answers "yes" to), the mean purity of their cell's true topic mixture (its
largest weight) and the share of mixed cells (purity < 0.8); how many steps old an image is when sent;
and the query at which the first "yes" comes.

It tells a selector that asks about what matters from one that asks about what the reward model is unsure
of: the regret selector's utility is the plan's expected change, so it may spend labels on old images of
topics that turn out dull.

    python benchmarks/query_mix.py [--seed 1] [--first-map 30] [--maps 12] [--periods 5,10]
        [--selectors uniform,regret] [--observation seen,learned]
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from study_worlds import voronoi_study  # noqa: E402  (benchmarks/, this script's folder)

from corobot.shared.cli_support import comma_list, positive_int  # noqa: E402
from corobot.sim.study.experiment import (  # noqa: E402
    build_world,
    mission_config,
    trial_seed,
    unit_camera,
)
from corobot.sim.study.rollout import run_mission_groups  # noqa: E402

MIXED_BELOW = 0.8  # a cell whose largest true topic weight is below this is "mixed"


def query_mix(result, interest: np.ndarray, z: np.ndarray) -> dict[str, float]:
    """One rollout's figures (see the module docstring); ``z``: (nx, ny, K) true topic mixtures."""
    sent = [(step, image_id) for step, image_id, _ in result.queries]  # image id = the step it was taken
    cells = [tuple(int(c) for c in result.path[image_id]) for _, image_id in sent]
    yes = [bool(interest[c]) for c in cells]
    return dict(
        reward=result.reward_rate,
        yes=float(np.mean(yes)) if yes else float("nan"),
        purity=float(np.mean([z[c].max() for c in cells])) if cells else float("nan"),
        mixed=float(np.mean([z[c].max() < MIXED_BELOW for c in cells])) if cells else float("nan"),
        age=float(np.mean([step - image_id for step, image_id in sent])) if sent else float("nan"),
        first_yes=float(yes.index(True)) if True in yes else float(len(yes)),
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=1, help="study seed (1: worlds the defaults were not chosen on)")
    p.add_argument("--first-map", type=int, default=30, help="first map index")
    p.add_argument("--maps", type=positive_int, default=12, help="how many maps from --first-map")
    p.add_argument("--periods", type=comma_list(float), default=(5.0, 10.0), help="labelling periods in steps")
    p.add_argument("--selectors", type=comma_list(), default=("uniform", "regret"), help="selectors")
    p.add_argument(
        "--observation", type=comma_list(), default=("seen", "learned"), help="observation modes (seen, learned)"
    )
    args = p.parse_args(argv)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # as a study worker runs
    study = voronoi_study(args, args.first_map + args.maps)
    rows: dict[tuple, list[dict]] = collections.defaultdict(list)
    for m in range(args.first_map, args.first_map + args.maps):
        topic_map, world = build_world(study, "voronoi", m)
        seed = trial_seed(study, "voronoi", m, 0)
        tiles = unit_camera(study, topic_map, seed, "voronoi")
        z = topic_map.z.reshape(world.interest.shape + (-1,))
        for obs in study.observations:
            groups = [
                {s: mission_config(study, s, period, None, obs) for s in study.selectors} for period in study.periods
            ]
            learned = obs not in ("oracle", "seen")
            results = run_mission_groups(
                topic_map.z, world.interest, groups, trial_seed=seed, camera=tiles() if learned else None
            )
            for period, by_selector in zip(study.periods, results):
                for selector, result in by_selector.items():
                    rows[(obs, selector, period)].append(query_mix(result, world.interest, z))
        print(f"map {m} done", file=sys.stderr, flush=True)
    print(f"seed {args.seed}, maps {args.first_map}-{args.first_map + args.maps - 1}, trial 0; means over maps")
    print(
        "| mode | selector | period | reward | sent: interesting | purity | mixed | age (steps) | first yes (query) |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for (obs, selector, period), v in sorted(rows.items()):
        f = {k: np.nanmean([x[k] for x in v]) for k in v[0]}
        print(
            f"| {obs} | {selector} | {period:g} | {f['reward']:.3f} | {f['yes']:.2f} | {f['purity']:.2f} | "
            f"{f['mixed']:.2f} | {f['age']:.0f} | {f['first_yes']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
