"""``corobot command``: send one operator command to the vehicle and wait for its acknowledgement.

Opens a Zenoh peer session on the topside network, publishes an
``OperatorCommand`` on ``corobot/<mission>/topside/out/command`` (the link relay
carries it to the vehicle) every ``--repeat-s`` seconds until an ``Ack`` for its
``command_id`` arrives on ``corobot/<mission>/topside/in/ack``, or ``--timeout-s``
passes. Repeats are safe: the vehicle de-duplicates by ``command_id``.

With the mission key (``--key FILE``, required unless ``--insecure``) the
command is sealed as ``corobot command`` (a 13-byte tag and counter,
``shared/auth.py``; each repeat gets a fresh counter) and only an Ack sealed by
the vehicle with the same key counts: a forged or replayed Ack is refused.

Exit status: 0 acknowledged; 1 no acknowledgement in time (the command may
still arrive: links of tens of bits per second take their time); 2 bad input.
Times here are wall seconds (``--time-scale`` converts them from mission seconds).
"""

from __future__ import annotations

import argparse
import logging
import secrets
import sys
import threading
import time

from shared import auth, topics
from shared.codec import decode, encode
from shared.errors import ConfigError, DecodeError
from shared.keyfile import INSECURE_WARNING, mission_key
from shared.messages import KNOWN_SELECTORS, Ack, OperatorCommand
from shared.zenoh_config import add_connect_timeout_argument, add_zenoh_arguments
from topside.config import parse_command
from topside.station import open_session

log = logging.getLogger("topside.command")

COMMANDS = ("start", "pause", "resume", "abort", "set-selector")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", metavar="COMMAND", choices=COMMANDS,
                        help=f"what the vehicle should do: {', '.join(COMMANDS)}")
    parser.add_argument("selector", nargs="?", metavar="NAME",
                        help=f"for set-selector: the query selector ({', '.join(KNOWN_SELECTORS)})")
    parser.add_argument("--mission", default="demo", help="mission id scoping every key")
    add_zenoh_arguments(parser, side="topside")
    add_connect_timeout_argument(parser)  # the hub's own timeout, which its error message names
    parser.add_argument("--timeout-s", type=float, default=30.0, metavar="S",
                        help="give up waiting for the vehicle's Ack after S mission seconds")
    parser.add_argument("--repeat-s", type=float, default=2.0, metavar="S",
                        help="republish the command every S mission seconds until acknowledged")
    parser.add_argument("--time-scale", type=float, default=1.0, metavar="K",
                        help="mission seconds per wall second (the same K as the other processes)")
    parser.add_argument("--key", metavar="FILE",
                        help="mission key file (64 hex digits, mode 0600; the same file as 'corobot vehicle "
                             "--key'): the command carries a 13-byte authentication tag and counter, and only an "
                             "Ack the vehicle sealed with this key counts. Required unless --insecure")
    parser.add_argument("--insecure", action="store_true",
                        help="send the command without authentication (a vehicle running with a key refuses it)")
    parser.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def build_command(args: argparse.Namespace, command_id: int | None = None, stamp_s: float = 0.0) -> OperatorCommand:
    """The OperatorCommand the arguments describe; ConfigError naming the bad argument."""
    try:
        topics.validate_mission_id(args.mission)
    except ValueError as exc:
        raise ConfigError("--mission", str(exc)) from None
    kind, selector = parse_command(args.action, args.selector, "selector" if args.selector else "command")
    for name in ("timeout_s", "repeat_s", "time_scale"):
        if not getattr(args, name) > 0:
            raise ConfigError(f"--{name.replace('_', '-')}", f"must be > 0, got {getattr(args, name)}")
    return OperatorCommand(mission_id=args.mission, command_id=secrets.randbits(63) if command_id is None else command_id,
                           stamp_s=stamp_s, command=kind, selector=selector)


