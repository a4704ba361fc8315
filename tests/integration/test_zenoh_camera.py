"""The vehicle's camera client over real Zenoh: a stop ends its wait for a slow camera at once."""

import socket
import threading
import time

import zenoh

from corobot.shared import topics
from corobot.shared.zenoh_config import session_json5
from corobot.vehicle.zenoh_io import ZenohCamera


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_stop_ends_the_wait_for_a_camera_that_does_not_answer():
    session = zenoh.open(zenoh.Config.from_json5(session_json5([f"tcp/127.0.0.1:{free_port()}"], [])))
    held = []
    queryable = session.declare_queryable(topics.onboard_camera_image("m"), held.append)  # never replies
    try:
        stop = threading.Event()
        camera = ZenohCamera(session, "m", timeout_s=10.0, stop=stop)
        threading.Timer(0.3, stop.set).start()
        t0 = time.monotonic()
        assert camera.capture() is None
        assert time.monotonic() - t0 < 1.5  # not the 10 s timeout
        assert held  # the query did reach the camera: it was waiting for a reply
    finally:
        held.clear()
        queryable.undeclare()
        session.close()
