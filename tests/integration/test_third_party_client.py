"""A real third-party MAVLink client (MAVSDK, the C++ library, via its PyPI binding `mavsdk`) flies `corobot sim`.

The simulator runs as a user runs it (``python -m sim.autopilot.cli``), the
client in its own process: it discovers the autopilot from its heartbeat,
arms with Action, uploads a mission with MissionRaw (MISSION_COUNT /
MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK, MAVSDK's own
implementation), starts it with MAV_CMD_MISSION_START through MavlinkDirect
(MAVSDK 4.1 cannot translate flight modes for ArduPilot MAV_TYPE_SUBMARINE, so
MissionRaw.start_mission() is not usable with any ArduSub, this default frame
included; tests/integration/test_mavsdk_mission.py flies start_mission() on
``--frame copter|rover``), follows progress and position telemetry until the
mission is finished, and downloads the mission back. A pymavlink-only fallback
(mavutil + mavwp as a scripted GCS) runs too, so the same flow is checked even
where the MAVSDK wheel is unavailable.

MAVProxy, as a user runs it (``mavproxy.py --daemon``), checks what a ground
station does on connect: the documented one-word signing key matches, the
default parameter download (MAVFTP first) falls back at once because MAVFTP is
refused with a NAK (a raw pymavlink MAVFTP request guards that too), and no
false fence breach is reported.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

CLIENT = textwrap.dedent("""
    import json, math, sys, time
    from mavsdk import Mavsdk, Configuration, ComponentType
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission_raw import MissionRaw, MissionItem
    from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
    from mavsdk.plugins.telemetry import Telemetry

    def out(**kw):
        print(json.dumps(kw), flush=True)

    port = int(sys.argv[1])
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    m.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = m.first_autopilot(15.0)
    if system is None:
        out(event="no_autopilot"); sys.exit(1)
    out(event="discovered", autopilot=int(system.autopilot_type()), vehicle=int(system.vehicle_type()))
    action, mission, tel, direct = Action(system), MissionRaw(system), Telemetry(system), MavlinkDirect(system)
    lat0, lon0 = 42.3601, -71.0942
    def wp(seq, dn, de):
        lat = lat0 + math.degrees(dn / 6371008.8)
        lon = lon0 + math.degrees(de / (6371008.8 * math.cos(math.radians(lat0))))
        return MissionItem(seq=seq, frame=6, command=16, current=int(seq == 0), autocontinue=1, param1=0.0,
                           param2=1.0, param3=0.0, param4=float("nan"), x=int(round(lat * 1e7)),
                           y=int(round(lon * 1e7)), z=-1.0, mission_type=0)
    mission.upload_mission([wp(0, 0, 0), wp(1, 6, 0), wp(2, 6, 6)])
    out(event="uploaded")
    action.arm()
    deadline = time.time() + 10
    while time.time() < deadline and not tel.armed():
        time.sleep(0.05)
    out(event="armed", armed=bool(tel.armed()))
    ack = direct.send_command(MavlinkMessage(message_name="COMMAND_LONG", target_system_id=1, target_component_id=1,
        fields_json=json.dumps({"target_system": 1, "target_component": 1, "command": 300, "confirmation": 0,
                                "param1": 0, "param2": 0, "param3": 0, "param4": 0, "param5": 0, "param6": 0,
                                "param7": 0})))
    out(event="mission_start", ack=json.loads(ack.fields_json))
    deadline = time.time() + 30
    while time.time() < deadline and not mission.is_mission_finished():
        time.sleep(0.1)
    p = tel.position()
    prog = mission.mission_progress()
    out(event="finished", finished=bool(mission.is_mission_finished()), lat=p.latitude_deg, lon=p.longitude_deg,
        rel_alt=p.relative_altitude_m, current=prog.current, total=prog.total, mode=str(tel.flight_mode()))
    items = mission.download_mission()
    out(event="downloaded", seqs=[it.seq for it in items], commands=[it.command for it in items])
    action.disarm()
    out(event="disarmed")