def send_and_wait(cmd: OperatorCommand, *, key: bytes | None, listen=(), connect=(), timeout_wall_s: float = 30.0,
                  repeat_wall_s: float = 2.0, connect_timeout_s: float | None = None) -> Ack | None:
    """Publish ``cmd`` until its Ack arrives (returned) or ``timeout_wall_s`` passes (None).

    ``key``: the mission key, or None to send unauthenticated (and take any Ack).
    """
    got: list[Ack] = []
    heard = threading.Event()
    lock = threading.Lock()
    sealer = auth.Sealer(key, auth.Sender.COMMAND) if key is not None else None
    verifier = auth.Verifier(key, {auth.Sender.VEHICLE}) if key is not None else None
    refusals = auth.Refusals(60.0)

    def on_ack(sample) -> None:
        try:
            data = sample.payload.to_bytes()
            if verifier is not None:
                with lock:
                    data = verifier.open(data)
            elif auth.is_sealed(data):
                data = auth.peel(data)
            msg = decode(data, expect=Ack)
        except auth.AuthError as exc:
            if refusals.count(exc.reason, time.monotonic()):
                log.warning("refused a message on %s: %s", sample.key_expr, exc)
            return
        except DecodeError as exc:
            log.debug("ignored a bad payload on %s: %s", sample.key_expr, exc)
            return
        except Exception as exc:  # noqa: BLE001 - never out of a Zenoh callback
            log.debug("ignored a payload on %s: %s", sample.key_expr, exc)
            return
        if msg.acked_type == "OperatorCommand" and msg.acked_id == cmd.command_id and msg.mission_id == cmd.mission_id:
            got.append(msg)
            heard.set()

    session = open_session(listen, connect, **({} if connect_timeout_s is None else
                                                {"connect_timeout_s": connect_timeout_s}))
    try:
        sub = session.declare_subscriber(topics.topside_in(cmd.mission_id, topics.ACK), on_ack)
        pub = session.declare_publisher(topics.topside_out(cmd.mission_id, topics.COMMAND))
        payload = encode(cmd)
        deadline = time.monotonic() + timeout_wall_s
        sends = 0
        while True:
            pub.put(sealer.seal(payload) if sealer is not None else payload)  # a fresh counter every send
            sends += 1
            log.info("sent %s (command_id %d), send %d", cmd.command.value, cmd.command_id, sends)
            left = deadline - time.monotonic()
            if heard.wait(min(repeat_wall_s, max(0.0, left))) or left <= 0:
                break
        sub.undeclare()
    finally:
        session.close()
        if refusals.total:
            log.warning("refused (authentication): %s", refusals.summary())
    return got[0] if got else None


def run(args: argparse.Namespace) -> int:
    from shared.logs import setup_logging
    setup_logging(args.log_level)
    # This one-shot tool has no mission clock of its own; it stamps with UNIX time (s), >= 0 as required.
    cmd = build_command(args, stamp_s=time.time())
    if not (args.connect or args.listen):
        raise ConfigError("--connect", "give the topside network's endpoint, e.g. --connect tcp/127.0.0.1:7447")
    key = mission_key(args.key, args.insecure)  # secure by default: ConfigError without --key or --insecure
    if key is None:
        log.warning(INSECURE_WARNING)
    what = cmd.command.value + (f" {cmd.selector}" if cmd.selector else "")
    ack = send_and_wait(cmd, key=key, listen=args.listen, connect=args.connect,
                        timeout_wall_s=args.timeout_s / args.time_scale, repeat_wall_s=args.repeat_s / args.time_scale,
                        connect_timeout_s=getattr(args, "connect_timeout_s", None))
    if ack is None:
        print(f"corobot command: {what}: no acknowledgement from the vehicle within {args.timeout_s:g} s "
              f"(the command may still arrive)", file=sys.stderr)
        return 1
    print(f"vehicle acknowledged {what} (command_id {cmd.command_id})")
    return 0
