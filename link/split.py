"""Serial-port and Zenoh shell around :class:`~link.split_core.SplitCore`: one side of the split link.

Theory of operation
-------------------
``corobot link --side <side> --modem ... --driver ...`` runs on the host next to a modem. It opens
the modem's serial port (:func:`serial.serial_for_url`, so a device, a pty or a pyserial URL) and a
Zenoh session on *this side's* network only, subscribes to ``corobot/<m>/<side>/out/*`` and
publishes what the far side sent on ``corobot/<m>/<side>/in/<kind>`` and the counters on
``corobot/<m>/link/stats``. Nothing but the modem's own bytes leaves this host towards the far side.

Threads: Zenoh's callbacks copy each sample into a bounded inbox (a flood is tail-dropped and
counted); a reader thread copies whatever the port gives into a queue and nudges the loop. One loop
thread owns the core: it hands the core every sample and every chunk of port bytes with the time it
arrived, then :meth:`~link.split_core.SplitCore.advance`, writes :class:`~link.split_core.PortWrite`
bytes to the port in order, publishes deliveries and stats, and sleeps until the core's next
deadline (at most ``poll_s``, so a stop is seen promptly).

A port that fails (unplugged adapter, closed pty) is fatal: the process stops at once with one line
(:class:`~shared.errors.FaultError`, status 1), after writing its final stats, so a supervisor can
restart it. The modem transcript (:mod:`link.transcript`, on by default with ``--data``): the loop
thread records each port write (``tx``), the reader thread each chunk read (``rx``), as they pass;
with ``--record`` the side's own MCAP record carries it on ``/link-<side>/modem``. Restarts: with
``--data`` the mission time (``clock.json``), the counters and the endpoint's next wire id
(``counters.json``, saved with every stats report and at shutdown) are kept;
on a restart the wire ids continue from there, plus :data:`WIRE_ID_MARGIN` if the previous run did not
shut down cleanly (it may have used ids after its last save), so the far side, which still remembers
our old ids for an hour, does not take new messages for duplicates.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import threading
import time
from pathlib import Path
from typing import Any

from corobot.link.counters import StatsReport, link_counters, link_record
from corobot.link.gateway import Delivery, Expiry, Rejected
from corobot.link.shell import LinkShell, run_until_stopped
from corobot.link.split_config import SplitConfig
from corobot.link.split_core import ModemError, PortWrite, SplitCore
from corobot.link.transcript import Transcript
from corobot.shared import topics
from corobot.shared.clock import Clock, MonotonicClock, ResumableClock, load_json_state
from corobot.shared.errors import ConfigError, FaultError
from corobot.shared.inbox import BoundedInbox
from corobot.shared.ratelog import RateLimitedLog
from corobot.shared.zenoh_config import open_session

log = logging.getLogger("corobot.link")

WIRE_ID_MARGIN = 1024
"""Wire ids skipped after an unclean stop: more than any link here carries between two stats saves."""


def open_port(config: SplitConfig) -> Any:
    """The modem's serial port, opened; FaultError in one line if it cannot be."""
    import serial

    try:
        return serial.serial_for_url(config.port_url, baudrate=config.baud, timeout=0.05, write_timeout=2.0)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise FaultError(f"cannot open the modem at {config.modem} (--modem): {exc}") from None


def make_driver(config: SplitConfig):
    from corobot.link.modems import DRIVERS

    up, down = config.link.up, config.link.down
    tx, rx = (up, down) if config.side == "vehicle" else (down, up)
    try:
        extra = {}
        if config.driver == "micromodem":  # the shell owns the wall clock: the driver sets the modem's from it
            import datetime

            extra["utc_now"] = lambda: datetime.datetime.now(datetime.timezone.utc)
        return DRIVERS[config.driver](side=config.side, tx=tx, rx=rx, **extra)
    except ImportError as exc:
        raise ConfigError("--driver", f"the {config.driver} driver is not available here ({exc})") from None


