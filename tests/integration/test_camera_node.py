"""The simulator's camera over real Zenoh (loopback TCP), driven by a real MAVLink GCS over loopback UDP.

In-process: a :class:`SimProcess` on a thread; the test is a second Zenoh peer
and a pymavlink GCS. As a user runs it: ``python -m corobot sim --world ...``
as a subprocess, stopped with SIGINT.
"""

from __future__ import annotations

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

os.environ.setdefault("MAVLINK20", "1")
import zenoh  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from corobot.shared import topics  # noqa: E402
from corobot.shared.codec import decode  # noqa: E402
from corobot.shared.messages import CameraImage  # noqa: E402
from corobot.shared.zenoh_config import session_json5  # noqa: E402
from corobot.sim.autopilot.modes import MODE_GUIDED  # noqa: E402
from corobot.sim.autopilot.server import SimProcess, SimServerConfig  # noqa: E402
from corobot.sim.world.camera import PRESETS, Camera, CameraConfig  # noqa: E402
from corobot.sim.world.world_file import cell_of, load_world, resolve_world  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SCALE = 10.0
WORLD = "voronoi:1,size=12,topics=4"
FAST = (("CRB_TURN_RATE", 180.0), ("CRB_SPEED_MAX", 3.0))


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(fn, timeout_s=15.0, what="condition"):
    """Call fn() until it returns something truthy; fail after timeout_s wall seconds."""
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        last = fn()
        if last:
            return last
        time.sleep(0.01)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; last {last!r}")


def ask(session, key, **kw):
    """One get: ('ok', bytes) or ('err', text) for the first reply, or None if nobody answered."""
    for reply in session.get(key, timeout=2.0, **kw):
        if reply.ok is not None:
            return ("ok", reply.ok.payload.to_bytes())
        return ("err", reply.err.payload.to_bytes().decode("utf-8"))
    return None


def image(session, key) -> CameraImage:
    kind, body = wait_for(lambda: ask(session, key), what="a camera reply")
    assert kind == "ok", body
    img = decode(body, expect=CameraImage)
    return img


def pixels(img: CameraImage) -> np.ndarray:
    return np.frombuffer(img.rgb, dtype=np.uint8).reshape(img.height_px, img.width_px, 3)


