"""The topside station and ``corobot command`` over real Zenoh peers on loopback.

The test's own Zenoh session plays "the relay side" (it publishes what the link
would deliver on ``topside/in`` and listens on ``topside/out``) or a fake vehicle
that acks commands. Authentication is on, as by default: the peers seal what
they publish as the vehicle would, with the same mission key. Ports are free ones picked by binding to port 0;
every wait
is on a condition with a timeout.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from corobot.shared import topics
from corobot.shared.clock import ScaledClock
from corobot.shared.codec import decode, encode
from corobot.shared.errors import DecodeError
from corobot.shared.keyfile import write_key_file
from corobot.shared.messages import Ack, CommandKind, Heartbeat, Label, LabelRequest, OperatorCommand
from corobot.shared.secure_port import Edge
from corobot.shared.zenoh_config import session_json5
from corobot.topside.config import StationConfig
from corobot.topside.station import TopsideStation
from tests.world_files import write_world_file

ROOT = Path(__file__).resolve().parents[2]
M = "itest"
JPEG = b"\xff\xd8\xff\xe0thumbnail\xff\xd9"
INTEREST = np.array([[True, False], [False, True]])
KEY = bytes(range(32))


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond, timeout_s=15.0, what="condition", poll_s=0.02):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def request(image_id, ix=0, iy=0):
    return LabelRequest(
        mission_id=M,
        image_id=image_id,
        stamp_s=1.0,
        north_m=0.0,
        east_m=0.0,
        cell_ix=ix,
        cell_iy=iy,
        jpeg=JPEG,
        selector="regret",
    )


class Peer:
    """A test-side Zenoh session that records every decodable message on ``sub_key``."""

    def __init__(self, listen=(), connect=(), sub_key=None):
        # the vehicle's side of the one secure edge (memory only): hellos until the station's hello gives the run
        self.edge = Edge(KEY, "vehicle")
        self.session = zenoh.open(zenoh.Config.from_json5(session_json5(listen, connect)))
        self.received = []
        self.lock = threading.Lock()
        self.sub = (
            self.session.declare_subscriber(sub_key or topics.topside_out_all(M), self._on)
            if sub_key is not False
            else None
        )
        self.pubs = {}

    def seal(self, payload):
        """``payload`` sealed for this run; until the run is known, a hello heartbeat instead (callers resend)."""
        with self.lock:
            if self.edge.run is None:
                return self.edge.seal(
                    "", encode(Heartbeat(mission_id=M, node="vehicle", stamp_s=0.0, seq=0)), hello_ok=True
                )
            return self.edge.seal("", payload)

    def handshake(self, timeout_s=15.0):
        """Say hello until the station's own hello (bound to our nonce) gives us the run."""
        key = topics.topside_in(M, topics.HEARTBEAT)
        wait_for(
            lambda: (self.put(key, self.seal(b"")), self.edge.run is not None)[1], timeout_s, "the station's hello"
        )

    def _on(self, sample):
        try:
            with self.lock:
                data = self.edge.open(str(sample.key_expr), sample.payload.to_bytes())
            if data is None:
                return
            msg = decode(data)
        except DecodeError:
            return
        with self.lock:
            self.received.append(msg)

    def of(self, cls, **match):
        with self.lock:
            return [
                m for m in self.received if isinstance(m, cls) and all(getattr(m, k) == v for k, v in match.items())
            ]

    def put(self, key, payload):
        if key not in self.pubs:
            self.pubs[key] = self.session.declare_publisher(key)
        self.pubs[key].put(payload)

    def send_until(self, msg, cond, timeout_s=15.0, every_s=0.2, what="reply"):
        """Publish ``msg`` on topside/in (as the relay would) until ``cond()``: like the vehicle's resends."""
        key = topics.topside_in(M, topics.kind_of(msg))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.put(key, self.seal(encode(msg)))
            try:
                wait_for(cond, every_s, what)
                return
            except AssertionError:
                pass
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")

    def close(self):
        self.session.close()


