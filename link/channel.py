"""One direction of a physical link, sans-IO: bitrate, latency, frames, loss, blackouts.

Theory of operation
-------------------
A :class:`Channel` models one transmitter and one receiver (vehicle -> topside,
say). It never reads a clock and never sleeps: the caller passes ``now`` (seconds
of mission time) and asks :meth:`Channel.next_deadline` when to come back.

A *transmission* (a modem "packet") is up to ``frames_per_transmission`` frames
of at most ``frame_bytes`` bytes each, sent back to back after a fixed
acquisition/preamble/turnaround time. For a transmission started at ``t0``, frame
``i`` (0-based) whose bytes, together with those of the frames before it, add up
to ``B_i`` is delivered at::

    t0 + overhead_s_per_transmission + B_i * 8 / bitrate_bps + latency

where ``latency`` is ``latency_s`` or ``range_m / sound_speed_m_per_s`` (1500 m/s
by default). Only payload bytes count: the modem's own framing, coding and
CRC are folded into ``overhead_s_per_transmission`` and the bitrate.

The transmitter is busy (cannot start another transmission) until the last bit
has left: ``t0 + overhead + B_last * 8 / bitrate``. In half-duplex mode the two
directions share a :class:`DuplexMedium`, and a transmission occupies it from
``t0`` until its last frame is delivered (last bit arrives at the far end), for
*both* sides: neither may start a transmission while the medium is occupied.
This is how acoustic modems are driven in practice (one slot = transmission +
propagation), and it means that when both sides are waiting they become free at
the same instant, so a scheduler can share the medium fairly (see
:class:`link.simulator.LinkSimulator`).

Loss: every frame is lost independently with ``loss_probability``, drawn from a
``numpy.random.Generator`` seeded with ``seed`` (one draw per frame, in
transmission order, so the loss pattern is a function of the seed and the
sequence of frames sent). A frame is also lost if any blackout interval
overlaps ``(t0, delivery)`` -- from the start of its transmission, when the
receiver must acquire the preamble, until its last bit arrives.

Blackouts: ``(start_s, end_s)`` intervals, half-open ``[start, end)``, during
which nothing is transmitted or received. A transmission is **refused** (not
deferred) while in a blackout: :meth:`can_transmit` is False,
:meth:`transmit` raises ``ValueError``, and :meth:`next_transmit_time` says when
it may start. Refusing keeps the choice of *what* to send with the endpoint
until the moment the channel actually opens; deferring would freeze a choice
made before the blackout (a thumbnail that a newer one should replace, a
message whose TTL runs out meanwhile).

Invariants: :meth:`poll` returns frames in delivery order with non-decreasing
delivery times, each at most once; lost frames never appear; two transmissions
from the same channel never overlap in time.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from dataclasses import dataclass

import numpy as np

from corobot.shared.config import non_negative, positive, probability
from corobot.shared.errors import ConfigError

SOUND_SPEED_M_PER_S = 1500.0
"""Nominal speed of sound in sea water, used to turn range into one-way delay."""


@dataclass(frozen=True, slots=True, kw_only=True)
class ChannelConfig:
    """Shape of one direction of a link. Units are in the names.

    Exactly one of ``latency_s`` (fixed one-way delay) and ``range_m`` (delay =
    range / ``sound_speed_m_per_s``) must be given.
    """

    bitrate_bps: float
    frame_bytes: int
    latency_s: float | None = None
    range_m: float | None = None
    sound_speed_m_per_s: float = SOUND_SPEED_M_PER_S
    frames_per_transmission: int = 1
    overhead_s_per_transmission: float = 0.0
    loss_probability: float = 0.0
    half_duplex: bool = False
    blackouts: tuple[tuple[float, float], ...] = ()
    seed: int = 0

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first bad field."""
        positive("bitrate_bps", self.bitrate_bps)
        if isinstance(self.frame_bytes, bool) or not isinstance(self.frame_bytes, int):
            raise ConfigError("frame_bytes", f"must be an integer, got {self.frame_bytes!r}")
        positive("frame_bytes", self.frame_bytes)
        if (self.latency_s is None) == (self.range_m is None):
            raise ConfigError(
                "latency_s",
                "give exactly one of latency_s and range_m "
                f"(got latency_s={self.latency_s!r}, range_m={self.range_m!r})",
            )
        if self.latency_s is not None:
            non_negative("latency_s", self.latency_s)
        if self.range_m is not None:
            non_negative("range_m", self.range_m)
        positive("sound_speed_m_per_s", self.sound_speed_m_per_s)
        if isinstance(self.frames_per_transmission, bool) or not isinstance(self.frames_per_transmission, int):
            raise ConfigError("frames_per_transmission", f"must be an integer, got {self.frames_per_transmission!r}")
        positive("frames_per_transmission", self.frames_per_transmission)
        non_negative("overhead_s_per_transmission", self.overhead_s_per_transmission)
        probability("loss_probability", self.loss_probability)
        for name in ("bitrate_bps", "overhead_s_per_transmission"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(name, f"must be finite, got {getattr(self, name)!r}")
        for i, interval in enumerate(self.blackouts):
            if len(interval) != 2:
                raise ConfigError(f"blackouts[{i}]", f"must be (start_s, end_s), got {interval!r}")
            start, end = interval
            try:
                ok = math.isfinite(start) and end > start
            except TypeError:
                ok = False
            if not ok:
                raise ConfigError(f"blackouts[{i}]", f"need a finite start_s < end_s, got {interval!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError("seed", f"must be a non-negative integer, got {self.seed!r}")

    @property
    def one_way_latency_s(self) -> float:
        """Propagation delay in seconds (from ``latency_s`` or ``range_m``)."""
        if self.latency_s is not None:
            return float(self.latency_s)
        return float(self.range_m) / self.sound_speed_m_per_s  # type: ignore[arg-type]

    @property
    def packet_bytes(self) -> int:
        """Largest payload of one transmission: frames_per_transmission * frame_bytes."""
        return self.frames_per_transmission * self.frame_bytes

    def airtime_s(self, n_bytes: int) -> float:
        """Seconds to clock ``n_bytes`` payload bytes out at ``bitrate_bps``."""
        return n_bytes * 8.0 / self.bitrate_bps

    def full_transmission_s(self) -> float:
        """Start of a full transmission to delivery of its last frame, seconds."""
        return self.overhead_s_per_transmission + self.airtime_s(self.packet_bytes) + self.one_way_latency_s


@dataclass(slots=True)
class ChannelStats:
    """Counters for telemetry. Frames/bytes are payload only."""

    transmissions: int = 0
    frames_sent: int = 0
    bytes_sent: int = 0
    frames_delivered: int = 0
    bytes_delivered: int = 0
    frames_lost_random: int = 0
    frames_lost_blackout: int = 0
    airtime_s: float = 0.0  # transmitter keyed: overhead + payload bits, summed over transmissions
    occupied_s: float = 0.0  # start of each transmission to arrival of its last bit, summed


class DuplexMedium:
    """The shared water column of a half-duplex link.

    Each attached channel records until when its current transmission occupies
    the medium; a channel may transmit only when no *other* channel occupies it
    (its own transmitter's busy time is tracked by the channel itself).
    """

    def __init__(self) -> None:
        self._occupied_until: dict[int, float] = {}

    def attach(self, channel: "Channel") -> None:
        self._occupied_until.setdefault(id(channel), -math.inf)

    def occupy(self, channel: "Channel", until_s: float) -> None:
        self._occupied_until[id(channel)] = max(self._occupied_until.get(id(channel), -math.inf), until_s)

    def free_at(self, channel: "Channel") -> float:
        """Earliest time no channel other than ``channel`` occupies the medium."""
        others = [t for key, t in self._occupied_until.items() if key != id(channel)]
        return max(others, default=-math.inf)


class Channel:
    """One direction of a link. See the module docstring for the timing model."""

    def __init__(self, config: ChannelConfig, *, medium: DuplexMedium | None = None) -> None:
        config.validate()
        self.config = config
        self._latency_s = config.one_way_latency_s
        self._rng = np.random.default_rng(config.seed)
        self._blackouts = tuple(sorted((float(a), float(b)) for a, b in config.blackouts))
        self._medium = medium
        if medium is not None:
            medium.attach(self)
        self._busy_until = -math.inf
        self._in_flight: list[tuple[float, int, bytes]] = []  # heap of (delivery_s, seq, frame)
        self._seq = 0
        self._last_now = -math.inf
        self.stats = ChannelStats()

    def add_blackout(self, start_s: float, end_s: float) -> None:
        """One more blackout interval, decided while running (the relay's ``--blackout-on-signal``)."""
        start_s, end_s = float(start_s), float(end_s)
        if not (math.isfinite(start_s) and math.isfinite(end_s) and start_s < end_s):
            raise ValueError(f"need a finite start_s < end_s, got ({start_s!r}, {end_s!r})")
        self._blackouts = tuple(sorted(self._blackouts + ((start_s, end_s),)))

    # -- queries ---------------------------------------------------------------

    def blackout_at(self, t: float) -> tuple[float, float] | None:
        """The blackout interval containing ``t``, or None."""
        for start, end in self._blackouts:
            if start <= t < end:
                return (start, end)
        return None

    def can_transmit(self, now: float) -> bool:
        """True if :meth:`transmit` would accept a transmission starting at ``now``."""
        self._see(now)
        return self.next_transmit_time(now) <= now

    def next_transmit_time(self, now: float) -> float:
        """Earliest time >= ``now`` at which a transmission may start.

        Accounts for this transmitter being busy, the other side occupying a
        half-duplex medium, and blackouts (a blackout that begins when the
        transmitter frees pushes the time to its end).
        """
        t = max(now, self._busy_until)
        if self._medium is not None:
            t = max(t, self._medium.free_at(self))
        while (blackout := self.blackout_at(t)) is not None:
            t = blackout[1]
        return t

    def next_deadline(self) -> float | None:
        """Earliest future time at which something changes, or None.

        That is the next delivery, or the moment a transmission becomes possible
        again (transmitter frees, the medium frees, a blackout the channel is in
        ends) if that is later than the latest ``now`` this channel was given.
        """
        candidates = []
        if self._in_flight:
            candidates.append(self._in_flight[0][0])
        if self._last_now > -math.inf:
            t = self.next_transmit_time(self._last_now)
            if t > self._last_now:
                candidates.append(t)
        return min(candidates, default=None)

    # -- actions ---------------------------------------------------------------

    def transmit(self, frames: list[bytes], now: float) -> float:
        """Start a transmission of ``frames`` at ``now``; return when the transmitter frees.

        Full duplex: the return value is when the last bit has left. Half duplex:
        it is when the last bit has arrived (the medium is occupied until then).
        Raises ``ValueError`` if the channel is busy, in a blackout, or the
        frames are too many, too big, or empty.
        """
        cfg = self.config
        self._see(now)
        if not frames:
            raise ValueError("a transmission needs at least one frame")
        if len(frames) > cfg.frames_per_transmission:
            raise ValueError(f"{len(frames)} frames exceed frames_per_transmission={cfg.frames_per_transmission}")
        for i, frame in enumerate(frames):
            if not isinstance(frame, (bytes, bytearray, memoryview)):
                raise ValueError(f"frame {i} is {type(frame).__name__}, not bytes")
            if len(frame) > cfg.frame_bytes:
                raise ValueError(f"frame {i} has {len(frame)} bytes > frame_bytes={cfg.frame_bytes}")
        start = self.next_transmit_time(now)
        if start > now:
            if self.blackout_at(now) is not None:
                why = f"in a blackout until {start:.6g} s"
            else:
                why = f"busy until {start:.6g} s"
            raise ValueError(f"cannot transmit at {now:.6g} s: {why}")

        self.stats.transmissions += 1
        total = 0
        delivery = now
        for frame in frames:
            frame = bytes(frame)
            total += len(frame)
            delivery = now + cfg.overhead_s_per_transmission + cfg.airtime_s(total) + self._latency_s
            self.stats.frames_sent += 1
            self.stats.bytes_sent += len(frame)
            lost_random = bool(self._rng.random() < cfg.loss_probability)
            if self._blackout_overlaps(now, delivery):
                self.stats.frames_lost_blackout += 1
            elif lost_random:
                self.stats.frames_lost_random += 1
            else:
                heapq.heappush(self._in_flight, (delivery, self._seq, frame))
                self._seq += 1
        tx_end = now + cfg.overhead_s_per_transmission + cfg.airtime_s(total)
        self.stats.airtime_s += tx_end - now
        self.stats.occupied_s += delivery - now
        if self._medium is not None:
            self._busy_until = delivery
            self._medium.occupy(self, delivery)
        else:
            self._busy_until = tx_end
        return self._busy_until

    def poll(self, now: float) -> list[tuple[float, bytes]]:
        """Frames delivered at or before ``now``: ``[(delivery_s, frame), ...]`` in order."""
        self._see(now)
        out = []
        while self._in_flight and self._in_flight[0][0] <= now:
            delivery, _, frame = heapq.heappop(self._in_flight)
            self.stats.frames_delivered += 1
            self.stats.bytes_delivered += len(frame)
            out.append((delivery, frame))
        return out

    # -- internals -------------------------------------------------------------

    def _see(self, now: float) -> None:
        if now > self._last_now:
            self._last_now = now

    def _blackout_overlaps(self, start: float, end: float) -> bool:
        return any(b_start < end and start < b_end for b_start, b_end in self._blackouts)


class Link:
    """Both directions of a point-to-point link: ``up`` (vehicle -> topside) and ``down``.

    If the configs ask for half duplex, both channels share one
    :class:`DuplexMedium`. The two configs must agree on ``half_duplex``.
    """

    def __init__(self, up: ChannelConfig, down: ChannelConfig) -> None:
        if up.half_duplex != down.half_duplex:
            raise ConfigError(
                "half_duplex", f"both directions must agree (up={up.half_duplex}, down={down.half_duplex})"
            )
        self.medium = DuplexMedium() if up.half_duplex else None
        self.up = Channel(up, medium=self.medium)
        self.down = Channel(down, medium=self.medium)

    def next_deadline(self) -> float | None:
        return min((t for t in (self.up.next_deadline(), self.down.next_deadline()) if t is not None), default=None)


def with_seed(config: ChannelConfig, seed: int) -> ChannelConfig:
    """A copy of ``config`` with a different loss seed."""
    return dataclasses.replace(config, seed=seed)
