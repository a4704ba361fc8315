"""The topside operator station process: the Zenoh shell around :class:`~topside.core.StationCore`.

Theory of operation
-------------------
:class:`TopsideStation` is the thin Zenoh shell (``setup`` / ``step`` /
``shutdown``): Zenoh callbacks only enqueue ``(key, bytes)``; the loop thread
drains the queue into the core, so the core is single-threaded. Each step
waits for input at most until the core's next deadline (converted to wall
seconds with the clock's scale). :func:`main` runs it until SIGINT/SIGTERM or
``exit_after_s``; shutdown first drains what already arrived, so an Ack or
request heard just before the signal is kept.

Authentication (the one secure edge, ``shared/secure_port.py``): with the
mission key (``--key``; the default, ``--insecure`` turns it off and says so
in the log) every message the station publishes is sealed as the topside
station and bound to this station's run id (``<data>/run.json``, made at its
first start, kept across restarts), and every payload that arrives must carry
a valid tag from the vehicle for this run with a counter not seen before. The
check is on the loop thread, before the core sees the bytes: a forged,
replayed, unkeyed or earlier-run label request never reaches the store or the
operator's page. Refusals are counted per reason (:attr:`TopsideStation.refusals`),
logged at most once a minute per reason and summed up at shutdown. The
station also answers ``corobot command``'s run query (``topics.topside_run``).

What the station does with each message -- storing, asking the operator,
resending labels, scripted commands, restart -- is the core's
(:mod:`topside.core`); its settings are :class:`~topside.config.StationConfig`.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import queue
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from corobot.shared import auth, topics
from corobot.shared.clock import Clock, ResumableClock
from corobot.shared.codec import encode
from corobot.shared.counters_file import CountersFile
from corobot.shared.errors import ConfigError
from corobot.shared.inbox import BoundedInbox
from corobot.shared.keyfile import INSECURE_WARNING, describe, mission_key
from corobot.shared.lifecycle import stop_on_signals
from corobot.shared.logs import file_handler
from corobot.shared.messages import Message
from corobot.shared.secure_port import Edge, RunState, SecurePort
from corobot.topside.config import StationConfig
from corobot.topside.core import StationCore
from corobot.topside.operators import Operator, build_operator
from corobot.topside.store import Store

if TYPE_CHECKING:  # annotations only: shared.zenoh_config imports zenoh when a session opens
    import zenoh

__all__ = ["TopsideStation", "main", "open_session"]

log = logging.getLogger("topside")

COUNTERS_PERIOD_S = 10.0  # mission seconds between two saves of counters.json


def open_session(listen=(), connect=(), *, stop: threading.Event | None = None, connect_timeout_s: float = 30.0):
    """A Zenoh session (shared.zenoh_config.open_session): FaultError naming the endpoint if it cannot open,
    shared.lifecycle.Stopped if ``stop`` is set while it still waits for the hub."""
    from corobot.shared import zenoh_config

    return zenoh_config.open_session(listen, connect, stop=stop, connect_timeout_s=connect_timeout_s, network="topside")


class TopsideStation:
    """Zenoh peer session around a :class:`~topside.core.StationCore`. Lifecycle: ``setup()``, ``step()``...,
    ``shutdown()``."""

    def __init__(self, config: StationConfig, clock: Clock | None = None, operator: Operator | None = None) -> None:
        self.config = config
        # One mission time across restarts: resume the clock saved in the data folder.
        self.clock = clock or ResumableClock(Path(config.data_dir) / "clock.json", config.time_scale)
        self.operator = operator
        self.operator_trust: Any = None  # an operator showing the link's trust state (the web console), from setup
        self.core: StationCore | None = None
        # Bounded: a flood of garbage on topside/in/* is tail-dropped (counted) instead of queued without limit.
        self._inbox = BoundedInbox()
        self._inbox_dropped_warned_s = -float("inf")
        self._session: zenoh.Session | None = None  # opened by setup()
        self._stats_subscriber: zenoh.Subscriber | None = None
        self.key = mission_key(config.key_file, config.insecure)  # secure by default: ConfigError without one
        data = Path(config.data_dir)
        join = None
        if config.join_run:
            try:
                join = RunState.load(config.join_run)
            except ValueError as exc:
                raise ConfigError("--join-run", str(exc)) from None
            if join.run is None:
                raise ConfigError("--join-run", f"{config.join_run} holds no run id (a vehicle's run.json?)")
        # the run id (made at the first start, kept after) and the replay memory: shared/secure_port.py
        self.edge = Edge(
            self.key, "station", run_path=data / "run.json", replay_path=data / "replay.json", join_run=join
        )
        if self.edge.problem():
            log.warning("%s", self.edge.problem())
        self.port: SecurePort | None = None
        self.callback_errors = 0
        # counters.json (shared/counters_file.py): saved every COUNTERS_PERIOD_S of mission time and at shutdown
        self.counters_file = CountersFile(
            data, "topside", config.mission, clock=self.clock.now, period_s=COUNTERS_PERIOD_S
        )
        from corobot.shared.record import NullRecorder

        self.recorder = NullRecorder()  # main() sets a MissionRecorder unless --no-record

    def setup(self, stop: threading.Event | None = None) -> None:
        operator = self.operator or build_operator(self.config.operator_spec())
        self._session = open_session(
            self.config.listen, self.config.connect, stop=stop, connect_timeout_s=self.config.connect_timeout_s
        )
        self.port = SecurePort(
            self._session,
            self.edge,
            [topics.topside_in_all(self.config.mission)],
            inbox=self._inbox,
            queryable=topics.topside_run(self.config.mission),
        )
        self.core = StationCore(self.config, Store(self.config.data_dir), operator, self._publish, now=self.clock.now())
        self.operator_trust = operator if hasattr(operator, "link_trust") else None
        if hasattr(operator, "link_up_bps"):  # the console says what "more detail" costs at the relay's bit rate
            self._stats_subscriber = self._session.declare_subscriber(
                topics.link_stats(self.config.mission), lambda sample: self._on_stats(operator, sample)
            )
        log.info(
            "topside station up: mission %s, operator %s, data in %s, listen %s, connect %s",
            self.config.mission,
            operator.name,
            self.config.data_dir,
            list(self.config.listen) or "-",
            list(self.config.connect) or "-",
        )
        if self.key is None:
            log.warning(INSECURE_WARNING)
        else:
            log.info(
                "messages to and from the vehicle authenticated with the mission key in %s (%s); %s",
                self.config.key_file,
                describe(self.key),
                self.edge.status(),
            )

    @property
    def refusals(self) -> auth.Refusals:
        return self.edge.refusals

    def _on_stats(self, operator: Any, sample: Any) -> None:
        """The relay's link stats (local JSON, never shaped): only its preset and uplink bit rate are used."""
        try:
            stats = json.loads(sample.payload.to_bytes())
            bps = stats["directions"]["up"]["bitrate_bps"]
            preset = stats.get("preset")
            if isinstance(bps, bool) or not isinstance(bps, (int, float)) or not 0 < bps < 1e9:
                raise ValueError(f"bitrate_bps {bps!r}")
            operator.link_up_bps = float(bps)
            operator.link_preset = str(preset)[:64] if preset is not None else None
        except Exception:  # noqa: BLE001 - whatever arrives, never out of a Zenoh callback
            self.callback_errors += 1

    def _deliver(self, key: str, payload: bytes) -> None:
        assert self.core is not None
        data = self.edge.open(key, payload)
        if data is not None:
            self.recorder.received_bytes(data, sealed=payload)  # the mission record (shared/record.py)
            self.core.handle(key, data, self.clock.now())

    def _publish(self, msg: Message) -> None:
        key = topics.topside_out_for(msg)
        try:
            assert self.port is not None
            self.port.publish(key, encode(msg))
            self.recorder.sent(msg)
        except Exception as exc:  # noqa: BLE001 - a send failure must not lose the loop; resends cover it
            log.warning("publish on %s failed: %s", key, exc)

    def step(self, max_wait_s: float = 0.05) -> None:
        """Drain received payloads into the core, tick it; wait at most ``max_wait_s`` wall seconds for input."""
        assert self.core is not None, "call setup() first"
        now = self.clock.now()
        wait_wall = max(0.0, min(max_wait_s, (self.core.next_deadline() - now) / self.clock_scale))
        try:
            item = self._inbox.get(timeout=wait_wall) if wait_wall > 0 else self._inbox.get_nowait()
        except queue.Empty:
            item = None
        while item is not None:
            self._deliver(item[0], item[1])
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                item = None
        if self.port is not None:
            self.port.receive()  # answers corobot command's run queries (the inbox is already drained)
        self.core.step(self.clock.now())
        if self.operator_trust is not None:  # the console's link panel: run, handshake, refusals (Edge.trust)
            self.operator_trust.link_trust = self.edge.trust()
        self.counters_file.maybe_save(self.counters_now)
        if self._inbox.dropped and time.monotonic() - self._inbox_dropped_warned_s >= 60.0:
            self._inbox_dropped_warned_s = time.monotonic()
            log.warning(
                "inbox full (%d payloads): dropped %d received payloads so far (a flood on topside/in/*?)",
                self._inbox.max_items,
                self._inbox.dropped,
            )

    def counters_now(self) -> tuple[dict, dict, dict]:
        """What the station's counters file holds: (counters, refused, dropped), docs/processes.md."""
        assert self.core is not None
        c = dataclasses.asdict(self.core.counters)
        return (
            c,
            {"link": dict(self.refusals.counts)},
            {"malformed": c["malformed"], "inbox": self._inbox.dropped, "callback_errors": self.callback_errors},
        )

    @property
    def clock_scale(self) -> float:
        return float(getattr(self.clock, "scale", 1.0))

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.step()
            if self.config.exit_after_s is not None and self.clock.now() >= self.config.exit_after_s:
                log.info("exit-after %.1f s of mission time reached", self.config.exit_after_s)
                break

    def shutdown(self) -> None:
        # Drain what already arrived, so an Ack or request heard just before the signal is kept.
        if self.core is not None:
            while True:
                try:
                    key, payload = self._inbox.get_nowait()
                except queue.Empty:
                    break
                self._deliver(key, payload)
        if self.port is not None:
            self.port.close()
            self.port = None
        if self._stats_subscriber is not None:
            try:
                self._stats_subscriber.undeclare()
            except Exception:  # noqa: BLE001
                pass
            self._stats_subscriber = None
        if self.core is not None:
            log.info(
                "topside station stopping: %s; refused (authentication): %s; inbox_dropped=%d",
                self.core.status_line(self.clock.now()),
                self.refusals.summary(),
                self._inbox.dropped,
            )
            self.counters_file.save(*self.counters_now())
            self.core.close()
        if self._session is not None:
            try:
                self._session.close()
            except Exception:  # noqa: BLE001
                pass
            self._session = None
        if isinstance(self.clock, ResumableClock):
            self.clock.close()


def main(
    config: StationConfig,
    clock: Clock | None = None,
    stop: threading.Event | None = None,
    operator: Operator | None = None,
    record: bool = False,
) -> int:
    """Run the station until SIGINT/SIGTERM, ``stop`` or ``exit_after_s``. Logs also go to ``<data>/topside.log``;
    with ``record`` the mission is recorded to ``<data>/mission[-N].mcap`` (shared/record.py)."""
    operator = operator or build_operator(config.operator_spec())  # bad --world fails before any file is made
    mission_key(config.key_file, config.insecure)  # so does a missing or bad mission key
    Path(config.data_dir).mkdir(parents=True, exist_ok=True)
    handler = file_handler(Path(config.data_dir) / "topside.log")  # the shared format (shared/logs.py)
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        with stop_on_signals(stop) as stop:
            station = TopsideStation(config, clock, operator)
            from corobot.shared.record import start_recording

            with start_recording(record, config.data_dir, "topside", config.mission) as station.recorder:
                try:
                    station.setup(stop)
                    station.run(stop)
                finally:
                    station.shutdown()
    finally:
        log.info("topside station stopped")
        root.removeHandler(handler)
        handler.close()
    return 0
