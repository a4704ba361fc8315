"""WHOI Micro-Modem driver: endpoint frames <-> the modem's NMEA 0183 serial interface.

Theory of operation
-------------------
Every line on the port is an NMEA sentence, ``$`` + talker + id + ``,``-separated
fields + ``*HH`` + CR LF, where ``HH`` is the XOR of every byte between ``$`` and
``*`` in two hex digits (:func:`nmea_checksum`). The host talks as ``CC``, the
modem answers as ``CA`` (``SN`` for navigation). Sentence formats follow the
Micro-Modem Software Interface Guide as Goby3's ``MMDriver`` implements it.

Start (:meth:`MicroModemDriver.start`), as Goby3's ``MMDriver::write_cfg``:
``$CCCFG,CST,1`` (``$CACST`` receive statistics after each packet),
``$CCCFG,SRC,<address>`` (the modem's address must be ours, as Goby enforces),
``$CCCFG,REV,1`` (a periodic ``$CAREV`` heartbeat, which also shows a reboot
as ``$CAREV,..,INIT``), ``$CCCFG,RXP,1`` (``$CARXP`` when a packet starts
arriving) and ``$CCCFG,TXF,1`` (``$CATXF`` at the end of each acoustic packet);
then, given a UTC clock (``utc_now``), the modem's clock as Goby's
``set_clock`` does: ``$CCTMS,<ISO 8601 time>,0`` on a Micro-Modem 2 (firmware
revision 2 or later, from ``$CAREV``), else ``$CCCLK,Y,M,D,h,m,s``, each one
second ahead (the modem applies it at the next second), answered by
``$CATMS`` / ``$CACLK``. Commands go out one at a time: each waits for the
modem's echo (``$CACFG`` with the same name and value, ``$CACYC`` for
``$CCCYC``, ``$CATXD`` for ``$CCTXD``), is written again after
``command_timeout_s`` and given up (one error line) after ``command_tries``
writes -- Goby's write queue. A configuration the firmware refuses
(``$CAERR`` naming ``CFG``) is given up at once, one error line; a refused
``TXF`` is replaced by ``$CCCFG,XST,1``, whose ``$CAXST`` (transmit
statistics, one per packet) then marks the end of each packet. The driver is
ready once every configuration command is done and the modem has been heard
at least once. Keep-alive: when the modem has said nothing for
``keepalive_s`` while the driver is idle, ``$CCCFQ,SRC`` (Goby's keep-alive);
no answer after ``command_tries`` makes the driver not ready until the modem
speaks again.

One transmission is one cycle::

    host  $CCCYC,0,SRC,DEST,RATE,ACK,N       N frames follow
    modem $CACYC,0,SRC,DEST,RATE,ACK,N       echo
    modem $CADRQ,HHMMSS,SRC,DEST,ACK,NB,F    data request for frame F (1-based), at most NB bytes
    host  $CCTXD,SRC,DEST,ACK,HEX            frame F-1, hex; an empty HEX when we have none
    modem $CATXD,SRC,DEST,ACK,NB             echo  (then the next $CADRQ ...)
    modem $CATXP,NB / $CATXF,NB              start / end of the acoustic packet

It is done at its last end-of-packet report (``$CATXF``, or ``$CAXST`` where
TXF was refused) once every frame was handed over: at rate 0 the cycle-init
mini-packet has one of its own, so two are counted there -- whether the
mini-packet's comes before or after the data requests. A ``$CAERR`` during a cycle, a reboot, or no progress for
``cycle_timeout_s`` abandons it with one error line, and the driver is ready
again. A data request we did not expect (a remote polled us) is answered with
an empty ``$CCTXD``, as Goby does, so the modem stops asking.

Receiving: ``$CARXD,SRC,DEST,ACK,F,HEX`` gives one frame if DEST is our address
or 0 (broadcast); an empty HEX is the sender's "no data" and gives nothing
(Goby drops blank frames too). ``$CAMSG,BAD_CRC`` is a counted drop,
``$CAACK`` (a modem-level ack of frame F) is counted in :attr:`acks`.

Frames per packet and bytes per frame by rate (Goby ``PACKET_FRAME_COUNT`` /
``PACKET_SIZE``): 0 FSK 1 x 32, 1 and 2 PSK 3 x 64, 3 and 4 PSK 2 x 256,
5 PSK 8 x 256. Frames keep their exact length (no padding). A frame that
reaches the host passed the modem's CRC and came in a sentence whose checksum
covers its hex digits, so the driver :attr:`checks_integrity` and the
endpoint's frames carry no CRC of their own (:mod:`link.wire` v2).

Outside input never raises: a line that is not a sentence, has a bad or
missing checksum, or has fields that do not parse is one line in
``DriverOutput.errors``; a partial line is kept until its end arrives; a line
longer than any sentence the modem sends is dropped.
"""

