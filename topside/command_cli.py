"""``corobot command``: send one operator command to the vehicle and wait for its acknowledgement.

Opens a Zenoh peer session on the topside network, publishes an
``OperatorCommand`` on ``corobot/<mission>/topside/out/command`` (the link relay
carries it to the vehicle) every ``--repeat-s`` seconds until an ``Ack`` for its
``command_id`` arrives on ``corobot/<mission>/topside/in/ack``, or ``--timeout-s``
passes. Repeats are safe: the vehicle de-duplicates by ``command_id``. With
``--preset`` (the link's) both follow the link (:func:`link.presets.link_timing`):
the repeat is longer than a command's round trip, so at 80 bps or over Iridium
no repeat crosses the water while the first is still on its way (the link
itself retries what it loses), and the timeout is three round trips.

With the mission key (``--key FILE``, required unless ``--insecure``) it first
asks the operator station on the topside network for the mission's run
(``topics.topside_run``: run id, vehicle nonce and a block of counters,
answered under the key to a random challenge; shared/secure_port.py), then the
command is sealed as ``corobot command`` and bound to that run (a 13-byte tag
and counter; each repeat gets a fresh counter) and only an Ack sealed by the
vehicle for the same run counts: a forged, replayed or earlier-run Ack is
refused. No station answering is a one-line error (status 1). Until the station has heard the vehicle its
answer names no vehicle, and a command bound to none would be refused as forged by the link and the vehicle:
the command waits for it (within ``--timeout-s``; at the end, one line and status 1, nothing sent), and
asks again before each repeat, so a repeat follows a vehicle that restarted afresh.

Exit status: 0 acknowledged; 1 no acknowledgement in time (the command may
still arrive: links of tens of bits per second take their time); 2 bad input.
Times here are wall seconds (``--time-scale`` converts them from mission seconds).
"""

from __future__ import annotations

import argparse
import logging
import secrets
import sys
import time

from corobot.shared import auth, topics
from corobot.shared.cli_support import add_mission_argument, add_time_scale_argument
from corobot.shared.codec import decode, encode
from corobot.shared.errors import ConfigError, DecodeError, FaultError
from corobot.shared.keyfile import INSECURE_WARNING, mission_key
from corobot.shared.lifecycle import Stopped, stop_on_signals
from corobot.shared.messages import KNOWN_SELECTORS, Ack, OperatorCommand
from corobot.shared.secure_port import Edge, RunInfo, SecurePort, query_run
from corobot.shared.zenoh_config import add_connect_timeout_argument, add_zenoh_arguments
from corobot.topside.config import parse_command
from corobot.topside.station import open_session

log = logging.getLogger("topside.command")

COMMANDS = ("start", "pause", "resume", "abort", "set-selector")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "action", metavar="COMMAND", choices=COMMANDS, help=f"what the vehicle should do: {', '.join(COMMANDS)}"
    )
    parser.add_argument(
        "selector",
        nargs="?",
        metavar="NAME",
        help=f"for set-selector: the query selector ({', '.join(KNOWN_SELECTORS)})",
    )
    add_mission_argument(parser, default="demo")
    add_zenoh_arguments(parser, side="topside")
    add_connect_timeout_argument(parser)  # the hub's own timeout, which its error message names
    parser.add_argument(
        "--preset",
        metavar="PRESET",
        help="the link preset the mission runs over (corobot link --preset): --timeout-s and "
        "--repeat-s follow its round trip unless given (link/presets.py link_timing: "
        "453 s and 227 s at whoi-fsk0, 424 s and 212 s at iridium-sbd)",
    )
    parser.add_argument(
        "--timeout-s",
        type=float,
        default=None,
        metavar="S",
        help="give up waiting for the vehicle's Ack after S mission seconds (default 30, or from --preset)",
    )
    parser.add_argument(
        "--repeat-s",
        type=float,
        default=None,
        metavar="S",
        help="republish the command every S mission seconds until acknowledged (default 2, or from --preset)",
    )
    add_time_scale_argument(parser, default=1.0)
    parser.add_argument(
        "--key",
        metavar="FILE",
        help="mission key file (64 hex digits, mode 0600; the same file as 'corobot vehicle "
        "--key'): the command carries a 13-byte authentication tag and counter, and only an "
        "Ack the vehicle sealed with this key counts. Required unless --insecure",
    )
    parser.add_argument(
        "--insecure",
        action="store_true",
        help="send the command without authentication (a vehicle running with a key refuses it)",
    )
    parser.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def build_command(args: argparse.Namespace, command_id: int | None = None, stamp_s: float = 0.0) -> OperatorCommand:
    """The OperatorCommand the arguments describe; ConfigError naming the bad argument."""
    try:
        topics.validate_mission_id(args.mission)
    except ValueError as exc:
        raise ConfigError("--mission", str(exc)) from None
    kind, selector = parse_command(args.action, args.selector, "selector" if args.selector else "command")
    resolve_timing(args)
    for name in ("timeout_s", "repeat_s", "time_scale"):
        if not getattr(args, name) > 0:
            raise ConfigError(f"--{name.replace('_', '-')}", f"must be > 0, got {getattr(args, name)}")
    return OperatorCommand(
        mission_id=args.mission,
        command_id=secrets.randbits(63) if command_id is None else command_id,
        stamp_s=stamp_s,
        command=kind,
        selector=selector,
    )


