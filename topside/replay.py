"""Play a mission's record back, at any speed, to Foxglove and/or a topside network (``corobot replay``).

It reads every mission record (``mission.mcap``, ``mission-2.mcap``, ... written by
``corobot vehicle`` and ``corobot topside``; shared/record.py) in the folder, or in its
``vehicle/`` and ``topside/`` subfolders (a rehearsal's mission folder), merges them by
log time and plays them at ``--speed`` times the recorded pace:

* to Foxglove (``--foxglove-port``, the default sink, port 8765): a Foxglove WebSocket
  server (foxglove-sdk) carrying every recorded channel with its schema -- poses, plans,
  camera images and thumbnails, labels, decisions, link statistics, logs. Open Foxglove,
  "Open connection", ``ws://127.0.0.1:8765``. Both names of the protocol are served: the
  SDK's ``foxglove.sdk.v1`` (current Foxglove, Lichtblick 1.22 and later) and the older
  ``foxglove.websocket.v1`` (older Foxglove and Lichtblick, the foxglove-websocket Python
  client), translated at the handshake by :mod:`topside.foxglove_front`. Playback starts when the first client
  subscribes, and the server stays up after the last message until Ctrl-C, so the
  timeline can still be scrubbed;
* to a topside network (``--connect ENDPOINT``): the vehicle -> topside messages the
  station received, re-published byte for byte (still sealed with the mission key) on
  the mission's ``topside/in`` keys, where ``corobot topside --operator web --mission M
  --key K --join-run <mission>/topside/run.json`` started with a NEW ``--data`` folder
  shows them on its console (it joins the recorded run: a station of another run refuses
  them, shared/secure_port.py). (A station that already saw them refuses them as
  replays: that is its replay guard working.)

Theory of operation: :class:`ReplaySchedule` is the pure core -- the recorded messages in
log-time order and, for a wall time elapsed since the start, which are due; the shell
sleeps until the next is due (the stop event honoured at once) and hands each to its sinks.
"""

from __future__ import annotations

import argparse
import logging
import re
import threading
from pathlib import Path
from typing import TYPE_CHECKING

from corobot.shared.cli_support import add_mission_argument, positive_float
from corobot.shared.errors import ConfigError, FaultError

if TYPE_CHECKING:  # for annotations only: the CLI imports neither SDK until it serves
    import foxglove
    import zenoh

log = logging.getLogger("corobot.replay")

DEFAULT_FOXGLOVE_PORT = 8765
BACKLOG_MESSAGES = 65536  # per client; a 300-step rehearsal records about 10^4 messages
_SEALED = re.compile(r"^/topside/in/(?P<kind>[a-z_]+)/sealed$")


def mission_records(folder) -> list[Path]:
    """The record files of a mission folder (or of one side's data folder), vehicle first, each in run order."""
    from corobot.shared.record import record_files

    folder = Path(folder)
    files = record_files(folder)
    for side in ("vehicle", "topside"):
        files += record_files(folder / side)
    return files


class ReplaySchedule:
    """Recorded messages in log-time order, released ``speed`` times faster than they were recorded.

    ``due(elapsed_s)``: the messages whose recorded offset from the first, divided by ``speed``,
    is at most ``elapsed_s`` wall seconds and that were not yet released; ``next_in_s(elapsed_s)``:
    wall seconds until the next is due (None when all are released).
    """

    def __init__(self, messages, speed: float = 1.0) -> None:
        if not speed > 0:
            raise ValueError("speed must be > 0")
        self.messages = sorted(messages, key=lambda m: m.log_time_ns)  # stable: file order on ties
        self.speed = speed
        self._t0 = self.messages[0].log_time_ns if self.messages else 0
        self._next = 0

    def offset_s(self, i: int) -> float:
        return (self.messages[i].log_time_ns - self._t0) / 1e9 / self.speed

    @property
    def done(self) -> bool:
        return self._next >= len(self.messages)

    def due(self, elapsed_s: float) -> list:
        start = self._next
        while self._next < len(self.messages) and self.offset_s(self._next) <= elapsed_s:
            self._next += 1
        return self.messages[start : self._next]

    def next_in_s(self, elapsed_s: float) -> float | None:
        return None if self.done else max(0.0, self.offset_s(self._next) - elapsed_s)


