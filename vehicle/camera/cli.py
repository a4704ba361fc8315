"""``corobot camera SOURCE``: a real camera answering the executive's image query on the vehicle network.

Sources: ``v4l2:/dev/videoN`` (a USB/CSI camera), ``rtp:udp://0.0.0.0:5600`` (an H.264 RTP
stream, the BlueROV2's default; ``?codec=h265`` for H.265, ``&pt=96`` its payload type),
``folder:PATH`` (a stills camera writing JPEG/PNG/TIFF files), ``file:PATH`` (a video file,
played at its own rate: the decoding path without a device). ``sim``: the simulator's camera
is served by ``corobot sim`` itself; nothing to start.

Theory of operation: the source thread fills a frame buffer (vehicle/camera/sources.py); each
query on ``corobot/<mission>/onboard/camera/image`` is answered from it with the chosen frame
and its age (vehicle/camera/server.py), and the vehicle places the image where it was taken
from its pose history (vehicle/camera/pose.py). Stop with Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time

from corobot.shared import topics
from corobot.shared.clock import ScaledClock
from corobot.shared.errors import ConfigError
from corobot.shared.lifecycle import Stopped, stop_on_signals
from corobot.shared.logs import add_log_level_argument, setup_logging
from corobot.shared.zenoh_config import add_connect_timeout_argument, add_zenoh_arguments, check_connect_timeout
from corobot.vehicle.camera.frames import FrameBuffer, parse_choice
from corobot.vehicle.camera.server import MAX_SIDE_PX, CameraServer, ServerSettings
from corobot.vehicle.camera.sources import make_source, parse_source
from corobot.vehicle.camera.stamps import TIME_SOURCES

log = logging.getLogger("corobot.vehicle.camera")

EPILOG = """examples:
  corobot camera rtp:udp://0.0.0.0:5600 --latency-s 0.2 --mission dive7 --connect tcp/127.0.0.1:7447
  corobot camera v4l2:/dev/video0?video_size=1280x720 --choice sharpest:10 --connect tcp/127.0.0.1:7447
  corobot camera folder:/data/stills --clock-offset-s 7200 --offset-m 0.3,0 --connect tcp/127.0.0.1:7447
