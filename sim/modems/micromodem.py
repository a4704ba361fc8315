"""A WHOI Micro-Modem on its serial port, emulated: NMEA in, NMEA out, frames into the water.

Theory of operation
-------------------
The emulator answers what :mod:`link.modems.micromodem` (or any host speaking
the Micro-Modem Software Interface Guide's sentences) writes, the way the modem
does, with its reply delays compressed to nothing:

``$CCCFG,NAME,VALUE``
    stores the NVRAM value, echoes ``$CACFG,NAME,VALUE`` (a name in
    ``refuse_cfg``, as an old firmware without it: ``$CAERR,HHMMSS,CFG,..``);
    ``$CCCFQ,NAME`` answers ``$CACFG,NAME,VALUE``.
``$CCCLK,Y,M,D,h,m,s`` / ``$CCTMS,ISO,0``
    sets the modem's clock (:attr:`MicroModemEmulator.clock`) and answers
    ``$CACLK,Y,M,D,h,m,s`` / ``$CATMS,ISO,0``.
``$CCCYC,0,SRC,DEST,RATE,ACK,N``
    echoes ``$CACYC``; at rate 0 the cycle-init mini-packet goes out first
    (``$CATXP,0`` / ``$CATXF,0``); then ``$CADRQ,HHMMSS,SRC,DEST,ACK,NB,F``
    for each frame F = 1..N, each answered by ``$CCTXD`` (echoed as
    ``$CATXD,SRC,DEST,ACK,nbytes``). A host that does not answer within
    ``data_timeout_s`` gets ``$CAERR,HHMMSS,DATA_TIMEOUT,F`` and the cycle
    ends. With every frame in, ``$CATXP,nbytes`` and the frames go into the
    water as one transmission; ``$CATXF,nbytes`` follows when the water says
    its last bit has left (:meth:`MicroModemEmulator.transmitted`; the water
    applies the channel's timing, :mod:`sim.modems.base`). A cycle while one
    is under way, a cycle from an SRC that is not ours (a poll of a remote,
    not emulated), a frame larger than the rate's, or a bad field: ``$CAERR``.
frames from the water
    ``$CARXD,PEER,SRC,0,F,HEX``. The water carries endpoint frames only, not
    the packet's header, so the source shown is ``peer_address`` and F counts
    the frames of one packet: a frame arriving within ``packet_gap_s`` of the
    previous one continues its packet (frames of a packet arrive one frame's
    airtime apart; packets at least the 3 s overhead apart).
heartbeat
    ``$CAREV,HHMMSS,AUV,<revision>`` every ``revision_period_s`` while REV is 1;
    :meth:`MicroModemEmulator.reboot` prints ``$CAREV,HHMMSS,INIT,..`` and
    forgets the NVRAM (SRC back to its power-on value), as a power cycle does.

Modem-level acks are not emulated (the water carries no ack packets; the
endpoint acks for itself), nor mini-packets, pings or navigation.

A bad checksum or an unknown sentence is answered ``$CAERR,HHMMSS,NMEA,..``,
never raised.
"""

from __future__ import annotations

import heapq
import itertools
from collections import deque

from corobot.link.channel import ChannelConfig
from corobot.link.modems.micromodem import (
    FRAME_BYTES,
    FRAMES_PER_PACKET,
    MAX_ADDRESS,
    PEER_ADDRESSES,
    LineBuffer,
    NMEAError,
    as_int,
    decode_hex,
    hhmmss,
    nmea_sentence,
    parse_nmea,
)
from corobot.sim.modems.base import EmulatorOutput, ModemEmulator


