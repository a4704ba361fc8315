"""The camera node's pure parts: frame buffer and choice, stream clock, a still's time, the query's answer."""

import datetime as dt
import json

import numpy as np
import pytest

from corobot.shared.codec import decode, encode
from corobot.shared.errors import ConfigError
from corobot.shared.messages import CameraImage
from corobot.vehicle.camera.frames import Frame, FrameBuffer, FrameChoice, NoFrame, StreamClock, parse_choice, sharpness
from corobot.vehicle.camera.server import CameraServer, ServerSettings, crop_resize_box
from corobot.vehicle.camera.sources import parse_source
from corobot.vehicle.camera.stamps import (
    exposure_meta,
    parse_exif_datetime,
    parse_name_time,
    parse_xmp_time,
    still_time,
)


def utc(*a):
    return dt.datetime(*a, tzinfo=dt.timezone.utc).timestamp()


# ------------------------------------------------------------------------------ frames
def test_latest_and_sharpest_of_the_last_n():
    b = FrameBuffer(keep=5, max_age_s=10.0)
    for i, s in enumerate([5.0, 9.0, 1.0, 3.0, 2.0]):
        b.push(Frame(taken_s=float(i), image=i, sharpness=s))
    assert b.choose(4.5).image == 4
    assert b.choose(4.5, FrameChoice("sharpest", 3)).image == 3  # of frames 2, 3, 4: sharpness 1, 3, 2
    assert b.choose(4.5, FrameChoice("sharpest", 5)).image == 1
    b.push(Frame(taken_s=5.0, image=5, sharpness=3.0))  # a tie with frame 3: the newer wins
    assert b.choose(5.5, FrameChoice("sharpest", 3)).image == 5


def test_refusals_no_frame_stale_future():
    b = FrameBuffer(keep=3, max_age_s=2.0)
    with pytest.raises(NoFrame) as e:
        b.choose(0.0)
    assert e.value.reason == "no_frame"
    b.push(Frame(taken_s=10.0, image=None))
    with pytest.raises(NoFrame) as e:
        b.choose(12.5)
    assert e.value.reason == "stale"
    with pytest.raises(NoFrame) as e:
        b.choose(9.0)
    assert e.value.reason == "future"


def test_parse_choice():
    assert parse_choice("latest") == FrameChoice("latest", 1)
    assert parse_choice("sharpest:7") == FrameChoice("sharpest", 7)
    for bad in ("sharpest:0", "sharpest:x", "best"):
        with pytest.raises(ValueError):
            parse_choice(bad)


def test_sharpness_prefers_the_crisp_image():
    rng = np.random.default_rng(0)
    crisp = (rng.random((64, 64)) > 0.5).astype(np.uint8) * 255
    from scipy.ndimage import uniform_filter

    blurred = uniform_filter(crisp.astype(float), 7).astype(np.uint8)
    assert sharpness(crisp, step=1) > 5 * sharpness(blurred, step=1)
    assert sharpness(np.full((64, 64), 7, np.uint8)) == 0.0


def test_stream_clock_removes_queueing_jitter_and_restarts_on_a_jump():
    c = StreamClock(window_s=10.0, max_jump_s=1.0)
    # pts 0, 0.1, 0.2 ... arrive 5.0 s later plus 0, 30, 10, 0, 20 ms of queueing
    delays = [0.0, 0.03, 0.01, 0.0, 0.02]
    stamps = [c.stamp(0.1 * k, 5.0 + 0.1 * k + d) for k, d in enumerate(delays)]
    assert stamps == pytest.approx([5.0 + 0.1 * k for k in range(5)], abs=1e-9)
    assert c.stamp(0.5, 5.5 + 3.0) == pytest.approx(5.5)  # a 3 s stall here: still the least delay
    assert c.resets == 0
    assert c.stamp(1000.0, 5.6) == pytest.approx(5.6)  # the sender's clock jumped ahead: start over
    assert c.stamp(0.2, 5.7) == pytest.approx(5.7)  # ... and back (a reboot): start over
    assert c.resets == 2


# ------------------------------------------------------------------------------ stamps
def test_exif_time_with_subseconds_and_zone():
    assert parse_exif_datetime("2026:12:20 14:26:30", "25", "+02:00") == pytest.approx(
        utc(2026, 12, 20, 12, 26, 30) + 0.25
    )
    assert parse_exif_datetime(b"2026:12:20 14:26:30\x00") == utc(2026, 12, 20, 14, 26, 30)
    with pytest.raises(ValueError):
        parse_exif_datetime("2026-12-20 14:26:30")


