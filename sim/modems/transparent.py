"""Emulator of a transparent serial modem: COBS-delimited frames in from the port, into the water, and back out.

Theory of operation
-------------------
The modem's side of :mod:`link.modems.transparent`. Bytes from the driver are
split at 0x00 and COBS-decoded (:class:`link.modems.transparent.CobsReader`);
the frames gather into one transmission until the empty packet that ends it,
or until ``frames_per_transmission`` frames are in hand (a real modem's packet
is full then). Each transmission goes into the water
(:attr:`EmulatorOutput.to_water`) with the water's timing (:mod:`sim.modems.water`).
A frame the water delivers is written to the port as ``cobs(frame) 0x00``.

What a transparent modem cannot carry is dropped and counted, never raised: a
chunk that is not COBS (``bad_packets``), a frame above ``frame_bytes``
(``oversize``). The driver's own CRC catches what the emulator lets through.
"""

from __future__ import annotations

from corobot.link.channel import ChannelConfig
from corobot.link.modems.transparent import CobsReader, cobs_encode
from corobot.sim.modems.base import EmulatorOutput, ModemEmulator


class TransparentEmulator(ModemEmulator):
    """One emulated transparent modem sending on ``tx`` and receiving on ``rx``."""

    def __init__(self, *, side: str = "", tx: ChannelConfig, rx: ChannelConfig) -> None:
        self.side = side
        self.tx, self.rx = tx, rx
        self._reader = CobsReader(2 * tx.frame_bytes + 4)
        self._packet: list[bytes] = []
        self.bad_packets = 0
        self.oversize = 0
        self.frames_in = 0
        self.frames_out = 0

    def feed(self, data: bytes, now: float) -> EmulatorOutput:
        packets, errors = self._reader.feed(bytes(data))
        self.bad_packets += len(errors)
        out = EmulatorOutput()
        for packet in packets:
            if packet is None:  # end of a transmission
                if self._packet:
                    out.to_water.append(self._packet)
                    self._packet = []
                continue
            if len(packet) > self.tx.frame_bytes:
                self.oversize += 1
                continue
            self.frames_in += 1
            self._packet.append(packet)
            if len(self._packet) == self.tx.frames_per_transmission:
                out.to_water.append(self._packet)
                self._packet = []
        return out

    def from_water(self, frame: bytes, now: float) -> EmulatorOutput:
        self.frames_out += 1
        return EmulatorOutput(to_port=cobs_encode(frame) + b"\x00")

    def tick(self, now: float) -> EmulatorOutput:
        return EmulatorOutput()

    def next_deadline(self) -> float | None:
        return None
