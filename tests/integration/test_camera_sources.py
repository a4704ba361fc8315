"""`corobot camera` as a user runs it, fed by real encoders, queried over real Zenoh.

* RTP: Debian's ffmpeg encodes H.264 (libx264) and streams RTP over UDP into the node; the stream is
  stopped (queries are refused as stale) and started again (the node reconnects). H.265 (libx265) too.
* A stills folder fed at a stills camera's rate (1 Hz) with real EXIF times written by Pillow, on a
  camera clock two hours ahead without a zone (``--clock-offset-s 7200``), plus files that are not
  images: the ages the node reports match the EXIF times, the bad files are counted drops.
* V4L2 needs a device (v4l2loopback is not available in containers): its decoding path is PyAV's,
  exercised here with a file source (an H.264 MP4 made by ffmpeg); a missing device is a one-line
  error at start.
"""

import datetime as dt
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from PIL import Image

from corobot.shared import topics
from corobot.shared.codec import decode
from corobot.shared.messages import CameraImage
from corobot.shared.zenoh_config import session_json5

pytestmark = pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="needs Debian's ffmpeg (.ci/run installs it)")

ROOT = Path(__file__).resolve().parents[2]


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_camera(*args, env_extra=None):
    zport = free_port()
    cmd = [sys.executable, "-m", "corobot", "camera", *args, "--mission", "cam", "--listen", f"tcp/127.0.0.1:{zport}"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, zport


def stop(proc) -> tuple[int, str]:
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return proc.returncode, err


class Client:
    def __init__(self, zport):
        deadline = time.monotonic() + 20
        while True:
            try:
                self.s = zenoh.open(
                    zenoh.Config.from_json5(session_json5(connect=[f"tcp/127.0.0.1:{zport}"], connect_timeout_s=2.0))
                )
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.key = topics.onboard_camera_image("cam")

    def query(self):
        """(CameraImage or None, error text or None)."""
        for r in self.s.get(self.key, timeout=2.0):
            if r.ok is not None:
                return decode(r.ok.payload.to_bytes(), expect=CameraImage), None
            return None, r.err.payload.to_bytes().decode()
        return None, "no reply"

    def wait_for(self, want, timeout_s=20.0):
        """Query until ``want(image, error)`` is true; return that (image, error)."""
        deadline = time.monotonic() + timeout_s
        last = None
        while time.monotonic() < deadline:
            last = self.query()
            if want(*last):
                return last
            time.sleep(0.1)
        raise AssertionError(f"condition not met within {timeout_s} s; last reply {last!r}")

    def close(self):
        self.s.close()


def ffmpeg_rtp(port, size="640x360", seconds=60):
    return subprocess.Popen(
        [
            "ffmpeg",
            "-hide_banner",
            "-loglevel",
            "error",
            "-re",
            "-f",
            "lavfi",
            "-i",
            f"testsrc2=size={size}:rate=30",
            "-t",
            str(seconds),
            "-c:v",
            "libx264",
            "-preset",
            "ultrafast",
            "-tune",
            "zerolatency",
            "-g",
            "15",
            "-x264-params",
            "repeat-headers=1",
            "-f",
            "rtp",
            f"rtp://127.0.0.1:{port}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def test_rtp_h264_from_ffmpeg_is_served_refused_when_dead_and_picked_up_again():
    port = free_port(socket.SOCK_DGRAM)
    cam, zport = start_camera(
        f"rtp:udp://127.0.0.1:{port}",
        "--size",
        "48x32",
        "--max-age-s",
        "1",
        "--read-timeout-s",
        "1",
        "--reconnect-s",
        "0.3",
        "--latency-s",
        "0.1",
    )
    enc = ffmpeg_rtp(port)
    client = Client(zport)
    try:
        # timed from the stream's PTS once the demuxer has them (a frame before that, seen beside a busy CPU,
        # is timed by its arrival, meta "time_from": "arrival")
        image, _ = client.wait_for(lambda im, err: im is not None and json.loads(im.meta)["time_from"] == "pts")
        assert (image.width_px, image.height_px, image.posed) == (48, 32, False)
        # at least the configured latency; never older than --max-age-s, which the node refuses past (the
        # decode's own lag on a busy machine can take most of that second)
        assert 0.1 <= image.age_s < 1.0
        rgb = np.frombuffer(image.rgb, np.uint8).reshape(32, 48, 3)
        assert rgb.std() > 10  # testsrc2's colours, not a grey frame
        enc.send_signal(signal.SIGINT)
        enc.wait(10)
        _, err = client.wait_for(lambda im, err: err is not None and "old" in err)  # stale: a dead stream
        time.sleep(2.0)  # dead for longer than --read-timeout-s: the node closes the input and reopens it
        enc = ffmpeg_rtp(port)
        image, _ = client.wait_for(lambda im, err: im is not None and im.age_s < 1.0)
    finally:
        client.close()
        enc.kill()
        enc.wait()
        code, log = stop(cam)
    assert code == 0, log
    assert "receiving 640x360 h264 (reception #1)" in log and "Traceback" not in log
    assert "(reception #2)" in log  # the stream that came back was picked up


def _jpeg_with_exif(path: Path, when_local: dt.datetime, *, colour, exposure=(1, 250), iso=200):
    img = Image.fromarray(np.full((120, 160, 3), colour, np.uint8))
    exif = Image.Exif()
    ifd = exif.get_ifd(0x8769)
    ifd[0x9003] = when_local.strftime("%Y:%m:%d %H:%M:%S")
    ifd[0x9291] = f"{when_local.microsecond // 1000:03d}"
    ifd[0x829A] = exposure
    ifd[0x8827] = iso
    buf = io.BytesIO()
    img.save(buf, "JPEG", exif=exif.tobytes())
    tmp = path.with_name("." + path.name)
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)  # as a camera's copy would: the file appears whole


def test_stills_folder_with_exif_times_at_a_stills_rate(tmp_path):
    (tmp_path / "old.jpg").write_bytes(b"from an earlier dive")  # there before the start: skipped
    cam, zport = start_camera(
        f"folder:{tmp_path}", "--size", "16x16", "--clock-offset-s", "7200", "--poll-s", "0.1", "--max-age-s", "4"
    )
    client = Client(zport)
    try:
        _, err = client.wait_for(lambda im, err: err is not None)
        assert "no frame" in err
        taken = []
        for k in range(4):  # a still every second, EXIF in the camera's local time (UTC+2, no zone)
            now = dt.datetime.now(dt.timezone.utc)
            exposed = now - dt.timedelta(seconds=0.4)  # exposure, then 0.4 s of processing before the file
            _jpeg_with_exif(
                tmp_path / f"P{k:04d}.JPG",
                (exposed + dt.timedelta(hours=2)).replace(tzinfo=None),
                colour=(40 * k, 100, 200),
            )
            taken.append(exposed.timestamp())
            if k == 1:
                (tmp_path / "notes.txt").write_text("not an image")
                (tmp_path / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 truncated")
            image, _ = client.wait_for(
                lambda im, err, k=k: (
                    im is not None  # this still (JPEG: +-3)
                    and abs(int(np.frombuffer(im.rgb, np.uint8)[0]) - 40 * k) <= 3
                ),
                timeout_s=5,
            )
            asked = time.time()
            # the age the node gives is the time since the EXIF exposure, on the true clock
            assert abs((asked - image.age_s) - taken[-1]) < 0.25, asked - image.age_s - taken[-1]
            meta = json.loads(image.meta)
            assert meta["time_from"] == "exif" and meta["exposure_s"] == 0.004 and meta["iso"] == 200
            time.sleep(max(0.0, 1.0 - (time.time() - now.timestamp())))
        _, err = client.wait_for(lambda im, err: err is not None and "old" in err, timeout_s=8)  # no new stills
    finally:
        client.close()
        code, log = stop(cam)
    assert code == 0, log
    assert "Traceback" not in log
    assert "is not an image Pillow can read" in log and "'not_image': 2" in log  # both counted, logged once
    assert "1 files already there are skipped" in log


def test_file_source_decodes_h264_like_a_device_would(tmp_path):
    clip = tmp_path / "clip.mp4"
    subprocess.run(
        [
            "ffmpeg",
            "-hide_banner",
            "-loglevel",
            "error",
            "-f",
            "lavfi",
            "-i",
            "testsrc2=size=320x240:rate=10",
            "-t",
            "2",
            "-c:v",
            "libx264",
            "-pix_fmt",
            "yuv420p",
            str(clip),
        ],
        check=True,
        timeout=60,
    )
    cam, zport = start_camera(f"file:{clip}?loop=1", "--size", "32x24", "--choice", "sharpest:5")
    client = Client(zport)
    try:
        image, _ = client.wait_for(lambda im, err: im is not None)
        assert (image.width_px, image.height_px) == (32, 24)
        assert json.loads(image.meta)["sharpness"] > 0
    finally:
        client.close()
        code, log = stop(cam)
    assert code == 0 and "Traceback" not in log


@pytest.mark.parametrize(
    "source, code, text",
    [
        ("v4l2:/dev/video97", 2, "no video device /dev/video97"),
        ("folder:/nonexistent/stills", 2, "no folder /nonexistent/stills"),
        ("file:/nonexistent.mp4", 2, "no video file /nonexistent.mp4"),
        ("webcam:0", 2, "expected v4l2:/dev/videoN"),
    ],
)
def test_bad_sources_are_one_line_errors_at_start(source, code, text):
    proc = subprocess.run(
        [sys.executable, "-m", "corobot", "camera", source, "--connect", "tcp/127.0.0.1:1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == code, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and text in lines[0] and lines[0].startswith("corobot camera: error:"), proc.stderr


def test_an_rtp_port_in_use_is_a_one_line_fault():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        proc = subprocess.run(
            [sys.executable, "-m", "corobot", "camera", f"rtp:udp://127.0.0.1:{port}", "--connect", "tcp/127.0.0.1:1"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 1 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert f"cannot receive RTP on udp 127.0.0.1:{port}" in proc.stderr


def test_rtp_h265_from_ffmpeg_is_served():
    port = free_port(socket.SOCK_DGRAM)
    cam, zport = start_camera(f"rtp:udp://127.0.0.1:{port}?codec=h265", "--size", "16x16")
    enc = subprocess.Popen(
        [
            "ffmpeg",
            "-hide_banner",
            "-loglevel",
            "error",
            "-re",
            "-f",
            "lavfi",
            "-i",
            "testsrc2=size=320x240:rate=15",
            "-t",
            "60",
            "-c:v",
            "libx265",
            "-preset",
            "ultrafast",
            "-tune",
            "zerolatency",
            "-x265-params",
            "repeat-headers=1:log-level=error",
            "-g",
            "15",
            "-f",
            "rtp",
            f"rtp://127.0.0.1:{port}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    client = Client(zport)
    try:
        image, _ = client.wait_for(lambda im, err: im is not None)
        assert (image.width_px, image.height_px, image.posed) == (16, 16, False)
    finally:
        client.close()
        enc.kill()
        enc.wait()
        code, log = stop(cam)
    assert code == 0 and "receiving 320x240 hevc (reception #1)" in log and "Traceback" not in log