def test_xmp_and_name_times():
    xmp = b'<x:xmpmeta><rdf:Description exif:DateTimeOriginal="2026-12-20T14:26:30.5Z"/></x:xmpmeta>'
    assert parse_xmp_time(xmp) == pytest.approx(utc(2026, 12, 20, 14, 26, 30) + 0.5)
    assert parse_xmp_time(b"<xmp:CreateDate>2026-12-20T14:26:30+01:00</xmp:CreateDate>") == utc(
        2026, 12, 20, 13, 26, 30
    )
    assert parse_name_time("IMG_20261220_142630_250.jpg") == pytest.approx(utc(2026, 12, 20, 14, 26, 30) + 0.25)
    assert parse_name_time("20261220T142630.5.png") == pytest.approx(utc(2026, 12, 20, 14, 26, 30) + 0.5)
    assert parse_name_time("frame_0001.png") is None
    assert parse_name_time("IMG_20261399_142630.jpg") is None  # not a date


def test_still_time_order_and_fallbacks():
    ifd = {0x9003: "2026:12:20 14:26:30", 0x9291: "5"}
    t = still_time(exif={1: 1}, exif_ifd=ifd, xmp=None, name="IMG_20200101_000000.jpg", mtime_s=1.0)
    assert (t.posix_s, t.source) == (pytest.approx(utc(2026, 12, 20, 14, 26, 30) + 0.5), "exif")
    t = still_time(exif=None, exif_ifd=None, xmp=None, name="IMG_20200101_000000.jpg", mtime_s=1.0)
    assert t.source == "name"
    t = still_time(exif=None, exif_ifd={0x9003: "garbage"}, xmp=None, name="a.jpg", mtime_s=42.0)
    assert (t.posix_s, t.source) == (42.0, "mtime") and "EXIF" in t.problems[0]
    t = still_time(exif=None, exif_ifd=None, xmp=None, name="a.jpg", mtime_s=42.0, allowed=("exif", "xmp"))
    assert t.posix_s is None and t.source == "none"


def test_exposure_meta():
    assert exposure_meta({0x829A: (1, 250), 0x829D: (28, 10), 0x8827: 400}) == {
        "exposure_s": 0.004,
        "f_number": 2.8,
        "iso": 400,
    }
    assert exposure_meta({0x829A: (1, 0)}) == {}


# ------------------------------------------------------------------------------ the answer
def test_answer_carries_age_offset_and_metadata_and_round_trips_the_codec():
    b = FrameBuffer(keep=4, max_age_s=5.0)
    img = np.arange(16 * 16 * 3, dtype=np.uint8).reshape(16, 16, 3)
    b.push(Frame(taken_s=100.0, image=img, sharpness=12.345, meta={"source": "folder", "exposure_s": 0.004}))
    server = CameraServer(
        ServerSettings(mission_id="m", width_px=16, height_px=16, offset_forward_m=0.3, offset_right_m=-0.1),
        b,
        lambda im, w, h: im,
    )
    msg = decode(encode(server.answer(100.75)), expect=CameraImage)
    assert msg.posed is False and msg.age_s == pytest.approx(0.75) and msg.stamp_s == 100.0
    assert msg.offset_forward_m == pytest.approx(0.3) and msg.offset_right_m == pytest.approx(-0.1)
    assert json.loads(msg.meta) == {"source": "folder", "exposure_s": 0.004, "sharpness": 12.35}
    assert msg.rgb == img.tobytes()


class _Query:
    def __init__(self):
        self.replies, self.errors = [], []

    def reply(self, key, payload):
        self.replies.append(payload)

    def reply_err(self, payload):
        self.errors.append(payload)


def test_handle_query_replies_errors_and_never_raises():
    b = FrameBuffer(keep=2, max_age_s=1.0)
    server = CameraServer(ServerSettings(width_px=8, height_px=8), b, lambda im, w, h: 1 / 0)
    q = _Query()
    server.handle_query(q, 0.0)
    assert server.refused == {"no_frame": 1} and b"no frame" in q.errors[0]
    b.push(Frame(taken_s=0.0, image=None))
    server.handle_query(q, 0.1)  # the conversion raises: a failed count and an error reply
    assert server.failed == 1 and b"ZeroDivisionError" in q.errors[1]
    assert not q.replies


def test_crop_box_keeps_the_centre_at_the_output_aspect():
    assert crop_resize_box(1920, 1080, 64, 64) == (420, 0, 1500, 1080)
    assert crop_resize_box(100, 200, 50, 50) == (0, 50, 100, 150)


def test_parse_source():
    s = parse_source("rtp:udp://0.0.0.0:5600")
    assert (s.kind, s.target, s.options["codec"], s.options["pt"]) == ("rtp", "0.0.0.0:5600", "h264", "96")
    assert parse_source("rtp:udp://0.0.0.0:5600?codec=h265&pt=97").options["codec"] == "h265"
    assert parse_source("v4l2:/dev/video0?video_size=1280x720").options == {"video_size": "1280x720"}
    assert parse_source("folder:/tmp/x").target == "/tmp/x" and parse_source("sim").kind == "sim"
    for bad in (
        "rtp:tcp://0.0.0.0:5600",
        "rtp:udp://0.0.0.0",
        "rtp:udp://0.0.0.0:5600?codec=vp8",
        "webcam:/dev/video0",
        "folder:",
        "/dev/video0",
    ):
        with pytest.raises(ConfigError):
            parse_source(bad)
