"""An Iridium 9602/9603 in SBD mode on its serial port, emulated: AT commands in, the gateway across the water.

Theory of operation
-------------------
The emulator answers AT commands (ended by CR) as the ISU AT Command Reference
says a 9602/9603 does, with verbose result codes framed by CR LF, and echoes
each command line while echo is on (``ATE1``, the power-on setting):

``AT``, ``ATE0``/``ATE1``, ``AT&K0``/``AT&K3``, ``AT+CSQ``, ``AT+SBDMTA=0|1``/``?``
    ``OK`` (``+CSQ:5``, ``+SBDMTA:1`` first); anything else ``ERROR``.
``AT+SBDWB=<n>``
    ``READY`` for 1 <= n <= 340, then n bytes + the 2-byte checksum: ``0``
    (stored in the MO buffer), ``2`` (checksum mismatch) or, with too few
    bytes after ``write_timeout_s``, ``1`` -- each but ``1`` followed by
    ``OK``. Another n: ``3``, ``OK``.
``AT+SBDD0|1|2``
    clears the MO, MT or both buffers: ``0``, ``OK``.
``AT+SBDIX`` / ``AT+SBDIXA``
    an SBD session. If it succeeds (it fails with the next of ``failures``,
    then with ``failure_probability`` from a ``seed``-ed generator), the MO
    message, if any, goes into the water as one frame and the session ends
    when the water says its last bit has left (:meth:`IridiumEmulator.transmitted`);
    with no MO message, or on failure, it takes ``tx``'s per-transmission
    overhead (the session set-up; 8 s on ``iridium-sbd``). Then the oldest
    message waiting at the gateway moves to the MT buffer and the answer is
    ``+SBDIX: <MO status>, <MOMSN>, <MT status>, <MTMSN>, <MT length>, <MT queued>``,
    ``OK``. MOMSN counts successful sessions; a failure keeps the MO buffer.
``AT+SBDRB``
    the MT buffer as ``<u16 length><message><2-byte checksum>``, then ``OK``
    (length and checksum 0 when it is empty).

A frame the water delivers is an MT message arriving at the gateway: queued
(up to ``gateway_queue`` messages, beyond which it is dropped, as is one
longer than the link carries, ``rx.frame_bytes``, or without ``rx`` the
9603's 270 B MT limit), and with ring alerts on the modem says ``SBDRING`` --
at once if idle, else when its session or write is over. Both ends are
modems here, the gateway forwarding one's MO messages to the other as MT
(device-to-device SBD); on ``iridium-sbd`` the topside's modem so takes the
vehicle's 340 B MO messages, which a shore station gets by DirectIP or e-mail
rather than from a 9603 (270 B MT), and each message costs the receiving
modem a mailbox session (8 s) that the preset folds into its latency.

Commands while a session or a binary write is under way are not commands:
bytes during a write are message bytes, and a command during a session gets
``ERROR``. Nothing the driver writes can raise.
"""

from __future__ import annotations

import heapq
import itertools
import random
from collections import deque

from corobot.link.channel import ChannelConfig
from corobot.link.modems.iridium import MO_MAX_BYTES, MT_MAX_BYTES, sbd_checksum
from corobot.link.presets import PRESETS
from corobot.sim.modems.base import EmulatorOutput, ModemEmulator

MAX_COMMAND_BYTES = 128


