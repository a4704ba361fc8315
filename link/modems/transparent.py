"""Driver of a transparent serial modem: endpoint frames as COBS packets on the byte stream, paced to the channel.

Theory of operation
-------------------
A transparent modem (an acoustic modem in "transparent"/data mode, a radio
serial bridge) carries whatever bytes it is given and writes out whatever it
hears; it knows nothing of frames. So this driver delimits endpoint frames
itself, with COBS (Consistent Overhead Byte Stuffing, Cheshire & Baker,
IEEE/ACM ToN 1999) and a 0x00 after each frame::

    transmission := (cobs(frame) 0x00)+ 0x00

COBS rather than SLIP because its cost is fixed and small: one code byte per
254 bytes plus the delimiter (a 32-byte Micro-Modem frame costs exactly 2
bytes more), where SLIP's escaping doubles a frame of 0xC0/0xDB bytes -- at
80 bps a frame's size must be known before it is sent. The empty packet (two
0x00 in a row, which COBS never produces for a frame) ends a transmission, so a
modem or emulator that buckets bytes into packets can tell where one ends.
After garbage the stream resynchronises at the next 0x00; a chunk that is not
valid COBS, is longer than a frame, or runs on past ``2 * frame_bytes + 4``
bytes without a delimiter is a counted drop (``errors``). COBS checks
nothing, so every endpoint frame carries its own CRC-8 (:mod:`link.wire`).

Pacing. The modem buffers what it is given and sends it at its own rate, so a
driver that wrote as fast as the serial port allows would freeze the
endpoint's choice of what to send long before the water takes it. This driver
is therefore :meth:`ready` only when the previous transmission should have
left: ``overhead_s_per_transmission + bytes * 8 / bitrate_bps`` after it was
handed over, plus the one-way latency on a half-duplex channel (the medium is
occupied until the far end has heard the last bit), from ``tx`` -- the same
timing as :class:`link.channel.Channel`. It reports each such transmission
done (``transmitted``) at that time.

On a half-duplex channel a modem holds a packet while the far side's signal
occupies the water, so a frame heard *after* a hand-over means our packet had
not started yet: it starts no earlier than that frame's arrival, and the
driver moves its estimate of the start (and of when it is free) there.
Without this, the driver would think itself free while its packet still
waits, and commit the next one early (ahead of an ack the far side owes).
"""

from __future__ import annotations

import math

from corobot.link.channel import ChannelConfig
from corobot.link.modems.base import DriverOutput, ModemDriver


class CobsError(ValueError):
    """Bytes that are not a COBS packet."""


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (no 0x00 in the result; the caller appends the delimiter)."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
            continue
        block.append(byte)
        if len(block) == 254:
            out.append(255)
            out += block
            block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(packet: bytes) -> bytes:
    """Invert :func:`cobs_encode`; :class:`CobsError` for bytes it could not have produced."""
    out = bytearray()
    i, n = 0, len(packet)
    if n == 0:
        raise CobsError("empty packet")
    while i < n:
        code = packet[i]
        if code == 0:
            raise CobsError(f"0x00 inside a packet at byte {i}")
        end = i + code
        if end > n:
            raise CobsError(f"block at byte {i} claims {code - 1} bytes, only {n - i - 1} left")
        block = packet[i + 1 : end]
        if 0 in block:
            raise CobsError(f"0x00 inside a block at byte {i}")
        out += block
        i = end
        if code < 255 and i < n:
            out.append(0)
    return bytes(out)


def encode_transmission(frames: list[bytes]) -> bytes:
    """The bytes of one transmission on the serial stream: each frame COBS-encoded and delimited, then 0x00."""
    return b"".join(cobs_encode(f) + b"\x00" for f in frames) + b"\x00"