""")


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_sim(port, *extra, signing_key=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if signing_key is not None:  # from the environment: never on the command line
        env["COROBOT_MAVLINK_SIGNING_KEY"] = signing_key
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "corobot.sim.autopilot.cli",
            "--mavlink",
            f"udpout:127.0.0.1:{port}",
            "--time-scale",
            "5",
            "--log-level",
            "WARNING",
            *extra,
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def stop_sim(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def test_mavsdk_discovers_arms_uploads_and_flies_a_mission(tmp_path):
    pytest.importorskip("mavsdk", minversion="4.0")
    port = free_udp_port()
    sim = start_sim(port)
    script = tmp_path / "mavsdk_client.py"
    script.write_text(CLIENT)
    try:
        client = subprocess.run([sys.executable, str(script), str(port)], capture_output=True, text=True, timeout=90)
    finally:
        rc = stop_sim(sim)
    events = {}
    for line in client.stdout.splitlines():
        if line.startswith("{"):
            e = json.loads(line)
            events[e["event"]] = e
    assert client.returncode == 0, client.stdout + client.stderr[-3000:]
    assert events["discovered"]["vehicle"] != 0
    assert events["armed"]["armed"]
    assert events["mission_start"]["ack"]["result"] == 0  # MAV_RESULT_ACCEPTED
    fin = events["finished"]
    assert fin["finished"] and fin["current"] == fin["total"]
    north = (fin["lat"] - 42.3601) * 111_195.0
    assert north == pytest.approx(6.0, abs=1.5) and fin["rel_alt"] == pytest.approx(-1.0, abs=0.6)
    assert events["downloaded"]["seqs"] == [0, 1, 2] and events["downloaded"]["commands"] == [16, 16, 16]
    assert "disarmed" in events
    assert rc == 0, sim.stderr.read() if sim.stderr else ""  # SIGINT: clean exit


def test_pymavlink_mavwp_scripted_gcs_flies_a_mission():
    """pymavlink's own tooling (mavutil + mavwp.MAVWPLoader) as an independent scripted GCS."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil, mavwp

    port = free_udp_port()
    sim = start_sim(port)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, dialect="ardupilotmega")
    try:
        assert gcs.wait_heartbeat(timeout=15) is not None
        assert gcs.flightmode == "MANUAL"  # ArduSub mode names resolve in pymavlink
        m = gcs.mav
        wp = mavwp.MAVWPLoader(target_system=1, target_component=1)
        lat0, lon0 = 42.3601, -71.0942
        for seq, (dlat, dlon) in enumerate([(0, 0), (5e-5, 0), (5e-5, 5e-5)]):
            wp.add(
                m.mission_item_int_encode(
                    1, 1, seq, 6, 16, 0, 1, 0, 1.0, 0, 0, int((lat0 + dlat) * 1e7), int((lon0 + dlon) * 1e7), -1.0
                )
            )
        m.mission_count_send(1, 1, wp.count())
        deadline = time.monotonic() + 20
        ack = None
        while time.monotonic() < deadline and ack is None:
            msg = gcs.recv_match(
                type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=1
            )
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                ack = msg
            else:
                m.send(wp.wp(msg.seq))
        assert ack is not None and ack.type == 0
        gcs.set_mode("GUIDED")
        gcs.arducopter_arm()
        assert gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10) is not None
        m.command_long_send(1, 1, 300, 0, 0, 0, 0, 0, 0, 0, 0)
        reached = set()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and 2 not in reached:
            msg = gcs.recv_match(type="MISSION_ITEM_REACHED", blocking=True, timeout=1)
            if msg is not None:
                reached.add(msg.seq)
        assert reached == {1, 2}
        assert gcs.flightmode == "AUTO" and gcs.motors_armed()
    finally:
        gcs.close()
        assert stop_sim(sim) == 0


