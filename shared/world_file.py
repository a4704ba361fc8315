"""The world file's contract, read in one place: every process that opens a world file comes here.

Theory of operation: ``corobot sim`` writes the rehearsal's world once as an ``.npz`` (keys below, written by
:func:`sim.world.world_file.save_world`); the vehicle (the oracle's topic map), the station's scripted
operators (the hidden interest map) and the console (the map's geometry) read it back. This module is that
reader, with numpy alone, so ``vehicle`` and ``topside`` need nothing from ``sim``: :func:`read_world`
checks every key's presence, dtype and shape and returns plain arrays, or raises one :class:`MapError`
naming the file and the key. :func:`read_npz` is the ``.npz`` opener under it (also the prior-map reader's).
The grid geometry every process shares (cell centres, which cell a position lies in) is
:mod:`shared.grid`'s, re-exported here.

============== =================== ===========================================
key            dtype, shape        meaning
============== =================== ===========================================
topic_z        float64 (nx, ny, d) ``Z(x)``: topic distribution of each cell
interest       bool (nx, ny)       ground-truth interest label of each cell
profile        float64 (d,)        ``p_k`` = P(pure topic k is interesting)
cell_size_m    float64 ()          side of a cell in metres (> 0)
camera_seed    int64 ()            the sim camera's seed
name           str ()              human-readable name (e.g. the spec)
format_version int64 ()            1, or 2 when the photo keys below are present (so a reader
                                   that knows only version 1 refuses a photo world rather than
                                   rendering it with procedural textures); a reader refuses
                                   versions it does not know
camera_json    str ()              optional: the sim camera's settings (JSON)
photo_rgb      uint8 (nx*P, ny*P, 3) version 2: the mosaic of a photo world, north-up image rows
                                   (row 0 the north edge), cropped to the grid
photo_cell_px  int64 ()            version 2: P, mosaic pixels per cell side
photo_class_ids int64 (d,)         version 2: the mask class id of each topic
photo_view_cells float64 ()        version 2: the camera's footprint side in cells at its altitude
============== =================== ===========================================

Only the simulator's camera needs the mosaic: :func:`read_world` leaves ``photo_rgb`` unread unless
asked (``with_photo=True``), so the vehicle and the station never load it.

Geometry: arrays are indexed ``[ix, iy]`` (``ix`` north, ``iy`` east). Cell ``(ix, iy)`` is centred at
local NED ``(ix * c, iy * c)`` with ``c = cell_size_m`` (:func:`ned_of`); a position lies in cell
``(round(north_m / c), round(east_m / c))`` (:func:`cell_of`; Python's ``round``, an exact half to the even
cell); :mod:`shared.grid`. :class:`shared.survey.SurveyArea` is the same grid with an origin.
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from corobot.shared.errors import MapError
from corobot.shared.grid import cell_of, centre_cell, check_cell_size, in_map, ned_of

FORMAT_VERSION = 1
PHOTO_FORMAT_VERSION = 2  # a world file holding a photo mosaic (photo_* keys)
PHOTO_KEYS = ("photo_rgb", "photo_cell_px", "photo_class_ids", "photo_view_cells")
REQUIRED_KEYS = ("topic_z", "interest", "profile", "cell_size_m", "camera_seed", "name")

__all__ = [
    "FORMAT_VERSION",
    "PHOTO_FORMAT_VERSION",
    "PHOTO_KEYS",
    "REQUIRED_KEYS",
    "WorldArrays",
    "read_world",
    "read_npz",
    "check_cell_size",
    "cell_of",
    "ned_of",
    "in_map",
    "centre_cell",
]


# -- the file -----------------------------------------------------------------------------


def read_npz(path: str | Path, required: tuple[str, ...], what: str, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """Every array of a ``.npz`` file (no pickles), or a MapError naming the file and what is wrong.

    ``what`` names the kind of file in the message ("world file", "prior map file"); keys in ``skip`` are
    left unread (their names still count as found). A missing, empty,
    truncated or foreign file is a one-line error, never a traceback.
    """
    path = Path(path)
    if path.exists() and not path.is_file():
        raise MapError(f"{path}: not a regular file")
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise MapError(f"{path}: {what} not found") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise MapError(f"{path}: not a readable .npz {what} ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise MapError(f"{path}: a single .npy array, not a .npz {what} (keys {', '.join(required)})")
    try:
        with data:
            found = sorted(data.files)
            missing = [k for k in required if k not in found]
            if missing:
                raise MapError(
                    f"{path}: not a {what}: missing key {missing[0]!r}"
                    f"{' (and ' + ', '.join(map(repr, missing[1:])) + ')' if missing[1:] else ''}; "
                    f"found keys {found}"
                )
            return {k: (None if k in skip else np.array(data[k])) for k in found}
    except MapError:
        raise
    except Exception as exc:  # noqa: BLE001 - a bad member (BadZipFile, pickle refusal, bad dtype): unreadable
        raise MapError(f"{path}: not a readable .npz {what} ({type(exc).__name__}: {exc})") from None


@dataclass(frozen=True, eq=False)
class WorldArrays:
    """A world file's contents, checked (module docstring): plain arrays, nothing from ``sim``."""

    topic_z: np.ndarray  # float64 (nx, ny, d)
    interest: np.ndarray  # bool (nx, ny)
    profile: np.ndarray  # float64 (d,)
    cell_size_m: float
    camera_seed: int
    name: str
    camera_json: str | None  # None: the procedural camera
    # version 2 (photo worlds): photo_rgb is None unless read with_photo (module docstring)
    photo_rgb: np.ndarray | None = None
    photo_cell_px: int | None = None
    photo_class_ids: np.ndarray | None = None
    photo_view_cells: float = 1.0

    @property
    def shape(self) -> tuple[int, int]:
        """``(nx, ny)`` in cells."""
        return int(self.interest.shape[0]), int(self.interest.shape[1])