class Gcs:
    """A minimal pymavlink ground station: arm, GUIDED, position setpoints."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="ardupilotmega"
        )
        assert self.conn.wait_heartbeat(timeout=10) is not None, "no heartbeat from the simulator"

    def command(self, command, *params):
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        ack = self.conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.command == command and ack.result == mavlink.MAV_RESULT_ACCEPTED, ack

    def arm_guided(self):
        self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, MODE_GUIDED)
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def goto(self, north_m, east_m):
        mask = 0b0000_1111_1111_1000  # use position only
        self.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, north_m, east_m, 0.0, 0, 0, 0, 0, 0, 0, 0, 0
        )

    def close(self):
        self.conn.close()


@pytest.fixture
def sim():
    """A running SimProcess with the camera, a client Zenoh session connected to it, and a GCS."""
    zport, mport = free_port(), free_port(socket.SOCK_DGRAM)
    config = SimServerConfig(
        endpoints=(f"udpout:127.0.0.1:{mport}",),
        time_scale=SCALE,
        params=FAST,
        world=WORLD,
        mission_id="t",
        camera_px=16,
        zenoh_listen=(f"tcp/127.0.0.1:{zport}",),
    )
    process = SimProcess(config)
    process.setup()
    stop = threading.Event()
    thread = threading.Thread(target=process.run, args=(stop,), daemon=True)
    thread.start()
    client = zenoh.open(zenoh.Config.from_json5(session_json5(connect=[f"tcp/127.0.0.1:{zport}"])))
    gcs = None
    try:
        gcs = Gcs(mport)
        yield process, client, gcs
    finally:
        if gcs is not None:
            gcs.close()
        client.close()
        stop.set()
        thread.join(5)
        process.shutdown()
        assert not thread.is_alive()


def test_image_at_start_then_after_a_guided_move_then_outside_the_map(sim):
    process, client, gcs = sim
    key = topics.onboard_camera_image("t")
    wf = resolve_world(WORLD)
    camera = Camera(wf.topic_map, seed=0, tile_px=16)

    first = image(client, key)
    assert (first.mission_id, first.width_px, first.height_px) == ("t", 16, 16)
    assert cell_of(first.north_m, first.east_m, 1.0) == (6, 6)  # the map's centre cell
    np.testing.assert_array_equal(pixels(first), camera.render(6, 6, heading_rad=first.heading_rad))
    second = image(client, key)
    assert second.image_id == first.image_id + 1 and second.stamp_s >= first.stamp_s > 0

    gcs.arm_guided()
    gcs.goto(9.0, 3.0)
    moved = wait_for(
        lambda: (img := image(client, key)) and cell_of(img.north_m, img.east_m, 1.0) == (9, 3) and img,
        what="the image of cell (9, 3)",
    )
    # A spec world in-process gets the procedural camera (no blur), turned by the vehicle's heading.
    np.testing.assert_array_equal(pixels(moved), camera.render(9, 3, heading_rad=moved.heading_rad))
    assert not np.array_equal(pixels(moved), pixels(first))
    assert process.world_file.world.shape == (12, 12)

    gcs.goto(-4.0, 3.0)
    reply = wait_for(lambda: (r := ask(client, key)) and r[0] == "err" and r, what="an error reply off the map")
    assert reply[1].startswith("vehicle outside the map at north=")
    assert "east=" in reply[1] and "cell (-" in reply[1]
    assert process.camera.refused >= 1 and process.camera.failed == 0


def test_garbage_on_the_camera_key_is_harmless(sim):
    process, client, gcs = sim
    key = topics.onboard_camera_image("t")
    image(client, key)
    client.put(key, b"\xff\x00 not a message")
    for payload in (b"\xc1\xff garbage", b"", "text".encode()):
        kind, body = wait_for(lambda: ask(client, key, payload=payload), what="a reply to a query with a payload")
        assert kind == "ok"
        decode(body, expect=CameraImage)
    wildcard = ask(client, topics.onboard_all("t"))  # corobot/t/onboard/** reaches the camera too
    assert wildcard is not None and wildcard[0] == "ok"
    assert process.camera.failed == 0 and process.server is not None
    image(client, key)  # still serving


def test_corobot_sim_subprocess_serves_the_saved_world_and_exits_0_on_sigint(tmp_path):
    zport, mport = free_port(), free_port(socket.SOCK_DGRAM)
    world_path = tmp_path / "mission" / "world.npz"
    cmd = [
        sys.executable,
        "-m",
        "corobot",
        "sim",
        "--world",
        "voronoi:2,size=10",
        "--mission",
        "t",
        "--save-world",
        str(world_path),
        "--camera-seed",
        "5",
        "--cell-size-m",
        "2.0",
        "--listen",
        f"tcp/127.0.0.1:{zport}",
        "--mavlink",
        f"udpout:127.0.0.1:{mport}",
    ]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    client = zenoh.open(zenoh.Config.from_json5(session_json5(connect=[f"tcp/127.0.0.1:{zport}"])))
    try:
        img = image(client, topics.onboard_camera_image("t"))
        wf = load_world(world_path)  # written before the camera started
        assert (wf.cell_size_m, wf.camera_seed, wf.shape) == (2.0, 5, (10, 10))
        assert wf.camera == PRESETS["underwater"]  # `corobot sim`'s default camera, recorded in the file
        cell = wf.cell_of(img.north_m, img.east_m)
        assert cell == (5, 5) and (img.north_m, img.east_m) == (10.0, 10.0)
        expected = Camera(wf.topic_map, seed=5, tile_px=128, config=wf.camera).render(  # the default --camera-px
            *cell, heading_rad=img.heading_rad, speed_mps=0.0
        )  # not yet moving
        np.testing.assert_array_equal(pixels(img), expected)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=15)
        assert proc.returncode == 0, err
        assert "Traceback" not in err
    finally:
        client.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_corobot_sim_loads_a_saved_world_file(tmp_path):
    from corobot.sim.world.world_file import save_world

    wf = resolve_world("voronoi:3,size=8")
    path = save_world(tmp_path / "w.npz", wf.world, cell_size_m=1.5, camera_seed=9)
    zport, mport = free_port(), free_port(socket.SOCK_DGRAM)
    config = SimServerConfig(
        endpoints=(f"udpout:127.0.0.1:{mport}",),
        world=str(path),
        mission_id="m2",
        zenoh_listen=(f"tcp/127.0.0.1:{zport}",),
        camera_px=8,
        start_at_map_centre=False,
    )
    process = SimProcess(config)
    process.setup()
    client = zenoh.open(zenoh.Config.from_json5(session_json5(connect=[f"tcp/127.0.0.1:{zport}"])))
    try:
        process.step()
        img = image(client, topics.onboard_camera_image("m2"))
        assert (img.north_m, img.east_m) == (0.0, 0.0)  # start_at_map_centre off: the configured start
        np.testing.assert_array_equal(
            pixels(img), Camera(wf.topic_map, seed=9, tile_px=8).render(0, 0, heading_rad=img.heading_rad)
        )  # no camera key in the file: the procedural camera
        assert ask(client, topics.onboard_camera_image("other")) is None  # mission scoping
    finally:
        client.close()
        process.shutdown()


# -- the node's pure part and the CLI wiring, without sockets ---------------------------------


class FakeQuery:
    def __init__(self, fail_reply=False):
        self.fail_reply = fail_reply
        self.replies, self.errors = [], []

    def reply(self, key, payload):
        if self.fail_reply:
            raise RuntimeError("session closed")
        self.replies.append((str(key), bytes(payload)))

    def reply_err(self, payload):
        self.errors.append(bytes(payload).decode("utf-8"))


def state(north, east, stamp=1.0):
    from corobot.sim.autopilot.core import SimState

    return SimState(
        stamp_s=stamp,
        north_m=north,
        east_m=east,
        depth_m=0.5,
        heading_rad=0.25,
        speed_m_s=0.0,
        lat_deg=0.0,
        lon_deg=0.0,
        armed=False,
        mode="MANUAL",
        battery_pct=100.0,
        mission_seq=1,
    )


def test_camera_node_replies_and_never_raises():
    from corobot.sim.world.camera_node import CameraNode

    wf = resolve_world("voronoi:4,size=6", cell_size_m=2.0, camera_seed=3)
    node = CameraNode(wf, mission_id="u", tile_px=8)
    q = FakeQuery()
    node.handle_query(q)
    assert q.errors == ["no vehicle state yet (the simulator is starting)"] and not q.replies
    node.on_state(state(4.9, 7.1, stamp=2.5))  # cell (2, 4) at 2 m per cell
    q = FakeQuery()
    node.handle_query(q)
    ((key, payload),) = q.replies
    img = decode(payload, expect=CameraImage)
    assert key == topics.onboard_camera_image("u") and img.image_id == 1 and img.stamp_s == 2.5
    assert (img.depth_m, img.heading_rad) == (0.5, 0.25)
    np.testing.assert_array_equal(pixels(img), Camera(wf.topic_map, seed=3, tile_px=8).render(2, 4, heading_rad=0.25))
    node.on_state(state(12.0, 0.0))  # cell (6, 0): one past the north edge
    q = FakeQuery()
    node.handle_query(q)
    assert q.errors[0].startswith("vehicle outside the map at north=12.00, east=0.00 m (cell (6, 0);")
    node.on_state(state(0.0, 0.0))
    q = FakeQuery(fail_reply=True)
    node.handle_query(q)  # the reply itself fails: logged, answered with an error, not raised
    assert node.failed == 1 and q.errors == ["camera error: RuntimeError: session closed"]
    node.on_state(object())  # a state without fields: still no exception
    node.handle_query(q)
    assert node.failed == 2 and node.served == 1 and node.refused == 2


def test_camera_node_renders_from_the_pose():
    from corobot.sim.world.camera_node import CameraNode, CameraUnavailable

    wf = resolve_world("voronoi:4,size=6", cell_size_m=2.0, camera_seed=3, camera=PRESETS["underwater"])
    node = CameraNode(wf, mission_id="u", tile_px=16)
    node.on_state(state(4.0, 6.0))
    cam = Camera(wf.topic_map, seed=3, tile_px=16, config=PRESETS["underwater"])
    np.testing.assert_array_equal(pixels(node.capture()), cam.render(2, 3, altitude_m=3.0, heading_rad=0.25))
    # A flat seabed at 4.5 m: the vehicle at 0.5 m depth flies 4 m above it.
    seabed = CameraConfig.underwater(seabed_depth_m=4.5)
    node = CameraNode(wf, mission_id="u", tile_px=16, camera=seabed)
    node.on_state(state(4.0, 6.0))
    expected = Camera(wf.topic_map, seed=3, tile_px=16, config=seabed).render(2, 3, altitude_m=4.0, heading_rad=0.25)
    np.testing.assert_array_equal(pixels(node.capture()), expected)
    node = CameraNode(wf, mission_id="u", tile_px=16, camera=CameraConfig.underwater(seabed_depth_m=0.4))
    node.on_state(state(4.0, 6.0))
    with pytest.raises(CameraUnavailable, match="on or below the seabed"):
        node.capture()


def test_cli_camera_flags_write_the_world_file(tmp_path):
    import argparse

    from corobot.shared.errors import ConfigError
    from corobot.sim.autopilot.cli import add_arguments, config_from_args, with_camera

    parser = argparse.ArgumentParser()
    add_arguments(parser)

    def effective(argv):
        args = parser.parse_args(argv)
        config, tmp = with_camera(config_from_args(args), args)
        return config, tmp, load_world(config.world)

    config, tmp, wf = effective(["--world", "voronoi:1,size=6", "--cell-size-m", "2", "--camera-seed", "4"])
    assert wf.camera == PRESETS["underwater"] and (wf.cell_size_m, wf.camera_seed) == (2.0, 4)
    assert tmp is not None and config.world == str(tmp / "world.npz") and config.cell_size_m is None
    saved = tmp_path / "w.npz"
    config, tmp, wf = effective(
        [
            "--world",
            "voronoi:1,size=6",
            "--save-world",
            str(saved),
            "--camera",
            "photo",
            "--water",
            "3c",
            "--altitude-m",
            "2.5",
        ]
    )
    assert tmp is None and config.world == str(saved) and config.save_world is None
    assert (wf.camera.textures, wf.camera.water, wf.camera.altitude_m, wf.camera.lights) == (
        "photo",
        "3C",
        2.5,
        "uniform",
    )
    config, tmp, _ = effective(["--world", str(saved)])  # a world file without flags keeps its camera
    assert tmp is None and config.world == str(saved)
    config, tmp, wf = effective(["--world", str(saved), "--water", "II"])  # flags override the file's camera
    assert (wf.camera.textures, wf.camera.water, wf.camera.altitude_m) == ("photo", "II", 2.5)
    for argv, field in (
        (["--world", "voronoi:1,size=6", "--water", "IV"], "water"),
        (["--world", "voronoi:1,size=6", "--altitude-m", "-3"], "altitude_m"),
        (["--camera", "photo"], "--camera"),
    ):
        with pytest.raises(ConfigError) as info:
            effective(argv)
        assert info.value.field == field, argv
    with pytest.raises(SystemExit):
        parser.parse_args(["--camera", "fancy"])


def test_cli_flags_build_the_config():
    import argparse

    from corobot.shared.errors import ConfigError
    from corobot.sim.autopilot.cli import add_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    c = config_from_args(parser.parse_args([]))
    assert c.world is None and c.mission_id == "demo" and c.camera_px == 128 and c.zenoh_listen == ()
    c = config_from_args(
        parser.parse_args(
            [
                "--world",
                "voronoi:1",
                "--save-world",
                "m/w.npz",
                "--mission",
                "x",
                "--camera-px",
                "24",
                "--camera-seed",
                "2",
                "--cell-size-m",
                "0.5",
                "--listen",
                "tcp/127.0.0.1:7447",
                "--connect",
                "tcp/10.0.0.2:7447",
            ]
        )
    )
    assert (c.world, c.save_world, c.mission_id, c.camera_px, c.camera_seed, c.cell_size_m) == (
        "voronoi:1",
        "m/w.npz",
        "x",
        24,
        2,
        0.5,
    )
    assert c.zenoh_listen == ("tcp/127.0.0.1:7447",) and c.zenoh_connect == ("tcp/10.0.0.2:7447",)
    assert c.start_at_map_centre
    c = config_from_args(parser.parse_args(["--world", "voronoi:1", "--start", "3,4"]))
    assert not c.start_at_map_centre and (c.autopilot.start_north_m, c.autopilot.start_east_m) == (3.0, 4.0)
    for argv, field in (
        (["--save-world", "w.npz"], "save_world"),
        (["--world", "voronoi:1", "--camera-px", "3"], "camera_px"),
        (["--world", "voronoi:1", "--listen", "7447"], "zenoh_listen"),
        (["--world", "voronoi:1", "--cell-size-m", "-1"], "cell_size_m"),
    ):
        with pytest.raises(ConfigError) as info:
            config_from_args(parser.parse_args(argv)).validate()
        assert info.value.field == field, argv
    with pytest.raises(SystemExit):  # the shared --mission flag refuses it in the parser, naming the flag
        parser.parse_args(["--world", "voronoi:1", "--mission", "a/b"])


def test_sim_process_setup_errors_are_clean(tmp_path):
    from corobot.shared.errors import ConfigError, CorobotError, MapError

    mport = free_port(socket.SOCK_DGRAM)
    base = dict(endpoints=(f"udpout:127.0.0.1:{mport}",))
    with pytest.raises(ConfigError, match="world: SEED must be a whole number"):
        SimProcess(SimServerConfig(world="voronoi:x", **base)).setup()
    with pytest.raises(MapError, match="world file not found"):
        SimProcess(SimServerConfig(world=str(tmp_path / "none.npz"), **base)).setup()
    zport = free_port()
    with socket.socket() as taken:  # the Zenoh port is already in use
        taken.bind(("127.0.0.1", zport))
        taken.listen()
        p = SimProcess(SimServerConfig(world="voronoi:1,size=4", zenoh_listen=(f"tcp/127.0.0.1:{zport}",), **base))
        with pytest.raises(CorobotError, match=f"cannot listen on tcp/127.0.0.1:{zport} .*already in use"):
            p.setup()
        assert p.session is None and p.server is not None and p.server._conns == []
