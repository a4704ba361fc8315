"""The simulator's camera as a stills camera: renders written to a folder with EXIF times.

Theory of operation
-------------------
With ``corobot sim --camera-folder DIR`` the simulator does not answer the image
query itself; every ``every_s`` mission seconds a daemon thread takes the camera
node's latest state, renders it (:meth:`sim.world.camera_node.CameraNode.capture`:
the same image the query would have returned) and writes it as a PNG into ``DIR``,
with the wall-clock time the state was taken at in EXIF DateTimeOriginal and
SubSecTimeOriginal (UTC, microseconds) and OffsetTimeOriginal ``+00:00``, as a
stills camera would. ``corobot camera folder:DIR`` then serves those files, and the
vehicle places each from its pose history: the whole real-camera path, end to end,
with the simulator's ground truth (the pose of each render) kept in a side file,
``DIR-truth.jsonl`` beside the folder (file name, mission time, north, east, heading), for checking.

Files are written under a dot-name and renamed, so a reader never sees half of one.
The thread never raises: a failed render or write is logged and counted.
"""

from __future__ import annotations

import datetime as dt
import io
import json
import logging
import os
import threading
import time
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["StillsWriter"]


class StillsWriter:
    def __init__(self, camera_node, folder: str | Path, *, clock, every_s: float = 1.0) -> None:
        if not every_s > 0:
            raise ValueError(f"camera_every_s: must be > 0, got {every_s!r}")
        self.camera, self.folder, self.clock, self.every_s = camera_node, Path(folder), clock, float(every_s)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.written = 0
        self.failed = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="sim-stills", daemon=True)
        self._thread.start()
        log.info("camera: writing a still every %g mission s to %s", self.every_s, self.folder)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        log.info("camera: %d stills written, %d failed", self.written, self.failed)

    def _run(self) -> None:
        scale = float(getattr(self.clock, "scale", 1.0))
        while not self._stop.wait(self.every_s / scale):
            try:
                self.write_one()
            except Exception:  # noqa: BLE001 - a failed still must not end the simulator
                self.failed += 1
                if self.failed in (1, 10, 100):
                    log.exception("camera: still %d failed", self.written + 1)

    def write_one(self) -> Path | None:
        from PIL import Image

        from corobot.sim.world.camera_node import CameraUnavailable

        try:
            image = self.camera.capture()
        except CameraUnavailable as exc:
            log.debug("camera: no still now (%s)", exc)
            return None
        scale = float(getattr(self.clock, "scale", 1.0))
        # the wall time of the rendered state: now, less the state's age in mission seconds
        wall = time.time() - (self.clock.now() - image.stamp_s) / scale
        when = dt.datetime.fromtimestamp(wall, dt.timezone.utc)
        exif = Image.Exif()
        ifd = exif.get_ifd(0x8769)
        ifd[0x9003] = when.strftime("%Y:%m:%d %H:%M:%S")
        ifd[0x9291] = f"{when.microsecond:06d}"
        ifd[0x9011] = "+00:00"
        rgb = np.frombuffer(image.rgb, np.uint8).reshape(image.height_px, image.width_px, 3)
        buf = io.BytesIO()
        Image.fromarray(rgb).save(buf, "PNG", exif=exif.tobytes())  # bytes: an Exif with only a sub-IFD is falsy
        self.written += 1
        name = f"sim-{self.written:06d}.png"
        tmp = self.folder / f".{name}"
        tmp.write_bytes(buf.getvalue())
        os.replace(tmp, self.folder / name)
        with (self.folder.parent / f"{self.folder.name}-truth.jsonl").open("a") as f:
            f.write(
                json.dumps(
                    {
                        "file": name,
                        "stamp_s": image.stamp_s,
                        "north_m": image.north_m,
                        "east_m": image.east_m,
                        "heading_rad": image.heading_rad,
                    }
                )
                + "\n"
            )
        return self.folder / name