class FoxgloveSink:
    """A Foxglove WebSocket server carrying every recorded channel (sealed payloads excepted)."""

    def __init__(self, messages, host: str, port: int) -> None:
        import foxglove
        from foxglove.websocket import ServerListener

        self.subscribed = threading.Event()
        self.last_subscribe_s = 0.0
        sink = self

        class Listener(ServerListener):
            def on_subscribe(self, client, channel) -> None:
                import time

                sink.last_subscribe_s = time.monotonic()
                sink.subscribed.set()

        self._context = foxglove.Context()
        self._channels: dict[str, foxglove.Channel | None] = {}  # None: a channel the SDK refused
        for m in messages:  # every channel up front, so the first client's advertisement lists them all
            if m.topic in self._channels or _SEALED.match(m.topic):
                continue
            try:
                schema = foxglove.Schema(name=m.schema_name, encoding=m.schema_encoding, data=m.schema_data)
                self._channels[m.topic] = foxglove.Channel(
                    m.topic,
                    schema=schema,
                    message_encoding=m.message_encoding,
                    context=self._context,
                    metadata=m.metadata or None,
                )
            except Exception as exc:  # noqa: BLE001 - a channel the SDK refuses is left out, not fatal
                self._channels[m.topic] = None
                log.warning("channel %s left out: %s", m.topic, exc)
        try:
            # a backlog for a whole fast replay: the server drops the oldest messages of a client past it
            # the SDK's server on loopback behind a front on the user's port that also takes clients of the
            # protocol's old name, foxglove.websocket.v1 (topside/foxglove_front.py)
            self.server = foxglove.start_server(
                name="corobot replay",
                host="127.0.0.1",
                port=0,
                context=self._context,
                server_listener=Listener(),
                message_backlog_size=BACKLOG_MESSAGES,
            )
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
            raise FaultError(f"cannot serve Foxglove on {host}:{port} (--foxglove-port): {exc}") from None
        from corobot.topside.foxglove_front import SubprotocolFront

        try:
            self._front = SubprotocolFront(host, port, self.server.port)
        except OSError as exc:
            self.server.stop()
            raise FaultError(
                f"cannot serve Foxglove on {host}:{port} (--foxglove-port): {exc.strerror or exc}"
            ) from None
        self.port = self._front.port

    def wait_for_client(self, stop: threading.Event, settle_s: float = 0.5) -> None:
        """Until a client has subscribed and ``settle_s`` passed since its last subscription (a client
        subscribes channel by channel: starting at the first would lose the others' first messages)."""
        import time

        while not stop.is_set():
            if self.subscribed.is_set() and time.monotonic() - self.last_subscribe_s >= settle_s:
                return
            stop.wait(0.05)

    def send(self, m) -> None:
        channel = self._channels.get(m.topic)
        if channel is not None:
            channel.log(m.data, log_time=m.log_time_ns)

    def close(self) -> None:
        self._front.close()
        self.server.stop()


