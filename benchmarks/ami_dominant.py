"""Where the learned topics miss: AMI over the visited cells, split by how mixed each cell's true topics are.

The study's ``ami_visited`` compares the learned dominant topic with the true dominant topic at every
visited cell. Where two regions meet (the Voronoi maps' ``--smoothing-cells`` mixing) a cell's true
topics are a mixture, its tile shows both textures, and its "true dominant topic" can be a 0.55 / 0.45
coin toss. This runs learned missions on a study's worlds (its ``study.json``: the same maps, trial
seeds, camera and perception) and prints, per map, the AMI over all visited cells, the share of them
whose true dominant topic holds more than ``--dominant`` of the cell, and the AMI over those alone; then
homogeneity (low: learned topics that merge true ones) and completeness (low: true topics split).

Run: python benchmarks/ami_dominant.py docs/results-learned-calibrated-nearest-words-study.json --maps 10
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from corobot.shared.cli_support import positive_int
from corobot.sim.study.experiment import StudyConfig, build_world, mission_config, trial_seed
from corobot.sim.study.rollout import MissionRun


def study_config(path: Path) -> StudyConfig:
    saved = json.loads(path.read_text())
    fields = StudyConfig.__dataclass_fields__
    return StudyConfig(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in saved.items() if k in fields})


def visited_topics(study: StudyConfig, map_index: int, trial: int, selector: str, period: float):
    """(true topic shares (n, K), learned dominant topic (n,)) at one learned mission's visited cells."""
    topic_map, world = build_world(study, "voronoi", map_index)
    config = mission_config(study, selector, period, observation="learned")
    run = MissionRun(topic_map.z, world.interest, config, trial_seed=trial_seed(study, "voronoi", map_index, trial))
    while not run.done:
        run.end_step(*run.begin_step())
    visited = np.zeros(world.interest.shape, dtype=bool)
    visited[run.path[:, 0], run.path[:, 1]] = True
    true = topic_map.z.reshape(-1, topic_map.z.shape[-1])[visited.reshape(-1)]
    learned = run.executive.observation_model.predict_map()[visited.reshape(-1)].argmax(1)
    return true, learned


def main() -> None:
    from scipy.stats import t
    from sklearn.metrics import adjusted_mutual_info_score, completeness_score, homogeneity_score

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("study", type=Path, help="a study's study.json (its worlds, camera and perception)")
    p.add_argument("--maps", type=positive_int, default=10, help="maps 0..N-1 (default 10)")
    p.add_argument("--trial", type=int, default=0, help="trial index (default 0)")
    p.add_argument("--selector", default="regret", help="query selector (default regret)")
    p.add_argument("--period", type=float, default=10.0, help="labelling period in steps (default 10)")
    p.add_argument(
        "--dominant",
        type=float,
        default=0.9,
        help="a cell is unmixed when its true dominant topic holds more than this share (default 0.9)",
    )
    args = p.parse_args()
    threadpool_limits(1)
    study = study_config(args.study)
    print(
        f"{args.study}: learned mode, {args.selector}, period {args.period:g}, trial {args.trial}; "
        f"unmixed = true dominant topic > {args.dominant:g} of the cell"
    )
    print("| map | visited | unmixed | AMI visited | AMI unmixed | AMI mixed | homogeneity | completeness |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    rows = []
    for m in tqdm(range(args.maps), unit="map", leave=False):
        true, learned = visited_topics(study, m, args.trial, args.selector, args.period)
        label = true.argmax(1)
        pure = true.max(1) > args.dominant
        ami = lambda rows_: (
            float(adjusted_mutual_info_score(label[rows_], learned[rows_])) if rows_.sum() > 1 else np.nan
        )
        row = (
            ami(np.ones_like(pure)),
            pure.mean(),
            ami(pure),
            ami(~pure),
            homogeneity_score(label, learned),
            completeness_score(label, learned),
        )
        rows.append(row)
        cells = " | ".join(f"{v:.2f}" for v in (row[0], *row[2:]))
        tqdm.write(f"| {m} | {len(label)} | {row[1]:.0%} | {cells} |")
    a = np.array(rows)
    mean = np.nanmean(a, 0)
    n = np.isfinite(a).sum(0)
    half = t.ppf(0.975, n - 1) * np.nanstd(a, 0, ddof=1) / np.sqrt(n)
    names = ("AMI visited", "unmixed share", "AMI unmixed", "AMI mixed", "homogeneity", "completeness")
    print("\nmean ± 95% CI over maps: " + "; ".join(f"{n} {m_:.2f} ± {h:.2f}" for n, m_, h in zip(names, mean, half)))


if __name__ == "__main__":
    main()
