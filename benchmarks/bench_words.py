"""Topic recovery of the two perception models side by side, per camera, on fixed paths (no planner).

On M Voronoi maps of a world regime (default the calibrated one: 100 regions, smoothing 1 cell), a
lawnmower path of 300 steps (lanes 5 cells apart, a different start per map) is flown and each
camera's tiles are fed to a learned observation model with ``--models`` (kmeans: the published
studies' until the words model became the default; words: the visual-word topic model). Printed per
camera and model: the AMI between the learned and the true dominant topic over the visited cells (what
``corobot experiment`` reports as ``ami_visited``), the topics in use, the mean |z|^2 of the learned and
of the true topic vectors there (the reward model's feature scale), and the CPU ms per image. The
path is the same for every model and camera, so the figures differ only by perception. Nothing here
feeds a setting back: it is a yardstick.

Two more yardsticks say where the AMI is lost:

* ``readout``: the AMI after a linear map from the learned mixtures to the true ones, fitted by least
  squares on the truth of the same cells. It is not a perception (it reads the answer); it measures how
  much the learned mixtures *hold* once topics split in two or merged are put back together, so the gap
  between ``AMI`` and ``readout`` is what the labelling of topics costs, and the rest is information lost.
* ``descriptors``: what the words model's own patch descriptors hold, with the truth as teacher. Every
  tile of the path is described under the final flat field (as perception describes it), a multinomial
  logistic regression (scikit-learn) is fitted from a patch's word features to its pixels' majority
  topic on half of the map (alternate 25-cell blocks) and calls the other half's patches, and the
  image's topic is the one most of its patches are called: the AMI a perception reaches that tells
  topics apart linearly in these features, on cells it was not fitted on. Below the ideal observer it
  says the descriptors lose what the camera shows; near the words model it says the topic model loses
  little beyond them.
  ``--extra NAME,...`` appends candidate per-patch features to the word features and prints the same
  yardstick with each (``descriptors+NAME``): ``lbp2`` (uniform LBP, 8 neighbours at radius 2), ``lbp16``
  (16 neighbours at radius 2), ``hog`` (a 6-bin histogram of L* gradient orientations weighted by
  magnitude), ``context`` (mean L*a*b* and spread of L* over the 16 px around the patch), ``coarse``
  (the mean gradient of L* blurred by 1.5 px); ``a+b`` takes both. scikit-image computes them: they are
  candidates to judge before any is built into perception, not perception. ``--pool R`` calls each image
  by the patch votes of every image of the path within R cells (a spatial pooling, as the words model's
  neighbourhood prior pools counts).
* ``ideal patch observer`` (once per map set; it does not depend on the camera's optics): an observer
  that knows which topic every pixel shows, sees the canonical image's patches as perception does and
  calls each patch by its majority topic; the image's dominant topic is the topic most patches show. It
  is the AMI a perception that classified every patch without error would reach on this patch grid.

Run: python benchmarks/bench_words.py [--maps 4] [--cameras procedural,underwater,underwater:procedural@5]
     [--models kmeans,words] [--extra lbp2,hog,context,coarse,lbp2+hog] [--pool 1]
     [--set vocab_size=16 --set neighbour_weight=0.5 ...] (PerceptionConfig fields of the words model)
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from sklearn.metrics import adjusted_mutual_info_score as ami
from study_worlds import perception_overrides  # benchmarks/, this script's folder
from threadpoolctl import threadpool_limits

from corobot.shared.cli_support import comma_list
from corobot.shared.errors import ConfigError
from corobot.sim.world.camera import Camera
from corobot.sim.world.camera_config import camera_config, preset
from corobot.sim.world.maps import voronoi_topic_map
from corobot.vehicle.lawnmower import lawnmower_paths
from corobot.vehicle.observation import LearnedObservationModel
from corobot.vehicle.perception import PerceptionConfig, _windows, canonical, describe_stack
from corobot.vehicle.perception_numpy import resize
from corobot.vehicle.perception_words import word_features


def world(seed: int, args):
    """The map and the lawnmower path of map ``seed``."""
    topic_map = voronoi_topic_map(
        seed, size=(100, 100), n_topics=8, n_regions=args.regions, smoothing_cells=args.smoothing
    )
    return topic_map, lawnmower_paths((100, 100), args.steps, 5)[seed % 8][: args.steps]


def ideal_patch_observer(seed: int, args, config: PerceptionConfig = PerceptionConfig(model="words")) -> float:
    """AMI over the visited cells of an observer that calls every patch by its pixels' majority topic."""
    topic_map, path = world(seed, args)
    camera = Camera(topic_map, seed=seed)
    k = topic_map.z.shape[-1]
    patches = patch_truth(camera, [(int(ix), int(iy)) for ix, iy in path], config, k)
    called = {int(ix) * 100 + int(iy): np.bincount(p, minlength=k).argmax() for (ix, iy), p in zip(path, patches)}
    cells = np.array(sorted(called))
    return ami(topic_map.z.reshape(-1, k).argmax(1)[cells], [called[c] for c in cells])


