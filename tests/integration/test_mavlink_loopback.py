"""MavlinkVehicle <-> simulated autopilot over real loopback sockets (UDP and TCP)."""

import os
import socket
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from corobot.shared.clock import ScaledClock  # noqa: E402
from corobot.shared.errors import CorobotError  # noqa: E402
from corobot.sim.autopilot.modes import MODE_GUIDED, MODE_MANUAL  # noqa: E402
from corobot.sim.autopilot.server import SimServer, SimServerConfig  # noqa: E402
from corobot.vehicle.mavlink_adapter import MavlinkConfig, MavlinkVehicle  # noqa: E402

SCALE = 10.0  # simulated seconds per wall second, in both "processes"


def free_port(kind=socket.SOCK_DGRAM):
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RunningSim:
    def __init__(self, endpoint, **kw):
        self.server = SimServer(SimServerConfig(endpoints=(endpoint,), time_scale=SCALE, **kw))
        self.server.setup()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.server.run, args=(self.stop,), daemon=True)
        self.thread.start()

    def close(self):
        self.stop.set()
        self.thread.join(5)
        self.server.shutdown()


@pytest.fixture
def udp_sim():
    port = free_port()
    sims = []

    def start(**kw):
        sim = RunningSim(f"udpout:127.0.0.1:{port}", **kw)
        sims.append(sim)
        return sim, f"udpin:127.0.0.1:{port}"

    yield start
    for sim in sims:
        sim.close()


