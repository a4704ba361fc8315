"""The camera node's source shells: each fills a FrameBuffer from one kind of camera.

Theory of operation
-------------------
A source runs on its own daemon thread (``start(stop)``), pushes a
:class:`~vehicle.camera.frames.Frame` per image into the buffer, and offers
``to_rgb(image, w, h)`` for the frame that is sent. Times: ``clock`` is the node's
mission clock (``now()``, seconds); stream frames are stamped on arrival minus the
configured ``latency_s`` (encoder + network + decoder delay, which a field team
measures once by filming a clock); stills carry their own time (EXIF / XMP / name /
mtime, :mod:`vehicle.camera.stamps`) on the camera's clock, corrected by
``clock_offset_s`` (camera clock minus true time) and ``latency_s``.

* :class:`AvSource` (PyAV, its own FFmpeg): ``rtp:udp://HOST:PORT`` (an SDP file is
  written for payload type ``pt`` and ``codec`` h264 or h265, as GStreamer's
  ``rtph264pay`` / the BlueROV2 send on port 5600), ``v4l2:/dev/videoN`` (FFmpeg's
  video4linux2 input), ``file:PATH`` (any video file, paced at its own frame rate,
  ``loop=1`` to repeat: the decoding path without a device). Query parameters after
  ``?`` are FFmpeg input options (``video_size=1280x720&framerate=30``).
  A frame's time is its stream timestamp mapped to the node's clock by
  :class:`~vehicle.camera.frames.StreamClock` (no arrival jitter), minus ``latency_s``.
  Every decoded frame is kept as FFmpeg's frame (YUV); its sharpness is computed on
  a subsample of the luma plane, and RGB is made only for a frame that is sent.
  A read that blocks for ``read_timeout_s`` (a dead stream), a decode error or the
  end of a file closes the input, is counted and logged, and the input is opened
  again after ``reconnect_s``: a stream that comes back is picked up. Frames are
  dropped rather than queued: if decoding falls behind arrival by more than
  ``max_lag_s`` (judged from the stream's timestamps), only key frames are decoded
  until it has caught up (counted in ``dropped``).
* :class:`FolderSource` (Pillow): every ``poll_s``, files that appeared since the
  start (files already there belong to an earlier dive and are skipped, unless
  ``backlog``) and whose size has stopped changing are read oldest first; a file
  Pillow cannot read is a counted ``not_image`` drop, a still without any usable
  time a counted ``no_time`` drop. Each still is scaled to the node's output size
  once, on reading.

Nothing a source receives raises out of its thread; counters are in ``counts``.
"""

from __future__ import annotations

import collections
import logging
import os
import socket
import tempfile
import threading
import time
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from corobot.shared.errors import ConfigError, FaultError
from corobot.vehicle.camera.frames import Frame, FrameBuffer, StreamClock, sharpness
from corobot.vehicle.camera.server import crop_resize_box
from corobot.vehicle.camera.stamps import TIME_SOURCES, exposure_meta, still_time

log = logging.getLogger("corobot.vehicle.camera")

__all__ = ["SourceSpec", "parse_source", "AvSource", "FolderSource", "make_source", "IMAGE_SUFFIXES"]

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp")
KINDS = ("v4l2", "rtp", "file", "folder", "sim")


@dataclass(frozen=True, slots=True)
class SourceSpec:
    kind: str
    target: str  # device path, host:port, file or folder path
    options: dict = field(default_factory=dict)

    def __str__(self) -> str:
        return f"{self.kind}:{self.target}"


