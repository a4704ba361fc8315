"""Per-topic seabed textures for the simulated camera: procedural patterns or cut photographs.

Theory of operation
-------------------
Every topic ``k`` gets one texture *source* and a *canvas* per altitude bucket:

* ``procedural`` (the legacy camera): a ``tile_px`` square pattern in a
  saturated hue (:func:`procedural_textures`), mirror-extended so the camera
  can rotate and zoom over it without running off the edge.
* ``photo``: one of scikit-image's bundled photographs (``skimage.data``'s
  gravel, grass, brick and moon; read from the installed package, never
  downloaded), grey, flattened (large-scale shading removed) and stretched to
  [0, 1], then given the topic's own rotation and grain scale (drawn from the
  seed: quarter turns plus up to 20 degrees, so topics
  sharing a photo differ and most of the photo stays usable) and a muted sea-floor tint (sand,
  mud, basalt, algae, coralline, shell hash, rusty sediment, silt).

Scale: at :data:`REFERENCE_ALTITUDE_M` a tile shows a procedural texture one
to one (the legacy picture) and about :data:`PHOTO_PX_PER_TILE` photo pixels
of a photo (times the topic's scale, divided by ``texture_scale``); the span
grows linearly with altitude. A canvas holds the texture resampled so one
canvas pixel is one tile pixel at the bucket's altitude, low-pass filtered
first (Gaussian, sigma = (step - 1) / 2) so zooming out does not alias.

Invariants
----------
* Canvases depend only on (seed, tile_px, config, bucket); they are float32
  sRGB values 0..255, shape (d, C, C, 3).
* A photo that cannot cover a rotated tile (plus margin) at the asked
  altitude, or that would be magnified more than :data:`MAX_UPSAMPLE` times,
  is a ConfigError naming ``altitude_m`` or ``tile_px``.
"""

from __future__ import annotations

import colorsys
import math
from functools import lru_cache
from importlib import resources

import numpy as np
from scipy import ndimage

from corobot.shared.errors import ConfigError

REFERENCE_ALTITUDE_M = 3.0
PHOTO_PX_PER_TILE = 64.0
MAX_UPSAMPLE = 4.0
MARGIN = 1.06  # residual zoom inside an altitude bucket (2**(1/16)) plus a little
BUCKETS_PER_OCTAVE = 8
PHOTO_SOURCES = ("gravel", "grass", "brick", "moon")
SEABED_TINTS = (
    (0.78, 0.72, 0.58),
    (0.52, 0.47, 0.40),
    (0.42, 0.42, 0.44),
    (0.50, 0.55, 0.36),
    (0.74, 0.56, 0.54),
    (0.86, 0.84, 0.76),
    (0.60, 0.44, 0.32),
    (0.55, 0.60, 0.56),
)
_LATTICE_GOLDEN = 0.6180339887498949
N_KINDS = 6


def bilinear_matrix(n_out: int, n_in: int) -> np.ndarray:
    """(n_out, n_in) weights that linearly interpolate n_in samples onto n_out points."""
    pos = np.linspace(0, n_in - 1, n_out)
    lo = np.minimum(np.floor(pos).astype(int), n_in - 2)
    frac = pos - lo
    m = np.zeros((n_out, n_in))
    m[np.arange(n_out), lo] = 1 - frac
    m[np.arange(n_out), lo + 1] = frac
    return m


