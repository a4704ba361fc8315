"""What recording the mission costs the executive's step: step time with the recorder on and off, in one run.

Two vehicle nodes with the same seed, oracle observation model and scripted vehicle, camera and
transport (the fakes of tests/unit/test_vehicle_node.py, camera images of 64 x 64 px) step through
the same mission in lockstep, one with a real :class:`shared.record.MissionRecorder` writing MCAP
to a temporary folder (its writer thread JPEG-encodes each camera image and compresses chunks),
the other without. Interleaving the two step by step makes machine load hit both alike. The
figure printed is the wall time of ``VehicleNode.step`` (median, p90, mean) for each, the median
of the step-by-step difference (on - off: the same step of the same mission, run back to back),
and the recorder's counters (items written, dropped for a full queue).

    python benchmarks/bench_record.py [--steps 300] [--size 100]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from corobot.shared.messages import Label  # noqa: E402
from corobot.shared.record import MissionRecorder  # noqa: E402
from corobot.shared.survey import SurveyArea  # noqa: E402
from corobot.vehicle.node import VehicleNode, VehicleNodeConfig  # noqa: E402
from corobot.vehicle.observation import make_observation_model  # noqa: E402
from corobot.vehicle.store import VehicleStore  # noqa: E402
from tests.harness.vehicle_fakes import FakeVehicle, camera_image  # noqa: E402


class Camera:
    def __init__(self, vehicle, px: int):
        self.vehicle, self.px = vehicle, px
        self.rng = np.random.default_rng(0)

    def capture(self):
        n, e = self.vehicle.pose
        return camera_image(n, e, self.rng.integers(0, 255, (self.px, self.px, 3), dtype=np.uint8), mission_id="b")


class Transport:
    """Answers every label request at the next step, as an oracle over a fast link would."""

    def __init__(self):
        self.inbox = []

    def publish(self, msg):
        if type(msg).__name__ == "LabelRequest":
            self.inbox.append(
                Label(
                    mission_id="b",
                    image_id=msg.image_id,
                    interesting=msg.cell_ix % 2 == 0,
                    operator="bot",
                    stamp_s=msg.stamp_s,
                )
            )

    def receive(self):
        out, self.inbox = self.inbox, []
        return out


def make_node(folder: Path, n: int, recorder, px: int) -> VehicleNode:
    area = SurveyArea(nx=n, ny=n, cell_size_m=2.0)
    z = np.random.default_rng(1).dirichlet(np.ones(4), size=(n, n))
    vehicle = FakeVehicle(pose=(100.0, 100.0))
    config = VehicleNodeConfig(mission_id="b", n_steps=10**6, step_period_s=1.0, telemetry_period_s=5.0)
    return VehicleNode(
        config,
        observation_model=make_observation_model("oracle", area.shape, topic_z=z),
        area=area,
        vehicle=vehicle,
        camera=Camera(vehicle, px),
        transport=Transport(),
        store=VehicleStore(folder),
        recorder=recorder,
    )


def stats(ms: list[float]) -> str:
    a = np.array(ms)
    return f"median {np.median(a):6.2f} ms, p90 {np.percentile(a, 90):6.2f} ms, mean {a.mean():6.2f} ms"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=300, help="mission steps per node")
    p.add_argument("--size", type=int, default=100, help="map side in cells")
    p.add_argument("--image-px", type=int, default=64, help="camera image side in pixels")
    args = p.parse_args()
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        recorder = MissionRecorder(tmp / "rec", side="vehicle", mission_id="b")
        recorder.start()
        nodes = {
            "off": make_node(tmp / "off", args.size, None, args.image_px),
            "on": make_node(tmp / "on", args.size, recorder, args.image_px),
        }
        times = {k: [] for k in nodes}
        for node in nodes.values():
            node.setup(0.0)
        for i in range(args.steps):
            for name, node in nodes.items() if i % 2 else reversed(nodes.items()):  # alternate who goes first
                t0 = time.perf_counter()
                node.step(float(i))
                times[name].append(1e3 * (time.perf_counter() - t0))
        t0 = time.perf_counter()
        recorder.close()
        close_s = time.perf_counter() - t0
        size = recorder.path.stat().st_size
    print(
        f"executive step ({args.steps} steps, {args.size}x{args.size} map, {args.image_px} px camera, oracle, "
        f"regret, a label back every step)"
    )
    print(f"  recording off: {stats(times['off'])}")
    print(f"  recording on:  {stats(times['on'])}")
    diff = np.array(times["on"]) - np.array(times["off"])  # the same step of the same mission, back to back
    print(
        f"  on - off, step by step: median {np.median(diff):+.2f} ms "
        f"({100 * np.median(diff) / np.median(times['off']):+.1f}% of the median step)"
    )
    print(
        f"  recorder: {recorder.counters['written']} items written, {recorder.counters['dropped']} dropped "
        f"(queue full), {recorder.counters['errors']} errors; {size / 1e6:.2f} MB; close took {close_s:.2f} s"
    )


if __name__ == "__main__":
    main()
