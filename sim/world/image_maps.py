"""Topic maps from images: the paper's real-photo experiment and user map files.

Theory of operation
-------------------
*Real-image map* (:func:`real_image_topic_map`): the paper's second experiment
derives topics from a real photograph. We use ``china.jpg``, which ships
inside scikit-learn (no download, no disk cache). The photo is centre-cropped
to the grid's aspect ratio and resampled to ``PX_PER_CELL`` pixels per cell;
each cell gets colour features (mean Y, Cb, Cr: a cheap perceptual-ish space
Pillow converts to natively) and a texture feature (mean gradient energy of
Y within the cell), each lightly blurred over neighbouring cells so clusters
are spatially coherent. KMeans groups the cells into ``n_topics`` clusters;
hard labels become smooth distributions by blurring each topic's one-hot
indicator with a Gaussian and renormalising.

*User maps* (:func:`load_topic_map`): ``.npy``/``.npz`` distributions or
integer labels, or a lossless label image (each distinct colour one class).
See ``docs/map-formats.md``.

Orientation: arrays are ``[ix, iy]`` (north index, east index). Images are
drawn north-up, east-right, so image row ``r`` is ``ix = nx - 1 - r`` and
column ``c`` is ``iy = c``; ``imshow(z[..., k], origin="lower")`` shows the
map as the image looked. ``.npy``/``.npz`` arrays are taken as ``[ix, iy]``
directly.

Invariants: every function returns a validated :class:`~sim.world.maps.TopicMap`
or raises :class:`~shared.errors.MapError` naming the file and the problem.
Nothing here is random except KMeans, seeded by ``seed``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from corobot.shared.errors import MapError
from corobot.sim.world.maps import TopicMap

PX_PER_CELL = 4
MAX_IMAGE_CLASSES = 64  # more distinct colours than this is a photo, not labels
IMAGE_EXTS = {".png", ".bmp", ".tif", ".tiff", ".gif"}
JPEG_EXTS = {".jpg", ".jpeg"}

__all__ = ["gaussian_blur_cells", "labels_to_topic_map", "load_topic_map", "real_image_topic_map"]


def gaussian_blur_cells(field: np.ndarray, sigma_cells: float) -> np.ndarray:
    """Blur ``field`` (nx, ny, ...) over axes 0 and 1 with a Gaussian of ``sigma_cells``.

    Separable, kernel truncated at 3 sigma, symmetric (mirror) edges so edge
    cells are not pulled towards zero. Returns float64; ``sigma_cells <= 0``
    returns an unblurred copy. Equal to ``scipy.ndimage.gaussian_filter(field,
    sigma, mode="reflect", radius=ceil(3 sigma), axes=(0, 1))`` within 1 ulp
    (the tests hold it to that), but kept as this loop: scipy sums the kernel
    in another order, and the last bit of the photo map's topics steers the
    planner, so scipy's blur would change the study's photo-map rollouts
    (1 in 60 at period 1) -- the default worlds must stay bit for bit.
    """
    out = np.array(field, dtype=np.float64, copy=True)
    if sigma_cells <= 0:
        return out
    radius = max(1, int(np.ceil(3 * sigma_cells)))
    offsets = np.arange(-radius, radius + 1)
    kernel = np.exp(-0.5 * (offsets / sigma_cells) ** 2)
    kernel /= kernel.sum()
    for axis in (0, 1):
        n = out.shape[axis]
        pad = [(0, 0)] * out.ndim
        pad[axis] = (radius, radius)
        padded = np.pad(out, pad, mode="symmetric")
        acc = np.zeros_like(out)
        for j, kj in enumerate(kernel):
            acc += kj * np.take(padded, np.arange(j, j + n), axis=axis)
        out = acc
    return out


def _resize_nearest(arr: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resample of arr (nx, ny, ...) to size (cell centres map to source cells)."""
    nx, ny = (int(v) for v in size)
    if nx < 2 or ny < 2:
        raise MapError(f"size must be at least (2, 2), got {size}")
    rows = np.minimum(((np.arange(nx) + 0.5) * arr.shape[0] / nx).astype(int), arr.shape[0] - 1)
    cols = np.minimum(((np.arange(ny) + 0.5) * arr.shape[1] / ny).astype(int), arr.shape[1] - 1)
    return arr[rows][:, cols]


def _finish(z: np.ndarray, size, smoothing_cells: float, name: str) -> TopicMap:
    if size is not None:
        z = _resize_nearest(z, size)
    if smoothing_cells > 0:
        z = gaussian_blur_cells(z, smoothing_cells)
        z /= z.sum(axis=2, keepdims=True)
    return TopicMap(z, name=name)