from __future__ import annotations

import binascii
from collections import deque
from dataclasses import dataclass, field

from corobot.link.channel import ChannelConfig
from corobot.link.modems.base import DriverOutput, ModemDriver
from corobot.shared.errors import ConfigError

FRAMES_PER_PACKET = (1, 3, 3, 2, 2, 8)
"""Frames per packet, by rate 0..5 (Goby MMDriver PACKET_FRAME_COUNT)."""
FRAME_BYTES = (32, 64, 64, 256, 256, 256)
"""Bytes per frame, by rate 0..5 (Goby MMDriver PACKET_SIZE)."""
MAX_ADDRESS = 127
SIDE_ADDRESSES = {"vehicle": 1, "topside": 2}
PEER_ADDRESSES = {"vehicle": 2, "topside": 1}
MAX_LINE_BYTES = 1024  # a $CARXD of 256 bytes is ~540 characters


def _fits(rate: int, tx: ChannelConfig) -> bool:
    return FRAME_BYTES[rate] <= tx.frame_bytes and FRAMES_PER_PACKET[rate] <= tx.frames_per_transmission


def rate_for(tx: ChannelConfig | None) -> int:
    """The rate with the largest packet whose frames fit ``tx`` (rate 0 if ``tx`` is None); ConfigError if none."""
    if tx is None:
        return 0
    fits = [r for r in range(6) if _fits(r, tx)]
    if not fits:
        table = ", ".join(f"{r}: {FRAMES_PER_PACKET[r]} x {FRAME_BYTES[r]} B" for r in range(6))
        raise ConfigError(
            "micromodem.rate",
            f"no Micro-Modem rate fits the link's {tx.frames_per_transmission} x "
            f"{tx.frame_bytes} B frames (rates {table})",
        )
    return max(fits, key=lambda r: (FRAME_BYTES[r] * FRAMES_PER_PACKET[r], -r))


class NMEAError(ValueError):
    """A line that is not a valid NMEA sentence (the message says why)."""


def nmea_checksum(body: str) -> int:
    """XOR of the bytes of ``body`` (the text between ``$`` and ``*``)."""
    value = 0
    for byte in body.encode("ascii"):
        value ^= byte
    return value


def nmea_sentence(name: str, *fields: object) -> bytes:
    """``$NAME,f1,f2,...*HH`` + CR LF, as bytes; ``name`` is talker + id, e.g. ``CCCYC``."""
    body = ",".join([name, *(str(f) for f in fields)])
    return f"${body}*{nmea_checksum(body):02X}\r\n".encode("ascii")