@pytest.fixture
def world(tmp_path):
    path = tmp_path / "world.npz"
    write_world_file(path, INTEREST)
    return path


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "mission.key"
    write_key_file(path, KEY)
    return path


@pytest.fixture
def station(tmp_path, world, key_file):
    """An in-process station listening on a free port; yields (station, endpoint, data_dir)."""
    running = []

    def start(**kw):
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        config = StationConfig(
            mission=M,
            data_dir=str(tmp_path / "data"),
            listen=(endpoint,),
            world=str(world),
            time_scale=10.0,
            key_file=str(key_file),
            **kw,
        )
        st = TopsideStation(config, ScaledClock(config.time_scale))
        st.setup()
        stop = threading.Event()
        thread = threading.Thread(target=st.run, args=(stop,), daemon=True)
        thread.start()
        running.append((st, stop, thread))
        return st, endpoint, Path(config.data_dir)

    yield start
    for st, stop, thread in running:
        stop.set()
        thread.join(10)
        st.shutdown()


def test_request_in_label_out(station):
    st, endpoint, data = station(command_at=("1:pause",))
    peer = Peer(connect=[endpoint])
    try:
        peer.send_until(request(11, 1, 1), lambda: peer.of(Label, image_id=11), what="the Label for image 11")
        (label,) = peer.of(Label, image_id=11)
        assert label.interesting is True and label.operator == "oracle" and label.mission_id == M
        assert peer.of(Ack, acked_type="LabelRequest", acked_id=11)
        wait_for(lambda: peer.of(Heartbeat), what="a topside heartbeat")
        assert peer.of(Heartbeat)[0].node == "topside"
        wait_for(lambda: peer.of(OperatorCommand), what="the scripted pause command")
        assert peer.of(OperatorCommand)[0].command is CommandKind.PAUSE
        assert (data / "images" / "11.jpg").read_bytes() == JPEG
        assert json.loads((data / "labels.jsonl").read_text())["image_id"] == 11
        # the vehicle acks the label: the station records it and stops resending
        peer.send_until(
            Ack(mission_id=M, acked_type="Label", acked_id=11, stamp_s=2.0),
            lambda: 11 in st.core.acked,
            what="the station to record the ack",
        )
        assert st.core.unacked == []
    finally:
        peer.close()


def test_garbage_on_every_key_does_not_stop_the_station(station):
    st, endpoint, _ = station()
    peer = Peer(connect=[endpoint])
    try:
        junk = [b"", b"\x00", os.urandom(64), b"\xc1" * 3, encode(request(1))[:-3], b"\x93\x01\x02\x03" * 50]
        keys = [topics.topside_in(M, k) for k in topics.VEHICLE_TO_TOPSIDE]
        # wait until the station hears us at all (the first puts may precede the connection)
        wait_for(lambda: peer.put(keys[0], b"\x00") or st.refusals.total > 0, what="the station")
        peer.handshake()
        for key in keys:
            for j in junk:
                peer.put(key, j)
        peer.put(topics.topside_in(M, topics.ACK), peer.seal(encode(request(2))))  # genuine bytes, wrong key
        wait_for(
            lambda: st.refusals.total >= 1 + len(keys) * len(junk) and st.core.counters.malformed >= 1,
            what="garbage counted",
        )
        peer.send_until(request(3, 0, 1), lambda: peer.of(Label, image_id=3), what="a label after the garbage")
        assert peer.of(Label, image_id=3)[0].interesting is False
        assert st.core.requests.keys() == {3}
    finally:
        peer.close()


def corobot(*args, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "corobot", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def stop_with_sigint(proc, timeout_s=15.0):
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=timeout_s)
    return proc.returncode, err


