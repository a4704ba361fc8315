"""The camera node's answer to the executive's image query (pure but for a lock).

Theory of operation
-------------------
:class:`CameraServer` holds the :class:`~vehicle.camera.frames.FrameBuffer` a source
shell fills, and turns a query at node time ``now_s`` into one
:class:`~shared.messages.CameraImage`: the frame :class:`~vehicle.camera.frames.FrameChoice`
picks, converted to RGB at ``width_px`` x ``height_px`` by the source's ``to_rgb``
(centre-cropped to that aspect, then scaled), ``posed=False`` (a real camera does not
know where the vehicle is), ``age_s`` = ``now_s - frame.taken_s`` (the vehicle places
the image from its pose history at reply time minus that age: :mod:`vehicle.camera.pose`),
the camera's mounting offset, and the frame's metadata (exposure, source, sharpness,
where its time came from) as JSON in ``meta``.

A query that cannot be answered raises :class:`~vehicle.camera.frames.NoFrame`
(reason counted in :attr:`CameraServer.refused`); an unexpected error converting the
frame is counted in ``failed``. :meth:`handle_query` is the Zenoh callback and never
raises: every query gets a reply or a ``reply_err`` saying why, so the vehicle never
waits out its timeout.
"""

from __future__ import annotations

import collections
import json
import logging
import threading
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from corobot.shared.codec import encode
from corobot.shared.messages import RGB_MAX_BYTES, CameraImage
from corobot.vehicle.camera.frames import Frame, FrameBuffer, FrameChoice, NoFrame

log = logging.getLogger("corobot.vehicle.camera")

__all__ = ["CameraServer", "ServerSettings", "MAX_SIDE_PX"]

MAX_SIDE_PX = 256  # RGB_MAX_BYTES / 3 = 256 x 256


@dataclass(frozen=True, slots=True, kw_only=True)
class ServerSettings:
    mission_id: str = "demo"
    width_px: int = 64
    height_px: int = 64
    choice: FrameChoice = FrameChoice()
    offset_forward_m: float = 0.0
    offset_right_m: float = 0.0

    def validate(self) -> None:
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 8 <= v <= MAX_SIDE_PX):
                raise ValueError(f"{name}: must be a whole number in 8..{MAX_SIDE_PX}, got {v!r}")
        if self.width_px * self.height_px * 3 > RGB_MAX_BYTES:
            raise ValueError(f"size: {self.width_px}x{self.height_px} is more than a CameraImage carries")


class CameraServer:
    """``to_rgb(image, width_px, height_px) -> (h, w, 3) uint8`` comes from the source shell."""

    def __init__(
        self,
        settings: ServerSettings,
        buffer: FrameBuffer,
        to_rgb: Callable[[Any, int, int], np.ndarray],
        *,
        key: str = "",
    ) -> None:
        settings.validate()
        self.settings, self.buffer, self.to_rgb, self.key = settings, buffer, to_rgb, key
        self._lock = threading.Lock()
        self._last_id = 0
        self.served = 0
        self.refused: collections.Counter[str] = collections.Counter()
        self.failed = 0

    def answer(self, now_s: float) -> CameraImage:
        """The image for a query at node time ``now_s``; :class:`NoFrame` saying why there is none."""
        s = self.settings
        frame: Frame = self.buffer.choose(now_s, s.choice)
        rgb = np.ascontiguousarray(self.to_rgb(frame.image, s.width_px, s.height_px), dtype=np.uint8)
        if rgb.shape != (s.height_px, s.width_px, 3):
            raise RuntimeError(f"source gave a {rgb.shape} image, not {s.height_px}x{s.width_px}x3")
        with self._lock:
            self._last_id += 1
            image_id = self._last_id
        meta = dict(frame.meta)
        meta["sharpness"] = round(float(frame.sharpness), 2)
        text = json.dumps(meta, separators=(",", ":"), default=str)
        while len(text) > 256 and meta:  # keep the record's JSON inside the message's limit
            meta.pop(next(k for k in reversed(list(meta))))
            text = json.dumps(meta, separators=(",", ":"), default=str)
        return CameraImage(
            mission_id=s.mission_id,
            image_id=image_id,
            stamp_s=max(0.0, frame.taken_s),
            north_m=0.0,
            east_m=0.0,
            depth_m=0.0,
            heading_rad=0.0,
            width_px=s.width_px,
            height_px=s.height_px,
            rgb=rgb.tobytes(),
            age_s=max(0.0, now_s - frame.taken_s),
            posed=False,
            offset_forward_m=s.offset_forward_m,
            offset_right_m=s.offset_right_m,
            meta=text,
        )

    def handle_query(self, query: Any, now_s: float) -> None:
        """Zenoh callback body: reply with one encoded image or with an error text; never raises."""
        try:
            try:
                payload = encode(self.answer(now_s))
            except NoFrame as exc:
                self.refused[exc.reason] += 1
                n = self.refused[exc.reason]
                if n in (1, 10, 100) or n % 1000 == 0:
                    log.warning("camera: %d queries refused as %s (last: %s)", n, exc.reason, exc)
                query.reply_err(f"camera: {exc}".encode("utf-8"))
                return
            query.reply(self.key, payload)
            self.served += 1
        except Exception as exc:  # noqa: BLE001 - a bug or a dead session must not take the node down
            self.failed += 1
            log.exception("camera: query failed")
            try:
                query.reply_err(f"camera error: {type(exc).__name__}: {exc}".encode("utf-8", "replace"))
            except Exception:  # noqa: BLE001
                log.debug("camera: could not send the error reply either", exc_info=True)


def crop_resize_box(width: int, height: int, out_w: int, out_h: int) -> tuple[int, int, int, int]:
    """(left, top, right, bottom) of the largest centred box of aspect ``out_w:out_h`` in a width x height image."""
    if width * out_h > height * out_w:  # too wide: crop the sides
        w = max(1, round(height * out_w / out_h))
        left = (width - w) // 2
        return left, 0, left + w, height
    h = max(1, round(width * out_h / out_w))
    top = (height - h) // 2
    return 0, top, width, top + h