def parse_nmea(line: str, *, require_checksum: bool = True) -> tuple[str, list[str]]:
    """``(name, fields)`` of one sentence (no line end); raises :class:`NMEAError`."""
    if not line.startswith("$"):
        raise NMEAError(f"not an NMEA sentence: {line[:40]!r}")
    body, star, given = line[1:].partition("*")
    if star:
        if len(given) != 2:
            raise NMEAError(f"bad checksum field {given[:8]!r} in {line[:40]!r}")
        try:
            want = int(given, 16)
        except ValueError:
            raise NMEAError(f"bad checksum field {given!r} in {line[:40]!r}") from None
        try:
            got = nmea_checksum(body)
        except UnicodeEncodeError:
            raise NMEAError(f"non-ASCII sentence {line[:40]!r}") from None
        if got != want:
            raise NMEAError(f"checksum {want:02X} != computed {got:02X} in {line[:40]!r}")
    elif require_checksum:
        raise NMEAError(f"no checksum in {line[:40]!r}")
    name, *fields = body.split(",")
    if len(name) != 5 or not name.isalnum():
        raise NMEAError(f"bad sentence name {name[:8]!r}")
    return name.upper(), fields


def hhmmss(now: float) -> str:
    """Time of day of ``now`` (seconds) as the modem prints it."""
    t = int(now) % 86400
    return f"{t // 3600:02d}{t // 60 % 60:02d}{t % 60:02d}"


def decode_hex(text: str) -> bytes:
    """Hex field -> bytes; raises :class:`NMEAError`."""
    try:
        return binascii.unhexlify(text)
    except (binascii.Error, ValueError):
        raise NMEAError(f"bad hex data {text[:16]!r}") from None


def as_int(text: str, what: str, low: int, high: int) -> int:
    """A decimal field within ``[low, high]``; raises :class:`NMEAError`."""
    try:
        value = int(text)
    except ValueError:
        raise NMEAError(f"{what} is not an integer: {text[:16]!r}") from None
    if not low <= value <= high:
        raise NMEAError(f"{what} {value} outside {low}..{high}")
    return value


class LineBuffer:
    """Bytes in any chunking -> complete lines (CR and/or LF end a line; empty lines skipped)."""

    def __init__(self, max_bytes: int = MAX_LINE_BYTES) -> None:
        self._buf = bytearray()
        self._max = max_bytes

    def feed(self, data: bytes) -> tuple[list[str], list[str]]:
        """``(lines, errors)``: the lines completed by ``data``, and overlong lines dropped."""
        self._buf += data
        lines, errors = [], []
        while True:
            ends = [i for i in (self._buf.find(b"\r"), self._buf.find(b"\n")) if i >= 0]
            if not ends:
                break
            end = min(ends)
            raw, self._buf = bytes(self._buf[:end]), self._buf[end + 1 :]
            if len(raw) > self._max:
                errors.append(f"line of {len(raw)} bytes dropped (longer than any sentence)")
            elif raw.strip():
                lines.append(raw.strip().decode("ascii", errors="replace"))
        if len(self._buf) > self._max:
            errors.append(f"{len(self._buf)} bytes without a line end dropped")
            self._buf.clear()
        return lines, errors


@dataclass
class _Command:
    name: str
    fields: tuple[str, ...]
    sent_at: float | None = None
    tries: int = 0

    def wire(self) -> bytes:
        return nmea_sentence(self.name, *self.fields)


@dataclass
class _Cycle:
    frames: list[bytes]
    deadline: float
    ends_expected: int = 1  # end-of-packet reports: 2 at rate 0 (the cycle-init mini-packet has its own)
    ends_seen: int = 0
    handed_over: set[int] = field(default_factory=set)

    @property
    def all_handed_over(self) -> bool:
        return len(self.handed_over) == len(self.frames)


