"""Garbage UDP datagrams at the vehicle's MAVLink port: no false heartbeat loss, no swallowed heartbeats.

A real simulator (:class:`sim.autopilot.server.SimServer`) and the real adapter on loopback; an
attacker socket on 127.0.0.1 sends random (seeded) datagrams at the adapter's ``udpin`` port. A
heartbeat loss (``link_ok`` going False) is what makes the vehicle node HOLD, so it is counted.
"""

import os
import socket
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from corobot.shared.clock import ScaledClock  # noqa: E402
from corobot.sim.autopilot.server import SimServer, SimServerConfig  # noqa: E402
from corobot.vehicle.mavlink_adapter import MavlinkConfig, MavlinkVehicle  # noqa: E402
from tests.harness.faults import mavlink_garbage  # noqa: E402

SCALE = 10.0  # mission seconds per wall second in both "processes"; heartbeat timeout 3 s = 0.3 s wall
RATE_HZ = 300.0
BLAST_S = 3.0  # wall seconds of garbage


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Link:
    """Sim + adapter on loopback, counting heartbeats sent, heartbeats received and heartbeat losses."""

    def __init__(self):
        port = free_udp_port()
        self.port = port
        self.sim = SimServer(SimServerConfig(endpoints=(f"udpout:127.0.0.1:{port}",), time_scale=SCALE))
        self.sent_hb = 0
        send = self.sim._send

        def counting_send(msgs):
            self.sent_hb += sum(m.get_type() == "HEARTBEAT" for m in msgs)
            send(msgs)

        self.sim._send = counting_send
        self.sim.setup()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.sim.run, args=(self.stop,), daemon=True)
        self.thread.start()
        self.v = MavlinkVehicle(
            MavlinkConfig(connection=f"udpin:127.0.0.1:{port}", setup_timeout_s=30.0, heartbeat_timeout_s=3.0),
            clock=ScaledClock(SCALE),
        )
        self.received_hb = 0
        dispatch = self.v._dispatch

        def counting_dispatch(msg, now_s):
            if msg.get_type() == "HEARTBEAT" and (msg.get_srcSystem(), msg.get_srcComponent()) == self.v.target:
                self.received_hb += 1
            dispatch(msg, now_s)

        self.v._dispatch = counting_dispatch
        self.losses = 0
        self._was_ok = False

    def setup(self):
        self.v.setup()
        self._was_ok = True

    def pump(self):
        """One vehicle loop turn, as `corobot vehicle` does every few tens of milliseconds."""
        self.v.step(self.v.clock.now())
        ok = self.v.state() is not None and self.v.state().link_ok
        if self._was_ok and not ok:
            self.losses += 1
        self._was_ok = ok

    def pump_for(self, wall_s):
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            self.pump()
            time.sleep(0.01)

    def pump_until(self, cond, timeout_s):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.pump()
            if cond():
                return True
            time.sleep(0.01)
        return cond()

    def close(self):
        self.v.shutdown()
        self.stop.set()
        self.thread.join(5)
        self.sim.shutdown()


@pytest.fixture
def link():
    link = Link()
    link.setup()
    yield link
    link.close()


def blast(port, stop, seed=8, rate_hz=RATE_HZ, duration_s=BLAST_S):
    """Random datagrams (1..300 bytes, one in four starting with a MAVLink 2 start byte) at ``rate_hz``."""
    return mavlink_garbage(port, int(rate_hz * duration_s), rate_hz, seed, stop=stop)


def heartbeats_all_arrive(link, timeout_s=5.0):
    """Every heartbeat the sim has sent so far reaches the adapter (within 1: one may be in flight)."""
    sent = link.sent_hb
    link.pump_until(lambda: link.received_hb >= sent - 1, timeout_s)
    return sent, link.received_hb


def test_garbage_flood_causes_no_heartbeat_loss(link):
    link.pump_for(0.2)
    sent0, received0 = link.sent_hb, link.received_hb
    bad0 = link.v.bad_packets
    stop = threading.Event()
    result = {}
    attacker = threading.Thread(target=lambda: result.setdefault("n", blast(link.port, stop)), daemon=True)
    attacker.start()
    try:
        while attacker.is_alive():
            link.pump()
            time.sleep(0.01)
    finally:
        stop.set()
        attacker.join(10)
    sent, received = heartbeats_all_arrive(link)
    n_hb = sent - sent0
    print(
        f"garbage datagrams {result.get('n')}, heartbeat losses {link.losses}, "
        f"heartbeats sent {n_hb}, received {received - received0}, bad packets {link.v.bad_packets - bad0}"
    )
    assert result.get("n", 0) >= 0.9 * RATE_HZ * BLAST_S
    assert n_hb >= 10  # the window saw real heartbeats
    assert link.losses == 0, f"{link.losses} false heartbeat losses (each one a HOLD)"
    assert received >= sent - 1, f"only {received - received0} of {n_hb} heartbeats came through"
    assert link.v.bad_packets - bad0 >= result["n"] * 0.9  # garbage is counted as such
    assert link.v.state().link_ok


def test_one_lone_start_byte_swallows_nothing(link):
    link.pump_for(0.2)
    sent0, received0 = link.sent_hb, link.received_hb
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b"\xfd", ("127.0.0.1", link.port))
    target = sent0 + 20
    assert link.pump_until(lambda: link.sent_hb >= target, 20.0), "the simulator stopped sending heartbeats"
    sent, received = heartbeats_all_arrive(link)
    print(f"after one 0xFD datagram: heartbeats sent {sent - sent0}, received {received - received0}")
    assert received >= sent - 1, f"only {received - received0} of {sent - sent0} heartbeats came through"
    assert link.losses == 0


def test_lone_start_bytes_now_and_then_swallow_nothing(link):
    """One 1-byte 0xFD datagram every 50 ms wall (each would glue itself to the next real frame)."""
    link.pump_for(0.2)
    sent0, received0 = link.sent_hb, link.received_hb
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _ in range(60):
            s.sendto(b"\xfd", ("127.0.0.1", link.port))
            link.pump_for(0.05)
    sent, received = heartbeats_all_arrive(link)
    print(
        f"60 lone 0xFD datagrams: heartbeats sent {sent - sent0}, received {received - received0}, losses {link.losses}"
    )
    assert received >= sent - 1, f"only {received - received0} of {sent - sent0} heartbeats came through"
    assert link.losses == 0