class MicroModemEmulator(ModemEmulator):
    """One emulated Micro-Modem (see the module docstring).

    ``peer_address`` (default: the other side's driver address, vehicle 1 /
    topside 2) is the source shown on received frames; ``address`` is SRC at
    power-on, before the driver sets it. ``tx``/``rx`` are accepted as the
    water passes them; the water applies their timing.
    """

    def __init__(
        self,
        *,
        side: str = "vehicle",
        tx: ChannelConfig | None = None,
        rx: ChannelConfig | None = None,
        address: int = 1,
        peer_address: int | None = None,
        data_timeout_s: float = 5.0,
        packet_gap_s: float = 2.5,
        revision: str = "0.94.0.00",
        revision_period_s: float | None = 10.0,
        refuse_cfg: tuple[str, ...] = (),
    ) -> None:
        self.side = side
        self._power_on_address = address
        self.peer_address = PEER_ADDRESSES.get(side, 0) if peer_address is None else peer_address
        self.data_timeout_s = data_timeout_s
        self.packet_gap_s = packet_gap_s
        self.revision = revision
        self.revision_period_s = revision_period_s
        self._lines = LineBuffer()
        self._timers: list[tuple[float, int, str, object]] = []  # heap of (t, seq, kind, arg)
        self._seq = itertools.count()
        self._cycle: dict | None = None
        self._leaving: deque[int | None] = deque()  # bytes of each transmission leaving, oldest first
        self._last_rx_s = -1e9
        self._rx_frame = 0
        self._heartbeat_started = False
        self.nvram: dict[str, str] = {}
        self.refuse_cfg = tuple(k.upper() for k in refuse_cfg)
        self.clock: tuple[str, ...] | None = None
        """What the host last set the clock to (CLK fields, or the TMS time)."""
        self.errors_sent = 0
        """``$CAERR`` lines written (bad input from the host)."""
        self._reset_nvram()

    @property
    def address(self) -> int:
        return int(self.nvram["SRC"])

    # -- the ModemEmulator interface ------------------------------------------------------------

    def feed(self, data: bytes, now: float) -> EmulatorOutput:
        out = EmulatorOutput()
        self._start_heartbeat(now)
        lines, _overlong = self._lines.feed(data)
        for line in lines:
            try:
                name, fields = parse_nmea(line[line.find("$") :] if "$" in line else line, require_checksum=False)
            except NMEAError as exc:
                self._error(out, now, "NMEA", 2, str(exc)[:40])
                continue
            handler = getattr(self, f"_on_{name.lower()}", None)
            if handler is None:
                self._error(out, now, "NMEA", 1, f"unknown sentence {name}")
                continue
            try:
                handler(out, now, fields)
            except NMEAError as exc:
                self._error(out, now, name, 3, str(exc)[:40])
        return out

    def from_water(self, frame: bytes, now: float) -> EmulatorOutput:
        out = EmulatorOutput()
        if now - self._last_rx_s > self.packet_gap_s or self._rx_frame >= max(FRAMES_PER_PACKET):
            self._rx_frame = 0
        self._rx_frame += 1
        self._last_rx_s = now
        self._say(out, "CARXD", self.peer_address, self.address, 0, self._rx_frame, bytes(frame).hex().upper())
        return out

    def tick(self, now: float) -> EmulatorOutput:
        out = EmulatorOutput()
        self._start_heartbeat(now)
        while self._timers and self._timers[0][0] <= now:
            _, _, kind, arg = heapq.heappop(self._timers)
            if kind == "data_timeout":
                cycle = self._cycle
                if cycle is not None and not self._stale(kind, arg):
                    self._say(out, "CAERR", hhmmss(now), "DATA_TIMEOUT", len(cycle["frames"]) + 1)
                    self.errors_sent += 1
                    self._cycle = None
            elif kind == "rev":
                if self.revision_period_s is not None:
                    if self.nvram.get("REV") == "1":
                        self._say(out, "CAREV", hhmmss(now), "AUV", self.revision)
                    self._at(now + self.revision_period_s, "rev", None)
        return out

    def next_deadline(self) -> float | None:
        while self._timers and self._stale(self._timers[0][2], self._timers[0][3]):
            heapq.heappop(self._timers)
        return self._timers[0][0] if self._timers else None

    def _stale(self, kind: str, arg: object) -> bool:
        """A data timeout for a request that was answered (or a cycle that ended)."""
        if kind != "data_timeout":
            return False
        cycle = self._cycle
        return cycle is None or (cycle["id"], len(cycle["frames"]) + 1) != arg

    def transmitted(self, now: float) -> EmulatorOutput:
        out = EmulatorOutput()
        if self._leaving and (total := self._leaving.popleft()) is not None:
            self._packet_end(out, now, total)
        return out

    def _packet_end(self, out: EmulatorOutput, now: float, nbytes: int) -> None:
        """The end-of-packet reports the NVRAM asks for: $CATXF (TXF), $CAXST transmit statistics (XST)."""
        if self.nvram.get("TXF") == "1":
            self._say(out, "CATXF", nbytes)
        if self.nvram.get("XST") == "1":
            self._say(out, "CAXST", hhmmss(now), 0, nbytes)

    def reboot(self, now: float) -> EmulatorOutput:
        """Power-cycle the modem: NVRAM back to power-on values, any cycle lost, ``$CAREV,..,INIT``."""
        out = EmulatorOutput()
        self._cycle = None
        self._timers = [t for t in self._timers if t[2] == "rev"]  # pending reports die with the power
        heapq.heapify(self._timers)
        self._leaving = deque(None for _ in self._leaving)  # still in the water, but no $CATXF for them
        self._reset_nvram()
        self._say(out, "CAREV", hhmmss(now), "INIT", self.revision)
        return out

    # -- host sentences --------------------------------------------------------------------------

    def _on_cccfg(self, out: EmulatorOutput, now: float, fields: list[str]) -> None:
        if len(fields) < 2 or not fields[0]:
            raise NMEAError("$CCCFG needs NAME,VALUE")
        key, value = fields[0].upper(), fields[1]
        if key in self.refuse_cfg:
            raise NMEAError(f"CFG {key} not supported by this firmware")
        if key == "SRC":
            as_int(value, "SRC", 0, MAX_ADDRESS)
        if key == "ALL":
            self._reset_nvram()
        else:
            self.nvram[key] = value
        self._say(out, "CACFG", key, value)

    def _on_ccclk(self, out: EmulatorOutput, now: float, fields: list[str]) -> None:
        if len(fields) < 6:
            raise NMEAError(f"$CCCLK has {len(fields)} fields, needs 6")
        for f in fields[:6]:
            as_int(f, "CLK field", 0, 9999)
        self.clock = tuple(fields[:6])
        self._say(out, "CACLK", *fields[:6])

    def _on_cctms(self, out: EmulatorOutput, now: float, fields: list[str]) -> None:
        if not fields or "T" not in fields[0]:
            raise NMEAError("$CCTMS needs an ISO 8601 time")
        self.clock = (fields[0],)
        self._say(out, "CATMS", fields[0], 0)

    def _on_cccfq(self, out: EmulatorOutput, now: float, fields: list[str]) -> None:
        key = fields[0].upper() if fields else ""
        if key not in self.nvram:
            raise NMEAError(f"unknown NVRAM value {key[:8]!r}")
        self._say(out, "CACFG", key, self.nvram[key])

    def _on_cccyc(self, out: EmulatorOutput, now: float, fields: list[str]) -> None:
        if len(fields) < 6:
            raise NMEAError(f"$CCCYC has {len(fields)} fields, needs 6")
        src = as_int(fields[1], "ADR1", 0, MAX_ADDRESS)
        dest = as_int(fields[2], "ADR2", 0, MAX_ADDRESS)
        rate = as_int(fields[3], "rate", 0, 5)
        ack = as_int(fields[4], "ACK", 0, 1)
        count = as_int(fields[5], "Npkt", 1, FRAMES_PER_PACKET[rate])
        if self._cycle is not None or any(t is not None for t in self._leaving):
            raise NMEAError("busy: a cycle is under way")
        if src != self.address:
            raise NMEAError(f"ADR1 {src} is not this modem ({self.address}): polls are not emulated")
        self._say(out, "CACYC", 0, src, dest, rate, ack, count)
        if rate == 0:  # the FH-FSK cycle-init mini-packet
            self._say(out, "CATXP", 0)
            self._packet_end(out, now, 0)
        self._cycle = cycle = {
            "id": next(self._seq),
            "src": src,
            "dest": dest,
            "rate": rate,
            "ack": ack,
            "count": count,
            "frames": [],
        }
        self._request(out, now, cycle)

    def _on_cctxd(self, out: EmulatorOutput, now: float, fields: list[str]) -> None:
        cycle = self._cycle
        if cycle is None:
            raise NMEAError("$CCTXD without a data request")
        if len(fields) < 4:
            raise NMEAError(f"$CCTXD has {len(fields)} fields, needs 4")
        frame = decode_hex(fields[3])
        if len(frame) > FRAME_BYTES[cycle["rate"]]:
            self._cycle = None
            raise NMEAError(f"{len(frame)} bytes > {FRAME_BYTES[cycle['rate']]} for rate {cycle['rate']}")
        self._say(out, "CATXD", cycle["src"], cycle["dest"], cycle["ack"], len(frame))
        cycle["frames"].append(frame)
        if len(cycle["frames"]) < cycle["count"]:
            self._request(out, now, cycle)
            return
        self._cycle = None
        total = sum(len(f) for f in cycle["frames"])
        self._say(out, "CATXP", total)
        out.to_water.append(cycle["frames"])
        self._leaving.append(total)

    # -- helpers -----------------------------------------------------------------------------------

    def _request(self, out: EmulatorOutput, now: float, cycle: dict) -> None:
        """Ask the host for the next frame of ``cycle`` (the cycle under way)."""
        number = len(cycle["frames"]) + 1
        self._say(
            out, "CADRQ", hhmmss(now), cycle["src"], cycle["dest"], cycle["ack"], FRAME_BYTES[cycle["rate"]], number
        )
        self._at(now + self.data_timeout_s, "data_timeout", (cycle["id"], number))

    def _reset_nvram(self) -> None:
        self.nvram = {
            "SRC": str(self._power_on_address),
            "REV": "1",
            "TXF": "1",
            "TXP": "1",
            "CST": "0",
            "DTO": str(int(self.data_timeout_s)),
        }
        for key in getattr(self, "refuse_cfg", ()):  # what this firmware does not have
            self.nvram.pop(key, None)

    def _start_heartbeat(self, now: float) -> None:
        if not self._heartbeat_started and self.revision_period_s is not None:
            self._heartbeat_started = True
            self._at(now + self.revision_period_s, "rev", None)

    def _at(self, t: float, kind: str, arg: object) -> None:
        heapq.heappush(self._timers, (t, next(self._seq), kind, arg))

    def _error(self, out: EmulatorOutput, now: float, module: str, number: int, text: str) -> None:
        self.errors_sent += 1
        self._say(
            out,
            "CAERR",
            hhmmss(now),
            module,
            number,
            text.replace(",", ";").replace("*", "").replace("$", "").encode("ascii", "replace").decode("ascii"),
        )

    @staticmethod
    def _say(out: EmulatorOutput, name: str, *fields: object) -> None:
        out.to_port += nmea_sentence(name, *fields)
