"""``corobot link``: carry each side's messages across a slow link, as the mission's real modem would.

The command's help opens with :data:`DESCRIPTION` (the two modes, one example each); argparse lives
here and in corobot/cli.py only. Flags override the ``--config`` TOML file, which overrides the preset.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Any

from corobot.link.channel import ChannelConfig
from corobot.link.presets import PRESETS
from corobot.link.relay_config import DEFAULT_PRESET, load_config, parse_blackout
from corobot.shared.cli_support import add_mission_argument, add_time_scale_argument
from corobot.shared.errors import ConfigError
from corobot.shared.logs import add_log_level_argument, setup_logging
from corobot.shared.zenoh_config import add_connect_timeout_argument, add_zenoh_arguments

DESCRIPTION = """\
Carry each side's messages across a slow link, as the mission's real modem would.

Two modes. The relay (rehearsals, one host) joins the vehicle and topside Zenoh networks and
shapes what crosses like a modem preset (bit rate, frames, delay, loss, blackouts):

  corobot link --preset whoi-fsk0 --vehicle-connect tcp/127.0.0.1:7447 --topside-connect tcp/127.0.0.1:7448

The split link (the field: one process per side) runs next to a real modem on a serial port
and joins only its own side's network; only the modem's frames cross the water:

  corobot link --side vehicle --modem serial:/dev/ttyUSB0 --baud 19200 --driver micromodem \\
      --preset whoi-fsk0 --connect tcp/127.0.0.1:7447

