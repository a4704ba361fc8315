"""MavlinkVehicle against an autopilot that is not ours: MAVSDK's server-side autopilot (C++ MAVSDK via `mavsdk`).

MAVSDK's server plugins make a process act as a flight controller: ActionServer answers arming and
MAV_CMD_DO_SET_MODE, MissionRawServer the mission protocol, TelemetryServer sends HOME_POSITION and
LOCAL_POSITION_NED; the server component sends HEARTBEAT and AUTOPILOT_VERSION. It runs in its own process
(below), sending to the adapter over loopback UDP. What it is, from its source
(action_server_impl.cpp, server_component_impl.cpp):

* its HEARTBEAT says MAV_AUTOPILOT_GENERIC (the C API cannot set another flight stack) and the MAV_TYPE it is
  configured with, but its modes are PX4's (custom_mode = main << 16 | sub << 24);
* DO_SET_MODE to Hold (AUTO.LOITER) is always TEMPORARILY_REJECTED: ActionServer allows only Manual,
  Mission, RTL, Takeoff, Land, Stabilized and Offboard; MAV_CMD_MISSION_START and DO_REPOSITION go
  unanswered.

So: as it reports itself it is refused at once in one line; told it uses PX4 modes, guided fails in seconds
naming the refusal (it used to retry for 20 s and fail without arming); and a mission flight works: arm,
upload, AUTO.MISSION, checked on MAVSDK's side.
"""

import json
import os
import queue
import socket
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from corobot.shared.clock import MonotonicClock
from corobot.shared.errors import FaultError
from corobot.vehicle.mavlink_adapter import MavlinkConfig, MavlinkVehicle

