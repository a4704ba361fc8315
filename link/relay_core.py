"""Sans-IO core of the link relay: Zenoh payloads in, shaped deliveries and stats out.

Theory of operation
-------------------
The relay sits between two Zenoh networks, one on each side of the water. Its
shell (:mod:`link.relay`) hears every payload published on
``corobot/<m>/vehicle/out/*`` and ``corobot/<m>/topside/out/*`` and hands it
to :meth:`RelayCore.offer` with the time it was heard. The core

1. passes it through that side's :class:`link.gateway.Gate` (the half it
   shares with the split link, :mod:`link.split_core`): the key must be a
   relayed ``*/out/<kind>`` key of this mission heard on the side that
   publishes it, the payload must decode to the kind's type of this mission;
   anything else is :class:`Rejected`, counted by side and reason, never
   queued, so garbage costs no airtime;
2. takes the gate's bytes (canonical re-encoding, or sealed bytes unchanged:
   the relay has no key, the receiver verifies the tag) and pushes them
   into the sending side's :class:`~link.endpoint.Endpoint` in the message
   class named like the kind (``label_request``, ``label``, ``command``,
   ``telemetry``, ``heartbeat``, ``ack``, ``status``: see
   :data:`link.presets.DEFAULT_QUEUES`);
3. on :meth:`advance`, runs the :class:`~link.simulator.LinkSimulator` --
   the very model the experiments use -- up to ``now`` and returns a
   :class:`Delivery` for every message it delivered, to be published on the
   other side's ``*/in/<kind>`` key, plus an :class:`Expiry` for every message
   that left a queue undelivered (TTL, retries, overflow) and, every
   ``stats_period_s`` of mission time, a :class:`StatsReport`.

The core never reads a clock. Its shell waits until :meth:`next_deadline`
(the model's next event or the next stats report) and calls :meth:`advance`
with the clock's time; because the model is discrete-event, a late wake-up
does not shift the model's times, it only delays publication. That delay is
measured (``delivery_lag_s`` in the stats) so scheduling jitter is visible.

Restarts. The counters go on across a restart of the relay: give the core the
last stats of the previous run (``base_stats``, from the relay's state file)
and the mission's start (``mission_start_s``); :meth:`stats` then reports the
sums (counts, bytes, airtime, lag samples), the current queue depths, the
utilisation over the whole mission and ``restarts``. The model itself starts
afresh at ``start_s`` (what was queued or in the water when the relay stopped
was lost, as with a modem switched off), on the same mission time axis, so
blackout windows keep their mission times.

Invariants: :meth:`offer` never raises on what arrives; a rejected payload
never reaches an endpoint; time never goes back (an ``offer`` or ``advance``
earlier than the model's time is clamped to it, since callbacks on different
threads may stamp a few microseconds out of order).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from corobot.link.channel import ChannelConfig
from corobot.link.counters import DirectionCounts, StatsReport, bump, merge_stats, ratio, stats_report, with_extra
from corobot.link.endpoint import Acked, Expired
from corobot.link.gateway import (
    CLASS_OF_KIND,
    DIRECTION_OF_SENDER,
    OTHER_SIDE,
    REJECT_REASONS,
    Accepted,
    Delivery,
    Expiry,
    Gate,
    Rejected,
    side_queues,
    wire_options,
)
from corobot.link.queues import QueueConfig
from corobot.link.simulator import SIDES, TOPSIDE, VEHICLE, LinkSimulator
from corobot.shared import codec, topics
from corobot.shared.errors import ConfigError

__all__ = [
    "RelayCore",
    "Accepted",
    "Rejected",
    "Delivery",
    "Expiry",
    "StatsReport",
    "Output",
    "CLASS_OF_KIND",
    "REJECT_REASONS",
    "DIRECTION_OF_SENDER",
    "OTHER_SIDE",
    "merge_stats",
]

Output = Delivery | Expiry | StatsReport


def relay_wire_options(mission_id: str, frame_crc: bool = False) -> dict[str, Any]:
    """The relay's endpoints' wire format: the field's (:func:`link.gateway.wire_options`), by default as over
    a Micro-Modem or Iridium, whose drivers hand frames over whole: so no CRC of their own (``frame_crc=True``:
    as over a transparent modem). A model of the relay (a bare :class:`~link.simulator.LinkSimulator`) takes
    the same options."""
    return wire_options(mission_id, frame_crc=frame_crc)


class RelayCore:
    """The relay's scheduling and bookkeeping, without I/O. See the module docstring.

    ``up``/``down``: vehicle -> topside and topside -> vehicle channels.
    ``queues``: message classes; must contain one per :class:`shared.topics.Kind`.
    ``seed``: loss seed for both directions (independent streams), or None to
    use the configs' own seeds. ``stats_period_s``: mission seconds between
    :class:`StatsReport` outputs, or None for none (``report`` still works).
    """

    def __init__(
        self,
        up: ChannelConfig,
        down: ChannelConfig,
        queues: Mapping[str, QueueConfig] | None = None,
        *,
        mission_id: str = "demo",
        seed: int | None = None,
        start_s: float = 0.0,
        stats_period_s: float | None = 10.0,
        preset_name: str | None = None,
        max_payload_bytes: int = codec.DEFAULT_MAX_BYTES,
        mission_start_s: float | None = None,
        base_stats: Mapping[str, Any] | None = None,
        frame_crc: bool = False,
    ) -> None:
        queues = side_queues(queues, stats_period_s)
        try:
            self.mission_id = topics.validate_mission_id(mission_id)
        except ValueError as exc:
            raise ConfigError("mission_id", str(exc)) from None
        # the field's wire format (link.wire v3): the relay's channel hands frames over whole, as the
        # Micro-Modem's and Iridium's drivers do, so the frames carry no CRC of their own
        self.sim = LinkSimulator(
            up,
            down,
            queues,
            seed=seed,
            start_s=start_s,
            max_payload_bytes=max_payload_bytes,
            **relay_wire_options(self.mission_id, frame_crc),
        )
        self.up, self.down = up, down
        self.preset_name = preset_name
        self.start_s = float(start_s)
        self.mission_start_s = self.start_s if mission_start_s is None else min(float(mission_start_s), self.start_s)
        self.base_stats: dict[str, Any] | None = dict(base_stats) if base_stats else None
        self.stats_period_s = stats_period_s
        self._next_stats_s = self.start_s if stats_period_s is not None else math.inf
        self._stats_key = topics.link_stats(self.mission_id)
        self._counts = {VEHICLE: DirectionCounts(), TOPSIDE: DirectionCounts()}  # by sending side
        self._gates = {s: Gate(s, self.mission_id) for s in SIDES}
        self._undeliverable = 0

    @property
    def now(self) -> float:
        """The model's time: the latest ``now`` it was given."""
        return self.sim.now

    def add_blackout(self, start_s: float, end_s: float) -> None:
        """Black out both directions over ``[start_s, end_s)`` mission seconds, as a ``blackouts`` entry would."""
        self.sim.link.up.add_blackout(start_s, end_s)
        self.sim.link.down.add_blackout(start_s, end_s)

    # -- input ----------------------------------------------------------------

    def offer(self, side: str, key: str, payload: Any, now: float) -> Accepted | Rejected:
        """A payload heard on ``key`` in ``side``'s session at ``now``. Never raises on bad input."""
        if side not in SIDES:
            raise ValueError(f"unknown side {side!r} (known: {', '.join(SIDES)})")  # a shell bug, not input
        now = max(float(now), self.sim.now)
        key = str(key)
        gate = self._gates[side]
        admitted = gate.admit(key, payload, now)
        if isinstance(admitted, Rejected):
            return admitted
        msg_class, data = admitted.msg_class, admitted.data
        try:
            msg_id = self.sim.push(side, msg_class, data, now=now)
        except ValueError as exc:
            return gate.reject(key, "too_large", str(exc), now)
        counts = self._counts[side]
        bump(counts.offered_messages, msg_class)
        bump(counts.offered_bytes, msg_class, len(data))
        return Accepted(side, msg_class, msg_id, len(data), now)

    # -- time -----------------------------------------------------------------

    def next_deadline(self) -> float | None:
        """Mission time of the next model event or stats report, or None if neither is due."""
        times = [t for t in (self.sim.next_deadline(), self._next_stats_s) if t is not None and t < math.inf]
        return min(times, default=None)

    def advance(self, now: float) -> list[Output]:
        """Run the model to ``now``; return deliveries, expiries and a stats report if one is due.

        Call right before publishing: each delivery's lag ``now - delivered_at_s``
        is recorded as the scheduling delay.
        """
        now = max(float(now), self.sim.now)
        out: list[Output] = []
        for t_arrive, to_side, msg in self.sim.run_until(now):
            from_side = OTHER_SIDE[to_side]
            counts = self._counts[from_side]
            key = self._gates[to_side].in_key(msg.msg_class)
            if key is None:  # a class that does not go this way: cannot happen with offer's checks
                self._undeliverable += 1
                continue
            bump(counts.delivered_messages, msg.msg_class)
            bump(counts.delivered_bytes, msg.msg_class, len(msg.payload))
            counts.lag.add(now - t_arrive)
            out.append(Delivery(to_side, key, msg.msg_class, msg.payload, t_arrive))
        for t_event, side, event in self.sim.events():
            counts = self._counts[side]
            if isinstance(event, Expired):
                bump(counts.expired.setdefault(event.msg_class, {}), event.reason)
                out.append(Expiry(side, event.msg_class, event.reason, t_event))
            elif isinstance(event, Acked):
                bump(counts.acked, event.msg_class)
        if now >= self._next_stats_s:
            out.append(self.report(now))
            assert self.stats_period_s is not None
            periods = math.floor((now - self._next_stats_s) / self.stats_period_s) + 1
            self._next_stats_s += periods * self.stats_period_s  # skip missed periods, stay on the grid
        return out

    # -- stats ----------------------------------------------------------------

    def report(
        self, now: float | None = None, *, final: bool = False, extra: Mapping[str, Any] | None = None
    ) -> StatsReport:
        """A :class:`StatsReport` at ``now`` (default: the model's time)."""
        return stats_report(self._stats_key, with_extra(self.stats(now, final=final), self.base_stats, extra))

    def stats(self, now: float | None = None, *, final: bool = False) -> dict[str, Any]:
        """Counters as a JSON-ready dict: per direction offered/sent/delivered, drops, utilisation, depths."""
        now = self.sim.now if now is None else max(float(now), self.sim.now)
        elapsed = now - self.mission_start_s
        rejected = {s: g.rejected for s, g in self._gates.items()}
        rejected_total = sum(sum(r.values()) for r in rejected.values())
        medium = None
        if self.up.half_duplex:
            busy = self.sim.link.up.stats.occupied_s + self.sim.link.down.stats.occupied_s
            medium = ratio(busy, elapsed)
        stats = {
            "mission_id": self.mission_id,
            "preset": self.preset_name,
            "time_s": now,
            "elapsed_s": elapsed,
            "final": final,
            "half_duplex": self.up.half_duplex,
            "medium_utilisation": medium,
            "directions": {DIRECTION_OF_SENDER[s]: self._direction_stats(s, elapsed) for s in SIDES},
            "malformed_received": rejected_total,
            "rejected": {
                s: {"total": sum(r.values()), "by_reason": dict(sorted(r.items()))} for s, r in rejected.items()
            },
            "undeliverable": self._undeliverable,
            "restarts": 0,
        }
        if self.base_stats:
            stats = merge_stats(self.base_stats, stats)
            stats["restarts"] = int(self.base_stats.get("restarts", 0)) + 1
        return stats

    def _direction_stats(self, side: str, elapsed: float) -> dict[str, Any]:
        sender = self.sim.endpoint(side)
        receiver = self.sim.endpoint(OTHER_SIDE[side])
        channel = self.sim.link.up if side == VEHICLE else self.sim.link.down
        cfg = channel.config
        s, r, ch = sender.stats, receiver.stats, channel.stats
        counts = self._counts[side]
        drops = {"overflow": s.overflow_drops, "ttl": s.expired_ttl, "retries": s.expired_retries}
        return {
            "from": side,
            "to": OTHER_SIDE[side],
            "bitrate_bps": cfg.bitrate_bps,
            "offered": counts.offered_dict(),
            "sent": {
                "transmissions": ch.transmissions,
                "frames": ch.frames_sent,
                "bytes": ch.bytes_sent,
                "payload_bytes": s.payload_bytes_sent,
                "messages_unreliable": s.messages_sent,
                "messages_acked": s.messages_acked,
                "acked_by_class": dict(sorted(counts.acked.items())),
            },
            "delivered": {**counts.delivered_dict(), "frames": ch.frames_delivered, "frame_bytes": ch.bytes_delivered},
            "retransmissions": s.retransmissions,
            "frames_lost": {"random": ch.frames_lost_random, "blackout": ch.frames_lost_blackout},
            "drops": drops,
            "expired_by_class": counts.expired_dict(),
            "receiver": {
                "malformed_frames": r.malformed,
                "wrong_version_frames": r.wrong_version,
                "duplicates": r.duplicates,
                "reassembly_timeouts": r.reassembly_timeouts,
                "acks_owed": receiver.acks_owed(),
            },
            "airtime_s": ch.airtime_s,
            "utilisation": ratio(ch.airtime_s, elapsed),
            "queue_depth": {c: sender.queued(c) for c in sender.classes},
            "queued": sender.queued(),
            "delivery_lag_s": counts.lag.as_dict(),
        }
