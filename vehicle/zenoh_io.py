"""The vehicle node's Zenoh ports: the link transport and the onboard camera client.

:class:`ZenohTransport` publishes each outgoing message on
``vehicle/out/<kind>`` (the link relay carries it topside) and collects what
arrives on ``vehicle/in/*``. With a mission key (the default in every
``corobot`` command) each outgoing message is sealed (``shared/auth.py``, 13
bytes) and each incoming one must carry a valid tag from the topside station
or ``corobot command``, with a counter not seen before; anything else is
refused, counted per reason in :attr:`ZenohTransport.refused` and logged at
most once a minute per reason, and never reaches the node. ``key=None`` is the
explicit insecure mode: plain codec bytes (and sealed ones, unverified) are
accepted.

Zenoh delivers on its own threads, so callbacks only verify, decode and append
to a thread-safe deque; nothing they receive can raise out of them. Bad bytes
are counted, logged (at most once a minute per key) and dropped.

The relay's link statistics (``link/stats``, local JSON) give
:attr:`ZenohTransport.link_queue_depth`; only a non-negative int below 2**31
is taken, anything else is counted as malformed and the last good value kept.

:class:`ZenohCamera` asks the simulator's (or a real camera driver's)
queryable on ``onboard/camera/image`` for the image at the current pose.
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import time

from shared import auth, topics
from shared.codec import decode, encode
from shared.errors import DecodeError
from shared.keyfile import ReplayMemory
from shared.messages import CameraImage

log = logging.getLogger(__name__)

#: Largest queue depth taken from the relay's stats (anything larger is garbage, not a queue).
MAX_QUEUE_DEPTH = 2**31 - 1
#: Who may send to the vehicle.
VEHICLE_ACCEPTS = frozenset({auth.Sender.TOPSIDE, auth.Sender.COMMAND})


class ZenohTransport:
    """``key``: the 32-byte mission key, or None for the explicit insecure mode (no authentication)."""

    def __init__(self, session, mission_id: str, *, key: bytes | None, log_every_s: float = 60.0,
                 replay_file=None) -> None:
        """``replay_file``: where the replay guard keeps the newest counter per sender, so genuine
        messages recorded before a restart stay refused after it (None: in memory only)."""
        self.session = session
        self.mission_id = mission_id
        self._inbox: collections.deque = collections.deque()
        self._publishers: dict[str, object] = {}
        self.malformed = 0
        self._last_warning: dict[str, float] = {}
        self._lock = threading.Lock()  # Zenoh may call back on several threads; the replay guard is shared
        self._sealer = auth.Sealer(key, auth.Sender.VEHICLE) if key is not None else None
        self._replay = ReplayMemory(replay_file)
        if self._replay.problem:
            log.warning("%s", self._replay.problem)
        self._verifier = auth.Verifier(key, VEHICLE_ACCEPTS, guard=self._replay.guard) if key is not None else None
        self.refusals = auth.Refusals(log_every_s)
        # The relay's counters (local JSON, not shaped): how many of our messages wait for the modem.
        self.link_queue_depth = 0
        self._subscriber = session.declare_subscriber(topics.vehicle_in_all(mission_id), self._on_sample)
        self._stats_subscriber = session.declare_subscriber(topics.link_stats(mission_id), self._on_stats)

    @property
    def authenticated(self) -> bool:
        return self._verifier is not None

    @property
    def refused(self) -> dict[str, int]:
        """Messages refused by authentication, per reason (forged, replayed, unkeyed, malformed)."""
        return dict(self.refusals.counts)

    def _warn_once_a_minute(self, what: str, text: str, *args) -> None:
        now = time.monotonic()
        if now - self._last_warning.get(what, -1e9) > 60:
            self._last_warning[what] = now
            log.warning(text, *args)

    def _on_stats(self, sample) -> None:
        try:
            depth = json.loads(sample.payload.to_bytes())["directions"]["up"]["queued"]
            if type(depth) is not int or not 0 <= depth <= MAX_QUEUE_DEPTH:
                raise ValueError(f"queued: expected an int in 0..2**31-1, got {str(depth)[:40]!r}")
        except Exception as exc:  # noqa: BLE001 - whatever arrives, never out of a Zenoh callback
            with self._lock:
                self.malformed += 1
            self._warn_once_a_minute("link/stats", "dropped malformed link stats: %s (%d malformed so far)",
                                     exc, self.malformed)
            return
        self.link_queue_depth = depth

    def _on_sample(self, sample) -> None:
        try:
            key = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            with self._lock:
                msg = self._open(key, payload)
            if msg is not None:
                self._inbox.append(msg)
        except Exception as exc:  # noqa: BLE001 - a bug here must not kill Zenoh's thread or reach the node
            with self._lock:
                self.malformed += 1
            self._warn_once_a_minute("callback", "dropped a message that could not be handled: %s", exc)

    def _open(self, key: str, payload: bytes):
        """The message in ``payload``, or None (counted and logged) if it is refused or malformed."""
        if self._verifier is not None:
            try:
                payload = self._verifier.open(payload)
            except auth.AuthError as exc:
                if self.refusals.count(exc.reason, time.monotonic()):
                    log.warning("refused a message on %s: %s (refused so far: %s)", key, exc,
                                self.refusals.summary())
                return None
            try:
                self._replay.save()
            except OSError as exc:  # a full disk must not stop the mission: the guard still holds in memory
                self._warn_once_a_minute("replay", "cannot save the replay memory: %s", exc)
        elif auth.is_sealed(payload):
            payload = auth.peel(payload)  # insecure mode: take it unverified
        try:
            return decode(payload)
        except DecodeError as exc:
            self.malformed += 1
            self._warn_once_a_minute(key, "dropped a malformed message on %s: %s (%d so far)", key, exc,
                                     self.malformed)
            return None

    def publish(self, msg) -> None:
        key = topics.vehicle_out_for(msg)
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._publishers[key] = self.session.declare_publisher(key)
        data = encode(msg)
        publisher.put(self._sealer.seal(data) if self._sealer is not None else data)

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
    """Asks the camera's queryable for an image; ``stop`` (an Event) ends a wait at once."""

    def __init__(self, session, mission_id: str, timeout_s: float = 2.0, stop=None, clock=None) -> None:
        """``clock``: the vehicle's mission clock; with it, :attr:`last_reply_s` says when the reply was made."""
        self.session = session
        self.key = topics.onboard_camera_image(mission_id)
        self.timeout_s = timeout_s
        self.stop = stop
        self.clock = clock
        # Mission time at which the camera made its last reply, or None: a real camera's image was taken its
        # age_s before that. Taken as the moment of asking: the camera answers on receipt (milliseconds on
        # the vehicle LAN), while the way back includes this process's own wait to be scheduled, which on a
        # loaded host was measured at tens of ms (the middle of the round trip placed images 0.4 s late).
        self.last_reply_s: float | None = None

    def capture(self) -> CameraImage | None:
        asked_s = self.clock.now() if self.clock is not None else None
        try:
            replies = self.session.get(self.key, timeout=self.timeout_s)
            deadline = time.monotonic() + self.timeout_s + 0.5
            while time.monotonic() < deadline and not (self.stop is not None and self.stop.is_set()):
                try:
                    reply = replies.try_recv()
                except Exception:  # noqa: BLE001 - zenoh.ZError "empty and closed": the query is over
                    return None
                if reply is None:  # still waiting: poll, so that a SIGINT is honoured within 10 ms
                    time.sleep(0.01)
                elif reply.ok is None:
                    log.warning("camera: %s", reply.err.payload.to_bytes().decode(errors="replace"))
                else:
                    try:
                        image = decode(reply.ok.payload.to_bytes(), expect=CameraImage)
                        self.last_reply_s = asked_s
                        return image
                    except DecodeError as exc:
                        log.warning("camera sent a malformed image: %s", exc)
        except Exception as exc:  # a failing query must not stop the mission: this step goes without an image
            log.warning("camera query failed: %s", exc)
        return None
