"""Iridium SBD driver: endpoint frames <-> a 9602/9603 transceiver's AT commands.

Theory of operation
-------------------
The transceiver speaks AT commands ended by CR; it answers with lines framed
by CR LF (verbose result codes): ``OK``, ``ERROR``, ``READY``, the numeric
codes ``0``..``3``, information lines (``+SBDIX: ...``) and the unsolicited
``SBDRING``. The sequences follow the Iridium ISU AT Command Reference and
Goby3's ``IridiumDriver`` state machine (iridium_driver_fsm.h).

Start: ``AT``, ``ATE0`` (no echo), ``AT&K0`` (no flow control: three-wire
serial), ``AT+SBDMTA=1`` (ring alerts), ``AT+SBDD2`` (clear both buffers).
Each command is written once the previous one is answered, again after
``command_timeout_s`` if not, and after ``command_tries`` writes the driver
starts over (one error line): the modem may have been power-cycled.

One transmission is one SBD message, the frames packed with a length prefix
each -- ``[u16 big-endian length][frame]`` repeated -- so up to
``frames_per_transmission`` frames, empty ones included, cross as one message
and come apart again (2 bytes a frame; :func:`pack` / :func:`unpack`)::

    AT+SBDWB=<n>         -> READY        then <n bytes><2-byte checksum> -> 0, OK
    AT+SBDIX             -> +SBDIX: <MO status>, <MOMSN>, <MT status>, <MTMSN>, <MT length>, <MT queued>, OK
    AT+SBDRB  (MT status 1) -> <u16 length><message><2-byte checksum>, OK
    AT+SBDD0             -> 0, OK        (the MO buffer emptied, so no later session sends it again)

The checksum is the low 16 bits of the sum of the message bytes, high byte
first (the reference's example: "hello" -> ``02 14``). MO status 0..4 is
success (the transmission is done); 5 and up is a failed session: the message
stays in the MO buffer and ``AT+SBDIX`` is tried again after a back-off of
``backoff_s`` doubling up to ``backoff_max_s``, until ``max_sessions`` sessions
have failed (then the message is dropped, one error line). ``SBDRING`` (the
gateway holds a message for us) starts a mailbox check, ``AT+SBDIXA`` with the
MO buffer empty, as soon as the driver is idle; so does an MT queued count
above 0, and, if ``mailbox_check_s`` is set, a quiet spell that long. A session
answering a ring alert uses ``+SBDIXA``.

The largest message is ``tx.frame_bytes`` (340 B MO on the vehicle's
``iridium-sbd`` preset; 270 B on the topside's, the vehicle's MT limit), so
``frame_bytes`` is that split over ``frames_per_transmission`` less the 2-byte
prefix.

Outside input never raises: an unexpected line, a received message with a bad
checksum, length or packing, or a malformed ``+SBDIX`` is one line in
``DriverOutput.errors``; partial lines are kept; binary reads survive any
chunking.
"""

from __future__ import annotations

import struct
from collections import deque
from dataclasses import dataclass

from corobot.link.channel import ChannelConfig
from corobot.link.modems.base import DriverOutput, ModemDriver
from corobot.shared.errors import ConfigError

MO_MAX_BYTES = 340
"""Largest mobile-originated message of a 9602/9603."""
MT_MAX_BYTES = 270
"""Largest mobile-terminated message of a 9602/9603."""
READ_MAX_BYTES = 1960
"""No SBD transceiver reads a longer message (the 9522B's MO limit); a longer length is garbage."""
PREFIX_BYTES = 2
MAX_LINE_BYTES = 256
SESSION_TIMEOUT_S = 60.0  # Goby: SBDIX_TIMEOUT_SECONDS
CONFIGURATION = ("", "E0", "&K0", "+SBDMTA=1", "+SBDD2")
"""AT commands (without "AT") that configure the modem: see the module docstring."""

