"""A world from a real photograph: a user's seabed mosaic plus a label mask (or a colour rule).

Theory of operation
-------------------
A *photo world* is a mosaic image (north up, east right: pixel row 0 is the north edge) cut into
square cells of ``cell_px`` x ``cell_px`` mosaic pixels, and a *mask* of integer class ids over the
same extent (resampled to the mosaic's pixel grid by nearest neighbour if its resolution differs).
The grid starts at the mosaic's top-left (north-west) pixel; rows and columns past the last whole
cell (at the bottom and right edges) are left out. Cell ``(ix, iy)`` (``ix`` north, ``iy`` east, as
every map in corobot) covers the pixel window rows ``[(nx-1-ix) P, (nx-ix) P)``, columns
``[iy P, (iy+1) P)`` (:meth:`PhotoMosaic.window`).

* Topics are the mask's classes, numbered in sorted order of the class ids found; ``z[ix, iy, k]``
  is the share of the cell's window whose mask pixel is class ``k`` (:func:`mask_shares`).
* Truth: with an interest rule (``interesting`` class ids) the profile is 1 for those classes and 0
  for the rest, and a cell is interesting when the share of interesting classes is at least
  ``min_share`` (default 0.5); without one, the interest profile is drawn from a prior and the
  interest cell by cell, as for any topic map (:func:`sim.world.maps.make_world`).
* The camera (:class:`PhotoCamera`) serves the mosaic itself: a crop centred on the cell's centre,
  ``view_cells`` cells a side at the config's altitude (the footprint grows linearly with
  altitude), resampled bilinearly to ``tile_px`` pixels after a Gaussian low-pass when it shrinks
  the mosaic (no aliasing), turned by the vehicle's heading so the direction of travel is up and
  starboard is right (heading pi/2, east: a feature east of the cell is at the top of the image).
  Then, unless the config's optics are plain, :class:`sim.world.underwater.Optics` forms the image
  (water, lamps, backscatter, vignetting, motion blur, noise, JPEG) as for the procedural camera.
  Beyond the mosaic's edge the crop is mirrored.
* Mask rule ``kmeans:K`` (:func:`kmeans_mask`): K colour classes of the photo itself (CIE Lab of
  the mosaic smoothed with a 1-pixel Gaussian, KMeans with a fixed seed on a fixed subsample),
  numbered from darkest to lightest, so a mask can be made reproducibly without painting one.

Invariants
----------
* Everything here is deterministic: the same files and spec give the same world and tiles
  (sensor noise is seeded per cell, as in :class:`sim.world.camera.Camera`).
* Every problem with a mosaic, a mask or a spec is one :class:`~shared.errors.MapError` /
  :class:`~shared.errors.ConfigError` naming the file or the option; nothing is written here.
"""

from __future__ import annotations

import math
import operator
import re
import threading
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy import ndimage

from corobot.shared.errors import ConfigError, MapError
from corobot.sim.world.maps import TopicMap, World, make_world

MOSAIC_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".npy")
MASK_EXTS = (".png", ".tif", ".tiff", ".bmp", ".gif", ".npy")
MAX_CLASSES = 64
DEFAULT_CELLS = 100  # cells along the mosaic's shorter side when neither cell_px= nor size= is given
SPEC_FORM = (
    "photo:MOSAIC[:SEED],mask=MASK|kmeans:K[,interesting=C1+C2...][,min_share=F][,cell_px=P|size=N|NXxNY][,view=CELLS]"
)

__all__ = [
    "PhotoMosaic",
    "PhotoSpec",
    "PhotoCamera",
    "PhotoWorld",
    "kmeans_mask",
    "load_photo_world",
    "mask_shares",
    "parse_photo_spec",
    "read_mask",
    "read_mosaic",
    "world_camera",
]


# -- files --------------------------------------------------------------------------------


def _check_file(path: Path, what: str, exts: tuple[str, ...]) -> None:
    if path.suffix.lower() not in exts:
        raise MapError(f"{path}: unknown {what} extension {path.suffix or '(none)'!r}; supported: {', '.join(exts)}")
    if not path.is_file():
        raise MapError(f"{path}: {what} not found" if not path.exists() else f"{path}: {what} is not a regular file")


