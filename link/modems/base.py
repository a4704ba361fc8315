"""The interface every modem driver implements: a sans-IO translator between
endpoint frames and one modem's serial protocol.

Theory of operation
-------------------
A split-link side (:mod:`link.split_core`) owns one :class:`ModemDriver`. The
side's shell reads bytes from the serial port and hands them to :meth:`feed`;
whatever comes back in :class:`DriverOutput` is acted on: ``to_port`` is written
to the port, ``frames`` (endpoint frames the far side sent) go to the endpoint,
``transmitted`` tells the side that the modem finished sending, and ``errors``
are counted drops (one line each) -- nothing a modem says may raise.

A driver never reads a clock and never blocks: ``now`` is always passed in and
:meth:`next_deadline` says when :meth:`tick` must be called (a timeout, a retry,
a mailbox check). The side calls :meth:`transmit` only when :meth:`ready` is
True, with at most ``frames_per_transmission`` frames of at most
``frame_bytes`` bytes each: one modem transmission (an acoustic packet, one SBD
message).

Construction (the convention :data:`link.modems.DRIVERS` entries follow): the
split link calls ``DRIVERS[name](side=..., tx=..., rx=...)`` with keywords only:
``side`` is ``"vehicle"`` or ``"topside"``, ``tx`` the
:class:`link.channel.ChannelConfig` of the direction this side sends (from the
preset and overrides: ``tx.frame_bytes``, ``tx.frames_per_transmission``,
``tx.bitrate_bps``, ...), ``rx`` the direction it receives. A driver takes what
it needs and ignores the rest; any further keyword must have a default.
``frame_bytes``/``frames_per_transmission`` must not exceed ``tx``'s.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field


@dataclass
class DriverOutput:
    """What one driver call asks of the shell and tells the side."""

    to_port: bytes = b""
    """Bytes to write to the serial port now."""
    frames: list[bytes] = field(default_factory=list)
    """Endpoint frames received from the far side."""
    transmitted: int = 0
    """Transmissions the modem reported done."""
    errors: list[str] = field(default_factory=list)
    """One line each: modem errors, bad sentences (counted drops)."""

    def merge(self, other: "DriverOutput") -> "DriverOutput":
        """This output followed by ``other`` (a new object; neither is changed)."""
        return DriverOutput(
            to_port=self.to_port + other.to_port,
            frames=self.frames + other.frames,
            transmitted=self.transmitted + other.transmitted,
            errors=self.errors + other.errors,
        )


class ModemDriver(abc.ABC):
    """Sans-IO driver of one modem on a serial port: never reads a clock, never blocks."""

    name: str
    """"micromodem", "iridium", "transparent"."""
    frame_bytes: int
    """Largest endpoint frame one modem frame carries."""
    frames_per_transmission: int
    """Endpoint frames per modem transmission (packet / SBD message)."""
    checks_integrity: bool = False
    """True if every frame this driver returns is exactly a frame the far side sent, whole and unchanged
    (the modem's own CRC and a checked, length-delimited serial format): the endpoint's frames then carry
    no CRC of their own (:mod:`link.wire`, v2)."""

    @abc.abstractmethod
    def start(self, now: float) -> DriverOutput:
        """Configure the modem (e.g. ``$CCCFG``, ``AT&K0``, ``AT+SBDMTA=1``)."""

    @abc.abstractmethod
    def ready(self, now: float) -> bool:
        """True when the modem may transmit now (idle, configured)."""

    @abc.abstractmethod
    def transmit(self, frames: list[bytes], now: float) -> DriverOutput:
        """Send one transmission; only when :meth:`ready`."""

    @abc.abstractmethod
    def feed(self, data: bytes, now: float) -> DriverOutput:
        """Bytes read from the port (any chunking; partial lines are kept)."""

    @abc.abstractmethod
    def tick(self, now: float) -> DriverOutput:
        """Timers: timeouts, retries, mailbox checks."""

    @abc.abstractmethod
    def next_deadline(self) -> float | None:
        """When :meth:`tick` must next be called, or None if nothing is pending."""
