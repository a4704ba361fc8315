"""``corobot sim``: argparse for the simulated MAVLink autopilot (the only place flags are parsed).

Wire into the top-level CLI with::

    p = subparsers.add_parser("sim", help="simulated MAVLink 2 autopilot")
    sim.autopilot.cli.add_arguments(p)
    p.set_defaults(func=sim.autopilot.cli.run)
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys

from shared.config import build_config
from shared.errors import ConfigError, CorobotError
from sim.autopilot.params import PARAM_SPECS
from sim.autopilot.server import SimServerConfig, main
from sim.kinematics import GeoOrigin


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mavlink", action="append", metavar="ENDPOINT",
                        help="MAVLink endpoint, repeatable. Default udpout:127.0.0.1:14550 (where QGroundControl, "
                             "MAVSDK udpin://0.0.0.0:14550 and `mavproxy.py --master udpin:127.0.0.1:14550` "
                             "listen). tcpin:127.0.0.1:5760 listens like ArduPilot SITL for `mavproxy.py "
                             "--master tcp:127.0.0.1:5760`; udpin:HOST:PORT waits for a GCS to send first.")
    parser.add_argument("--time-scale", type=float, default=1.0, metavar="K",
                        help="simulated seconds per wall second (give every process the same K)")
    parser.add_argument("--signing-key", metavar="HEX|PASSPHRASE",
                        help="MAVLink 2 signing: 64 hex digits, or a passphrase (SHA-256, as MAVProxy's "
                             "`signing setup`); unsigned or wrongly signed packets are then refused")
    parser.add_argument("--system-id", type=int, default=1, help="MAVLink system id (default 1)")
    parser.add_argument("--origin", metavar="LAT,LON[,ALT]",
                        help="geodetic position of local NED (0,0,0), degrees and metres AMSL")
    parser.add_argument("--start", metavar="NORTH,EAST[,DEPTH]", help="start position in local NED metres")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="initial parameter value, repeatable: " + ", ".join(s.name for s in PARAM_SPECS))
    parser.add_argument("--config", metavar="TOML", help="TOML file with SimServerConfig fields")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def _floats(text: str, field: str, n_min: int, n_max: int) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(field, f"expected comma-separated numbers, got {text!r}") from None
    if not n_min <= len(values) <= n_max:
        raise ConfigError(field, f"expected {n_min} to {n_max} numbers, got {len(values)}")
    return values


def config_from_args(args: argparse.Namespace) -> SimServerConfig:
    overrides: dict = {"time_scale": args.time_scale, "signing_key": args.signing_key}
    if args.mavlink:
        overrides["endpoints"] = list(args.mavlink)
    overrides["autopilot.system_id"] = args.system_id
    if args.origin:
        lat, lon, *alt = _floats(args.origin, "--origin", 2, 3)
        GeoOrigin(lat_deg=lat, lon_deg=lon, alt_m=alt[0] if alt else 0.0).validate()
        overrides.update({"autopilot.origin.lat_deg": lat, "autopilot.origin.lon_deg": lon,
                          "autopilot.origin.alt_m": alt[0] if alt else 0.0})
    if args.start:
        north, east, *depth = _floats(args.start, "--start", 2, 3)
        overrides.update({"autopilot.start_north_m": north, "autopilot.start_east_m": east,
                          "autopilot.start_depth_m": depth[0] if depth else 0.0})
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
    logging.basicConfig(level=getattr(logging, args.log_level),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        config = config_from_args(args)
        config.validate()
        return main(config)
    except ConfigError as exc:
        print(f"corobot sim: bad setting {exc}", file=sys.stderr)
        return 2
    except CorobotError as exc:
        print(f"corobot sim: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # python -m sim.autopilot.cli
    _parser = argparse.ArgumentParser(prog="corobot sim", description="simulated MAVLink 2 autopilot (ArduSub-like)")
    add_arguments(_parser)
    sys.exit(run(_parser.parse_args()))
