"""The mission record as a user meets it: a rehearsal's MCAP files, the tlog, `corobot replay`, data folders.

One short rehearsal (oracle bot, LAN preset, x20) is recorded once per module; the tests open its
records with the `mcap` package's own reader and compare them with the JSON-lines stores, replay it
to a Foxglove WebSocket client written here on the standard library, and re-publish it to a fresh
topside station over Zenoh.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import time

import pytest

from tests.harness.rehearsal import rehearse_argv


def corobot(*args, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "corobot", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kw,
    )


def read_jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "mission"
    result = subprocess.run(
        rehearse_argv(out, steps=40, preset="lan", time_scale=20, observation="oracle"),
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "\r" not in result.stderr and len(result.stderr.splitlines()) <= 8, result.stderr  # no bar in a log
    return out


def topics_of(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:  # the seeking reader: it needs the summary a clean close writes
        by_topic: dict[str, list] = {}
        for schema, channel, message in make_reader(f).iter_messages():
            by_topic.setdefault(channel.topic, []).append((schema, message))
    return by_topic


def ids(entries):
    return [json.loads(m.data)["image_id"] for _, m in entries]


def test_the_records_hold_every_request_and_label_the_stores_hold(mission):
    v = topics_of(mission / "vehicle" / "mission.mcap")
    t = topics_of(mission / "topside" / "mission.mcap")
    v_requests, v_labels = (read_jsonl(mission / "vehicle" / f"{name}.jsonl") for name in ("requests", "labels"))
    t_requests, t_labels = (read_jsonl(mission / "topside" / f"{name}.jsonl") for name in ("requests", "labels"))
    assert len(v_requests) >= 5 and len(v_labels) >= 5
    # every request the vehicle stored is one it sent, and the record has each exactly once
    assert ids(v["/vehicle/out/label_request"]) == [r["image_id"] for r in v_requests]
    # every label applied onboard arrived on the record; one labelled cell drawn per applied label
    assert {r["image_id"] for r in v_labels} <= set(ids(v["/vehicle/in/label"]))
    assert len(v["/vehicle/labels"]) == len(v_labels)
    # topside: each distinct request received and each label decided, as its store holds them
    assert sorted(set(ids(t["/topside/in/label_request"]))) == sorted(r["image_id"] for r in t_requests)
    assert sorted(set(ids(t["/topside/out/label"]))) == sorted(r["image_id"] for r in t_labels)
    assert len(t["/topside/in/label_request/sealed"]) == len(t["/topside/in/label_request"])
    assert len(t["/topside/labels"]) == len(t["/topside/out/label"])  # each label sent, drawn where it was asked
    # the executive's decisions and what it saw, one per step, with Foxglove's own schemas
    for topic, schema in (
        ("/vehicle/pose", "foxglove.PoseInFrame"),
        ("/vehicle/camera", "foxglove.CompressedImage"),
        ("/vehicle/plan", "foxglove.PosesInFrame"),
        ("/vehicle/decision", "corobot.decision"),
    ):
        assert len(v[topic]) == 40, topic
        assert v[topic][0][0].name == schema
    assert v["/vehicle/out/label_request"][0][0].name == "corobot.LabelRequest"
    assert v["/vehicle/out/label_request"][0][0].encoding == "jsonschema"
    assert len(v["/vehicle/reward_model"]) >= 1 and v["/vehicle/link_stats"]
    assert v["/vehicle/log"][0][0].name == "foxglove.Log"


def test_the_autopilot_tlog_opens_with_pymavlink_when_the_vehicle_writes_one(mission):
    from corobot.sim.rehearsal.rehearse import _vehicle_takes

    tlog = mission / "vehicle" / "mavlink.tlog"
    commands = (mission / "commands.txt").read_text()
    if not _vehicle_takes("--tlog"):  # the adapter's --tlog is not there yet: rehearse must not ask for it
        assert "--tlog" not in commands and not tlog.exists()
        return
    assert f"--tlog {tlog}" in commands
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    types = set()
    while (msg := log.recv_match()) is not None:
        types.add(msg.get_type())
    assert "HEARTBEAT" in types and ("LOCAL_POSITION_NED" in types or "GLOBAL_POSITION_INT" in types), types


# ---------------------------------------------------------------- Foxglove
class FoxgloveClient:
    """Just enough of the Foxglove WebSocket protocol (RFC 6455 framing; "advertise", "subscribe", binary
    message data: opcode 1, uint32 subscription id, uint64 log time, payload), on the standard library."""

    def __init__(self, port: int, timeout_s: float = 10.0, subprotocol: str = "foxglove.sdk.v1") -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                f"Sec-WebSocket-Protocol: {subprotocol}\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            head += self._exact(1)
        assert b" 101 " in head.split(b"\r\n", 1)[0], head
        # the server chose the protocol the client offered, by the name it offered (RFC 6455 4.1)
        assert f"sec-websocket-protocol: {subprotocol}".encode() in head.lower(), head
        expected_accept = base64.b64encode(
            hashlib.sha1((key + "258EAFA5-E914-47DA-95CA-C5AB0DC85B11").encode()).digest()
        )
        assert b"sec-websocket-accept: " + expected_accept.lower() in head.lower(), head
        self.channels: dict[int, dict] = {}
        self.subscriptions: dict[int, int] = {}

    def _exact(self, n: int) -> bytes:
        out = b""
        while len(out) < n:
            chunk = self.sock.recv(n - len(out))
            if not chunk:
                raise ConnectionError("closed")
            out += chunk
        return out

    def _frame(self) -> tuple[int, bytes]:
        b0, b1 = self._exact(2)
        n = b1 & 0x7F
        if n == 126:
            (n,) = struct.unpack(">H", self._exact(2))
        elif n == 127:
            (n,) = struct.unpack(">Q", self._exact(8))
        return b0 & 0x0F, self._exact(n)  # a server never masks

    def _send(self, obj: dict) -> None:
        data, mask = json.dumps(obj).encode(), os.urandom(4)
        n = len(data)
        length = bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n)
        self.sock.sendall(b"\x81" + length + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(data)))

    def collect(self, done, timeout_s: float) -> list[tuple[str, int, bytes]]:
        """Subscribe to every advertised channel; (topic, log time ns, payload) until ``done(messages)``."""
        got: list[tuple[str, int, bytes]] = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not done(got):
            self.sock.settimeout(max(0.1, deadline - time.monotonic()))
            try:
                op, data = self._frame()
            except socket.timeout:
                break
            if op == 1 and json.loads(data).get("op") == "advertise":
                subs = []
                for ch in json.loads(data)["channels"]:
                    self.channels[ch["id"]] = ch
                    self.subscriptions[len(self.subscriptions) + 1] = ch["id"]
                    subs.append({"id": len(self.subscriptions), "channelId": ch["id"]})
                self._send({"op": "subscribe", "subscriptions": subs})
            elif op == 2 and data[:1] == b"\x01":
                sub, log_time = struct.unpack_from("<IQ", data, 1)
                got.append((self.channels[self.subscriptions[sub]]["topic"], log_time, data[13:]))
            elif op == 8:
                break
        return got

    def close(self) -> None:
        try:
            self.sock.sendall(b"\x88\x80" + os.urandom(4))
        finally:
            self.sock.close()


def wait_for_line(proc, pattern: str, timeout_s: float = 60.0) -> re.Match:
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        if m := re.search(pattern, line):
            return m
    raise AssertionError(f"no line matching {pattern!r} in: {''.join(seen)}")


@pytest.mark.parametrize("subprotocol", ["foxglove.sdk.v1", "foxglove.websocket.v1"])
def test_replay_to_a_foxglove_websocket_client_carries_every_channel(mission, subprotocol):
    from corobot.shared.record import read_record

    recorded: dict[str, int] = {}
    for side in ("vehicle", "topside"):
        for m in read_record(mission / side / "mission.mcap")[0]:
            if not m.topic.endswith("/sealed"):
                recorded[m.topic] = recorded.get(m.topic, 0) + 1
    proc = corobot("replay", mission, "--foxglove-port", 0, "--speed", 20)
    try:
        port = int(wait_for_line(proc, r"foxglove: ws://127\.0\.0\.1:(\d+)").group(1))
        client = FoxgloveClient(port, subprotocol=subprotocol)  # the old name too: older Foxglove, Lichtblick
        got = client.collect(lambda g: len(g) >= sum(recorded.values()), timeout_s=60)
        client.close()
        advertised = {ch["topic"]: ch for ch in client.channels.values()}
        assert set(advertised) == set(recorded)  # every recorded channel, the sealed payloads excepted
        assert advertised["/vehicle/camera"]["schemaName"] == "foxglove.CompressedImage"
        assert advertised["/vehicle/out/label_request"]["encoding"] == "json"
        counts: dict[str, int] = {}
        for topic, _, _ in got:
            counts[topic] = counts.get(topic, 0) + 1
        assert counts == recorded
        times = [t for _, t, _ in got]
        assert times == sorted(times)  # in log-time order, with the recorded times
        (first,) = [p for topic, _, p in got if topic == "/vehicle/decision"][:1]
        assert "planned_reward" in json.loads(first)
        proc.send_signal(signal.SIGINT)  # it serves until Ctrl-C
        assert proc.wait(timeout=15) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_lines(proc, patterns: list[str], timeout_s: float = 60.0) -> dict[str, re.Match]:
    """Read ``proc``'s output until every pattern has matched a line (in any order)."""
    found: dict[str, re.Match] = {}
    while len(found) < len(patterns):
        m = wait_for_line(proc, "|".join(f"(?:{p})" for p in patterns if p not in found), timeout_s)
        found.update({p: re.search(p, m.string) for p in patterns if p not in found and re.search(p, m.string)})
    return found