MO_STATUS_TEXT = {
    10: "call did not complete in the allowed time",
    11: "MO queue at the gateway is full",
    12: "MO message has too many segments",
    13: "session did not complete",
    14: "invalid segment size",
    15: "access is denied",
    16: "transceiver locked",
    17: "gateway not responding (local session timeout)",
    18: "connection lost (RF drop)",
    19: "link failure",
    32: "no network service",
    35: "transceiver busy",
}
"""MO status codes of a failed session (ISU AT Command Reference, +SBDIX)."""

_U16 = struct.Struct(">H")


class PackingError(ValueError):
    """An SBD message that is not a sequence of length-prefixed frames."""


def sbd_checksum(message: bytes) -> bytes:
    """The 2-byte SBD checksum: low 16 bits of the byte sum, high byte first."""
    return _U16.pack(sum(message) & 0xFFFF)


def pack(frames: list[bytes]) -> bytes:
    """Frames -> one SBD message: ``[u16 length][frame]`` each."""
    return b"".join(_U16.pack(len(f)) + bytes(f) for f in frames)


def unpack(message: bytes) -> list[bytes]:
    """One SBD message -> frames; raises :class:`PackingError` if it does not parse exactly."""
    frames, i = [], 0
    while i < len(message):
        if i + PREFIX_BYTES > len(message):
            raise PackingError(f"{len(message) - i} stray bytes at the end")
        (n,) = _U16.unpack_from(message, i)
        i += PREFIX_BYTES
        if i + n > len(message):
            raise PackingError(f"frame of {n} bytes overruns the message by {i + n - len(message)}")
        frames.append(bytes(message[i : i + n]))
        i += n
    return frames


def parse_sbdix(line: str) -> tuple[int, int, int, int, int, int]:
    """``+SBDIX: a, b, c, d, e, f`` -> six integers; raises ValueError."""
    head, colon, rest = line.partition(":")
    if not colon or head.strip().upper() not in ("+SBDIX", "+SBDIXA"):
        raise ValueError(f"not a +SBDIX line: {line[:40]!r}")
    fields = [int(f) for f in rest.split(",")]
    if len(fields) != 6 or any(f < 0 for f in fields):
        raise ValueError(f"+SBDIX needs six non-negative integers: {line[:60]!r}")
    return tuple(fields)  # type: ignore[return-value]


@dataclass
class _Command:
    text: str  # without "AT" and CR; "" is a bare "AT"
    timeout_s: float
    sent_at: float | None = None
    tries: int = 0


