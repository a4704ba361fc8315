"""One side's gate onto the link: what may cross from its ``*/out/*`` keys, and where what arrives goes.

Theory of operation
-------------------
Both ways of running the link -- the relay (:mod:`link.relay_core`, both
sides in one process) and the split link (:mod:`link.split_core`, one side
next to its own modem) -- hear payloads on a side's
``corobot/<m>/<side>/out/<kind>`` keys and publish what the far side sent on
``corobot/<m>/<side>/in/<kind>``. A :class:`Gate` is that boundary for one side.

:meth:`Gate.admit` checks a payload heard at that side:

1. the key is a relayed ``*/out/<kind>`` key of this mission, heard on the side
   that publishes it;
2. the payload decodes (:func:`shared.codec.decode`), its type is the one the
   key's kind carries, and its ``mission_id`` is this mission's;
3. it is re-encoded canonically (``encode(decode(b))``: the smallest msgpack
   forms, the bytes the far side would produce) -- unless it is sealed
   (:mod:`shared.auth`): the link has no key, so it validates the codec bytes
   inside the 13-byte envelope and carries the sealed bytes unchanged (their
   tag is verified by the receiver).

Anything else is :class:`Rejected`, counted by reason in :attr:`Gate.rejected`,
never queued, so garbage costs no airtime. :meth:`Gate.in_key` names the key a
message of a class delivered *to* this side is published on.

Invariants: :meth:`Gate.admit` never raises on what arrives; an admitted
payload's class is the queue named like its kind (:data:`CLASS_OF_KIND`), but
for a heartbeat in a hello envelope (:mod:`shared.secure_port`: how the two
sides learn the run), which goes in :data:`HELLO_CLASS` and arrives as a
heartbeat: paced like background heartbeats, the handshake waited up to 50
transmissions per turn (about 400 s at Iridium) and no label flowed meanwhile.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from corobot.shared import auth, codec, topics
from corobot.shared.errors import ConfigError, DecodeError

VEHICLE = topics.VEHICLE
TOPSIDE = topics.TOPSIDE
SIDES = (VEHICLE, TOPSIDE)
OTHER_SIDE = {VEHICLE: TOPSIDE, TOPSIDE: VEHICLE}
DIRECTION_OF_SENDER = {VEHICLE: "up", TOPSIDE: "down"}

#: Message class (queue) of each topic kind: the same name.
CLASS_OF_KIND: dict[topics.Kind, str] = {kind: kind.value for kind in topics.Kind}
#: The class of a heartbeat sealed as a hello (the run handshake), delivered on the heartbeat key.
HELLO_CLASS = "hello"
KIND_OF_CLASS: dict[str, topics.Kind] = {
    **{cls: kind for kind, cls in CLASS_OF_KIND.items()},
    HELLO_CLASS: topics.Kind.HEARTBEAT,
}


def wire_options(mission_id: str, *, frame_crc: bool) -> dict[str, Any]:
    """The endpoint's wire format for a link of this mission (:mod:`link.wire` v3): payloads packed with the
    mission id left out (both sides carry only this mission: :meth:`Gate.admit`), and a CRC on each frame
    unless the modem driver guarantees whole, unchanged frames (``frame_crc=False``)."""
    import msgpack

    from corobot.link import wire

    return {"wire_version": wire.VERSION_3, "frame_crc": frame_crc, "elide": msgpack.packb(str(mission_id))}


def side_queues(queues: Any = None, stats_period_s: float | None = None) -> Any:
    """The message-class queues a link side runs (default :data:`link.presets.DEFAULT_QUEUES`), checked to
    hold a class for every topic kind, with ``stats_period_s`` checked too; ConfigError naming the field."""
    import math

    if queues is None:
        from corobot.link.presets import DEFAULT_QUEUES

        queues = DEFAULT_QUEUES
    missing = sorted(c for c in KIND_OF_CLASS if c not in queues)
    if missing:
        raise ConfigError(
            "queues", f"need a message class for every topic kind and for hellos; missing: {', '.join(missing)}"
        )
    if stats_period_s is not None and not (math.isfinite(stats_period_s) and stats_period_s > 0):
        raise ConfigError("stats_period_s", f"must be > 0 (or None), got {stats_period_s!r}")
    return queues


#: Reasons an offered payload is rejected (stats keys).
REJECT_REASONS = ("bad_key", "wrong_side", "wrong_mission", "undecodable", "not_cross_link", "wrong_kind", "too_large")


@dataclass(frozen=True, slots=True)
class Admitted:
    """A payload fit to cross: ``data`` (canonical or sealed bytes) goes in queue ``msg_class``."""

    msg_class: str
    data: bytes


@dataclass(frozen=True, slots=True)
class Accepted:
    """An offered message was queued for the link."""

    side: str  # sending side
    kind: str
    msg_id: int  # the sender endpoint's message id
    n_bytes: int  # canonical encoded bytes queued
    at_s: float


@dataclass(frozen=True, slots=True)
class Rejected:
    """An offered payload was dropped before it reached the link."""

    side: str
    key: str
    reason: str  # one of REJECT_REASONS
    detail: str  # a sentence a person can act on
    at_s: float

    def __bool__(self) -> bool:
        return False


@dataclass(frozen=True, slots=True)
class Delivery:
    """A message the link delivered: publish ``payload`` on ``key`` in ``to_side``'s session."""

    to_side: str
    key: str
    kind: str
    payload: bytes
    delivered_at_s: float  # time of arrival of its last bit (model or modem)