def test_replay_to_a_new_topside_station_shows_it_the_requests_and_a_used_one_refuses_them(mission, tmp_path):
    import urllib.request

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    fresh = tmp_path / "fresh"
    # a new data folder joining the recorded run (its run id): recordings of another run would be refused
    station = corobot(
        "topside",
        "--mission",
        "demo",
        "--key",
        mission / "mission.key",
        "--data",
        fresh,
        "--join-run",
        mission / "topside" / "run.json",
        "--listen",
        endpoint,
        "--operator",
        "web",
        "--web-port",
        0,
    )
    try:
        login = r"open (http://127\.0\.0\.1:\d+/)\?token=(\S+)"
        page = wait_for_lines(station, [r"topside station up", login])[login]
        replay = subprocess.run(
            [sys.executable, "-m", "corobot", "replay", mission, "--connect", endpoint, "--speed", "20"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert replay.returncode == 0, replay.stdout + replay.stderr
        sent = int(re.search(r"(\d+) sealed messages published", replay.stdout).group(1))
        expected = sorted(r["image_id"] for r in read_jsonl(mission / "topside" / "requests.jsonl"))
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(read_jsonl(fresh / "requests.jsonl")) < len(expected):
            time.sleep(0.2)
        assert sorted(r["image_id"] for r in read_jsonl(fresh / "requests.jsonl")) == expected
        assert sent >= len(expected)
        from urllib.parse import unquote

        request = urllib.request.Request(
            page.group(1) + "api/state", headers={"Authorization": f"Bearer {unquote(page.group(2))}"}
        )
        with urllib.request.urlopen(request, timeout=10) as response:  # what the operator's console shows
            state = json.loads(response.read())
        assert sorted(img["image_id"] for img in state["images"]) == expected
    finally:
        station.send_signal(signal.SIGINT)
        station.wait(timeout=30)
        station.stdout.close()
    # The mission's own station saw them all: to it they are replays, refused and counted, never stored.
    before = len(read_jsonl(mission / "topside" / "requests.jsonl"))
    station = corobot(
        "topside",
        "--mission",
        "demo",
        "--key",
        mission / "mission.key",
        "--data",
        mission / "topside",
        "--listen",
        endpoint,
        "--operator",
        "oracle",
        "--world",
        mission / "world.npz",
        "--no-record",
    )
    try:
        wait_for_line(station, r"topside station up")
        replay = subprocess.run(
            [sys.executable, "-m", "corobot", "replay", mission, "--connect", endpoint, "--speed", "20"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert replay.returncode == 0, replay.stdout + replay.stderr
    finally:
        station.send_signal(signal.SIGINT)
        out, _ = station.communicate(timeout=30)
    assert len(read_jsonl(mission / "topside" / "requests.jsonl")) == before
    assert re.search(r"refused .*replay", out), out[-2000:]


def test_a_recording_replayed_into_a_new_run_is_refused_whole(mission, tmp_path):
    """Issue 17: the same mission id and key, a fresh station data folder (a new run): every recorded message
    replayed into it is refused, none stored or shown."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    fresh = tmp_path / "new-run"
    station = corobot(
        "topside",
        "--mission",
        "demo",
        "--key",
        mission / "mission.key",
        "--data",
        fresh,
        "--listen",
        endpoint,
        "--operator",
        "oracle",
        "--world",
        mission / "world.npz",
        "--no-record",
    )
    try:
        wait_for_line(station, r"topside station up")
        replay = subprocess.run(
            [sys.executable, "-m", "corobot", "replay", mission, "--connect", endpoint, "--speed", "20"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert replay.returncode == 0, replay.stdout + replay.stderr
        sent = int(re.search(r"(\d+) sealed messages published", replay.stdout).group(1))
        time.sleep(1.0)  # the last of them reaches the station
    finally:
        station.send_signal(signal.SIGINT)
        out, _ = station.communicate(timeout=30)
    assert sent > 0
    assert read_jsonl(fresh / "requests.jsonl") == []
    m = re.search(
        r"refused \(authentication\): forged=(\d+) replayed=(\d+) unkeyed=(\d+) malformed=(\d+) "
        r"other-run=(\d+) future=(\d+)",
        out,
    )
    assert m, out[-2000:]
    assert sum(map(int, m.groups())) >= sent, (sent, m.group(0), out[-2000:])  # every one refused, counted


def test_a_data_folder_of_another_mission_is_refused_in_one_line(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    first = subprocess.run(
        [
            sys.executable,
            "-m",
            "corobot",
            "topside",
            "--mission",
            "dive7",
            "--insecure",
            "--operator",
            "web",
            "--web-port",
            "0",
            "--listen",
            endpoint,
            "--exit-after-s",
            "0.5",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert first.returncode == 0, first.stderr
    assert (tmp_path / "topside-data" / "dive7" / "mission.mcap").exists()  # the default: one folder per mission
    second = subprocess.run(
        [
            sys.executable,
            "-m",
            "corobot",
            "topside",
            "--mission",
            "dive8",
            "--insecure",
            "--listen",
            endpoint,
            "--data",
            "topside-data/dive7",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert second.returncode == 2
    (line,) = second.stderr.strip().splitlines()
    assert line.startswith("corobot topside: error: --data:") and "dive7" in line and "dive8" in line


def test_a_vehicle_killed_and_restarted_leaves_a_readable_record_and_starts_a_new_one(tmp_path):
    """kill -9 mid-mission (the fault harness, tests/harness/faults.py): the first run's file has no summary but
    reads to its last chunk; the restart records to mission-2.mcap; together they hold the requests."""
    from corobot.shared.record import read_record, record_files
    from tests.harness.faults import Row, Settings, run_row

    settings = Settings(steps=50, preset="lan", time_scale=40.0, operator="oracle", observation="oracle")
    row = run_row(Row("kill -9 vehicle", kill=("vehicle",), kill_at_step=25), settings, tmp_path / "m")
    assert row["mission_complete"] and row["restarts"] == 1, row["problems"]
    first, second = record_files(tmp_path / "m" / "vehicle")
    assert (first.name, second.name) == ("mission.mcap", "mission-2.mcap")
    before, cut = read_record(first)
    after, cut_after = read_record(second)
    assert cut and not cut_after  # killed mid-chunk; closed cleanly at the end
    decided = [json.loads(m.data)["step"] for m in before if m.topic == "/vehicle/decision"]
    assert 10 <= len(decided) and decided == list(range(len(decided)))  # up to about a second before the kill
    stored = [r["image_id"] for r in read_jsonl(tmp_path / "m" / "vehicle" / "requests.jsonl")]
    asked_before, asked_after = (
        [json.loads(m.data)["image_id"] for m in run if m.topic == "/vehicle/out/label_request"]
        for run in (before, after)
    )
    # in send order: what the record lacks is only the unflushed tail of the killed run (its last
    # flush_period_s of wall time), between the two runs' records
    assert asked_before and asked_after, (asked_before, asked_after)
    assert stored[: len(asked_before)] == asked_before and stored[-len(asked_after) :] == asked_after, stored
    assert len(stored) >= len(asked_before) + len(asked_after)


def test_sigterm_closes_the_station_s_record_cleanly(tmp_path):
    from mcap.reader import make_reader

    station = corobot(
        "topside",
        "--mission",
        "m1",
        "--insecure",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--operator",
        "web",
        "--web-port",
        0,
        "--data",
        tmp_path / "t",
    )
    try:
        wait_for_line(station, r"topside station up")
        station.send_signal(signal.SIGTERM)
        assert station.wait(timeout=15) == 0
    finally:
        if station.poll() is None:
            station.kill()
        station.stdout.close()
    with open(tmp_path / "t" / "mission.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()  # written only by a clean close
        logs = [m for _, ch, m in reader.iter_messages() if ch.topic == "/topside/log"]
    assert summary is not None and summary.statistics.message_count >= 1 and logs


def test_a_record_that_cannot_be_written_or_a_foxglove_port_in_use_is_one_fault_line(tmp_path, mission):
    data = tmp_path / "v"
    (data / "mission.mcap").mkdir(parents=True)  # in the way of the vehicle's record
    vehicle = subprocess.run(
        [
            sys.executable,
            "-m",
            "corobot",
            "vehicle",
            "--area",
            "9x9",
            "--cell-size-m",
            "2",
            "--insecure",
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
            "--data",
            str(data),
            "--mavlink",
            f"udpin:127.0.0.1:{free_port()}",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert vehicle.returncode == 1, vehicle.stderr
    last = vehicle.stderr.strip().splitlines()[-1]
    assert last.startswith("corobot vehicle: error: cannot write the mission record") and "--no-record" in last
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        replay = subprocess.run(
            [sys.executable, "-m", "corobot", "replay", str(mission), "--foxglove-port", str(busy.getsockname()[1])],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert replay.returncode == 1
    (line,) = replay.stderr.strip().splitlines()
    assert line.startswith("corobot replay: error: cannot serve Foxglove on 127.0.0.1:") and "--foxglove-port" in line