class MicroModemDriver(ModemDriver):
    """Sans-IO driver of a WHOI Micro-Modem (see the module docstring).

    Built as every driver is (:mod:`link.modems.base`): ``side`` picks the
    default addresses (vehicle 1, topside 2; each one's ``dest`` is the other),
    ``tx`` the rate: the largest packet of the rates whose frames fit ``tx``
    (``whoi-fsk0``'s 1 x 32 B -> rate 0, ``whoi-psk5``'s 8 x 256 B -> rate 5).
    ``address``/``dest``/``rate`` override them; ``ack`` asks for modem-level
    acks (off by default: the endpoint acks for itself).
    """

    name = "micromodem"
    checks_integrity = True  # the modem's CRC over each acoustic frame; NMEA checksum over the hex, exact length

    def __init__(
        self,
        *,
        side: str = "vehicle",
        tx: ChannelConfig | None = None,
        rx: ChannelConfig | None = None,
        address: int | None = None,
        dest: int | None = None,
        rate: int | None = None,
        ack: bool = False,
        command_timeout_s: float = 5.0,
        command_tries: int = 3,
        cycle_timeout_s: float = 30.0,
        keepalive_s: float | None = 10.0,
        utc_now=None,
    ) -> None:
        if side not in SIDE_ADDRESSES:
            raise ConfigError("micromodem.side", f"must be one of {', '.join(SIDE_ADDRESSES)}, got {side!r}")
        address = SIDE_ADDRESSES[side] if address is None else address
        dest = PEER_ADDRESSES[side] if dest is None else dest
        rate = rate_for(tx) if rate is None else rate
        for key, value, low in (("address", address, 1), ("dest", dest, 0)):
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= MAX_ADDRESS:
                raise ConfigError(f"micromodem.{key}", f"must be an integer {low}..{MAX_ADDRESS}, got {value!r}")
        if isinstance(rate, bool) or not isinstance(rate, int) or not 0 <= rate <= 5:
            raise ConfigError("micromodem.rate", f"must be a packet type 0..5, got {rate!r}")
        if tx is not None and not _fits(rate, tx):
            raise ConfigError(
                "micromodem.rate",
                f"rate {rate} sends {FRAMES_PER_PACKET[rate]} x "
                f"{FRAME_BYTES[rate]} B, more than the link's {tx.frames_per_transmission} x "
                f"{tx.frame_bytes} B",
            )
        if keepalive_s is not None and not keepalive_s > 0:
            raise ConfigError("micromodem.keepalive_s", f"must be > 0 (or None: none), got {keepalive_s!r}")
        for key, seconds in (("command_timeout_s", command_timeout_s), ("cycle_timeout_s", cycle_timeout_s)):
            if not seconds > 0:
                raise ConfigError(f"micromodem.{key}", f"must be > 0, got {seconds!r}")
        if isinstance(command_tries, bool) or not isinstance(command_tries, int) or command_tries < 1:
            raise ConfigError("micromodem.command_tries", f"must be an integer >= 1, got {command_tries!r}")
        self.side = side
        self.address, self.dest, self.rate, self.ack = address, dest, rate, bool(ack)
        self.frame_bytes = FRAME_BYTES[rate]
        self.frames_per_transmission = FRAMES_PER_PACKET[rate]
        self._command_timeout_s = float(command_timeout_s)
        self._command_tries = command_tries
        self._cycle_timeout_s = float(cycle_timeout_s)
        self._lines = LineBuffer()
        self._queue: deque[_Command] = deque()
        self._configuring = False
        self._started = False
        self._heard = False
        self._cycle: _Cycle | None = None
        self._keepalive_s = keepalive_s
        self._utc_now = utc_now  # () -> datetime in UTC, from the shell; None: the modem's clock is not set
        self._last_heard_s: float | None = None
        self._end_marker = "TXF"  # "XST" when the firmware refused TXF
        self.clock_set = False
        """The modem confirmed the clock (``$CACLK`` / ``$CATMS``)."""
        self.receive_stats: list[str] | None = None
        """Fields of the last ``$CACST`` (receive statistics of the last packet heard)."""
        self.receiving_since: float | None = None
        """When the last ``$CARXP`` said a packet started arriving (None once its frames are in)."""
        self.revision: str | None = None
        """Firmware revision from the last ``$CAREV,..,AUV,<rev>``."""
        self.acks = 0
        """Modem-level acks (``$CAACK``) received for our frames."""

    # -- the ModemDriver interface ---------------------------------------------------------------

    def start(self, now: float) -> DriverOutput:
        self._started = True
        out = DriverOutput()
        self._configure(out, now)
        return out

    def ready(self, now: float) -> bool:
        return self._started and self._heard and not self._configuring and self._cycle is None and not self._queue

    def transmit(self, frames: list[bytes], now: float) -> DriverOutput:
        if not self.ready(now):
            raise ValueError("micromodem: transmit called while not ready")
        if not 1 <= len(frames) <= self.frames_per_transmission:
            raise ValueError(
                f"micromodem: {len(frames)} frames; rate {self.rate} takes 1..{self.frames_per_transmission}"
            )
        for i, frame in enumerate(frames):
            if len(frame) > self.frame_bytes:
                raise ValueError(f"micromodem: frame {i} has {len(frame)} bytes > {self.frame_bytes}")
        out = DriverOutput()
        self._cycle = _Cycle(
            frames=[bytes(f) for f in frames],
            deadline=now + self._cycle_timeout_s,
            ends_expected=2 if self.rate == 0 else 1,
        )
        self._send(out, now, "CCCYC", 0, self.address, self.dest, self.rate, int(self.ack), len(frames))
        return out

    def feed(self, data: bytes, now: float) -> DriverOutput:
        out = DriverOutput()
        lines, errors = self._lines.feed(data)
        out.errors.extend(f"micromodem: {e}" for e in errors)
        for line in lines:
            start = line.find("$")
            if start > 0:
                out.errors.append(f"micromodem: {start} bytes of garbage before a sentence dropped")
                line = line[start:]
            try:
                name, fields = parse_nmea(line)
                self._handle(out, now, name, fields)
            except NMEAError as exc:
                out.errors.append(f"micromodem: dropped line: {exc}")
        self._pump(out, now)
        return out

    def tick(self, now: float) -> DriverOutput:
        out = DriverOutput()
        head = self._queue[0] if self._queue else None
        if head is not None and head.sent_at is not None and now >= head.sent_at + self._command_timeout_s:
            if head.tries >= self._command_tries:
                out.errors.append(f"micromodem: no answer to ${head.name} after {head.tries} tries; giving up")
                if head.name == "CCCFQ":  # the keep-alive went unanswered: the modem is not there
                    self._heard = False
                    self._last_heard_s = now  # the next keep-alive a full period on
                self._done(out, now)
            else:
                head.sent_at = None  # written again by _pump
        self._keepalive(now)
        if self._cycle is not None and now >= self._cycle.deadline:
            self._abandon(out, f"cycle made no progress for {self._cycle_timeout_s:g} s")
        self._pump(out, now)
        return out

    def next_deadline(self) -> float | None:
        times = []
        if self._queue and self._queue[0].sent_at is not None:
            times.append(self._queue[0].sent_at + self._command_timeout_s)
        if self._cycle is not None:
            times.append(self._cycle.deadline)
        keepalive_at = self._keepalive_due_at()
        if keepalive_at is not None:
            times.append(keepalive_at)
        return min(times, default=None)

    def _keepalive_due_at(self) -> float | None:
        if (
            self._keepalive_s is None
            or self._last_heard_s is None
            or self._queue
            or self._cycle is not None
            or not self._started
        ):
            return None
        return self._last_heard_s + self._keepalive_s

    def _keepalive(self, now: float) -> None:
        due = self._keepalive_due_at()
        if due is not None and now >= due:
            self._queue.append(_Command("CCCFQ", ("SRC",)))
            self._last_heard_s = now  # one keep-alive per silence

    # -- commands ------------------------------------------------------------------------------

    def _configure(self, out: DriverOutput, now: float) -> None:
        self._configuring = True
        self._queue = deque(c for c in self._queue if c.name not in ("CCCFG", "CLOCK", "CCCLK", "CCTMS"))
        self._end_marker = "TXF"
        for key, value in (("CST", 1), ("SRC", self.address), ("REV", 1), ("RXP", 1), ("TXF", 1)):
            self._queue.append(_Command("CCCFG", (key, str(value))))
        if self._utc_now is not None:
            self._queue.append(_Command("CLOCK", ()))  # made when written: the time then, $CCTMS if an MM2
        self._pump(out, now)

    def _clock_command(self) -> _Command:
        """Goby's set_clock: $CCTMS on a Micro-Modem 2, $CCCLK before; one second ahead."""
        import datetime as _dt

        t = self._utc_now().astimezone(_dt.timezone.utc).replace(microsecond=0) + _dt.timedelta(seconds=1)
        major = (self.revision or "0").split(".")[0]
        if major.isdigit() and int(major) >= 2:
            return _Command("CCTMS", (t.strftime("%Y-%m-%dT%H:%M:%SZ"), "0"))
        return _Command("CCCLK", tuple(str(v) for v in (t.year, t.month, t.day, t.hour, t.minute, t.second)))

    def _send(self, out: DriverOutput, now: float, name: str, *fields: object) -> None:
        self._queue.append(_Command(name, tuple(str(f) for f in fields)))
        self._pump(out, now)

    def _pump(self, out: DriverOutput, now: float) -> None:
        """Write the head of the queue if it is not on the wire yet."""
        if self._queue and self._queue[0].sent_at is None:
            if self._queue[0].name == "CLOCK":
                self._queue[0] = self._clock_command()
            head = self._queue[0]
            head.sent_at = now
            head.tries += 1
            out.to_port += head.wire()

    def _done(self, out: DriverOutput, now: float) -> None:
        """The head command was answered (or given up): on to the next."""
        self._queue.popleft()
        if self._configuring and not any(c.name in ("CCCFG", "CLOCK", "CCCLK", "CCTMS") for c in self._queue):
            self._configuring = False
        self._pump(out, now)

    def _answers_head(self, name: str, fields: list[str]) -> bool:
        if not self._queue or self._queue[0].sent_at is None:
            return False
        head = self._queue[0]
        if head.name == "CCCFG":
            return (
                name == "CACFG"
                and len(fields) >= 2
                and fields[0].upper() == head.fields[0]
                and fields[1] == head.fields[1]
            )
        if head.name == "CCCFQ":
            return name == "CACFG" and len(fields) >= 1 and fields[0].upper() == head.fields[0]
        if head.name == "CCCYC":  # a data request also shows the cycle was taken
            return name in ("CACYC", "CADRQ")
        if head.name == "CCTXD":  # the next request or the packet itself shows the data was taken
            return name in ("CATXD", "CADRQ", "CATXP", "CATXF")
        return name[2:] == head.name[2:]

    # -- sentences from the modem ----------------------------------------------------------------

    def _handle(self, out: DriverOutput, now: float, name: str, fields: list[str]) -> None:
        self._heard = True
        self._last_heard_s = now
        answered = self._answers_head(name, fields)
        kind = name[2:]
        if kind == "ERR" and self._refused_head(out, now, fields):
            return
        if kind == "DRQ":
            self._on_drq(out, now, fields)
        elif kind == "RXD":
            self._on_rxd(out, fields)
        elif kind in ("TXP", "TXD", "CYC") and self._cycle is not None:
            self._cycle.deadline = now + self._cycle_timeout_s  # progress
        elif kind == self._end_marker:
            if self._cycle is not None:
                self._cycle.ends_seen += 1
                if self._cycle.all_handed_over and self._cycle.ends_seen >= self._cycle.ends_expected:
                    self._cycle = None
                    out.transmitted += 1
        elif kind in ("CLK", "TMS"):
            self.clock_set = True
        elif kind == "CST":
            self.receive_stats = fields
            self.receiving_since = None
        elif kind == "RXP":
            self.receiving_since = now
        elif kind == "ERR":
            out.errors.append(f"micromodem: modem error: {','.join(fields)[:80]}")
            if self._cycle is not None:
                self._abandon(out, "the modem reported an error")
        elif kind == "ACK":
            if len(fields) >= 3 and as_int(fields[1], "ACK dest", 0, MAX_ADDRESS) == self.address:
                self.acks += 1
        elif kind == "MSG":
            if fields and fields[0].upper() in ("BAD_CRC", "BAD CRC"):
                out.errors.append("micromodem: a received frame failed the modem's CRC")
        elif kind == "REV":
            if len(fields) >= 2 and fields[1].upper() == "INIT":
                out.errors.append("micromodem: the modem rebooted; configuring it again")
                if self._cycle is not None:
                    self._abandon(out, "the modem rebooted")
                self._queue.clear()
                self._configure(out, now)
                return
            if len(fields) >= 3 and fields[1].upper() == "AUV":
                self.revision = fields[2]
        if answered:
            self._done(out, now)

    def _refused_head(self, out: DriverOutput, now: float, fields: list[str]) -> bool:
        """A ``$CAERR`` naming the configuration (or clock) command at the head: the firmware refuses it. Give
        it up at once (waiting out its retries cost 16 s of start-up); a refused TXF falls back to XST."""
        head = self._queue[0] if self._queue and self._queue[0].sent_at is not None else None
        if head is None or head.name not in ("CCCFG", "CCCLK", "CCTMS"):
            return False
        text = ",".join(fields).upper()
        if head.name[2:] not in text:
            return False
        what = ",".join((head.name, *head.fields))
        out.errors.append(f"micromodem: the modem refused ${what}: {','.join(fields)[:60]}")
        self._done(out, now)
        if head.name == "CCCFG" and head.fields[0] == "TXF" and self._end_marker == "TXF":
            self._end_marker = "XST"  # transmit statistics, one per packet, mark the end instead
            self._queue.appendleft(_Command("CCCFG", ("XST", "1")))
            self._configuring = True
            self._pump(out, now)
        return True

    def _on_drq(self, out: DriverOutput, now: float, fields: list[str]) -> None:
        if len(fields) < 6:
            raise NMEAError(f"$CADRQ has {len(fields)} fields, needs 6")
        src = as_int(fields[1], "DRQ src", 0, MAX_ADDRESS)
        nbytes = as_int(fields[4], "DRQ bytes", 0, max(FRAME_BYTES))
        number = as_int(fields[5], "DRQ frame", 1, max(FRAMES_PER_PACKET))
        cycle = self._cycle
        if cycle is not None and src == self.address and number <= len(cycle.frames):
            frame = cycle.frames[number - 1]
            if len(frame) > nbytes:
                out.errors.append(f"micromodem: modem asked for {nbytes} bytes, frame {number} has {len(frame)}")
                frame = b""
            cycle.handed_over.add(number - 1)
            cycle.deadline = now + self._cycle_timeout_s
            self._send(out, now, "CCTXD", self.address, self.dest, int(self.ack), frame.hex().upper())
        else:  # not ours to fill: an empty answer stops further requests
            self._send(out, now, "CCTXD", fields[1], fields[2], fields[3], "")

    def _on_rxd(self, out: DriverOutput, fields: list[str]) -> None:
        if len(fields) < 5:
            raise NMEAError(f"$CARXD has {len(fields)} fields, needs 5")
        as_int(fields[0], "RXD src", 0, MAX_ADDRESS)
        dest = as_int(fields[1], "RXD dest", 0, MAX_ADDRESS)
        as_int(fields[3], "RXD frame", 1, max(FRAMES_PER_PACKET))
        data = decode_hex(fields[4])
        if len(data) > max(FRAME_BYTES):
            raise NMEAError(f"$CARXD frame of {len(data)} bytes > {max(FRAME_BYTES)}")
        if dest in (self.address, 0) and data:
            out.frames.append(data)

    def _abandon(self, out: DriverOutput, why: str) -> None:
        out.errors.append(f"micromodem: transmission abandoned: {why}")
        self._cycle = None
        self._queue = deque(c for c in self._queue if c.name not in ("CCCYC", "CCTXD"))