"""


def _number(text: str, *, lo: float = -math.inf, hi: float = math.inf, what: str = "a number") -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise argparse.ArgumentTypeError(f"must be {what} in [{lo:g}, {hi:g}], got {text!r}")
    return v


def _nonneg(text: str) -> float:
    return _number(text, lo=0.0, what="a number of seconds >= 0")


def _positive(text: str) -> float:
    v = _number(text, lo=0.0, what="a number of seconds > 0")
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def _size(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    if not (sep and w.isdigit() and h.isdigit() and 8 <= int(w) <= MAX_SIDE_PX and 8 <= int(h) <= MAX_SIDE_PX):
        raise argparse.ArgumentTypeError(f"expected WxH with each side 8..{MAX_SIDE_PX}, got {text!r}")
    return int(w), int(h)


def _offset(text: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected FORWARD,RIGHT in metres, got {text!r}")
    return tuple(_number(p, lo=-100, hi=100, what="metres") for p in parts)  # type: ignore[return-value]


def _choice(text: str):
    try:
        return parse_choice(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _time_from(text: str) -> tuple[str, ...]:
    ways = tuple(w.strip() for w in text.split(",") if w.strip())
    bad = [w for w in ways if w not in TIME_SOURCES]
    if not ways or bad:
        raise argparse.ArgumentTypeError(f"expected a comma list of {', '.join(TIME_SOURCES)}, got {text!r}")
    return ways


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EPILOG
    base = parser.formatter_class  # typed as any callable making a formatter; argparse's are classes
    assert isinstance(base, type), "the parser's formatter_class is a HelpFormatter class"
    formatter = type("F", (base, argparse.RawDescriptionHelpFormatter), {})
    assert issubclass(formatter, argparse.HelpFormatter)
    parser.formatter_class = formatter
    parser.add_argument(
        "source",
        help="v4l2:/dev/videoN, rtp:udp://HOST:PORT[?codec=h265&pt=96], folder:PATH, "
        "file:PATH[?loop=1] (text after ? for v4l2/file: FFmpeg input options), "
        "or sim",
    )
    parser.add_argument("--mission", default="demo", help="mission id (the query's key)")
    parser.add_argument(
        "--size",
        type=_size,
        default="64x64",
        metavar="WxH",
        help="image size sent to the executive (centre-cropped to this aspect, then scaled)",
    )
    parser.add_argument(
        "--choice",
        type=_choice,
        default="latest",
        metavar="CHOICE",
        help="which frame answers a query: latest, or sharpest:N (the sharpest of the newest N)",
    )
    parser.add_argument(
        "--latency-s",
        type=_nonneg,
        default=0.0,
        metavar="S",
        help="seconds from exposure to arrival at this node (encoder, network, decoder; "
        "measure by filming a clock): subtracted from each frame's time",
    )
    parser.add_argument(
        "--clock-offset-s",
        type=lambda t: _number(t, lo=-1e6, hi=1e6, what="seconds"),
        default=0.0,
        metavar="S",
        help="folder: the stills camera's clock minus true time (a camera on UTC+2 "
        "writing local times without a zone: 7200)",
    )
    parser.add_argument(
        "--offset-m",
        type=_offset,
        default="0,0",
        metavar="FORWARD,RIGHT",
        help="where the camera sits from the autopilot's reference point, metres ahead and to starboard",
    )
    parser.add_argument(
        "--max-age-s",
        type=_positive,
        default=5.0,
        metavar="S",
        help="refuse a query when the newest frame is older than this (a dead stream, an idle stills camera)",
    )
    parser.add_argument(
        "--keep", type=int, default=30, metavar="N", help="frames kept (sharpest:N looks at most this far back)"
    )
    parser.add_argument(
        "--time-from",
        type=_time_from,
        default=",".join(TIME_SOURCES),
        metavar="LIST",
        help="folder: where a still's time may come from, tried in this order "
        "(exif,xmp,name,mtime; leave out mtime to refuse stills without a time)",
    )
    parser.add_argument(
        "--poll-s", type=_positive, default=0.25, metavar="S", help="folder: how often to look for new files"
    )
    parser.add_argument("--backlog", action="store_true", help="folder: also read the files already there at the start")
    parser.add_argument(
        "--read-timeout-s",
        type=_positive,
        default=3.0,
        metavar="S",
        help="rtp/v4l2/file: a read blocked this long means a dead stream: reopen it",
    )
    parser.add_argument(
        "--reconnect-s",
        type=_positive,
        default=1.0,
        metavar="S",
        help="rtp/v4l2: wait between attempts to (re)open the source",
    )
    parser.add_argument(
        "--time-scale",
        type=_positive,
        default=1.0,
        metavar="K",
        help="mission time runs K times wall time (give every process the same K)",
    )
    parser.add_argument(
        "--data",
        metavar="DIR",
        default=None,
        help="keep the camera's counters here (counters.json, docs/processes.md: served, "
        "refused per reason, dropped; saved every 10 s and at exit, added up across restarts)",
    )
    add_zenoh_arguments(parser, side="vehicle")
    add_connect_timeout_argument(parser)
    add_log_level_argument(parser)


def camera_counters(server, source) -> tuple[dict, dict, dict]:
    """What the camera's counters file holds: (counters, refused, dropped), docs/processes.md."""
    counters = {"served": server.served, "failed": server.failed, "source": dict(source.counts)}
    if hasattr(source, "frames"):
        counters["frames"] = source.frames
    return counters, {"queries": dict(server.refused)}, {"frames": getattr(source, "dropped", 0)}


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    spec = parse_source(args.source)
    if spec.kind == "sim":
        print(
            "corobot camera: the simulator's camera is served by `corobot sim` on the same key; "
            "nothing to start (see docs/field.md, The camera)",
            file=sys.stderr,
        )
        return 0
    try:
        key = topics.onboard_camera_image(args.mission)
    except ValueError as exc:
        raise ConfigError("--mission", str(exc)) from None
    if not 1 <= args.keep <= 1000:
        raise ConfigError("--keep", f"must be in 1..1000, got {args.keep}")
    if args.choice.n > args.keep:
        raise ConfigError("--choice", f"sharpest:{args.choice.n} needs --keep {args.choice.n} or more")
    if not args.listen and not args.connect:
        raise ConfigError("--connect", "give --connect ENDPOINT (the vehicle's hub) or --listen ENDPOINT")
    connect_timeout_s = check_connect_timeout(args.connect_timeout_s or 30.0, "--connect-timeout-s")
    width, height = args.size
    clock = ScaledClock(args.time_scale)
    buffer = FrameBuffer(keep=args.keep, max_age_s=args.max_age_s)
    source = make_source(
        spec,
        buffer,
        clock,
        width_px=width,
        height_px=height,
        latency_s=args.latency_s,
        clock_offset_s=args.clock_offset_s,
        read_timeout_s=args.read_timeout_s,
        reconnect_s=args.reconnect_s,
        poll_s=args.poll_s,
        time_from=args.time_from,
        backlog=args.backlog,
    )
    source.check()  # one-line errors: no device, no folder, port in use
    settings = ServerSettings(
        mission_id=args.mission,
        width_px=width,
        height_px=height,
        choice=args.choice,
        offset_forward_m=args.offset_m[0],
        offset_right_m=args.offset_m[1],
    )
    server = CameraServer(settings, buffer, source.to_rgb, key=key)
    counters_file = None
    if args.data:
        from corobot.shared.cli_support import ensure_dir
        from corobot.shared.counters_file import CountersFile

        counters_file = CountersFile(ensure_dir(args.data, "--data"), "camera", args.mission, clock=clock.now)
    from corobot.shared.zenoh_config import open_session

    with stop_on_signals() as stop:
        try:
            session = open_session(
                args.listen, args.connect, stop=stop, connect_timeout_s=connect_timeout_s, network="vehicle"
            )
        except Stopped:
            return 0
        queryable = None
        try:
            source.start(stop)
            queryable = session.declare_queryable(key, lambda q: server.handle_query(q, clock.now()))
            log.info(
                "camera on %s: %s, %dx%d px, choice %s, latency %g s, clock offset %g s, offset %s m",
                key,
                spec,
                width,
                height,
                args.choice,
                args.latency_s,
                args.clock_offset_s,
                args.offset_m,
            )
            next_report = time.monotonic() + 60.0
            while not stop.wait(0.2):
                if counters_file is not None:
                    counters_file.maybe_save(lambda: camera_counters(server, source))
                if time.monotonic() >= next_report:
                    next_report += 60.0
                    log.info(
                        "camera: %d served, refused %s, source %s",
                        server.served,
                        dict(server.refused),
                        dict(source.counts),
                    )
        finally:
            stop.set()
            if queryable is not None:
                try:
                    queryable.undeclare()
                except Exception:  # noqa: BLE001 - the session may be gone
                    pass
            source.join(2.0)
            if hasattr(source, "close"):
                source.close()
            try:
                session.close()
            except Exception:  # noqa: BLE001
                pass
            decoded = f"{source.frames} frames, {source.dropped} dropped; " if hasattr(source, "dropped") else ""
            if counters_file is not None:
                counters_file.save(*camera_counters(server, source))
            log.info(
                "camera: %d images served, refused %s, failed %d; source %s%s",
                server.served,
                dict(server.refused),
                server.failed,
                decoded,
                dict(source.counts),
            )
    return 0


if __name__ == "__main__":
    from corobot.cli import main as _corobot_main

    sys.exit(_corobot_main(["camera", *sys.argv[1:]]))
