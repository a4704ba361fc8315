"""World files: the one simulated world every process of a rehearsal shares.

Theory of operation
-------------------
A rehearsal runs the simulator, the vehicle and the topside as separate
processes. They must agree on the world bit for bit: the simulator's camera
renders it, the vehicle's oracle observation model knows ``Z(x)`` (the paper's
setting), and the topside's scripted oracle operator labels by the hidden
interest map. So the simulator builds (or loads) the world once and writes it
to a ``.npz`` *world file*; the other processes read that file instead of
re-deriving the world from a spec.

World specs (:func:`parse_world_spec`, the ``corobot sim --world`` text)::

    voronoi:SEED[,size=N|NXxNY][,topics=D][,regions=R]
        voronoi_topic_map(SEED, size, n_topics=D, n_regions=R), make_world(seed=SEED)
        (defaults: 100x100 cells, 8 topics, 30 regions)
    image:SEED[,size=N|NXxNY][,topics=D]
        real_image_topic_map(size, n_topics=D, seed=0), make_world(seed=SEED):
        one fixed photo map (KMeans seed 0); SEED draws the operator's interest
    file:PATH[:SEED][,size=N|NXxNY]
        load_topic_map(PATH, size), make_world(seed=SEED) (SEED defaults to 0)
    photo:MOSAIC[:SEED],mask=MASK|kmeans:K[,interesting=C1+C2][,min_share=F][,cell_px=P|size=N|NXxNY][,view=V]
        a world from a photograph (sim.world.photo_world): topics are the mask's classes, the camera
        serves crops of the mosaic; SEED draws the interest when no interesting= rule is given

Options follow the first comma and may come in any order; each at most once.
A path containing a comma is fine as long as the text after it does not look
like ``size=`` / ``topics=`` / ``regions=``.

World file keys
---------------
The keys, their dtypes and shapes are the contract written down once, in
:mod:`shared.world_file` (whose :func:`~shared.world_file.read_world` every
process reads with); ``save_world`` writes them and ``load_world`` wraps what
``read_world`` returns in the sim's types (``camera_json`` holds
``dataclasses.asdict(CameraConfig)``, :mod:`sim.world.camera_config`; absent:
``CameraConfig()``, the procedural camera).

A photo world's camera settings (water, lamps, altitude, noise, JPEG) apply on top of the mosaic;
its ``textures`` setting does not (the mosaic is the seabed).

Arrays are indexed ``[ix, iy]``: ``ix`` = north cell index, ``iy`` = east.
The file is written atomically (temporary file in the same folder, then
``os.replace``), so a reader never sees half a world. ``allow_pickle`` is off
both ways: the file is plain arrays.

Geometry (every process uses these helpers, from :mod:`shared.world_file`, never its own arithmetic)
---------------------------------------------------------------------
Cell ``(ix, iy)`` is centred at local NED ``(north_m, east_m) = (ix * c,
iy * c)`` with ``c = cell_size_m`` (:func:`ned_of`). A position lies in cell
``(round(north_m / c), round(east_m / c))`` (:func:`cell_of`; Python's
``round``, so an exact half goes to the even cell). Cell ``(0, 0)`` is at the
NED origin; the map covers ``-c/2 <= north_m < (nx - 1/2) c`` (likewise east)
and a cell outside ``0 <= ix < nx, 0 <= iy < ny`` is outside the map.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from corobot.shared.errors import ConfigError, MapError
from corobot.shared.world_file import (
    FORMAT_VERSION,
    PHOTO_FORMAT_VERSION,
    REQUIRED_KEYS,
    cell_of,
    centre_cell,
    check_cell_size,
    in_map,
    ned_of,
    read_world,
)
from corobot.sim.world.camera_config import CameraConfig
from corobot.sim.world.maps import TopicMap, World, make_world
from corobot.sim.world.photo_world import PhotoMosaic

SPEC_FORMS = (
    "voronoi:SEED[,size=N|NXxNY][,topics=D][,regions=R]",
    "image:SEED[,size=N|NXxNY][,topics=D]",
    "file:PATH[:SEED][,size=N|NXxNY]",
    "photo:MOSAIC[:SEED],mask=MASK|kmeans:K[,interesting=C1+C2][,cell_px=P|size=N]",
    "PATH.npz (a saved world file)",
)

__all__ = [
    "FORMAT_VERSION",
    "REQUIRED_KEYS",
    "SPEC_FORMS",
    "WorldFile",
    "cell_of",
    "centre_cell",
    "in_map",
    "load_world",
    "ned_of",
    "parse_world_spec",
    "resolve_world",
    "save_world",
]


# -- the file -----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class WorldFile:
    """A world plus how it sits in metres and how the sim's camera draws it."""

    world: World
    cell_size_m: float = 1.0
    camera_seed: int = 0
    name: str = "world"
    camera: CameraConfig = field(default_factory=CameraConfig)  # how the sim's camera draws it
    photo: PhotoMosaic | None = None  # a photo world's mosaic (the camera serves crops of it)
    photo_view_cells: float = 1.0  # a photo world's camera footprint, cells a side

    def __post_init__(self) -> None:
        object.__setattr__(self, "cell_size_m", check_cell_size(self.cell_size_m))
        object.__setattr__(self, "camera_seed", int(self.camera_seed))
        if not isinstance(self.camera, CameraConfig):
            raise TypeError(f"camera must be a CameraConfig, got {type(self.camera).__name__}")

    @property
    def topic_map(self) -> TopicMap:
        return self.world.topic_map

    @property
    def shape(self) -> tuple[int, int]:
        """``(nx, ny)`` in cells."""
        return self.world.shape

    def cell_of(self, north_m: float, east_m: float) -> tuple[int, int]:
        return cell_of(north_m, east_m, self.cell_size_m)

    def ned_of(self, ix: int, iy: int) -> tuple[float, float]:
        return ned_of(ix, iy, self.cell_size_m)

    def in_map(self, ix: int, iy: int) -> bool:
        return in_map(ix, iy, self.shape)

    def centre_ned(self) -> tuple[float, float]:
        """NED metres of the centre cell."""
        return self.ned_of(*centre_cell(self.shape))


