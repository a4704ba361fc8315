"""The camera gallery in docs/camera.md: the same cells under each camera setting.

    .venv/bin/python benchmarks/camera_gallery.py [--out docs/img/camera_gallery.png]

Columns: four pure topics and two mixed cells (60/40 and 50/50) of one small map,
camera seed 0, 64 px tiles. Rows: the legacy procedural camera; photo textures in
clear water, evenly lit; the underwater preset (Jerlov 1C, vehicle lamps, cos^4
vignetting, backscatter, noise, JPEG 85) at 2, 4 and 8 m; the same at 3 m in
Jerlov II (clear ocean) and 5C (turbid coast); and at 3 m moving at 1.5 m/s
with a 50 ms exposure (blur up the image, the direction of travel).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from corobot.sim.world.camera import PRESETS, Camera  # noqa: E402
from corobot.sim.world.maps import TopicMap  # noqa: E402

D, PX = 8, 64
CELLS = [(0, 0), (1, 0), (2, 0), (3, 0), (4, 1), (5, 1)]
UW = PRESETS["underwater"]
ROWS = [
    ("procedural (legacy)", PRESETS["procedural"], {}),
    ("photo, clear water", PRESETS["photo"], {}),
    ("underwater 1C, 2 m", UW, {"altitude_m": 2.0}),
    ("underwater 1C, 4 m", UW, {"altitude_m": 4.0}),
    ("underwater 1C, 8 m", UW, {"altitude_m": 8.0}),
    ("Jerlov II (ocean), 3 m", dataclasses.replace(UW, water="II"), {}),
    ("Jerlov 5C (coastal), 3 m", dataclasses.replace(UW, water="5C"), {}),
    ("1C, 3 m, 1.5 m/s, 50 ms", dataclasses.replace(UW, exposure_s=0.05), {"speed_mps": 1.5}),
]


def gallery_map() -> TopicMap:
    z = np.full((D, 2, D), 1.0 / D)
    for k in range(4):
        z[k, 0] = np.eye(D)[k]
    z[4, 1] = 0
    z[4, 1, [0, 1]] = [0.6, 0.4]
    z[5, 1] = 0
    z[5, 1, [2, 3]] = [0.5, 0.5]
    return TopicMap(z, name="gallery")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs/img/camera_gallery.png")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tmap = gallery_map()
    fig, axes = plt.subplots(len(ROWS), len(CELLS), figsize=(1.45 * len(CELLS) + 1.6, 1.45 * len(ROWS)))
    for r, (label, config, pose) in enumerate(ROWS):
        cam = Camera(tmap, seed=0, tile_px=PX, config=config)
        for c, cell in enumerate(CELLS):
            ax = axes[r, c]
            ax.imshow(cam.render(*cell, **pose), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                z = tmap.z[cell]
                ax.set_title(" / ".join(f"{int(round(100 * w))}% t{k}" for k, w in enumerate(z) if w > 0), fontsize=7)
        axes[r, 0].set_ylabel(label, fontsize=7, rotation=0, ha="right", va="center")
    fig.suptitle(
        "corobot camera: the same cells under each setting (seed 0, 64 px; benchmarks/camera_gallery.py)", fontsize=8
    )
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
