"""The simulator's camera as a Zenoh queryable: "what does the vehicle see right now?"

Theory of operation
-------------------
The simulator process runs the autopilot loop (:class:`~sim.autopilot.server.SimServer`)
on one thread; after every step it calls ``on_state(SimState)``, and
:meth:`CameraNode.on_state` keeps the latest state. Zenoh runs the queryable
callback on its own thread: each query on
``topics.onboard_camera_image(mission)`` (``corobot/<m>/onboard/camera/image``)
takes the latest state, finds its cell with :func:`sim.world.world_file.cell_of`,
renders it with :class:`sim.world.camera.Camera` (the world file's ``camera_seed``
and ``camera`` config, ``tile_px`` pixels a side) from the vehicle's pose, and
replies with one encoded :class:`~shared.messages.CameraImage`:

* ``image_id`` counts served images from 1 (per process);
* ``stamp_s`` is the mission time of the state the image was taken at;
* ``north_m``/``east_m``/``depth_m``/``heading_rad`` are the vehicle's pose
  (not the cell centre); ``rgb`` is the tile, row 0 at the top.

The pose the camera renders from: ``heading_rad`` turns the seabed in the
image and ``speed_m_s`` blurs it over the config's ``exposure_s``. Altitude:
the simulator has no bathymetry (``SimState`` knows the vehicle's depth, not
the seabed's), so by default the camera flies at the config's fixed
``altitude_m``; with ``seabed_depth_m`` set, the seabed is taken as flat at
that depth and altitude = ``seabed_depth_m - depth_m`` (the vehicle at or
below it gets an error reply, like one off the map).

A query the camera cannot answer gets ``query.reply_err(text)``, UTF-8, saying
why: no state yet (the simulator is starting) or the vehicle is outside the
map (``vehicle outside the map at north=..., east=... ...``). The query's own
payload and parameters are ignored, so garbage in a query cannot hurt; puts on
the key never reach a queryable at all.

Invariants
----------
* The callback never raises: anything unexpected is logged and answered with
  ``reply_err``, so a client always gets an answer rather than a timeout.
* The state is handed between threads under a lock and is an immutable
  ``SimState``; rendering happens outside the lock (``Camera.render`` is a pure
  function of the cell), so a slow query never stalls the autopilot loop.
* The image depends only on (world file, ``tile_px``, cell, pose): a client
  can check it with ``Camera(topic_map, seed=camera_seed, tile_px=..., config=wf.camera)
  .render(ix, iy, altitude_m=..., heading_rad=..., speed_mps=...)``.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from corobot.shared import topics
from corobot.shared.codec import encode
from corobot.shared.errors import ConfigError, CorobotError
from corobot.shared.messages import RGB_MAX_BYTES, CameraImage
from corobot.sim.world.camera import CameraConfig
from corobot.sim.world.photo_world import world_camera
from corobot.sim.world.world_file import WorldFile

log = logging.getLogger(__name__)

MAX_TILE_PX = int((RGB_MAX_BYTES // 3) ** 0.5)  # 256: the largest square tile a CameraImage carries

__all__ = ["CameraNode", "CameraUnavailable", "MAX_TILE_PX"]


class CameraUnavailable(CorobotError):
    """No image can be taken now (no state yet, or the vehicle is off the map); the message says why."""


class CameraNode:
    """construct (pure) -> ``on_state`` from the sim loop -> ``setup(session)`` -> ``shutdown()``."""

    def __init__(
        self, world_file: WorldFile, *, mission_id: str = "demo", tile_px: int = 32, camera: CameraConfig | None = None
    ) -> None:
        try:
            self.key = topics.onboard_camera_image(mission_id)
        except ValueError as exc:
            raise ConfigError("mission_id", str(exc)) from None
        if not (isinstance(tile_px, int) and 4 <= tile_px <= MAX_TILE_PX):
            raise ConfigError("camera_px", f"must be a whole number in [4, {MAX_TILE_PX}], got {tile_px!r}")
        self.world_file = world_file
        self.mission_id = mission_id
        self.tile_px = tile_px
        self.camera_config = world_file.camera if camera is None else camera
        # a photo world's camera serves crops of its mosaic (sim/world/photo_world.py)
        self.camera = world_camera(world_file, tile_px=tile_px, config=self.camera_config)
        self._lock = threading.Lock()
        self._state: Any = None
        self._last_id = 0
        self._queryable: Any = None
        self.served = 0  # images replied
        self.refused = 0  # reply_err because no image could be taken (expected conditions)
        self.failed = 0  # reply_err because of an unexpected error (a bug; logged with traceback)

    # -- inputs -------------------------------------------------------------------------------
    def on_state(self, state: Any) -> None:
        """The sim loop's hook: keep the latest ``SimState`` (any object with stamp_s, north_m, ...)."""
        with self._lock:
            self._state = state

    # -- the pure part ------------------------------------------------------------------------
    def capture(self) -> CameraImage:
        """The image at the latest state. Raises :class:`CameraUnavailable` saying why not."""
        with self._lock:
            state = self._state
        if state is None:
            raise CameraUnavailable("no vehicle state yet (the simulator is starting)")
        wf = self.world_file
        ix, iy = wf.cell_of(state.north_m, state.east_m)
        if not wf.in_map(ix, iy):
            nx, ny = wf.shape
            raise CameraUnavailable(
                f"vehicle outside the map at north={state.north_m:.2f}, east={state.east_m:.2f} m "
                f"(cell ({ix}, {iy}); the map is cells 0..{nx - 1} north by 0..{ny - 1} east, "
                f"{wf.cell_size_m:g} m each, cell (0, 0) centred on the NED origin)"
            )
        tile = self.camera.render(
            ix,
            iy,
            altitude_m=self.altitude_m(state),
            heading_rad=float(state.heading_rad),
            speed_mps=float(getattr(state, "speed_m_s", 0.0)),
        )
        with self._lock:
            self._last_id += 1
            image_id = self._last_id
        return CameraImage(
            mission_id=self.mission_id,
            image_id=image_id,
            stamp_s=float(state.stamp_s),
            north_m=float(state.north_m),
            east_m=float(state.east_m),
            depth_m=float(state.depth_m),
            heading_rad=float(state.heading_rad),
            width_px=self.tile_px,
            height_px=self.tile_px,
            rgb=tile.tobytes(),
        )

    def altitude_m(self, state: Any) -> float:
        """Height above the seabed at ``state`` (see the module doc). Raises CameraUnavailable at the seabed."""
        seabed = self.camera_config.seabed_depth_m
        if seabed is None:
            return self.camera_config.altitude_m
        altitude = seabed - float(state.depth_m)
        if not altitude > 0.05:
            raise CameraUnavailable(
                f"vehicle at depth {state.depth_m:.2f} m is on or below the seabed (seabed_depth_m {seabed:g})"
            )
        return altitude

    # -- Zenoh --------------------------------------------------------------------------------
    def handle_query(self, query: Any) -> None:
        """Queryable callback (Zenoh's thread): reply with one image or with an error; never raise."""
        try:
            try:
                payload = encode(self.capture())
            except CameraUnavailable as exc:
                self.refused += 1
                if self.refused in (1, 10, 100) or self.refused % 1000 == 0:
                    log.info("camera: %d queries refused (last: %s)", self.refused, exc)
                query.reply_err(str(exc).encode("utf-8"))
                return
            query.reply(self.key, payload)
            self.served += 1
        except Exception as exc:  # a bug or a dead session must not take the simulator down
            self.failed += 1
            log.exception("camera: query failed")
            try:
                query.reply_err(f"camera error: {type(exc).__name__}: {exc}".encode("utf-8", "replace"))
            except Exception:
                log.debug("camera: could not send the error reply either", exc_info=True)

    def setup(self, session: Any) -> None:
        """Declare the queryable on an open Zenoh session (the caller owns the session)."""
        self._queryable = session.declare_queryable(self.key, self.handle_query)
        nx, ny = self.world_file.shape
        log.info(
            "camera on %s: world %r, %dx%d cells of %g m, %d px tiles, camera seed %d, %s",
            self.key,
            self.world_file.name,
            nx,
            ny,
            self.world_file.cell_size_m,
            self.tile_px,
            self.world_file.camera_seed,
            self.camera_config,
        )

    def shutdown(self) -> None:
        if self._queryable is not None:
            try:
                self._queryable.undeclare()
            except Exception:  # the session may already be closed
                log.debug("camera: undeclare failed", exc_info=True)
            self._queryable = None
            log.info("camera: %d images served, %d queries refused, %d failed", self.served, self.refused, self.failed)