def pump_until(vehicle, cond, timeout_s=10.0, what="condition"):
    """Step the vehicle until cond() holds; fail after timeout_s wall seconds."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        vehicle.step(vehicle.clock.now())
        if cond():
            return
        time.sleep(0.002)
    raise AssertionError(f"timed out waiting for {what}; state {vehicle.state()}, last error {vehicle.last_error}")


def adapter(connection, **kw):
    cfg = MavlinkConfig(connection=connection, setup_timeout_s=30.0, heartbeat_timeout_s=3.0, **kw)
    v = MavlinkVehicle(cfg, clock=ScaledClock(SCALE))
    return v


def near(v, n, e, tol):
    s = v.state()
    return s is not None and abs(s.north_m - n) <= tol and abs(s.east_m - e) <= tol


def test_guided_flight_through_waypoints(udp_sim):
    sim, conn = udp_sim()
    v = adapter(conn, depth_m=1.0)
    v.setup()
    try:
        s = v.state()
        assert s.armed and s.mode == "GUIDED" and s.link_ok
        assert v.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        v.goto([(8.0, 0.0), (8.0, 8.0)])
        pump_until(v, lambda: near(v, 8.0, 8.0, 0.3), what="arrival at (8, 8)")
        assert v.state().depth_m == pytest.approx(1.0, abs=0.3)
        v.hold()
        pump_until(v, lambda: v.state().speed_m_s < 0.05, what="hold")
    finally:
        v.shutdown()


def test_mission_upload_fly_download_clear(udp_sim):
    sim, conn = udp_sim()
    v = adapter(conn, mode="mission", acceptance_radius_m=1.0)
    v.setup()
    try:
        plan = [(6.0, 0.0), (6.0, 6.0), (0.0, 6.0)]
        v.goto(plan)
        pump_until(v, lambda: v.transfer is not None and v.transfer.state == "done", what="upload")
        pump_until(v, lambda: v.state().mode == "AUTO", what="AUTO")
        pump_until(
            v,
            lambda: sim.server.core.mission_state == mavlink.MISSION_STATE_COMPLETE,
            timeout_s=20,
            what="mission complete",
        )
        pump_until(v, lambda: near(v, 0.0, 6.0, 0.3), what="holding at the last waypoint")
        assert len(sim.server.core.missions.items()) == len(plan) + 1  # home + waypoints
        t = v.start_mission_download()
        pump_until(v, lambda: t.state != "busy", what="download")
        assert t.state == "done" and [m.seq for m in t.items] == [0, 1, 2, 3]
        o = sim.server.core.config.origin
        for msg, (n, e) in zip(t.items[1:], plan):
            north, east, _ = o.geodetic_to_ned(msg.x / 1e7, msg.y / 1e7, 0.0)
            assert (north, east) == pytest.approx((n, e), abs=0.05)
        t = v.start_mission_clear()
        pump_until(v, lambda: t.state != "busy", what="clear")
        assert t.state == "done" and sim.server.core.missions.items() == []
    finally:
        v.shutdown()


def test_heartbeat_loss_and_recovery_rearms_and_remodes(udp_sim):
    sim, conn = udp_sim()
    v = adapter(conn)
    v.setup()
    try:
        sim.server.pause()
        pump_until(v, lambda: not v.state().link_ok, what="link loss")
        # While the link is down the autopilot 'rebooted': disarmed, MANUAL.
        core = sim.server.core
        core.armed, core.mode = False, MODE_MANUAL
        sim.server.resume()
        pump_until(v, lambda: v.state().link_ok, what="link back")
        pump_until(v, lambda: core.armed and core.mode == MODE_GUIDED, what="re-arm and GUIDED")
        v.goto([(3.0, 0.0)])
        pump_until(v, lambda: near(v, 3.0, 0.0, 0.3), what="flight after recovery")
    finally:
        v.shutdown()


def test_signing_both_sides_and_unsigned_command_refused(udp_sim):
    sim, conn = udp_sim(signing_key="corobot test passphrase")
    v = adapter(conn, signing_key="corobot test passphrase")
    v.setup()  # signed heartbeats, commands and acks all verify
    v.shutdown()
    # An unsigned GCS: it cannot verify our signed traffic and its commands are refused.
    port = int(conn.rsplit(":", 1)[1])
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250, dialect="ardupilotmega")
    try:
        core = sim.server.core
        core.armed = False
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and sim.server.refused_signatures == 0:
            gcs.recv_msg()  # learns the sim's address from its (to us undecodable) signed packets
            try:
                gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            except OSError:  # nothing received yet: no address to send to
                pass
            time.sleep(0.01)
        assert sim.server.refused_signatures > 0
        assert not core.armed
    finally:
        gcs.close()
    # A wrongly keyed adapter never hears a valid heartbeat: setup fails with a clear error.
    bad = MavlinkVehicle(
        MavlinkConfig(connection=conn, signing_key="wrong key", setup_timeout_s=1.0), clock=ScaledClock(1.0)
    )
    with pytest.raises(CorobotError, match="no HEARTBEAT"):
        bad.setup()


def test_malformed_bytes_are_ignored_by_the_sim():
    port = free_port()
    sim = RunningSim(f"udpin:127.0.0.1:{port}")
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250, dialect="ardupilotmega")
    try:
        garbage = [
            b"\x00" * 40,
            b"\xfd\xff" + bytes(range(200)),
            b"\xfe\x09\x00\x01\x01\x00" + b"\x00" * 7,
            os.urandom(300),
        ]
        good = mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        ).pack(gcs.mav)
        corrupt = bytearray(good)
        corrupt[-1] ^= 0xFF  # bad CRC
        for g in garbage + [bytes(corrupt)]:
            gcs.write(g)
        deadline = time.monotonic() + 5
        ack = None
        while time.monotonic() < deadline and ack is None:
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert sim.server.core.armed and sim.server.bad_packets > 0
        assert sim.thread.is_alive()
    finally:
        gcs.close()
        sim.close()


def test_tcp_transport_like_sitl_5760():
    port = free_port(socket.SOCK_STREAM)
    sim = RunningSim(f"tcpin:127.0.0.1:{port}")
    v = adapter(f"tcp:127.0.0.1:{port}")
    try:
        v.setup()
        assert v.state().armed
    finally:
        v.shutdown()
        sim.close()


def test_setup_times_out_with_a_clear_error():
    v = MavlinkVehicle(MavlinkConfig(connection=f"udpin:127.0.0.1:{free_port()}", setup_timeout_s=0.5))
    with pytest.raises(CorobotError, match="no HEARTBEAT from an autopilot"):
        v.setup()


def test_sim_process_resumes_where_its_state_file_left_the_vehicle(tmp_path, caplog):
    """--state: a restarted simulator puts the vehicle back where it was (not at the map centre) and says so."""
    import json
    import logging

    from corobot.sim.autopilot.server import SimProcess

    state = tmp_path / "sim-state.json"

    def process():
        return SimProcess(
            SimServerConfig(
                endpoints=(f"udpout:127.0.0.1:{free_port()}",),
                time_scale=SCALE,
                world="voronoi:1,size=12,topics=4",
                mission_id="t",
                camera_px=16,
                zenoh_listen=(f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}",),
                state_file=str(state),
            )
        )

    first = process()
    first.setup()
    try:
        s = first.server.core.vehicle.state
        assert (s.north_m, s.east_m) == first.world_file.centre_ned()  # no state yet: the map centre
    finally:
        first.shutdown()
    saved = json.loads(state.read_text())  # written at shutdown
    assert (saved["north_m"], saved["east_m"]) == first.world_file.centre_ned()
    state.write_text(json.dumps({**saved, "north_m": 3.0, "east_m": 9.0, "depth_m": 2.0, "heading_rad": 1.0}))
    caplog.set_level(logging.INFO, logger="corobot.sim.autopilot.server")
    again = process()
    again.setup()
    try:
        s = again.server.core.vehicle.state
        assert (s.north_m, s.east_m, s.depth_m, s.heading_rad) == (3.0, 9.0, 2.0, 1.0)
        assert "resumed at cell (3, 9)" in caplog.text
    finally:
        again.shutdown()
