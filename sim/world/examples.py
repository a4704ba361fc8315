"""Example photographs of each texture: what a person studied before labelling (topside/judge.py).

Theory of operation
-------------------
:func:`texture_examples` renders ``n_per_topic`` full-resolution images of
*pure* cells of each topic with the world's own camera (same seed, so the
same textures; same config, so the same water and lamps), on a separate map
of pure cells, at varied headings. The world's topic map and interest map are
never looked at: only its number of topics, its camera and the interest
profile (the person's taste). :func:`write_examples` saves them as the
``.npz`` :func:`topside.judge.load_examples` reads.

Invariant: the examples depend only on (camera seed, camera config,
``tile_px``, number of topics, ``n_per_topic``, ``seed``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from corobot.sim.world.camera import Camera
from corobot.sim.world.maps import TopicMap

__all__ = ["photo_examples", "texture_examples", "write_examples"]

_SIDE = 16  # the examples' map: 16 x 16 pure cells per topic row, far from any cell of the world's own map


def texture_examples(
    n_topics: int, *, camera_seed: int, camera_config, tile_px: int, n_per_topic: int = 12, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """(images (n_topics * n_per_topic, tile_px, tile_px, 3) uint8, topics (n,) int)."""
    z = np.zeros((n_topics, _SIDE, n_topics))
    for k in range(n_topics):
        z[k, :, k] = 1.0
    cam = Camera(TopicMap(z, name="examples"), seed=camera_seed, tile_px=tile_px, config=camera_config)
    rng = np.random.default_rng([seed, 7])
    images, topics = [], []
    for k in range(n_topics):
        for iy in rng.choice(_SIDE, size=min(n_per_topic, _SIDE), replace=False):
            images.append(cam.render(k, int(iy), heading_rad=float(rng.uniform(-np.pi, np.pi))))
            topics.append(k)
    return np.stack(images), np.asarray(topics, dtype=np.int64)


def photo_examples(world_file, *, tile_px: int, n_per_topic: int = 12, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(images, topics) as :func:`texture_examples`, from a photo world: for each topic the ``n_per_topic``
    cells of the largest share of it (at least half), through the world's camera at random headings."""
    from corobot.sim.world.photo_world import world_camera

    cam = world_camera(world_file, tile_px=tile_px)
    z = world_file.topic_map.z
    rng = np.random.default_rng([seed, 7])
    images, topics = [], []
    for k in range(z.shape[2]):
        share = z[..., k].ravel()
        best = [i for i in np.argsort(-share, kind="stable")[:n_per_topic] if share[i] >= 0.5]
        for i in best:
            ix, iy = np.unravel_index(i, z.shape[:2])
            images.append(cam.render(int(ix), int(iy), heading_rad=float(rng.uniform(-np.pi, np.pi))))
            topics.append(k)
    return np.stack(images), np.asarray(topics, dtype=np.int64)


def write_examples(path: str | Path, world_file, *, tile_px: int, n_per_topic: int = 12, seed: int = 0) -> Path:
    """Render the examples of ``world_file``'s textures and save them (atomically) to ``path``.

    A photo world has no texture per topic to render apart from the map: its examples are crops of the
    mosaic at the purest cells of each class (the person studied the annotated mosaic)."""
    if getattr(world_file, "photo", None) is not None:
        images, topics = photo_examples(world_file, tile_px=tile_px, n_per_topic=n_per_topic, seed=seed)
    else:
        images, topics = texture_examples(
            world_file.topic_map.n_topics,
            camera_seed=world_file.camera_seed,
            camera_config=world_file.camera,
            tile_px=tile_px,
            n_per_topic=n_per_topic,
            seed=seed,
        )
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez_compressed(
            f, images=images, topics=topics, profile=np.asarray(world_file.world.profile, dtype=np.float64)
        )
    os.replace(tmp, path)
    return path
