"""Zenoh shell around :class:`~link.relay_core.RelayCore`, and the ``corobot link`` process main.

Theory of operation
-------------------
:class:`LinkRelay` holds two Zenoh peer sessions, one on each side's network
(``vehicle_*`` and ``topside_*`` endpoints). Zenoh itself runs unshaped on each
network; only payloads cross the emulated water, through the core.

Threads. Zenoh calls the subscriber callbacks on its own threads; they only
stamp the sample with ``clock.now()`` and put ``(t, side, key, bytes)`` on a
thread-safe queue -- they never touch the core. One thread (the caller of
:meth:`run`) owns the core: it waits on the queue with a timeout that ends at
the core's :meth:`~link.relay_core.RelayCore.next_deadline` (mission seconds,
converted to wall seconds through the clock's ``scale``), hands every queued
payload to :meth:`~link.relay_core.RelayCore.offer` at its stamped time,
advances the core to ``clock.now()`` and publishes what it returns:
deliveries on the other side's ``*/in/<kind>`` key, stats (JSON) on
``topics.link_stats`` in *both* sessions, and expiries to the log.

Timing. The model's times are exact (they do not depend on when the loop
wakes); the loop's lateness only delays publication, and is measured per
delivery (``delivery_lag_s`` in the stats). Waits are capped at
``poll_s`` wall seconds so a stop request is seen promptly.

Lifecycle: construct (pure config) -> :meth:`setup` (open sessions, declare
subscribers, first stats report) -> :meth:`run` until the stop event (SIGINT,
SIGTERM, ``exit_after_s``; a signal while :meth:`setup` still waits for a hub
ends it at once) -> :meth:`shutdown` (final stats on both sessions
and to ``stats_file``, close sessions). What is still queued or "in the water"
at shutdown is lost, as it would be if the modem were switched off; the final
stats say how much (``queued``).

Forgeries before airtime: with ``key_file`` (``corobot link --key``) every
payload must pass :class:`shared.secure_port.LinkFilter` before it is queued:
what no receiver would accept (another key, unkeyed, another run) is dropped
and counted (``filtered`` in the stats) instead of taking a queue's place and
airtime. The relay learns the run from the handshake it carries and, on the
topside network, from the station's run query (a background thread asks every
5 s until it knows). Without a key it carries everything, as before.

Restarts: with ``data_dir`` the relay keeps its mission time there
(``clock.json``, :class:`shared.clock.ResumableClock`) and its counters
(``counters.json``, saved with every stats report and at shutdown); a restart
resumes both, so blackout windows and ``exit_after_s`` count from the mission's
start and the stats (and ``stats_file``) cover the whole mission.

Blackouts on demand (rehearsals): with ``blackout_on_signal_s`` a SIGUSR1 asks for a blackout of both
directions from the moment the loop next runs (the handler only sets an event; the core belongs to the
loop thread), logged with its window in mission seconds. A local signal: nothing on either network can
ask for it. The fault matrix uses it to black the link out when the vehicle reaches a given step,
whatever the machine's load did to the processes' start-up and the vehicle's pace.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

from corobot.link.counters import link_counters, link_record
from corobot.link.relay_config import RelayConfig
from corobot.link.relay_core import Delivery, Expiry, Rejected, RelayCore, StatsReport
from corobot.link.shell import LinkShell, run_until_stopped
from corobot.link.simulator import SIDES, TOPSIDE, VEHICLE
from corobot.shared import topics
from corobot.shared.clock import Clock, ResumableClock, ScaledClock, load_json_state
from corobot.shared.inbox import BoundedInbox
from corobot.shared.lifecycle import on_signals
from corobot.shared.ratelog import RateLimitedLog
from corobot.shared.zenoh_config import open_session

log = logging.getLogger("corobot.link")


class LinkRelay(LinkShell):
    """Both Zenoh sessions, the inbox queue and the loop that owns the core. See the module docstring."""

    def __init__(self, config: RelayConfig, clock: Clock | None = None, *, poll_s: float = 0.1) -> None:
        config.validate()
        self.config = config
        self._counters_path: Path | None = None
        base_stats, mission_start_s = None, None
        if config.data_dir:
            data = Path(config.data_dir)
            self._counters_path = data / "counters.json"
            if clock is None:
                clock = ResumableClock(data / "clock.json", config.time_scale)
            saved = link_counters(load_json_state(self._counters_path))
            if saved is not None:
                if saved["mission"] == config.mission_id and saved["side"] is None:
                    base_stats, mission_start_s = saved["stats"], saved["mission_start_s"]
                else:
                    log.warning(
                        "%s is mission %r's, not %r: counters start at 0",
                        self._counters_path,
                        saved["mission"],
                        config.mission_id,
                    )
        self.clock = clock if clock is not None else ScaledClock(config.time_scale)
        self.scale = float(getattr(self.clock, "scale", config.time_scale))
        self.poll_s = poll_s
        self.start_s = self.clock.now()
        if not (isinstance(mission_start_s, (int, float)) and math.isfinite(mission_start_s)):
            mission_start_s = None
        self.core = RelayCore(
            config.up,
            config.down,
            config.queues,
            mission_id=config.mission_id,
            seed=config.seed,
            start_s=self.start_s,
            stats_period_s=config.stats_period_s,
            preset_name=config.preset,
            mission_start_s=mission_start_s,
            base_stats=base_stats,
        )
        if base_stats is not None:
            log.info(
                "resumed at %.1f s of mission time (mission started at %.1f s): counters from %s",
                self.start_s,
                self.core.mission_start_s,
                self._counters_path,
            )
        # Bounded: a flood of garbage on a subscribed key is tail-dropped here, not queued without limit.
        self._inbox = BoundedInbox()
        self._sessions: dict[str, Any] = {}
        self._subscribers: list[Any] = []
        self._publishers: dict[tuple[str, str], Any] = {}
        self._ratelog = RateLimitedLog(log)
        self._wall_start = time.monotonic()
        self.callback_errors = 0
        self.publish_errors = 0
        self.final_stats: dict[str, Any] | None = None
        self.filter = None
        self._blackout_asked = threading.Event()  # SIGUSR1 with blackout_on_signal_s: set by the handler
        self._usr1_watch = contextlib.ExitStack()  # the SIGUSR1 watch, while set up (shared.lifecycle.on_signals)
        if config.key_file:
            from corobot.shared.keyfile import load_key_file
            from corobot.shared.secure_port import LinkFilter

            self.filter = LinkFilter(load_key_file(config.key_file))

    # -- lifecycle ------------------------------------------------------------

    def setup(self, stop: threading.Event | None = None) -> None:
        """Open both Zenoh sessions and subscribe to each side's ``out`` keys.

        Waits for each hub at most ``connect_timeout_s`` (FaultError naming the endpoint), looking at
        ``stop`` every 0.1 s (:class:`shared.lifecycle.Stopped` once it is set).
        """
        c = self.config
        m = c.mission_id
        if c.blackout_on_signal_s is not None and threading.current_thread() is threading.main_thread():
            self._usr1_watch.enter_context(on_signals((signal.SIGUSR1,), self._blackout_asked.set))
            log.info("a SIGUSR1 blacks out both directions for %g s of mission time", c.blackout_on_signal_s)
        for side, listen, connect, key in (
            (VEHICLE, c.vehicle_listen, c.vehicle_connect, topics.vehicle_out_all(m)),
            (TOPSIDE, c.topside_listen, c.topside_connect, topics.topside_out_all(m)),
        ):
            session = open_session(
                listen, connect, stop=stop, connect_timeout_s=c.connect_timeout_s, network=side, flags=f"--{side}-"
            )
            self._sessions[side] = session
            self._subscribers.append(session.declare_subscriber(key, self._callback(side)))
            log.info(
                "%s network: listen %s, connect %s, relaying %s", side, list(listen) or "-", list(connect) or "-", key
            )
        if self.filter is not None:
            from corobot.shared.secure_port import teach_filter

            threading.Thread(
                target=teach_filter,
                args=(lambda: self._sessions.get(TOPSIDE), c.mission_id, self.filter),
                name="run-query",
                daemon=True,
            ).start()
            log.info("holding the mission key: forged, unkeyed and other-run payloads are dropped before airtime")
        up, down = c.up, c.down
        log.info(
            "link %s: up %g bps %d x %d B, down %g bps %d x %d B, one-way %.3g/%.3g s, %s duplex, time scale %g",
            c.preset,
            up.bitrate_bps,
            up.frames_per_transmission,
            up.frame_bytes,
            down.bitrate_bps,
            down.frames_per_transmission,
            down.frame_bytes,
            up.one_way_latency_s,
            down.one_way_latency_s,
            "half" if up.half_duplex else "full",
            self.scale,
        )

    def shutdown(self) -> dict[str, Any]:
        """Publish and write the final stats, close the sessions; return the final stats."""
        report = None
        self._usr1_watch.close()
        try:
            self._drain_and_advance()
            report = self.core.report(self.clock.now(), final=True, extra=self._extra())
            self._publish_stats(report)
            self.final_stats = report.stats
            self._save_counters(report.stats)
        finally:
            close = getattr(self.clock, "close", None)
            if callable(close):
                close()
            for sub in self._subscribers:
                try:
                    sub.undeclare()
                except Exception:  # noqa: BLE001 - closing anyway
                    pass
            self._subscribers.clear()
            self._publishers.clear()
            for session in self._sessions.values():
                try:
                    session.close()
                except Exception:  # noqa: BLE001
                    pass
            self._sessions.clear()
        if report is not None and self.config.stats_file:
            path = Path(self.config.stats_file)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(json.dumps(report.stats, indent=2, allow_nan=False) + "\n")
            os.replace(tmp, path)
            log.info("final stats written to %s", path)
        if report is not None:
            up, down = report.stats["directions"]["up"], report.stats["directions"]["down"]
            log.info(
                "link stopped after %.1f s mission time: up %d/%d messages delivered, down %d/%d, "
                "%d rejected, %d still queued",
                report.stats["elapsed_s"],
                up["delivered"]["messages"],
                up["offered"]["messages"],
                down["delivered"]["messages"],
                down["offered"]["messages"],
                report.stats["malformed_received"],
                up["queued"] + down["queued"],
            )
        return self.final_stats or {}

    def _exit_after_s(self) -> float | None:
        return self.config.exit_after_s

    def _advance_with(self, items: list) -> None:
        if self._blackout_asked.is_set():  # the signal handler only sets the event: the core is this thread's
            self._blackout_asked.clear()
            start = self.clock.now()
            end = start + float(self.config.blackout_on_signal_s or 0.0)
            self.core.add_blackout(start, end)
            log.info("blackout on SIGUSR1: both directions from %.3f to %.3f s of mission time", start, end)
        for t, side, key, payload in items:
            if self.filter is not None and not self.filter.admit(payload):
                self._ratelog(
                    logging.WARNING,
                    f"filtered:{side}",
                    "dropped a payload from the %s network on %s before airtime: no receiver would accept "
                    "it (forged, unkeyed or another run); dropped so far: %s",
                    side,
                    key,
                    self.filter.dropped,
                )
                continue
            result = self.core.offer(side, key, payload, t)
            if isinstance(result, Rejected):
                self._ratelog(
                    logging.WARNING,
                    f"reject:{side}:{result.reason}",
                    "dropped a payload from the %s network on %s (%s): %s",
                    side,
                    result.key,
                    result.reason,
                    result.detail,
                )
            else:
                log.debug("queued %s from %s (%d B) at %.3f", result.kind, side, result.n_bytes, t)
        for out in self.core.advance(self.clock.now()):
            if isinstance(out, Delivery):
                self._put(out.to_side, out.key, out.payload)
                log.debug(
                    "delivered %s to %s (%d B), model time %.3f",
                    out.kind,
                    out.to_side,
                    len(out.payload),
                    out.delivered_at_s,
                )
            elif isinstance(out, Expiry):
                level = logging.DEBUG if out.reason == "overflow" else logging.WARNING
                self._ratelog(
                    level,
                    f"expired:{out.side}:{out.kind}:{out.reason}",
                    "a %s message from the %s side expired undelivered (%s) at %.1f s",
                    out.kind,
                    out.side,
                    out.reason,
                    out.at_s,
                )
            elif isinstance(out, StatsReport):
                report = self.core.report(out.at_s, extra=self._extra())
                self._publish_stats(report)
                self._save_counters(report.stats)

    # -- zenoh ----------------------------------------------------------------

    def _callback(self, side: str):
        clock, inbox = self.clock, self._inbox

        def on_sample(sample: Any) -> None:
            try:
                payload = sample.payload.to_bytes()
                inbox.put((clock.now(), side, str(sample.key_expr), payload), len(payload))
            except Exception:  # noqa: BLE001 - a callback must never raise into Zenoh
                self.callback_errors += 1

        return on_sample

    def _put(self, side: str, key: str, payload: bytes) -> None:
        try:
            pub = self._publishers.get((side, key))
            if pub is None:
                pub = self._sessions[side].declare_publisher(key)
                self._publishers[(side, key)] = pub
            pub.put(payload)
        except Exception as exc:  # noqa: BLE001 - a publish failure must not stop the relay
            self.publish_errors += 1
            self._ratelog(logging.ERROR, f"publish:{side}", "publishing on %s (%s network) failed: %s", key, side, exc)

    def _publish_stats(self, report: StatsReport) -> None:
        for side in SIDES:
            if side in self._sessions:
                self._put(side, report.key, report.payload)

    def _counters_record(self, stats: dict[str, Any]) -> dict[str, Any]:
        return link_record("link", self.config.mission_id, stats, mission_start_s=self.core.mission_start_s)

    def _extra(self) -> dict[str, Any]:
        return {
            "time_scale": self.scale,
            "wall_elapsed_s": time.monotonic() - self._wall_start,
            "callback_errors": self.callback_errors,
            "publish_errors": self.publish_errors,
            "inbox_dropped": self._inbox.dropped,
            "filtered": dict(self.filter.dropped) if self.filter is not None else {},
        }


def main(
    config: RelayConfig, clock: Clock | None = None, stop: threading.Event | None = None, relay_out: list | None = None
) -> int:
    """Run the link relay until SIGINT/SIGTERM, ``stop`` or ``exit_after_s``; exit status 0.

    ``relay_out``: if given, the :class:`LinkRelay` is appended to it (tests read its stats).
    """
    return run_until_stopped(LinkRelay(config, clock), stop, relay_out)
