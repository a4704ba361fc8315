"""``corobot topside``: the operator station. Receives label requests, asks an operator, sends labels back.

Flags override the ``--config`` TOML file (keys are :class:`topside.config.StationConfig`
fields), which overrides the defaults. Times are mission seconds: give every
process the same ``--time-scale``. Everything received and decided is kept in
``--data`` (default ``topside-data/<mission>``: one folder per mission; a folder
recorded for another mission is refused, see ``topside/store.py``); restarting with
the same directory loses nothing. Each run also records what the station received
and sent to ``<data>/mission.mcap`` (then ``mission-2.mcap``, ...) for Foxglove and
``corobot replay``; ``--no-record`` turns that off.
"""

from __future__ import annotations

import argparse

from corobot.shared.cli_support import add_mission_argument, add_time_scale_argument, check_dir_creatable, ensure_dir
from corobot.shared.config import build_config
from corobot.shared.errors import ConfigError
from corobot.shared.logs import add_log_level_argument, setup_logging
from corobot.shared.zenoh_config import add_connect_timeout_argument, add_zenoh_arguments
from corobot.topside.config import StationConfig
from corobot.topside.operators import DELAY_DISTS, OPERATOR_KINDS
from corobot.topside.station import main
from corobot.topside.web import DEFAULT_UNDO_GRACE_S

_D = StationConfig()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_argument(parser, shown_default=_D.mission)
    parser.add_argument(
        "--data",
        dest="data_dir",
        metavar="DIR",
        help=f"data directory: images/, requests/labels/acks/telemetry .jsonl, topside.log, "
        f"mission.mcap; one per mission, a folder of another mission is refused "
        f"(default {_D.data_dir}/<mission>)",
    )
    parser.add_argument(
        "--no-record",
        action="store_true",
        help="do not record the mission to <data>/mission.mcap (by default every message "
        "received and sent, with the label requests' thumbnails and the vehicle's "
        "reported poses, is recorded for Foxglove and 'corobot replay')",
    )
    add_zenoh_arguments(parser, side="topside")
    add_connect_timeout_argument(parser)
    add_time_scale_argument(parser)
    parser.add_argument(
        "--operator",
        metavar="KIND",
        help=f"operator backend: {', '.join(OPERATOR_KINDS)}; bots combine with '+', "
        f"e.g. noisy+slow (default {_D.operator})",
    )
    parser.add_argument("--world", metavar="NPZ", help="world file with key 'interest' (bool nx x ny) for the bots")
    parser.add_argument(
        "--examples",
        metavar="NPZ",
        help="image: example images of each texture (images, topics, profile; corobot rehearse "
        "writes examples.npz) the image judge learns from; it never sees the truth map",
    )
    parser.add_argument(
        "--refinement-bytes",
        type=int,
        metavar="B",
        help=f"bytes asked per 'more detail' refinement of an image (default {_D.refinement_bytes})",
    )
    parser.add_argument("--operator-seed", type=int, metavar="N", help="seed of the bots' randomness (default 0)")
    parser.add_argument("--epsilon", type=float, help=f"noisy: flip probability (default {_D.epsilon})")
    parser.add_argument(
        "--delay-s", type=float, metavar="MEAN", help=f"slow: mean answer delay, s (default {_D.delay_s})"
    )
    parser.add_argument("--delay-dist", choices=DELAY_DISTS, help=f"slow: delay distribution (default {_D.delay_dist})")
    parser.add_argument("--delay-sigma", type=float, help=f"slow, lognormal: sigma (default {_D.delay_sigma})")
    parser.add_argument("--present-s", type=float, help=f"intermittent: present period, s (default {_D.present_s})")
    parser.add_argument("--absent-s", type=float, help=f"intermittent: absent period, s (default {_D.absent_s})")
    parser.add_argument(
        "--web-host",
        metavar="HOST",
        help=f"web: address the labelling page listens on (default {_D.web_host}; 0.0.0.0 for every interface)",
    )
    parser.add_argument(
        "--web-port",
        type=int,
        metavar="PORT",
        help=f"web: TCP port of the labelling page; 0 picks a free one and logs it (default {_D.web_port})",
    )
    parser.add_argument(
        "--brief",
        metavar="TEXT",
        help="web: what counts as interesting, one line shown above the images, e.g. 'corals "
        "and anything man-made' (default: none; the page says so)",
    )
    parser.add_argument(
        "--undo-grace-s",
        type=float,
        metavar="S",
        help=f"web: wall seconds a label waits on the page, undoable (key u), before it is "
        f"stored and sent; 0 sends at once (default {DEFAULT_UNDO_GRACE_S:g})",
    )
    parser.add_argument(
        "--label-resend-s",
        type=float,
        metavar="S",
        help=f"resend an unacknowledged label after S, doubling up to --label-resend-max-s "
        f"(default {_D.label_resend_s})",
    )
    parser.add_argument(
        "--link-preset",
        metavar="PRESET",
        help="the link preset the mission runs over (corobot link --preset; e.g. whoi-fsk0): sets "
        "--label-resend-s, unless given, from the preset's round trip (link/presets.py "
        "link_timing: 322 s at whoi-fsk0, 303 s at iridium-sbd)",
    )
    parser.add_argument(
        "--label-resend-max-s",
        type=float,
        metavar="S",
        help=f"cap of the resend backoff (default {_D.label_resend_max_s})",
    )
    parser.add_argument(
        "--status-period-s",
        type=float,
        metavar="S",
        help=f"log a one-line status every S (default {_D.status_period_s})",
    )
    parser.add_argument(
        "--command-at",
        action="append",
        default=[],
        metavar="T:COMMAND[=SELECTOR]",
        help="publish an operator command at mission time T, e.g. 5:start, 600:set-selector=regret, "
        "900:abort (repeatable)",
    )
    parser.add_argument("--exit-after-s", type=float, metavar="S", help="stop after S mission seconds (tests)")
    parser.add_argument(
        "--key",
        dest="key_file",
        metavar="FILE",
        help="mission key file (64 hex digits, mode 0600; make one with 'corobot keygen FILE' and "
        "give the same file to 'corobot vehicle'): every message to and from the vehicle "
        "carries a 13-byte authentication tag and counter; label requests, acks, telemetry "
        "that are forged, replayed or unkeyed are refused and counted, never stored or shown. "
        "Required unless --insecure (TOML: key_file)",
    )
    parser.add_argument(
        "--insecure",
        action="store_true",
        default=None,
        help="run without a mission key: no authentication, so anyone on the topside network can "
        "put label requests on the operator's page and answer for the vehicle "
        "(TOML: insecure)",
    )
    parser.add_argument(
        "--join-run",
        dest="join_run",
        metavar="RUN_JSON",
        help="at this --data folder's first start, join the run of another station (its data "
        "folder's run.json) instead of starting a new run: to view a recorded mission replayed "
        "with 'corobot replay --connect' (recordings of another run are refused) "
        "(TOML: join_run)",
    )
    parser.add_argument("--config", metavar="TOML", help="TOML file with StationConfig fields")
    add_log_level_argument(parser)


