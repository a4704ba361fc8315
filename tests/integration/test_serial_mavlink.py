"""MavlinkVehicle over a serial line: a real pseudo-terminal pair, the adapter on the tty end through pyserial.

On the other end of the pty (the master fd) the simulator's autopilot core answers, framed and parsed by
pymavlink: the same bytes a flight controller's USB or telemetry-radio port would carry. The line speed the
adapter asked for (--baud) is read back from the tty's own termios settings.
"""

import os
import pty
import select
import termios
import threading
import time
import tty

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from corobot.shared.clock import ScaledClock  # noqa: E402
from corobot.shared.errors import CorobotError  # noqa: E402
from corobot.sim.autopilot.core import AutopilotCore  # noqa: E402
from corobot.vehicle.mavlink_adapter import MavlinkConfig, MavlinkVehicle  # noqa: E402

SCALE = 10.0


class AutopilotOnPty:
    """The simulated autopilot behind the master end of a pty pair, in a thread, at SCALE x real time."""

    def __init__(self):
        self.master, self.slave = pty.openpty()
        tty.setraw(self.slave)  # no echo, no line editing: a serial line, until pyserial configures it too
        self.path = os.ttyname(self.slave)
        self.core = AutopilotCore()
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.bad = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _write(self, msgs):
        for m in msgs:
            os.write(self.master, m.pack(self.mav))

    def _run(self):
        t0 = time.monotonic()
        while not self.stop.is_set():
            now = (time.monotonic() - t0) * SCALE
            ready, _, _ = select.select([self.master], [], [], 0.005)
            if ready:
                try:
                    data = os.read(self.master, 4096)
                except OSError:  # the tty end closed
                    return
                for msg in self.mav.parse_buffer(data) or []:
                    if msg.get_type() == "BAD_DATA":
                        self.bad += 1
                    else:
                        self._write(self.core.handle(msg, now))
            self._write(self.core.step(now))

    def close(self):
        self.stop.set()
        self.thread.join(5)
        os.close(self.master)
        os.close(self.slave)


@pytest.fixture
def ap():
    a = AutopilotOnPty()
    yield a
    a.close()


def test_setup_and_guided_flight_over_a_serial_line_at_the_asked_baud(ap):
    v = MavlinkVehicle(
        MavlinkConfig(connection=ap.path, baud=115200, setup_timeout_s=30.0, depth_m=1.0), clock=ScaledClock(SCALE)
    )
    v.setup()
    try:
        speeds = termios.tcgetattr(ap.slave)[4:6]  # ispeed, ospeed of the tty the adapter opened
        assert speeds == [termios.B115200, termios.B115200]
        assert ap.core.armed and ap.core.mode == mavlink.SUB_MODE_GUIDED
        v.goto([(4.0, 3.0)])
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            v.step(v.clock.now())
            s = v.state()
            if abs(s.north_m - 4.0) < 0.3 and abs(s.east_m - 3.0) < 0.3:
                break
            time.sleep(0.005)
        s = v.state()
        assert (s.north_m, s.east_m) == pytest.approx((4.0, 3.0), abs=0.3) and s.link_ok
        assert ap.bad == 0  # every frame we wrote crossed the line intact
    finally:
        v.shutdown()


def test_corobot_vehicle_flags_reach_the_serial_line_and_the_tlog_lands_in_the_data_folder(ap, tmp_path):
    """`corobot vehicle --mavlink PTY --baud 57600 --data DIR`, parsed as the CLI does, drives the pty."""
    import argparse

    from pymavlink import mavutil

    from corobot.vehicle.cli import add_arguments, config_from_args, with_tlog

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(
        ["--area", "10x10", "--cell-size-m", "2", "--mavlink", ap.path, "--baud", "57600", "--data", str(tmp_path)]
    )
    config = config_from_args(args)
    v = MavlinkVehicle(with_tlog(config.mavlink, tmp_path), clock=ScaledClock(SCALE))
    v.setup()
    try:
        assert termios.tcgetattr(ap.slave)[4] == termios.B57600 and v.state().armed
    finally:
        v.shutdown()
    log = mavutil.mavlink_connection(str(tmp_path / "mavlink.tlog"))
    kinds = set()
    while (m := log.recv_match()) is not None:
        kinds.add((m.get_type(), m.get_srcSystem()))
    assert {("HEARTBEAT", 1), ("HEARTBEAT", 255), ("COMMAND_LONG", 255), ("COMMAND_ACK", 1)} <= kinds


def test_a_serial_device_that_is_not_there_is_one_line():
    v = MavlinkVehicle(MavlinkConfig(connection="/dev/ttyCOROBOT-NONE", baud=57600, setup_timeout_s=1.0))
    with pytest.raises(CorobotError) as err:
        v.setup()
    msg = str(err.value)
    assert "/dev/ttyCOROBOT-NONE" in msg and "\n" not in msg and "No module named" not in msg


def test_a_tlog_that_cannot_be_written_is_one_line_naming_the_key(ap, tmp_path):
    from corobot.shared.errors import ConfigError

    v = MavlinkVehicle(MavlinkConfig(connection=ap.path, tlog_path=str(tmp_path / "no" / "such" / "dir.tlog")))
    with pytest.raises(ConfigError) as err:
        v.setup()
    assert str(err.value).startswith("tlog_path: cannot write the tlog") and "\n" not in str(err.value)
    assert v.conn is None  # the serial port was closed again


def test_corobot_sim_baud_reaches_its_serial_line():
    """`corobot sim --mavlink PTY --baud 9600`, parsed as the CLI does: the simulator's serial end runs at 9600."""
    import argparse

    from corobot.sim.autopilot.cli import add_arguments, config_from_args
    from corobot.sim.autopilot.server import SimServer

    master, slave = pty.openpty()
    tty.setraw(slave)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    server = SimServer(config_from_args(parser.parse_args(["--mavlink", os.ttyname(slave), "--baud", "9600"])))
    try:
        server.setup()
        assert termios.tcgetattr(slave)[4:6] == [termios.B9600, termios.B9600]
    finally:
        server.shutdown()
        os.close(master)
        os.close(slave)