def read_mosaic(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 sRGB, row 0 the north edge. PNG, JPEG, BMP, TIFF (8- or 16-bit grey/RGB through
    Pillow; a GeoTIFF's georeferencing tags are ignored, its pixel grid is the world's) or a ``.npy``
    uint8 (H, W[, 3]) array. Grey becomes RGB; alpha is dropped; 16-bit is scaled by its maximum."""
    path = Path(path)
    _check_file(path, "mosaic", MOSAIC_EXTS)
    try:
        if path.suffix.lower() == ".npy":
            arr = np.load(path, allow_pickle=False)
            if arr.dtype != np.uint8 or arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (3, 4)):
                raise MapError(
                    f"{path}: mosaic array must be uint8 (H, W) or (H, W, 3), got dtype {arr.dtype}, shape {arr.shape}"
                )
        else:
            from PIL import Image

            with Image.open(path) as img:
                img.seek(0)
                if img.mode in ("I;16", "I;16L", "I;16B", "I", "F"):
                    grey = np.asarray(img).astype(np.float64)
                    top = grey.max() if grey.size and grey.max() > 0 else 1.0
                    arr = np.clip(np.rint(grey / top * 255), 0, 255).astype(np.uint8)
                else:
                    arr = np.asarray(img.convert("RGB"))
    except MapError:
        raise
    except Exception as exc:  # noqa: BLE001 - any reader failure (truncated, not an image, bomb) is a bad file
        raise MapError(f"{path}: cannot read the mosaic ({type(exc).__name__}: {exc})") from None
    if arr.ndim == 2:
        arr = np.repeat(arr[..., None], 3, axis=2)
    arr = np.ascontiguousarray(arr[..., :3])
    if min(arr.shape[:2]) < 2:
        raise MapError(f"{path}: mosaic of {arr.shape[0]}x{arr.shape[1]} pixels is too small")
    return arr


def read_mask(path: str | Path) -> np.ndarray:
    """(H, W) int64 class ids, row 0 the north edge. ``.npy`` integer (or whole-number float) array;
    PNG/TIFF/BMP/GIF: grey levels (8/16-bit) are the ids, a colour image's distinct colours are
    classes numbered in sorted order of ``(R << 16) | (G << 8) | B``. JPEG is refused (lossy)."""
    path = Path(path)
    if path.suffix.lower() in (".jpg", ".jpeg"):
        raise MapError(f"{path}: JPEG masks are not accepted (lossy: its artefacts invent classes); save it as PNG")
    _check_file(path, "mask", MASK_EXTS)
    try:
        if path.suffix.lower() == ".npy":
            arr = np.load(path, allow_pickle=False)
        else:
            from PIL import Image

            with Image.open(path) as img:
                if img.format == "JPEG":
                    raise MapError(f"{path}: mask file holds JPEG data (lossy); save it as PNG")
                img.seek(0)
                if img.mode in ("L", "P", "I", "I;16", "I;16L", "I;16B", "1"):
                    arr = np.asarray(img.convert("I") if img.mode == "1" else img)
                else:
                    rgb = np.asarray(img.convert("RGB")).astype(np.int64)
                    arr = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
    except MapError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise MapError(f"{path}: cannot read the mask ({type(exc).__name__}: {exc})") from None
    if arr.ndim != 2:
        raise MapError(f"{path}: mask must be a 2-D array of class ids, got shape {arr.shape}")
    if arr.dtype.kind == "f":
        if not (np.isfinite(arr).all() and (arr == np.round(arr)).all()):
            raise MapError(f"{path}: mask values must be whole-number class ids")
    elif arr.dtype.kind not in "iub":
        raise MapError(f"{path}: mask must hold integer class ids, got dtype {arr.dtype}")
    return arr.astype(np.int64)


def kmeans_mask(rgb: np.ndarray, k: int) -> np.ndarray:
    """(H, W) int64 classes 0..k-1: KMeans colour classes of the photo (module doc), darkest first."""
    from skimage.color import rgb2lab
    from sklearn.cluster import KMeans

    smooth = ndimage.gaussian_filter(rgb.astype(np.float64) / 255.0, sigma=(1.0, 1.0, 0.0))
    lab = rgb2lab(smooth).reshape(-1, 3)
    rng = np.random.default_rng(0)
    sample = lab[rng.choice(len(lab), size=min(len(lab), 20000), replace=False)]
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):  # one thread: same result, and no oversubscription on a shared host
        km = KMeans(n_clusters=k, n_init=4, random_state=0).fit(sample)
        labels = km.predict(lab)
    order = np.argsort(km.cluster_centers_[:, 0])  # by lightness L*
    rank = np.empty(k, dtype=np.int64)
    rank[order] = np.arange(k)
    return rank[labels].reshape(rgb.shape[:2])


# -- the grid -----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PhotoMosaic:
    """The mosaic cropped to the grid: ``rgb`` (nx*P, ny*P, 3) uint8 north-up, ``cell_px`` P, and
    ``class_ids`` (d,) int64, the mask class id of each topic."""

    rgb: np.ndarray
    cell_px: int
    class_ids: np.ndarray

    def __post_init__(self) -> None:
        p = int(self.cell_px)
        if (
            p < 1
            or self.rgb.ndim != 3
            or self.rgb.shape[2] != 3
            or self.rgb.dtype != np.uint8
            or self.rgb.shape[0] % p
            or self.rgb.shape[1] % p
            or 0 in self.rgb.shape
        ):
            raise MapError(
                f"photo mosaic must be uint8 (nx*P, ny*P, 3) with P = cell_px = {p} >= 1, got dtype "
                f"{self.rgb.dtype}, shape {self.rgb.shape}"
            )
        object.__setattr__(self, "cell_px", p)

    @property
    def shape(self) -> tuple[int, int]:
        """``(nx, ny)`` in cells."""
        return self.rgb.shape[0] // self.cell_px, self.rgb.shape[1] // self.cell_px

    def window(self, ix: int, iy: int) -> tuple[int, int, int, int]:
        """Pixel window ``(row0, row1, col0, col1)`` (half-open) of cell ``(ix, iy)``."""
        nx, p = self.shape[0], self.cell_px
        return (nx - 1 - ix) * p, (nx - ix) * p, iy * p, (iy + 1) * p

    def centre_px(self, ix: int, iy: int) -> tuple[float, float]:
        """(row, col) of the cell's centre in mosaic pixel coordinates (pixel centres at integers)."""
        r0, r1, c0, c1 = self.window(ix, iy)
        return (r0 + r1 - 1) / 2, (c0 + c1 - 1) / 2


def mask_shares(mask: np.ndarray, cell_px: int, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(z (nx, ny, d) float64, class_ids (d,)): each cell's share of each class present in the grid's part
    of ``mask`` (image orientation, row 0 north; cropped to ``shape`` cells of ``cell_px``)."""
    nx, ny = shape
    p = cell_px
    part = mask[: nx * p, : ny * p]
    class_ids, codes = np.unique(part, return_inverse=True)
    codes = codes.reshape(part.shape)
    d = len(class_ids)
    counts = np.zeros((nx, ny, d))
    blocks = codes.reshape(nx, p, ny, p).transpose(0, 2, 1, 3).reshape(nx, ny, p * p)
    for k in range(d):
        counts[..., k] = (blocks == k).sum(axis=2)
    return counts[::-1] / (p * p), class_ids.astype(np.int64)  # image row block 0 is the north row ix = nx-1


# -- the spec -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class PhotoSpec:
    mosaic: str
    mask: str  # a path, or "kmeans:K"
    seed: int = 0  # draws the interest profile and map when no interest rule is given
    interesting: tuple[int, ...] | None = None  # mask class ids that are interesting
    min_share: float = 0.5
    cell_px: int | None = None
    size: tuple[int, int] | None = None
    view_cells: float = 1.0


_PHOTO_OPTION = re.compile(r"^(mask|interesting|min_share|cell_px|size|view)=(.*)$")


def _bad(spec: str, problem: str) -> ConfigError:
    return ConfigError("world", f"{problem} in {spec!r}; photo worlds: {SPEC_FORM}")


def parse_photo_spec(spec: str) -> PhotoSpec:
    """``photo:MOSAIC[:SEED],mask=...,...`` -> :class:`PhotoSpec`; ConfigError("world", ...) naming the option."""
    text = spec.strip()
    kind, sep, rest = text.partition(":")
    if kind.lower() != "photo" or not sep:
        raise _bad(text, "not a photo: spec")
    pieces = rest.split(",")
    options: dict[str, str] = {}
    while len(pieces) > 1:
        m = _PHOTO_OPTION.match(pieces[-1].strip())
        if m is None:
            if re.match(r"^\s*\w+=", pieces[-1]):
                raise _bad(
                    text,
                    f"unknown option {pieces[-1].strip()!r} (options: mask=, interesting=, "
                    "min_share=, cell_px=, size=, view=)",
                )
            break
        if m.group(1) in options:
            raise _bad(text, f"option {m.group(1)}= given twice")
        options[m.group(1)] = m.group(2).strip()
        pieces.pop()
    head = ",".join(pieces).strip()
    seed = 0
    base, colon, last = head.rpartition(":")
    if colon and re.fullmatch(r"\d+", last.strip()):
        head, seed = base, int(last)
    if not head:
        raise _bad(text, "no MOSAIC path")
    if "mask" not in options or not options["mask"]:
        raise _bad(text, "no mask= (a PNG/NPY of class ids, or kmeans:K)")
    mask = options["mask"]
    if mask.lower().startswith("kmeans:"):
        k = _whole(text, "mask=kmeans:K", mask.partition(":")[2], 2)
        if k > MAX_CLASSES:
            raise _bad(text, f"mask=kmeans:K must be <= {MAX_CLASSES}, got {k}")
        mask = f"kmeans:{k}"
    interesting = None
    if "interesting" in options:
        interesting = tuple(sorted({_whole(text, "interesting", v, None) for v in options["interesting"].split("+")}))
    min_share = 0.5
    if "min_share" in options:
        try:
            min_share = float(options["min_share"])
        except ValueError:
            raise _bad(text, f"min_share must be a number, got {options['min_share']!r}") from None
        if not (0 < min_share <= 1):
            raise _bad(text, f"min_share must be in (0, 1], got {min_share}")
    if "cell_px" in options and "size" in options:
        raise _bad(text, "give cell_px= or size=, not both")
    cell_px = _whole(text, "cell_px", options["cell_px"], 1) if "cell_px" in options else None
    size = None
    if "size" in options:
        parts = options["size"].lower().split("x")
        if len(parts) not in (1, 2):
            raise _bad(text, f"size must be N or NXxNY, got {options['size']!r}")
        size = (_whole(text, "size", parts[0], 2), _whole(text, "size", parts[-1], 2))
    view = 1.0
    if "view" in options:
        try:
            view = float(options["view"])
        except ValueError:
            raise _bad(text, f"view must be a number of cells, got {options['view']!r}") from None
        if not (math.isfinite(view) and 0.1 <= view <= 20):
            raise _bad(text, f"view must be in [0.1, 20] cells, got {view}")
    return PhotoSpec(
        mosaic=head,
        mask=mask,
        seed=seed,
        interesting=interesting,
        min_share=min_share,
        cell_px=cell_px,
        size=size,
        view_cells=view,
    )


def _whole(spec: str, what: str, text: str, minimum: int | None) -> int:
    try:
        value = int(text.strip())
    except ValueError:
        raise _bad(spec, f"{what} must be a whole number, got {text!r}") from None
    if minimum is not None and value < minimum:
        raise _bad(spec, f"{what} must be >= {minimum}, got {value}")
    return value


# -- the world ----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PhotoWorld:
    world: World
    photo: PhotoMosaic
    spec: PhotoSpec


def _grid(spec: PhotoSpec, h: int, w: int, where: str) -> tuple[int, tuple[int, int]]:
    if spec.cell_px is not None:
        p = spec.cell_px
        nx, ny = h // p, w // p
    elif spec.size is not None:
        nx, ny = spec.size
        p = min(h // nx, w // ny)
    else:
        p = max(1, min(h, w) // DEFAULT_CELLS)
        nx, ny = h // p, w // p
    if p < 1 or nx < 2 or ny < 2:
        raise MapError(
            f"{where}: a {h}x{w}-pixel mosaic cannot hold that grid (cell_px {p}, {nx}x{ny} cells; "
            "need at least 2x2 cells of >= 1 pixel)"
        )
    return p, (nx, ny)


def load_photo_world(
    spec: PhotoSpec | str, *, prior=None, seed: int | None = None, name: str | None = None
) -> PhotoWorld:
    """Build the photo world of ``spec`` (module doc). ``prior`` (an interest prior, default uniform) and
    ``seed`` (default the spec's) draw the interest when the spec has no ``interesting=`` rule.
    Raises MapError naming the file, ConfigError("world", ...) for a bad spec."""
    if isinstance(spec, str):
        spec = parse_photo_spec(spec)
    rgb = _cached_mosaic(spec.mosaic)
    h, w = rgb.shape[:2]
    if spec.mask.startswith("kmeans:"):
        mask = _cached_kmeans(spec.mosaic, int(spec.mask.partition(":")[2]))
    else:
        mask = read_mask(spec.mask)
        mh, mw = mask.shape
        if (mh, mw) != (h, w):
            if abs(mh / mw - h / w) > 0.01 * (h / w):
                raise MapError(
                    f"{spec.mask}: mask of {mh}x{mw} pixels does not cover the mosaic's extent "
                    f"({h}x{w} pixels, aspect {h / w:.3f} vs {mh / mw:.3f})"
                )
            rows = np.minimum((np.arange(h) + 0.5) * mh / h, mh - 1).astype(np.intp)
            cols = np.minimum((np.arange(w) + 0.5) * mw / w, mw - 1).astype(np.intp)
            mask = mask[rows[:, None], cols[None, :]]
    p, shape = _grid(spec, h, w, spec.mosaic)
    n_classes = len(np.unique(mask[: shape[0] * p, : shape[1] * p]))  # before the (nx, ny, d) shares are made
    if n_classes < 2:
        raise MapError(f"{spec.mask}: the mask has {n_classes} class over the grid; need at least 2")
    if n_classes > MAX_CLASSES:
        raise MapError(
            f"{spec.mask}: {n_classes} classes over the grid (limit {MAX_CLASSES}); a photograph "
            "is not a mask (paint flat colours, or use mask=kmeans:K)"
        )
    z, class_ids = mask_shares(mask, p, shape)
    topic_map = TopicMap(z, name=name or f"photo:{Path(spec.mosaic).name}")
    if spec.interesting is not None:
        unknown = [c for c in spec.interesting if c not in set(class_ids.tolist())]
        if unknown:
            raise ConfigError(
                "world",
                f"interesting= class {unknown[0]} is not in the mask (classes "
                f"{', '.join(map(str, class_ids.tolist()))})",
            )
        profile = np.isin(class_ids, spec.interesting).astype(np.float64)
        interest = z @ profile >= spec.min_share - 1e-12
        world = World(topic_map=topic_map, profile=profile, interest=interest)
    else:
        world = make_world(
            topic_map, seed=spec.seed if seed is None else seed, **({} if prior is None else {"prior": prior})
        )
    photo = PhotoMosaic(rgb=np.ascontiguousarray(rgb[: shape[0] * p, : shape[1] * p]), cell_px=p, class_ids=class_ids)
    return PhotoWorld(world=world, photo=photo, spec=spec)


@lru_cache(maxsize=4)
def _cached_mosaic(path: str) -> np.ndarray:
    arr = read_mosaic(path)
    arr.flags.writeable = False
    return arr


@lru_cache(maxsize=4)
def _cached_kmeans(path: str, k: int) -> np.ndarray:
    return kmeans_mask(_cached_mosaic(path), k)


# -- the camera ---------------------------------------------------------------------------


class PhotoCamera:
    """Renders crops of a :class:`PhotoMosaic`, the interface of :class:`sim.world.camera.Camera`.

    ``render(ix, iy, altitude_m=, heading_rad=, speed_mps=)`` -> (tile_px, tile_px, 3) uint8 (module doc).
    """

    def __init__(
        self,
        photo: PhotoMosaic,
        topic_map: TopicMap,
        *,
        seed: int = 0,
        tile_px: int = 32,
        config=None,
        view_cells: float = 1.0,
    ) -> None:
        from corobot.sim.world.camera_config import CameraConfig
        from corobot.sim.world.underwater import Optics

        tile_px = operator.index(tile_px)
        if not 4 <= tile_px <= 1024:
            raise ValueError(f"tile_px must be in [4, 1024], got {tile_px}")
        if topic_map.shape != photo.shape:
            raise MapError(f"photo grid {photo.shape} and topic map {topic_map.shape} differ")
        self.config = CameraConfig() if config is None else config
        self.config.validate()
        self.photo, self.topic_map = photo, topic_map
        self.seed, self.tile_px, self.view_cells = int(seed), tile_px, float(view_cells)
        self.optics = Optics(self.config, tile_px)
        h = (tile_px - 1) / 2
        rows, cols = np.indices((tile_px, tile_px))
        self._dr, self._dc = (rows - h).ravel(), (cols - h).ravel()
        self._filtered: dict[float, np.ndarray] = {}
        self._lock = threading.Lock()

    def _source(self, step: float) -> np.ndarray:
        """The mosaic as float32, low-passed for a sampling step of ``step`` mosaic pixels per tile pixel."""
        key = round(step, 3)
        img = self._filtered.get(key)
        if img is None:
            img = self.photo.rgb.astype(np.float32)
            if step > 1:
                s = (step - 1) / 2
                img = ndimage.gaussian_filter(img, sigma=(s, s, 0), mode="reflect")
            with self._lock:
                self._filtered[key] = img
        return img

    def sample_coordinates(
        self, ix: int, iy: int, *, altitude_m: float | None = None, heading_rad: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Mosaic (row, col) coordinates of the tile's pixels, each (tile_px * tile_px,), row-major."""
        a = self.config.altitude_m if altitude_m is None else float(altitude_m)
        step = self.view_cells * self.photo.cell_px / self.tile_px * a / self.config.altitude_m
        r0, c0 = self.photo.centre_px(ix, iy)
        cos, sin = math.cos(heading_rad) * step, math.sin(heading_rad) * step
        # image up is the direction of travel, right is starboard (NED heading, clockwise from north)
        return r0 + cos * self._dr + sin * self._dc, c0 - sin * self._dr + cos * self._dc

    def albedo(self, ix: int, iy: int, *, altitude_m: float | None = None, heading_rad: float = 0.0) -> np.ndarray:
        """(tile_px, tile_px, 3) float sRGB 0..255: the mosaic crop the camera looks at."""
        ix, iy = self._check_cell(ix, iy)
        a = self._altitude(altitude_m)
        step = self.view_cells * self.photo.cell_px / self.tile_px * a / self.config.altitude_m
        img = self._source(step)
        rows, cols = self.sample_coordinates(ix, iy, altitude_m=a, heading_rad=heading_rad)
        out = np.empty((rows.size, 3))
        for ch in range(3):
            out[:, ch] = ndimage.map_coordinates(img[..., ch], [rows, cols], order=1, mode="mirror")
        return out.reshape(self.tile_px, self.tile_px, 3)

    def render(
        self, ix: int, iy: int, *, altitude_m: float | None = None, heading_rad: float = 0.0, speed_mps: float = 0.0
    ) -> np.ndarray:
        ix, iy = self._check_cell(ix, iy)
        a = self._altitude(altitude_m)
        heading_rad, speed_mps = float(heading_rad), float(speed_mps)
        if not (math.isfinite(heading_rad) and math.isfinite(speed_mps)):
            raise ValueError(f"heading_rad and speed_mps must be finite, got {heading_rad!r}, {speed_mps!r}")
        albedo = self.albedo(ix, iy, altitude_m=a, heading_rad=heading_rad)
        if self.config.plain_optics:
            return np.clip(np.rint(albedo), 0, 255).astype(np.uint8)
        rng = np.random.default_rng([self.seed, 4, ix, iy]) if self.config.noise else None
        return self.optics.form(albedo, altitude_m=a, speed_mps=speed_mps, rng=rng)

    def _check_cell(self, ix, iy) -> tuple[int, int]:
        try:
            if isinstance(ix, bool) or isinstance(iy, bool):
                raise TypeError
            ix, iy = operator.index(ix), operator.index(iy)
        except TypeError:
            raise ValueError(f"cell indices must be integers, got ({ix!r}, {iy!r})") from None
        nx, ny = self.photo.shape
        if not (0 <= ix < nx and 0 <= iy < ny):
            raise ValueError(f"cell ({ix}, {iy}) is outside the {nx}x{ny} map")
        return ix, iy

    def _altitude(self, altitude_m) -> float:
        a = self.config.altitude_m if altitude_m is None else altitude_m
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not (math.isfinite(a) and a > 0):
            raise ConfigError("altitude_m", f"must be a finite number > 0 (metres above the seabed), got {a!r}")
        return float(a)


def world_camera(world_file, *, tile_px: int = 32, config=None, seed: int | None = None):
    """The camera of a :class:`sim.world.world_file.WorldFile`: a :class:`PhotoCamera` over its mosaic when it
    has one, else the procedural/photo-texture :class:`sim.world.camera.Camera`."""
    config = world_file.camera if config is None else config
    seed = world_file.camera_seed if seed is None else seed
    if getattr(world_file, "photo", None) is not None:
        return PhotoCamera(
            world_file.photo,
            world_file.topic_map,
            seed=seed,
            tile_px=tile_px,
            config=config,
            view_cells=world_file.photo_view_cells,
        )
    from corobot.sim.world.camera import Camera

    return Camera(world_file.topic_map, seed=seed, tile_px=tile_px, config=config)