_FLAG_FIELDS = (
    "mission",
    "data_dir",
    "time_scale",
    "operator",
    "world",
    "examples",
    "refinement_bytes",
    "operator_seed",
    "epsilon",
    "delay_s",
    "delay_dist",
    "delay_sigma",
    "present_s",
    "absent_s",
    "web_host",
    "web_port",
    "label_resend_s",
    "label_resend_max_s",
    "status_period_s",
    "exit_after_s",
    "key_file",
    "insecure",
    "join_run",
    "connect_timeout_s",
    "brief",
    "undo_grace_s",
)


def _default(cls, name: str):
    import dataclasses

    return next(f.default for f in dataclasses.fields(cls) if f.name == name)


def config_from_args(args: argparse.Namespace) -> StationConfig:
    """Defaults <- ``--config`` TOML <- flags. Raises ConfigError naming the field."""
    overrides = {name: getattr(args, name, None) for name in _FLAG_FIELDS}
    if args.listen:
        overrides["listen"] = list(args.listen)
    if args.connect:
        overrides["connect"] = list(args.connect)
    if args.command_at:
        overrides["command_at"] = list(args.command_at)
    config = build_config(StationConfig, args.config, overrides)
    if (
        getattr(args, "link_preset", None)
        and args.label_resend_s is None
        and config.label_resend_s == _default(StationConfig, "label_resend_s")
    ):  # nor did the TOML
        import dataclasses

        from corobot.link.presets import link_timing

        resend = link_timing(args.link_preset).label_resend_s
        config = dataclasses.replace(
            config, label_resend_s=resend, label_resend_max_s=max(config.label_resend_max_s, resend)
        )
        config.validate()
    return config


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)  # main() adds <data>/topside.log
    config = config_from_args(args)  # ConfigError -> one line, exit 2 (corobot/cli.py)
    if args.data_dir is None and config.data_dir == _D.data_dir:  # one folder per mission, not one for all
        import dataclasses

        config = dataclasses.replace(config, data_dir=f"{_D.data_dir}/{config.mission}")
    config.validate()
    check_dir_creatable(config.data_dir, "--data")  # a --data that names a file: one line, nothing written
    from corobot.shared.record import claim_data_folder

    claim_data_folder(config.data_dir, config.mission, "--data", mark=False)  # never reload another mission's
    # labels; the station marks the folder as it starts (shared.record.start_recording)
    from corobot.shared.keyfile import mission_key
    from corobot.topside.operators import build_operator

    operator = console_operator(config, args) or build_operator(config.operator_spec())  # a bad --world, and
    mission_key(config.key_file, config.insecure)  # a bad key, fail before any folder is made; then a folder it
    ensure_dir(config.data_dir, "--data")  # cannot create is the same line and status 2 as the vehicle's
    return main(config, operator=operator, record=not args.no_record)


def console_operator(config: StationConfig, args: argparse.Namespace):
    """The web console with its brief, undo grace and the survey area of --world; None for other operators.

    The brief and grace come from the flags or the TOML (``brief``, ``undo_grace_s``); the flags are
    refused with another operator, where they would do nothing."""
    if config.operator != "web":
        for flag in ("--brief", "--undo-grace-s"):
            if getattr(args, flag[2:].replace("-", "_"), None) is not None:
                raise ConfigError(
                    flag.lstrip("-").replace("-", "_"),
                    f"{flag} is for the web console (--operator web), not {config.operator}",
                )
        return None
    from corobot.topside.web import WebOperator, survey_area_of_world

    spec = config.operator_spec()
    web = WebOperator(
        spec.images_dir,
        host=spec.web_host,
        port=spec.web_port,
        brief=config.brief,
        undo_grace_s=config.undo_grace_s,
        area=survey_area_of_world(config.world),
    )
    web.refinement_bytes = config.refinement_bytes
    return web
