"""The issue's attack on MAVLink 2 signing, over real loopback UDP: forged frames lock out no genuine stream.

An attacker without the key sends one HEARTBEAT per link id 0..255, signed with a random key and stamped
2**48-2, as the autopilot (1/1) to the vehicle's udpin port and as the vehicle (255/190) to the simulator.
With pymavlink's own check the vehicle went to HOLD for good; here genuine frames keep flowing both ways.
And a datagram from a stranger does not subscribe it to the vehicle's stream.
"""

import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")

from tests.harness.faults import forged_timestamp_heartbeats as forged_heartbeats  # noqa: E402
from tests.integration.test_mavlink_loopback import adapter, pump_until, udp_sim  # noqa: E402,F401

KEY = "CorobotForgedFrameTest"


def test_256_forged_timestamp_frames_refuse_no_genuine_frame(udp_sim, caplog):
    sim, conn = udp_sim(signing_key=KEY)
    v = adapter(conn, signing_key=KEY)
    v.setup()
    try:
        vehicle_port = int(conn.rsplit(":", 1)[1])
        sim_addr = sim.server._conns[0].port.getsockname()
        sim_guard = sim.server._conns[0].mav.corobot_guard
        accepted_before = v.guard.accepted
        hb_before = v.core._hb_count
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            attacker.bind(("127.0.0.1", 0))
            # paced (and the vehicle drained between bursts) so the kernel's socket buffers drop none
            for i, (to_vehicle, to_sim) in enumerate(zip(forged_heartbeats(1, 1), forged_heartbeats(255, 190, 18))):
                attacker.sendto(to_vehicle, ("127.0.0.1", vehicle_port))
                attacker.sendto(to_sim, sim_addr)
                if i % 8 == 7:
                    v.step(v.clock.now())
                    time.sleep(0.005)
            # the vehicle keeps its link (never HOLD for lack of heartbeats) and keeps steering the sim
            v.goto([(6.0, 0.0)])
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and not (
                v.guard.refused["forged"] >= 256
                and sim_guard.refused["forged"] >= 256
                and v.core._hb_count >= hb_before + 5
            ):
                v.step(v.clock.now())
                assert v.state().link_ok
                time.sleep(0.002)
            pump_until(v, lambda: v.state().north_m > 5.0, timeout_s=30, what="reaching a waypoint after the attack")
            assert v.state().link_ok
        assert v.guard.refused == {"forged": 256, "replayed": 0, "stale": 0, "unsigned": 0}
        assert sim_guard.refused["forged"] == 256 and sim_guard.refused["replayed"] == 0
        assert v.guard.accepted > accepted_before + 5 and v.core._hb_count >= hb_before + 5
        said = [r.getMessage() for r in caplog.records if "MAVLink signing: refused" in r.getMessage()]
        assert len(said) == 1, said  # one line (rate-limited: at most one a minute), saying why
        assert "signature does not verify (another signing key, or forged)" in said[0]
        assert "autopilot 1/1" in said[0]
    finally:
        v.shutdown()


def test_a_stranger_datagram_does_not_subscribe_it_to_the_stream(udp_sim):
    sim, conn = udp_sim(signing_key=KEY)
    v = adapter(conn, signing_key=KEY)
    v.setup()
    try:
        vehicle_port = int(conn.rsplit(":", 1)[1])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
            stranger.bind(("127.0.0.1", 0))
            stranger.settimeout(0.2)
            stranger.sendto(b"hello", ("127.0.0.1", vehicle_port))
            stranger.sendto(forged_heartbeats(1, 1)[0], ("127.0.0.1", vehicle_port))
            deadline = time.monotonic() + 2.0
            got = 0
            while time.monotonic() < deadline:
                v.step(v.clock.now())
                try:
                    stranger.recv(4096)
                    got += 1
                except socket.timeout:
                    pass
            assert got == 0
            assert stranger.getsockname() not in v.conn.clients
            assert v.conn.clients  # the autopilot, which sent verified frames, is still served
    finally:
        v.shutdown()


def test_an_autopilot_whose_clock_is_2_h_behind_still_links_up(udp_sim):
    """MAVLink 2 signing's new-stream rule refuses the autopilot's first frames (two hours behind ours); the
    vehicle still answers the address they came from (they are signed with the key), the autopilot adopts our
    newer timestamps, and its frames are accepted from then on."""
    sim, conn = udp_sim(signing_key=KEY)
    sim_conn = sim.server._conns[0]
    with sim.server._lock:
        sim_conn.mav.signing.timestamp -= 2 * 3600 * 100_000
    v = adapter(conn, signing_key=KEY)
    v.setup()  # ready: heard, armed, guided
    try:
        assert v.guard.refused["stale"] >= 1 and v.guard.refused["forged"] == 0
        assert v.state().link_ok
    finally:
        v.shutdown()
