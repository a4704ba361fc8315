"""The simulated downward camera: what the robot sees at each cell.

Theory of operation
-------------------
Each topic gets one texture (:mod:`sim.world.textures`): by default the legacy
procedural pattern in a saturated hue; with ``CameraConfig(textures="photo")``
a tinted, rotated, scaled cut of a bundled photograph. Textures are resampled
per altitude bucket into canvases (one canvas pixel = one tile pixel there).

A cell's tile is a mosaic of those textures in the proportions of ``z(ix, iy)``:
a per-cell smooth random field (coarse 5x5 lattice, bilinearly upsampled, plus
a little pixel noise so edges look organic) is rank-transformed to exactly
uniform values ``u``, and each pixel shows topic ``k`` where ``u`` falls in
``[c_{k-1}, c_k)`` of the cumulative shares. So a 70/30 cell is 70 % patches
of one texture and 30 % blobs of another (to within one pixel), like a
boundary between sand and rock, rather than a muddy average.

The pose: ``heading_rad`` turns the seabed and the field about the tile centre
(the field is re-ranked after turning, so shares stay exact); the altitude
zooms the textures (higher: finer); then :class:`sim.world.underwater.Optics`
forms the image (water, lamps, backscatter, vignetting, blur from
``speed_mps``, noise, JPEG). See docs/camera.md.

Invariants
----------
* ``render(ix, iy, altitude_m=, heading_rad=, speed_mps=)`` depends only on
  ``(seed, tile_px, config, z(ix, iy), ix, iy, pose)``: per-cell randomness
  comes from ``default_rng([seed, 1|2|4, ix, iy])``, never from a shared
  stream, and caches only hold what the cell does not change, so call order
  does not matter.
* ``Camera(topic_map, seed=, tile_px=)`` (no config, or ``CameraConfig()``)
  renders byte-identical tiles to the legacy camera at the default pose.
* Tiles are ``(tile_px, tile_px, 3)`` uint8 images (row 0 at the top, the
  direction of travel up).
* Out-of-map or non-integer cell indices raise ``ValueError`` (no wrap-around
  from negative indices); a bad altitude raises ``ConfigError("altitude_m")``.
"""

from __future__ import annotations

import math
import operator
import threading

import numpy as np
from scipy import ndimage

from corobot.shared.errors import ConfigError
from corobot.sim.world import textures as tex
from corobot.sim.world.camera_config import PRESETS, CameraConfig
from corobot.sim.world.maps import TopicMap
from corobot.sim.world.underwater import Optics

_LATTICE = 5  # coarse points per side of the per-cell dither field
_QUANT = 2.0**20  # sampling coordinates are rounded to this grid so symmetric poses give exact pixels

__all__ = ["Camera", "CameraConfig", "PRESETS"]