def test_restart_keeps_labels_and_resends_unacked(tmp_path, world, key_file):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    data = tmp_path / "data"
    peer = Peer(listen=[endpoint])  # the relay side listens; the station connects (and reconnects)
    args = (
        "topside",
        "--mission",
        M,
        "--connect",
        endpoint,
        "--data",
        str(data),
        "--world",
        str(world),
        "--time-scale",
        "10",
        "--label-resend-s",
        "1000",
        "--key",
        str(key_file),
    )
    try:
        proc = corobot(*args)
        try:
            peer.send_until(
                request(21, 1, 1),
                lambda: peer.of(Label, image_id=21),
                timeout_s=30,
                what="the Label for image 21 from the first run",
            )
        finally:
            rc, err = stop_with_sigint(proc)
        assert rc == 0, err
        assert "Traceback" not in err
        assert [json.loads(x)["image_id"] for x in (data / "labels.jsonl").read_text().splitlines()] == [21]
        assert (data / "topside.log").read_text().count("topside station stopped") == 1
        first = len(peer.of(Label, image_id=21))

        proc = corobot(*args)  # same data dir; the resend interval is long, so a resend means "restart resent"
        try:
            wait_for(lambda: len(peer.of(Label, image_id=21)) > first, 30, "the unacked label resent after restart")
            peer.send_until(
                request(21, 1, 1),
                lambda: len(peer.of(Ack, acked_type="LabelRequest", acked_id=21)) >= 2,
                what="the duplicate request acked",
            )
        finally:
            rc, err = stop_with_sigint(proc)
        assert rc == 0, err
        assert len((data / "requests.jsonl").read_text().splitlines()) == 1  # the duplicate was not stored again
        assert len((data / "labels.jsonl").read_text().splitlines()) == 1  # the label was not decided again
        assert "reloaded" in (data / "topside.log").read_text()
    finally:
        peer.close()


class FakeVehicle(Peer):
    """Listens on the topside network, acks every OperatorCommand it hears on topside/out/command."""

    def __init__(self, endpoint, ack=True):
        super().__init__(listen=[endpoint], sub_key=False)  # one subscriber: each command opened (and recorded) once
        self.ack = ack
        self.sub2 = self.session.declare_subscriber(topics.topside_out(M, topics.COMMAND), self._ack)
        self.ack_pub = self.session.declare_publisher(topics.topside_in(M, topics.ACK))
        self.station_edge = Edge(KEY, "station")
        self.station_edge.state.nonce = self.edge.nonce
        self.edge.state.run = self.station_edge.run
        self.queryable = self.session.declare_queryable(topics.topside_run(M), self._answer)

    def _answer(self, query):
        # no station in these tests: the fake vehicle tells corobot command the run, as the station would
        query.reply(query.key_expr, self.station_edge.answer_run_query(query.payload.to_bytes()))

    def _ack(self, sample):
        try:
            with self.lock:
                data = self.edge.open(str(sample.key_expr), sample.payload.to_bytes())
            if data is None:
                return
            cmd = decode(data, expect=OperatorCommand)
        except DecodeError:
            return
        with self.lock:
            self.received.append(cmd)
        if self.ack:
            self.ack_pub.put(
                self.seal(encode(Ack(mission_id=M, acked_type="OperatorCommand", acked_id=cmd.command_id, stamp_s=0.0)))
            )


def test_command_round_trip_with_a_fake_vehicle(key_file):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vehicle = FakeVehicle(endpoint)
    try:
        proc = corobot(
            "command",
            "--mission",
            M,
            "--connect",
            endpoint,
            "--timeout-s",
            "20",
            "--repeat-s",
            "0.3",
            "--key",
            str(key_file),
            "set-selector",
            "infogain",
        )
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert "vehicle acknowledged set_selector infogain" in out
        cmds = vehicle.of(OperatorCommand)
        assert cmds and cmds[0].command is CommandKind.SET_SELECTOR and cmds[0].selector == "infogain"
        assert len({c.command_id for c in cmds}) == 1
    finally:
        vehicle.close()


