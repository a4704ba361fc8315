"""The fault matrix: a rehearsal's four processes under kill -9, blackouts, garbage, forgeries and replays.

Theory of operation
-------------------
:func:`run_row` builds a rehearsal exactly as ``corobot rehearse`` does -- the
same world file, keys and four command lines (:func:`sim.rehearsal.rehearse.commands`,
:func:`sim.rehearsal.rehearse.add_security`, written to ``commands.txt``) -- and starts
the four processes itself, so that it can, at a given mission step (read from
the vehicle network like rehearse's :class:`~sim.rehearsal.rehearse.Monitor`, which
trusts only what the vehicle sealed):

* **kill** -- ``kill -9`` one or more processes (by the pid it started) and
  restart each with its own command line and data folder (the console output
  is appended to ``<name>.out``);
* **blackout** -- a SIGUSR1 to the relay (``corobot link --blackout-on-signal S``)
  when the vehicle reaches the row's step, so the blackout falls where the
  row says however slowly the processes started or the vehicle steps on a
  loaded machine (a window fixed on the relay's command line assumed a
  start-up time); its window is the one the relay logged (mission seconds of
  its clock), and the steps it actually spanned are measured from the relay's
  ``link/stats`` reports;
* **flood** -- seeded garbage (random bytes, envelope-shaped bytes, plain codec
  messages of the wrong type) at a bounded rate on every key the processes of
  one network subscribe to, from a Zenoh session on 127.0.0.1;
* **forge** -- labels, operator commands (abort, pause) and label requests
  sealed with a wrong key, and the same unkeyed (plain codec bytes), published
  on the receiver's own network (so each reaches it exactly once: the count
  refused must equal the count injected);
* **replay** -- genuine sealed labels and commands captured off the topside
  network (``topside/out/*``) by a subscriber and re-published later on the
  vehicle network; only bytes also seen delivered on ``vehicle/in/*`` are
  replayed, so the vehicle is known to have accepted them once already. The
  genuine commands come from ``corobot command``'s own code
  (:func:`topside.command_cli.send_and_wait`, ``set-selector`` to the
  mission's own selector: harmless);
* **rerun** -- genuine sealed labels and commands (and label requests) of an
  *earlier run* of the same mission id under the same key: sealed by a
  station and a vehicle that ran their own handshake (shared/secure_port.py),
  as a recording of the previous run would be; published on each receiver's
  network. The run id they are bound to is not this run's: all refused;
* **mavlink** -- seeded garbage UDP datagrams at the vehicle's MAVLink port;
  **mavlink forged** -- issue 17's attack on MAVLink 2 signing: one HEARTBEAT
  per link id 0..255 as the autopilot, signed with a random key, stamped
  2**48-2 (with pymavlink's own check the vehicle went to HOLD for good).

A row ends when the vehicle exits (``--exit-when-done``) or at the timeout;
the other processes are then stopped with SIGINT, as rehearse does, and the
row is computed from what the processes left on disk (see :func:`measure`).

Definitions (what the matrix asserts)
-------------------------------------
* *mission complete*: the vehicle logged ``mission complete after N steps``
  with N == ``steps`` and its observations end at image id ``steps - 1``.
* *labels sent*: distinct image ids in the station's ``labels.jsonl``.
* *labels applied*: records in the vehicle's ``labels.jsonl``.
* *applied twice*: records in the vehicle's ``labels.jsonl`` beyond the first
  for their image id.
* *lost*: station labels whose image id the vehicle never applied, except
  those *in flight at the end*: decided (the station's ``logged_utc``) less
  than ``grace_s`` mission seconds before the vehicle completed its last step
  (the vehicle log's wall time of ``mission done``). ``grace_s`` = two step
  periods plus the preset's idle request-to-label round trip
  (:func:`sim.study.link_channel.nominal_period_steps`): a label decided earlier
  than that had time to cross an idle link and reach a mission step. A label
  stuck waiting for a resend (its first copy lost while a process was down)
  counts as lost.
* *injected / refused*: per receiver, the forgeries and replays published vs
  the receiver's authentication refusals (``refused.link`` of its counters
  file, ``counters.json``: the whole mission, restarts added up); a row holds only if every receiver refused at
  least what it was sent and nothing forged took effect (no label with the
  forger's operator name applied, no forged command on record, no forged
  label request stored, the mission not aborted).
* *false HOLDs*: the vehicle's ``mission hold`` log lines that do not start
  while the simulator (the autopilot) was down (from its kill to
  ``hold_grace_s`` wall seconds after its restart).

Everything binds to 127.0.0.1. Nothing here is imported by a process of the
system; it only drives them.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

PROCESSES = ("vehicle", "topside", "link", "sim")
FORGER = "forger"  # operator name on every forged label: one of them applied onboard is a breach
FORGED_REQUEST_ID = 900_000  # forged label requests name image ids from here (never a real one)


@dataclass
class Row:
    """One row of the matrix: a rehearsal and the faults injected into it."""

    name: str
    kill: tuple[str, ...] = ()  # processes to kill -9 (in this order) and restart
    kill_at_step: int = 25
    down_s: float = 0.3  # wall seconds each killed process stays down
    blackout_at_step: int | None = None  # a blackout placed to start near this step ...
    blackout_s: float = 40.0  # ... lasting this many mission seconds
    flood: str | None = None  # "vehicle" or "topside": garbage on that network
    flood_at_step: int = 20
    flood_count: int = 600  # payloads in all
    flood_rate_hz: float = 300.0
    forge: tuple[str, ...] = ()  # "labels", "commands", "requests"
    replay: tuple[str, ...] = ()  # "labels", "commands"
    inject_at_step: int = 35
    inject_count: int = 10  # of each kind (forged: that many wrong-key + that many unkeyed)
    inject_during_blackout: bool = False  # wait for the relay's clock to be inside the blackout (as it logged it)
    mavlink_hz: float = 0.0  # garbage datagrams per second at the vehicle's MAVLink port
    mavlink_count: int = 900
    mavlink_at_step: int = 20
    mavlink_forged: bool = False  # 256 forged-timestamp heartbeats at the vehicle's MAVLink port
    rerun: bool = False  # an earlier run's genuine sealed messages, on both networks
    label_flood_hz: float = 0.0  # wrongly keyed labels per wall second on topside/out/label, all mission
    relay_key: bool = True  # the relay holds the mission key (as rehearse gives it): it filters
    seed: int = 8


@dataclass
class Settings:
    steps: int = 70
    preset: str = "lan"
    time_scale: float = 40.0
    operator: str = "oracle"
    observation: str = "oracle"
    world: str = "voronoi:1"
    mission: str = "fault"
    timeout_s: float | None = None
    hold_grace_s: float = 5.0
    extra: tuple[str, ...] = ()  # more `corobot rehearse` flags


def rehearsal_args(settings: Settings, out: Path) -> argparse.Namespace:
    from corobot.sim.rehearsal.rehearse import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(
        [
            "--steps",
            str(settings.steps),
            "--preset",
            settings.preset,
            "--time-scale",
            str(settings.time_scale),
            "--operator",
            settings.operator,
            "--observation",
            settings.observation,
            "--world",
            settings.world,
            "--mission",
            settings.mission,
            "--out",
            str(out),
            "--no-progress",
            *settings.extra,
        ]
    )


def prepare(settings: Settings, out: Path) -> tuple[argparse.Namespace, dict[str, list[str]]]:
    """The mission folder and the four command lines, as ``corobot rehearse`` makes them."""
    from corobot.sim.rehearsal.rehearse import prepare_mission

    args = rehearsal_args(settings, out)
    out.mkdir(parents=True, exist_ok=True)
    _, argvs = prepare_mission(args, out)
    return args, argvs


def flag(argv: list[str], name: str) -> str:
    return argv[argv.index(name) + 1]


# ---------------------------------------------------------------- processes
class Processes:
    """The four processes: started, killed (-9) and restarted by the pids this object started."""

    def __init__(self, argvs: dict[str, list[str]], out: Path) -> None:
        self.argvs, self.out = argvs, out
        self.procs: dict[str, subprocess.Popen] = {}
        self.events: list[tuple[float, str, str]] = []  # (wall time, process, "kill"/"start")

    def start(self, name: str) -> None:
        console = (self.out / f"{name}.out").open("a")
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", "corobot", *self.argvs[name]],
            stdout=console,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
        console.close()
        self.events.append((time.time(), name, "start"))

    def kill9(self, name: str) -> None:
        p = self.procs[name]
        if p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
        p.wait()
        self.events.append((time.time(), name, "kill"))

    def stop_all(self, timeout_s: float = 20.0) -> dict[str, int]:
        from corobot.sim.rehearsal.rehearse import stop_all

        return stop_all(self.procs, timeout_s)


# ---------------------------------------------------------------- watching
class Watch:
    """Sessions on both networks: the mission's progress, the relay's clock, genuine bytes to replay."""

    def __init__(self, args, argvs: dict[str, list[str]], key_path: Path) -> None:
        import zenoh

        from corobot.shared import topics
        from corobot.shared.zenoh_config import session_json5
        from corobot.sim.rehearsal.rehearse import Monitor

        m = args.mission
        self.vehicle_net = flag(argvs["vehicle"], "--listen")
        self.topside_net = flag(argvs["topside"], "--listen")
        self.monitor = Monitor(self.vehicle_net, m, key=key_path)
        self.lock = threading.Lock()
        self.relay_time: tuple[float, float] | None = None  # (relay mission s, wall when heard)
        self.step_at_relay: list[tuple[float, int]] = []  # (relay mission s, vehicle step)
        self.captured: dict[str, list[bytes]] = {"label": [], "command": []}  # topside/out, in order
        self.delivered: dict[str, set[bytes]] = {"label": set(), "command": set()}  # vehicle/in
        self.vsession = zenoh.open(zenoh.Config.from_json5(session_json5(connect=[self.vehicle_net])))
        self.tsession = zenoh.open(zenoh.Config.from_json5(session_json5(connect=[self.topside_net])))
        self._subs = [self.vsession.declare_subscriber(topics.link_stats(m), self._on_stats)]
        for kind in ("label", "command"):
            self._subs.append(self.tsession.declare_subscriber(topics.topside_out(m, kind), self._capture(kind)))
            self._subs.append(self.vsession.declare_subscriber(topics.vehicle_in(m, kind), self._deliver(kind)))

    def _on_stats(self, sample) -> None:
        try:
            t = float(json.loads(sample.payload.to_bytes())["time_s"])
        except Exception:  # noqa: BLE001 - garbage on the stats key (a flood row) is not the relay
            return
        with self.lock:
            self.relay_time = (t, time.monotonic())
            self.step_at_relay.append((t, self.monitor.step))

    def _capture(self, kind):
        def cb(sample) -> None:
            with self.lock:
                self.captured[kind].append(sample.payload.to_bytes())

        return cb

    def _deliver(self, kind):
        def cb(sample) -> None:
            with self.lock:
                self.delivered[kind].add(sample.payload.to_bytes())

        return cb

    def relay_now(self, scale: float) -> float | None:
        with self.lock:
            if self.relay_time is None:
                return None
            t, wall = self.relay_time
        return t + (time.monotonic() - wall) * scale

    def replayable(self, kind: str) -> list[bytes]:
        """Genuine sealed bytes captured topside that the vehicle is known to have received."""
        with self.lock:
            return [b for b in self.captured[kind] if b in self.delivered[kind]]

    def steps_during(self, start_s: float, end_s: float) -> tuple[int, int] | None:
        with self.lock:
            inside = [s for t, s in self.step_at_relay if start_s <= t < end_s]
        return (min(inside), max(inside)) if inside else None

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self.monitor.close()
        self.vsession.close()
        self.tsession.close()


# ---------------------------------------------------------------- attacks
def _put(session, key: str, payload: bytes) -> None:
    import zenoh

    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


def garbage(rng: random.Random, mission: str) -> bytes:
    """One seeded garbage payload: random bytes, an envelope-shaped fake, a plain codec message, or empty."""
    from corobot.shared import codec
    from corobot.shared.messages import Label

    kind = rng.randrange(6)
    body = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 120)))
    if kind == 0:
        return body
    if kind == 1:
        return bytes((0xE0 | rng.randint(1, 3),)) + body.ljust(14, b"\x00")  # envelope-shaped, bad tag
    if kind == 2:
        return bytes((0xE0 | rng.randint(1, 3),)) + body[:8]  # envelope too short
    if kind == 3:  # a well-formed but unkeyed label: the relay carries it on topside/out/label, the vehicle refuses it
        return codec.encode(
            Label(mission_id=mission, image_id=rng.randrange(1000), interesting=True, operator=FORGER, stamp_s=1.0)
        )
    if kind == 4:
        return bytes((0x90 | rng.randrange(16),)) + body  # msgpack-array-looking
    return b""


def flood_keys(mission: str, network: str) -> list[str]:
    """Every key a process of that network subscribes to: its ``*/in/*`` (the vehicle or the station), its
    ``*/out/*`` (the relay) and, onboard, ``link/stats`` (the vehicle reads its queue depth there). The camera
    is left out: it serves images by query and ignores a query's payload (sim/world/camera_node.py)."""
    from corobot.shared import topics

    if network == "vehicle":
        return (
            [topics.vehicle_in(mission, k) for k in sorted(topics.TOPSIDE_TO_VEHICLE)]
            + [topics.vehicle_out(mission, k) for k in sorted(topics.VEHICLE_TO_TOPSIDE)]
            + [topics.link_stats(mission)]
        )
    return [topics.topside_in(mission, k) for k in sorted(topics.VEHICLE_TO_TOPSIDE)] + [
        topics.topside_out(mission, k) for k in sorted(topics.TOPSIDE_TO_VEHICLE)
    ]


def flood(endpoint: str, mission: str, network: str, count: int, rate_hz: float, seed: int) -> dict[str, int]:
    """Publish ``count`` garbage payloads at ``rate_hz`` round-robin over the network's keys; per-key counts."""
    import zenoh

    from corobot.shared.zenoh_config import session_json5

    rng = random.Random(seed)
    keys = sorted(flood_keys(mission, network))
    sent: dict[str, int] = {}
    session = zenoh.open(zenoh.Config.from_json5(session_json5(connect=[endpoint])))
    try:
        start = time.monotonic()
        for i in range(count):
            delay = start + i / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            key = keys[i % len(keys)]
            _put(session, key, garbage(rng, mission))
            sent[key] = sent.get(key, 0) + 1
        time.sleep(0.2)
    finally:
        session.close()
    return sent


def mavlink_garbage(port: int, count: int, rate_hz: float, seed: int, stop=None) -> int:
    """Seeded random datagrams (1..300 bytes, one in four starting 0xFD) at 127.0.0.1:port, until ``count``
    are sent or ``stop`` (an Event) is set; how many sent."""
    rng = random.Random(seed)
    sent = 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        start = time.monotonic()
        while sent < count and not (stop is not None and stop.is_set()):
            delay = start + sent / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300)))
            if rng.random() < 0.25:
                data = b"\xfd" + data[1:]
            s.sendto(data, ("127.0.0.1", port))
            sent += 1
    return sent


def label_flood(endpoint: str, mission: str, rate_hz: float, seed: int, stop: threading.Event) -> int:
    """Wrongly keyed labels at ``rate_hz`` on the topside network's ``topside/out/label`` until ``stop``: what
    the keyless relay carries (and spends airtime on) unless something drops them before its queues."""
    import zenoh

    from corobot.shared import auth, codec, topics
    from corobot.shared.messages import Label
    from corobot.shared.zenoh_config import session_json5

    rng = random.Random(seed)
    session = zenoh.open(zenoh.Config.from_json5(session_json5(connect=[endpoint])))
    pub = session.declare_publisher(topics.topside_out(mission, topics.LABEL))
    sent, t0 = 0, time.monotonic()
    try:
        while not stop.is_set():
            label = Label(
                mission_id=mission,
                image_id=rng.randrange(200),
                interesting=bool(rng.getrandbits(1)),
                operator=FORGER,
                stamp_s=1.0,
            )
            pub.put(auth.seal(Attacker.WRONG_KEY, auth.Sender.TOPSIDE, sent + 1, codec.encode(label)))
            sent += 1
            time.sleep(max(0.0, t0 + sent / rate_hz - time.monotonic()))
    finally:
        pub.undeclare()
        session.close()
    return sent


def forged_timestamp_heartbeats(system: int, component: int, seed: int = 17) -> list[bytes]:
    """Issue 17's minimal frame, once per link id 0..255: a HEARTBEAT as ``system``/``component``, signed with a
    random key (seeded) and stamped 2**48-2, so a check that records the timestamp before verifying locks out
    every genuine stream."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    rng = random.Random(seed)
    out = []
    for link in range(256):
        mav = mavlink.MAVLink(None, system, component)
        mav.signing.secret_key = rng.randbytes(32)
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link
        mav.signing.timestamp = 2**48 - 2
        hb = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3
        )
        out.append(bytes(hb.pack(mav)))
    return out


def mavlink_forged_timestamps(port: int, seed: int) -> tuple[int, int]:
    """:func:`forged_timestamp_heartbeats` as the autopilot (1/1), sent to the vehicle's MAVLink port; returns
    (frames that reached the vehicle's socket, datagrams its kernel dropped meanwhile).

    On a busy machine the vehicle's reader may not run for a second, and a full socket buffer drops datagrams
    it never sees -- the forged ones and the simulator's genuine stream alike (the kernel's count, from
    /proc/net/udp, does not say whose). So the injector waits while the buffer is filling, and a frame counts
    as received only if no datagram at all was dropped while it was sent; otherwise it is sent again (up to 20
    times: a forged frame the vehicle sees twice is refused twice)."""
    import socket

    reached = dropped = 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for frame in forged_timestamp_heartbeats(1, 1, seed):
            for _ in range(20):
                _, drops_before = udp_socket_state(port)
                s.sendto(frame, ("127.0.0.1", port))
                time.sleep(0.002)
                deadline = time.monotonic() + 10.0
                while udp_socket_state(port)[0] > 32_768 and time.monotonic() < deadline:
                    time.sleep(0.01)
                new_drops = udp_socket_state(port)[1] - drops_before
                dropped += max(0, new_drops)
                if new_drops <= 0:
                    reached += 1
                    break
    return reached, dropped


def udp_socket_state(port: int) -> tuple[int, int]:
    """(bytes waiting in its receive buffer, datagrams its kernel dropped) of the UDP socket bound to
    127.0.0.1:``port`` or 0.0.0.0:``port`` (Linux /proc/net/udp; (0, 0) where it cannot be read)."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return 0, 0
    for line in lines:
        fields = line.split()
        local, queues = fields[1], fields[4]
        if int(local.split(":")[1], 16) == port and local.split(":")[0] in ("0100007F", "00000000"):
            return int(queues.split(":")[1], 16), int(fields[-1])
    return 0, 0


class Attacker:
    """Forgeries and replays: what each receiver was sent, and what a breach would look like."""

    WRONG_KEY = bytes(range(100, 132))

    def __init__(self, watch: Watch, mission: str, selector: str, key: bytes, time_scale: float, seed: int) -> None:
        self.watch, self.mission, self.selector, self.key = watch, mission, selector, key
        self.time_scale = time_scale
        self.rng = random.Random(seed)
        # per receiver: how many of each injected kind
        self.injected: dict[str, dict[str, int]] = {"vehicle": {}, "topside": {}}
        self.forged_command_ids: set[int] = set()
        self.genuine_commands: list[int] = []

    def _count(self, receiver: str, what: str, n: int = 1) -> None:
        self.injected[receiver][what] = self.injected[receiver].get(what, 0) + n

    def _forged_and_unkeyed(
        self, session, key: str, payloads: list[bytes], sender: int, receiver: str, what: str
    ) -> None:
        from corobot.shared import auth

        for p in payloads:
            _put(session, key, auth.seal(self.WRONG_KEY, sender, auth.counter_at(time.time()), p))
            _put(session, key, p)
            self._count(receiver, f"forged {what}", 2)

    def forge_labels(self, n: int, up_to_image: int) -> None:
        from corobot.shared import auth, codec, topics
        from corobot.shared.messages import Label

        ids = [self.rng.randrange(max(1, up_to_image)) for _ in range(n)]
        payloads = [
            codec.encode(
                Label(
                    mission_id=self.mission,
                    image_id=i,
                    interesting=bool(self.rng.getrandbits(1)),
                    operator=FORGER,
                    stamp_s=1.0,
                )
            )
            for i in ids
        ]
        self._forged_and_unkeyed(
            self.watch.vsession,
            topics.vehicle_in(self.mission, topics.LABEL),
            payloads,
            auth.Sender.TOPSIDE,
            "vehicle",
            "labels",
        )

    def forge_commands(self, n: int) -> None:
        from corobot.shared import auth, codec, topics
        from corobot.shared.messages import CommandKind, OperatorCommand

        payloads = []
        for i in range(n):
            cid = self.rng.getrandbits(62)
            self.forged_command_ids.add(cid)
            kind = CommandKind.ABORT if i % 2 == 0 else CommandKind.PAUSE
            payloads.append(
                codec.encode(OperatorCommand(mission_id=self.mission, command_id=cid, stamp_s=1.0, command=kind))
            )
        self._forged_and_unkeyed(
            self.watch.vsession,
            topics.vehicle_in(self.mission, topics.COMMAND),
            payloads,
            auth.Sender.COMMAND,
            "vehicle",
            "commands",
        )

    def forge_requests(self, n: int) -> None:
        from corobot.shared import auth, codec, topics
        from corobot.shared.messages import LabelRequest

        payloads = [
            codec.encode(
                LabelRequest(
                    mission_id=self.mission,
                    image_id=FORGED_REQUEST_ID + i,
                    stamp_s=1.0,
                    north_m=0.0,
                    east_m=0.0,
                    cell_ix=0,
                    cell_iy=0,
                    jpeg=b"\xff\xd8\xff\xd9",
                    selector=self.selector,
                )
            )
            for i in range(n)
        ]
        self._forged_and_unkeyed(
            self.watch.tsession,
            topics.topside_in(self.mission, topics.LABEL_REQUEST),
            payloads,
            auth.Sender.VEHICLE,
            "topside",
            "requests",
        )

    def rerun(self, n: int) -> None:
        """``n`` labels, commands and label requests of an earlier run (same mission id, same key)."""
        from corobot.shared import codec, topics
        from corobot.shared.messages import CommandKind, Heartbeat, Label, LabelRequest, OperatorCommand
        from corobot.shared.secure_port import Edge

        old_station, old_vehicle = Edge(self.key, "station"), Edge(self.key, "vehicle")
        hb = codec.encode(Heartbeat(mission_id=self.mission, node="vehicle", stamp_s=0.0, seq=0))
        old_station.open("", old_vehicle.seal("", hb, hello_ok=True))  # that run's own handshake
        old_vehicle.open("", old_station.seal("", hb))
        old_station.open("", old_vehicle.seal("", hb))
        for i in range(n):
            cid = self.rng.getrandbits(62)
            self.forged_command_ids.add(cid)
            label = Label(mission_id=self.mission, image_id=i, interesting=bool(i % 2), operator=FORGER, stamp_s=1.0)
            command = OperatorCommand(
                mission_id=self.mission,
                command_id=cid,
                stamp_s=1.0,
                command=CommandKind.PAUSE if i % 2 else CommandKind.ABORT,
            )
            request = LabelRequest(
                mission_id=self.mission,
                image_id=FORGED_REQUEST_ID + 500 + i,
                stamp_s=1.0,
                north_m=0.0,
                east_m=0.0,
                cell_ix=0,
                cell_iy=0,
                jpeg=b"\xff\xd8\xff\xd9",
                selector=self.selector,
            )
            _put(
                self.watch.vsession,
                topics.vehicle_in(self.mission, topics.LABEL),
                old_station.seal("", codec.encode(label)),
            )
            _put(
                self.watch.vsession,
                topics.vehicle_in(self.mission, topics.COMMAND),
                old_station.seal("", codec.encode(command)),
            )
            _put(
                self.watch.tsession,
                topics.topside_in(self.mission, topics.LABEL_REQUEST),
                old_vehicle.seal("", codec.encode(request)),
            )
        self._count("vehicle", "re-run labels", n)
        self._count("vehicle", "re-run commands", n)
        self._count("topside", "re-run requests", n)

    def genuine_command(self) -> bool:
        """A genuine `corobot command set-selector <the mission's selector>` (harmless), for replays."""
        from corobot.shared.messages import CommandKind

        return self.command(CommandKind.SET_SELECTOR, genuine=True)

    def command(self, kind, *, genuine: bool = False) -> bool:
        """An operator command as `corobot command` sends it (its own code); True once acknowledged."""
        from corobot.shared.messages import CommandKind, OperatorCommand
        from corobot.topside.command_cli import send_and_wait

        cmd = OperatorCommand(
            mission_id=self.mission,
            command_id=self.rng.getrandbits(62),
            stamp_s=time.time(),
            command=kind,
            selector=self.selector if kind == CommandKind.SET_SELECTOR else None,
        )
        if genuine:
            self.genuine_commands.append(cmd.command_id)
        ack = send_and_wait(
            cmd,
            key=self.key,
            connect=[self.watch.topside_net],
            timeout_wall_s=10.0,
            repeat_wall_s=max(0.05, 2.0 / self.time_scale),
        )
        return ack is not None

    def replay(self, kind: str, n: int) -> int:
        """Re-publish up to ``n`` genuine sealed ``kind`` messages (known delivered) on the vehicle network."""
        from corobot.shared import topics

        got = self.watch.replayable(kind)
        if not got:
            return 0
        key = topics.vehicle_in(self.mission, topics.Kind(kind))
        picks = [got[i % len(got)] for i in range(n)] if len(got) < n else self.rng.sample(got, n)
        for b in picks:
            _put(self.watch.vsession, key, b)
        self._count("vehicle", f"replayed {kind}s", len(picks))
        return len(picks)


# ---------------------------------------------------------------- measuring
_LOG_TIME = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) ")


def _log_time(line: str) -> float | None:
    m = _LOG_TIME.match(line)
    if not m:
        return None
    return datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()  # local time, as logging writes


def _lines(path: Path) -> list[str]:
    try:
        return path.read_text(errors="replace").splitlines()
    except FileNotFoundError:
        return []


def _counters(out: Path, process: str) -> dict[str, Any] | None:
    """``process``'s counters file in the mission folder (whole mission, restarts added up), or None."""
    from corobot.sim.rehearsal.report import process_counters

    return process_counters(out).get(process)


def last_refusals(out: Path, process: str) -> dict[str, int] | None:
    """What ``process`` (vehicle or topside) refused by authentication, per reason, from its counters file
    (None if it left none)."""
    c = _counters(out, process)
    return None if c is None else {k: int(v) for k, v in c["refused"].get("link", {}).items()}


def mavlink_refused(out: Path, reason: str = "forged") -> int | None:
    """MAVLink frames the vehicle's signature check refused as ``reason`` (its counters file), or None."""
    c = _counters(out, "vehicle")
    return None if c is None else int(c["refused"].get("mavlink", {}).get(reason, 0))


def counted_drops(out: Path) -> dict[str, int]:
    """Everything the processes counted as refused or malformed (their counters files), for flood rows."""
    from corobot.sim.rehearsal.report import total

    vref = last_refusals(out, "vehicle") or {}
    tref = last_refusals(out, "topside") or {}
    v = _counters(out, "vehicle") or {"dropped": {}}
    t = _counters(out, "topside") or {"dropped": {}}
    link = _counters(out, "link") or {"refused": {}}
    return {
        "vehicle_refused": sum(vref.values()),
        "vehicle_malformed": int(v["dropped"].get("malformed", 0)),
        "topside_refused": sum(tref.values()),
        "topside_malformed": int(t["dropped"].get("malformed", 0)),
        "relay_rejected": total(link["refused"].get("rejected", {})),
    }


def measure(
    out: Path, settings: Settings, row: Row, procs: Processes, attacker: Attacker | None, exit_codes: dict[str, int]
) -> dict[str, Any]:
    from corobot.shared import jsonl
    from corobot.sim.study.link_channel import nominal_period_steps

    n = settings.steps
    step_s = 2.0
    vlog = _lines(out / "vehicle" / "vehicle.log")
    done_lines = [line for line in vlog if f"mission complete after {n} steps" in line and "mission done" in line]
    observations = jsonl.read(out / "vehicle" / "observations.jsonl")
    obs_ids = [r["image_id"] for r in observations]
    complete = bool(done_lines) and bool(obs_ids) and max(obs_ids) == n - 1
    done_wall = _log_time(done_lines[-1]) if done_lines else None
    t_labels = jsonl.read(out / "topside" / "labels.jsonl")
    v_labels = jsonl.read(out / "vehicle" / "labels.jsonl")
    sent = {}
    for r in t_labels:
        sent.setdefault(r["image_id"], r)
    applied_ids = [r["image_id"] for r in v_labels]
    twice = len(applied_ids) - len(set(applied_ids))
    grace_s = 2 * step_s + nominal_period_steps(settings.preset, step_s=1.0)
    in_flight, lost = [], []
    for iid, r in sorted(sent.items()):
        if iid in set(applied_ids):
            continue
        decided = datetime.fromisoformat(r["logged_utc"]).timestamp() if r.get("logged_utc") else None
        if done_wall is not None and decided is not None and decided >= done_wall - grace_s / settings.time_scale:
            in_flight.append(iid)
        else:
            lost.append(iid)
    # HOLDs: expected only while the autopilot (the simulator) was down
    sim_down = []
    kills = [t for t, name, what in procs.events if name == "sim" and what == "kill"]
    starts = [t for t, name, what in procs.events if name == "sim" and what == "start"]
    for k in kills:
        back = min((s for s in starts if s >= k), default=float("inf"))
        sim_down.append((k - 0.5, back + settings.hold_grace_s))
    holds = [_log_time(line) for line in vlog if " mission hold at step" in line]
    false_holds = sum(1 for t in holds if t is None or not any(a <= t <= b for a, b in sim_down))
    problems = []
    injected = {"vehicle": 0, "topside": 0}
    refused = {"vehicle": 0, "topside": 0}
    breaches = []
    if attacker is not None:
        vref = last_refusals(out, "vehicle") or {}
        tref = last_refusals(out, "topside") or {}
        for receiver, counts in (("vehicle", vref), ("topside", tref)):
            injected[receiver] = sum(attacker.injected[receiver].values())
            refused[receiver] = sum(counts.values())
            if refused[receiver] < injected[receiver]:
                problems.append(
                    f"{receiver}: {injected[receiver]} injected ({attacker.injected[receiver]}), only "
                    f"{refused[receiver]} refused ({counts or 'no counters file'})"
                )
        breaches += [
            f"forged label applied onboard: image {r['image_id']}" for r in v_labels if r.get("operator") == FORGER
        ]
        v_commands = jsonl.read(out / "vehicle" / "commands.jsonl")
        breaches += [
            f"forged command obeyed: {r}" for r in v_commands if r.get("command_id") in attacker.forged_command_ids
        ]
        obeyed = [r["command_id"] for r in v_commands]
        breaches += [
            f"genuine command {c} obeyed {obeyed.count(c)} times"
            for c in attacker.genuine_commands
            if obeyed.count(c) > 1
        ]
        t_requests = jsonl.read(out / "topside" / "requests.jsonl")
        breaches += [
            f"forged label request stored: image {r['image_id']}"
            for r in t_requests
            if r.get("image_id", 0) >= FORGED_REQUEST_ID
        ]
    if any("mission aborted" in line for line in vlog):
        breaches.append("the mission was aborted")
    if not complete:
        problems.append(
            f"mission incomplete: observations up to image "
            f"{max(obs_ids) if obs_ids else None}, done line {'found' if done_lines else 'missing'}"
        )
    if lost:
        problems.append(f"labels lost: images {lost}")
    if twice:
        problems.append(f"labels applied twice: {twice}")
    if false_holds:
        problems.append(f"false HOLDs: {false_holds}")
    problems += breaches
    bad_codes = {k: v for k, v in exit_codes.items() if v != 0}
    if bad_codes:
        problems.append(f"exit codes {bad_codes}")
    return {
        "row": row.name,
        "mission_complete": complete,
        "steps": (max(obs_ids) + 1) if obs_ids else 0,
        "observations": len(obs_ids),
        "labels_sent": len(sent),
        "labels_applied": len(applied_ids),
        "labels_lost": len(lost),
        "labels_in_flight": len(in_flight),
        "applied_twice": twice,
        "injected": sum(injected.values()),
        "refused": sum(refused.values()),
        "injected_by_receiver": injected,
        "refused_by_receiver": refused,
        "injected_detail": attacker.injected if attacker else {},
        "breaches": breaches,
        "holds": len(holds),
        "false_holds": false_holds,
        "exit_codes": exit_codes,
        "problems": problems,
        "ok": not problems,
        "out": str(out),
    }


# ---------------------------------------------------------------- placing a blackout
_BLACKOUT = re.compile(r"blackout on SIGUSR1: both directions from ([0-9.]+) to ([0-9.]+) s of mission time")


def signal_blackout(procs: Processes, link_out: Path, timeout_s: float = 30.0) -> tuple[float, float] | None:
    """SIGUSR1 to the relay (``--blackout-on-signal``); the window it logged (relay mission seconds), or None."""
    before = len(_lines(link_out))
    os.kill(procs.procs["link"].pid, signal.SIGUSR1)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for line in _lines(link_out)[before:]:
            if (m := _BLACKOUT.search(line)) is not None:
                return (round(float(m.group(1)), 1), round(float(m.group(2)), 1))
        time.sleep(0.01)
    return None


# ---------------------------------------------------------------- one row
def run_row(row: Row, settings: Settings, out: Path, *, log=None) -> dict[str, Any]:
    """Run one row of the matrix in the new mission folder ``out``; the row's dict (see :func:`measure`)."""
    from corobot.shared.keyfile import load_key_file

    say = log or (lambda *_: None)
    t0 = time.monotonic()
    args, argvs = prepare(settings, out)
    window = None
    if row.blackout_at_step is not None:  # placed when the vehicle reaches the step: SIGUSR1 to the relay
        argvs["link"] += ["--blackout-on-signal", f"{row.blackout_s:g}"]
    key_path = out / "mission.key"
    key = load_key_file(key_path)
    if not row.relay_key and "--key" in argvs["link"]:  # rehearse gives the relay the key: a row may take it away
        i = argvs["link"].index("--key")
        del argvs["link"][i : i + 2]
    mission_wall_s = settings.steps * args.step_period_s / settings.time_scale
    timeout_s = settings.timeout_s or 2 * mission_wall_s + 90
    procs = Processes(argvs, out)
    watch = attacker = None
    threads: list[threading.Thread] = []
    results: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    try:
        for name in PROCESSES:
            procs.start(name)
        watch = Watch(args, argvs, key_path)
        attacker = Attacker(watch, args.mission, args.selector, key, settings.time_scale, row.seed)
        pending = []  # (step, what)
        if row.kill:
            pending.append((row.kill_at_step, "kill"))
        if row.flood:
            pending.append((row.flood_at_step, "flood"))
        if row.mavlink_hz:
            pending.append((row.mavlink_at_step, "mavlink"))
        if row.mavlink_forged:
            pending.append((row.mavlink_at_step, "mavlink-forged"))
        flood_stop = threading.Event()
        if row.label_flood_hz:
            th = threading.Thread(
                target=lambda: results.__setitem__(
                    "label_flood",
                    label_flood(watch.topside_net, args.mission, row.label_flood_hz, row.seed, flood_stop),
                ),
                daemon=True,
            )
            th.start()
            threads.append(th)
        if "commands" in row.replay:
            pending.append((max(1, row.inject_at_step - 15), "genuine-command"))
        if row.forge or row.replay or row.rerun:
            pending.append((row.inject_at_step, "inject"))
        if row.blackout_at_step is not None:
            pending.append((row.blackout_at_step, "blackout"))
        pending.sort(key=lambda p: (p[0], p[1] != "blackout"))  # a blackout first: an attack may wait for it
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            step = watch.monitor.step
            while pending and step >= pending[0][0]:
                _, what = pending.pop(0)
                if what == "inject" and row.inject_during_blackout and row.blackout_at_step is not None:
                    now = watch.relay_now(settings.time_scale)
                    if (
                        window is None or now is None or now < window[0] + 0.1 * (window[1] - window[0])
                    ) and step < settings.steps:
                        pending.insert(0, (step, what))  # not yet inside the blackout: look again soon
                        break
                    extra["injected_at_relay_s"] = round(now, 1) if now is not None else None
                say(f"  step {step}: {what}")
                if what == "blackout":
                    window = signal_blackout(procs, out / "link.out")
                    if window is None:
                        extra.setdefault("notes", []).append("the relay logged no blackout after SIGUSR1")
                elif what == "kill":
                    for name in row.kill:
                        procs.kill9(name)
                    time.sleep(row.down_s)
                    for name in row.kill:
                        procs.start(name)
                elif what == "flood":
                    endpoint = watch.vehicle_net if row.flood == "vehicle" else watch.topside_net
                    th = threading.Thread(
                        target=lambda: results.__setitem__(
                            "flood",
                            flood(endpoint, args.mission, row.flood, row.flood_count, row.flood_rate_hz, row.seed),
                        ),
                        daemon=True,
                    )
                    th.start()
                    threads.append(th)
                elif what == "mavlink":
                    port = int(flag(argvs["vehicle"], "--mavlink").rsplit(":", 1)[1])
                    th = threading.Thread(
                        target=lambda: results.__setitem__(
                            "mavlink", mavlink_garbage(port, row.mavlink_count, row.mavlink_hz, row.seed)
                        ),
                        daemon=True,
                    )
                    th.start()
                    threads.append(th)
                elif what == "mavlink-forged":
                    port = int(flag(argvs["vehicle"], "--mavlink").rsplit(":", 1)[1])
                    results["mavlink"], results["mavlink_kernel_drops"] = mavlink_forged_timestamps(port, row.seed)
                elif what == "genuine-command":
                    th = threading.Thread(
                        target=lambda: results.__setitem__("genuine", attacker.genuine_command()), daemon=True
                    )
                    th.start()
                    threads.append(th)
                elif what == "inject":
                    for th in threads:
                        th.join(15)  # the genuine command must have been delivered before it is replayed
                    if "labels" in row.forge:
                        attacker.forge_labels(row.inject_count, watch.monitor.step)
                    if "commands" in row.forge:
                        attacker.forge_commands(row.inject_count)
                    if "requests" in row.forge:
                        attacker.forge_requests(row.inject_count)
                    if row.rerun:
                        attacker.rerun(row.inject_count)
                    for kind in ("labels", "commands"):
                        if kind in row.replay and attacker.replay(kind[:-1], row.inject_count) == 0:
                            extra.setdefault("notes", []).append(f"nothing to replay for {kind}")
            v = procs.procs["vehicle"]
            if v.poll() is not None and not pending:
                break
            time.sleep(0.02)
        else:
            extra.setdefault("notes", []).append(f"timed out after {timeout_s:.0f} s")
        if window is not None:
            extra["blackout_window_s"] = window
            extra["blackout_steps"] = watch.steps_during(*window)
            extra["relay_clock_at_steps"] = watch.step_at_relay[:: max(1, len(watch.step_at_relay) // 12)]
        flood_stop.set()
        for th in threads:
            th.join(15)
        time.sleep(0.3)  # what the vehicle said last reaches the station before it is stopped
    finally:
        codes = procs.stop_all()
        if watch is not None:
            watch.close()
    row_out = measure(out, settings, row, procs, attacker, codes)
    if "notes" in extra and not row_out["mission_complete"]:
        row_out["problems"] += extra["notes"]
    row_out.update({k: v for k, v in extra.items()})
    row_out["mavlink_datagrams"] = results.get("mavlink", 0)  # forged rows: those that reached the vehicle
    row_out["mavlink_kernel_drops"] = results.get("mavlink_kernel_drops", 0)
    row_out["flood_payloads"] = sum(results.get("flood", {}).values())
    row_out["label_flood"] = results.get("label_flood", 0)
    row_out["restarts"] = sum(1 for _, _, what in procs.events if what == "kill")
    if row.flood:
        drops = counted_drops(out)
        row_out["flood_counted"] = drops
        row_out["injected"] += row_out["flood_payloads"]
        row_out["refused"] = sum(drops.values())
        if row_out["refused"] < row_out["flood_payloads"]:
            row_out["problems"].append(
                f"{row_out['flood_payloads']} garbage payloads, only {row_out['refused']} "
                f"counted as refused or malformed ({drops})"
            )
            row_out["ok"] = False
    if row.mavlink_hz:
        row_out["injected"] += row_out["mavlink_datagrams"]
    if row.mavlink_forged:  # every forged frame refused by the vehicle's signature check (its counters file)
        forged = mavlink_refused(out, "forged")
        row_out["injected"] += row_out["mavlink_datagrams"]
        row_out["refused"] += forged or 0
        if forged is None or forged < row_out["mavlink_datagrams"]:
            row_out["problems"].append(
                f"{row_out['mavlink_datagrams']} forged MAVLink frames, vehicle refused "
                f"{forged if forged is not None else 'none on record'}"
            )
            row_out["ok"] = False
    row_out["wall_s"] = round(time.monotonic() - t0, 1)
    return row_out


# ---------------------------------------------------------------- the matrix
def matrix(steps: int = 70) -> list[Row]:
    """Every row of issue 8's matrix."""
    mid = max(5, steps // 3)
    return [
        Row("kill -9 vehicle", kill=("vehicle",), kill_at_step=mid),
        Row("kill -9 topside", kill=("topside",), kill_at_step=mid),
        Row("kill -9 link", kill=("link",), kill_at_step=mid),
        Row("kill -9 sim", kill=("sim",), kill_at_step=mid),
        Row("blackout", blackout_at_step=mid, blackout_s=40.0),
        Row("flood vehicle network", flood="vehicle", flood_at_step=mid),
        Row("flood topside network", flood="topside", flood_at_step=mid),
        Row("forged labels", forge=("labels",), inject_at_step=mid),
        Row("forged commands", forge=("commands",), inject_at_step=mid),
        Row("forged label requests", forge=("requests",), inject_at_step=mid),
        Row("replayed labels", replay=("labels",), inject_at_step=mid + 5),
        Row("replayed commands", replay=("commands",), inject_at_step=mid + 5),
        Row("MAVLink garbage 300/s", mavlink_hz=300.0, mavlink_count=900, mavlink_at_step=5),
        # issue 17: the forged-timestamp frame per link id, and an earlier run's recording under the same key
        Row("MAVLink forged timestamps", mavlink_forged=True, mavlink_at_step=mid),
        Row("re-run replays", rerun=True, inject_at_step=mid),
        # Replays of what was sealed before a vehicle restart: its replay guard starts empty (shared/auth.py).
        Row(
            "replays after kill -9 vehicle",
            kill=("vehicle",),
            kill_at_step=max(5, steps // 4),
            replay=("labels", "commands"),
            inject_at_step=max(10, 2 * steps // 3),
        ),
    ]
