"""Per-class send queues of the link endpoint: priorities, TTL, order, bounds, acks.

Theory of operation
-------------------
Every message class (label request, label, telemetry...) has a
:class:`QueueConfig`, with the semantics of Goby's ``DynamicBuffer``:

* **priority** grows while the class waits: the *effective priority* is
  ``priority + priority_growth_per_s * waiting_s``, where ``waiting_s`` is the
  time since the class last sent a record or since it had something to send,
  whichever is later, and at most the class's ``ttl_s`` (so a message kept
  past its TTL, below, does not climb over the classes above it). A class starved by others climbs; one that just sent
  drops back to its base. :func:`best_class` picks the highest; ties go to the
  higher base priority, then to the earlier class name (lower wire index).
* **order**: ``fifo`` classes send their oldest message first,
  ``newest_first`` their newest -- but a message partly handed out (its
  first fragments sent) is finished before any other of its class: at 80 bps
  a 35-byte heartbeat takes two transmissions, and a newer one taking its
  place after the first would waste the first for ever.
* **max_len** bounds a class: pushing into a full one drops its oldest message
  not partly handed out (one that is stays, one over the bound, until done).
* **ttl_s**: a message older than this is dropped unsent. One partly handed
  out is kept past its TTL until it is finished, or until the receiver would
  have dropped its pieces (the endpoint's ``reassembly_timeout_s`` after the
  last): dropping it would waste the pieces already in the water. At 80 bps
  with a backlog of label requests, telemetry (3 packets) got its first piece
  out in a gap and expired before the next: 3.5 % of the medium carried
  telemetry of which none ever arrived.
* **ack_required**: a sent message waits ``retry_timeout_s`` for an ack, then
  is resent whole, up to ``max_retries`` times.
* **link_share** paces a background class (heartbeats, telemetry) to the
  link, as Goby's ``blackout_time`` does, but derived from the link rather
  than typed per deployment: once a message of the class has been handed out
  whole, the class may not send again until ``transmissions x transmission_s
  / link_share`` later (``transmission_s``: how long one transmission holds
  the endpoint's transmitter, or the medium when half duplex; given to the
  endpoint by its owner), so the class takes at most that share of the
  transmitter's time. A heartbeat every second costs nothing on a LAN and
  half an 80 bps half-duplex medium; paced, it costs 2 % of either. A paced
  class still fills room left in a frame that goes anyway (after everything
  unpaced that fits): there it costs no transmission, and an acknowledgement
  so rides on the data going its way instead of waiting.

:class:`ClassQueue` holds one class's messages (:class:`Outgoing`) in push
order and counts those *ready* (not awaiting an ack), so the head and the
effective priority are cheap. What happens to a message -- framing, cutting,
acks, expiry events -- is the endpoint's (:mod:`link.endpoint`); this module
only knows which message a class would send next and how urgently.

Invariants: ``n_ready`` equals the number of messages with ``retry_at is
None``; a class with nothing ready has effective priority ``-inf`` and no head.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Literal, Mapping

from corobot.shared.config import non_negative, positive
from corobot.shared.errors import ConfigError


@dataclass(frozen=True, slots=True, kw_only=True)
class QueueConfig:
    """Queueing policy of one message class.

    ``ttl_s=None`` means the message never expires; ``retry_timeout_s=None``
    means "use the endpoint's ``default_retry_timeout_s``" (which
    :class:`~link.simulator.LinkSimulator` derives from the link round trip).
    """

    priority: float = 1.0
    priority_growth_per_s: float = 0.0
    ttl_s: float | None = None
    order: Literal["newest_first", "fifo"] = "fifo"
    max_len: int = 16
    ack_required: bool = False
    max_retries: int = 3
    retry_timeout_s: float | None = None
    link_share: float | None = None  # at most this share of the transmitter's time (see the module doc)

    def validate(self, prefix: str = "") -> None:
        if not math.isfinite(self.priority):
            raise ConfigError(prefix + "priority", f"must be finite, got {self.priority!r}")
        non_negative(prefix + "priority_growth_per_s", self.priority_growth_per_s)
        if self.ttl_s is not None:
            positive(prefix + "ttl_s", self.ttl_s)
        if self.order not in ("newest_first", "fifo"):
            raise ConfigError(prefix + "order", f"must be 'newest_first' or 'fifo', got {self.order!r}")
        if isinstance(self.max_len, bool) or not isinstance(self.max_len, int) or self.max_len < 1:
            raise ConfigError(prefix + "max_len", f"must be an integer >= 1, got {self.max_len!r}")
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise ConfigError(prefix + "max_retries", f"must be an integer >= 0, got {self.max_retries!r}")
        if self.retry_timeout_s is not None:
            positive(prefix + "retry_timeout_s", self.retry_timeout_s)
        if self.link_share is not None and not (isinstance(self.link_share, (int, float)) and 0 < self.link_share <= 1):
            raise ConfigError(prefix + "link_share", f"must be in (0, 1] (or unset), got {self.link_share!r}")


@dataclass(slots=True, eq=False)
class Outgoing:
    """One pushed message while the endpoint holds it. Times in seconds; offsets in payload bytes."""

    msg_id: int
    wire_id: int
    payload: bytes
    pushed_at: float
    expires_at: float
    fragmented: bool  # does not fit whole in an empty frame
    numbered: bool = False  # v3: goes in numbered pieces (link.wire)
    piece_seq: int = 0  # numbered: its class's message sequence number modulo link.wire.PIECE_SEQS
    piece_index: int = 0  # numbered: the index of the next piece of this attempt
    next_offset: int = 0  # first byte not yet handed out in this attempt
    piece_at: float = -math.inf  # when the last piece of this attempt was handed out (while next_offset > 0)
    transmissions: int = 0  # transmissions this attempt's pieces went in so far
    last_transmission: int = -1  # the endpoint's transmission count when a piece last went
    attempts: int = 0  # completed sends
    retry_at: float | None = None  # set while awaiting an ack


@dataclass(slots=True, eq=False)
class ClassQueue:
    """The messages of one class, with what its effective priority needs. ``index``: its wire class index."""

    name: str
    index: int
    config: QueueConfig
    retry_timeout_s: float
    messages: list[Outgoing] = field(default_factory=list)  # push order
    last_sent_at: float = -math.inf
    n_ready: int = 0  # messages not awaiting an ack
    ready_since: float = math.inf  # when n_ready last went from 0 to 1
    paced_until: float = -math.inf  # link_share: the class may not send before this
    next_piece_seq: int = 0  # link.wire v3: the sequence number of the class's next numbered message

    def head(self) -> Outgoing | None:
        if not self.n_ready:
            return None
        for m in self.messages:  # a message partly handed out is finished first, whatever the order
            if m.next_offset and m.retry_at is None:
                return m
        seq = reversed(self.messages) if self.config.order == "newest_first" else self.messages
        return next(m for m in seq if m.retry_at is None)

    def effective_priority(self, now: float) -> float:
        if not self.n_ready:
            return -math.inf
        since = max(self.last_sent_at, self.ready_since)
        waiting = max(0.0, now - since)
        if self.config.ttl_s is not None:  # growth stops at the TTL, also for a head kept past it (partly sent)
            waiting = min(waiting, self.config.ttl_s)
        return self.config.priority + self.config.priority_growth_per_s * waiting

    def became_ready(self, t: float) -> None:
        if self.n_ready == 0:
            self.ready_since = t
        self.n_ready += 1

    def became_unready(self) -> None:
        self.n_ready -= 1


def build_class_queues(
    queues: Mapping[str, QueueConfig], default_retry_timeout_s: float | None
) -> dict[str, ClassQueue]:
    """One validated :class:`ClassQueue` per class, in wire order (index = position in sorted names).

    Raises :class:`ConfigError` naming ``queues.<class>.<field>`` for a bad config, or for an
    ``ack_required`` class with no retry timeout of its own and no ``default_retry_timeout_s``.
    """
    classes: dict[str, ClassQueue] = {}
    for index, name in enumerate(sorted(queues)):
        cfg = queues[name]
        if not isinstance(cfg, QueueConfig):
            raise ConfigError(f"queues.{name}", f"expected a QueueConfig, got {type(cfg).__name__}")
        cfg.validate(f"queues.{name}.")
        retry = cfg.retry_timeout_s if cfg.retry_timeout_s is not None else default_retry_timeout_s
        if cfg.ack_required and retry is None:
            raise ConfigError(
                f"queues.{name}.retry_timeout_s",
                "needed for a class with ack_required (or pass default_retry_timeout_s)",
            )
        classes[name] = ClassQueue(name, index, cfg, float(retry or 0.0))
    return classes


def best_class(
    classes: Iterable[ClassQueue], now: float, skipped: set[str], paced_too: bool = False
) -> ClassQueue | None:
    """The class whose head goes next at ``now`` (see the module docstring), ignoring ``skipped`` names and,
    unless ``paced_too``, classes still waiting out their ``link_share`` pace."""
    best, best_key = None, None
    for q in classes:
        if q.name in skipped or q.head() is None or (q.paced_until > now and not paced_too):
            continue
        key = (q.effective_priority(now), q.config.priority, -q.index)
        if best_key is None or key > best_key:
            best, best_key = q, key
    return best
