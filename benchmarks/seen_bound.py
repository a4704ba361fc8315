"""How much of the oracle's reward a vehicle that knows the topics only where it has been could keep
with a perfect spatial model: an upper bound on what improving :mod:`vehicle.spatial` can buy.

The study's ``seen`` mode gets the true topics at the visited cells and predicts the rest with the
kernel-smoothed spatial model; its loss against the clairvoyant oracle is the part of the learned
vehicle's loss that is not perception (issue 16). This benchmark adds a yardstick beside it,
``segment``: on first seeing a cell the vehicle is handed the true topics of *the whole patch* that
cell lies in (the connected cells of the same dominant topic), as a spatial model that knew every
region's boundary exactly would predict them. Nothing else changes: the same planner, selectors,
reward model, labels and trial seeds as ``corobot experiment`` (rollouts run by
:func:`sim.study.rollout.run_mission_groups`). What ``segment`` still loses to the oracle is the
price of not knowing where the patches one has not yet touched lie: no spatial model can recover it,
only a prior survey or a different search. ``seen-nearest`` is ``seen`` with the nearest-observation
predictor (``SpatialConfig(predictor="nearest")``), for where a real spatial model stands between them.

    python benchmarks/seen_bound.py [--maps 0-15] [--periods 5,20] [--selectors uniform,regret] [--seed 0]
        [--reward-one-class constant|penalised]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
from skimage.measure import label

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from explore_weight import map_range  # noqa: E402  (benchmarks/, this script's folder)

import corobot.sim.study.rollout as rollout  # noqa: E402
from corobot.shared.cli_support import comma_list  # noqa: E402
from corobot.sim.study.experiment import StudyConfig, build_world, mission_config, trial_seed  # noqa: E402
from corobot.vehicle.observation import SeenObservationModel  # noqa: E402
from corobot.vehicle.reward import RewardModel  # noqa: E402

MODES = ("oracle", "seen", "seen-nearest", "segment")  # seen-nearest: SpatialConfig(predictor="nearest")


class SegmentSeenObservationModel(SeenObservationModel):
    """``seen``, but a first visit reveals the true z of every cell of the visited cell's patch."""

    def __init__(self, topic_z: np.ndarray, spatial) -> None:
        super().__init__(topic_z, spatial)
        patches = label(np.asarray(topic_z).argmax(-1), connectivity=1, background=-1)
        self._patch = patches.reshape(-1)

    def observe(self, cell: tuple[int, int], image: np.ndarray | None) -> np.ndarray:
        flat = cell[0] * self.shape[1] + cell[1]
        if not self.spatial.observed[flat]:
            new = np.flatnonzero((self._patch == self._patch[flat]) & ~self.spatial.observed)
            self.spatial.add_many(new, self._truth[new])
            self.spatial.rebuild()
            self._flat = self.spatial.update()
            self._changed = None  # every cell may have moved
            self.version += 1
        return self._flat[flat]


_study_observation_model = rollout.observation_model
_segment = {"on": False}  # the ``seen`` missions get the segment model while this is on


def _observation_model(config, topic_z, *, seed):
    if _segment["on"] and config.observation == "seen":
        return SegmentSeenObservationModel(topic_z, config.spatial)
    return _study_observation_model(config, topic_z, seed=seed)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--maps", type=map_range, default=map_range("0-15"), help="map indices, e.g. 0-15 (one trial each)")
    p.add_argument("--periods", type=comma_list(float), default=(5.0, 20.0), help="labelling periods in steps")
    p.add_argument("--selectors", type=comma_list(), default=("uniform", "regret"), help="query selectors")
    p.add_argument("--seed", type=int, default=0, help="study seed (another seed: other worlds)")
    p.add_argument(
        "--reward-one-class",
        choices=RewardModel.ONE_CLASS,
        default=StudyConfig().reward_one_class,
        help="the reward model while every label is of one class, in every mode (the vehicle's: penalised)",
    )
    a = p.parse_args(argv)
    config = StudyConfig(
        experiments=("voronoi",), n_maps=max(a.maps) + 1, n_trials=1, periods=tuple(a.periods),
        selectors=tuple(a.selectors), interest="khot:1", n_regions=100, smoothing_cells=1.0,
        observations=("oracle", "seen"), camera="underwater", seed=a.seed, reward_one_class=a.reward_one_class,
        spatial_predictor="kernel",  # "seen" is the kernel's; "seen-nearest" swaps in the nearest predictor
    )  # fmt: skip
    config.validate()
    rollout.observation_model = _observation_model  # the yardstick mode, for this process only
    rates: dict[tuple, list[float]] = {}
    for m in a.maps:
        topic_map, world = build_world(config, "voronoi", m)
        for mode in MODES:
            study_mode = "oracle" if mode == "oracle" else "seen"
            groups = [
                {s: mission_config(config, s, period, None, study_mode) for s in a.selectors} for period in a.periods
            ]
            if mode == "seen-nearest":
                nearest = dataclasses.replace(config.spatial_config(), predictor="nearest")
                groups = [{s: dataclasses.replace(c, spatial=nearest) for s, c in g.items()} for g in groups]
            _segment["on"] = mode == "segment"
            results = rollout.run_mission_groups(
                topic_map.z, world.interest, groups, trial_seed=trial_seed(config, "voronoi", m, 0)
            )
            for period, by_selector in zip(a.periods, results):
                for s, r in by_selector.items():
                    rates.setdefault((mode, period, s), []).append(r.reward_rate)
        print(f"  map {m} done", file=sys.stderr)
    print(
        f"calibrated regime (khot:1, 100 regions, mixing 1), seed {a.seed}, maps {a.maps[0]}-{a.maps[-1]} "
        f"({len(a.maps)}), 1 trial, one-class rule {a.reward_one_class}; "
        "reward per step, and its ratio to the oracle's (mean over maps, then ratio)"
    )
    print("| period | selector | oracle | " + " | ".join(f"{m} | x oracle" for m in MODES[1:]) + " |")
    print("|---:|---|---:|" + "---:|---:|" * (len(MODES) - 1))
    for period in a.periods:
        for s in a.selectors:
            o, *rest = (float(np.mean(rates[(mode, period, s)])) for mode in MODES)
            print(f"| {period:g} | {s} | {o:.3f} | " + " | ".join(f"{r:.3f} | {r / o:.2f}" for r in rest) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