class SplitLink(LinkShell):
    """The serial port, the Zenoh session and the loop that owns the core. See the module docstring."""

    def __init__(self, config: SplitConfig, clock: Clock | None = None, *, poll_s: float = 0.1) -> None:
        config.validate()
        self.config = config
        c = config.link
        self._counters_path: Path | None = None
        base_stats, mission_start_s, first_wire_id = None, None, 0
        if c.data_dir:
            data = Path(c.data_dir)
            self._counters_path = data / "counters.json"
            if clock is None:
                clock = ResumableClock(data / "clock.json", 1.0)
            saved = link_counters(load_json_state(self._counters_path))
            if saved is not None:
                if saved["mission"] == c.mission_id and saved["side"] == config.side:
                    base_stats, mission_start_s = saved["stats"], saved.get("mission_start_s")
                    wid = saved["stats"].get("next_wire_id")
                    if isinstance(wid, int) and not isinstance(wid, bool) and 0 <= wid <= 0xFFFF:
                        first_wire_id = (wid + (0 if saved["stats"].get("final") else WIRE_ID_MARGIN)) % 0x10000
                else:
                    log.warning(
                        "%s is for mission %r, %s side: counters start at 0",
                        self._counters_path,
                        saved["mission"],
                        saved["side"],
                    )
        self.clock = clock if clock is not None else MonotonicClock()
        self.poll_s = poll_s
        if not (isinstance(mission_start_s, (int, float)) and math.isfinite(mission_start_s)):
            mission_start_s = None
        self.core = SplitCore(
            config.side,
            make_driver(config),
            c.up,
            c.down,
            c.queues,
            mission_id=c.mission_id,
            start_s=self.clock.now(),
            stats_period_s=c.stats_period_s,
            preset_name=c.preset,
            mission_start_s=mission_start_s,
            base_stats=base_stats,
            first_wire_id=first_wire_id,
        )
        if base_stats is not None:
            log.info(
                "resumed at %.1f s of mission time: counters from %s, wire ids from %d",
                self.clock.now(),
                self._counters_path,
                first_wire_id,
            )
        self._inbox = BoundedInbox()
        self._port_bytes: queue.SimpleQueue = queue.SimpleQueue()
        self._port: Any = None
        self._port_error: str | None = None
        self._reader: threading.Thread | None = None
        self._reading = threading.Event()
        self._session: Any = None
        self._subscriber: Any = None
        self._publishers: dict[str, Any] = {}
        self._ratelog = RateLimitedLog(log)
        self._wall_start = time.monotonic()
        self.callback_errors = 0
        self.publish_errors = 0
        self.port_write_errors = 0
        self.final_stats: dict[str, Any] | None = None
        self.recorder: Any = None  # --record: the side's mission record (MCAP), opened in setup()
        self.transcript: Transcript | None = None  # every modem byte each way (link/transcript.py)
        if config.transcript_path:
            self.transcript = Transcript(
                config.transcript_path, config.side, max_bytes=config.transcript_max_bytes, sink=self._to_record
            )
        # --key: drop what no receiver would accept before it costs airtime (shared.secure_port.LinkFilter).
        # The vehicle side cannot ask the station for the run, so until it has seen the handshake it lets
        # compact envelopes through (a restart mid-run would otherwise stop the vehicle's traffic).
        self.filter = None
        if c.key_file:
            from corobot.shared.keyfile import load_key_file
            from corobot.shared.secure_port import LinkFilter

            self.filter = LinkFilter(load_key_file(c.key_file), fail_open=config.side == "vehicle")

    # -- lifecycle ------------------------------------------------------------

    def setup(self, stop: threading.Event | None = None) -> None:
        """Open the modem's port (FaultError if it cannot be), start its reader, open the Zenoh session."""
        c, m = self.config, self.config.link.mission_id
        if c.record:
            from corobot.shared.record import MissionRecorder, RecordLogHandler

            self.recorder = MissionRecorder(c.link.data_dir, side=f"link-{c.side}", mission_id=m)
            log.info("recording the mission to %s", self.recorder.start())
            self._record_log = RecordLogHandler(self.recorder)
            logging.getLogger().addHandler(self._record_log)
        self._port = open_port(c)
        self._reading.set()
        self._reader = threading.Thread(target=self._read_port, name="modem-reader", daemon=True)
        self._reader.start()
        self._handle(self.core.start(self.clock.now()))
        log.info(
            "%s side: modem %s at %d baud, driver %s (%d x %d B per transmission)",
            c.side,
            c.modem,
            c.baud,
            c.driver,
            self.core.driver.frames_per_transmission,
            self.core.driver.frame_bytes,
        )
        self._session = open_session(
            c.listen, c.connect, stop=stop, connect_timeout_s=c.link.connect_timeout_s, network=c.side, flags="--"
        )
        key = topics.vehicle_out_all(m) if c.side == "vehicle" else topics.topside_out_all(m)
        self._subscriber = self._session.declare_subscriber(key, self._on_sample)
        if self.filter is not None and c.side == "topside":  # the station is on this network: ask it the run
            from corobot.shared.secure_port import teach_filter

            threading.Thread(
                target=teach_filter, args=(lambda: self._session, m, self.filter), name="run-query", daemon=True
            ).start()
        log.info(
            "%s network: listen %s, connect %s, carrying %s across the water",
            c.side,
            list(c.listen) or "-",
            list(c.connect) or "-",
            key,
        )

    def _exit_after_s(self) -> float | None:
        return self.config.link.exit_after_s

    def _after_step(self) -> None:
        if self._port_error is not None:
            raise FaultError(f"the modem at {self.config.modem} failed: {self._port_error}")

    def shutdown(self) -> dict[str, Any]:
        """Final stats (published, saved, ``stats_file``), then close the port and the session."""
        report = None
        try:
            if self._port is not None and self._port_error is None:
                self._drain_and_advance()
            report = self.core.report(self.clock.now(), final=True, extra=self._extra())
            self._publish(report.key, report.payload)
            self.final_stats = report.stats
            self._save_counters(report.stats)
        finally:
            close = getattr(self.clock, "close", None)
            if callable(close):
                close()
            self._reading.clear()
            try:
                if self._subscriber is not None:
                    self._subscriber.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
            try:
                if self._session is not None:
                    self._session.close()
            except Exception:  # noqa: BLE001
                pass
            self._session = None
            if self._reader is not None:
                self._reader.join(1.0)
            if self._port is not None:
                try:
                    self._port.close()
                except Exception:  # noqa: BLE001
                    pass
            if self.transcript is not None:
                self.transcript.close()
            if self.recorder is not None:
                logging.getLogger().removeHandler(self._record_log)
                self.recorder.close()
        stats_file = self.config.link.stats_file
        if report is not None and stats_file:
            path = Path(stats_file)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(json.dumps(report.stats, indent=2, allow_nan=False) + "\n")
            os.replace(tmp, path)
        if report is not None:
            s = report.stats
            mine, theirs = ("up", "down") if self.config.side == "vehicle" else ("down", "up")
            sent = s["directions"][mine]["sent"]
            log.info(
                "%s side stopped after %.1f s: %d messages sent of %d offered, %d received, %d rejected, "
                "%d still queued, %d modem errors",
                self.config.side,
                s["elapsed_s"],
                sent["messages_unreliable"] + sent["messages_acked"],
                s["directions"][mine]["offered"]["messages"],
                s["directions"][theirs]["delivered"]["messages"],
                s["malformed_received"],
                s["directions"][mine]["queued"],
                s["modem"]["errors"],
            )
        return self.final_stats or {}

    # -- loop -----------------------------------------------------------------

    def _advance_with(self, items: list) -> None:
        for item in items:
            if item is None:  # the reader's nudge
                continue
            t, key, payload = item
            if self.filter is not None and not self.filter.admit(payload):
                self._ratelog(
                    logging.WARNING,
                    "filtered",
                    "dropped a payload on %s before airtime: no receiver would accept it; dropped so far: %s",
                    key,
                    self.filter.dropped,
                )
                continue
            result = self.core.offer(key, payload, t)
            if isinstance(result, Rejected):
                self._ratelog(
                    logging.WARNING,
                    f"reject:{result.reason}",
                    "dropped a payload on %s (%s): %s",
                    result.key,
                    result.reason,
                    result.detail,
                )
        while True:
            try:
                t, data = self._port_bytes.get_nowait()
            except queue.Empty:
                break
            self._handle(self.core.feed(data, t))
        self._handle(self.core.advance(self.clock.now()))

    def _handle(self, outputs: list) -> None:
        for out in outputs:
            if isinstance(out, PortWrite):
                self._write(out.data)
            elif isinstance(out, Delivery):
                if self.filter is not None:
                    self.filter.admit(out.payload)  # the far side's half of the handshake teaches the run
                self._publish(out.key, out.payload)
                log.debug("delivered %s (%d B) from the %s side", out.kind, len(out.payload), self.core.far_side)
            elif isinstance(out, ModemError):
                self._ratelog(logging.WARNING, "modem-error", "modem: %s", out.text)
            elif isinstance(out, Expiry):
                level = logging.DEBUG if out.reason == "overflow" else logging.WARNING
                self._ratelog(
                    level,
                    f"expired:{out.kind}:{out.reason}",
                    "a %s message expired undelivered (%s)",
                    out.kind,
                    out.reason,
                )
            elif isinstance(out, StatsReport):
                report = self.core.report(out.at_s, extra=self._extra())
                self._publish(report.key, report.payload)
                self._save_counters(report.stats)

    # -- port -----------------------------------------------------------------

    def _read_port(self) -> None:
        port = self._port
        while self._reading.is_set():
            try:
                data = port.read(max(1, port.in_waiting))
            except Exception as exc:  # noqa: BLE001 - any failure of the port ends the process, in one line
                if self._reading.is_set():
                    self._port_error = str(exc) or type(exc).__name__
                    self._inbox.put(None)
                return
            if data:
                t = self.clock.now()
                if self.transcript is not None:  # stamped as read, on this thread: the file keeps arrival order
                    self.transcript.add("rx", data, t)
                self._port_bytes.put((t, data))
                self._inbox.put(None)  # wake the loop (if the inbox is full, it is busy anyway)

    def _to_record(self, name: str, rec: dict) -> None:
        if self.recorder is not None:
            self.recorder.json(name, {k: v for k, v in rec.items()})

    def _write(self, data: bytes) -> None:
        try:
            self._port.write(data)
            if self.transcript is not None:
                self.transcript.add("tx", data, self.clock.now())
        except Exception as exc:  # noqa: BLE001 - a stuck port: counted, and fatal if it is gone
            self.port_write_errors += 1
            self._ratelog(logging.ERROR, "port-write", "writing %d B to the modem failed: %s", len(data), exc)
            if not getattr(self._port, "is_open", True):
                self._port_error = f"write failed: {exc}"

    # -- zenoh ----------------------------------------------------------------

    def _on_sample(self, sample: Any) -> None:
        try:
            payload = sample.payload.to_bytes()
            self._inbox.put((self.clock.now(), str(sample.key_expr), payload), len(payload))
        except Exception:  # noqa: BLE001 - a callback must never raise into Zenoh
            self.callback_errors += 1

    def _publish(self, key: str, payload: bytes) -> None:
        if self._session is None:
            return
        try:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self._publishers[key] = self._session.declare_publisher(key)
            pub.put(payload)
        except Exception as exc:  # noqa: BLE001 - a publish failure must not stop the link
            self.publish_errors += 1
            self._ratelog(logging.ERROR, "publish", "publishing on %s failed: %s", key, exc)

    def _counters_record(self, stats: dict[str, Any]) -> dict[str, Any]:
        return link_record(
            f"link-{self.config.side}",
            self.config.link.mission_id,
            stats,
            mission_start_s=self.core.mission_start_s,
            side=self.config.side,
        )

    def _extra(self) -> dict[str, Any]:
        return {
            "wall_elapsed_s": time.monotonic() - self._wall_start,
            "callback_errors": self.callback_errors,
            "publish_errors": self.publish_errors,
            "inbox_dropped": self._inbox.dropped,
            "port_write_errors": self.port_write_errors,
            "transcript": dict(self.transcript.counters) if self.transcript is not None else {},
            "filtered": dict(self.filter.dropped) if self.filter is not None else {},
        }


def main(
    config: SplitConfig, clock: Clock | None = None, stop: threading.Event | None = None, link_out: list | None = None
) -> int:
    """Run one side of the split link until SIGINT/SIGTERM, ``stop`` or ``exit_after_s``; exit status 0.

    A modem port that cannot be opened or fails is a FaultError (one line, status 1).
    ``link_out``: if given, the :class:`SplitLink` is appended to it (tests read its stats).
    """
    return run_until_stopped(SplitLink(config, clock), stop, link_out)
