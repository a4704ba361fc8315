"""A coarse prior survey of the area: what a ship's low-resolution survey would tell the vehicle.

Theory of operation: the true topic map is block-averaged over ``factor`` x
``factor`` cells (the last block of a row or column may be smaller), giving a
(ceil(nx / f), ceil(ny / f), d) map of class shares: the survey's classes are
the world's topics, but the vehicle does not know that -- it learns how each
survey class looks to its own camera (:mod:`vehicle.spatial`). Saved with its
extent so the vehicle can check that it covers the survey area
(:func:`save_prior_map`, read by :func:`vehicle.prior.load_prior_map`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def coarse_survey(topic_z: np.ndarray, factor: int) -> np.ndarray:
    """(ceil(nx / f), ceil(ny / f), d) block means of a (nx, ny, d) topic map."""
    factor = int(factor)
    if factor < 1:
        raise ValueError(f"factor must be >= 1, got {factor}")
    nx, ny, d = topic_z.shape
    px, py = -(-nx // factor), -(-ny // factor)
    out = np.zeros((px, py, d))
    for bx in range(px):
        for by in range(py):
            block = topic_z[bx * factor : (bx + 1) * factor, by * factor : (by + 1) * factor]
            out[bx, by] = block.reshape(-1, d).mean(0)
    return out


def save_prior_map(
    path: str | os.PathLike,
    coarse: np.ndarray,
    *,
    extent_north_m: float,
    extent_east_m: float,
    origin_north_m: float = 0.0,
    origin_east_m: float = 0.0,
) -> Path:
    """Write a prior map file (keys in :mod:`vehicle.prior`), atomically."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp,
        prior_classes=np.asarray(coarse, dtype=float),
        extent_m=np.array([extent_north_m, extent_east_m], dtype=float),
        origin_m=np.array([origin_north_m, origin_east_m], dtype=float),
        format_version=np.array(1),
    )
    os.replace(tmp, path)
    return path
