"""The vehicle node's Zenoh ports: the link transport and the onboard camera client.

:class:`ZenohTransport` publishes each outgoing message on
``vehicle/out/<kind>`` (the link relay carries it topside) and collects what
arrives on ``vehicle/in/*``, through the one secure edge every side uses
(:mod:`shared.secure_port`): with a mission key (the default in every
``corobot`` command) each outgoing message is sealed and bound to this
mission's run, and each incoming one must carry a valid tag from the topside
station or ``corobot command`` for this run, with a counter not seen before;
anything else is refused, counted per reason in :attr:`ZenohTransport.refused`
and logged at most once a minute per reason, and never reaches the node.
Until the vehicle knows the run (its ``run.json``: the station's hello, see
shared/secure_port.py) only its heartbeats go out, as hellos; the rest is held
back (bounded) and sent once it does. ``key=None`` is the explicit insecure
mode: plain codec bytes (and sealed ones, unverified) are accepted.

Zenoh delivers on its own threads: the callbacks only copy into a bounded
inbox (shared/inbox.py; a flood is tail-dropped and counted); verification
and decoding happen in :meth:`ZenohTransport.receive`, on the node's thread.

The relay's link statistics (``link/stats``, local JSON, unauthenticated by
design) give :attr:`ZenohTransport.link_queue_depth`; only an int in
0..:data:`MAX_QUEUE_DEPTH` is taken (no relay can queue more: its wire ids
bound the sum of its queues' lengths), anything else is counted as malformed
and the last good value kept.

:class:`ZenohCamera` asks the simulator's (or a real camera driver's)
queryable on ``onboard/camera/image`` for the image at the current pose.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path

from corobot.shared import auth, topics
from corobot.shared.codec import decode, encode
from corobot.shared.errors import DecodeError
from corobot.shared.messages import CameraImage, Heartbeat
from corobot.shared.secure_port import Edge, SecurePort

log = logging.getLogger(__name__)

#: Largest queue depth taken from the relay's stats: a link endpoint's queues hold at most 0xFFFF // 2
#: messages in all (link/endpoint.py: their 16-bit wire ids), so anything larger is a forgery, not a queue.
MAX_QUEUE_DEPTH = 0xFFFF // 2
#: Who may send to the vehicle.
VEHICLE_ACCEPTS = frozenset({auth.Sender.TOPSIDE, auth.Sender.COMMAND})


class ZenohTransport:
    """``key``: the 32-byte mission key, or None for the explicit insecure mode (no authentication)."""

    def __init__(
        self, session, mission_id: str, *, key: bytes | None, log_every_s: float = 60.0, replay_file=None, run_file=None
    ) -> None:
        """``replay_file``: where the replay guard keeps the newest counter per sender, so genuine
        messages recorded before a restart stay refused after it; ``run_file``: the vehicle's nonce, the
        run it is on and its start count (default: ``run.json`` beside ``replay_file``; None with it:
        memory only)."""
        self.session = session
        self.mission_id = mission_id
        self.malformed = 0
        self._last_warning: dict[str, float] = {}
        self._lock = threading.Lock()
        if run_file is None and replay_file is not None:
            run_file = Path(replay_file).with_name("run.json")
        self.edge = Edge(key, "vehicle", run_path=run_file, replay_path=replay_file, log_every_s=log_every_s)
        if self.edge.problem():
            log.warning("%s", self.edge.problem())
        if key is not None:
            log.info("authentication: %s", self.edge.status())
        self.port = SecurePort(session, self.edge, [topics.vehicle_in_all(mission_id)])
        self._inbox = self.port.inbox
        # The relay's counters (local JSON, not shaped): how many of our messages wait for the modem.
        self.link_queue_depth = 0
        self._stats_subscriber = session.declare_subscriber(topics.link_stats(mission_id), self._on_stats)

    @property
    def authenticated(self) -> bool:
        return self.edge.authenticated

    @property
    def refusals(self) -> auth.Refusals:
        return self.edge.refusals

    @property
    def refused(self) -> dict[str, int]:
        """Messages refused by authentication, per reason (forged, replayed, unkeyed, malformed, ...)."""
        return dict(self.edge.refusals.counts)

    def _warn_once_a_minute(self, what: str, text: str, *args) -> None:
        now = time.monotonic()
        if now - self._last_warning.get(what, -1e9) > 60:
            self._last_warning[what] = now
            log.warning(text, *args)

    def _on_stats(self, sample) -> None:
        try:
            depth = json.loads(sample.payload.to_bytes())["directions"]["up"]["queued"]
            if type(depth) is not int or not 0 <= depth <= MAX_QUEUE_DEPTH:
                raise ValueError(f"queued: expected an int in 0..{MAX_QUEUE_DEPTH}, got {str(depth)[:40]!r}")
        except Exception as exc:  # noqa: BLE001 - whatever arrives, never out of a Zenoh callback
            with self._lock:
                self.malformed += 1
            self._warn_once_a_minute(
                "link/stats", "dropped malformed link stats: %s (%d malformed so far)", exc, self.malformed
            )
            return
        self.link_queue_depth = depth

    def publish(self, msg) -> None:
        self.port.publish(topics.vehicle_out_for(msg), encode(msg), hello_ok=isinstance(msg, Heartbeat))

    def receive(self) -> list:
        out = []
        for key, data in self.port.receive():
            try:
                out.append(decode(data))
            except DecodeError as exc:
                self.malformed += 1
                self._warn_once_a_minute(
                    key, "dropped a malformed message on %s: %s (%d so far)", key, exc, self.malformed
                )
        return out

    def close(self) -> None:
        self.port.close()
        self._stats_subscriber.undeclare()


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