def save_world(
    path: str | os.PathLike,
    world: World,
    *,
    cell_size_m: float,
    camera_seed: int = 0,
    name: str | None = None,
    camera: CameraConfig | None = None,
    photo: PhotoMosaic | None = None,
    photo_view_cells: float = 1.0,
) -> Path:
    """Write ``world`` as a world file (keys in the module doc), atomically. Returns the path.

    ``name`` defaults to the topic map's name. ``camera`` is stored as
    ``camera_json`` (None: no key, which reads back as the procedural camera).
    ``photo`` (a photo world's mosaic) adds the photo_* keys and makes the file format_version 2.
    The parent folder is created if
    missing. ``np.savez`` is given an open file, so no ``.npz`` is appended to
    ``path`` behind the caller's back.
    """
    path = Path(path)
    c = check_cell_size(cell_size_m)
    arrays: dict[str, Any] = {  # key -> the array np.savez stores under it
        "topic_z": np.asarray(world.topic_map.z, dtype=np.float64),
        "interest": np.asarray(world.interest, dtype=bool),
        "profile": np.asarray(world.profile, dtype=np.float64),
        "cell_size_m": np.float64(c),
        "camera_seed": np.int64(int(camera_seed)),
        "name": np.str_(world.topic_map.name if name is None else str(name)),
        "format_version": np.int64(FORMAT_VERSION),
    }
    if camera is not None:
        camera.validate()
        arrays["camera_json"] = np.str_(camera.to_json())
    if photo is not None:
        if photo.shape != world.shape:
            raise MapError(f"photo grid {photo.shape} and world {world.shape} differ")
        arrays.update(
            photo_rgb=np.asarray(photo.rgb, dtype=np.uint8),
            photo_cell_px=np.int64(photo.cell_px),
            photo_class_ids=np.asarray(photo.class_ids, dtype=np.int64),
            photo_view_cells=np.float64(photo_view_cells),
            format_version=np.int64(PHOTO_FORMAT_VERSION),
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def load_world(path: str | os.PathLike) -> WorldFile:
    """Read a world file (:func:`shared.world_file.read_world`) into the sim's types. Raises
    :class:`MapError` naming the file and the missing key or bad value."""
    path = Path(path)
    arrays = read_world(path, with_photo=True)
    try:
        topic_map = TopicMap(arrays.topic_z, name=arrays.name)
        world = World(topic_map=topic_map, profile=arrays.profile, interest=arrays.interest)
    except MapError as exc:
        raise MapError(f"{path}: {exc}") from None
    camera = CameraConfig()
    if arrays.camera_json is not None:
        try:
            camera = CameraConfig.from_json(arrays.camera_json)
        except ConfigError as exc:
            raise MapError(f"{path}: key 'camera_json' holds a bad camera setting: {exc}") from None
    photo = None
    # read_world gives a photo world's keys all together or none; testing the three says so to mypy
    if arrays.photo_rgb is not None and arrays.photo_cell_px is not None and arrays.photo_class_ids is not None:
        photo = PhotoMosaic(rgb=arrays.photo_rgb, cell_px=arrays.photo_cell_px, class_ids=arrays.photo_class_ids)
    return WorldFile(
        world=world,
        cell_size_m=arrays.cell_size_m,
        camera_seed=arrays.camera_seed,
        name=arrays.name,
        camera=camera,
        photo=photo,
        photo_view_cells=arrays.photo_view_cells,
    )


# -- specs --------------------------------------------------------------------------------

_OPTION = re.compile(r"^(size|topics|regions)=(.*)$")
_ALLOWED = {"voronoi": {"size", "topics", "regions"}, "image": {"size", "topics"}, "file": {"size"}}


def _bad(spec: str, problem: str) -> ConfigError:
    return ConfigError("world", f"{problem} in {spec!r}; accepted forms: {'; '.join(SPEC_FORMS)}")


def _int(spec: str, what: str, text: str, minimum: int) -> int:
    try:
        value = int(text.strip())
    except ValueError:
        raise _bad(spec, f"{what} must be a whole number, got {text!r}") from None
    if value < minimum:
        raise _bad(spec, f"{what} must be >= {minimum}, got {value}")
    return value


def _size(spec: str, text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    if len(parts) == 1:
        n = _int(spec, "size", parts[0], 2)
        return n, n
    if len(parts) == 2:
        return _int(spec, "size (north cells)", parts[0], 2), _int(spec, "size (east cells)", parts[1], 2)
    raise _bad(spec, f"size must be N or NXxNY, got {text!r}")


def parse_world_spec(spec: str) -> World:
    """A world spec (forms in the module doc) -> :class:`World`. Bad spec -> ConfigError("world", ...).

    Problems inside a map file (missing, wrong shape) raise MapError from the loader.
    The topic map's name is the spec text, stripped.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise _bad(str(spec), "empty world spec")
    text = spec.strip()
    kind, sep, rest = text.partition(":")
    kind = kind.lower()
    if kind == "photo" and sep:
        from corobot.sim.world.photo_world import load_photo_world

        return load_photo_world(text, name=text).world
    if not sep or kind not in _ALLOWED:
        raise _bad(text, f"unknown world kind {kind!r}" if sep else "no KIND: prefix")
    # Options: trailing comma-separated key=value pieces (so a path may hold commas).
    pieces = rest.split(",")
    options: dict[str, str] = {}
    while len(pieces) > 1:
        m = _OPTION.match(pieces[-1].strip())
        if m is None:
            if kind != "file":
                raise _bad(
                    text,
                    f"unknown option {pieces[-1].strip()!r} (options: "
                    f"{', '.join(k + '=' for k in sorted(_ALLOWED[kind]))})",
                )
            break
        key, value = m.group(1), m.group(2)
        if key not in _ALLOWED[kind]:
            raise _bad(
                text,
                f"option {key}= does not apply to {kind}: worlds (options: "
                f"{', '.join(k + '=' for k in sorted(_ALLOWED[kind])) or 'none'})",
            )
        if key in options:
            raise _bad(text, f"option {key}= given twice")
        options[key] = value
        pieces.pop()
    head = ",".join(pieces).strip()
    size = _size(text, options["size"]) if "size" in options else None

    if kind == "file":
        path, seed = head, 0
        base, colon, last = head.rpartition(":")
        if colon and re.fullmatch(r"-?\d+", last.strip()):
            path, seed = base, _int(text, "SEED", last, 0)
        if not path:
            raise _bad(text, "no PATH")
        from corobot.sim.world.image_maps import load_topic_map

        topic_map = load_topic_map(path, size=size, name=text)
        return make_world(topic_map, seed=seed)

    if not head:
        raise _bad(text, "no SEED")
    seed = _int(text, "SEED", head, 0)
    n_topics = _int(text, "topics", options["topics"], 2) if "topics" in options else 8
    try:
        if kind == "voronoi":
            from corobot.sim.world.maps import voronoi_topic_map

            kwargs: dict[str, Any] = {"size": size or (100, 100), "n_topics": n_topics}
            if "regions" in options:
                kwargs["n_regions"] = _int(text, "regions", options["regions"], 1)
            topic_map = voronoi_topic_map(seed, **kwargs)
        else:
            from corobot.sim.world.image_maps import real_image_topic_map

            topic_map = real_image_topic_map(n_topics=n_topics, size=size or (100, 100), seed=0)
    except MapError as exc:
        raise _bad(text, str(exc)) from None
    topic_map = TopicMap(topic_map.z, name=text)
    return make_world(topic_map, seed=seed)


def resolve_world(
    text: str, *, cell_size_m: float | None = None, camera_seed: int | None = None, camera: CameraConfig | None = None
) -> WorldFile:
    """``--world`` text -> :class:`WorldFile`: a path ending in ``.npz`` is loaded, anything else is a spec.

    For a spec, ``cell_size_m`` defaults to 1.0, ``camera_seed`` to 0 and
    ``camera`` to the procedural ``CameraConfig()``. For a loaded file the
    file's geometry and seed hold; passing a different one raises ConfigError
    (the vehicle and topside read the file, so the simulator must not silently
    disagree with it). ``camera`` does replace a loaded file's camera: only the
    simulator renders, so how it draws is its own setting.
    """
    if text.strip().lower().endswith(".npz") and not text.strip().lower().startswith("file:"):
        wf = load_world(text.strip())
        if cell_size_m is not None and not math.isclose(float(cell_size_m), wf.cell_size_m):
            raise ConfigError(
                "cell_size_m",
                f"{text} says {wf.cell_size_m:g} m; drop the setting or re-save the world with the size you want",
            )
        if camera_seed is not None and int(camera_seed) != wf.camera_seed:
            raise ConfigError(
                "camera_seed",
                f"{text} says {wf.camera_seed}; drop the setting or re-save the world with the seed you want",
            )
        if camera is not None:
            wf = dataclasses.replace(wf, camera=camera)
        return wf
    if text.strip().lower().startswith("photo:"):
        from corobot.sim.world.photo_world import load_photo_world

        pw = load_photo_world(text.strip(), name=text.strip())
        return WorldFile(
            world=pw.world,
            cell_size_m=1.0 if cell_size_m is None else cell_size_m,
            camera_seed=0 if camera_seed is None else camera_seed,
            name=pw.world.topic_map.name,
            camera=CameraConfig() if camera is None else camera,
            photo=pw.photo,
            photo_view_cells=pw.spec.view_cells,
        )
    world = parse_world_spec(text)
    return WorldFile(
        world=world,
        cell_size_m=1.0 if cell_size_m is None else cell_size_m,
        camera_seed=0 if camera_seed is None else camera_seed,
        name=world.topic_map.name,
        camera=CameraConfig() if camera is None else camera,
    )