def test_mavftp_request_gets_a_nak_at_once_over_udp():
    """The fast path for ground stations: MAVFTP "open @PARAM/param.pck" is refused at once (NAK FileNotFound),
    so MAVProxy / QGroundControl fall back to PARAM_REQUEST_LIST instead of retrying for seconds."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    port = free_udp_port()
    sim = start_sim(port)
    gcs = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="ardupilotmega"
    )
    try:
        assert gcs.wait_heartbeat(timeout=15) is not None
        name = b"@PARAM/param.pck"
        # seq 41, session 0, OpenFileRO (4), size, req_opcode, burst_complete, padding, offset; then the path
        request = (41).to_bytes(2, "little") + bytes([0, 4, len(name), 0, 0, 0]) + bytes(4) + name
        sent = time.monotonic()
        gcs.mav.file_transfer_protocol_send(0, 1, 1, list(request.ljust(251, b"\0")))
        reply = gcs.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=5)
        waited_s = time.monotonic() - sent
        assert reply is not None, "no MAVFTP answer: clients would retry until they time out"
        payload = bytes(reply.payload)
        assert (reply.target_system, reply.target_component) == (255, 190)
        assert int.from_bytes(payload[0:2], "little") == 42  # request seq + 1
        # NAK, 1 byte of data, answering OpenFileRO, FileNotFound
        assert (payload[3], payload[4], payload[5], payload[12]) == (129, 1, 4, 10)
        assert waited_s < 1.0
    finally:
        gcs.close()
        assert stop_sim(sim) == 0


class MAVProxy:
    """`mavproxy.py --daemon` as a user runs it, its output lines timestamped as they arrive."""

    def __init__(self, port, cwd, *cmds):
        exe = Path(sys.executable).with_name("mavproxy.py")
        argv = [sys.executable, str(exe), "--master", f"udpin:127.0.0.1:{port}", "--daemon", "--non-interactive"]
        if cmds:
            argv += ["--cmd", "; ".join(cmds)]
        self.proc = subprocess.Popen(argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines = []  # (monotonic time, line)
        import threading

        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append((time.monotonic(), line.rstrip()))

    def wait_for(self, text, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, line in list(self.lines):
                if text in line:
                    return t
            time.sleep(0.02)
        return None

    def output(self):
        return "\n".join(line for _, line in self.lines)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(5)


def test_mavproxy_downloads_parameters_at_once_signed_with_the_documented_one_word_key(tmp_path):
    """docs/mavlink.md's claim, checked with MAVProxy itself: `corobot sim --signing-key-file FILE` (here
    $COROBOT_MAVLINK_SIGNING_KEY) holding WORD and MAVProxy's
    `signing key WORD` match; its default parameter download (MAVFTP first) then takes about a second, not 12 s,
    and it reports no fence breach. A two-word passphrase cannot match (MAVProxy hashes only the first word)."""
    if not Path(sys.executable).with_name("mavproxy.py").exists():
        pytest.skip("MAVProxy is not installed in this environment")
    port = free_udp_port()
    sim = start_sim(port, "--time-scale", "1", signing_key="CorobotSigning1")
    gcs = MAVProxy(port, tmp_path, "signing key CorobotSigning1")
    try:
        seen = gcs.wait_for("Detected vehicle", 15)
        assert seen is not None, gcs.output()
        got = gcs.wait_for("Received 8 parameters", 8)
        assert got is not None, gcs.output()  # signed PARAM_REQUEST_LIST accepted: the keys match
        assert got - seen < 4.0, gcs.output()  # the silent-MAVFTP simulator took 12 s here
        assert "fence breach" not in gcs.output() and "ftp" not in gcs.output().lower(), gcs.output()
    finally:
        gcs.stop()
        assert stop_sim(sim) == 0
    port = free_udp_port()
    sim = start_sim(port, "--time-scale", "1", signing_key="corobot signing")
    gcs = MAVProxy(port, tmp_path, "signing key corobot signing")
    try:
        assert gcs.wait_for("Detected vehicle", 15) is not None, gcs.output()
        assert gcs.wait_for("Received 8 parameters", 4) is None, gcs.output()
    finally:
        gcs.stop()
        stop_sim(sim)
    assert "MAVProxy will not match it" in sim.stderr.read()  # the simulator warned about the second word


@pytest.mark.parametrize(
    "frame, accepted, refused",
    [
        ("sub", ["STABILIZE", "ACRO", "ALT_HOLD", "POSHOLD", "SURFACE", "MANUAL"], ["CIRCLE"]),
        ("rover", ["HOLD", "LOITER", "RTL", "GUIDED", "MANUAL"], ["CIRCLE", "FOLLOW"]),
    ],
)
def test_modes_set_by_name_with_pymavlink_as_mavproxy_does(frame, accepted, refused):
    """MAVProxy's `mode NAME` is pymavlink's set_mode(NAME): the name -> number table is pymavlink's, per MAV_TYPE."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    port = free_udp_port()
    sim = start_sim(port, "--frame", frame)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, dialect="ardupilotmega")

    def set_mode(name):
        gcs.set_mode(name)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE, name
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        return ack.result, mavutil.mode_string_v10(hb)

    try:
        assert gcs.wait_heartbeat(timeout=15) is not None
        for name in accepted:
            assert set_mode(name) == (mavutil.mavlink.MAV_RESULT_ACCEPTED, name)
        for name in refused:
            assert set_mode(name) == (mavutil.mavlink.MAV_RESULT_DENIED, accepted[-1])  # refused: mode unchanged
    finally:
        gcs.close()
        assert stop_sim(sim) == 0
