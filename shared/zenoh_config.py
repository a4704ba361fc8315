"""Zenoh session settings, as every corobot process opens its session.

Theory of operation: explicit endpoints, multicast and gossip scouting off, so
no router is needed and nothing leaks onto the network by itself. Each side of
the water is a small star: one process *listens* -- it runs its session in
Zenoh *peer* mode and routes for everyone connected to it (the vehicle node
onboard, the operator station topside) -- and the others only *connect*, as
Zenoh *clients* of that hub (a Zenoh peer does not forward between two other
peers, but it does route for its clients; measured with eclipse-zenoh 1.10).
That keeps the two sides apart in a rehearsal on one machine: the vehicle side
and the topside side are separate networks, joined only by the link relay,
which holds one client session on each.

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


CONNECT_TIMEOUT_S = 30.0  # a client waits this long at start for its hub, then fails with a clear error


def session_json5(listen: Sequence[str] = (), connect: Sequence[str] = (),
                  connect_timeout_s: float = CONNECT_TIMEOUT_S) -> str:
    """JSON5 config text: a routing peer if it listens, else a client of the peers it connects to.

    A client's ``zenoh.open`` blocks until it reaches one of ``connect`` (retrying every
    0.1-1 s), for ``connect_timeout_s`` at most, so processes may start in any order.
    """
    for e in listen:
        check_endpoint(e, "--listen")
    for e in connect:
        check_endpoint(e, "--connect")
    config = {
        "mode": "peer" if listen else "client",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect), "timeout_ms": int(connect_timeout_s * 1000),
                    "exit_on_failure": True,
                    "retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}},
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