def parse_source(text: str) -> SourceSpec:
    """``v4l2:/dev/video0``, ``rtp:udp://0.0.0.0:5600[?codec=h265&pt=96]``, ``file:PATH``, ``folder:PATH``,
    ``sim``. ConfigError("source", ...) saying what is accepted."""
    kind, sep, rest = str(text).partition(":")
    if kind == "sim" and not rest:
        return SourceSpec("sim", "")
    if not sep or kind not in KINDS or not rest:
        raise ConfigError(
            "source", f"expected v4l2:/dev/videoN, rtp:udp://HOST:PORT, folder:PATH, file:PATH or sim, got {text!r}"
        )
    target, _, query = rest.partition("?")
    options = dict(urllib.parse.parse_qsl(query, keep_blank_values=True))
    if kind == "rtp":
        u = urllib.parse.urlsplit(target)
        try:
            port = u.port
        except ValueError:
            port = None
        if u.scheme != "udp" or not u.hostname or port is None or not 1 <= port <= 65535:
            raise ConfigError("source", f"expected rtp:udp://HOST:PORT (e.g. rtp:udp://0.0.0.0:5600), got {text!r}")
        codec = options.setdefault("codec", "h264").lower()
        if codec not in ("h264", "h265", "hevc"):
            raise ConfigError("source", f"rtp codec must be h264 or h265, got {codec!r}")
        pt = options.setdefault("pt", "96")
        if not (pt.isdigit() and 96 <= int(pt) <= 127):
            raise ConfigError("source", f"rtp payload type pt must be a dynamic type 96..127, got {pt!r}")
        target = f"{u.hostname}:{port}"
    return SourceSpec(kind, target, options)


def _resize(img, w: int, h: int):
    """A Pillow image centre-cropped to w:h and scaled to w x h, as (h, w, 3) uint8."""
    from PIL import Image

    img = img.convert("RGB")
    box = crop_resize_box(img.width, img.height, w, h)
    return np.asarray(img.resize((w, h), Image.Resampling.BOX, box=box), dtype=np.uint8)