class IridiumDriver(ModemDriver):
    """Sans-IO driver of an Iridium 9602/9603 in SBD mode (see the module docstring)."""

    name = "iridium"
    checks_integrity = True  # each SBD message has its length and checksum, each frame its length prefix

    def __init__(
        self,
        *,
        side: str = "vehicle",
        tx: ChannelConfig | None = None,
        rx: ChannelConfig | None = None,
        message_bytes: int | None = None,
        frames_per_transmission: int | None = None,
        backoff_s: float = 5.0,
        backoff_max_s: float = 120.0,
        max_sessions: int = 6,
        mailbox_check_s: float | None = None,
        command_timeout_s: float = 3.0,
        command_tries: int = 3,
    ) -> None:
        if message_bytes is None:
            message_bytes = min(tx.frame_bytes, MO_MAX_BYTES) if tx is not None else MO_MAX_BYTES
        if frames_per_transmission is None:
            frames_per_transmission = tx.frames_per_transmission if tx is not None else 1
        if (
            isinstance(message_bytes, bool)
            or not isinstance(message_bytes, int)
            or not 3 <= message_bytes <= MO_MAX_BYTES
        ):
            raise ConfigError("iridium.message_bytes", f"must be an integer 3..{MO_MAX_BYTES}, got {message_bytes!r}")
        if (
            isinstance(frames_per_transmission, bool)
            or not isinstance(frames_per_transmission, int)
            or not 1 <= frames_per_transmission <= message_bytes // (PREFIX_BYTES + 1)
        ):
            raise ConfigError(
                "iridium.frames_per_transmission",
                f"must be an integer 1..{message_bytes // (PREFIX_BYTES + 1)} for {message_bytes} B "
                f"messages, got {frames_per_transmission!r}",
            )
        for key, value in (
            ("backoff_s", backoff_s),
            ("backoff_max_s", backoff_max_s),
            ("command_timeout_s", command_timeout_s),
        ):
            if not value > 0:
                raise ConfigError(f"iridium.{key}", f"must be > 0, got {value!r}")
        if mailbox_check_s is not None and not mailbox_check_s > 0:
            raise ConfigError(
                "iridium.mailbox_check_s", f"must be > 0 (or None: no periodic check), got {mailbox_check_s!r}"
            )
        for key, value in (("max_sessions", max_sessions), ("command_tries", command_tries)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"iridium.{key}", f"must be an integer >= 1, got {value!r}")
        self.side = side
        self.message_bytes = message_bytes
        self.frames_per_transmission = frames_per_transmission
        self.frame_bytes = message_bytes // frames_per_transmission - PREFIX_BYTES
        self._backoff_s, self._backoff_max_s = float(backoff_s), float(backoff_max_s)
        self._max_sessions = max_sessions
        self._mailbox_check_s = mailbox_check_s
        self._command_timeout_s = float(command_timeout_s)
        self._command_tries = command_tries
        self._started = False
        self._reset_state()
        self.sessions = 0
        """SBD sessions the modem reported (successful or not)."""
        self.momsn: int | None = None
        """MOMSN of the last successful session."""

    def _reset_state(self) -> None:
        self._buf = bytearray()
        self._queue: deque[_Command] = deque()
        self._configuring = False
        self._message: bytes | None = None  # the MO message of the transmission under way
        self._in_mo_buffer = False  # the modem holds it (SBDWB answered 0)
        self._session_kind: str | None = None  # "mo" or "mailbox" while a session is wanted
        self._failed_sessions = 0
        self._retry_at: float | None = None
        self._ring = False  # a ring alert not yet answered
        self._mail_waiting = False  # MT queued > 0 or a ring: check the mailbox when idle
        self._read_left: int | None = None  # bytes of +SBDRB still to read (None: line mode)
        self._read_buf = bytearray()
        self._swallow_ok = False  # the OK that follows a binary read
        self._last_session_s: float | None = None
        self._session_result: tuple[int, int, int, int] | None = None

    # -- the ModemDriver interface ---------------------------------------------------------------

    def start(self, now: float) -> DriverOutput:
        self._started = True
        self._last_session_s = now
        out = DriverOutput()
        self._restart(out, now)
        self._pump(out, now)
        return out

    def ready(self, now: float) -> bool:
        return self._idle() and not self._mail_waiting

    def _idle(self) -> bool:
        return (
            self._started
            and not self._configuring
            and not self._queue
            and self._session_kind is None
            and self._message is None
            and self._retry_at is None
        )

    def transmit(self, frames: list[bytes], now: float) -> DriverOutput:
        if not self.ready(now):
            raise ValueError("iridium: transmit called while not ready")
        if not 1 <= len(frames) <= self.frames_per_transmission:
            raise ValueError(f"iridium: {len(frames)} frames; a message takes 1..{self.frames_per_transmission}")
        for i, frame in enumerate(frames):
            if len(frame) > self.frame_bytes:
                raise ValueError(f"iridium: frame {i} has {len(frame)} bytes > {self.frame_bytes}")
        out = DriverOutput()
        self._message = pack(frames)
        self._in_mo_buffer = False
        self._session_kind = "mo"
        self._failed_sessions = 0
        self._command(out, now, f"+SBDWB={len(self._message)}")
        return out

    def feed(self, data: bytes, now: float) -> DriverOutput:
        out = DriverOutput()
        self._buf += data
        while self._buf:
            if self._read_left is not None:
                if not self._read_binary(out, now):
                    break  # it needs more bytes
                continue
            ends = [i for i in (self._buf.find(b"\r"), self._buf.find(b"\n")) if i >= 0]
            if not ends:
                if len(self._buf) > MAX_LINE_BYTES:
                    out.errors.append(f"iridium: {len(self._buf)} bytes without a line end dropped")
                    self._buf.clear()
                break
            end = min(ends)
            raw, self._buf = bytes(self._buf[:end]), self._buf[end + 1 :]
            line = raw.strip().decode("ascii", errors="replace")
            if line:
                self._on_line(out, now, line)
        self._maybe_check_mailbox(out, now)
        self._pump(out, now)
        return out

    def tick(self, now: float) -> DriverOutput:
        out = DriverOutput()
        head = self._queue[0] if self._queue else None
        if head is not None and head.sent_at is not None and now >= head.sent_at + head.timeout_s:
            if head.text.startswith(("+SBDWB", "+SBDIX", "+SBDRB")) or head.tries >= self._command_tries:
                out.errors.append(f"iridium: no answer to AT{head.text} after {head.tries} tries; starting over")
                self._restart(out, now)
            else:
                head.sent_at = None  # written again by _pump
        if self._retry_at is not None and now >= self._retry_at:
            self._retry_at = None
            self._retry(out, now)
        self._maybe_check_mailbox(out, now)
        self._pump(out, now)
        return out

    def next_deadline(self) -> float | None:
        times = []
        if self._queue and self._queue[0].sent_at is not None:
            times.append(self._queue[0].sent_at + self._queue[0].timeout_s)
        if self._retry_at is not None:
            times.append(self._retry_at)
        if self._mailbox_check_s is not None and self._last_session_s is not None and self._idle():
            times.append(self._last_session_s + self._mailbox_check_s)  # (when busy, the busy work ticks us)
        return min(times, default=None)

    # -- commands ------------------------------------------------------------------------------

    def _command(self, out: DriverOutput, now: float, text: str) -> None:
        timeout = SESSION_TIMEOUT_S if text.startswith("+SBDIX") else self._command_timeout_s
        self._queue.append(_Command(text, timeout))
        self._pump(out, now)

    def _pump(self, out: DriverOutput, now: float) -> None:
        if self._queue and self._queue[0].sent_at is None:
            head = self._queue[0]
            head.sent_at = now
            head.tries += 1
            out.to_port += f"AT{head.text}\r".encode("ascii")
            if head.text == "+SBDRB":
                self._read_left, self._read_buf = 2, bytearray()  # the length comes first

    def _done(self, out: DriverOutput, now: float) -> None:
        if self._queue:
            self._queue.popleft()
        if self._configuring and not self._queue:
            self._configuring = False
        self._pump(out, now)

    def _restart(self, out: DriverOutput, now: float) -> None:
        """Forget the operation under way (its message is dropped) and configure the modem again."""
        if self._message is not None:
            out.errors.append("iridium: SBD message dropped with the restart")
        mail = self._mail_waiting or self._ring
        started_at = self._last_session_s
        self._reset_state()
        self._mail_waiting = mail
        self._last_session_s = started_at
        self._configuring = True
        self._queue.extend(_Command(text, self._command_timeout_s) for text in CONFIGURATION)

    # -- what the modem says -------------------------------------------------------------------

    def _on_line(self, out: DriverOutput, now: float, line: str) -> None:
        head = self._queue[0] if self._queue and self._queue[0].sent_at is not None else None
        upper = line.upper()
        if head is not None and upper == f"AT{head.text}".upper():
            return  # echo: ATE0 is on its way (or the modem was power-cycled; a restart will say E0 again)
        if upper == "SBDRING":
            self._ring = True
            self._mail_waiting = True
            return
        if upper.startswith("+SBDIX"):
            self._on_sbdix(out, now, line)
            return
        if self._swallow_ok and upper == "OK":
            self._swallow_ok = False
            return
        if head is None:
            out.errors.append(f"iridium: unexpected line from the modem: {line[:40]!r}")
            return
        if upper == "ERROR":
            out.errors.append(f"iridium: the modem refused AT{head.text}")
            if self._session_kind is not None:
                self._queue.popleft()
                self._session_failed(out, now, "the modem refused the command")
            else:
                self._done(out, now)
            return
        if head.text.startswith("+SBDWB"):
            self._on_sbdwb(out, now, upper)
        elif head.text.startswith(("+SBDD", "+SBDIX")) and upper in ("0", "1", "2", "3"):
            if upper != "0":
                out.errors.append(f"iridium: AT{head.text} answered {upper}")
        elif upper == "OK":
            self._done(out, now)
            if head.text.startswith("+SBDIX") and self._session_kind is not None:
                self._after_session(out, now)
        else:
            out.errors.append(f"iridium: unexpected answer to AT{head.text}: {line[:40]!r}")

    def _on_sbdwb(self, out: DriverOutput, now: float, upper: str) -> None:
        if upper == "READY":
            assert self._message is not None, "+SBDWB is only said with a message under way"
            out.to_port += self._message + sbd_checksum(self._message)
        elif upper == "0":
            self._in_mo_buffer = True
        elif upper in ("1", "2", "3"):
            out.errors.append(
                f"iridium: AT+SBDWB answered {upper} "
                f"({ {'1': 'write timeout', '2': 'checksum mismatch', '3': 'bad size'}[upper] })"
            )
            self._in_mo_buffer = False
            if upper == "1":  # no OK follows a timeout
                self._queue.popleft()
                self._session_failed(out, now, "the message was not written")
        elif upper == "OK":
            self._done(out, now)
            if self._in_mo_buffer:
                self._session(out, now)
            else:
                self._session_failed(out, now, "the message was not written")
        else:
            out.errors.append(f"iridium: unexpected answer to AT+SBDWB: {upper[:40]!r}")

    def _on_sbdix(self, out: DriverOutput, now: float, line: str) -> None:
        try:
            mo, momsn, mt, _mtmsn, mt_length, queued = parse_sbdix(line)
        except ValueError as exc:
            out.errors.append(f"iridium: {exc}")
            return
        self.sessions += 1
        self._last_session_s = now
        self._session_result = (mo, mt, mt_length, queued)
        if mo <= 4:
            self.momsn = momsn

    def _session(self, out: DriverOutput, now: float) -> None:
        """Start an SBD session (SBDIXA when answering a ring alert)."""
        self._session_result = None
        self._command(out, now, "+SBDIXA" if self._ring else "+SBDIX")
        self._ring = False

    def _after_session(self, out: DriverOutput, now: float) -> None:
        result = self._session_result
        if result is None:
            self._session_failed(out, now, "no +SBDIX line before OK")
            return
        mo, mt, mt_length, queued = result
        if mo > 4:
            self._session_failed(out, now, f"MO status {mo}: {MO_STATUS_TEXT.get(mo, 'session failed')}")
            return
        if mt == 1:
            self._command(out, now, "+SBDRB")
        self._mail_waiting = queued > 0
        if self._session_kind == "mo":
            out.transmitted += 1
            self._message = None
            self._command(out, now, "+SBDD0")  # so no later session sends it again
            self._mail_waiting |= mt == 2  # the mailbox part failed: check again (a failing check backs off)
        elif mt == 2:
            self._session_failed(out, now, "the mailbox check failed (MT status 2)")
            return
        self._session_kind = None
        self._failed_sessions = 0

    def _session_failed(self, out: DriverOutput, now: float, why: str) -> None:
        self._failed_sessions += 1
        if self._failed_sessions >= self._max_sessions:
            out.errors.append(
                f"iridium: {why}; giving up after {self._failed_sessions} sessions"
                + (" (message dropped)" if self._session_kind == "mo" else "")
            )
            if self._session_kind == "mo":
                self._command(out, now, "+SBDD0")
            self._message = None
            self._session_kind = None
            self._failed_sessions = 0
            return
        delay = min(self._backoff_s * 2 ** (self._failed_sessions - 1), self._backoff_max_s)
        out.errors.append(f"iridium: {why}; session {self._failed_sessions + 1} in {delay:g} s")
        self._retry_at = now + delay

    def _retry(self, out: DriverOutput, now: float) -> None:
        """The back-off is over: write the message again if the modem lost it, else a new session."""
        if self._session_kind == "mo" and not self._in_mo_buffer:
            assert self._message is not None, "an MO session keeps its message until it ends"
            self._command(out, now, f"+SBDWB={len(self._message)}")
        elif self._session_kind is not None:
            self._session(out, now)

    def _maybe_check_mailbox(self, out: DriverOutput, now: float) -> None:
        if not self._idle():
            return
        due = (
            self._mailbox_check_s is not None
            and self._last_session_s is not None
            and now >= self._last_session_s + self._mailbox_check_s
        )
        if self._mail_waiting or due:
            self._mail_waiting = False
            self._session_kind = "mailbox"
            self._failed_sessions = 0
            self._last_session_s = now
            self._session(out, now)

    def _line_before_read(self, out: DriverOutput, now: float) -> bool:
        """A line where +SBDRB's length was awaited: no length of at most 1960 B starts with a byte above 0x07,
        so this is text the modem said before it read our command -- an unsolicited ``SBDRING`` (the gateway
        got another message: Goby3 handles it in any state), or our own echo from a modem whose echo came back
        on. False: the line is not complete yet."""
        ends = [i for i in (self._buf.find(b"\r"), self._buf.find(b"\n")) if i >= 0]
        if not ends:
            if len(self._buf) > MAX_LINE_BYTES:
                out.errors.append(f"iridium: {len(self._buf)} bytes without a line end dropped")
                self._buf.clear()
            return False
        end = min(ends)
        raw, self._buf = bytes(self._buf[:end]), self._buf[end + 1 :]
        line = raw.strip().decode("ascii", errors="replace")
        if line.upper() == "AT+SBDRB":
            self._queue.insert(1, _Command("E0", self._command_timeout_s))  # and switch the echo off again
            return True
        self._on_line(out, now, line)
        if not (self._queue and self._queue[0].text == "+SBDRB"):
            self._read_left = None  # the line ended the read (ERROR): back to line mode
        return True

    def _read_binary(self, out: DriverOutput, now: float) -> bool:
        """Consume +SBDRB's binary answer: u16 length, then message + 2-byte checksum. False: needs more bytes."""
        assert self._read_left is not None, "feed() calls this only while bytes of a read are awaited"
        if not self._read_buf:
            while self._buf[:1] in (b"\r", b"\n"):
                del self._buf[:1]  # the end of the previous line; no length starts so (1960 is 0x07A8)
            if not self._buf:
                return False
            if self._buf[0] > READ_MAX_BYTES >> 8:
                return self._line_before_read(out, now)
        take = min(self._read_left, len(self._buf))
        self._read_buf += self._buf[:take]
        del self._buf[:take]
        self._read_left -= take
        if self._read_left:
            return take > 0
        if len(self._read_buf) == 2:  # the length has arrived
            (n,) = _U16.unpack(self._read_buf)
            if n > READ_MAX_BYTES:
                out.errors.append(f"iridium: +SBDRB length {n} > {READ_MAX_BYTES}: dropped")
                self._read_left = None
                self._swallow_ok = True
                self._done(out, now)
                return True
            self._read_left = n + 2
            return True
        self._read_left = None
        message, checksum = bytes(self._read_buf[2:-2]), bytes(self._read_buf[-2:])
        self._swallow_ok = True
        self._done(out, now)
        if sbd_checksum(message) != checksum:
            out.errors.append(f"iridium: MT message of {len(message)} B failed its checksum: dropped")
            return True
        try:
            out.frames.extend(unpack(message))
        except PackingError as exc:
            out.errors.append(f"iridium: MT message of {len(message)} B is not packed frames ({exc}): dropped")
        return True