def read_world(path: str | Path, *, with_photo: bool = False) -> WorldArrays:
    """Read and check a world file. Raises :class:`MapError` naming the file and the missing key or bad value.

    ``with_photo``: also read and check a photo world's mosaic (``photo_rgb``; only the sim's camera needs it).
    """
    path = Path(path)
    arrays = read_npz(path, REQUIRED_KEYS, "world file", skip=() if with_photo else ("photo_rgb",))
    version = _scalar(arrays, "format_version", path, int) if "format_version" in arrays else FORMAT_VERSION
    if version not in (FORMAT_VERSION, PHOTO_FORMAT_VERSION):
        raise MapError(
            f"{path}: world file format_version {version}; this corobot reads versions "
            f"{FORMAT_VERSION} and {PHOTO_FORMAT_VERSION}"
        )
    has_photo = [k for k in PHOTO_KEYS if k in arrays]
    if version == FORMAT_VERSION and has_photo:
        raise MapError(
            f"{path}: world file format_version {version} with photo key {has_photo[0]!r}; "
            f"a photo world is version {PHOTO_FORMAT_VERSION}"
        )
    if version == PHOTO_FORMAT_VERSION and len(has_photo) < len(PHOTO_KEYS):
        missing = [k for k in PHOTO_KEYS if k not in arrays]
        raise MapError(f"{path}: world file format_version {version} (a photo world) lacks key {missing[0]!r}")
    cell_size_m = _scalar(arrays, "cell_size_m", path, float)
    if not (math.isfinite(cell_size_m) and cell_size_m > 0):
        raise MapError(f"{path}: key 'cell_size_m' must be a finite number > 0, got {cell_size_m!r}")
    interest, topic_z, profile = arrays["interest"], arrays["topic_z"], arrays["profile"]
    if topic_z.dtype.kind != "f" or topic_z.ndim != 3 or 0 in topic_z.shape:
        raise MapError(
            f"{path}: key 'topic_z' must be a non-empty float (nx, ny, d) array, got dtype "
            f"{topic_z.dtype}, shape {topic_z.shape}"
        )
    if not np.isfinite(topic_z).all():
        raise MapError(f"{path}: key 'topic_z' must be finite")
    if interest.dtype != np.bool_ or interest.ndim != 2:
        raise MapError(
            f"{path}: key 'interest' must be a bool (nx, ny) array, got dtype {interest.dtype}, shape {interest.shape}"
        )
    if interest.shape != topic_z.shape[:2]:
        raise MapError(
            f"{path}: interest map: expected shape {topic_z.shape[:2]} (the topic map's), got {interest.shape}"
        )
    if profile.dtype.kind not in "iuf" or profile.shape != topic_z.shape[2:]:
        raise MapError(
            f"{path}: key 'profile' must be {topic_z.shape[2]} numbers (one per topic), got dtype "
            f"{profile.dtype}, shape {profile.shape}"
        )
    camera_json = _scalar(arrays, "camera_json", path, str) if "camera_json" in arrays else None
    photo = {}
    if version == PHOTO_FORMAT_VERSION:
        photo = _photo(arrays, path, topic_z.shape)
    return WorldArrays(
        topic_z=topic_z.astype(np.float64, copy=False),
        interest=interest,
        profile=profile.astype(np.float64, copy=False),
        cell_size_m=cell_size_m,
        camera_seed=_scalar(arrays, "camera_seed", path, int),
        name=_scalar(arrays, "name", path, str),
        camera_json=camera_json,
        **photo,
    )


