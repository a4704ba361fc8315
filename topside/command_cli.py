"""``corobot command``: send one operator command to the vehicle and wait for its acknowledgement.

Opens a Zenoh peer session on the topside network, publishes an
``OperatorCommand`` on ``corobot/<mission>/topside/out/command`` (the link relay
carries it to the vehicle) every ``--repeat-s`` seconds until an ``Ack`` for its
``command_id`` arrives on ``corobot/<mission>/topside/in/ack``, or ``--timeout-s``
passes. Repeats are safe: the vehicle de-duplicates by ``command_id``.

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

from shared import topics
from shared.codec import decode, encode
from shared.errors import ConfigError, DecodeError
from shared.messages import KNOWN_SELECTORS, Ack, OperatorCommand
from shared.zenoh_config import add_zenoh_arguments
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
    parser.add_argument("--timeout-s", type=float, default=30.0, metavar="S",
                        help="give up waiting for the vehicle's Ack after S mission seconds")
    parser.add_argument("--repeat-s", type=float, default=2.0, metavar="S",
                        help="republish the command every S mission seconds until acknowledged")
    parser.add_argument("--time-scale", type=float, default=1.0, metavar="K",
                        help="mission seconds per wall second (the same K as the other processes)")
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


def send_and_wait(cmd: OperatorCommand, *, listen=(), connect=(), timeout_wall_s: float = 30.0,
                  repeat_wall_s: float = 2.0) -> Ack | None:
    """Publish ``cmd`` until its Ack arrives (returned) or ``timeout_wall_s`` passes (None)."""
    got: list[Ack] = []
    heard = threading.Event()

    def on_ack(sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), expect=Ack)
        except DecodeError as exc:
            log.debug("ignored a bad payload on %s: %s", sample.key_expr, exc)
            return
        if msg.acked_type == "OperatorCommand" and msg.acked_id == cmd.command_id and msg.mission_id == cmd.mission_id:
            got.append(msg)
            heard.set()

    session = open_session(listen, connect)
    try:
        sub = session.declare_subscriber(topics.topside_in(cmd.mission_id, topics.ACK), on_ack)
        pub = session.declare_publisher(topics.topside_out(cmd.mission_id, topics.COMMAND))
        payload = encode(cmd)
        deadline = time.monotonic() + timeout_wall_s
        sends = 0
        while True:
            pub.put(payload)
            sends += 1
            log.info("sent %s (command_id %d), send %d", cmd.command.value, cmd.command_id, sends)
            left = deadline - time.monotonic()
            if heard.wait(min(repeat_wall_s, max(0.0, left))) or left <= 0:
                break
        sub.undeclare()
    finally:
        session.close()
    return got[0] if got else None


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=getattr(logging, args.log_level), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    # This one-shot tool has no mission clock of its own; it stamps with UNIX time (s), >= 0 as required.
    cmd = build_command(args, stamp_s=time.time())
    if not (args.connect or args.listen):
        raise ConfigError("--connect", "give the topside network's endpoint, e.g. --connect tcp/127.0.0.1:7447")
    what = cmd.command.value + (f" {cmd.selector}" if cmd.selector else "")
    ack = send_and_wait(cmd, listen=args.listen, connect=args.connect,
                        timeout_wall_s=args.timeout_s / args.time_scale, repeat_wall_s=args.repeat_s / args.time_scale)
    if ack is None:
        print(f"corobot command: {what}: no acknowledgement from the vehicle within {args.timeout_s:g} s "
              f"(the command may still arrive)", file=sys.stderr)
        return 1
    print(f"vehicle acknowledged {what} (command_id {cmd.command_id})")
    return 0