def _pattern(kind: int, rng: np.random.Generator, px: int) -> np.ndarray:
    """(px, px) float pattern in [0, 1] of the given kind."""
    yy, xx = np.mgrid[0:px, 0:px] / px
    theta = rng.uniform(0, np.pi)
    u = xx * np.cos(theta) + yy * np.sin(theta)
    v = -xx * np.sin(theta) + yy * np.cos(theta)
    if kind == 0:  # straight stripes / ripple marks
        p = 0.5 + 0.5 * np.sin(2 * np.pi * rng.uniform(2.5, 5) * u + rng.uniform(0, 2 * np.pi))
    elif kind == 1:  # dots / pebbles on a jittered lattice
        spacing = rng.uniform(0.18, 0.3)
        du, dv = (u / spacing) % 1 - 0.5, (v / spacing) % 1 - 0.5
        p = np.clip(1.3 - 4.0 * np.hypot(du, dv), 0, 1)
    elif kind == 2:  # blotchy low-frequency noise (mud, algae)
        n = int(rng.integers(4, 7))
        a = bilinear_matrix(px, n)
        p = a @ rng.random((n, n)) @ a.T
    elif kind == 3:  # speckle (gravel, shell hash)
        p = rng.random((px, px)) ** 2
    elif kind == 4:  # cracks: distance to nearest of a few random points
        pts = rng.random((6, 2))
        d = np.hypot(xx[..., None] - pts[:, 0], yy[..., None] - pts[:, 1])
        d.sort(axis=2)
        p = np.clip((d[..., 1] - d[..., 0]) * 6, 0, 1)
    else:  # wavy sand: stripes bent by a slow sine
        f = rng.uniform(3, 6)
        p = 0.5 + 0.5 * np.sin(2 * np.pi * (f * u + 0.25 * np.sin(2 * np.pi * 1.5 * v)))
    lo, hi = p.min(), p.max()
    return (p - lo) / (hi - lo) if hi > lo else np.full_like(p, 0.5)


