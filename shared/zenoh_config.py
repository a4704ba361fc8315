"""Zenoh session settings, as every corobot process opens its session.

Theory of operation: every process is a Zenoh *peer* with explicit endpoints
and multicast scouting off, so no router is needed and nothing leaks onto the
network by itself. Gossip scouting is off too: a peer only talks to the peers
it listens for or connects to. That keeps the two "sides of the water" apart
in a rehearsal on one machine: the vehicle side and the topside side are
separate little Zenoh networks, joined only by the link relay, which holds one
session on each.

This module builds the JSON5 text for ``zenoh.Config.from_json5`` and the
``--listen``/``--connect`` flags; it does not import zenoh (shared/ stays free
of heavy dependencies).
"""

from __future__ import annotations

import argparse
import json
import re
from typing import Sequence

from shared.errors import ConfigError

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")


def check_endpoint(endpoint: str, what: str = "endpoint") -> str:
    """A Zenoh locator such as ``tcp/127.0.0.1:7447``; raises ConfigError naming ``what``."""
    if not isinstance(endpoint, str) or not _ENDPOINT.match(endpoint):
        raise ConfigError(what, f"expected a Zenoh endpoint like tcp/127.0.0.1:7447, got {endpoint!r}")
    return endpoint


def session_json5(listen: Sequence[str] = (), connect: Sequence[str] = ()) -> str:
    """JSON5 config text of a peer with these endpoints, no scouting."""
    for e in listen:
        check_endpoint(e, "--listen")
    for e in connect:
        check_endpoint(e, "--connect")
    config = {
        "mode": "peer",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    return json.dumps(config)


def add_zenoh_arguments(parser: argparse.ArgumentParser, *, prefix: str = "", side: str = "") -> None:
    """``--listen``/``--connect`` flags (optionally ``--<prefix>-listen`` for a second session)."""
    dash = f"{prefix}-" if prefix else ""
    where = f" on the {side} network" if side else ""
    parser.add_argument(f"--{dash}listen", action="append", default=[], metavar="ENDPOINT",
                        help=f"Zenoh endpoint to listen on{where}, e.g. tcp/0.0.0.0:7447 (repeatable)")
    parser.add_argument(f"--{dash}connect", action="append", default=[], metavar="ENDPOINT",
                        help=f"Zenoh endpoint of a peer to connect to{where}, e.g. tcp/192.168.1.5:7447 (repeatable)")