def _labels_to_onehot(labels: np.ndarray, what: str) -> np.ndarray:
    """(nx, ny) integer labels -> (nx, ny, n_classes) one-hot float64, classes in sorted label order."""
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise MapError(f"{what}: labels must be 2-D (nx, ny), got shape {labels.shape}")
    if labels.dtype.kind == "f":
        if not np.all(np.isfinite(labels)) or not np.all(labels == np.round(labels)):
            raise MapError(f"{what}: 2-D label array holds non-integer values; expected integer class labels")
        labels = labels.astype(np.int64)
    elif labels.dtype.kind not in "iub":
        raise MapError(f"{what}: labels must be integers, got dtype {labels.dtype}")
    values, index = np.unique(labels, return_inverse=True)
    if len(values) < 2:
        raise MapError(f"{what}: only one class ({values[0]}) in the labels; a topic map needs at least 2")
    return np.eye(len(values))[index.reshape(labels.shape)]


def labels_to_topic_map(
    labels: np.ndarray,
    *,
    size: tuple[int, int] | None = None,
    smoothing_cells: float = 0.0,
    name: str = "labels",
) -> TopicMap:
    """Integer class labels (nx, ny) -> one-hot topic map, optionally resized and smoothed.

    Each distinct label value is one topic, numbered in sorted order of the
    values (labels {3, 7, 9} become topics 0, 1, 2). Resizing is nearest
    neighbour (before smoothing), so no label is invented by interpolation.
    """
    return _finish(_labels_to_onehot(labels, name), size, smoothing_cells, name)


# --- the paper's real-image map ----------------------------------------------------


def _centre_crop_to_aspect(img, nx: int, ny: int):
    w, h = img.size
    target = ny / nx  # width / height
    if w / h > target:
        new_w = int(round(h * target))
        left = (w - new_w) // 2
        return img.crop((left, 0, left + new_w, h))
    new_h = int(round(w / target))
    top = (h - new_h) // 2
    return img.crop((0, top, w, top + new_h))


