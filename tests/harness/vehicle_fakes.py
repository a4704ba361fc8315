"""Scripted stand-ins for what the vehicle node talks to -- the autopilot, the camera, the transport -- for
the tests of its core (:mod:`vehicle.node`). Import-light on purpose (numpy and corobot's message types):
tests/unit/test_vehicle_footprint.py runs a mission with them in a fresh interpreter and checks which
libraries the vehicle's code imported."""

from __future__ import annotations

import numpy as np

from corobot.shared.messages import CameraImage
from corobot.vehicle.interface import VehicleState


class FakeVehicle:
    """Teleports to the first waypoint it is given (one cell per step)."""

    def __init__(self, pose: tuple[float, float] = (5.0, 5.0)):
        self.pose = pose
        self.link_ok = True
        self.holds = 0

    def setup(self):
        pass

    def shutdown(self):
        pass

    def step(self, now):
        pass

    def state(self):
        return VehicleState(stamp_s=0.0, north_m=self.pose[0], east_m=self.pose[1], link_ok=self.link_ok)

    def goto(self, waypoints):
        self.pose = waypoints[0]

    def hold(self):
        self.holds += 1


def camera_image(north_m: float, east_m: float, rgb: np.ndarray, mission_id: str = "t") -> CameraImage:
    """The CameraImage of an (h, w, 3) uint8 picture taken at (north_m, east_m)."""
    return CameraImage(
        mission_id=mission_id,
        image_id=0,
        stamp_s=0.0,
        north_m=north_m,
        east_m=east_m,
        depth_m=0.0,
        heading_rad=0.0,
        width_px=rgb.shape[1],
        height_px=rgb.shape[0],
        rgb=np.ascontiguousarray(rgb, dtype=np.uint8).tobytes(),
    )


class FakeCamera:
    """The same 4 px picture wherever it is taken."""

    def __init__(self, vehicle):
        self.vehicle = vehicle

    def capture(self):
        n, e = self.vehicle.pose
        return camera_image(n, e, np.arange(48, dtype=np.uint8).reshape(4, 4, 3))


class TextureCamera(FakeCamera):
    """``px`` px images whose colour and texture depend on where they are taken (two kinds of seafloor);
    with ``bad_every`` every so many frames a 4 px glitch perception cannot use."""

    def __init__(self, vehicle, bad_every: int = 0, px: int = 16):
        super().__init__(vehicle)
        self.bad_every, self.px, self.n = bad_every, px, 0

    def capture(self):
        self.n += 1
        n, e = self.vehicle.pose
        if self.bad_every and self.n % self.bad_every == 0:
            return super().capture()
        ix, iy = int(round(n / 2.0)), int(round(e / 2.0))
        rng = np.random.default_rng([ix, iy])
        sand = (ix + iy) % 4 < 2
        base = np.array([200, 180, 120] if sand else [40, 90, 60], dtype=float)
        rgb = np.clip(base + rng.normal(0, 8 if sand else 40, (self.px, self.px, 3)), 0, 255).astype(np.uint8)
        return camera_image(n, e, rgb)


class FakeTransport:
    """Keeps what is published; hands out what a test put in ``inbox``."""

    def __init__(self):
        self.sent, self.inbox = [], []

    def publish(self, msg):
        self.sent.append(msg)

    def receive(self):
        out, self.inbox = self.inbox, []
        return out

    def of(self, cls):
        return [m for m in self.sent if isinstance(m, cls)]
