"""MavlinkVehicle against the simulator claiming each ArduPilot vehicle (`corobot sim --frame sub|rover|copter`).

Real MAVLink over loopback UDP: the simulator's server runs in a thread at 10x, the adapter reads the
frame's HEARTBEAT (MAV_TYPE_SUBMARINE / GROUND_ROVER / QUADROTOR with MAV_AUTOPILOT_ARDUPILOTMEGA), and must
put each into its own GUIDED and AUTO numbers (ArduSub and ArduCopter 4 and 3, ArduRover 15 and 10, as the
ArduPilot docs list them), fly a waypoint, fly an uploaded mission, and write a tlog pymavlink reads back.
"""

import os
import socket
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from corobot.shared.clock import ScaledClock  # noqa: E402
from corobot.sim.autopilot.core import AutopilotConfig  # noqa: E402
from corobot.sim.autopilot.server import SimServer, SimServerConfig  # noqa: E402
from corobot.vehicle.mavlink_adapter import MavlinkConfig, MavlinkVehicle  # noqa: E402

SCALE = 10.0
# frame -> (MAV_TYPE, GUIDED number, AUTO number, family), from ArduPilot's flight-mode documentation
FRAMES = {
    "sub": (mavlink.MAV_TYPE_SUBMARINE, 4, 3, "ArduSub"),
    "rover": (mavlink.MAV_TYPE_GROUND_ROVER, 15, 10, "ArduRover"),
    "copter": (mavlink.MAV_TYPE_QUADROTOR, 4, 3, "ArduCopter"),
}


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RunningSim:
    def __init__(self, frame):
        self.port = free_port()
        self.server = SimServer(
            SimServerConfig(
                endpoints=(f"udpout:127.0.0.1:{self.port}",), time_scale=SCALE, autopilot=AutopilotConfig(frame=frame)
            )
        )
        self.server.setup()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.server.run, args=(self.stop,), daemon=True)
        self.thread.start()

    def close(self):
        self.stop.set()
        self.thread.join(5)
        self.server.shutdown()


@pytest.fixture
def sim(request):
    s = RunningSim(request.param)
    yield s
    s.close()


def pump_until(v, cond, timeout_s=15.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v.step(v.clock.now())
        if cond():
            return
        time.sleep(0.002)
    raise AssertionError(f"timed out waiting for {what}; state {v.state()}, last error {v.last_error}")


def near(v, n, e, tol):
    s = v.state()
    return s is not None and abs(s.north_m - n) <= tol and abs(s.east_m - e) <= tol


def adapter(sim, **kw):
    return MavlinkVehicle(
        MavlinkConfig(connection=f"udpin:127.0.0.1:{sim.port}", setup_timeout_s=30.0, **kw), clock=ScaledClock(SCALE)
    )


@pytest.mark.parametrize("sim", list(FRAMES), indirect=True)
def test_guided_in_each_frames_own_mode_numbers(sim):
    mav_type, guided, _, family = FRAMES[sim.server.core.frame.name]
    v = adapter(sim)
    v.setup()
    try:
        core = sim.server.core
        assert v.modes.family == family and core.frame.mav_type == mav_type
        assert core.armed and core.mode == guided  # the simulator's own state, not the adapter's belief
        assert v.state().mode == "GUIDED" and v.state().armed
        v.goto([(6.0, 0.0), (6.0, 6.0)])
        pump_until(v, lambda: near(v, 6.0, 6.0, 0.3), what="arrival at (6, 6)")
    finally:
        v.shutdown()


@pytest.mark.parametrize("sim", list(FRAMES), indirect=True)
def test_mission_in_each_frame_and_a_tlog_pymavlink_reads(sim, tmp_path):
    _, _, auto, _ = FRAMES[sim.server.core.frame.name]
    tlog = tmp_path / "mavlink.tlog"
    v = adapter(sim, mode="mission", acceptance_radius_m=1.0, tlog_path=str(tlog))
    v.setup()
    try:
        plan = [(5.0, 0.0), (5.0, 5.0)]
        v.goto(plan)
        pump_until(v, lambda: sim.server.core.mode == auto and v.state().mode == "AUTO", what="AUTO")
        pump_until(
            v,
            lambda: sim.server.core.mission_state == mavlink.MISSION_STATE_COMPLETE,
            timeout_s=20,
            what="mission complete",
        )
        assert len(sim.server.core.missions.items()) == len(plan) + 1  # ArduPilot: home + waypoints
    finally:
        v.shutdown()
    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    seen, stamps = {}, []
    while (m := log.recv_match()) is not None:
        seen.setdefault((m.get_type(), m.get_srcSystem()), []).append(m)
        stamps.append(m._timestamp)
    assert ("HEARTBEAT", 1) in seen and ("HEARTBEAT", 255) in seen  # in and out
    items = seen[("MISSION_ITEM_INT", 255)]
    assert sorted({m.seq for m in items}) == [0, 1, 2]
    assert ("MISSION_ACK", 1) in seen and ("MISSION_REQUEST_INT", 1) in seen
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 60  # Unix time, in order
