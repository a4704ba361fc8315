"""Run a simulated vehicle as a MAVLink 2 autopilot (an ArduPilot sub, rover or copter)
that ground stations (QGroundControl, MAVProxy, MAVSDK) and corobot's vehicle can fly,
optionally with the world's camera on Zenoh.

It claims to be an ArduPilot vehicle (ArduSub by default, ``--frame rover`` or
``--frame copter`` for clients that cannot drive a submarine) and, with
``--world``, also serves the world's camera over Zenoh on
``corobot/<mission>/onboard/camera/image`` (a queryable: each ``get`` answers
with the image at the vehicle's current cell) and can write the world file the
vehicle and topside processes read (``--save-world``).

The camera looks like the sea floor by default (``--camera underwater``:
photographic textures, Jerlov coastal 1C water, lamps on the vehicle, 3 m
altitude, noise, JPEG; docs/camera.md). ``--camera``, ``--water`` and
``--altitude-m`` override what a loaded world file says; without them a
``.npz`` world keeps its own camera. The effective camera is written into the
world file (``--save-world``, or a private temporary copy) before the
simulator starts, so the file records what the camera drew.

For developers: this module is argparse for ``corobot sim`` (the only place
its flags are parsed); the process is :func:`sim.autopilot.server.main`. The
top-level CLI (corobot/cli.py) shows the first paragraph above and
:data:`EXAMPLES` in ``--help``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import shutil
import sys
import tempfile
from pathlib import Path

from corobot.shared.cli_support import (
    add_mission_argument,
    add_signing_key_arguments,
    add_time_scale_argument,
    signing_key_from_args,
)
from corobot.shared.config import build_config
from corobot.shared.errors import ConfigError, CorobotError
from corobot.shared.logs import add_log_level_argument, setup_logging
from corobot.shared.zenoh_config import add_connect_timeout_argument, add_zenoh_arguments
from corobot.sim.autopilot.kinematics import GeoOrigin
from corobot.sim.autopilot.modes import FRAMES
from corobot.sim.autopilot.params import PARAM_SPECS
from corobot.sim.autopilot.server import SimServerConfig, main
from corobot.sim.world.camera_config import PRESETS, add_camera_arguments, camera_config

log = logging.getLogger(__name__)

EXAMPLES = """\
examples:
  # ArduSub, sending to QGroundControl / MAVProxy listening on UDP 14550
  corobot sim
  # an ArduCopter instead, so MAVSDK's Mission.start_mission() can fly it
  corobot sim --frame copter --mavlink udpout:127.0.0.1:14540
  # listen like ArduPilot SITL, for mavproxy.py --master tcp:127.0.0.1:5760
  corobot sim --mavlink tcpin:127.0.0.1:5760
  # signed; in MAVProxy type: signing key CorobotSigning1 (one word)
  echo CorobotSigning1 > sign.key && chmod 600 sign.key && corobot sim --signing-key-file sign.key
  # with the world's camera on Zenoh, writing the world file for the others
  corobot sim --world voronoi:1 --save-world missions/demo/world.npz \\
      --listen tcp/127.0.0.1:7447