def test_command_waits_until_the_station_has_heard_the_vehicle(key_file):
    """A START typed the moment the processes start: the station answers the run query with no vehicle nonce
    yet. Sealed then, every copy was bound to no vehicle and refused as forged (docs/field.md's one-host run
    never started); the command waits for the vehicle, then sends, and is acknowledged."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vehicle = FakeVehicle(endpoint)
    nonce, vehicle.station_edge.state.nonce = vehicle.station_edge.state.nonce, None  # not heard yet
    timer = threading.Timer(1.5, lambda: setattr(vehicle.station_edge.state, "nonce", nonce))
    timer.start()
    try:
        proc = corobot(
            "command", "--mission", M, "--connect", endpoint, "--timeout-s", "20", "--repeat-s", "30",
            "--key", str(key_file), "start",
        )  # fmt: skip
        out, err = proc.communicate(timeout=40)
        assert proc.returncode == 0, err
        assert "vehicle acknowledged start" in out, err
        assert {c.command for c in vehicle.of(OperatorCommand)} == {CommandKind.START}
    finally:
        timer.cancel()
        vehicle.close()


def test_command_without_a_vehicle_in_the_run_sends_nothing_and_says_so(key_file):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vehicle = FakeVehicle(endpoint)
    vehicle.station_edge.state.nonce = None  # the station never hears the vehicle
    try:
        proc = corobot(
            "command", "--mission", M, "--connect", endpoint, "--timeout-s", "2", "--key", str(key_file), "start"
        )
        out, err = proc.communicate(timeout=40)
        assert proc.returncode == 1, err
        lines = [line for line in err.splitlines() if line.startswith("corobot command: error:")]
        assert len(lines) == 1 and "no command was sent" in lines[0], err
        assert vehicle.of(OperatorCommand) == []
    finally:
        vehicle.close()


def test_command_without_ack_times_out_with_a_clear_message(key_file):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vehicle = FakeVehicle(endpoint, ack=False)
    try:
        proc = corobot(
            "command",
            "--mission",
            M,
            "--connect",
            endpoint,
            "--timeout-s",
            "1.5",
            "--repeat-s",
            "0.3",
            "--key",
            str(key_file),
            "abort",
        )
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 1
        assert "no acknowledgement from the vehicle within 1.5 s (the command may still arrive)" in err
        assert "Traceback" not in err
        wait_for(lambda: vehicle.of(OperatorCommand), 5, "the abort to reach the fake vehicle")
    finally:
        vehicle.close()


def test_command_bad_selector_exits_2():
    proc = corobot("command", "--connect", "tcp/127.0.0.1:1", "set-selector", "best")
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    assert "unknown selector 'best' (known: random, uniform, entropy, infogain, regret)" in err


class _Console:
    """``corobot topside --operator web`` as a user starts it: its login link read from its log, its API over HTTP."""

    def __init__(self, *args):
        self.proc = corobot(*args)
        self.lines: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()
        wait_for(lambda: self.url is not None or self.proc.poll() is not None, 30, "the console's login link")
        assert self.url is not None, "".join(self.lines)
        self.token = self.url.split("?token=", 1)[1]
        self.base = self.url.split("?", 1)[0].rstrip("/")

    def _read(self):
        for line in self.proc.stderr:
            self.lines.append(line)

    @property
    def url(self):
        for line in list(self.lines):
            if "to label images, open " in line:
                return line.split("to label images, open ", 1)[1].strip()
        return None

    def call(self, path, body=None):
        import urllib.error
        import urllib.request

        req = urllib.request.Request(
            self.base + path,
            data=None if body is None else json.dumps(body).encode(),
            method="GET" if body is None else "POST",
            headers={"Authorization": f"Bearer {self.token}", "Content-Type": "application/json"},
        )
        try:
            with urllib.request.urlopen(req, timeout=5) as resp:
                return resp.status, json.loads(resp.read())
        except urllib.error.HTTPError as exc:
            return exc.code, json.loads(exc.read())

    def state(self):
        return self.call("/api/state")[1]

    def stop(self):
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(15)
        self.reader.join(5)
        return self.proc.returncode, "".join(self.lines)


def test_the_web_console_over_zenoh_with_undo_and_a_restart(tmp_path, key_file):
    """The real station process with --operator web: telemetry over Zenoh draws the track, an undone label never
    goes over Zenoh, the kept one does after --undo-grace-s, and a restarted station shows the history."""
    from corobot.shared.messages import Telemetry

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    data = tmp_path / "data"
    world = tmp_path / "world-2m.npz"
    write_world_file(world, INTEREST, cell_size_m=2.0)
    peer = Peer(listen=[endpoint])
    args = (
        "topside",
        "--mission",
        M,
        "--connect",
        endpoint,
        "--data",
        str(data),
        "--world",
        str(world),
        "--operator",
        "web",
        "--web-port",
        "0",
        "--undo-grace-s",
        "1",
        "--brief",
        "red crabs",
        "--key",
        str(key_file),
        "--no-record",
    )

    def tel(t, north):
        return Telemetry(
            mission_id=M,
            stamp_s=t,
            north_m=north,
            east_m=0.5,
            depth_m=3.0,
            heading_rad=0.0,
            mission_step=int(t),
            reward_collected=0,
            reward_estimated=0.0,
            labels_known=0,
            queries_pending=2,
            queue_depth=0,
            state="running",
            autopilot_ok=True,
        )

    try:
        console = _Console(*args)
        try:
            state = console.state()
            assert state["brief"] == "red crabs" and state["undo_grace_s"] == 1.0
            assert state["area"] == {
                "nx": 2,
                "ny": 2,
                "cell_size_m": 2.0,
                "origin_north_m": 0.0,
                "origin_east_m": 0.0,
            }  # from --world: its geometry, never its answers
            assert "interest" not in json.dumps(state)
            for t, north in ((1.0, 0.0), (2.0, 1.0)):
                peer.send_until(tel(t, north), lambda: [north, 0.5] in console.state()["track"], what="track point")
            for iid in (31, 32):
                peer.send_until(
                    request(iid, 1, 1),
                    lambda: peer.of(Ack, acked_type="LabelRequest", acked_id=iid),
                    what=f"request {iid} acked",
                )
            wait_for(lambda: len(console.state()["pending"]) == 2, 10, "both questions on the page")
            assert console.state()["waiting"]["image_id"] == 31
            assert console.call("/api/label", {"image_id": 31, "interesting": True})[0] == 200
            assert console.call("/api/label", {"image_id": 32, "interesting": False})[0] == 200
            assert console.call("/api/undo", {"image_id": 31}) == (200, {"ok": True, "image_id": 31})
            wait_for(lambda: peer.of(Label, image_id=32), 15, "the kept label over Zenoh")
            time.sleep(1.5)  # a whole grace more: the undone label must still not have gone
            assert peer.of(Label, image_id=31) == [] and peer.of(Label, image_id=32)[0].interesting is False
            assert [p["image_id"] for p in console.state()["pending"]] == [31]
        finally:
            rc, log = console.stop()
        assert rc == 0 and "Traceback" not in log, log
        assert [json.loads(x)["image_id"] for x in (data / "labels.jsonl").read_text().splitlines()] == [32]

        console = _Console(*args)  # the same data folder: the history, the track and the open question are back
        try:
            state = console.state()
            assert [(r["image_id"], r["interesting"], r["status"]) for r in state["recent"]] == [(32, False, "sent")]
            assert state["track"] == [[0.0, 0.5], [1.0, 0.5]]
            assert [p["image_id"] for p in state["pending"]] == [31]
        finally:
            rc, log = console.stop()
        assert rc == 0 and "Traceback" not in log, log
    finally:
        peer.close()


def test_command_without_a_station_says_it_needs_one_in_one_line(key_file):
    """With a key, corobot command asks the station for the run; nobody answering is one line, status 1."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    peer = Peer(listen=[endpoint], sub_key=False)  # a network with no station on it
    try:
        proc = corobot(
            "command", "--mission", M, "--connect", endpoint, "--timeout-s", "2", "--key", str(key_file), "pause"
        )
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 1, err
        lines = [line for line in err.splitlines() if line.startswith("corobot command: error:")]
        assert len(lines) == 1 and "no operator station answered" in lines[0], err
        assert "Traceback" not in err
    finally:
        peer.close()
