"""The endpoint protocol over a shaped channel: framing, fragments, acks, dedup.

Theory of operation
-------------------
An :class:`Endpoint` is one side of a point-to-point link. It is sans-IO: the
caller hands it ``now`` and moves bytes between it and a
:class:`~link.channel.Channel` (or a modem driver).
:class:`~link.simulator.LinkSimulator` joins two of them in simulated time.

*Sending.* Each message class has a :class:`~link.queues.QueueConfig`
(priority growing with waiting time, TTL, order, bounded length, acks; see
:mod:`link.queues`). :meth:`Endpoint.push` queues a payload and returns a
message id. When the transmitter is free the caller asks
:meth:`Endpoint.next_transmission` for up to ``frames_per_transmission``
frames. These are filled one record at a time:

1. acks owed for reliable messages we received go first (3 bytes for one, 2
   more per extra id), so they ride on whatever data is going anyway;
2. then, repeatedly, the head message of the class with the highest
   effective priority (:func:`link.queues.best_class`).
   A message that fits in the room left in the frame goes whole. One that
   cannot fit even in an empty frame is cut at a byte offset to fill the room
   left (see :mod:`link.wire`) and continues in the next frames or
   transmissions; a small message that only fits in a fresh frame waits for
   the next frame, and a lower-priority message that does fit may fill the
   gap.

A message whose last byte has been handed out is done, unless its class needs
acks: then it waits ``retry_timeout_s`` for an ack and is resent whole (same
id, so the receiver merges pieces it already holds) up to ``max_retries``
times. Messages past their TTL, out of retries, or pushed out of a full queue
(``max_len``; the oldest goes) are removed and reported by :meth:`poll` as
:class:`Expired`; acked ones as :class:`Acked`.

When nothing can be sent, :meth:`next_transmission` returns
:class:`NothingToSend` with a :class:`Reason`: ``EMPTY`` or
``ALL_AWAITING_ACK`` (with the time the first retry falls due). ``BLACKOUT`` is
for the caller, who owns the channel. There is no "next too large": payloads
are fragmented, and :meth:`push` refuses any above ``max_payload_bytes``.

*Receiving.* :meth:`Endpoint.receive` parses a frame; malformed frames (random
bytes, truncated, wrong version, contradictory fragments) are counted in
``stats.malformed`` and dropped without raising (a v1 frame carries a CRC-8, a v2 or v3 one where the modem
does not check its frames); a frame in another wire format than the endpoint's (``wire_version``,
``frame_crc``; :mod:`link.wire`) is counted in ``stats.wrong_version`` and never parsed. Pieces of a message are
merged by offset in any order, with repeats; incomplete messages are dropped
``reassembly_timeout_s`` after their last piece arrived. A completed message is
delivered once: its (sender node, wire id) is remembered for
``dedup_memory_s`` (at most ``dedup_capacity`` entries), and later copies are
counted as duplicates -- and re-acked, since the ack may be what was lost.

Message ids. :meth:`push` returns an ``int`` unique for the endpoint's life.
On the wire a message is named by a 16-bit *wire id* (allocated in sequence,
skipping any still in use); :class:`Delivered.msg_id` at the receiver is that
wire id. A restarted sender should pass ``first_wire_id`` (e.g. persisted) so
its new ids do not look like duplicates to a receiver that remembers the old.

Both endpoints must use the same class table (the same class names; index =
position in sorted order, at most 16 classes). Acks carry no destination:
the link is point-to-point.

Invariants: ``receive`` never raises on bad bytes; a payload is delivered at
most once per dedup window (a v2/v3 datagram -- a whole message that needs no
ack, :mod:`link.wire` -- or a v3 message in numbered pieces once per copy
received: it is sent once); every pushed message ends in exactly one of
"sent" (unreliable), :class:`Acked` or :class:`Expired`.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Literal, Mapping

from corobot.link import wire
from corobot.link.queues import ClassQueue, Outgoing, QueueConfig, best_class, build_class_queues
from corobot.shared.config import positive
from corobot.shared.errors import ConfigError

# --------------------------------------------------------------------------- results


class Reason(enum.Enum):
    """Why nothing can be sent now."""

    EMPTY = "empty"  # no message queued, no ack owed
    ALL_AWAITING_ACK = "all_awaiting_ack"  # every queued message is waiting for its ack
    PACED = "paced"  # what is queued is paced (link_share) until ``until_s``
    BLACKOUT = "blackout"  # decided by the caller/channel, never by Endpoint


@dataclass(frozen=True, slots=True)
class NothingToSend:
    """Returned by :meth:`Endpoint.next_transmission` instead of frames.

    ``until_s``: the earliest time something may become sendable on its own
    (first retry due), or None if only a push can change it.
    """

    reason: Reason
    until_s: float | None = None

    def __bool__(self) -> bool:  # so ``if frames := ep.next_transmission(now):`` reads naturally
        return False


@dataclass(frozen=True, slots=True)
class Delivered:
    """A complete message at the receiver. ``msg_id``: the 16-bit wire id (-1: a datagram or numbered pieces)."""

    msg_class: str
    payload: bytes
    msg_id: int
    src_node: int
    received_at_s: float


@dataclass(frozen=True, slots=True)
class Acked:
    msg_id: int
    msg_class: str
    at_s: float


ExpiryReason = Literal["ttl", "retries", "overflow"]


@dataclass(frozen=True, slots=True)
class Expired:
    """A message left the queue without being delivered (as far as we know)."""

    msg_id: int
    msg_class: str
    reason: ExpiryReason
    at_s: float


Event = Acked | Expired


@dataclass(slots=True)
class EndpointStats:
    """Counters for telemetry. Bytes are frame bytes (headers included) unless named payload."""

    messages_pushed: int = 0
    messages_sent: int = 0  # unreliable messages fully handed out
    messages_acked: int = 0
    messages_delivered: int = 0  # at this endpoint as receiver
    transmissions: int = 0
    frames_sent: int = 0
    bytes_sent: int = 0
    payload_bytes_sent: int = 0
    frames_received: int = 0
    bytes_received: int = 0
    payload_bytes_delivered: int = 0
    retransmissions: int = 0  # whole-message resends after a retry timeout
    acks_sent: int = 0  # ack ids sent
    acks_received: int = 0  # ack ids matching a queued message
    acks_unmatched: int = 0  # ack ids for nothing we hold (late/duplicate acks)
    overflow_drops: int = 0
    expired_ttl: int = 0
    expired_retries: int = 0
    duplicates: int = 0  # records of already-delivered messages
    malformed: int = 0  # frames or records that could not be used
    wrong_version: int = 0  # frames in another wire format (link.wire: v1/v2/v3, or no CRC where one is needed)
    reassembly_timeouts: int = 0
    pieces_superseded: int = 0  # v3: numbered pieces given up when a piece of the class's next message came

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


# --------------------------------------------------------------------------- endpoint


class Endpoint:
    """One side of the link protocol. See the module docstring."""

    def __init__(
        self,
        queues: Mapping[str, QueueConfig],
        *,
        frame_bytes: int,
        frames_per_transmission: int,
        node_id: int,
        default_retry_timeout_s: float | None = None,
        reassembly_timeout_s: float = 600.0,
        dedup_memory_s: float = 3600.0,
        dedup_capacity: int = 4096,
        max_payload_bytes: int = 65535,
        first_wire_id: int = 0,
        transmission_s: float | None = None,
        wire_version: int = wire.VERSION,
        frame_crc: bool = True,
        elide: bytes | None = None,
    ) -> None:
        if not queues:
            raise ConfigError("queues", "need at least one message class")
        if len(queues) > wire.MAX_CLASSES:
            raise ConfigError("queues", f"at most {wire.MAX_CLASSES} message classes, got {len(queues)}")
        if isinstance(frame_bytes, bool) or not isinstance(frame_bytes, int) or frame_bytes < 8:
            raise ConfigError(
                "frame_bytes", f"must be an integer >= 8 (room for a header and data), got {frame_bytes!r}"
            )
        if (
            isinstance(frames_per_transmission, bool)
            or not isinstance(frames_per_transmission, int)
            or frames_per_transmission < 1
        ):
            raise ConfigError("frames_per_transmission", f"must be an integer >= 1, got {frames_per_transmission!r}")
        if wire_version not in wire.VERSIONS:
            raise ConfigError("wire_version", f"must be one of {wire.VERSIONS}, got {wire_version!r}")
        if wire_version == wire.VERSION and (not frame_crc or elide):
            raise ConfigError("wire_version", "frames without a CRC or with packed payloads need wire version 2 or 3")
        max_node = wire.MAX_NODE_ID if wire_version == wire.VERSION else wire.MAX_NODE_ID_V2
        if isinstance(node_id, bool) or not isinstance(node_id, int) or not 0 <= node_id <= max_node:
            raise ConfigError("node_id", f"must be an integer 0..{max_node}, got {node_id!r}")
        if default_retry_timeout_s is not None:
            positive("default_retry_timeout_s", default_retry_timeout_s)
        positive("reassembly_timeout_s", reassembly_timeout_s)
        positive("dedup_memory_s", dedup_memory_s)
        positive("dedup_capacity", dedup_capacity)
        if not 1 <= max_payload_bytes <= wire.MAX_VARINT:
            raise ConfigError("max_payload_bytes", f"must be 1..{wire.MAX_VARINT}, got {max_payload_bytes!r}")
        if not 0 <= first_wire_id <= 0xFFFF:
            raise ConfigError("first_wire_id", f"must be 0..65535, got {first_wire_id!r}")
        total_len = sum(q.max_len for q in queues.values())
        if total_len > 0xFFFF // 2:
            raise ConfigError("queues", f"sum of max_len ({total_len}) leaves too few 16-bit wire ids")

        self.frame_bytes = frame_bytes
        self.frames_per_transmission = frames_per_transmission
        self.wire_version = wire_version
        self.frame_crc = bool(frame_crc)
        self.elide = bytes(elide) if elide else None
        self._overhead = wire.frame_overhead_bytes(wire_version, self.frame_crc)
        self.node_id = node_id
        self.reassembly_timeout_s = float(reassembly_timeout_s)
        self.dedup_memory_s = float(dedup_memory_s)
        self.dedup_capacity = int(dedup_capacity)
        self.max_payload_bytes = int(max_payload_bytes)
        if transmission_s is not None:
            positive("transmission_s", transmission_s)
        self.transmission_s = transmission_s  # one transmission's hold on the transmitter: paces link_share classes
        self._now = -math.inf

        self._classes = build_class_queues(queues, default_retry_timeout_s)
        self._by_index = {q.index: q for q in self._classes.values()}

        self._next_msg_id = 1
        self._next_wire_id = first_wire_id
        self._wire_in_use: dict[int, tuple[ClassQueue, Outgoing]] = {}
        self._acks_owed: OrderedDict[int, None] = OrderedDict()
        self._assemblies: dict[tuple[int, int], wire.Reassembly] = {}
        self._numbered: dict[tuple[int, int], wire.NumberedReassembly] = {}  # v3 pieces, by (sender, class)
        self._delivered: OrderedDict[tuple[int, int], float] = OrderedDict()
        self._events: list[Event] = []
        self._timer_hint = math.inf  # lower bound on the next TTL/retry time
        self._timers_dirty = False  # messages removed since the hint was exact
        self.stats = EndpointStats()

    # -- introspection --------------------------------------------------------

    @property
    def classes(self) -> tuple[str, ...]:
        """Class names in wire order."""
        return tuple(self._classes)

    def queued(self, msg_class: str | None = None) -> int:
        """Messages held (queued, in progress or awaiting ack), in one class or all."""
        if msg_class is not None:
            return len(self._class(msg_class).messages)
        return sum(len(q.messages) for q in self._classes.values())

    def acks_owed(self) -> int:
        return len(self._acks_owed)

    @property
    def next_wire_id(self) -> int:
        """Where the next wire id search starts: persist it, and pass it back as ``first_wire_id`` after a
        restart, so the far side's dedup memory does not take new messages for old ones."""
        return self._next_wire_id

    # -- sending --------------------------------------------------------------

    def push(self, msg_class: str, payload: bytes, now: float) -> int:
        """Queue ``payload`` in ``msg_class`` at time ``now``; return its message id.

        Raises ``ValueError`` for an unknown class, a non-bytes payload, or one
        above ``max_payload_bytes``. If the class is full, its oldest message is
        dropped and reported as ``Expired(reason="overflow")``.
        """
        queue = self._class(msg_class)
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            raise ValueError(f"payload must be bytes, got {type(payload).__name__}")
        payload = bytes(payload)
        if len(payload) > self.max_payload_bytes:
            raise ValueError(f"payload of {len(payload)} bytes exceeds max_payload_bytes={self.max_payload_bytes}")
        self._housekeep(now)
        if self.wire_version != wire.VERSION:
            payload = wire.pack_payload(payload, self.elide)  # what crosses; the receiver unpacks it
        cfg = queue.config
        was_ready, ready_since = queue.n_ready > 0, queue.ready_since
        while len(queue.messages) >= cfg.max_len:
            victim = next((m for m in queue.messages if not m.next_offset), None)
            if victim is None:
                break  # the one left is partly sent: it is finished first (link.queues), then the new one goes
            self._remove(queue, victim, "overflow", now)
        room = self.frame_bytes - self._overhead
        fragmented = self._record_size(len(payload), offset=None, to_end=True, ack_required=cfg.ack_required) > room
        numbered = (
            fragmented
            and self.wire_version == wire.VERSION_3
            and not cfg.ack_required
            and -(-len(payload) // self._max_piece) <= wire.MAX_PIECES
        )
        msg = Outgoing(
            msg_id=self._next_msg_id,
            wire_id=self._alloc_wire_id(),
            payload=payload,
            pushed_at=now,
            expires_at=now + cfg.ttl_s if cfg.ttl_s is not None else math.inf,
            fragmented=fragmented,
            numbered=numbered,
            piece_seq=queue.next_piece_seq,
        )
        if numbered:
            queue.next_piece_seq = (queue.next_piece_seq + 1) % wire.PIECE_SEQS
        self._next_msg_id += 1
        queue.messages.append(msg)
        queue.became_ready(now)
        if was_ready:  # a replaced message does not reset how long the class has been waiting
            queue.ready_since = ready_since
        self._timer_hint = min(self._timer_hint, msg.expires_at)
        self._wire_in_use[msg.wire_id] = (queue, msg)
        self.stats.messages_pushed += 1
        return msg.msg_id

    def next_transmission(self, now: float) -> list[bytes] | NothingToSend:
        """Frames for one transmission starting at ``now``, or why there are none.

        Calling this commits: the returned frames count as sent (timers start
        now), so call it only when the transmitter will take them.
        """
        self._housekeep(now)
        if not self._acks_owed and not any(q.head() and q.paced_until <= now for q in self._classes.values()):
            return self._nothing()
        capacity = self.frame_bytes - self._overhead
        frames: list[bytes] = []
        for _ in range(self.frames_per_transmission):
            records: list[wire.Record] = []
            room = capacity
            while self._acks_owed and room >= wire.ack_record_size(1):
                n = min(wire.MAX_ACKS_PER_RECORD, len(self._acks_owed), (room - 1) // wire.ACK_ID_BYTES)
                ids = tuple(self._acks_owed.popitem(last=False)[0] for _ in range(n))
                records.append(wire.AckRecord(ids))
                room -= wire.ack_record_size(n)
                self.stats.acks_sent += n
            skipped: set[str] = set()
            paced_too = False  # paced classes only fill room left after everything else (link.queues)
            while room > 0:
                queue = best_class(self._classes.values(), now, skipped, paced_too)
                if queue is None:
                    if paced_too or not records:  # never a frame of paced records alone
                        break
                    paced_too = True
                    continue
                rec, closes = self._cut(queue, room)
                if rec is not None and not rec.last and queue.paced_until > now:
                    # a paced class fills room only with what it can finish there: a first piece would bind
                    # transmissions its pace does not allow, and wait there until its pieces time out
                    rec = None
                if rec is None:
                    skipped.add(queue.name)
                    continue
                records.append(rec)
                self._mark_sent(queue, rec, now)
                if closes:
                    break
                room -= wire.record_size(rec, version=self.wire_version, to_end=False)
            if not records:
                break
            frame = wire.encode_frame(self.node_id, records, version=self.wire_version, crc=self.frame_crc)
            assert len(frame) <= self.frame_bytes
            frames.append(frame)
            self.stats.frames_sent += 1
            self.stats.bytes_sent += len(frame)
        if not frames:  # pragma: no cover - guarded above; kept for safety
            return self._nothing()
        self.stats.transmissions += 1
        return frames

    def _cut(self, queue: ClassQueue, room: int) -> tuple[wire.DataRecord | None, bool]:
        """The next record of ``queue``'s head that fits in ``room`` bytes, and whether it fills the frame."""
        msg = queue.head()
        assert msg is not None
        cfg = queue.config
        offset = msg.next_offset
        rest = msg.payload[offset:]
        as_fragment = msg.fragmented or offset > 0
        rec_offset = (msg.piece_index if msg.numbered else offset) if as_fragment else None
        wid = msg.piece_seq if msg.numbered else msg.wire_id
        size = functools.partial(
            self._record_size, offset=rec_offset, ack_required=cfg.ack_required, numbered=msg.numbered
        )
        whole = wire.DataRecord(queue.index, wid, cfg.ack_required, rest, rec_offset, True, msg.numbered)
        if size(len(rest), to_end=False) <= room:
            return whole, False
        if size(len(rest), to_end=True) <= room:
            return whole, True
        if not msg.fragmented:
            return None, False  # fits a fresh frame: wait for one rather than pay a fragment header
        n = room - size(0, to_end=True)
        if n <= 0:
            return None, False
        if msg.numbered and -(-(len(rest) - n) // self._max_piece) > wire.MAX_PIECES - 1 - msg.piece_index:
            return None, False  # so small a piece would leave too few indices for the rest: wait for a fresh frame
        return wire.DataRecord(queue.index, wid, cfg.ack_required, rest[:n], rec_offset, False, msg.numbered), True

    def _record_size(
        self, n_data: int, *, offset: int | None, to_end: bool, ack_required: bool, numbered: bool = False
    ) -> int:
        """Wire bytes of a record not yet made (:func:`link.wire.record_size` of the record it would be)."""
        return wire.sized(
            n_data, version=self.wire_version, offset=offset, to_end=to_end, ack_required=ack_required, indexed=numbered
        )

    @property
    def _max_piece(self) -> int:
        """Payload bytes of a numbered piece alone in a frame."""
        return self.frame_bytes - self._overhead - wire.data_record_size(0, to_end=True, piece="indexed")

    def _mark_sent(self, queue: ClassQueue, rec: wire.DataRecord, now: float) -> None:
        msg = queue.head()
        assert msg is not None and rec.wire_id == (msg.piece_seq if msg.numbered else msg.wire_id)
        queue.last_sent_at = now
        self.stats.payload_bytes_sent += len(rec.data)
        if msg.next_offset == 0:
            msg.transmissions = 0
        if msg.last_transmission != self.stats.transmissions:  # the count of the transmission being filled
            msg.last_transmission = self.stats.transmissions
            msg.transmissions += 1
        msg.next_offset += len(rec.data)
        msg.piece_index += 1
        if not rec.last:
            msg.piece_at = now
            self._timer_hint = min(self._timer_hint, self._expiry(msg))
            return
        if queue.config.link_share is not None and self.transmission_s is not None:
            # the transmissions this attempt took (an estimate from its length and a 3-byte record header
            # said two for the 29-byte Ack a v2 datagram carries in one 32-byte frame: acks went every 137 s)
            n_tx = max(1, msg.transmissions)
            queue.paced_until = now + n_tx * self.transmission_s / queue.config.link_share
        msg.attempts += 1
        msg.next_offset = msg.piece_index = 0
        if msg.attempts > 1:
            self.stats.retransmissions += 1
        if queue.config.ack_required:
            queue.became_unready()
            msg.retry_at = now + queue.retry_timeout_s
            self._timer_hint = min(self._timer_hint, msg.retry_at)
        else:
            self.stats.messages_sent += 1
            self._forget(queue, msg)

    def _nothing(self) -> NothingToSend:
        retries = [m.retry_at for q in self._classes.values() for m in q.messages if m.retry_at is not None]
        paced = [q.paced_until for q in self._classes.values() if q.head() is not None and q.paced_until > self._now]
        if paced and (not retries or min(paced) < min(retries)):
            return NothingToSend(Reason.PACED, min(paced))
        if retries:
            return NothingToSend(Reason.ALL_AWAITING_ACK, min(retries))
        return NothingToSend(Reason.EMPTY, None)

    # -- receiving ------------------------------------------------------------

    def receive(self, frame: bytes, now: float) -> list[Delivered]:
        """Take one received frame; return the messages it completes. Never raises on bad bytes."""
        self._housekeep(now)
        self.stats.frames_received += 1
        try:
            self.stats.bytes_received += len(frame)
            version, has_crc, _ = wire.frame_format(frame)
            if version in wire.VERSIONS and (version != self.wire_version or (self.frame_crc and not has_crc)):
                self.stats.wrong_version += 1  # another format: refused before any parsing, never misread
                return []
            src, records = wire.decode_frame(frame)
        except (wire.FrameError, TypeError):
            self.stats.malformed += 1
            return []
        out: list[Delivered] = []
        for rec in records:
            if isinstance(rec, wire.AckRecord):
                for wid in rec.wire_ids:
                    self._on_ack(wid, now)
                continue
            queue = self._by_index.get(rec.class_index)
            if queue is None:
                self.stats.malformed += 1
                continue
            if rec.wire_id is None or rec.indexed:  # a datagram or a numbered piece: sent once, no dedup, no ack
                whole = rec.data if rec.wire_id is None else self._add_piece(src, rec, now)
                payload = None if whole is None else self._unpacked(whole)
                if payload is None:
                    continue
                self.stats.messages_delivered += 1
                self.stats.payload_bytes_delivered += len(payload)
                out.append(Delivered(queue.name, payload, -1, src, now))
                continue
            key = (src, rec.wire_id)
            if key in self._delivered:
                self.stats.duplicates += 1
                if rec.ack_required:
                    self._owe_ack(rec.wire_id)
                continue
            if not rec.is_fragment:
                payload = rec.data
            else:
                asm = self._assemblies.get(key)
                if asm is None:
                    asm = wire.Reassembly(rec.class_index, rec.ack_required, now, now, {})
                try:
                    asm.add(rec, now)
                except wire.FrameError:
                    self.stats.malformed += 1
                    continue
                if asm.total is not None and asm.total > self.max_payload_bytes:
                    self.stats.malformed += 1
                    self._assemblies.pop(key, None)
                    continue
                whole = asm.complete()
                if whole is None:
                    self._assemblies[key] = asm
                    continue
                payload = whole
                self._assemblies.pop(key, None)
            if self.wire_version != wire.VERSION:
                payload = self._unpacked(payload)
                if payload is None:
                    continue
            self._remember_delivered(key, now)
            if rec.ack_required:
                self._owe_ack(rec.wire_id)
            self.stats.messages_delivered += 1
            self.stats.payload_bytes_delivered += len(payload)
            out.append(Delivered(queue.name, payload, rec.wire_id, src, now))
        return out

    def _add_piece(self, src: int, rec: wire.DataRecord, now: float) -> bytes | None:
        """Merge a numbered piece (v3); the message's packed payload once its pieces are all in, else None."""
        assert rec.wire_id is not None
        key = (src, rec.class_index)
        asm = self._numbered.get(key)
        if asm is not None and not asm.add(rec, now):
            self.stats.pieces_superseded += len(asm.pieces)
            asm = None
        if asm is None:
            asm = wire.NumberedReassembly(rec.wire_id, now, {})
            if not asm.add(rec, now):  # pragma: no cover - a fresh assembly takes any piece
                return None
        if sum(len(p) for p in asm.pieces.values()) > self.max_payload_bytes:
            self.stats.malformed += 1
            self._numbered.pop(key, None)
            return None
        whole = asm.complete()
        if whole is None:
            self._numbered[key] = asm
        else:
            self._numbered.pop(key, None)
        return whole

    def _on_ack(self, wire_id: int, now: float) -> None:
        entry = self._wire_in_use.get(wire_id)
        if entry is None or not entry[0].config.ack_required:
            self.stats.acks_unmatched += 1
            return
        queue, msg = entry
        self.stats.acks_received += 1
        self.stats.messages_acked += 1
        self._forget(queue, msg)
        self._events.append(Acked(msg.msg_id, queue.name, now))

    def _owe_ack(self, wire_id: int) -> None:
        self._acks_owed[wire_id] = None
        self._acks_owed.move_to_end(wire_id)

    def _unpacked(self, data: bytes) -> bytes | None:
        """A v2 payload as it was sent (the mission id put back), or None, counted malformed, if it does not
        unpack or comes out longer than a payload may be."""
        try:
            payload = wire.unpack_payload(data, self.elide)
        except wire.FrameError:
            self.stats.malformed += 1
            return None
        if len(payload) > self.max_payload_bytes:
            self.stats.malformed += 1
            return None
        return payload

    def _remember_delivered(self, key: tuple[int, int], now: float) -> None:
        self._delivered[key] = now
        self._delivered.move_to_end(key)
        while len(self._delivered) > self.dedup_capacity:
            self._delivered.popitem(last=False)

    # -- timers ---------------------------------------------------------------

    def poll(self, now: float) -> list[Event]:
        """Run timers up to ``now`` and return sender-side events since the last poll."""
        self._housekeep(now)
        events, self._events = self._events, []
        return events

    def next_deadline(self) -> float | None:
        """Earliest time a timer fires (TTL, retry, reassembly timeout), or None.

        So is the end of a paced class's wait (``link_share``) while it holds a message.
        Whether there is data to send is not a deadline: ask
        :meth:`next_transmission` whenever the channel can take a transmission.
        """
        if self._timers_dirty:
            self._recompute_timer_hint()
        times = [self._timer_hint] if self._timer_hint < math.inf else []
        times += [q.paced_until for q in self._classes.values() if q.head() is not None and q.paced_until > self._now]
        for seen in [a.last_seen_s for a in self._assemblies.values()] + [
            a.last_seen_s for a in self._numbered.values()
        ]:
            times.append(seen + self.reassembly_timeout_s)
        return min(times, default=None)

    def _recompute_timer_hint(self) -> None:
        hint = math.inf
        for q in self._classes.values():
            for m in q.messages:
                hint = min(hint, self._expiry(m), math.inf if m.retry_at is None else m.retry_at)
        self._timer_hint = hint
        self._timers_dirty = False

    def _expiry(self, msg: Outgoing) -> float:
        """When ``msg`` is dropped by TTL: a message partly handed out lives on until it is finished or the
        receiver has given up its pieces (``reassembly_timeout_s`` after the last), so they are not wasted."""
        if msg.next_offset > 0:
            return max(msg.expires_at, msg.piece_at + self.reassembly_timeout_s)
        return msg.expires_at

    def _housekeep(self, now: float) -> None:
        self._now = max(self._now, now)
        if now >= self._timer_hint:
            for q in self._classes.values():
                for m in list(q.messages):
                    if self._expiry(m) <= now:
                        self._remove(q, m, "ttl", self._expiry(m))
                    elif m.retry_at is not None and m.retry_at <= now:
                        if m.attempts > q.config.max_retries:
                            self._remove(q, m, "retries", m.retry_at)
                        else:
                            due = m.retry_at
                            m.retry_at = None
                            m.next_offset = m.piece_index = 0
                            q.became_ready(due)
            self._recompute_timer_hint()
        for key, asm in list(self._assemblies.items()):
            if asm.last_seen_s + self.reassembly_timeout_s <= now:
                del self._assemblies[key]
                self.stats.reassembly_timeouts += 1
        for pkey, pieces in list(self._numbered.items()):
            if pieces.last_seen_s + self.reassembly_timeout_s <= now:
                del self._numbered[pkey]
                self.stats.reassembly_timeouts += 1
        horizon = now - self.dedup_memory_s
        while self._delivered:
            key, t = next(iter(self._delivered.items()))
            if t > horizon:
                break
            self._delivered.popitem(last=False)

    # -- helpers --------------------------------------------------------------

    def _class(self, msg_class: str) -> ClassQueue:
        try:
            return self._classes[msg_class]
        except (KeyError, TypeError):
            raise ValueError(f"unknown message class {msg_class!r} (known: {', '.join(self._classes)})") from None

    def _alloc_wire_id(self) -> int:
        while self._next_wire_id in self._wire_in_use:
            self._next_wire_id = (self._next_wire_id + 1) & 0xFFFF
        wid = self._next_wire_id
        self._next_wire_id = (wid + 1) & 0xFFFF
        return wid

    def _forget(self, queue: ClassQueue, msg: Outgoing) -> None:
        queue.messages.remove(msg)
        if msg.retry_at is None:
            queue.became_unready()
        self._wire_in_use.pop(msg.wire_id, None)
        self._timers_dirty = True

    def _remove(self, queue: ClassQueue, msg: Outgoing, reason: ExpiryReason, at_s: float) -> None:
        self._forget(queue, msg)
        if reason == "ttl":
            self.stats.expired_ttl += 1
        elif reason == "retries":
            self.stats.expired_retries += 1
        else:
            self.stats.overflow_drops += 1
        self._events.append(Expired(msg.msg_id, queue.name, reason, at_s))
