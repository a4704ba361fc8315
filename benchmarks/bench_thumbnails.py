"""Can the operator judge what the link carries? Accuracy of the image judge per thumbnail, per camera.

    .venv/bin/python benchmarks/bench_thumbnails.py [--n 200] [--world voronoi:1] [--px 128] [--workers 2]

For each camera preset, ``--n`` cells of the world are drawn (seeded) and imaged at
``--px`` pixels from a random heading; the image judge (topside/judge.py, fitted on
full-resolution example images of each texture, sim/world/examples.py; never the
truth map) labels, per image:

* ``full``      the camera image itself (the judge's ceiling);
* ``legacy``    today's 300 B thumbnail (vehicle.thumbnail.fit_thumbnail, JPEG);
* ``best``      the new thumbnail at the same budget (fit_best_thumbnail);
* ``+refine``   ``best`` plus one refinement layer of at most ``--refine-bytes`` (fit_refinement).

A second table gives each thumbnail's agreement with the judge's verdict on the full
image: the label noise the link alone causes (the interest map is itself a Bernoulli
draw from the topic mix, so even the full image cannot reach 100 % against it).

Accuracy is agreement with the world's interest map (what the oracle operator would
answer), with a 95 % Wilson interval; "paired" counts images the later thumbnail
gets right and the earlier wrong, and the reverse. Prints a Markdown table (the one
in docs/results.md) and the mean bytes of each.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from corobot.shared.imagelayers import compose, decode_image  # noqa: E402
from corobot.sim.world.camera import PRESETS, Camera  # noqa: E402
from corobot.sim.world.examples import texture_examples  # noqa: E402
from corobot.sim.world.world_file import resolve_world  # noqa: E402
from corobot.topside.judge import TextureJudge  # noqa: E402
from corobot.vehicle.thumbnail import fit_best_thumbnail, fit_refinement, fit_thumbnail  # noqa: E402

KINDS = ("full", "legacy", "best", "+refine")


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return c - h, c + h


def run_camera(args: tuple) -> dict:
    preset, world, n, px, budget, refine_bytes, seed, prior = args
    wf = resolve_world(world, cell_size_m=2.0)
    if prior:  # the same topic map, another taste (the interest uniforms stay: the world seed is the same)
        import dataclasses

        from corobot.sim.world.maps import make_world

        world_seed = int(world.split(":")[1].split(",")[0]) if world.startswith("voronoi:") else 0
        wf = dataclasses.replace(wf, world=make_world(wf.topic_map, world_seed, prior=prior))
    config = PRESETS[preset]
    images, topics = texture_examples(
        wf.topic_map.n_topics, camera_seed=wf.camera_seed, camera_config=config, tile_px=px, n_per_topic=12, seed=seed
    )
    judge = TextureJudge(images, topics, wf.world.profile)
    cam = Camera(wf.topic_map, seed=wf.camera_seed, tile_px=px, config=config)
    rng = np.random.default_rng([seed, 11])
    nx, ny = wf.topic_map.shape
    right = {k: [] for k in KINDS}
    agree = {k: [] for k in KINDS}
    nbytes = {k: [] for k in KINDS[1:]}
    for _ in range(n):
        ix, iy = int(rng.integers(nx)), int(rng.integers(ny))
        img = cam.render(ix, iy, heading_rad=float(rng.uniform(-math.pi, math.pi)))
        truth = bool(wf.world.interest[ix, iy])
        legacy = fit_thumbnail(img, max_bytes=budget)
        best = fit_best_thumbnail(img, max_bytes=budget)
        layer = fit_refinement(img, [best.data], max_bytes=refine_bytes)
        pictures = {
            "full": img,
            "legacy": decode_image(legacy.data),
            "best": decode_image(best.data),
            "+refine": compose(best.data, [layer.data]),
        }
        verdicts = {k: judge.judge(pic) for k, pic in pictures.items()}
        for k, v in verdicts.items():
            right[k].append(v == truth)
            agree[k].append(v == verdicts["full"])
        nbytes["legacy"].append(len(legacy.data))
        nbytes["best"].append(len(best.data))
        nbytes["+refine"].append(len(best.data) + len(layer.data))
    return {
        "preset": preset,
        "right": {k: np.asarray(v) for k, v in right.items()},
        "agree": {k: float(np.mean(v)) for k, v in agree.items()},
        "bytes": {k: float(np.mean(v)) for k, v in nbytes.items()},
        "interesting": float(wf.world.interest.mean()),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=200, help="images per camera (default 200)")
    p.add_argument("--world", default="voronoi:1", help="world spec (default voronoi:1, the rehearsal's)")
    p.add_argument(
        "--px", type=int, default=128, help="camera image side in pixels (default 128, the rehearsal camera's)"
    )
    p.add_argument("--budget", type=int, default=300, help="thumbnail bytes (default 300, the vehicle's)")
    p.add_argument("--refine-bytes", type=int, default=1000, help="bytes of the one refinement (default 1000)")
    p.add_argument("--cameras", default="procedural,photo,underwater", help="camera presets, comma-separated")
    p.add_argument("--workers", type=int, default=2, help="processes, one camera each (default 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--prior",
        default=None,
        metavar="SPEC",
        help="redraw the world's interest profile from this prior (e.g. khot:3: three topics "
        "interesting, the rest not, so a pure cell's truth is its texture's); default: the world's",
    )
    args = p.parse_args(argv)
    t0 = time.process_time(), time.time()
    jobs = [
        (c, args.world, args.n, args.px, args.budget, args.refine_bytes, args.seed, args.prior)
        for c in args.cameras.split(",")
    ]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(run_camera, jobs))
    print(
        f"Image judge accuracy (agreement with the interest map), {args.n} images per camera, world "
        f"{args.world}, {args.px} px camera, thumbnail budget {args.budget} B, one refinement <= "
        f"{args.refine_bytes} B, seed {args.seed}, interest prior {args.prior or 'of the world file'}\n"
    )
    print(
        "| camera | full image | legacy JPEG | best | best + refinement | best vs legacy (+/-) "
        "| refined vs best (+/-) | mean bytes legacy / best / refined |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        cells = []
        for k in KINDS:
            v = r["right"][k]
            lo, hi = wilson(int(v.sum()), len(v))
            cells.append(f"{v.mean():.3f} [{lo:.2f}, {hi:.2f}]")
        R = r["right"]
        gain1 = f"+{int((R['best'] & ~R['legacy']).sum())} / -{int((~R['best'] & R['legacy']).sum())}"
        gain2 = f"+{int((R['+refine'] & ~R['best']).sum())} / -{int((~R['+refine'] & R['best']).sum())}"
        b = r["bytes"]
        print(
            f"| {r['preset']} | " + " | ".join(cells) + f" | {gain1} | {gain2} | "
            f"{b['legacy']:.0f} / {b['best']:.0f} / {b['+refine']:.0f} |"
        )
    print("\nAgreement with the judge's own verdict on the full image (what the link alone changes):\n")
    print("| camera | legacy JPEG | best | best + refinement |")
    print("|---|---|---|---|")
    for r in results:
        a = r["agree"]
        print(f"| {r['preset']} | {a['legacy']:.3f} | {a['best']:.3f} | {a['+refine']:.3f} |")
    print(f"\n(wall {time.time() - t0[1]:.0f} s, this process's CPU {time.process_time() - t0[0]:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
