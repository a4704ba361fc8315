"""What limits topic recovery: features, topic model or spatial model, per camera, side by side.

On the oracle's paths over N Voronoi maps (so every camera sees the same cells),
the learned observation model reads each camera's tiles online; then:

* ``AMI online``: learned vs true dominant topic over the visited cells (what the study reports);
* ``AMI offline``: k-means (scikit-learn, 2 inits) on the same descriptors, all at once -- if it
  matches the online figure, online learning is not the limit;
* ``AMI pure`` and ``pure share``: the same over cells with one topic above 80% only, and how many
  such cells there are -- what mixed cells cost;
* ``supervised acc``: logistic regression on each near-pure image's mean descriptor, 3-fold CV --
  whether the descriptors can tell the textures apart at all (if high, the unsupervised topic
  model is the limit, not the features).

The spatial model does not enter these figures: at a visited cell it reproduces the observation.

Run: python benchmarks/bench_perception.py [--maps N] [--cameras procedural,underwater]
"""

from __future__ import annotations

import argparse

import numpy as np
from sklearn.cluster import KMeans
from sklearn.linear_model import LogisticRegression
from sklearn.metrics import adjusted_mutual_info_score as ami
from sklearn.model_selection import cross_val_score
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from corobot.sim.study.rollout import MissionConfig, run_mission
from corobot.sim.world.camera import Camera
from corobot.sim.world.camera_config import preset
from corobot.sim.world.maps import make_world, voronoi_topic_map
from corobot.vehicle.observation import LearnedObservationModel
from corobot.vehicle.perception import PerceptionConfig


def one_map(seed: int, camera_name: str) -> dict[str, float]:
    topic_map = voronoi_topic_map(seed, size=(100, 100), n_topics=8)
    world = make_world(topic_map, seed=seed)
    path = run_mission(topic_map.z, world.interest, MissionConfig(labelling_period_steps=10), trial_seed=seed).path
    camera = Camera(topic_map, seed=seed, config=preset(camera_name))
    model = LearnedObservationModel((100, 100), PerceptionConfig(seed=seed, model="kmeans"))  # docs/perception.md's
    for ix, iy in path:
        model.observe((int(ix), int(iy)), camera.render(int(ix), int(iy)))
    cells = sorted({(int(ix), int(iy)) for ix, iy in path})
    flat = [ix * 100 + iy for ix, iy in cells]
    true = np.array([topic_map.z[c].argmax() for c in cells])
    learned = model.predict_map()[flat].argmax(1)
    pure = np.array([topic_map.z[c].max() > 0.8 for c in cells])
    # offline: the model's remembered descriptors (one per image, path order) clustered at once
    features = np.stack(list(model.perception._features))
    k = model.n_topics
    labels = KMeans(k, n_init=2, random_state=0).fit_predict(features.reshape(-1, features.shape[-1]))
    z_offline = np.array([np.bincount(row, minlength=k) for row in labels.reshape(len(features), -1)])
    image_true = np.array([topic_map.z[int(ix), int(iy)].argmax() for ix, iy in path])
    image_pure = np.array([topic_map.z[int(ix), int(iy)].max() > 0.8 for ix, iy in path])
    means = features.mean(1)
    supervised = np.nan
    if len(set(image_true[image_pure])) > 1 and np.bincount(image_true[image_pure]).max() >= 3:
        supervised = cross_val_score(
            LogisticRegression(max_iter=2000, C=10), means[image_pure], image_true[image_pure], cv=3
        ).mean()
    return {
        "AMI online": ami(true, learned),
        "AMI offline": ami(image_true, z_offline.argmax(1)),
        "AMI pure": ami(true[pure], learned[pure]),
        "pure share": pure.mean(),
        "supervised acc": supervised,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--maps", type=int, default=6, help="Voronoi maps (seeds 0..N-1)")
    p.add_argument("--cameras", default="procedural,photo,underwater", help="camera presets, comma-separated")
    args = p.parse_args()
    threadpool_limits(1)
    cameras = args.cameras.split(",")
    rows = {}
    for name in cameras:
        per_map = [one_map(seed, name) for seed in tqdm(range(args.maps), desc=name, unit="map")]
        rows[name] = {key: np.nanmean([m[key] for m in per_map]) for key in per_map[0]}
    keys = list(next(iter(rows.values())))
    print(f"\ntopic recovery on the oracle's paths, {args.maps} Voronoi maps, 300 steps (means over maps)")
    print(f"{'camera':12s} | " + " | ".join(f"{k:>14s}" for k in keys))
    for name, row in rows.items():
        print(f"{name:12s} | " + " | ".join(f"{row[k]:14.3f}" for k in keys))


if __name__ == "__main__":
    main()