def patch_truth(camera: Camera, cells, config: PerceptionConfig, k: int) -> np.ndarray:
    """(n_images, n_patches) each patch's majority topic by the camera's own pixel topics (heading 0, as the
    paths fly)."""
    return np.stack(
        [
            _windows(
                resize(np.eye(k)[camera.pixel_topics(ix, iy)], config.canonical_px), config.patch_px, config.stride_px
            ).argmax(1)
            for ix, iy in cells
        ]
    )


def extra_features(rgb: np.ndarray, config: PerceptionConfig, names: list[str]) -> np.ndarray:
    """(S, S, 3) a flat-field-corrected canonical image -> (n_patches, F) the candidate features ``names``."""
    from scipy.ndimage import gaussian_filter
    from skimage.color import rgb2lab
    from skimage.feature import local_binary_pattern

    p, s = config.patch_px, config.stride_px
    grey = np.rint(255 * rgb @ np.array([0.299, 0.587, 0.114])).astype(np.uint8)
    lab = rgb2lab(rgb)
    out = []
    for name in names:
        if name in ("lbp2", "lbp16"):
            n = 8 if name == "lbp2" else 16
            codes = local_binary_pattern(grey, n, 2, "uniform").astype(int)
            out.append(np.sqrt(_windows(np.eye(n + 2)[codes], p, s)))  # Hellinger, as the LBP word type
        elif name == "hog":
            gy, gx = np.gradient(lab[..., 0])
            angle = np.minimum((np.mod(np.arctan2(gy, gx), np.pi) / np.pi * 6).astype(int), 5)
            h = _windows(np.eye(6)[angle] * np.hypot(gx, gy)[..., None], p, s)
            out.append(h / (h.sum(1, keepdims=True) + 1e-9))
        elif name == "context":
            pad = np.pad(lab, ((4, 4), (4, 4), (0, 0)), mode="reflect")
            w = _windows(np.concatenate([pad, pad[..., :1] ** 2], -1), p + 8, s)
            out.append(np.column_stack([w[:, :3], np.sqrt(np.maximum(w[:, 3] - w[:, 0] ** 2, 0.0))]))
        else:  # coarse
            gy, gx = np.gradient(gaussian_filter(lab[..., 0], 1.5))
            out.append(_windows(np.hypot(gx, gy)[..., None], p, s))
    return np.concatenate(out, 1)


EXTRAS = ("lbp2", "lbp16", "hog", "context", "coarse")