Both take corobot/<mission>/<side>/out/* on a side's network and publish what the other side sent on
*/in/<kind>, with the same queues, fragments and acks; counters go to corobot/<mission>/link/stats
(JSON). Flags override the --config TOML file, which overrides the preset. Channel flags apply to both
directions; --up-X (vehicle -> topside) and --down-X (topside -> vehicle) to one. In split mode the
preset and channel flags set frame sizes, pacing and retry timeouts; the water itself is real.
Rehearse a split link without hardware with corobot modem-water."""

# ChannelConfig field -> (flag stem, argparse type, help). Shortcuts where the brief's names are shorter.
_CHANNEL_FLAGS: dict[str, tuple[str, Any, str]] = {
    "bitrate_bps": ("bitrate-bps", float, "payload bit rate, bits/s"),
    "frame_bytes": ("frame-bytes", int, "largest frame, bytes"),
    "frames_per_transmission": ("frames-per-transmission", int, "frames per modem packet"),
    "overhead_s_per_transmission": (
        "overhead-s",
        float,
        "fixed time per packet (acquisition, preamble, turnaround), s",
    ),
    "latency_s": ("latency-s", float, "fixed one-way delay, s (replaces --range-m)"),
    "range_m": ("range-m", float, "acoustic range, m: one-way delay = range / sound speed (replaces --latency-s)"),
    "sound_speed_m_per_s": ("sound-speed-m-per-s", float, "speed of sound, m/s"),
    "loss_probability": ("loss", float, "probability each frame is lost, 0..1"),
    "seed": ("channel-seed", int, "loss seed of this direction (used only without --seed)"),
}


def _blackout(text: str) -> tuple[float, float]:
    """argparse type: START:END, finite mission seconds with 0 <= START < END (write --blackout=-1:5 to see why)."""
    try:
        return parse_blackout(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(exc.problem) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION  # user-facing text first, laid out as written (examples on one line)
    base: Any = parser.formatter_class
    combined: Any = type("LinkHelpFormatter", (argparse.RawDescriptionHelpFormatter, base), {})
    parser.formatter_class = combined
    from corobot.link.modems import DRIVERS
    from corobot.link.split_config import BAUDS, DEFAULT_BAUD

    split = parser.add_argument_group("split link (the field: one process per side, next to its modem)")
    split.add_argument(
        "--side",
        choices=("vehicle", "topside"),
        default=None,
        help="run one side of a split link on this host (without it: the relay)",
    )
    split.add_argument(
        "--modem",
        metavar="PORT",
        default=None,
        help="the modem's serial port: serial:/dev/ttyUSB0 (a device or pty path) or a pyserial "
        "URL such as socket://host:port",
    )
    split.add_argument(
        "--baud",
        type=int,
        default=None,
        metavar="N",
        help=f"serial baud rate ({', '.join(map(str, BAUDS))}; default {DEFAULT_BAUD})",
    )
    split.add_argument(
        "--driver",
        choices=sorted(DRIVERS),
        default=None,
        help="modem protocol: micromodem (WHOI Micro-Modem NMEA), iridium (9602/9603 AT "
        "commands), transparent (a modem that carries raw bytes; frames in COBS). "
        "Default transparent",
    )
    split.add_argument(
        "--transcript",
        metavar="FILE",
        default=None,
        help="keep a modem transcript here: every byte written to and read from the modem, with "
        "mission time and UTC, one JSON line each (link/transcript.py; print it with "
        "`corobot modem-transcript FILE`). Default: DATA/modem-transcript.jsonl with --data; "
        "none: keep none",
    )
    split.add_argument(
        "--transcript-max-mb",
        type=float,
        default=8.0,
        metavar="MB",
        help="the transcript's size bound: past it the file becomes FILE.1 and a new one starts",
    )
    split.add_argument(
        "--record",
        action="store_true",
        help="also write a mission record (MCAP, DATA/mission.mcap) carrying the transcript on "
        "/link-SIDE/modem and the log (needs --data)",
    )
    split.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on, on this --side's own network, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    split.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint of this --side's hub (the vehicle or topside process), e.g. "
        "tcp/127.0.0.1:7447 (repeatable)",
    )
    presets = "; ".join(f"{p.name}: {p.description}" for p in PRESETS.values())
    parser.add_argument(
        "--preset", metavar="NAME", default=None, help=f"channel preset (default {DEFAULT_PRESET}). {presets}"
    )
    parser.add_argument(
        "--config",
        metavar="TOML",
        help="TOML file: preset, process settings, [link], [up], "
        "[down] channel fields, [queues.<class>] queue fields (see link/relay_config.py)",
    )
    add_mission_argument(parser)
    add_time_scale_argument(parser)
    parser.add_argument(
        "--seed", type=int, default=None, help="loss seed of the link (each direction gets its own stream from it)"
    )
    parser.add_argument(
        "--stats-period-s",
        type=float,
        default=None,
        metavar="S",
        help="publish stats every S mission seconds (default 10)",
    )
    parser.add_argument("--stats-file", metavar="PATH", default=None, help="write the final stats here (JSON)")
    parser.add_argument(
        "--data",
        metavar="DIR",
        default=None,
        help="keep the link's state here across restarts: its mission time (clock.json, so "
        "--blackout windows and --exit-after-s count from the mission's start) and its "
        "counters (counters.json, so the stats cover the whole mission; a split side also its "
        "next message id). Default: none",
    )
    parser.add_argument(
        "--exit-after-s",
        type=float,
        default=None,
        metavar="S",
        help="stop after S mission seconds (default: run until SIGINT/SIGTERM)",
    )
    add_log_level_argument(parser)
    parser.add_argument("--log-dir", metavar="DIR", default=None, help="also log to DIR/link.log")
    relay = parser.add_argument_group("relay (rehearsals: one process joining both networks)")
    add_zenoh_arguments(relay, prefix="vehicle", side="vehicle")
    add_zenoh_arguments(relay, prefix="topside", side="topside")
    add_connect_timeout_argument(parser)
    relay.add_argument(
        "--key",
        dest="key_file",
        metavar="FILE",
        default=None,
        help="optional: the mission key file, so the relay drops forged, unkeyed and other-run "
        "messages before they cost airtime (it learns the run from the handshake it carries "
        "and from the station's run query; it checks no replays). Without it the relay "
        "carries every sealed payload and the receivers refuse forgeries",
    )

    relay.add_argument(
        "--blackout-on-signal",
        dest="blackout_on_signal_s",
        type=float,
        default=None,
        metavar="S",
        help="rehearsals: on SIGUSR1 (kill -USR1 PID), black out both directions for S mission "
        "seconds from that moment (logged with its window), e.g. when the vehicle reaches "
        "a step you chose; a local signal, nothing on the networks can ask for it",
    )

    both = parser.add_argument_group("channel (both directions; override the preset)")
    one = parser.add_argument_group(
        "channel, one direction (--up-X: vehicle -> topside, --down-X: topside -> "
        "vehicle; beat the both-direction flag)"
    )
    for field, (stem, kind, help_text) in _CHANNEL_FLAGS.items():
        names = [f"--{stem}"] + (["--loss-probability"] if field == "loss_probability" else [])
        metavar = "N" if kind is int else "X"
        both.add_argument(*names, dest=f"ch_{field}", type=kind, default=None, metavar=metavar, help=help_text)
        for d in ("up", "down"):
            one.add_argument(
                f"--{d}-{stem}",
                dest=f"ch_{d}_{field}",
                type=kind,
                default=None,
                metavar=metavar,
                help=argparse.SUPPRESS if d == "down" else f"(also --down-{stem})",
            )
    both.add_argument(
        "--half-duplex",
        dest="ch_half_duplex",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="one shared medium (acoustic) or independent directions (satellite)",
    )
    both.add_argument(
        "--blackout",
        dest="ch_blackouts",
        type=_blackout,
        action="append",
        default=None,
        metavar="START:END",
        help="no link in [START, END) mission seconds (repeatable; replaces the preset's/file's)",
    )
    for d in ("up", "down"):
        one.add_argument(
            f"--{d}-blackout",
            dest=f"ch_{d}_blackouts",
            type=_blackout,
            action="append",
            default=None,
            metavar="START:END",
            help=argparse.SUPPRESS if d == "down" else "(also --down-blackout)",
        )


def channel_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """``preset()``-style overrides (``bitrate_bps``, ``up_range_m``, ...) from the parsed flags."""
    fields = {f.name for f in dataclasses.fields(ChannelConfig)}
    out = {}
    for name, value in vars(args).items():
        if name.startswith("ch_") and value is not None:
            key = name[3:]
            assert key in fields or key.partition("_")[2] in fields, key
            out[key] = value
    return out


def config_from_args(args: argparse.Namespace):
    """A RelayConfig (relay mode) or a SplitConfig (``--side``); ConfigError naming a flag of the other mode."""
    split = getattr(args, "side", None) is not None
    if not split:
        for flag in ("modem", "baud", "driver", "listen", "connect", "transcript", "record"):
            if getattr(args, flag, None):
                raise ConfigError(
                    f"--{flag}",
                    "belongs to the split link: give --side vehicle|topside too "
                    "(the relay uses --vehicle-connect/--topside-connect)",
                )
    process = dict(
        mission_id=args.mission,
        time_scale=args.time_scale,
        seed=args.seed,
        stats_period_s=args.stats_period_s,
        stats_file=args.stats_file,
        data_dir=args.data,
        exit_after_s=args.exit_after_s,
        vehicle_listen=args.vehicle_listen,
        vehicle_connect=args.vehicle_connect,
        topside_listen=args.topside_listen,
        topside_connect=args.topside_connect,
        connect_timeout_s=args.connect_timeout_s,
        key_file=getattr(args, "key_file", None),
    )
    if not split:
        return load_config(
            args.config,
            preset_name=args.preset,
            channel=channel_overrides(args),
            blackout_on_signal_s=getattr(args, "blackout_on_signal_s", None),
            **process,
        )
    if getattr(args, "blackout_on_signal_s", None) is not None:
        raise ConfigError("--blackout-on-signal", "belongs to the relay (a split link's blackouts are the water's)")
    from corobot.link.split_config import DEFAULT_BAUD, SplitConfig

    other = "topside" if args.side == "vehicle" else "vehicle"
    for flag in (f"{other}_listen", f"{other}_connect", f"{args.side}_listen", f"{args.side}_connect"):
        if process[flag]:
            raise ConfigError(
                "--" + flag.replace("_", "-"),
                "the split link joins only its own side's network: use --listen/--connect",
            )
    process[f"{args.side}_listen"], process[f"{args.side}_connect"] = args.listen, args.connect
    link = load_config(args.config, preset_name=args.preset, channel=channel_overrides(args), networks=(), **process)
    mb = args.transcript_max_mb
    config = SplitConfig(
        link=link,
        side=args.side,
        modem=args.modem or "",
        baud=DEFAULT_BAUD if args.baud is None else args.baud,
        driver=args.driver or "transparent",
        transcript=args.transcript,
        record=bool(args.record),
        transcript_max_bytes=int(mb * 2**20) if mb == mb and abs(mb) < 1e7 else -1,
    )
    config.validate()
    return config


def run(args: argparse.Namespace) -> int:
    """Errors (ConfigError: 2, FaultError such as a port in use: 1) go up to corobot/cli.py: one line."""
    from corobot.shared.cli_support import ensure_dir

    config = config_from_args(args)
    relay_config = getattr(config, "link", config)
    log_file = None
    if args.log_dir:
        log_file = ensure_dir(args.log_dir, "--log-dir") / "link.log"
    if relay_config.data_dir:
        from corobot.shared.record import claim_data_folder

        ensure_dir(relay_config.data_dir, "--data")
        claim_data_folder(relay_config.data_dir, relay_config.mission_id, "--data")  # one mission per folder
    setup_logging(args.log_level, log_file)
    if relay_config is config:
        from corobot.link.relay import main

        return main(config)
    from corobot.link.split import main as split_main

    return split_main(config)


if __name__ == "__main__":  # python -m link.cli
    from corobot.cli import main as _corobot_main

    sys.exit(_corobot_main(["link", *sys.argv[1:]]))