class IridiumEmulator(ModemEmulator):
    """One emulated 9602/9603 (see the module docstring)."""

    def __init__(
        self,
        *,
        side: str = "vehicle",
        tx: ChannelConfig | None = None,
        rx: ChannelConfig | None = None,
        failures: tuple[int, ...] = (),
        failure_probability: float = 0.0,
        seed: int = 0,
        failure_status: int = 32,
        gateway_queue: int = 50,
        write_timeout_s: float = 60.0,
    ) -> None:
        self.side = side
        self.tx = tx if tx is not None else PRESETS["iridium-sbd"].up
        self.mt_max_bytes = min(rx.frame_bytes, MO_MAX_BYTES) if rx is not None else MT_MAX_BYTES
        self._failures = deque(failures)
        self.failure_probability = failure_probability
        self.failure_status = failure_status
        self._rng = random.Random(seed)
        self.gateway_queue_max = gateway_queue
        self.write_timeout_s = write_timeout_s
        self.echo = True
        self.ring_alerts = True  # the reference's power-on default (+SBDMTA=1)
        self.mo_buffer: bytes | None = None
        self.mt_buffer: bytes | None = None
        self.gateway: deque[bytes] = deque()
        """MT messages waiting at the gateway for this modem's next session."""
        self.momsn = 0
        self.mtmsn = 0
        self.dropped_at_gateway = 0
        self._line = bytearray()
        self._write: dict | None = None  # a binary write under way: {"n", "data", "deadline"}
        self._session: dict | None = None  # a session under way: {"status", "ends" or None}
        self._ring_owed = False
        self._timers: list[tuple[float, int, str]] = []
        self._seq = itertools.count()

    # -- the ModemEmulator interface ------------------------------------------------------------

    def feed(self, data: bytes, now: float) -> EmulatorOutput:
        out = EmulatorOutput()
        data = bytes(data)
        while data:
            if self._write is not None:
                need = self._write["n"] + 2 - len(self._write["data"])
                self._write["data"] += data[:need]
                data = data[need:]
                if len(self._write["data"]) == self._write["n"] + 2:
                    self._end_write(out, self._write)
                continue
            cr = data.find(b"\r")
            if cr < 0:
                self._line += data
                if len(self._line) > MAX_COMMAND_BYTES:
                    self._line.clear()  # a command line that long is noise
                break
            self._line += data[:cr]
            data = data[cr + 1 :]
            line, self._line = bytes(self._line), bytearray()
            self._command(out, now, line)
        return out

    def from_water(self, frame: bytes, now: float) -> EmulatorOutput:
        out = EmulatorOutput()
        if len(frame) > self.mt_max_bytes or len(self.gateway) >= self.gateway_queue_max:
            self.dropped_at_gateway += 1
            return out
        self.gateway.append(bytes(frame))
        if self.ring_alerts:
            self._ring_owed = True
            self._pay_ring(out)
        return out

    def tick(self, now: float) -> EmulatorOutput:
        out = EmulatorOutput()
        while self._timers and self._timers[0][0] <= now:
            _, _, kind = heapq.heappop(self._timers)
            if kind == "write_timeout" and self._write is not None and now >= self._write["deadline"]:
                self._write = None
                self._say(out, "1")  # no OK after a write timeout
                self._pay_ring(out)
            elif (
                kind == "session"
                and self._session is not None
                and self._session["ends"] is not None
                and now >= self._session["ends"]
            ):
                self._end_session(out, self._session)
        return out

    def next_deadline(self) -> float | None:
        while self._timers and self._stale(*self._timers[0][::2]):
            heapq.heappop(self._timers)
        return self._timers[0][0] if self._timers else None

    def _stale(self, t: float, kind: str) -> bool:
        """A timer whose write or session has already ended."""
        if kind == "write_timeout":
            return self._write is None or self._write["deadline"] != t
        return self._session is None or self._session["ends"] != t

    def transmitted(self, now: float) -> EmulatorOutput:
        out = EmulatorOutput()
        if self._session is not None and self._session["ends"] is None:
            self._end_session(out, self._session)
        return out

    # -- commands --------------------------------------------------------------------------------

    def _command(self, out: EmulatorOutput, now: float, raw: bytes) -> None:
        text = raw.decode("ascii", errors="replace").strip()
        if self.echo:
            out.to_port += raw + b"\r"
        if not text:
            return
        if self._session is not None:
            self._say(out, "ERROR")
            return
        upper = text.upper()
        if not upper.startswith("AT"):
            self._say(out, "ERROR")
            return
        body = upper[2:]
        simple: dict[str, tuple[str, bool] | None] = {
            "": None,
            "E0": ("echo", False),
            "E1": ("echo", True),
            "&K0": None,
            "&K3": None,
            "+SBDMTA=0": ("ring_alerts", False),
            "+SBDMTA=1": ("ring_alerts", True),
        }
        if body in simple:
            setting = simple[body]
            if setting is not None:
                setattr(self, *setting)
            self._say(out, "OK")
        elif body == "+SBDMTA?":
            self._say(out, f"+SBDMTA:{int(self.ring_alerts)}", "OK")
        elif body == "+CSQ":
            self._say(out, "+CSQ:5", "OK")
        elif body in ("+SBDD0", "+SBDD1", "+SBDD2"):
            if body != "+SBDD1":
                self.mo_buffer = None
            if body != "+SBDD0":
                self.mt_buffer = None
            self._say(out, "0", "OK")
        elif body.startswith("+SBDWB="):
            self._start_write(out, now, body[len("+SBDWB=") :])
        elif body in ("+SBDIX", "+SBDIXA"):
            self._start_session(out, now)
        elif body == "+SBDRB":
            message = self.mt_buffer or b""
            out.to_port += len(message).to_bytes(2, "big") + message + (sbd_checksum(message) if message else b"\0\0")
            self._say(out, "OK")
        else:
            self._say(out, "ERROR")

    def _start_write(self, out: EmulatorOutput, now: float, arg: str) -> None:
        try:
            n = int(arg)
        except ValueError:
            n = -1
        if not 1 <= n <= MO_MAX_BYTES:
            self._say(out, "3", "OK")
            return
        self._write = {"n": n, "data": b"", "deadline": now + self.write_timeout_s}
        self._at(now + self.write_timeout_s, "write_timeout")
        self._say(out, "READY")

    def _end_write(self, out: EmulatorOutput, write: dict) -> None:
        """The write under way (``write``) has all its bytes: check them, answer, end it."""
        data, n = write["data"], write["n"]
        self._write = None
        message, checksum = data[:n], data[n:]
        if sbd_checksum(message) != checksum:
            self._say(out, "2", "OK")
        else:
            self.mo_buffer = message
            self._say(out, "0", "OK")
        self._pay_ring(out)

    def _start_session(self, out: EmulatorOutput, now: float) -> None:
        if self._failures:
            status = self._failures.popleft()
        elif self.failure_probability and self._rng.random() < self.failure_probability:
            status = self.failure_status
        else:
            status = 0
        if status == 0 and self.mo_buffer is not None:
            out.to_water.append([self.mo_buffer])
            self._session = {"status": status, "ends": None}  # ends when the water says it has left
        else:
            ends = now + self.tx.overhead_s_per_transmission
            self._session = {"status": status, "ends": ends}
            self._at(ends, "session")

    def _end_session(self, out: EmulatorOutput, session: dict) -> None:
        """The session under way (``session``) is over: answer +SBDIX with its status."""
        status = session["status"]
        self._session = None
        mt_status, mt_length = 0, 0
        if status <= 4:
            if self.mo_buffer is not None:
                self.momsn = (self.momsn + 1) % 65536
            if self.gateway:
                self.mt_buffer = self.gateway.popleft()
                self.mtmsn = (self.mtmsn + 1) % 65536
                mt_status, mt_length = 1, len(self.mt_buffer)
        else:
            mt_status = 2
        mtmsn = self.mtmsn if mt_status == 1 else 0
        self._say(out, f"+SBDIX: {status}, {self.momsn}, {mt_status}, {mtmsn}, {mt_length}, {len(self.gateway)}", "OK")
        if mt_status == 1 and not self.gateway:
            self._ring_owed = False  # the ring was for what this session fetched
        self._pay_ring(out)

    # -- helpers ----------------------------------------------------------------------------------

    def _pay_ring(self, out: EmulatorOutput) -> None:
        if self._ring_owed and self._write is None and self._session is None and self.gateway:
            self._ring_owed = False
            self._say(out, "SBDRING")

    def _at(self, t: float, kind: str) -> None:
        heapq.heappush(self._timers, (t, next(self._seq), kind))

    @staticmethod
    def _say(out: EmulatorOutput, *lines: str) -> None:
        for line in lines:
            out.to_port += b"\r\n" + line.encode("ascii") + b"\r\n"
