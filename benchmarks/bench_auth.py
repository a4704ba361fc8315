"""What authentication costs on the link: bytes per message, frames, and goodput per preset, side by side.

    python benchmarks/bench_auth.py

All in simulated time through the link model the relay and the experiments use
(deterministic, a few seconds of wall time):

1. Overhead per message type: the codec's bytes for a typical message of each
   type that crosses the link, sealed (``shared/auth.py``: +13 bytes), and the
   frames each needs on the presets with small frames (whoi-fsk0 32 B,
   nanomodem 64 B) -- crossing a frame boundary is what really costs airtime.
2. Goodput per preset with and without authentication: one direction saturated
   with one message type (as ``benchmarks/bench_link.py`` does with 300-byte
   blobs), plain and sealed in the same run; goodput = application (codec)
   bytes delivered x 8 / time / bitrate, so the envelope counts as overhead;
   "msg/s" is messages delivered per second.
3. Verification speed: seal + open (HMAC-SHA256) per message on this machine.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_link import _frames_for  # noqa: E402  (its helper: the frames an endpoint sends for one message)
from bench_link import goodput as raw_goodput  # noqa: E402

from corobot.link.presets import PRESETS, preset  # noqa: E402
from corobot.link.queues import QueueConfig  # noqa: E402
from corobot.link.simulator import TOPSIDE, VEHICLE, LinkSimulator  # noqa: E402
from corobot.shared import auth, codec  # noqa: E402
from corobot.shared.messages import (  # noqa: E402
    Ack,
    CommandKind,
    Heartbeat,
    Label,
    LabelRequest,
    MissionStatus,
    OperatorCommand,
    Telemetry,
)

KEY = bytes(range(32))
M = "dive7"  # a typical mission id (5 chars)
THUMB = b"\xff\xd8" + bytes(298)  # the vehicle's default 300-byte thumbnail budget


def samples() -> dict[str, tuple[str, object]]:
    """Message type -> (sending side, a typical message)."""
    t = 123456.789
    return {
        "Label": (TOPSIDE, Label(mission_id=M, image_id=1234, interesting=True, operator="oracle", stamp_s=t)),
        "OperatorCommand": (
            TOPSIDE,
            OperatorCommand(mission_id=M, command_id=2**62 + 12345, stamp_s=t, command=CommandKind.ABORT),
        ),
        "Ack (of a label request)": (TOPSIDE, Ack(mission_id=M, acked_type="LabelRequest", acked_id=1234, stamp_s=t)),
        "Heartbeat": (TOPSIDE, Heartbeat(mission_id=M, node="topside", stamp_s=t, seq=4321)),
        "LabelRequest (300 B JPEG)": (
            VEHICLE,
            LabelRequest(
                mission_id=M,
                image_id=1234,
                stamp_s=t,
                north_m=120.5,
                east_m=-33.25,
                cell_ix=60,
                cell_iy=17,
                jpeg=THUMB,
                topics=None,
                selector="regret",
                utility=0.25,
                rank_of=40,
            ),
        ),
        "Telemetry": (
            VEHICLE,
            Telemetry(
                mission_id=M,
                stamp_s=t,
                north_m=120.5,
                east_m=-33.25,
                depth_m=20.0,
                heading_rad=1.5,
                mission_step=300,
                reward_collected=40,
                reward_estimated=41.5,
                labels_known=35,
                queries_pending=2,
                queue_depth=3,
                state="running",
                autopilot_ok=True,
            ),
        ),
        "MissionStatus": (
            VEHICLE,
            MissionStatus(mission_id=M, stamp_s=t, state="running", step=300, detail="start by operator"),
        ),
    }


def frames(name: str, side: str, size: int) -> int:
    up, down = preset(name)
    _, fr = _frames_for(up if side == VEHICLE else down, {"m": QueueConfig()}, "m", size)
    return len(fr)


def saturate(name: str, side: str, payloads: list[bytes], app_bytes: int) -> tuple[float, float]:
    """(goodput/bitrate counting ``app_bytes`` per message, messages per second) with ``payloads`` backlogged."""
    up, down = preset(name)
    cfg = up if side == VEHICLE else down
    sim = LinkSimulator(up, down, {"bulk": QueueConfig(max_len=len(payloads) + 1)}, seed=0)
    for p in payloads:
        sim.push(side, "bulk", p, now=0.0)
    last, n = 0.0, 0
    while (t := sim.next_deadline()) is not None:
        for t_arrive, _, _msg in sim.run_until(t):
            last, n = t_arrive, n + 1
    assert n == len(payloads), (name, n)
    return n * app_bytes * 8 / last / cfg.bitrate_bps, n / last


def goodput_rows(transmissions: int = 60):
    sealer = auth.Sealer(KEY, auth.Sender.TOPSIDE)
    rows = []
    for type_name in ("Label", "OperatorCommand", "LabelRequest (300 B JPEG)", "Telemetry"):
        side, msg = samples()[type_name]
        plain = codec.encode(msg)
        for name in PRESETS:
            up, down = preset(name)
            cfg = up if side == VEHICLE else down
            n = min(4000, max(8, transmissions * cfg.packet_bytes // (len(plain) + auth.OVERHEAD_BYTES)))
            g0, r0 = saturate(name, side, [plain] * n, len(plain))
            g1, r1 = saturate(name, side, [sealer.seal(plain) for _ in range(n)], len(plain))
            rows.append((type_name, name, g0, g1, r0, r1))
    return rows


def speed(n: int = 20000) -> float:
    plain = codec.encode(samples()["Label"][1])
    sealer = auth.Sealer(KEY, auth.Sender.TOPSIDE)
    verifier = auth.Verifier(KEY, {auth.Sender.TOPSIDE}, guard=auth.ReplayGuard(window=256))
    start = time.perf_counter()
    for _ in range(n):
        verifier.open(sealer.seal(plain))
    return (time.perf_counter() - start) / n


def main() -> None:
    start = time.perf_counter()
    print(
        f"1. Overhead per message (mission id {M!r}; envelope = 1 sender + 6 counter + 6 tag = "
        f"{auth.OVERHEAD_BYTES} B, as MAVLink 2 signing's 13)"
    )
    print(f"   {'message':<27} {'plain B':>7} {'sealed B':>8} {'+%':>6}   {'fsk0 frames':>11} {'nanomodem frames':>16}")
    for type_name, (side, msg) in samples().items():
        n = len(codec.encode(msg))
        s = n + auth.OVERHEAD_BYTES
        print(
            f"   {type_name:<27} {n:>7d} {s:>8d} {100 * auth.OVERHEAD_BYTES / n:>5.0f}%   "
            f"{frames('whoi-fsk0', side, n):>5d} -> {frames('whoi-fsk0', side, s):<3d} "
            f"{frames('nanomodem', side, n):>9d} -> {frames('nanomodem', side, s):<3d}"
        )
    print("   (frames: link frames one message needs plain -> sealed, fragment headers included)")

    print("\n2. Goodput under saturation, plain vs authenticated (one direction backlogged with one type)")
    print(
        f"   {'message':<27} {'preset':<12} {'goodput plain':>13} {'sealed':>7} {'msg/s plain':>11} "
        f"{'sealed':>9} {'sealed/plain':>12}"
    )
    for type_name, name, g0, g1, r0, r1 in goodput_rows():
        print(f"   {type_name:<27} {name:<12} {g0:>13.3f} {g1:>7.3f} {r0:>11.4g} {r1:>9.4g} {r1 / r0:>12.3f}")
    print("   (goodput = codec bytes delivered x 8 / time / bitrate; the 13 envelope bytes count as overhead)")
    print(
        "   reference, bench_link's 300-byte blobs: "
        + ", ".join(f"{name} {raw_goodput(name)[0]:.3f}" for name in PRESETS)
    )

    print(f"\n3. seal + verify (HMAC-SHA256, replay window) per Label: {1e6 * speed():.1f} us on this machine")
    print(f"\n   done in {time.perf_counter() - start:.2f} s wall time")


if __name__ == "__main__":
    main()
