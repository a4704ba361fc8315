"""`corobot camera` on a 1080p30 H.264 RTP stream: CPU per wall second, query latency, and placement.

    .venv/bin/python benchmarks/bench_camera_node.py [--seconds 20] [--size 1920x1080] [--bitrate 8M]

1. Debian's ffmpeg encodes a 10 s 1080p30 H.264 clip (x264, SPS/PPS repeated in-band, a key
   frame every second, ``--bitrate``) once, then streams it over RTP in a loop with ``-c copy``
   (no encoding while measuring), as a camera's hardware encoder would.
2. ``corobot camera rtp:udp://127.0.0.1:PORT`` decodes it; its CPU (user + system, from
   /proc/PID/stat) is read over ``--seconds`` of wall time: the target is <= 1 core-s per
   wall-s, frames dropped rather than lagging (the node's own count of dropped frames is
   printed from its log).
3. A Zenoh client queries it 10 times a second: latency from ``get`` to the decoded reply
   (the latest decoded frame, converted to 64 x 64 RGB), p50 / p99 / max; target p99 <= 100 ms.
   Also the reported age of the frame.
4. Pose matching against the simulator's kinematic vehicle as ground truth (the unit test's
   scenario, tests/unit/test_camera_pose.py): the fraction of images placed in the true 2 m
   cell at 1.5 m/s with 0.5 s camera latency configured, and without the pose history.

Figures depend on the machine and its load; say which when quoting them.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from corobot.shared import topics  # noqa: E402
from corobot.shared.codec import decode  # noqa: E402
from corobot.shared.zenoh_config import session_json5  # noqa: E402


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="wall seconds measured")
    ap.add_argument("--size", default="1920x1080", help="stream resolution")
    ap.add_argument("--bitrate", default="8M", help="x264 bitrate of the clip")
    ap.add_argument("--skip-placement", action="store_true", help="skip the pose-matching figure")
    args = ap.parse_args()
    if shutil.which("ffmpeg") is None:
        print("needs ffmpeg (apt-get install ffmpeg)", file=sys.stderr)
        return 2
    import zenoh

    tmp = Path(tempfile.mkdtemp(prefix="bench-camera-"))
    clip = tmp / "clip.mkv"
    t0 = time.monotonic()
    subprocess.run(
        [
            "ffmpeg",
            "-hide_banner",
            "-loglevel",
            "error",
            "-f",
            "lavfi",
            "-i",
            f"testsrc2=size={args.size}:rate=30",
            "-t",
            "10",
            "-c:v",
            "libx264",
            "-preset",
            "veryfast",
            "-b:v",
            args.bitrate,
            "-g",
            "30",
            "-pix_fmt",
            "yuv420p",
            "-x264-params",
            "repeat-headers=1",
            str(clip),
        ],
        check=True,
    )
    print(f"clip: {args.size} 30 fps H.264 {args.bitrate}bit/s, encoded in {time.monotonic() - t0:.1f} s")
    port, zport = free_port(socket.SOCK_DGRAM), free_port()
    node = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "corobot",
            "camera",
            f"rtp:udp://127.0.0.1:{port}",
            "--mission",
            "bench",
            "--listen",
            f"tcp/127.0.0.1:{zport}",
        ],
        cwd=ROOT,
        stderr=subprocess.PIPE,
        text=True,
    )
    sender = subprocess.Popen(
        [
            "ffmpeg",
            "-hide_banner",
            "-loglevel",
            "error",
            "-re",
            "-stream_loop",
            "-1",
            "-i",
            str(clip),
            "-c",
            "copy",
            "-f",
            "rtp",
            f"rtp://127.0.0.1:{port}",
        ],
        stdout=subprocess.DEVNULL,
    )
    session = None
    try:
        session = zenoh.open(zenoh.Config.from_json5(session_json5(connect=[f"tcp/127.0.0.1:{zport}"])))
        key = topics.onboard_camera_image("bench")
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # warm up: until the first frame is served
            if any(r.ok is not None for r in session.get(key, timeout=2.0)):
                break
            time.sleep(0.2)
        else:
            print("the node served no frame within 30 s", file=sys.stderr)
            return 1
        time.sleep(2.0)
        c0, w0 = cpu_s(node.pid), time.monotonic()
        lat, ages, errors = [], [], 0
        while time.monotonic() - w0 < args.seconds:
            q0 = time.perf_counter()
            got = None
            for r in session.get(key, timeout=2.0):
                got = r
            dt = time.perf_counter() - q0
            if got is not None and got.ok is not None:
                lat.append(dt * 1e3)
                ages.append(decode(got.ok.payload.to_bytes()).age_s * 1e3)
            else:
                errors += 1
            time.sleep(max(0.0, 0.1 - dt))
        c1, w1 = cpu_s(node.pid), time.monotonic()
    finally:
        if session is not None:
            session.close()
        sender.send_signal(signal.SIGINT)
        node.send_signal(signal.SIGINT)
        try:
            _, log = node.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            node.kill()
            _, log = node.communicate()
        sender.wait(10)
        shutil.rmtree(tmp, ignore_errors=True)
    lat_a, age_a = np.array(lat), np.array(ages)
    print(f"decode: {(c1 - c0) / (w1 - w0):.2f} core-s per wall-s over {w1 - w0:.0f} s (target <= 1.00)")
    summary = [ln for ln in log.splitlines() if "images served" in ln]
    print("node:", summary[-1].split("vehicle.camera: ", 1)[-1] if summary else "(no summary line)")
    print(
        f"query: {len(lat)} answered, {errors} not; latency p50 {np.percentile(lat_a, 50):.1f} ms, "
        f"p99 {np.percentile(lat_a, 99):.1f} ms, max {lat_a.max():.1f} ms (target p99 <= 100)"
    )
    print(f"frame age at reply: p50 {np.percentile(age_a, 50):.0f} ms, p99 {np.percentile(age_a, 99):.0f} ms")
    if not args.skip_placement:
        from tests.unit.test_camera_pose import _trial

        runs = [_trial(seed) for seed in range(3)]
        n = sum(k for _, k in runs)
        placed = sum(f * k for f, k in runs) / n
        naive = _trial(0, naive=True)[0]
        print(
            f"placement: {placed:.4f} of {n} images in the true cell at 1.5 m/s, 0.5 s latency configured "
            f"(target >= 0.99); {naive:.3f} placed at the query's pose instead"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