def _cell_features(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(n_cells, 4) standardised features [Y, Cb, Cr, texture], rows in [ix, iy] order."""
    from PIL import Image

    nx, ny = size
    img = _centre_crop_to_aspect(Image.fromarray(rgb), nx, ny)
    img = img.resize((ny * PX_PER_CELL, nx * PX_PER_CELL), Image.Resampling.BOX)
    ycc = np.asarray(img.convert("YCbCr"), dtype=np.float64)[::-1]  # north-up: flip rows
    blocks = ycc.reshape(nx, PX_PER_CELL, ny, PX_PER_CELL, 3)
    colour = blocks.mean(axis=(1, 3))  # (nx, ny, 3)
    y = ycc[..., 0]
    gx = np.diff(y, axis=1, append=y[:, -1:])
    gy = np.diff(y, axis=0, append=y[-1:, :])
    energy = (gx**2 + gy**2).reshape(nx, PX_PER_CELL, ny, PX_PER_CELL).mean(axis=(1, 3))
    # log: gradient energy is heavy-tailed; without it a few edges own a cluster.
    texture = np.log1p(energy)[..., None]
    feats = gaussian_blur_cells(np.concatenate([colour, texture], axis=2), 1.0)
    flat = feats.reshape(nx * ny, -1)
    return (flat - flat.mean(axis=0)) / (flat.std(axis=0) + 1e-9)


def real_image_topic_map(
    *,
    n_topics: int = 8,
    size: tuple[int, int] = (100, 100),
    seed: int = 0,
    smoothing_cells: float = 1.5,
) -> TopicMap:
    """Topic map ``"china-photo"`` (nx, ny, n_topics) from scikit-learn's bundled photo.

    KMeans(``random_state=seed``) on per-cell colour + texture features, then
    each topic's indicator blurred with a Gaussian of ``smoothing_cells``
    (1.5 cells: boundaries get a 2-4 cell mixed band, interiors stay nearly
    pure) and renormalised. Deterministic for given arguments; repeated calls
    in one process return the same (read-only) object.
    """
    nx, ny = (int(v) for v in size)
    if nx < 2 or ny < 2:
        raise MapError(f"real_image_topic_map: size must be at least (2, 2), got {size}")
    if not 2 <= n_topics <= nx * ny:
        raise MapError(f"real_image_topic_map: n_topics must be in [2, {nx * ny}], got {n_topics}")
    return _real_image_topic_map(int(n_topics), nx, ny, int(seed), float(smoothing_cells))


@lru_cache(maxsize=8)  # in memory only: the result is immutable and a sweep asks for it per map
def _real_image_topic_map(n_topics: int, nx: int, ny: int, seed: int, smoothing_cells: float) -> TopicMap:
    from sklearn.cluster import KMeans
    from sklearn.datasets import load_sample_image

    feats = _cell_features(load_sample_image("china.jpg"), (nx, ny))
    km = KMeans(n_clusters=n_topics, random_state=seed, n_init=4).fit(feats)
    onehot = np.eye(n_topics)[km.labels_.reshape(nx, ny)]
    return _finish(onehot, None, smoothing_cells, "china-photo")


# --- user map files -----------------------------------------------------------------


def _from_array(arr: np.ndarray, path: Path, what: str, size, smoothing_cells, name) -> TopicMap:
    if arr.ndim == 3:
        # Validate first so errors name the file, then resample/smooth.
        TopicMap(arr, name=f"{path} ({what})")
        return _finish(np.asarray(arr, dtype=np.float64), size, smoothing_cells, name)
    if arr.ndim == 2:
        return _finish(_labels_to_onehot(arr, f"{path} ({what})"), size, smoothing_cells, name)
    raise MapError(
        f"{path}: {what} must be (nx, ny, n_topics) distributions or (nx, ny) integer labels, got shape {arr.shape}"
    )


def _load_npz(path: Path, size, smoothing_cells, name) -> TopicMap:
    with np.load(path, allow_pickle=False) as data:
        keys = sorted(data.files)
        if "z" in keys:
            arr = data["z"]
            if arr.ndim != 3:
                raise MapError(f"{path}: key 'z' must be (nx, ny, n_topics) distributions, got shape {arr.shape}")
            return _from_array(arr, path, "key 'z'", size, smoothing_cells, name)
        if "labels" in keys:
            arr = data["labels"]
            if arr.ndim != 2:
                raise MapError(f"{path}: key 'labels' must be (nx, ny) integer labels, got shape {arr.shape}")
            return _from_array(arr, path, "key 'labels'", size, smoothing_cells, name)
    raise MapError(f"{path}: .npz needs key 'z' (distributions) or 'labels' (integer labels); found keys {keys}")


def _load_label_image(path: Path, size, smoothing_cells, name) -> TopicMap:
    from PIL import Image

    with Image.open(path) as img:
        if img.format == "JPEG":
            raise MapError(f"{path}: file is JPEG data despite its extension; {_JPEG_WHY}")
        img.seek(0)  # first frame of a GIF / multi-page TIFF
        if img.mode in ("L", "I", "I;16", "I;16L", "I;16B", "F"):
            labels = np.asarray(img)  # grey levels are class ids (e.g. 16-bit label TIFFs)
        else:
            rgb = np.asarray(img.convert("RGB")).astype(np.uint32)
            labels = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
    n_classes = len(np.unique(labels))
    if n_classes > MAX_IMAGE_CLASSES:
        raise MapError(
            f"{path}: {n_classes} distinct colours (limit {MAX_IMAGE_CLASSES}); this looks like a photograph, "
            "not a label image. Paint each class in one flat colour with anti-aliasing off."
        )
    return _finish(_labels_to_onehot(labels[::-1], str(path)), size, smoothing_cells, name)


_JPEG_WHY = (
    "JPEG is lossy: its artefacts blend neighbouring label colours into many new ones, so classes "
    "cannot be recovered. Save the label image as PNG (or TIFF/BMP/GIF)."
)


def load_topic_map(
    path: str | Path,
    *,
    size: tuple[int, int] | None = None,
    smoothing_cells: float = 0.0,
    name: str | None = None,
) -> TopicMap:
    """Load a user map file (``.npy``, ``.npz``, ``.png``, ``.bmp``, ``.tif(f)``, ``.gif``).

    ``size``: optional (nx, ny) nearest-neighbour resample. ``smoothing_cells``:
    optional Gaussian blur (sigma, cells) then renormalisation, so label maps
    get mixed boundaries. ``name`` defaults to the file's stem. Colour classes
    in images are numbered in sorted order of ``(R << 16) | (G << 8) | B``.
    """
    path = Path(path)
    name = name if name is not None else path.stem
    ext = path.suffix.lower()
    if ext in JPEG_EXTS:
        raise MapError(f"{path}: JPEG label images are not accepted; {_JPEG_WHY}")
    if ext not in IMAGE_EXTS | {".npy", ".npz"}:
        supported = ", ".join(sorted(IMAGE_EXTS | {".npy", ".npz"}))
        raise MapError(f"{path}: unknown map file extension {ext or '(none)'!r}; supported: {supported}")
    if not path.is_file():
        raise MapError(f"{path}: map file not found" if not path.exists() else f"{path}: not a regular file")
    try:
        if ext == ".npy":
            arr = np.load(path, allow_pickle=False)
            return _from_array(arr, path, "array", size, smoothing_cells, name)
        if ext == ".npz":
            return _load_npz(path, size, smoothing_cells, name)
        return _load_label_image(path, size, smoothing_cells, name)
    except MapError as exc:
        if str(path) in str(exc):
            raise
        raise MapError(f"{path}: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - any reader failure means an unreadable file
        raise MapError(f"{path}: cannot read map file ({type(exc).__name__}: {exc})") from None
