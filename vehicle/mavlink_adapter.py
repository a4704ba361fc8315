"""The vehicle's MAVLink adapter: :class:`MavlinkVehicle` drives an autopilot (simulated or real).

Theory of operation
-------------------
A thin pymavlink shell around :class:`vehicle.mavlink_core.MavlinkCore`, which
holds every decision (which autopilot and mode table, link state, mode and
arming, guided setpoints, mission upload; see its docstring). The shell owns
what the core must not: the connection (UDP, TCP or a serial port at
``baud``), MAVLink 2 signing, the clocks (mission time from the injected
:class:`Clock`, wall time from ``time.monotonic`` for the loaded-host
heartbeat margin), and the tlog. Each :meth:`MavlinkVehicle.step` drains what
arrived into ``core.handle``, calls ``core.step`` and sends what they return.

On UDP every datagram is parsed on its own (:mod:`shared.mavlink_datagrams`):
a partial frame or garbage in one datagram never swallows the frames of the
next, so a flood of garbage cannot hide the autopilot's heartbeats; garbage
and refused signatures arrive as BAD_DATA, counted by the core.

tlog: with ``tlog_path`` every message received (valid CRC and signature) and
sent is appended as an 8-byte big-endian Unix time in microseconds followed by
the raw packet: the format of pymavlink's ``setup_logfile`` (which, on UDP, the
per-datagram parser would bypass: so the shell writes it), MAVProxy and
Mission Planner, read back by ``mavutil.mavlink_connection(path)``.

Only :meth:`setup` blocks, for at most ``setup_timeout_s`` of wall time: it
pumps :meth:`step` until the core is ready (heard, driveable, AUTOPILOT_VERSION
read, home known where needed, armed in the wanted mode), and raises
:class:`FaultError` in one line as soon as the core finds the autopilot cannot
be driven (an unknown flight stack, repeated refusals), or at the timeout
saying what did not happen. It looks at the ``stop`` event every turn (10 ms)
and raises :class:`shared.lifecycle.Stopped` once it is set.
"""

from __future__ import annotations

import logging
import os
import struct
import threading
import time
from typing import Any, Callable, Sequence

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set first)
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from corobot.shared.clock import Clock, MonotonicClock  # noqa: E402
from corobot.shared.errors import ConfigError, CorobotError, FaultError  # noqa: E402
from corobot.shared.geodesy import EARTH_RADIUS_M  # noqa: E402,F401  (re-exported: the adapter's flat-earth sphere)
from corobot.shared.lifecycle import Stopped  # noqa: E402
from corobot.shared.mavlink_datagrams import receive_messages  # noqa: E402
from corobot.shared.mavlink_signing import RateLimit, SignatureGuard, enable_signing, signing_key_bytes  # noqa: E402
from corobot.vehicle.interface import VehicleState  # noqa: E402
from corobot.vehicle.mavlink_core import POSITION_ONLY_MASK, RESULT_NAMES, MavlinkConfig, MavlinkCore  # noqa: E402,F401
from corobot.vehicle.mavlink_mission import MissionTransfer  # noqa: E402

log = logging.getLogger(__name__)