def descriptor_readout(
    model, tiles, camera: Camera, path, true: np.ndarray, k: int, extras=(), pool: float = 0.0
) -> dict[str, float]:
    """AMI over the visited cells of a supervised linear patch classifier on perception's descriptors,
    fitted on alternate 25-cell blocks and judged on the others (see the module docstring): {"": the word
    features', "NAME": with the candidate features ``NAME`` appended, for each of ``extras``}. With ``pool``
    > 0 an image is called by the patch votes of every image of the path within ``pool`` cells."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    perception = model.perception
    config = perception.config
    stack = np.stack([canonical(t, config.canonical_px) for t in tiles])
    described = describe_stack(stack, config, perception.flat_field, np.ones(15))
    base = np.concatenate(word_features(described), -1)  # (n_images, n_patches, F)
    y = patch_truth(camera, [(int(ix), int(iy)) for ix, iy in path], config, k)
    fold = ((path[:, 0] // 25 + path[:, 1] // 25) % 2).astype(bool)
    _, first = np.unique(path[:, 0] * 100 + path[:, 1], return_index=True)  # the visited cells, in ``true``'s order
    out = {}
    for name in ("", *extras):
        x = base
        if name:
            more = [extra_features(perception.flat_field.correct(im), config, name.split("+")) for im in stack]
            x = np.concatenate([base, np.stack(more)], -1)
        votes = np.zeros((len(path), k))
        for test in (fold, ~fold):
            clf = make_pipeline(StandardScaler(), LogisticRegression(max_iter=3000))
            clf.fit(x[~test].reshape(-1, x.shape[-1]), y[~test].ravel())
            patches = clf.predict(x[test].reshape(-1, x.shape[-1])).reshape(int(test.sum()), -1)
            votes[test] = [np.bincount(r, minlength=k) for r in patches]
        if pool > 0:  # every image's votes pooled with those of the images taken within ``pool`` cells
            near = ((path[:, None, :] - path[None, :, :]) ** 2).sum(-1) <= pool**2
            votes = near.astype(float) @ votes
        out[name] = ami(true, votes.argmax(1)[first])
    return out


def extra_set(text: str) -> str:
    """'hog' or 'lbp2+hog' -> itself, once every name is a candidate of EXTRAS."""
    bad = [n for n in text.split("+") if n not in EXTRAS]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown candidate feature {bad[0]!r} (known: {', '.join(EXTRAS)})")
    return text


def one(seed: int, camera_name: str, altitude: float | None, config: PerceptionConfig, args) -> dict:
    topic_map, path = world(seed, args)
    name, _, textures = camera_name.partition(":")
    cam_cfg = camera_config(preset(name), camera=None, water=None, altitude_m=altitude)
    if textures:  # the preset's water, lights and sensor over other textures: a development camera with water
        cam_cfg = dataclasses.replace(cam_cfg, textures=textures)
    camera = Camera(topic_map, seed=seed, config=cam_cfg)
    model = LearnedObservationModel((100, 100), dataclasses.replace(config, seed=seed))
    tiles = [camera.render(int(ix), int(iy)) for ix, iy in path]
    t0 = time.process_time()
    for (ix, iy), tile in zip(path, tiles):
        model.observe((int(ix), int(iy)), tile)
    cpu = time.process_time() - t0
    cells = np.unique(path[:, 0] * 100 + path[:, 1])
    z_true, z_learned = topic_map.z.reshape(-1, 8)[cells], model.predict_map()[cells]
    true, learned = z_true.argmax(1), z_learned.argmax(1)
    relabel, *_ = np.linalg.lstsq(z_learned, z_true, rcond=None)  # learned -> true mixtures, fitted on the truth
    return {
        "ami": ami(true, learned),
        "descriptors": (
            descriptor_readout(model, tiles, camera, path, true, 8, args.extra, args.pool)
            if config.model == "words"
            else None
        ),
        "readout": ami(true, (z_learned @ relabel).argmax(1)),
        "topics": len(np.unique(learned)),
        # the reward model's feature scale: mean |z|^2 over the visited cells, learned and true
        "z2": (z_learned**2).sum(1).mean(),
        "z2_true": (z_true**2).sum(1).mean(),
        "ms": 1000 * cpu / len(path),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--maps", type=int, default=4, help="Voronoi maps (seeds 0..N-1)")
    p.add_argument(
        "--cameras",
        default="procedural,underwater",
        help="camera presets, comma-separated; 'NAME@ALT' sets the altitude in metres, 'NAME:TEXTURES' the "
        "textures (underwater:procedural: the underwater camera over the procedural textures)",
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
    p.add_argument(
        "--extra",
        type=comma_list(extra_set),
        default=(),
        help=f"candidate features to add to the descriptors yardstick, comma list of {', '.join(EXTRAS)} "
        "or NAME+NAME (see above)",
    )
    p.add_argument(
        "--pool",
        type=float,
        default=0.0,
        help="the descriptors yardstick calls each image by the patch votes of every image within this many "
        "cells (default 0: its own)",
    )
    args = p.parse_args()
    try:
        overrides = perception_overrides(args.set)
    except (ValueError, ConfigError) as e:
        p.error(str(e))
    threadpool_limits(1)
    ideal = np.array([ideal_patch_observer(s, args) for s in range(args.maps)])
    print(
        f"{'ideal patch observer':24s} AMI visited {ideal.mean():.3f} +- {ideal.std(ddof=1) / np.sqrt(len(ideal)):.3f} "
        f"(maps {' '.join(f'{x:.2f}' for x in ideal)})",
        flush=True,
    )
    for cam in args.cameras.split(","):
        name, _, alt = cam.partition("@")
        for model in args.models.split(","):
            config = PerceptionConfig(model=model, **(overrides if model == "words" else {}))
            rows = [one(s, name, float(alt) if alt else None, config, args) for s in range(args.maps)]
            a = np.array([r["ami"] for r in rows])
            print(
                f"{cam:16s} {model:7s} AMI visited {a.mean():.3f} +- {a.std(ddof=1) / np.sqrt(len(a)):.3f} "
                f"(maps {' '.join(f'{x:.2f}' for x in a)})  readout {np.mean([r['readout'] for r in rows]):.3f}  "
                f"topics {np.mean([r['topics'] for r in rows]):.1f}  "
                f"|z|^2 {np.mean([r['z2'] for r in rows]):.2f} (true {np.mean([r['z2_true'] for r in rows]):.2f})  "
                f"{np.mean([r['ms'] for r in rows]):.1f} ms/image"
                + (
                    "".join(
                        f"  descriptors{'+' + x if x else ''} {np.mean([r['descriptors'][x] for r in rows]):.3f}"
                        for x in ("", *args.extra)
                    )
                    if model == "words"
                    else ""
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