MAVSDK_AUTOPILOT = textwrap.dedent("""
    import ctypes, json, sys, time
    from mavsdk import Mavsdk, Configuration, ComponentType
    from mavsdk.cmavsdk_loader import _cmavsdk_lib as lib
    from mavsdk.plugins.action_server import ActionServer, AllowableFlightModes, FlightMode
    from mavsdk.plugins.mission_raw_server import MissionRawServer
    from mavsdk.plugins.telemetry_server import (TelemetryServer, Position, PositionVelocityNed, PositionNed,
                                                 VelocityNed, Heading)

    def out(**kw):
        print(json.dumps(kw), flush=True)

    port, start_mode, seconds, position = int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), sys.argv[4]
    lib.mavsdk_configuration_set_mav_type.argtypes = [ctypes.c_void_p, ctypes.c_uint8]
    cfg = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
    lib.mavsdk_configuration_set_mav_type(cfg._handle, 12)  # MAV_TYPE_SUBMARINE
    m = Mavsdk(cfg)
    m.add_any_connection(f"udpout://127.0.0.1:{port}")
    sc = m.server_component()
    action, mission, tel = ActionServer(sc), MissionRawServer(sc), TelemetryServer(sc)
    action.set_armable(True, True)
    action.set_disarmable(True, True)
    action.set_allowable_flight_modes(AllowableFlightModes(can_auto_mode=True, can_guided_mode=True,
                                                           can_stabilize_mode=True))
    if start_mode != "-":
        action.set_flight_mode(FlightMode[start_mode])
    tel.publish_home(Position(latitude_deg=42.3601, longitude_deg=-71.0942, absolute_altitude_m=0.0,
                              relative_altitude_m=0.0))
    def incoming(result, plan, *rest):
        items = getattr(plan, "mission_items", plan)
        out(event="mission", items=[[i.seq, i.frame, i.command, i.x, i.y, i.z] for i in items])
    mission.subscribe_incoming_mission(incoming)
    action.subscribe_flight_mode_change(lambda r, mode, *a: out(event="mode", result=int(r), mode=int(mode)))
    action.subscribe_arm_disarm(lambda r, arm, *a: out(event="arm", result=int(r), arm=bool(arm.arm)))
    out(event="up")
    end = time.time() + seconds
    while time.time() < end:
        if position == "ned":  # LOCAL_POSITION_NED
            tel.publish_position_velocity_ned(PositionVelocityNed(PositionNed(0.0, 0.0, 0.0),
                                                                  VelocityNed(0.0, 0.0, 0.0)))
        else:  # GLOBAL_POSITION_INT only, 5 m north of home
            tel.publish_position(Position(latitude_deg=42.3601 + 5 / 111195.08, longitude_deg=-71.0942,
                                          absolute_altitude_m=0.0, relative_altitude_m=0.0),
                                 VelocityNed(0.0, 0.0, 0.0), Heading(0.0))
        time.sleep(0.1)
""")


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class MavsdkAutopilot:
    """MAVSDK's server-side autopilot in its own process; its events (JSON lines) in a queue."""

    def __init__(self, tmp_path, start_mode="-", seconds=30.0, position="ned"):
        self.port = free_port()
        self.stderr = open(tmp_path / "mavsdk.err", "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-c", MAVSDK_AUTOPILOT, str(self.port), start_mode, str(seconds), position],
            stdout=subprocess.PIPE,
            stderr=self.stderr,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.events: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        assert self.wait_for("up", 15)

    def _read(self):
        for line in self.proc.stdout:
            try:
                self.events.put(json.loads(line))
            except ValueError:
                pass

    def wait_for(self, event, timeout_s, pump=None):
        """The next ``event``, stepping the adapter ``pump`` (if given) while waiting."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pump is not None:
                pump.step(pump.clock.now())
            try:
                e = self.events.get(timeout=0.01)
            except queue.Empty:
                continue
            if e["event"] == event:
                return e
        return None

    def close(self):
        self.proc.terminate()
        self.proc.wait(5)
        self.stderr.close()


@pytest.fixture
def mavsdk_ap(tmp_path):
    aps = []

    def start(**kw):
        ap = MavsdkAutopilot(tmp_path, **kw)
        aps.append(ap)
        return ap

    yield start
    for ap in aps:
        ap.close()


def adapter(ap, **kw):
    return MavlinkVehicle(
        MavlinkConfig(connection=f"udpin:127.0.0.1:{ap.port}", setup_timeout_s=20.0, **kw), clock=MonotonicClock()
    )


def test_as_it_reports_itself_it_is_refused_at_once_in_one_line(mavsdk_ap):
    ap = mavsdk_ap()
    v = adapter(ap)
    t0 = time.monotonic()
    with pytest.raises(FaultError) as err:
        v.setup()
    assert time.monotonic() - t0 < 5.0
    msg = str(err.value)
    assert "\n" not in msg and "MAV_AUTOPILOT_GENERIC" in msg and "MAV_TYPE_SUBMARINE" in msg
    assert "[mavlink] autopilot" in msg
    assert ap.wait_for("arm", 0.5) is None  # it was never commanded


def test_guided_with_px4_modes_fails_fast_naming_the_refusal_of_hold(mavsdk_ap):
    ap = mavsdk_ap()
    v = adapter(ap, autopilot="px4")
    t0 = time.monotonic()
    with pytest.raises(FaultError) as err:
        v.setup()
    took = time.monotonic() - t0
    msg = str(err.value)
    assert took < 12.0, took  # three refusals two seconds apart, not the 20 s setup timeout
    assert "AUTO.LOITER" in msg and "TEMPORARILY_REJECTED" in msg and "\n" not in msg


def test_arms_uploads_a_mission_and_flies_it_in_auto_mission(mavsdk_ap):
    ap = mavsdk_ap(start_mode="HOLD")  # MAVSDK cannot be asked into Hold, so it starts there
    v = adapter(ap, autopilot="px4", mode="mission")
    v.setup()
    try:
        assert v.state().armed and v.state().mode == "AUTO.LOITER"
        arm = ap.wait_for("arm", 5, pump=v)
        assert arm is not None and arm["arm"] and arm["result"] == 1  # ActionServer.Result.SUCCESS
        v.goto([(10.0, 0.0), (10.0, 10.0)])
        got = ap.wait_for("mission", 10, pump=v)
        assert got is not None
        # PX4 convention: no home item. 10 m north of 42.3601 N is 10 / 111 195.08 m per degree further;
        # 10 m east at that latitude is 10 / (111 195.08 * cos 42.3601 deg = 82 161.5) degrees.
        assert got["items"] == [
            [0, 6, 16, 423_601_899, -710_942_000, -0.0],
            [1, 6, 16, 423_601_899, -710_940_783, -0.0],
        ]
        mode = ap.wait_for("mode", 10, pump=v)
        assert mode is not None and mode["mode"] == 4 and mode["result"] == 1  # FlightMode.MISSION, accepted
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and v.state().mode != "AUTO.MISSION":
            v.step(v.clock.now())
            time.sleep(0.01)
        assert v.state().mode == "AUTO.MISSION" and v.state().armed and v.last_error is None
    finally:
        v.shutdown()


def test_mission_mode_from_a_default_server_with_only_global_position(mavsdk_ap):
    """The server as MAVSDK makes it (no mode set beforehand) and publishing GLOBAL_POSITION_INT only: Hold is
    refused, so in mission mode the vehicle waits for its plan in the server's own mode instead of failing the
    set-up, arms, places itself through HOME_POSITION (5 m north), uploads and flies in AUTO.MISSION."""
    ap = mavsdk_ap(position="global")
    v = adapter(ap, autopilot="px4", mode="mission")
    v.setup()
    try:
        assert v.state().armed
        assert v.state().north_m == pytest.approx(5.0, abs=0.05) and v.state().east_m == pytest.approx(0.0, abs=0.05)
        v.goto([(10.0, 0.0), (10.0, 10.0)])
        got = ap.wait_for("mission", 10, pump=v)
        assert got is not None and [i[3:5] for i in got["items"]] == [
            [423_601_899, -710_942_000],
            [423_601_899, -710_940_783],
        ]
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and v.state().mode != "AUTO.MISSION":
            v.step(v.clock.now())
            time.sleep(0.01)
        assert v.state().mode == "AUTO.MISSION" and v.state().armed
    finally:
        v.shutdown()