def _photo(arrays: dict, path: Path, z_shape: tuple[int, ...]) -> dict:
    """A version-2 file's photo keys, checked against the topic map's grid."""
    nx, ny, d = z_shape
    p = _scalar(arrays, "photo_cell_px", path, int)
    if p < 1:
        raise MapError(f"{path}: key 'photo_cell_px' must be >= 1, got {p}")
    ids = arrays["photo_class_ids"]
    if ids.dtype.kind not in "iu" or ids.shape != (d,):
        raise MapError(
            f"{path}: key 'photo_class_ids' must be {d} integers (one per topic), got dtype "
            f"{ids.dtype}, shape {ids.shape}"
        )
    view = _scalar(arrays, "photo_view_cells", path, float)
    if not (math.isfinite(view) and view > 0):
        raise MapError(f"{path}: key 'photo_view_cells' must be a finite number > 0, got {view!r}")
    rgb = arrays["photo_rgb"]
    if rgb is not None and (rgb.dtype != np.uint8 or rgb.shape != (nx * p, ny * p, 3)):
        raise MapError(
            f"{path}: key 'photo_rgb' must be uint8 ({nx * p}, {ny * p}, 3) (the grid at "
            f"{p} px a cell), got dtype {rgb.dtype}, shape {rgb.shape}"
        )
    return dict(photo_rgb=rgb, photo_cell_px=p, photo_class_ids=ids.astype(np.int64), photo_view_cells=view)


def _scalar(arrays: dict, key: str, path: Path, kind: type):
    arr = arrays[key]
    if arr.shape != ():
        raise MapError(f"{path}: key {key!r} must be a scalar, got shape {arr.shape}")
    value = arr.item()
    if kind is str:
        if not isinstance(value, str):
            raise MapError(f"{path}: key {key!r} must be a string, got dtype {arr.dtype}")
        return value
    if kind is int:
        if arr.dtype.kind not in "iu":
            raise MapError(f"{path}: key {key!r} must be an integer, got dtype {arr.dtype}")
        return int(value)
    if arr.dtype.kind not in "iuf":
        raise MapError(f"{path}: key {key!r} must be a number, got dtype {arr.dtype}")
    return float(value)