class ZenohSink:
    """Re-publishes the sealed vehicle -> topside payloads the station received, on its topside network."""

    def __init__(
        self, messages, endpoint: str, mission: str | None, stop: threading.Event, connect_timeout_s: float
    ) -> None:
        from corobot.shared import topics
        from corobot.shared.zenoh_config import open_session

        self.endpoint = endpoint
        keys: dict[str, str] = {}  # kind -> the key expression it is re-published on
        for m in messages:
            match = _SEALED.match(m.topic)
            if match and match.group("kind") not in keys:
                try:
                    keys[match.group("kind")] = topics.topside_in(
                        mission or m.metadata.get("mission_id"), match.group("kind")
                    )
                except ValueError as exc:  # no or a bad mission id recorded, an unknown kind
                    raise ConfigError("MISSION_FOLDER", f"{m.topic}: {exc} (give --mission)") from None
        if not keys:
            raise ConfigError(
                "--connect",
                "the record holds no payload the topside received (no topside record "
                "with /topside/in/*/sealed channels): nothing to re-publish",
            )
        self.session = open_session(
            connect=[endpoint], stop=stop, connect_timeout_s=connect_timeout_s, network="topside"
        )
        self._publishers: dict[str, zenoh.Publisher] = {
            kind: self.session.declare_publisher(key) for kind, key in keys.items()
        }
        self.published = 0

    def wait_for_station(self, stop: threading.Event, timeout_s: float) -> None:
        """Until a subscriber (the station) matches our keys: what is published before would reach nobody."""
        import time

        deadline = time.monotonic() + timeout_s
        # zenoh 1.10's stub types matching_status as bool; at run time it is a MatchingStatus (its .matching a bool)
        while not any(p.matching_status.matching for p in self._publishers.values()):  # type: ignore[attr-defined]
            if stop.is_set():
                return
            if time.monotonic() > deadline:
                raise FaultError(
                    f"no topside station subscribed on {self.endpoint} (--connect) within "
                    f"{timeout_s:g} s (is 'corobot topside' running with this --mission?)"
                )
            stop.wait(0.05)

    def send(self, m) -> None:
        match = _SEALED.match(m.topic)
        if match is not None:
            self._publishers[match.group("kind")].put(m.data)
            self.published += 1

    def close(self) -> None:
        for p in self._publishers.values():
            try:
                p.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self.session.close()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "folder",
        metavar="MISSION_FOLDER",
        help="a rehearsal's mission folder (its vehicle/ and topside/ records) or one side's --data "
        "folder, holding mission.mcap (and mission-2.mcap, ... after restarts)",
    )
    p.add_argument(
        "--speed",
        type=positive_float,
        default=1.0,
        metavar="X",
        help="play X times faster than recorded (0.5 for half speed)",
    )
    p.add_argument(
        "--foxglove-port",
        type=int,
        metavar="N",
        help=f"serve the record to Foxglove as a WebSocket server on port N (0 picks a free one); "
        f"the default sink, port {DEFAULT_FOXGLOVE_PORT}, unless only --connect is given",
    )
    p.add_argument(
        "--foxglove-host",
        default="127.0.0.1",
        metavar="HOST",
        help="address the Foxglove server listens on (0.0.0.0 for every interface)",
    )
    p.add_argument(
        "--connect",
        metavar="ENDPOINT",
        help="also re-publish the vehicle -> topside messages the station received, still sealed, on "
        "this topside network (e.g. tcp/127.0.0.1:7448, where 'corobot topside --listen' runs with "
        "the mission's --key, a new --data folder and --join-run MISSION/topside/run.json: the "
        "recorded run, since a station of another run refuses them)",
    )
    add_mission_argument(p, shown_default="the one recorded", what="publish under this mission id")
    p.add_argument(
        "--start-now",
        action="store_true",
        help="with Foxglove, start playing at once instead of waiting for the first client",
    )
    p.add_argument(
        "--exit-when-done",
        action="store_true",
        help="with Foxglove, stop the server after the last message instead of serving until Ctrl-C",
    )
    from corobot.shared.logs import add_log_level_argument
    from corobot.shared.zenoh_config import add_connect_timeout_argument

    add_connect_timeout_argument(p)
    add_log_level_argument(p)


def load_mission(folder: Path):
    """(record files, their messages): ConfigError (one line) for a folder without a usable record."""
    from corobot.shared.record import read_record

    if not folder.is_dir():
        raise ConfigError("MISSION_FOLDER", f"{folder} is not a folder")
    files = mission_records(folder)
    if not files:
        raise ConfigError("MISSION_FOLDER", f"no mission record (mission.mcap) in {folder} or its vehicle/, topside/")
    messages = []
    for path in files:
        try:
            part, truncated = read_record(path)
        except OSError as exc:
            raise ConfigError("MISSION_FOLDER", f"cannot read {path}: {exc.strerror or exc}") from None
        if truncated and part:
            print(f"{path}: cut short (its process did not close it); replaying it up to its last chunk")
        messages += part
    if not messages:
        raise ConfigError("MISSION_FOLDER", f"no message in {', '.join(map(str, files))} (empty, or not MCAP)")
    return files, messages