def ask_run(session, mission_id: str, key: bytes, timeout_s: float = 5.0) -> RunInfo | None:
    """The station's answer to a run query (verified against a fresh challenge), or None if none came."""
    return query_run(session, mission_id, key, timeout_s)


def resolve_timing(args: argparse.Namespace) -> None:
    """Fill ``--timeout-s`` / ``--repeat-s`` left unset: from ``--preset``'s link timing, else 30 s / 2 s."""
    timing = None
    if getattr(args, "preset", None):
        from corobot.link.presets import link_timing

        timing = link_timing(args.preset)  # ConfigError naming link.preset for an unknown one
    if args.timeout_s is None:
        args.timeout_s = timing.command_timeout_s if timing else 30.0
    if args.repeat_s is None:
        args.repeat_s = timing.command_repeat_s if timing else 2.0


def wait_for_the_vehicle(session, mission_id: str, key: bytes, info: RunInfo, deadline: float, stop) -> RunInfo:
    """The station's run once it has heard the vehicle. Before that the station answers with no vehicle nonce,
    and a command sealed then is bound to no vehicle: the link's filter and the vehicle would refuse every
    copy as forged (a START typed the moment the processes started was never obeyed). FaultError at
    ``deadline``: nothing was sent."""
    said = False
    while info.nonce == auth.NO_ID:
        if not said:
            log.info("the station has not heard the vehicle yet: waiting for it before sending")
            said = True
        if stop.wait(1.0):
            raise Stopped("stopped while waiting for the station to hear the vehicle")
        if time.monotonic() >= deadline:
            raise FaultError(
                "the station has not heard the vehicle (no vehicle in its run yet), so no command was sent: "
                "is the link up? (--timeout-s)"
            )
        info = ask_run(session, mission_id, key, timeout_s=2.0) or info
    return info


def run_changed(info: RunInfo | None, fresh: RunInfo | None) -> bool:
    """Whether the station now tells another run or vehicle than ``info`` (its counter block aside)."""
    if info is None or fresh is None or fresh.nonce == auth.NO_ID:
        return False
    return (fresh.run, fresh.nonce) != (info.run, info.nonce)