class CobsReader:
    """Splits a byte stream into packets at 0x00 (any chunking); empty packets mark transmission ends."""

    def __init__(self, max_packet_bytes: int) -> None:
        self.max_packet_bytes = max_packet_bytes
        self._buf = bytearray()
        self._overrun = False

    def feed(self, data: bytes) -> tuple[list[bytes | None], list[str]]:
        """``(packets, errors)``: each packet decoded, or None for an end-of-transmission marker."""
        packets: list[bytes | None] = []
        errors: list[str] = []
        self._buf += data
        *chunks, rest = self._buf.split(b"\x00")
        self._buf = bytearray(rest)
        for chunk in chunks:
            if self._overrun:  # the rest of a runaway packet: skip up to its delimiter
                self._overrun = False
                continue
            if not chunk:
                packets.append(None)
                continue
            try:
                packets.append(cobs_decode(bytes(chunk)))
            except CobsError as exc:
                errors.append(f"bad COBS packet ({len(chunk)} B): {exc}")
        if len(self._buf) > self.max_packet_bytes:
            errors.append(f"{len(self._buf)} B without a 0x00 delimiter: dropped (garbage on the line?)")
            self._buf.clear()
            self._overrun = True
        return packets, errors


class TransparentDriver(ModemDriver):
    """A transparent serial modem on the channel ``tx`` (sending) / ``rx`` (receiving). See the module docstring."""

    name = "transparent"

    def __init__(self, *, side: str = "", tx: ChannelConfig, rx: ChannelConfig) -> None:
        tx.validate()
        rx.validate()
        self.side = side
        self.tx, self.rx = tx, rx
        self.frame_bytes = tx.frame_bytes
        self.frames_per_transmission = tx.frames_per_transmission
        self._reader = CobsReader(2 * rx.frame_bytes + 4)
        self._started = False
        self._busy_until = -math.inf
        self._busy_pending = False  # _busy_until is still ahead of the latest tick
        self._done_at: float | None = None
        self._start_s = -math.inf  # estimated start of the latest transmission
        self._timing = (0.0, 0.0, 0.0)  # latest transmission: (overhead s, airtime s, hold s after its last bit)

    def start(self, now: float) -> DriverOutput:
        self._started = True  # nothing to configure: a transparent modem has no commands
        return DriverOutput()

    def ready(self, now: float) -> bool:
        return self._started and now >= self._busy_until

    def transmit(self, frames: list[bytes], now: float) -> DriverOutput:
        """Frames of one transmission; ValueError if not :meth:`ready` or the frames break the limits (a caller bug)."""
        if not self.ready(now):
            raise ValueError(f"transparent modem not ready at {now:.6g} s (busy until {self._busy_until:.6g} s)")
        if not frames or len(frames) > self.frames_per_transmission:
            raise ValueError(f"a transmission takes 1..{self.frames_per_transmission} frames, got {len(frames)}")
        if any(len(f) > self.frame_bytes for f in frames):
            raise ValueError(f"a frame above {self.frame_bytes} bytes")
        n_bytes = sum(len(f) for f in frames)
        done = self.tick(now)  # a previous transmission not yet reported is reported now
        self._timing = (
            self.tx.overhead_s_per_transmission,
            self.tx.airtime_s(n_bytes),
            self.tx.one_way_latency_s if self.tx.half_duplex else 0.0,
        )
        self._estimate_start(now)
        return done.merge(DriverOutput(to_port=encode_transmission(frames)))

    def _estimate_start(self, start_s: float) -> None:
        # The same sums, in the same order, as link.channel.Channel.transmit: the same instants to the bit.
        overhead, airtime, hold = self._timing
        self._start_s = start_s
        self._done_at = start_s + overhead + airtime
        self._busy_until = start_s + overhead + airtime + hold
        self._busy_pending = True

    def feed(self, data: bytes, now: float) -> DriverOutput:
        packets, errors = self._reader.feed(bytes(data))
        frames = []
        for packet in packets:
            if packet is None:
                continue
            if len(packet) > self.rx.frame_bytes:
                errors.append(f"a {len(packet)} B frame is above the {self.rx.frame_bytes} B the link carries: dropped")
                continue
            frames.append(packet)
        if frames and self.rx.half_duplex and self._done_at is not None and now > self._start_s:
            self._estimate_start(now)  # our packet is still waiting for the water: it starts no earlier than now
        return DriverOutput(frames=frames, errors=errors)

    def tick(self, now: float) -> DriverOutput:
        if now >= self._busy_until:
            self._busy_pending = False
        if self._done_at is not None and now >= self._done_at:
            self._done_at = None
            return DriverOutput(transmitted=1)
        return DriverOutput()

    def next_deadline(self) -> float | None:
        times = [t for t in (self._done_at, self._busy_until if self._busy_pending else None) if t is not None]
        return min(times, default=None)