def run(args: argparse.Namespace) -> int:
    from corobot.shared.lifecycle import stop_on_signals
    from corobot.shared.logs import setup_logging

    setup_logging(args.log_level)
    logging.getLogger("foxglove").setLevel(max(logging.WARNING, logging.getLogger().level))  # not every client
    if args.foxglove_port is not None and not 0 <= args.foxglove_port <= 65535:
        raise ConfigError("--foxglove-port", f"{args.foxglove_port} is not a TCP port (0..65535)")
    if args.mission is not None:
        from corobot.shared.messages import check_mission_id

        try:
            check_mission_id(args.mission)
        except ValueError as exc:
            raise ConfigError("--mission", str(exc)) from None
    folder = Path(args.folder)
    files, messages = load_mission(folder)
    from corobot.shared.zenoh_config import CONNECT_TIMEOUT_S

    connect_timeout_s = args.connect_timeout_s or CONNECT_TIMEOUT_S
    schedule = ReplaySchedule(messages, args.speed)
    span_s = schedule.offset_s(len(messages) - 1)
    port = args.foxglove_port if args.foxglove_port is not None else (None if args.connect else DEFAULT_FOXGLOVE_PORT)
    with stop_on_signals() as stop:
        sinks: list[ZenohSink | FoxgloveSink] = []
        try:
            to_topside = (
                ZenohSink(messages, args.connect, args.mission, stop, connect_timeout_s) if args.connect else None
            )
            if to_topside is not None:
                sinks.append(to_topside)
            fox = FoxgloveSink(messages, args.foxglove_host, port) if port is not None else None
            if fox is not None:
                sinks.append(fox)
            print(
                f"replaying {len(messages)} messages from {len(files)} record(s) in {folder}, "
                f"{span_s:.1f} s at x{args.speed:g}",
                flush=True,
            )
            if fox is not None:
                print(
                    f"foxglove: ws://{args.foxglove_host}:{fox.port} (Foxglove: Open connection -> Foxglove WebSocket)",
                    flush=True,
                )
                if not args.start_now:
                    print("waiting for a Foxglove client to subscribe (Ctrl-C to stop)", flush=True)
                    fox.wait_for_client(stop)
            if to_topside is not None:
                print(f"waiting for a topside station on {args.connect} (Ctrl-C to stop)", flush=True)
                to_topside.wait_for_station(stop, connect_timeout_s)
            play(schedule, sinks, stop)
            if not stop.is_set():
                print(
                    "replay done"
                    + (
                        f": {to_topside.published} sealed messages published on {args.connect}"
                        if to_topside is not None
                        else ""
                    ),
                    flush=True,
                )
                if fox is not None and not args.exit_when_done:
                    print("serving the record to Foxglove until Ctrl-C", flush=True)
                    stop.wait()
        finally:
            for sink in sinks:
                sink.close()
    return 0


def play(schedule: ReplaySchedule, sinks, stop: threading.Event) -> None:
    """Hand each message to every sink when it is due (wall clock); returns when done or stopped."""
    import time

    start = time.monotonic()
    while not stop.is_set():
        elapsed = time.monotonic() - start
        for m in schedule.due(elapsed):
            for sink in sinks:
                try:
                    sink.send(m)
                except Exception as exc:  # noqa: BLE001 - one message a sink refuses must not end the replay
                    log.warning("%s could not take a message on %s: %s", type(sink).__name__, m.topic, exc)
        wait = schedule.next_in_s(time.monotonic() - start)
        if wait is None:
            return
        stop.wait(min(wait, 0.5))
