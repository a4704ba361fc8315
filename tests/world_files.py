"""A world file as the simulator writes it (the keys of :mod:`shared.world_file`), for tests that need one
over a given interest map without building a sim world."""

from pathlib import Path

import numpy as np


def write_world_file(
    path: Path, interest: np.ndarray, *, cell_size_m: float = 1.0, replace: dict | None = None
) -> Path:
    """Write ``interest`` (bool (nx, ny)) with a flat two-topic map; ``replace`` replaces keys (None drops one)."""
    interest = np.asarray(interest, dtype=bool)
    nx, ny = interest.shape
    arrays = dict(
        topic_z=np.full((nx, ny, 2), 0.5),
        interest=interest,
        profile=np.array([0.0, 1.0]),
        cell_size_m=np.float64(cell_size_m),
        camera_seed=np.int64(0),
        name=np.str_("test world"),
        format_version=np.int64(1),
    )
    arrays.update(replace or {})
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return path
