"""The spatial model's predictor and scale against the oracle, on chosen maps of the calibrated regime.

The spatial model (:mod:`vehicle.spatial`) predicts each unvisited cell's topics by a Gaussian kernel of
``bandwidth_cells`` over what was seen. Its 4 cells were chosen in the default world regime (30 Voronoi
regions on 100 x 100 cells, about 18 cells across); the calibrated regime's 100 regions are about 10
across. This runs the study's own rollouts (worlds, trial seeds, camera of ``corobot experiment``) for the
oracle and, per bandwidth, one observation mode (``seen``: the true topics at visited cells, so only the
spatial model and the planner differ; or ``learned``), and prints that mode's mean reward over the oracle's
per (period, selector). Choose a bandwidth on some maps, judge it on others.

A variant is ``kernel:H`` (the kernel predictor at bandwidth H cells) or ``nearest:R`` (the nearest
observation, shrunk to the prior over R cells; ``SpatialConfig.predictor``). ``--bandwidths 2,4`` is
short for ``--variants kernel:2,kernel:4``.

    python benchmarks/spatial_bandwidth.py --maps 0-7 --bandwidths 2,3,4,6
    python benchmarks/spatial_bandwidth.py --maps 8-23 --bandwidths 1,1.5,2,4
    python benchmarks/spatial_bandwidth.py --maps 0-7 --bandwidths 2,4 --observation learned
    python benchmarks/spatial_bandwidth.py --maps 0-15 --variants kernel:4,nearest:2,nearest:3,nearest:5
    python benchmarks/spatial_bandwidth.py --maps 0-15 --seed 1 --regime default --variants kernel:4,nearest:8
    python benchmarks/spatial_bandwidth.py --maps 0-23 --seed 5 --observation learned --perception words \
        --vehicle-reward --variants nearest:4,nearest:8,nearest:12
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from explore_weight import map_range  # noqa: E402  (benchmarks/, this script's folder)
from study_worlds import REGIMES, vehicle_reward  # noqa: E402

from corobot.shared.cli_support import comma_list  # noqa: E402
from corobot.sim.study.experiment import StudyConfig, build_world, mission_config, trial_seed, unit_camera  # noqa: E402
from corobot.sim.study.rollout import run_mission_groups  # noqa: E402
from corobot.vehicle.perception import MODELS  # noqa: E402
from corobot.vehicle.spatial import PREDICTORS  # noqa: E402


def study(
    maps: list[int],
    periods: tuple[float, ...],
    selectors: tuple[str, ...],
    observation: str,
    regime: str = "calibrated",
    seed: int = 0,
    perception: str = "kmeans",
    **settings,
) -> StudyConfig:
    return StudyConfig(
        experiments=("voronoi",), n_maps=max(maps) + 1, n_trials=1, periods=periods, selectors=selectors,
        observations=(observation,), camera="underwater", seed=seed, **REGIMES[regime],
        perception=perception, **settings,
    )  # fmt: skip


def variant(text: str) -> tuple[str, float]:
    """'kernel:4' or 'nearest:3' -> (predictor, scale in cells)."""
    predictor, _, scale = text.partition(":")
    if predictor not in PREDICTORS or not scale:
        raise argparse.ArgumentTypeError(f"a variant is kernel:H or nearest:R, got {text!r}")
    return predictor, float(scale)


def spatial_for(spatial, chosen: tuple[str, float] | None):
    if chosen is None:
        return spatial
    predictor, scale = chosen
    if predictor == "kernel":
        return dataclasses.replace(spatial, predictor="kernel", bandwidth_cells=scale)
    return dataclasses.replace(spatial, predictor="nearest", reach_cells=scale)


def rollouts(args: tuple) -> tuple:
    """One map's rollouts of one mode with one spatial variant (None: the default): {(period, selector): rate}."""
    config, map_index, bandwidth = args
    observation = config.observations[0]
    topic_map, world = build_world(config, "voronoi", map_index)
    seed = trial_seed(config, "voronoi", map_index, 0)
    groups = []
    for period in config.periods:
        group = {}
        for s in config.selectors:
            mission = mission_config(config, s, period, None, observation)
            group[s] = dataclasses.replace(mission, spatial=spatial_for(mission.spatial, bandwidth))
        groups.append(group)
    camera = unit_camera(config, topic_map, seed)() if observation not in ("oracle", "seen") else None
    results = run_mission_groups(topic_map.z, world.interest, groups, trial_seed=seed, camera=camera)
    rates = {(p, s): results[i][s].reward_rate for i, p in enumerate(config.periods) for s in config.selectors}
    return observation, map_index, bandwidth, rates


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--maps", type=map_range, default=map_range("0-7"), help="map indices, e.g. 0-7 or 8-23")
    p.add_argument("--bandwidths", default="2,4", help="comma list of kernel bandwidths in cells")
    p.add_argument(
        "--variants",
        type=comma_list(variant),
        default=None,
        help="comma list of kernel:H / nearest:R (over --bandwidths)",
    )
    p.add_argument("--observation", default="seen", choices=("seen", "learned"), help="the mode set against the oracle")
    p.add_argument("--periods", default="5,20", help="comma list of labelling periods (steps)")
    p.add_argument("--selectors", default="uniform,regret", help="comma list of query selectors")
    p.add_argument("--workers", type=int, default=1, help="worker processes")
    p.add_argument("--regime", choices=tuple(REGIMES), default="calibrated", help="world regime of the maps")
    p.add_argument("--seed", type=int, default=0, help="study seed (another seed: other worlds)")
    p.add_argument(
        "--perception",
        choices=MODELS,
        default="kmeans",
        help="the learned mode's perception (default kmeans: docs/exploration.md's tables were made with it)",
    )
    p.add_argument(
        "--vehicle-reward",
        action="store_true",
        help=f"every mode fits its reward model with the vehicle's one-class rule "
        f"({vehicle_reward()['reward_one_class']}), and the learned mode with the vehicle's C "
        f"({vehicle_reward()['reward_C']:g})",
    )
    a = p.parse_args(argv)
    periods = tuple(float(x) for x in a.periods.split(","))
    selectors = tuple(a.selectors.split(","))
    bandwidths = list(a.variants or [("kernel", float(b)) for b in a.bandwidths.split(",")])
    reward = vehicle_reward() if a.vehicle_reward else {}  # the oracle keeps the paper's C, takes the vehicle's rule
    oracle = study(a.maps, periods, selectors, "oracle", a.regime, a.seed, **reward)
    mode = study(a.maps, periods, selectors, a.observation, a.regime, a.seed, a.perception, **reward)
    jobs = [(oracle, m, None) for m in a.maps] + [(mode, m, b) for b in bandwidths for m in a.maps]
    rates: dict[tuple, dict] = {}
    with ProcessPoolExecutor(a.workers) as pool:
        for observation, m, b, r in pool.map(rollouts, jobs):
            rates[(observation, m, b)] = r
            print(f"  done {observation} map {m} bandwidth {b}", file=sys.stderr, flush=True)
    print(f"maps {a.maps} of seed {a.seed}, 1 trial; {a.regime} regime; underwater camera; {a.observation} / oracle")
    print("| period | selector | oracle reward/step | " + " | ".join(f"{v} {b:g}" for v, b in bandwidths) + " |")
    print("|---:|---|---:|" + "---:|" * len(bandwidths))
    for period in periods:
        for s in selectors:
            o = np.mean([rates[("oracle", m, None)][(period, s)] for m in a.maps])
            ratios = [np.mean([rates[(a.observation, m, b)][(period, s)] for m in a.maps]) / o for b in bandwidths]
            print(f"| {period:g} | {s} | {o:.3f} | " + " | ".join(f"{x:.3f}" for x in ratios) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