class Camera:
    """Renders the image the robot would take at a cell of ``topic_map``.

    ``seed`` fixes the per-topic textures and the per-cell mixing fields;
    ``tile_px`` is the side of each rendered tile in pixels; ``config`` (a
    :class:`CameraConfig`, default: the legacy procedural camera) says how the
    seabed looks and how the picture is formed.
    """

    N_KINDS = tex.N_KINDS

    def __init__(
        self, topic_map: TopicMap, *, seed: int = 0, tile_px: int = 32, config: CameraConfig | None = None
    ) -> None:
        if not isinstance(topic_map, TopicMap):
            raise TypeError(f"topic_map must be a TopicMap, got {type(topic_map).__name__}")
        tile_px = operator.index(tile_px)
        if not 4 <= tile_px <= 1024:
            raise ValueError(f"tile_px must be in [4, 1024], got {tile_px}")
        config = CameraConfig() if config is None else config
        if not isinstance(config, CameraConfig):
            raise TypeError(f"config must be a CameraConfig, got {type(config).__name__}")
        config.validate()
        self.topic_map = topic_map
        self.seed = int(seed)
        self.tile_px = n = tile_px
        self.config = config
        self.optics = Optics(config, tile_px)
        self._interp = tex.bilinear_matrix(tile_px, _LATTICE)
        self._rows, self._cols = np.indices((tile_px, tile_px))
        h = (n - 1) / 2
        self._dr, self._dc = (self._rows - h).ravel(), (self._cols - h).ravel()
        self._procedural = tex.procedural_textures(self.seed, topic_map.n_topics, tile_px)
        self._canvases: dict[int, np.ndarray] = {}
        self._lock = threading.Lock()
        self._legacy = (
            config.textures == "procedural"
            and config.texture_scale == 1.0
            and config.altitude_m == tex.REFERENCE_ALTITUDE_M
            and config.plain_optics
        )
        canvas = self._canvas(0)  # builds (and checks) the textures at the configured altitude
        if config.textures == "procedural":
            textures = self._procedural
        else:  # the pure-topic tile at the configured pose, canvas centre: what a topic looks like
            c = (canvas.shape[1] - n) // 2
            textures = np.clip(np.rint(canvas[:, c : c + n, c : c + n]), 0, 255).astype(np.uint8)
        textures.flags.writeable = False
        self.textures = textures  # (d, tile_px, tile_px, 3) uint8, one per topic
        self.topic_colours = textures.reshape(topic_map.n_topics, -1, 3).mean(axis=1)  # (d, 3) mean RGB, 0..255

    # -- textures per altitude bucket ---------------------------------------------------------
    def _bucket(self, altitude_m: float) -> tuple[int, float]:
        """(bucket, residual zoom): altitude = config altitude * 2**(bucket / 8) * residual."""
        b = round(tex.BUCKETS_PER_OCTAVE * math.log2(altitude_m / self.config.altitude_m))
        return b, altitude_m / (self.config.altitude_m * 2.0 ** (b / tex.BUCKETS_PER_OCTAVE))

    def _canvas(self, bucket: int) -> np.ndarray:
        canvas = self._canvases.get(bucket)
        if canvas is None:
            cfg = self.config
            altitude = cfg.altitude_m * 2.0 ** (bucket / tex.BUCKETS_PER_OCTAVE)
            with self._lock:
                if cfg.textures == "photo":
                    canvas = tex.photo_canvases(
                        self.seed, self.topic_map.n_topics, self.tile_px, altitude, cfg.texture_scale
                    )
                else:
                    canvas = tex.procedural_canvases(self._procedural, altitude, cfg.texture_scale)
                canvas.flags.writeable = False
                self._canvases[bucket] = canvas
        return canvas

    # -- cells ----------------------------------------------------------------------------
    def _check_cell(self, ix: int, iy: int) -> tuple[int, int]:
        try:
            if isinstance(ix, bool) or isinstance(iy, bool):
                raise TypeError
            ix, iy = operator.index(ix), operator.index(iy)
        except TypeError:
            raise ValueError(f"cell indices must be integers, got ({ix!r}, {iy!r})") from None
        nx, ny = self.topic_map.shape
        if not (0 <= ix < nx and 0 <= iy < ny):
            raise ValueError(f"cell ({ix}, {iy}) is outside the {nx}x{ny} map")
        return ix, iy

    def _smooth_field(self, ix: int, iy: int) -> np.ndarray:
        rng = np.random.default_rng([self.seed, 1, ix, iy])
        coarse = rng.random((_LATTICE, _LATTICE))
        return self._interp @ coarse @ self._interp.T + 0.08 * rng.random((self.tile_px, self.tile_px))

    @staticmethod
    def _ranks(field: np.ndarray) -> np.ndarray:
        order = np.argsort(field, axis=None, kind="stable")
        ranks = np.empty_like(order)
        ranks[order] = np.arange(order.size)  # the inverse permutation: what argsort of ``order`` gives, unsorted
        return (ranks.reshape(field.shape) + 0.5) / field.size

    def mixing_field(self, ix: int, iy: int, *, heading_rad: float = 0.0) -> np.ndarray:
        """(tile_px, tile_px) float values uniform on [0, 1): which topic each pixel shows.

        ``heading_rad`` turns the blobs with the image (re-ranked, so the shares stay exact).
        """
        ix, iy = self._check_cell(ix, iy)
        field = self._smooth_field(ix, iy)
        if heading_rad != 0.0:
            h = (self.tile_px - 1) / 2
            rows, cols = self._rotated(h, h, heading_rad, 1.0)
            field = ndimage.map_coordinates(field, [rows, cols], order=1, mode="reflect").reshape(field.shape)
        return self._ranks(field)

    def _rotated(self, r0, c0, heading_rad: float, zoom: float) -> tuple[np.ndarray, np.ndarray]:
        """Flat sampling coordinates of the tile's pixels about centre(s) (r0, c0), turned and zoomed."""
        cos, sin = math.cos(heading_rad) * zoom, math.sin(heading_rad) * zoom
        rows = r0 + cos * self._dr - sin * self._dc
        cols = c0 + sin * self._dr + cos * self._dc
        return np.round(rows * _QUANT) / _QUANT, np.round(cols * _QUANT) / _QUANT

    def pixel_topics(self, ix: int, iy: int, heading_rad: float = 0.0) -> np.ndarray:
        """(tile_px, tile_px) int: the topic each pixel of cell ``(ix, iy)`` shows, in the exact shares of its
        mixture (a pixel shows the topic its rank in :meth:`mixing_field` falls in)."""
        ix, iy = self._check_cell(ix, iy)
        cum = np.cumsum(self.topic_map.z[ix, iy])
        u = self.mixing_field(ix, iy, heading_rad=heading_rad)
        return np.minimum(np.searchsorted(cum, u, side="right"), len(cum) - 1)

    def _altitude(self, altitude_m: float | None) -> float:
        a = self.config.altitude_m if altitude_m is None else altitude_m
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not (math.isfinite(a) and a > 0):
            raise ConfigError("altitude_m", f"must be a finite number > 0 (metres above the seabed), got {a!r}")
        return float(a)

    def albedo(self, ix: int, iy: int, *, altitude_m: float | None = None, heading_rad: float = 0.0) -> np.ndarray:
        """(tile_px, tile_px, 3) float sRGB 0..255: the unlit texture mosaic the camera looks at."""
        ix, iy = self._check_cell(ix, iy)
        a = self._altitude(altitude_m)
        bucket, zoom = self._bucket(a)
        canvas = self._canvas(bucket)
        d, size = canvas.shape[:2]
        choice = self.pixel_topics(ix, iy, heading_rad).ravel()
        h = (self.tile_px - 1) / 2
        if self.config.textures == "photo":  # each cell looks at its own part of each topic's canvas
            reach = h * math.sqrt(2) * tex.MARGIN + 1
            u = np.random.default_rng([self.seed, 2, ix, iy]).random((2, d))
            centres = np.round(reach + u * (size - 1 - 2 * reach) - h) + h
            r0, c0 = centres[0][choice], centres[1][choice]
        else:
            r0 = c0 = (size - 1) / 2
        rows, cols = self._rotated(r0, c0, heading_rad, zoom)
        y0 = np.clip(np.floor(rows).astype(np.intp), 0, size - 2)
        x0 = np.clip(np.floor(cols).astype(np.intp), 0, size - 2)
        fy, fx = (rows - y0)[:, None], (cols - x0)[:, None]
        flat = canvas.reshape(-1, 3)
        i = (choice * size + y0) * size + x0
        top = flat[i] * (1 - fx) + flat[i + 1] * fx
        bottom = flat[i + size] * (1 - fx) + flat[i + size + 1] * fx
        return (top * (1 - fy) + bottom * fy).reshape(self.tile_px, self.tile_px, 3)

    def render(
        self, ix: int, iy: int, *, altitude_m: float | None = None, heading_rad: float = 0.0, speed_mps: float = 0.0
    ) -> np.ndarray:
        """(tile_px, tile_px, 3) uint8 image of cell ``(ix, iy)`` from the given pose.

        ``altitude_m`` above the seabed (None: the config's), ``heading_rad`` turns
        the seabed in the image, ``speed_mps`` smears it over ``exposure_s``.
        """
        ix, iy = self._check_cell(ix, iy)
        a = self._altitude(altitude_m)
        heading_rad, speed_mps = float(heading_rad), float(speed_mps)
        if not (math.isfinite(heading_rad) and math.isfinite(speed_mps)):
            raise ValueError(f"heading_rad and speed_mps must be finite, got {heading_rad!r}, {speed_mps!r}")
        if self._legacy and a == self.config.altitude_m and heading_rad == 0.0:
            return self.textures[self.pixel_topics(ix, iy), self._rows, self._cols]
        albedo = self.albedo(ix, iy, altitude_m=a, heading_rad=heading_rad)
        if self.config.plain_optics:
            return np.clip(np.rint(albedo), 0, 255).astype(np.uint8)
        rng = np.random.default_rng([self.seed, 4, ix, iy]) if self.config.noise else None
        return self.optics.form(albedo, altitude_m=a, speed_mps=speed_mps, rng=rng)

    def mosaic(self, stride: int = 1) -> np.ndarray:
        """Whole map at one pixel per sampled cell: ``(ceil(nx/stride), ceil(ny/stride), 3)`` uint8.

        Each pixel is the topic-weighted mean texture colour. Indexed ``[ix, iy]``
        like the maps, so ``plt.imshow(cam.mosaic(), origin="lower")`` draws north up.
        """
        stride = operator.index(stride)
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        z = self.topic_map.z[::stride, ::stride]
        return np.clip(np.rint(z @ self.topic_colours), 0, 255).astype(np.uint8)