def procedural_textures(seed: int, n_topics: int, tile_px: int) -> np.ndarray:
    """(d, tile_px, tile_px, 3) uint8: the legacy camera's textures, one saturated hue per topic."""
    h0 = np.random.default_rng([seed, 0]).random()
    textures = np.empty((n_topics, tile_px, tile_px, 3), dtype=np.uint8)
    for k in range(n_topics):
        rng = np.random.default_rng([seed, 0, k])
        hue = (h0 + k * _LATTICE_GOLDEN) % 1.0
        sat = 0.55 + 0.3 * ((k // 2) % 2)
        val = 0.9 if k % 2 == 0 else 0.6
        base = np.array(colorsys.hsv_to_rgb(hue, sat, val))
        pat = _pattern(k % N_KINDS, rng, tile_px)
        img = base * (0.45 + 0.55 * pat)[..., None] * 255
        textures[k] = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return textures


@lru_cache(maxsize=None)
def photo(name: str) -> np.ndarray:
    """(H, W) float32 grey photo in [0, 1], shading flattened; read from scikit-image's bundled data."""
    from PIL import Image

    if name not in PHOTO_SOURCES:
        raise ConfigError("textures", f"unknown photo {name!r}; bundled: {', '.join(PHOTO_SOURCES)}")
    path = resources.files("skimage") / "data" / f"{name}.png"
    with resources.as_file(path) as p, Image.open(p) as im:
        g = np.asarray(im.convert("L"), dtype=np.float64) / 255.0
    g = g - ndimage.gaussian_filter(g, 24, mode="reflect")  # remove the photo's own lighting
    lo, hi = np.percentile(g, [1, 99])
    out = np.clip((g - lo) / (hi - lo), 0, 1).astype(np.float32)
    out.flags.writeable = False
    return out


def topic_looks(seed: int, n_topics: int) -> list[tuple[str, float, float, tuple[float, float, float]]]:
    """Per topic (photo name, rotation rad, grain scale, sRGB tint), from the seed."""
    looks = []
    for k in range(n_topics):
        rng = np.random.default_rng([seed, 3, k])
        angle = int(rng.integers(4)) * np.pi / 2 + rng.uniform(-1, 1) * np.radians(20)  # keeps most of the photo
        scale = float(np.exp(rng.uniform(np.log(0.75), np.log(1.33))))
        looks.append((PHOTO_SOURCES[k % len(PHOTO_SOURCES)], angle, scale, SEABED_TINTS[k % len(SEABED_TINTS)]))
    return looks


def min_canvas_px(tile_px: int) -> int:
    """Smallest canvas that holds a tile rotated any way, zoomed within a bucket, plus bilinear taps."""
    return int(math.ceil(tile_px * math.sqrt(2) * MARGIN)) + 3


def _sample(src: np.ndarray, step: float, angle: float, size: int) -> np.ndarray:
    """(size, size[, 3]) resampling of ``src`` around its centre: ``step`` source px per output px, rotated."""
    if step > 1:
        sigma = (step - 1) / 2
        src = ndimage.gaussian_filter(src, (sigma, sigma, 0)[: src.ndim], mode="reflect")
    h = (size - 1) / 2
    d = (np.arange(size) - h) * step
    dr, dc = np.meshgrid(d, d, indexing="ij")
    cos, sin = math.cos(angle), math.sin(angle)
    rows = (src.shape[0] - 1) / 2 + cos * dr - sin * dc
    cols = (src.shape[1] - 1) / 2 + sin * dr + cos * dc
    if src.ndim == 2:
        return ndimage.map_coordinates(src, [rows, cols], order=1, mode="reflect")
    return np.stack(
        [ndimage.map_coordinates(src[..., i], [rows, cols], order=1, mode="reflect") for i in range(src.shape[2])],
        axis=-1,
    )


def photo_canvases(seed: int, n_topics: int, tile_px: int, altitude_m: float, texture_scale: float) -> np.ndarray:
    """(d, C, C, 3) float32 sRGB canvases of the photo textures at ``altitude_m``. ConfigError if too small."""
    looks = topic_looks(seed, n_topics)
    need = min_canvas_px(tile_px)
    sizes, steps = [], []
    for k, (name, angle, scale, _) in enumerate(looks):
        src = photo(name)
        span = PHOTO_PX_PER_TILE * scale / texture_scale * altitude_m / REFERENCE_ALTITUDE_M
        step = span / tile_px  # photo px per tile px
        fits = min(src.shape) / ((abs(math.cos(angle)) + abs(math.sin(angle))) * step) - 2
        if fits < need:
            raise ConfigError(
                "altitude_m",
                f"at {altitude_m:g} m the {name} photo of topic {k} covers only "
                f"{int(fits)} of the {need} px a {tile_px} px tile needs (rotated, with margin); "
                f"fly lower, lower texture_scale, or use textures 'procedural'",
            )
        if step < 1 / MAX_UPSAMPLE:
            raise ConfigError(
                "tile_px",
                f"{tile_px} px is too fine for the {name} photo of topic {k}: at "
                f"{altitude_m:g} m a tile spans {span:.0f} photo px, so it would be magnified "
                f"{1 / step:.1f}x (at most {MAX_UPSAMPLE:g}x); use a smaller tile_px or fly higher",
            )
        sizes.append(int(fits))
        steps.append(step)
    size = min(min(sizes), 4 * tile_px)
    out = np.empty((n_topics, size, size, 3), dtype=np.float32)
    for k, (name, angle, _, tint) in enumerate(looks):
        grey = _sample(photo(name), steps[k], angle, size)
        out[k] = 255.0 * np.asarray(tint, dtype=np.float32) * (0.3 + 0.7 * grey[..., None])
    return out


def procedural_canvases(textures: np.ndarray, altitude_m: float, texture_scale: float) -> np.ndarray:
    """(d, C, C, 3) float32 canvases of mirror-extended procedural textures at ``altitude_m``."""
    d, n = textures.shape[:2]
    step = altitude_m / REFERENCE_ALTITUDE_M / texture_scale
    size = min_canvas_px(n)
    size += (size - n) % 2  # keep the texture exactly centred: pixel r of the tile is canvas pixel p + r
    reach = int(math.ceil(size * step * 1.5 + 4 * max(step, 1)))  # source px needed, incl. filter support
    pad = max(0, (reach - n + 1) // 2)
    out = np.empty((d, size, size, 3), dtype=np.float32)
    for k in range(d):
        src = np.pad(textures[k].astype(np.float32), ((pad, pad), (pad, pad), (0, 0)), mode="symmetric")
        if step == 1.0:
            p = (src.shape[0] - size) // 2
            out[k] = src[p : p + size, p : p + size]
        else:
            out[k] = _sample(src, step, 0.0, size)
    return out