Modes, messages, commands and parameters: docs/mavlink.md.
"""


def with_camera(config: SimServerConfig, args: argparse.Namespace) -> tuple[SimServerConfig, Path | None]:
    """Resolve the world, put the effective camera into a world file, point ``config`` at it.

    Returns the new config and a temporary folder to delete afterwards (None if
    ``--save-world`` was the file, or nothing had to change).
    """
    flags = {"camera": args.camera, "water": args.water, "altitude_m": args.altitude_m}
    if config.world is None:
        given = [f"--{k.replace('_', '-')}" for k, v in flags.items() if v is not None]
        if given:
            raise ConfigError(given[0], "sets the camera, which needs --world")
        return config, None
    from corobot.sim.world.world_file import resolve_world, save_world

    is_file = config.world.strip().lower().endswith(".npz") and not config.world.strip().lower().startswith("file:")
    if is_file and all(v is None for v in flags.values()):
        return config, None  # the world file's own camera
    wf = resolve_world(config.world, cell_size_m=config.cell_size_m, camera_seed=config.camera_seed)
    camera = camera_config(wf.camera if is_file else PRESETS["underwater"], **flags)
    tmp = None
    if config.save_world:
        target = Path(config.save_world)
    else:
        tmp = Path(tempfile.mkdtemp(prefix="corobot-sim-"))
        target = tmp / "world.npz"
    try:
        save_world(
            target,
            wf.world,
            cell_size_m=wf.cell_size_m,
            camera_seed=wf.camera_seed,
            name=wf.name,
            camera=camera,
            photo=wf.photo,
            photo_view_cells=wf.photo_view_cells,
        )
    except OSError as exc:
        raise CorobotError(f"cannot write the world file {target}: {exc}") from None
    if config.save_world:
        log.info("world %r written to %s", wf.name, target)
    return dataclasses.replace(config, world=str(target), save_world=None, cell_size_m=None, camera_seed=None), tmp


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EXAMPLES
    # Keep the examples' line breaks; the flags keep the caller's formatter (defaults shown).
    base = parser.formatter_class  # typed as any callable making a formatter; argparse's are classes
    assert isinstance(base, type), "the parser's formatter_class is a HelpFormatter class"
    formatter = type("SimHelpFormatter", (argparse.RawDescriptionHelpFormatter, base), {})
    assert issubclass(formatter, argparse.HelpFormatter)
    parser.formatter_class = formatter
    parser.add_argument(
        "--frame",
        choices=FRAMES,
        help="which ArduPilot vehicle to claim: sub (ArduSub, MAV_TYPE_SUBMARINE), rover "
        "(ArduRover) or copter (ArduCopter), with that vehicle's mode numbers; the motion is "
        "the same. MAVSDK flies missions only with rover or copter (default sub)",
    )
    parser.add_argument(
        "--baud",
        type=int,
        default=None,
        metavar="BPS",
        help="serial speed for a --mavlink serial device, e.g. /dev/ttyUSB0 (default 115200; a SiK "
        "telemetry radio: 57600); ignored for UDP and TCP",
    )
    parser.add_argument(
        "--mavlink",
        action="append",
        metavar="ENDPOINT",
        help="MAVLink endpoint, repeatable. Default udpout:127.0.0.1:14550 (where QGroundControl, "
        "MAVSDK udpin://0.0.0.0:14550 and `mavproxy.py --master udpin:127.0.0.1:14550` "
        "listen). tcpin:127.0.0.1:5760 listens like ArduPilot SITL for `mavproxy.py "
        "--master tcp:127.0.0.1:5760`; udpin:HOST:PORT waits for a GCS to send first.",
    )
    add_time_scale_argument(
        parser, default=1.0, what="simulated seconds per wall second; give every process the same K"
    )
    add_signing_key_arguments(parser)
    parser.add_argument("--system-id", type=int, default=1, help="MAVLink system id (default 1)")
    parser.add_argument(
        "--origin", metavar="LAT,LON[,ALT]", help="geodetic position of local NED (0,0,0), degrees and metres AMSL"
    )
    parser.add_argument("--start", metavar="NORTH,EAST[,DEPTH]", help="start position in local NED metres")
    parser.add_argument(
        "--state",
        metavar="FILE",
        help="keep the vehicle's state (position, depth, heading, armed, mode) in FILE, saved every "
        "2 wall seconds and at shutdown; when FILE exists the simulator resumes there "
        '("resumed at cell (ix, iy)"), beating --start and the map\'s centre',
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="initial parameter value, repeatable: " + ", ".join(s.name for s in PARAM_SPECS),
    )
    world = parser.add_argument_group("world and camera (without --world: MAVLink only, no camera, no Zenoh)")
    world.add_argument(
        "--world",
        metavar="SPEC|FILE.npz",
        help="the world to simulate: voronoi:SEED[,size=N|NXxNY][,topics=D][,regions=R], "
        "image:SEED[,size=..][,topics=D], file:PATH[:SEED][,size=..], "
        "photo:MOSAIC[:SEED],mask=MASK|kmeans:K[,interesting=C1+C2][,size=N] (a world from a "
        "photograph, docs/map-formats.md), or a saved world "
        "file ending in .npz. The vehicle starts at the map's centre cell unless --start",
    )
    world.add_argument(
        "--save-world",
        metavar="PATH",
        help="write the world file here before starting (e.g. missions/demo/world.npz), for the other processes",
    )
    world.add_argument(
        "--cell-size-m",
        type=float,
        metavar="M",
        help="metres per map cell (default 1.0; a loaded world file keeps its own)",
    )
    add_mission_argument(world, default="demo", what="mission id scoping the camera key")
    world.add_argument(
        "--camera-px",
        type=int,
        default=128,
        metavar="PX",
        help="camera image side in pixels (4..256, default 128: what the console and the record show; "
        "the vehicle's perception scales it to its own size)",
    )
    world.add_argument(
        "--camera-folder",
        metavar="DIR",
        help="be a stills camera: write a PNG with EXIF times into DIR every --camera-every-s "
        "instead of answering the image query (serve them with `corobot camera folder:DIR`)",
    )
    world.add_argument(
        "--camera-every-s",
        type=float,
        default=1.0,
        metavar="S",
        help="mission seconds between stills with --camera-folder",
    )
    world.add_argument(
        "--camera-seed",
        type=int,
        metavar="N",
        help="seed of the camera textures (default 0; a loaded world file keeps its own)",
    )
    add_camera_arguments(world)
    add_zenoh_arguments(world)
    add_connect_timeout_argument(world)
    parser.add_argument("--config", metavar="TOML", help="TOML file with SimServerConfig fields")
    add_log_level_argument(parser)


def _floats(text: str, field: str, n_min: int, n_max: int) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(field, f"expected comma-separated numbers, got {text!r}") from None
    if not n_min <= len(values) <= n_max:
        raise ConfigError(field, f"expected {n_min} to {n_max} numbers, got {len(values)}")
    return values


def config_from_args(args: argparse.Namespace) -> SimServerConfig:
    overrides: dict = {
        "time_scale": args.time_scale,
        "signing_key": signing_key_from_args(args),
        "world": args.world,
        "save_world": args.save_world,
        "cell_size_m": args.cell_size_m,
        "camera_seed": args.camera_seed,
        "state_file": getattr(args, "state", None),
    }
    # Flags with defaults override TOML only when given on the command line (None leaves the TOML value).
    if args.mission != "demo":
        overrides["mission_id"] = args.mission
    if args.camera_px != 128:
        overrides["camera_px"] = args.camera_px
    if args.camera_folder:
        overrides["camera_folder"] = args.camera_folder
    if args.camera_every_s != 1.0:
        overrides["camera_every_s"] = args.camera_every_s
    if args.listen:
        overrides["zenoh_listen"] = list(args.listen)
    if args.connect:
        overrides["zenoh_connect"] = list(args.connect)
    if args.connect_timeout_s is not None:
        overrides["zenoh_connect_timeout_s"] = args.connect_timeout_s
    if args.mavlink:
        overrides["endpoints"] = list(args.mavlink)
    if args.baud is not None:
        overrides["baud"] = args.baud
    overrides["autopilot.system_id"] = args.system_id
    if args.frame is not None:
        overrides["autopilot.frame"] = args.frame
    if args.origin:
        lat, lon, *alt = _floats(args.origin, "--origin", 2, 3)
        GeoOrigin(lat_deg=lat, lon_deg=lon, alt_m=alt[0] if alt else 0.0).validate()
        overrides.update(
            {
                "autopilot.origin.lat_deg": lat,
                "autopilot.origin.lon_deg": lon,
                "autopilot.origin.alt_m": alt[0] if alt else 0.0,
            }
        )
    if args.start:
        north, east, *depth = _floats(args.start, "--start", 2, 3)
        overrides.update(
            {
                "autopilot.start_north_m": north,
                "autopilot.start_east_m": east,
                "autopilot.start_depth_m": depth[0] if depth else 0.0,
                "start_at_map_centre": False,
            }
        )
    params = []
    known = {s.name for s in PARAM_SPECS}
    for item in args.param:
        name, sep, value = item.partition("=")
        if not sep or name not in known:
            raise ConfigError("--param", f"{item!r}: expected NAME=VALUE with NAME one of {', '.join(sorted(known))}")
        params.append((name, _floats(value, f"--param {name}", 1, 1)[0]))
    config = build_config(SimServerConfig, args.config, overrides)
    if params:
        # Set here rather than through build_config, whose fixed-length tuple coercion
        # (shared/config.py) mixes up annotation and value for tuple[str, float].
        config = dataclasses.replace(config, params=tuple(config.params) + tuple(params))
    return config


def run(args: argparse.Namespace) -> int:
    """Errors (ConfigError: 2, FaultError such as a port in use: 1) go up to corobot/cli.py: one line."""
    setup_logging(args.log_level)
    tmp = None
    try:
        config = config_from_args(args)
        config.validate()
        config, tmp = with_camera(config, args)
        return main(config)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":  # python -m sim.autopilot.cli
    from corobot.cli import main as _corobot_main

    sys.exit(_corobot_main(["sim", *sys.argv[1:]]))
