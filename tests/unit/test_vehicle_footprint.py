"""The vehicle process stays light (issue 20: RSS <= 200 MB on an embedded computer): running the learned
mission it loads no scikit-learn, numba/LLVM, SciPy or scikit-image (together about 180 MB of resident
memory). The figure itself is benchmarks/bench_vehicle_footprint.py's; this test catches the regression
that would bring one of them back (a library call slipped into a step, a default switched to numba).

A fresh interpreter (this file run as a script) builds the learned observation model as
``corobot vehicle`` does (``vehicle.cli.prepare_observation`` from the process config's defaults), wires
it into a :class:`~vehicle.node.VehicleNode` with scripted fakes for the autopilot, the camera (128 px
images, resized like the simulator's underwater camera's) and the transport, and runs 25 mission steps:
k-means++ seeding, flat field, descriptors, two Lloyd refinements, spatial model, planner and selector.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

HEAVY = ("sklearn", "numba", "llvmlite", "scipy", "skimage")
STEPS = 25


def test_a_learned_vehicle_mission_imports_no_heavy_library(tmp_path):
    out = subprocess.run(
        [sys.executable, __file__, str(tmp_path)], capture_output=True, text=True, timeout=300, check=False
    )
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["images"] >= 21, report  # the mission ran: seeded, refined twice
    assert report["heavy"] == [], f"the vehicle imported {report['heavy']}"


class _Vehicle:
    def __init__(self):
        self.pose = (5.0, 5.0)

    def setup(self):
        pass

    def shutdown(self):
        pass

    def step(self, now):
        pass

    def state(self):
        from corobot.vehicle.interface import VehicleState

        return VehicleState(stamp_s=0.0, north_m=self.pose[0], east_m=self.pose[1])

    def goto(self, waypoints):
        self.pose = waypoints[0]

    def hold(self):
        pass


class _Camera:
    """128 px images whose colour and texture depend on the cell (two kinds of seafloor)."""

    def __init__(self, vehicle):
        self.vehicle = vehicle

    def capture(self):
        from corobot.shared.messages import CameraImage

        n, e = self.vehicle.pose
        ix, iy = int(round(n / 2.0)), int(round(e / 2.0))
        rng = np.random.default_rng([ix, iy])
        sand = (ix + iy) % 4 < 2
        base = np.array([200, 180, 120] if sand else [40, 90, 60], dtype=float)
        rgb = np.clip(base + rng.normal(0, 8 if sand else 40, (128, 128, 3)), 0, 255).astype(np.uint8)
        return CameraImage(
            mission_id="t",
            image_id=0,
            stamp_s=0.0,
            north_m=n,
            east_m=e,
            depth_m=0.0,
            heading_rad=0.0,
            width_px=128,
            height_px=128,
            rgb=rgb.tobytes(),
        )


class _Transport:
    def __init__(self):
        self.inbox = []

    def publish(self, msg):
        pass

    def receive(self):
        inbox, self.inbox = self.inbox, []
        return inbox


def _child(folder: str) -> None:
    import corobot.shared.record  # noqa: F401  -- what the process imports besides the node
    import corobot.vehicle.mavlink_adapter  # noqa: F401
    import corobot.vehicle.zenoh_io  # noqa: F401
    from corobot.vehicle.cli import VehicleProcessConfig, prepare_observation
    from corobot.vehicle.node import VehicleNode, VehicleNodeConfig
    from corobot.vehicle.store import VehicleStore

    area, model = prepare_observation(VehicleProcessConfig(area="12x12", cell_size_m=2.0))
    vehicle = _Vehicle()
    node = VehicleNode(
        VehicleNodeConfig(mission_id="t", n_steps=STEPS, step_period_s=1.0, thumbnail_bytes=400),
        observation_model=model,
        area=area,
        vehicle=vehicle,
        camera=_Camera(vehicle),
        transport=_Transport(),
        store=VehicleStore(Path(folder)),
    )
    node.setup(0.0)
    t = 0.0
    while t <= STEPS + 2:
        node.step(t)
        t += 0.5
    node.shutdown(t)
    heavy = sorted({m.split(".")[0] for m in sys.modules} & set(HEAVY))
    print(json.dumps({"images": model.perception.n_images, "heavy": heavy}))


if __name__ == "__main__":
    _child(sys.argv[1])
