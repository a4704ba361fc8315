"""Topic recovery of the two perception models side by side, per camera, on fixed paths (no planner).

On M Voronoi maps of a world regime (default the calibrated one: 100 regions, smoothing 1 cell), a
lawnmower path of 300 steps (lanes 5 cells apart, a different start per map) is flown and each
camera's tiles are fed to a learned observation model with ``--models`` (kmeans: the published
studies' until the words model became the default; words: the visual-word topic model). Printed per
camera and model: the AMI between the learned and the true dominant topic over the visited cells (what
``corobot experiment`` reports as ``ami_visited``), the topics in use, and the CPU ms per image. The
path is the same for every model and camera, so the figures differ only by perception. Nothing here
feeds a setting back: it is a yardstick.

Run: python benchmarks/bench_words.py [--maps 4] [--cameras procedural,underwater] [--models kmeans,words]
     [--set vocab_size=16 --set neighbour_weight=0.5 ...] (PerceptionConfig fields of the words model)
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from sklearn.metrics import adjusted_mutual_info_score as ami
from threadpoolctl import threadpool_limits

from corobot.sim.world.camera import Camera
from corobot.sim.world.camera_config import camera_config, preset
from corobot.sim.world.maps import voronoi_topic_map
from corobot.vehicle.lawnmower import lawnmower_paths
from corobot.vehicle.observation import LearnedObservationModel
from corobot.vehicle.perception import PerceptionConfig


def one(seed: int, camera_name: str, altitude: float | None, config: PerceptionConfig, args) -> dict:
    topic_map = voronoi_topic_map(
        seed, size=(100, 100), n_topics=8, n_regions=args.regions, smoothing_cells=args.smoothing
    )
    path = lawnmower_paths((100, 100), args.steps, 5)[seed % 8][: args.steps]
    cam_cfg = camera_config(preset(camera_name), camera=None, water=None, altitude_m=altitude)
    camera = Camera(topic_map, seed=seed, config=cam_cfg)
    model = LearnedObservationModel((100, 100), dataclasses.replace(config, seed=seed))
    tiles = [camera.render(int(ix), int(iy)) for ix, iy in path]
    t0 = time.process_time()
    for (ix, iy), tile in zip(path, tiles):
        model.observe((int(ix), int(iy)), tile)
    cpu = time.process_time() - t0
    cells = np.unique(path[:, 0] * 100 + path[:, 1])
    true = topic_map.z.reshape(-1, 8).argmax(1)[cells]
    learned = model.predict_map()[cells].argmax(1)
    return {"ami": ami(true, learned), "topics": len(np.unique(learned)), "ms": 1000 * cpu / len(path)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--maps", type=int, default=4, help="Voronoi maps (seeds 0..N-1)")
    p.add_argument(
        "--cameras",
        default="procedural,underwater",
        help="camera presets, comma-separated; 'NAME@ALT' sets the altitude in metres",
    )
    p.add_argument("--models", default="kmeans,words", help="perception models, comma-separated")
    p.add_argument("--regions", type=int, default=100, help="Voronoi regions per map (calibrated: 100)")
    p.add_argument("--smoothing", type=float, default=1.0, help="smoothing cells (calibrated: 1)")
    p.add_argument("--steps", type=int, default=300, help="path length")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a PerceptionConfig field for the words model (repeatable)",
    )
    args = p.parse_args()
    threadpool_limits(1)
    overrides = {}
    for item in args.set:
        name, value = item.split("=", 1)
        kind = type(getattr(PerceptionConfig(), name))
        overrides[name] = kind(value)
    for cam in args.cameras.split(","):
        name, _, alt = cam.partition("@")
        for model in args.models.split(","):
            config = PerceptionConfig(model=model, **(overrides if model == "words" else {}))
            rows = [one(s, name, float(alt) if alt else None, config, args) for s in range(args.maps)]
            a = np.array([r["ami"] for r in rows])
            print(
                f"{cam:16s} {model:7s} AMI visited {a.mean():.3f} +- {a.std(ddof=1) / np.sqrt(len(a)):.3f} "
                f"(maps {' '.join(f'{x:.2f}' for x in a)})  topics {np.mean([r['topics'] for r in rows]):.1f}  "
                f"{np.mean([r['ms'] for r in rows]):.1f} ms/image",
                flush=True,
            )


if __name__ == "__main__":
    main()