@dataclass(frozen=True, slots=True)
class Expiry:
    """A message left ``side``'s queue undelivered."""

    side: str  # sending side
    kind: str
    reason: str  # "ttl", "retries" or "overflow"
    at_s: float


class Gate:
    """Admission and delivery keys of one side of one mission. See the module docstring."""

    def __init__(self, side: str, mission_id: str) -> None:
        if side not in SIDES:
            raise ValueError(f"unknown side {side!r} (known: {', '.join(SIDES)})")  # a caller bug, not input
        self.side = side
        self.mission_id = topics.validate_mission_id(mission_id)
        self.rejected: dict[str, int] = {}
        self._in_key = topics.topside_in if side == TOPSIDE else topics.vehicle_in

    def reject(self, key: str, reason: str, detail: str, now: float) -> Rejected:
        """Count and return a rejection (also for callers that refuse later, e.g. ``too_large``)."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        return Rejected(self.side, key, reason, detail, now)

    def admit(self, key: Any, payload: Any, now: float) -> Admitted | Rejected:
        """Check a payload heard on ``key`` at this side. Never raises on bad input."""
        key = str(key)
        try:
            parsed = topics.parse(key)
            topics.relay_destination(key)
        except ValueError as exc:
            return self.reject(key, "bad_key", str(exc), now)
        if parsed.mission_id != self.mission_id:
            return self.reject(
                key,
                "wrong_mission",
                f"key is for mission {parsed.mission_id!r}, the link serves {self.mission_id!r}",
                now,
            )
        if parsed.side != self.side:
            return self.reject(
                key, "wrong_side", f"{key!r} heard on the {self.side} network, where nobody should publish it", now
            )
        sealed = auth.is_sealed(payload)
        try:
            msg = codec.decode(auth.peel(payload) if sealed else payload)
        except DecodeError as exc:
            return self.reject(key, "undecodable", str(exc), now)
        try:
            kind = topics.kind_of(msg)
        except TypeError:
            return self.reject(key, "not_cross_link", f"{type(msg).__name__} never crosses the link", now)
        if kind != parsed.kind:
            return self.reject(
                key, "wrong_kind", f"{type(msg).__name__} (kind {kind.value!r}) published on a {parsed.kind!s} key", now
            )
        if msg.mission_id != self.mission_id:
            return self.reject(
                key,
                "wrong_mission",
                f"message mission_id {msg.mission_id!r} on a key of mission {self.mission_id!r}",
                now,
            )
        # A sealed message passes unchanged: re-encoding would break its tag (an honest sender's bytes are canonical).
        data = auth.as_bytes(payload) if sealed else codec.encode(msg)
        if sealed and kind is topics.Kind.HEARTBEAT and auth.hello_id(data) is not None:
            return Admitted(HELLO_CLASS, data)
        return Admitted(CLASS_OF_KIND[kind], data)

    def in_key(self, msg_class: str) -> str | None:
        """The key a message of ``msg_class`` delivered to this side is published on, or None if none can be."""
        kind = KIND_OF_CLASS.get(msg_class)
        if kind is None:
            return None
        try:
            return self._in_key(self.mission_id, kind)
        except ValueError:  # a kind that does not come this way
            return None
