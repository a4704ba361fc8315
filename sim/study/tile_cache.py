"""A camera that renders each (cell, pose) once: the study's rollouts of one unit share their tiles.

Theory of operation: :class:`sim.world.camera.Camera` documents that ``render(ix, iy, altitude_m=,
heading_rad=, speed_mps=)`` depends only on the camera's construction (seed, tile size, config, topic
map) and on ``(ix, iy)`` and the pose -- per-cell randomness is seeded per cell, never drawn from a
shared stream. So within one unit of a study (one world, one trial seed, hence one camera), every
rollout -- each observation mode, period and selector -- that visits a cell from the same pose sees
the same tile, and :class:`TileCache` keeps it: keyed by the cell and the *exact* pose values
(float keys, no rounding), so a hit returns exactly what a fresh render would, whatever pose the
caller asks for. A study that turns or blurs the camera (a heading or speed per step) still gets
exact tiles, but hits only where a pose repeats; bucketing headings to raise the hit rate would not
be exact and is not done here.

Tiles are returned read-only (a caller writing into one would change every later rollout's image).
Memory: at most one tile per (cell, pose) asked for; the study's 100 x 100 map at 32 px and one
pose is 30 MB. The wrapper holds no lock and no stream, so it deep-copies (and pickles) like a plain
object, but :meth:`sim.study.rollout.MissionRun.copy_mid_step` shares it between forks anyway.
"""

from __future__ import annotations

import numpy as np


class TileCache:
    """Wraps a camera: ``render`` as the camera's, memoised per (cell, pose); other attributes pass through."""

    def __init__(self, camera) -> None:
        self.camera = camera
        self._tiles: dict[tuple, np.ndarray] = {}
        self.hits = 0
        self.misses = 0

    def render(
        self, ix: int, iy: int, *, altitude_m: float | None = None, heading_rad: float = 0.0, speed_mps: float = 0.0
    ) -> np.ndarray:
        key = (
            int(ix),
            int(iy),
            None if altitude_m is None else float(altitude_m),
            float(heading_rad),
            float(speed_mps),
        )
        tile = self._tiles.get(key)
        if tile is None:
            self.misses += 1
            tile = self.camera.render(ix, iy, altitude_m=altitude_m, heading_rad=heading_rad, speed_mps=speed_mps)
            tile.setflags(write=False)
            self._tiles[key] = tile
        else:
            self.hits += 1
        return tile

    def __getattr__(self, name: str):
        if name == "camera":  # not yet set (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.camera, name)
