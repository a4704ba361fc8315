"""Codec benchmark: encoded sizes of typical messages, air time, encode/decode rates.

Run: ``python benchmarks/bench_codec.py [--seconds 0.5]``. Sizes are exact and
deterministic; rates depend on the machine. Air time is payload bits over the
link rate (no framing/FEC overhead), for the WHOI Micro-Modem FSK (80 bps),
PSK rate 5 (~5000 bps) and a 1200 bps middle ground.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from corobot.shared.codec import decode, encode  # noqa: E402
from corobot.shared.messages import (  # noqa: E402
    Heartbeat,
    Label,
    LabelRequest,
    MissionState,
    MissionStatus,
    OperatorCommand,
    Telemetry,
    ack_for,
)

JPEG_300 = b"\xff\xd8\xff\xe0" + bytes(range(256)) + bytes(40)


def typical_messages() -> dict[str, object]:
    label = Label(mission_id="dive-042", image_id=1234, interesting=True, operator="alice", stamp_s=86460.5)
    request = LabelRequest(
        mission_id="dive-042",
        image_id=1234,
        stamp_s=86400.125,
        north_m=153.2,
        east_m=-88.5,
        cell_ix=38,
        cell_iy=22,
        jpeg=JPEG_300,
        selector="regret",
        utility=0.0423,
        rank_of=57,
    )
    request_z = LabelRequest(
        mission_id="dive-042",
        image_id=1234,
        stamp_s=86400.125,
        north_m=153.2,
        east_m=-88.5,
        cell_ix=38,
        cell_iy=22,
        jpeg=JPEG_300,
        topics=(0.1,) * 10,
        selector="regret",
        utility=0.0423,
        rank_of=57,
    )
    return {
        "Label": label,
        "LabelRequest (300 B JPEG)": request,
        "LabelRequest (300 B JPEG, 10 topics)": request_z,
        "Ack": ack_for(label, stamp_s=86461.0),
        "Telemetry": Telemetry(
            mission_id="dive-042",
            stamp_s=86400.1,
            north_m=153.2,
            east_m=-88.5,
            depth_m=30.0,
            heading_rad=1.2,
            mission_step=300,
            reward_collected=12,
            reward_estimated=14.2,
            labels_known=20,
            queries_pending=2,
            queue_depth=3,
            state=MissionState.RUNNING,
            autopilot_ok=True,
        ),
        "Heartbeat": Heartbeat(mission_id="dive-042", node="vehicle", stamp_s=86400.0, seq=8640),
        "MissionStatus": MissionStatus(
            mission_id="dive-042", stamp_s=1.0, state=MissionState.PAUSED, step=300, detail="paused by operator"
        ),
        "OperatorCommand": OperatorCommand(
            mission_id="dive-042", command_id=3, stamp_s=2.0, command="set_selector", selector="entropy"
        ),
    }


def rate(fn, seconds: float) -> float:
    n, t0 = 0, time.perf_counter()
    while True:
        for _ in range(200):
            fn()
        n += 200
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=0.3, help="time per rate measurement")
    args = parser.parse_args(argv)
    print(
        f"{'message':40s} {'bytes':>6s} {'@80bps s':>9s} {'@1200 s':>8s} {'@5000 s':>8s} "
        f"{'encode/s':>10s} {'decode/s':>10s}"
    )
    for name, msg in typical_messages().items():
        data = encode(msg)
        assert decode(data) == msg
        enc = rate(lambda: encode(msg), args.seconds)
        dec = rate(lambda: decode(data), args.seconds)
        bits = 8 * len(data)
        print(
            f"{name:40s} {len(data):6d} {bits / 80:9.2f} {bits / 1200:8.3f} {bits / 5000:8.3f} {enc:10.0f} {dec:10.0f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
