"""The vehicle's prior knowledge of the map, read from the mission's world file.

Under the paper's oracle observation model the vehicle knows the topic map
Z(x); the world file (written by ``corobot sim --save-world``, read by
:func:`shared.world_file.read_world`) carries it as ``topic_z`` with the grid
spacing ``cell_size_m``. The vehicle uses nothing else from it (the interest
map is the operator's secret). A learned vehicle may instead read a coarse
prior survey map (below).
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

from corobot.shared import world_file
from corobot.shared.errors import ConfigError, MapError


@contextmanager
def _as_config_error(path: str | Path) -> Iterator[None]:
    """The one place a file reader's MapError (:mod:`shared.world_file`) becomes the vehicle's error: a
    ConfigError naming the file, its message without the file's name a second time."""
    try:
        yield
    except MapError as exc:
        raise ConfigError(str(path), str(exc).removeprefix(f"{Path(path)}: ")) from None


def load_oracle_topic_map(path: str | Path) -> tuple[np.ndarray, float]:
    """The true topic map (what the paper's oracle observation model knows): ``(topic_z (nx, ny, d),
    cell_size_m)`` from a world file (:func:`shared.world_file.read_world`); ConfigError naming what is wrong."""
    with _as_config_error(path):
        arrays = world_file.read_world(path)
    return arrays.topic_z, arrays.cell_size_m


# ------------------------------------------------------------------ prior maps
# A prior map file (``learned+prior``) is a coarse survey of the area in its own classes:
#   prior_classes  float (px, py, C) class shares per survey cell (rows are normalised on load),
#                  or int (px, py) class labels 0..C-1
#   extent_m       float (2,) north and east extent of the surveyed area in metres
#   origin_m       float (2,) optional: NED position of the area's cell (0, 0) centre (default 0, 0)
# It must cover the vehicle's survey area: extent nx * cell_size_m by ny * cell_size_m, same origin.


def resample_prior(coarse: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(nx, ny, C): each cell takes the class shares of the coarse survey cell its centre falls in."""
    coarse = np.asarray(coarse, dtype=float)
    nx, ny = shape
    px, py = coarse.shape[:2]
    bx = np.minimum(((np.arange(nx) + 0.5) * px / nx).astype(int), px - 1)
    by = np.minimum(((np.arange(ny) + 0.5) * py / ny).astype(int), py - 1)
    return coarse[bx[:, None], by[None, :]]


def load_prior_map(
    path: str | Path, *, shape: tuple[int, int], cell_size_m: float, origin_m: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """(nx, ny, C) prior class shares on the survey grid; ConfigError naming what is wrong."""
    with _as_config_error(path):
        data = world_file.read_npz(path, ("prior_classes", "extent_m"), "prior map file")
    try:
        classes = data["prior_classes"]
        extent = data["extent_m"].astype(float).reshape(-1)
        origin = data["origin_m"].astype(float).reshape(-1) if "origin_m" in data else np.zeros(2)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(path), f"cannot read prior map file ({exc})") from None
    if classes.ndim == 2 and np.issubdtype(classes.dtype, np.integer):
        if classes.min() < 0:
            raise ConfigError(str(path), "prior_classes labels must be >= 0")
        classes = np.eye(int(classes.max()) + 1)[classes]
    if classes.ndim != 3 or classes.shape[2] < 1 or min(classes.shape[:2]) < 1:
        raise ConfigError(
            str(path), f"prior_classes must be (px, py, C) shares or (px, py) labels, got shape {classes.shape}"
        )
    classes = classes.astype(float)
    if not np.isfinite(classes).all() or (classes < 0).any():
        raise ConfigError(str(path), "prior_classes must be finite and >= 0")
    sums = classes.sum(2, keepdims=True)
    if (sums <= 0).any():
        raise ConfigError(str(path), "every survey cell of prior_classes needs a share > 0")
    if extent.shape != (2,) or origin.shape != (2,) or not np.isfinite(np.r_[extent, origin]).all():
        raise ConfigError(str(path), f"extent_m and origin_m must be 2 finite numbers, got {extent} and {origin}")
    want = np.array(shape, dtype=float) * cell_size_m
    if (np.abs(extent - want) > cell_size_m / 2).any() or (
        np.abs(origin - np.asarray(origin_m)) > cell_size_m / 2
    ).any():
        raise ConfigError(
            str(path),
            f"prior map covers {extent[0]:g} x {extent[1]:g} m from origin "
            f"({origin[0]:g}, {origin[1]:g}), but the survey area is {want[0]:g} x "
            f"{want[1]:g} m from ({origin_m[0]:g}, {origin_m[1]:g})",
        )
    return resample_prior(classes / sums, shape)
