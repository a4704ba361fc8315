"""The vehicle node's Zenoh ports: the link transport and the onboard camera client.

:class:`ZenohTransport` publishes each outgoing message on
``vehicle/out/<kind>`` (the link relay carries it topside) and collects what
arrives on ``vehicle/in/*``. Zenoh delivers on its own threads, so callbacks
only decode and append to a thread-safe deque; bad bytes are counted, logged
(at most once a minute per key) and dropped -- they never reach the node.

:class:`ZenohCamera` asks the simulator's (or a real camera driver's)
queryable on ``onboard/camera/image`` for the image at the current pose.
"""

from __future__ import annotations

import collections
import json
import logging
import time

from shared import topics
from shared.codec import decode, encode
from shared.errors import DecodeError
from shared.messages import CameraImage

log = logging.getLogger(__name__)


class ZenohTransport:
    def __init__(self, session, mission_id: str) -> None:
        self.session = session
        self.mission_id = mission_id
        self._inbox: collections.deque = collections.deque()
        self._publishers: dict[str, object] = {}
        self.malformed = 0
        self._last_warning: dict[str, float] = {}
        self._subscriber = session.declare_subscriber(topics.vehicle_in_all(mission_id), self._on_sample)
        # The relay's counters (local JSON, not shaped): how many of our messages wait for the modem.
        self.link_queue_depth = 0
        self._stats_subscriber = session.declare_subscriber(topics.link_stats(mission_id), self._on_stats)

    def _on_stats(self, sample) -> None:
        try:
            self.link_queue_depth = int(json.loads(sample.payload.to_bytes())["directions"]["up"]["queued"])
        except (ValueError, KeyError, TypeError):
            self.malformed += 1

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        try:
            self._inbox.append(decode(sample.payload.to_bytes()))
        except DecodeError as exc:
            self.malformed += 1
            if time.monotonic() - self._last_warning.get(key, -1e9) > 60:
                self._last_warning[key] = time.monotonic()
                log.warning("dropped a malformed message on %s: %s (%d so far)", key, exc, self.malformed)

    def publish(self, msg) -> None:
        key = topics.vehicle_out_for(msg)
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._publishers[key] = self.session.declare_publisher(key)
        publisher.put(encode(msg))

    def receive(self) -> list:
        out = []
        while self._inbox:
            out.append(self._inbox.popleft())
        return out

    def close(self) -> None:
        self._subscriber.undeclare()
        self._stats_subscriber.undeclare()
        for p in self._publishers.values():
            p.undeclare()


class ZenohCamera:
    def __init__(self, session, mission_id: str, timeout_s: float = 2.0) -> None:
        self.session = session
        self.key = topics.onboard_camera_image(mission_id)
        self.timeout_s = timeout_s

    def capture(self) -> CameraImage | None:
        try:
            for reply in self.session.get(self.key, timeout=self.timeout_s):
                if reply.ok is None:
                    log.warning("camera: %s", reply.err.payload.to_bytes().decode(errors="replace"))
                    continue
                try:
                    return decode(reply.ok.payload.to_bytes(), expect=CameraImage)
                except DecodeError as exc:
                    log.warning("camera sent a malformed image: %s", exc)
        except Exception as exc:  # a failing query must not stop the mission: this step goes without an image
            log.warning("camera query failed: %s", exc)
        return None