class _Base:
    def __init__(self, spec: SourceSpec, buffer: FrameBuffer, clock, *, latency_s: float = 0.0) -> None:
        self.spec, self.buffer, self.clock, self.latency_s = spec, buffer, clock, float(latency_s)
        self.counts: collections.Counter[str] = collections.Counter()
        self._thread: threading.Thread | None = None
        self._last_log: dict[str, float] = {}

    def _warn(self, what: str, text: str, *args) -> None:
        """Count ``what`` and log it at most every 10 s (a dead stream must not flood the log)."""
        self.counts[what] += 1
        now = time.monotonic()
        if now - self._last_log.get(what, -1e9) >= 10.0:
            self._last_log[what] = now
            log.warning("camera %s: " + text + " (%s so far: %d)", self.spec, *args, what, self.counts[what])

    def run(self, stop: threading.Event) -> None:
        """Capture into the buffer until ``stop`` is set (each source has its own)."""
        raise NotImplementedError

    def start(self, stop: threading.Event) -> None:
        self._thread = threading.Thread(
            target=self._run_guarded, args=(stop,), name=f"camera-{self.spec.kind}", daemon=True
        )
        self._thread.start()

    def join(self, timeout: float) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def _run_guarded(self, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                self.run(stop)
                return
            except Exception as exc:  # noqa: BLE001 - a bug in a source must not end the node silently
                self._warn("source_error", "source failed: %s: %s; starting it again", type(exc).__name__, exc)
                stop.wait(1.0)


# ---------------------------------------------------------------------------------------- PyAV
class AvSource(_Base):
    """RTP, V4L2 or a video file through PyAV (module doc)."""

    def __init__(
        self,
        spec: SourceSpec,
        buffer: FrameBuffer,
        clock,
        *,
        latency_s: float = 0.0,
        read_timeout_s: float = 5.0,
        reconnect_s: float = 1.0,
        max_lag_s: float = 0.5,
        decoder_threads: int = 1,
    ) -> None:
        super().__init__(spec, buffer, clock, latency_s=latency_s)
        self.read_timeout_s, self.reconnect_s, self.max_lag_s = read_timeout_s, reconnect_s, max_lag_s
        self.decoder_threads = decoder_threads
        self.options = {k: v for k, v in spec.options.items() if k not in ("codec", "pt", "loop")}
        self.loop = spec.options.get("loop", "0") not in ("0", "", "false")
        self._sdp: str | None = None
        self.frames = 0
        self.dropped = 0
        self.opened = 0
        self.receptions = 0  # opens that delivered frames (a stream that came back is the second)
        self._announced = False

    def check(self) -> None:
        """One-line start errors: a missing device, an unreadable file, a UDP port in use."""
        import av  # noqa: F401 - a missing wheel is an error at start, not in the thread

        kind, target = self.spec.kind, self.spec.target
        if kind == "v4l2":
            if not os.path.exists(target):
                raise ConfigError("source", f"no video device {target} (is the camera plugged in? ls /dev/video*)")
            if not os.access(target, os.R_OK):
                raise ConfigError("source", f"{target}: permission denied (add the user to the 'video' group)")
        elif kind == "file":
            if not os.path.isfile(target):
                raise ConfigError("source", f"no video file {target}")
        elif kind == "rtp":
            host, port = target.rsplit(":", 1)
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind((host, int(port)))
            except OSError as exc:
                raise FaultError(f"cannot receive RTP on udp {target}: {exc.strerror or exc}") from None
            finally:
                s.close()

    def _open(self):
        import av

        kind, target = self.spec.kind, self.spec.target
        timeout = (self.read_timeout_s, self.read_timeout_s)
        if kind == "rtp":
            if self._sdp is None:
                host, port = target.rsplit(":", 1)
                codec = {"h264": "H264", "h265": "H265", "hevc": "H265"}[self.spec.options["codec"]]
                pt = self.spec.options["pt"]
                fd, self._sdp = tempfile.mkstemp(prefix="corobot-camera-", suffix=".sdp")
                with os.fdopen(fd, "w") as f:
                    f.write(
                        f"v=0\r\no=- 0 0 IN IP4 {host}\r\ns=corobot camera\r\nc=IN IP4 {host}\r\nt=0 0\r\n"
                        f"m=video {port} RTP/AVP {pt}\r\na=rtpmap:{pt} {codec}/90000\r\n"
                    )
            opts = {
                "protocol_whitelist": "file,udp,rtp",
                "reorder_queue_size": "0",
                "fifo_size": "1000000",
                "overrun_nonfatal": "1",
                "buffer_size": str(4 << 20),
            }
            opts.update(self.options)
            return av.open(self._sdp, format="sdp", options=opts, timeout=timeout)
        if kind == "v4l2":
            return av.open(target, format="video4linux2", options=self.options, timeout=timeout)
        return av.open(target, options=self.options, timeout=timeout)

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                container = self._open()
            except Exception as exc:  # noqa: BLE001 - av.error.*: the stream is not there (yet)
                self._warn("open_failed", "cannot open (%s); trying again every %g s", _reason(exc), self.reconnect_s)
                stop.wait(self.reconnect_s)
                continue
            self.opened += 1
            self._announced = False  # "receiving" is said at the first frame, not at an open without data
            try:
                self._decode(container, stop)
            except Exception as exc:  # noqa: BLE001 - a dead stream (timeout), corrupt data, end of file
                self._warn("stream_lost", "stream ended (%s); reconnecting", _reason(exc))
            finally:
                try:
                    container.close()
                except Exception:  # noqa: BLE001
                    pass
            if self.spec.kind == "file" and not self.loop:
                log.info("camera %s: end of file (%d frames)", self.spec, self.frames)
                return
            stop.wait(self.reconnect_s if self.spec.kind != "file" else 0.0)

    def _decode(self, container, stop: threading.Event) -> None:
        stream = container.streams.video[0]
        cc = stream.codec_context
        cc.thread_count = self.decoder_threads
        pace = self.spec.kind == "file"
        t0_wall = None
        t0_pts = None
        tb = float(stream.time_base) if stream.time_base else 1 / 90000
        skipping = False
        scale = _scale(self.clock)
        stream_clock = StreamClock(window_s=10.0 * scale, max_jump_s=1.0 * scale)
        for packet in container.demux(stream):
            if stop.is_set():
                return
            if packet.dts is None and packet.size == 0:
                continue
            if packet.pts is not None and not pace:  # how far behind the stream reading is, from its own clock
                arrival = self.clock.now()
                lag = (arrival - stream_clock.stamp(packet.pts * tb * scale, arrival)) / scale  # wall seconds
                if lag > self.max_lag_s and not skipping:  # behind: drop (decode key frames only), never queue
                    skipping = True
                    cc.skip_frame = "NONKEY"
                    self._warn("behind", "reading %.2f s behind the stream: key frames only until caught up", lag)
                elif skipping and lag < self.max_lag_s / 4:
                    skipping = False
                    cc.skip_frame = "DEFAULT"
            if skipping and not packet.is_keyframe:
                self.dropped += 1
            try:
                frames = packet.decode()
            except Exception as exc:  # noqa: BLE001 - a lost RTP packet: the decoder resyncs at the next key frame
                self._warn("decode_error", "decode error (%s)", _reason(exc))
                continue
            for frame in frames:
                pts = frame.pts if frame.pts is not None else packet.pts
                if pace and pts is not None:  # a file plays at its own rate, like a camera
                    now_wall = time.monotonic()
                    if t0_pts is None or pts < t0_pts:
                        t0_pts, t0_wall = pts, now_wall
                    due = t0_wall + (pts - t0_pts) * tb
                    if due > now_wall and stop.wait(due - now_wall):
                        return
                arrival = self.clock.now()
                if pts is not None and not pace and stream_clock.offset_s is not None:
                    arrival = pts * tb * scale + stream_clock.offset_s  # its unjittered arrival, from its pts
                elif pts is not None and pace:
                    arrival = stream_clock.stamp(pts * tb * scale, arrival)
                self.frames += 1
                if not self._announced:
                    self._announced = True
                    self.receptions += 1
                    log.info(
                        "camera %s: receiving %dx%d %s (reception #%d)",
                        self.spec,
                        frame.width,
                        frame.height,
                        cc.name,
                        self.receptions,
                    )
                taken = arrival - self.latency_s * scale
                y = _luma(frame)
                meta = {
                    "source": self.spec.kind,
                    "time_from": "pts" if pts is not None else "arrival",
                    "latency_s": self.latency_s,
                }
                self.buffer.push(Frame(taken_s=taken, image=frame, sharpness=sharpness(y), meta=meta))

    def to_rgb(self, frame, w: int, h: int) -> np.ndarray:
        """FFmpeg's frame scaled (keeping its aspect, then centre-cropped) to w x h RGB."""
        fw, fh = frame.width, frame.height
        left, top, right, bottom = crop_resize_box(fw, fh, w, h)
        sx, sy = w / (right - left), h / (bottom - top)
        tw, th = max(w, round(fw * sx)), max(h, round(fh * sy))
        rgb = frame.reformat(width=tw, height=th, format="rgb24", interpolation="AREA").to_ndarray()
        x0, y0 = (tw - w) // 2, (th - h) // 2
        return rgb[y0 : y0 + h, x0 : x0 + w]

    def close(self) -> None:
        if self._sdp:
            try:
                os.unlink(self._sdp)
            except OSError:
                pass


def _luma(frame) -> np.ndarray:
    """The Y plane of a YUV frame as a (h, w) uint8 view (any other format: converted to grey)."""
    if frame.format.name in ("yuv420p", "yuvj420p", "yuv422p", "yuvj422p", "yuv444p", "nv12"):
        plane = frame.planes[0]
        a = np.frombuffer(plane, dtype=np.uint8).reshape(-1, plane.line_size)
        return a[: frame.height, : frame.width]
    return frame.to_ndarray(format="gray")


def _reason(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".strip()[:200]


def _scale(clock) -> float:
    return float(getattr(clock, "scale", 1.0))


# ------------------------------------------------------------------------------------ folder
class FolderSource(_Base):
    """New stills in a folder, oldest first (module doc)."""

    def __init__(
        self,
        spec: SourceSpec,
        buffer: FrameBuffer,
        clock,
        *,
        width_px: int,
        height_px: int,
        latency_s: float = 0.0,
        clock_offset_s: float = 0.0,
        poll_s: float = 0.25,
        time_from: tuple[str, ...] = TIME_SOURCES,
        backlog: bool = False,
        wall=time.time,
    ) -> None:
        super().__init__(spec, buffer, clock, latency_s=latency_s)
        self.path = Path(spec.target)
        self.width_px, self.height_px = width_px, height_px
        self.clock_offset_s, self.poll_s, self.time_from, self.backlog = clock_offset_s, poll_s, time_from, backlog
        self.wall = wall
        self._seen: set[str] = set()
        self._sizes: dict[str, tuple[int, float]] = {}
        self.read = 0

    def check(self) -> None:
        if not self.path.is_dir():
            raise ConfigError("source", f"no folder {self.path}")
        if not os.access(self.path, os.R_OK | os.X_OK):
            raise ConfigError("source", f"folder {self.path}: permission denied")
        existing = [e.name for e in os.scandir(self.path) if e.is_file()]
        if not self.backlog:
            self._seen.update(existing)
        images = [n for n in existing if n.lower().endswith(IMAGE_SUFFIXES)]
        if existing and not images:
            log.warning(
                "camera %s: the folder holds %d files and none is named like an image (%s): waiting for new ones",
                self.spec,
                len(existing),
                ", ".join(IMAGE_SUFFIXES),
            )
        elif existing and not self.backlog:
            log.info(
                "camera %s: %d files already there are skipped (from before the start; --backlog reads them)",
                self.spec,
                len(existing),
            )

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.poll()
            stop.wait(self.poll_s)

    def poll(self) -> int:
        """Read the files that have settled since the last poll, oldest first; returns how many were read."""
        try:
            entries = [e for e in os.scandir(self.path) if e.name not in self._seen and not e.name.startswith(".")]
        except OSError as exc:
            self._warn("folder_error", "cannot list the folder (%s)", exc)
            return 0
        settled = []
        for e in entries:
            try:
                st = e.stat()
            except OSError:
                continue
            if not e.is_file():
                self._seen.add(e.name)
                continue
            sig = (st.st_size, st.st_mtime)
            if self._sizes.get(e.name) == sig and st.st_size > 0:  # unchanged since the last poll: written
                settled.append((st.st_mtime, e.name, e.path))
            else:
                self._sizes[e.name] = sig
        stills = []
        for _mtime, name, path in settled:
            self._seen.add(name)
            self._sizes.pop(name, None)
            still = self._load(name, path, _mtime)
            if still is not None:
                stills.append(still)
        for still in sorted(stills, key=lambda f: f.taken_s):  # oldest first
            self.buffer.push(still)
        self.read += len(stills)
        return len(stills)

    def _load(self, name: str, path: str, mtime_s: float) -> Frame | None:
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(path) as img:
                img.load()
                exif = img.getexif()
                ifd = exif.get_ifd(0x8769) if exif else {}
                xmp = img.info.get("xmp") or img.info.get("XML:com.adobe.xmp")
                if isinstance(xmp, str):
                    xmp = xmp.encode("utf-8", "replace")
                small = _resize(img, self.width_px, self.height_px)
                grey = np.asarray(img.convert("L").resize((max(24, img.width // 4), max(24, img.height // 4))))
        except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
            self._warn("not_image", "%s is not an image Pillow can read (%s): dropped", name, _reason(exc))
            return None
        except Exception as exc:  # noqa: BLE001 - whatever a hostile file does to a decoder costs only that file
            self._warn("not_image", "%s could not be read (%s): dropped", name, _reason(exc))
            return None
        when = still_time(
            exif=dict(exif) if exif else None,
            exif_ifd=dict(ifd) if ifd else None,
            xmp=xmp,
            name=name,
            mtime_s=mtime_s,
            allowed=self.time_from,
        )
        for p in when.problems:
            self._warn("bad_time", "%s: %s", name, p)
        if when.posix_s is None:
            self._warn("no_time", "%s has no time (tried %s): dropped", name, ", ".join(self.time_from))
            return None
        true_posix = when.posix_s - self.clock_offset_s
        age_wall = self.wall() - true_posix + self.latency_s
        taken = self.clock.now() - age_wall * _scale(self.clock)
        meta = {"source": "folder", "file": name[:80], "time_from": when.source}
        meta.update(exposure_meta(dict(ifd) if ifd else None))
        return Frame(taken_s=taken, image=small, sharpness=sharpness(grey, step=1), meta=meta)

    def to_rgb(self, image: np.ndarray, w: int, h: int) -> np.ndarray:
        return image  # already scaled on reading


def make_source(
    spec: SourceSpec,
    buffer: FrameBuffer,
    clock,
    *,
    width_px: int,
    height_px: int,
    latency_s: float,
    clock_offset_s: float,
    read_timeout_s: float,
    reconnect_s: float,
    poll_s: float,
    time_from: tuple[str, ...],
    backlog: bool,
):
    if spec.kind == "folder":
        return FolderSource(
            spec,
            buffer,
            clock,
            width_px=width_px,
            height_px=height_px,
            latency_s=latency_s,
            clock_offset_s=clock_offset_s,
            poll_s=poll_s,
            time_from=time_from,
            backlog=backlog,
        )
    if spec.kind in ("rtp", "v4l2", "file"):
        return AvSource(
            spec, buffer, clock, latency_s=latency_s, read_timeout_s=read_timeout_s, reconnect_s=reconnect_s
        )
    raise ConfigError(
        "source",
        f"{spec} is not a source `corobot camera` runs (the simulator's camera is served by `corobot sim` itself)",
    )