def send_and_wait(
    cmd: OperatorCommand,
    *,
    key: bytes | None,
    listen=(),
    connect=(),
    timeout_wall_s: float = 30.0,
    repeat_wall_s: float = 2.0,
    connect_timeout_s: float | None = None,
) -> Ack | None:
    """Publish ``cmd`` until its Ack arrives (returned) or ``timeout_wall_s`` passes (None).

    ``key``: the mission key, or None to send unauthenticated (and take any Ack). FaultError if, with a
    key, no station tells the run within ``timeout_wall_s``.
    """
    # SIGINT / SIGTERM set ``stop``: the wait for the hub and for the Ack end cleanly (Stopped: status 0),
    # never with a KeyboardInterrupt while a helper thread is still inside zenoh.open
    with stop_on_signals() as stop:
        session = open_session(
            listen,
            connect,
            stop=stop,
            **({} if connect_timeout_s is None else {"connect_timeout_s": connect_timeout_s}),
        )
        port = None
        try:
            deadline = time.monotonic() + timeout_wall_s
            info = None
            if key is not None:
                info = ask_run(session, cmd.mission_id, key, timeout_s=min(timeout_wall_s, 10.0))
                if info is None:
                    raise FaultError(
                        f"no operator station answered on {topics.topside_run(cmd.mission_id)} with "
                        f"this key: corobot command needs the mission's station running (it holds "
                        f"the run id)"
                    )
                info = wait_for_the_vehicle(session, cmd.mission_id, key, info, deadline, stop)
                log.info("run %s, vehicle nonce %s", info.run.hex(), info.nonce.hex())
            acks = [topics.topside_in(cmd.mission_id, topics.ACK)]
            port = SecurePort(session, Edge(key, "command", run_info=info), acks)
            out_key = topics.topside_out(cmd.mission_id, topics.COMMAND)
            payload = encode(cmd)
            next_send = 0.0
            sends = 0
            while True:
                if stop.is_set():
                    raise Stopped("stopped while waiting for the vehicle's acknowledgement")
                now = time.monotonic()
                if now >= next_send:
                    fresh = ask_run(session, cmd.mission_id, key, timeout_s=2.0) if key is not None and sends else None
                    if fresh is not None and run_changed(info, fresh):
                        # the run changed (a vehicle restarted afresh): seal the repeats for the new one
                        info = fresh
                        log.info("run now %s, vehicle nonce %s", info.run.hex(), info.nonce.hex())
                        port.close()
                        port = SecurePort(session, Edge(key, "command", run_info=info), acks)
                    port.publish(out_key, payload)  # a fresh counter every send
                    sends += 1
                    next_send = now + repeat_wall_s
                    log.info("sent %s (command_id %d), send %d", cmd.command.value, cmd.command_id, sends)
                for _key, data in port.receive(timeout_s=max(0.0, min(0.05, deadline - now))):
                    try:
                        msg = decode(data, expect=Ack)
                    except DecodeError as exc:
                        log.debug("ignored a bad payload: %s", exc)
                        continue
                    if (
                        msg.acked_type == "OperatorCommand"
                        and msg.acked_id == cmd.command_id
                        and msg.mission_id == cmd.mission_id
                    ):
                        return msg
                if time.monotonic() >= deadline:
                    return None
        finally:
            if port is not None:
                if port.edge.refusals.total:
                    log.warning("refused (authentication): %s", port.edge.refusals.summary())
                port.close()
            session.close()


def run(args: argparse.Namespace) -> int:
    from corobot.shared.logs import setup_logging

    setup_logging(args.log_level)
    # This one-shot tool has no mission clock of its own; it stamps with UNIX time (s), >= 0 as required.
    cmd = build_command(args, stamp_s=time.time())
    if not (args.connect or args.listen):
        raise ConfigError("--connect", "give the topside network's endpoint, e.g. --connect tcp/127.0.0.1:7447")
    key = mission_key(args.key, args.insecure)  # secure by default: ConfigError without --key or --insecure
    if key is None:
        log.warning(INSECURE_WARNING)
    what = cmd.command.value + (f" {cmd.selector}" if cmd.selector else "")
    ack = send_and_wait(
        cmd,
        key=key,
        listen=args.listen,
        connect=args.connect,
        timeout_wall_s=args.timeout_s / args.time_scale,
        repeat_wall_s=args.repeat_s / args.time_scale,
        connect_timeout_s=getattr(args, "connect_timeout_s", None),
    )
    if ack is None:
        print(
            f"corobot command: {what}: no acknowledgement from the vehicle within {args.timeout_s:g} s "
            f"(the command may still arrive)",
            file=sys.stderr,
        )
        return 1
    print(f"vehicle acknowledged {what} (command_id {cmd.command_id})")
    return 0
