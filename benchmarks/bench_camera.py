"""Milliseconds per camera tile, median and p99, for each preset at 32 and 64 px, in one run.

    .venv/bin/python benchmarks/bench_camera.py [--n 400]

The "legacy" row is ``Camera(topic_map)`` with no config (the procedural fast path every
old caller gets); the preset rows render with a changing pose (heading, speed), as the
simulator's camera node does, so they include rotation, blur, lighting, noise and JPEG.
Texture canvases are built before timing (once per camera; see the "build" column).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from corobot.sim.world.camera import PRESETS, Camera  # noqa: E402
from corobot.sim.world.maps import voronoi_topic_map  # noqa: E402


def bench(cam: Camera, n: int, pose: bool) -> np.ndarray:
    nx, ny = cam.topic_map.shape
    cam.render(0, 0)
    times = np.empty(n)
    for i in range(n):
        kw = {"heading_rad": 0.37 * i, "speed_mps": 1.0} if pose else {}
        t0 = time.perf_counter()
        cam.render(i % nx, (7 * i) % ny, **kw)
        times[i] = time.perf_counter() - t0
    return times * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=400, help="tiles per row")
    args = parser.parse_args()
    tmap = voronoi_topic_map(0, size=(40, 40), n_topics=8, n_regions=12)
    print(f"{'camera':<12} {'px':>4} {'build ms':>9} {'median ms':>10} {'p99 ms':>8}")
    for px in (32, 64):
        rows = [("legacy", None, False)] + [(name, cfg, True) for name, cfg in PRESETS.items()]
        for name, cfg, pose in rows:
            t0 = time.perf_counter()
            cam = Camera(tmap, seed=1, tile_px=px, config=cfg)
            build = (time.perf_counter() - t0) * 1e3
            t = bench(cam, args.n, pose)
            print(f"{name:<12} {px:>4} {build:>9.1f} {np.median(t):>10.3f} {np.percentile(t, 99):>8.3f}")


if __name__ == "__main__":
    main()
