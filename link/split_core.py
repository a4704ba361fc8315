"""Sans-IO core of one side of the split link: Zenoh payloads and modem bytes in, modem bytes and deliveries out.

Theory of operation
-------------------
In the field there is no process that sees both networks: each side runs
``corobot link --side <side> --modem ...`` next to its own modem, and only the
modem's frames cross the water. A :class:`SplitCore` is one such side. It
holds the same :class:`~link.endpoint.Endpoint` (queues, fragments, acks,
dedup) and queue presets the relay runs for that side, and a
:class:`~link.modems.base.ModemDriver` where the relay has its channel model.

* :meth:`offer` -- a payload heard on this side's ``*/out/*`` keys -- passes it
  through this side's :class:`~link.gateway.Gate` (the relay's own admission:
  key, decoding, kind, mission; canonical bytes, sealed envelopes unchanged)
  and pushes it into the endpoint. Rejections are counted, never queued.
* :meth:`feed` -- bytes read from the serial port -- goes to the driver; the
  endpoint frames it recovers go to the endpoint, and every message they
  complete is a :class:`~link.gateway.Delivery` on this side's ``*/in/<kind>``
  key. Frames from our own node id (an echo) or any node but the far side's are
  dropped and counted (``foreign_frames``).
* :meth:`advance` -- time -- runs the driver's and the endpoint's timers and,
  whenever the driver is :meth:`~link.modems.base.ModemDriver.ready`, asks the
  endpoint for one transmission (so the choice of what to send is made when
  the modem can take it, as the relay's model does) and hands it to the driver.

Every call returns a list of outputs for the shell: :class:`PortWrite` (bytes
for the serial port, in order), :class:`~link.gateway.Delivery`,
:class:`~link.gateway.Expiry`, :class:`ModemError` (a line from the driver,
a counted drop) and, every ``stats_period_s``, a
:class:`~link.counters.StatsReport` with the relay's stats layout for what one
side can know (its sending direction's queues and sends, its receiving
direction's deliveries).

Node ids and retry timeout are the relay's (vehicle 1, topside 0; twice the
preset's round trip), so the two halves of a split link behave like the
relay's two endpoints. Restarts: as the relay (``base_stats``,
``mission_start_s``), plus ``first_wire_id`` -- the endpoint's
:attr:`~link.endpoint.Endpoint.next_wire_id` saved by the shell -- since the far
side, which did not restart, still remembers our old wire ids.

Invariants: nothing from the port or a payload raises; time never goes back
(earlier ``now`` is clamped); the driver is asked to transmit only when ready.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from corobot.link import wire
from corobot.link.channel import ChannelConfig
from corobot.link.counters import DirectionCounts, StatsReport, bump, merge_stats, stats_report, with_extra
from corobot.link.endpoint import Acked, Endpoint, Expired, NothingToSend
from corobot.link.gateway import (
    DIRECTION_OF_SENDER,
    OTHER_SIDE,
    SIDES,
    VEHICLE,
    Accepted,
    Delivery,
    Expiry,
    Gate,
    Rejected,
    side_queues,
    wire_options,
)
from corobot.link.modems.base import DriverOutput, ModemDriver
from corobot.link.queues import QueueConfig
from corobot.link.simulator import round_trip_s, transmission_hold_s
from corobot.shared import codec, topics
from corobot.shared.errors import ConfigError

NODE_ID = {VEHICLE: 1, topics.TOPSIDE: 0}


@dataclass(frozen=True, slots=True)
class PortWrite:
    """Bytes to write to the serial port now."""

    data: bytes


@dataclass(frozen=True, slots=True)
class ModemError:
    """One line from the driver: a modem error or a bad sentence (already counted)."""

    text: str
    at_s: float


Output = PortWrite | Delivery | Expiry | ModemError | StatsReport


class SplitCore:
    """One side of the split link, without I/O. See the module docstring.

    ``up``/``down``: the preset's vehicle -> topside and topside -> vehicle
    channels (for the retry timeout and the stats; the driver already has
    them). ``queues``: one message class per :class:`shared.topics.Kind`.
    """

    def __init__(
        self,
        side: str,
        driver: ModemDriver,
        up: ChannelConfig,
        down: ChannelConfig,
        queues: Mapping[str, QueueConfig] | None = None,
        *,
        mission_id: str = "demo",
        start_s: float = 0.0,
        stats_period_s: float | None = 10.0,
        preset_name: str | None = None,
        max_payload_bytes: int = codec.DEFAULT_MAX_BYTES,
        mission_start_s: float | None = None,
        base_stats: Mapping[str, Any] | None = None,
        first_wire_id: int = 0,
        retry_timeout_s: float | None = None,
    ) -> None:
        if side not in SIDES:
            raise ConfigError("side", f"must be one of {', '.join(SIDES)}, got {side!r}")
        queues = side_queues(queues, stats_period_s)
        try:
            self.gate = Gate(side, mission_id)
        except ValueError as exc:
            raise ConfigError("mission_id", str(exc)) from None
        self.side, self.far_side = side, OTHER_SIDE[side]
        self.mission_id = self.gate.mission_id
        self.driver = driver
        self.up, self.down = up, down
        self.preset_name = preset_name
        self.now = float(start_s)
        self.mission_start_s = self.now if mission_start_s is None else min(float(mission_start_s), self.now)
        self.base_stats: dict[str, Any] | None = dict(base_stats) if base_stats else None
        self.stats_period_s = stats_period_s
        self._next_stats_s = self.now if stats_period_s is not None else math.inf
        self._stats_key = topics.link_stats(self.mission_id)
        if retry_timeout_s is None:
            retry_timeout_s = 2.0 * round_trip_s(up, down)
        self.endpoint = Endpoint(
            queues,
            frame_bytes=driver.frame_bytes,
            frames_per_transmission=driver.frames_per_transmission,
            node_id=NODE_ID[side],
            default_retry_timeout_s=retry_timeout_s,
            max_payload_bytes=max_payload_bytes,
            first_wire_id=first_wire_id,
            transmission_s=transmission_hold_s(up if side == VEHICLE else down),
            **wire_options(self.mission_id, frame_crc=not driver.checks_integrity),
        )
        self._far_node = NODE_ID[self.far_side]
        self._sent = DirectionCounts()  # what we send
        self._received = DirectionCounts()  # what the far side sent us
        self.modem = {
            "transmissions": 0,
            "transmissions_done": 0,
            "frames_sent": 0,
            "bytes_sent": 0,
            "frames_received": 0,
            "bytes_received": 0,
            "bytes_written": 0,
            "bytes_read": 0,
            "errors": 0,
            "foreign_frames": 0,
        }
        self._undeliverable = 0
        self._started = False

    # -- input ----------------------------------------------------------------

    def start(self, now: float) -> list[Output]:
        """Configure the modem (the driver's start commands); call once, before anything else."""
        now = self._clamp(now)
        self._started = True
        return self._handle(self.driver.start(now), now)

    def offer(self, key: str, payload: Any, now: float) -> Accepted | Rejected:
        """A payload heard on ``key`` in this side's session at ``now``. Never raises on bad input."""
        now = self._clamp(now)
        key = str(key)
        admitted = self.gate.admit(key, payload, now)
        if isinstance(admitted, Rejected):
            return admitted
        try:
            msg_id = self.endpoint.push(admitted.msg_class, admitted.data, now)
        except ValueError as exc:
            return self.gate.reject(key, "too_large", str(exc), now)
        bump(self._sent.offered_messages, admitted.msg_class)
        bump(self._sent.offered_bytes, admitted.msg_class, len(admitted.data))
        return Accepted(self.side, admitted.msg_class, msg_id, len(admitted.data), now)

    def feed(self, data: bytes, now: float) -> list[Output]:
        """Bytes read from the serial port at ``now``. Never raises on what they contain."""
        now = self._clamp(now)
        self.modem["bytes_read"] += len(data)
        return self._handle(self.driver.feed(bytes(data), now), now)

    # -- time -----------------------------------------------------------------

    def next_deadline(self) -> float | None:
        """When :meth:`advance` must next be called (driver or endpoint timer, stats), or None."""
        times = [self.driver.next_deadline(), self.endpoint.next_deadline(), self._next_stats_s]
        return min((t for t in times if t is not None and self.now < t < math.inf), default=None)

    def advance(self, now: float) -> list[Output]:
        """Run the timers to ``now``, transmit if the modem is ready, report stats if due."""
        now = self._clamp(now)
        out = self._handle(self.driver.tick(now), now)
        for event in self.endpoint.poll(now):
            if isinstance(event, Expired):
                bump(self._sent.expired.setdefault(event.msg_class, {}), event.reason)
                out.append(Expiry(self.side, event.msg_class, event.reason, event.at_s))
            elif isinstance(event, Acked):
                bump(self._sent.acked, event.msg_class)
        while self._started and self.driver.ready(now):
            frames = self.endpoint.next_transmission(now)
            if isinstance(frames, NothingToSend):
                break
            self.modem["transmissions"] += 1
            self.modem["frames_sent"] += len(frames)
            self.modem["bytes_sent"] += sum(len(f) for f in frames)
            out += self._handle(self.driver.transmit(frames, now), now)
        if now >= self._next_stats_s:
            out.append(self.report(now))
            assert self.stats_period_s is not None
            periods = math.floor((now - self._next_stats_s) / self.stats_period_s) + 1
            self._next_stats_s += periods * self.stats_period_s  # skip missed periods, stay on the grid
        return out

    def _clamp(self, now: float) -> float:
        self.now = max(float(now), self.now)
        return self.now

    def _handle(self, result: DriverOutput, now: float) -> list[Output]:
        out: list[Output] = []
        if result.to_port:
            self.modem["bytes_written"] += len(result.to_port)
            out.append(PortWrite(bytes(result.to_port)))
        self.modem["transmissions_done"] += result.transmitted
        for text in result.errors:
            self.modem["errors"] += 1
            out.append(ModemError(str(text), now))
        for frame in result.frames:
            self.modem["frames_received"] += 1
            self.modem["bytes_received"] += len(frame)
            if not frame or wire.frame_format(frame)[2] != self._far_node:
                self.modem["foreign_frames"] += 1  # our own echo, or a third node: not the far side of this link
                continue
            for msg in self.endpoint.receive(frame, now):
                key = self.gate.in_key(msg.msg_class)
                if key is None:  # a class that does not come this way: a far side that breaks the rules
                    self._undeliverable += 1
                    continue
                bump(self._received.delivered_messages, msg.msg_class)
                bump(self._received.delivered_bytes, msg.msg_class, len(msg.payload))
                self._received.lag.add(0.0)  # published as soon as it is complete
                out.append(Delivery(self.side, key, msg.msg_class, msg.payload, now))
        return out

    # -- stats ----------------------------------------------------------------

    def report(
        self, now: float | None = None, *, final: bool = False, extra: Mapping[str, Any] | None = None
    ) -> StatsReport:
        """A :class:`StatsReport` at ``now`` (default: the core's time)."""
        return stats_report(self._stats_key, with_extra(self.stats(now, final=final), self.base_stats, extra))

    def stats(self, now: float | None = None, *, final: bool = False) -> dict[str, Any]:
        """Counters as a JSON-ready dict, in the relay's layout for the parts one side knows."""
        now = self.now if now is None else max(float(now), self.now)
        ep = self.endpoint
        s = ep.stats
        tx = self.up if self.side == VEHICLE else self.down
        rx = self.down if self.side == VEHICLE else self.up
        sent, received = self._sent, self._received
        rejected = self.gate.rejected
        stats: dict[str, Any] = {
            "mission_id": self.mission_id,
            "preset": self.preset_name,
            "mode": "split",
            "side": self.side,
            "driver": self.driver.name,
            "time_s": now,
            "elapsed_s": now - self.mission_start_s,
            "final": final,
            "half_duplex": tx.half_duplex,
            "directions": {
                DIRECTION_OF_SENDER[self.side]: {
                    "from": self.side,
                    "to": self.far_side,
                    "bitrate_bps": tx.bitrate_bps,
                    "offered": sent.offered_dict(),
                    "sent": {
                        "transmissions": s.transmissions,
                        "frames": s.frames_sent,
                        "bytes": s.bytes_sent,
                        "payload_bytes": s.payload_bytes_sent,
                        "messages_unreliable": s.messages_sent,
                        "messages_acked": s.messages_acked,
                        "acked_by_class": dict(sorted(sent.acked.items())),
                    },
                    "retransmissions": s.retransmissions,
                    "drops": {"overflow": s.overflow_drops, "ttl": s.expired_ttl, "retries": s.expired_retries},
                    "expired_by_class": sent.expired_dict(),
                    "queue_depth": {c: ep.queued(c) for c in ep.classes},
                    "queued": ep.queued(),
                },
                DIRECTION_OF_SENDER[self.far_side]: {
                    "from": self.far_side,
                    "to": self.side,
                    "bitrate_bps": rx.bitrate_bps,
                    "delivered": {
                        **received.delivered_dict(),
                        "frames": s.frames_received,
                        "frame_bytes": s.bytes_received,
                    },
                    "receiver": {
                        "malformed_frames": s.malformed,
                        "wrong_version_frames": s.wrong_version,  # another wire format (link.wire): refused
                        "duplicates": s.duplicates,
                        "reassembly_timeouts": s.reassembly_timeouts,
                        "acks_owed": ep.acks_owed(),
                    },
                    "delivery_lag_s": received.lag.as_dict(),
                },
            },
            "modem": dict(self.modem),
            "malformed_received": sum(rejected.values()),
            "rejected": {self.side: {"total": sum(rejected.values()), "by_reason": dict(sorted(rejected.items()))}},
            "undeliverable": self._undeliverable,
            "next_wire_id": ep.next_wire_id,
            "restarts": 0,
        }
        if self.base_stats:
            stats = merge_stats(self.base_stats, stats)
            stats["restarts"] = int(self.base_stats.get("restarts", 0)) + 1
        return stats
