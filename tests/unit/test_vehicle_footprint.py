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


def _child(folder: str) -> None:
    import corobot.shared.record  # noqa: F401  -- what the process imports besides the node
    import corobot.vehicle.mavlink_adapter  # noqa: F401
    import corobot.vehicle.zenoh_io  # noqa: F401
    from corobot.vehicle.cli import VehicleProcessConfig, prepare_observation
    from corobot.vehicle.node import VehicleNode, VehicleNodeConfig
    from corobot.vehicle.store import VehicleStore
    from tests.harness.vehicle_fakes import FakeTransport, FakeVehicle, TextureCamera

    area, model = prepare_observation(VehicleProcessConfig(area="12x12", cell_size_m=2.0))
    vehicle = FakeVehicle()
    node = VehicleNode(
        VehicleNodeConfig(mission_id="t", n_steps=STEPS, step_period_s=1.0, thumbnail_bytes=400),
        observation_model=model,
        area=area,
        vehicle=vehicle,
        camera=TextureCamera(vehicle, px=128),
        transport=FakeTransport(),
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
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the checkout: tests.harness
    _child(sys.argv[1])