class MavlinkVehicle:
    """VehicleInterface over MAVLink. construct -> setup() -> step(now)... -> shutdown()."""

    def __init__(
        self, config: MavlinkConfig | None = None, clock: Clock | None = None, stop: threading.Event | None = None
    ) -> None:
        self.core = MavlinkCore(config)
        self.config = self.core.config
        self.clock = clock or MonotonicClock()
        self.stop = stop  # setup() gives up (shared.lifecycle.Stopped) as soon as it is set
        self.conn: Any = None
        self._tlog: Any = None
        self.guard: SignatureGuard | None = None  # with signing: what was verified and refused, and why
        self._refusal_log = RateLimit(60.0)
        self._refused_logged = 0

    # -- lifecycle ---------------------------------------------------------------------------
    def setup(self) -> None:
        c = self.config
        try:
            self.conn = mavutil.mavlink_connection(
                c.connection,
                baud=c.baud,
                source_system=c.source_system,
                source_component=c.source_component,
                dialect="ardupilotmega",
                autoreconnect=True,
            )
        except Exception as exc:
            raise CorobotError(f"cannot open MAVLink connection {c.connection!r}: {_one_line(exc)}") from None
        if c.tlog_path:
            try:
                self._tlog = open(c.tlog_path, "ab")  # appended: a restart adds to the same log
            except OSError as exc:
                self.shutdown()
                raise ConfigError("tlog_path", f"cannot write the tlog {c.tlog_path!r}: {exc.strerror}") from None
            log.info("MAVLink tlog: %s", c.tlog_path)
        if c.signing_key:
            # our own check around pymavlink's (shared.mavlink_signing): a forged frame moves no replay state
            self.guard = enable_signing(self.conn, signing_key_bytes(c.signing_key))
        # Wall time, not mission time: waiting for another process to start up does not speed up
        # with --time-scale.
        deadline = time.monotonic() + c.setup_timeout_s
        log.info("waiting up to %g s for the autopilot on %r", c.setup_timeout_s, c.connection)
        while True:
            if self.stop is not None and self.stop.is_set():  # SIGINT / SIGTERM while waiting: stop now
                self.shutdown()
                raise Stopped(f"stopped while waiting for the autopilot on {c.connection!r}")
            self.step(self.clock.now())
            if self.core.ready():
                assert self.core.modes is not None, "ready() means a heartbeat picked a mode table"
                log.info(
                    "autopilot %s ready (%s modes): mode %s, armed, capabilities 0x%x",
                    self.target,
                    self.core.modes.family,
                    self.core.mode_name(),
                    self.capabilities or 0,
                )
                return
            if self.core.fatal is not None:
                self.shutdown()
                raise FaultError(f"{self.core.fatal} (on {c.connection!r})")
            if time.monotonic() >= deadline:
                break
            self.clock.sleep(0.01 * getattr(self.clock, "scale", 1.0))
        self.shutdown()
        raise FaultError(self._setup_failure(c))

    def _setup_failure(self, c: MavlinkConfig) -> str:
        where = f"on {c.connection!r} within {c.setup_timeout_s:g} s"
        if self.core._hb is None:
            return (
                f"no HEARTBEAT from an autopilot {where}: is `corobot sim` (or the vehicle) running and sending "
                f"to this endpoint (e.g. sim --mavlink udpout:127.0.0.1:14550 with connection "
                f"udpin:127.0.0.1:14550; a serial port at --baud {c.baud}), and do the signing keys match?"
            )
        return f"{self.core.setup_failure()} {where}"

    def shutdown(self) -> None:
        if self.guard is not None and self.conn is not None:
            g = self.guard
            log.info(
                "MAVLink signing at shutdown: %d frames verified, %d refused (%s)",
                g.accepted,
                g.total_refused,
                " ".join(f"{r}={n}" for r, n in g.refused.items()),
            )
        if self.conn is not None:
            try:
                self._send_all(self.core.hold_here())  # leave it holding station
                self.conn.close()
            except Exception:
                log.debug("error while closing the MAVLink connection", exc_info=True)
            self.conn = None
        if self._tlog is not None:
            try:
                self._tlog.close()
            except OSError:
                log.warning("could not close the tlog %s", self.config.tlog_path, exc_info=True)
            self._tlog = None

    # -- VehicleInterface -----------------------------------------------------------------------
    def state(self) -> VehicleState | None:
        return self.core.state()

    def position_failure(self) -> str | None:
        """Why :meth:`state` is None (no position from the autopilot), in one line; None when it is not."""
        return self.core.position_failure()

    def take_position_reports(self) -> list[tuple[float, float, float, float, float, float]]:
        """Every position report since the last call (:meth:`MavlinkCore.take_position_reports`)."""
        return self.core.take_position_reports()

    def goto(self, waypoints_ned_m: Sequence[tuple[float, float]]) -> None:
        self.core.goto(waypoints_ned_m)
        self._send_all(self.core.take_outgoing())

    def hold(self) -> None:
        self.core.hold()

    def step(self, now_s: float) -> None:
        if self.conn is None:
            return
        self._receive(now_s)
        self._send_all(self.core.step(now_s, time.monotonic()))
        if self._tlog is not None:
            try:
                self._tlog.flush()
            except OSError as exc:
                log.error("tlog %s: %s; no longer logging MAVLink", self.config.tlog_path, exc.strerror)
                self._tlog = None

    # -- what the core knows, under the adapter's old names -------------------------------------
    target = property(lambda self: self.core.target)
    capabilities = property(lambda self: self.core.capabilities)
    flight_sw_version = property(lambda self: self.core.flight_sw_version)
    home = property(lambda self: self.core.home)
    last_error = property(lambda self: self.core.last_error)
    bad_packets = property(lambda self: self.core.bad_packets)
    mission_seq = property(lambda self: self.core.mission_seq)
    mission_total = property(lambda self: self.core.mission_total)
    missions = property(lambda self: self.core.missions)
    modes = property(lambda self: self.core.modes)

    # -- mission operations beyond goto (download / clear), non-blocking ---------------------
    @property
    def transfer(self) -> MissionTransfer | None:
        """The latest mission transfer (busy, done or failed), or None."""
        return self.core.transfer

    def start_mission_download(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> MissionTransfer:
        return self._sending(self.core.start_mission_download(mission_type))

    def start_mission_clear(self, mission_type: int = mavlink.MAV_MISSION_TYPE_ALL) -> MissionTransfer:
        return self._sending(self.core.start_mission_clear(mission_type))

    def start_mission_upload(
        self, items: list[Any], mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION
    ) -> MissionTransfer:
        """Upload pymavlink MISSION_ITEM_INT messages (seq 0..n-1) of ``mission_type``."""
        return self._sending(self.core.start_mission_upload(items, mission_type))

    def command(
        self, command: int, params: Sequence[float], on_done: Callable[[int | None], None] | None = None
    ) -> None:
        """Queue a COMMAND_LONG; ``on_done(result)`` gets the MAV_RESULT, or None after the retries ran out."""
        self.core.command(command, params, on_done)

    # -- internals -----------------------------------------------------------------------------
    def _sending(self, transfer: MissionTransfer) -> MissionTransfer:
        self._send_all(self.core.take_outgoing())
        return transfer

    def _send_all(self, msgs: list[Any]) -> None:
        for msg in msgs:
            try:
                self.conn.mav.send(msg)
            except Exception as exc:  # e.g. udpin before the autopilot's address is known
                log.debug("send %s failed: %s", msg.get_type(), exc)
                continue
            self._log(msg)

    def _receive(self, now_s: float) -> None:
        # UDP: each datagram parsed on its own (shared.mavlink_datagrams), so garbage never glues itself
        # to the next real frames, and a datagram that yields nothing does not end the drain.
        try:
            for msg in receive_messages(self.conn, max_reads=2000):
                self._dispatch(msg, now_s)
        except Exception as exc:
            log.warning("MAVLink receive error: %s", _one_line(exc))
        self.core.mark_read(self.clock.now())  # position reports arrived before this, not before now_s
        self._say_refusals()

    def _say_refusals(self) -> None:
        """One line, at most once a minute, when signed frames are being refused, and why."""
        g = self.guard
        if g is None or g.total_refused == self._refused_logged or not self._refusal_log.ready(time.monotonic()):
            return
        new, self._refused_logged = g.total_refused - self._refused_logged, g.total_refused
        who = "the autopilot" if self.core.target is None else f"autopilot {self.core.target[0]}/{self.core.target[1]}"
        last = g.last_refused
        claimed = f"; last claimed {last[1]}/{last[2]}" if last and last[1] >= 0 else ""
        log.warning(
            "MAVLink signing: refused %d frame(s) since the last report, talking to %s (%s%s); "
            "genuine frames still accepted: %d",
            new,
            who,
            g.why(),
            claimed,
            g.accepted,
        )

    def _dispatch(self, msg: Any, now_s: float) -> None:
        if msg.get_type() != "BAD_DATA":
            self._log(msg)
        self._send_all(self.core.handle(msg, now_s, time.monotonic()))

    def _log(self, msg: Any) -> None:
        if self._tlog is None:
            return
        try:  # tlog record: big-endian Unix microseconds (as pymavlink: & ~3), then the raw packet
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6) & ~3) + bytes(msg.get_msgbuf()))
        except OSError as exc:  # a full disk must not stop the vehicle: stop logging, say so once
            log.error("tlog %s: %s; no longer logging MAVLink", self.config.tlog_path, exc.strerror)
            self._tlog = None


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
