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
``--listen``/``--connect`` flags, and :func:`open_session` opens a session the
way every process should: zenoh is imported only there (shared/ stays free of
heavy dependencies at import time), the open runs on a helper thread while the
caller's thread waits in slices of :data:`POLL_S` for it or for the stop event
(``zenoh.open`` of a client blocks until its hub answers or the connect timeout
passes, and a Python signal handler cannot run while the main thread is inside
it), and a failure is one sentence naming the endpoints, not a ZError traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import re
import threading
import time
from typing import Any, Sequence

from corobot.shared.errors import ConfigError, FaultError

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")


def check_endpoint(endpoint: str, what: str = "endpoint") -> str:
    """A Zenoh locator such as ``tcp/127.0.0.1:7447``; raises ConfigError naming ``what``."""
    if not isinstance(endpoint, str) or not _ENDPOINT.match(endpoint):
        raise ConfigError(what, f"expected a Zenoh endpoint like tcp/127.0.0.1:7447, got {endpoint!r}")
    return endpoint


CONNECT_TIMEOUT_S = 30.0  # a client waits this long at start for its hub, then fails with a clear error
POLL_S = 0.1  # how often a waiting open looks at the stop event
OPEN_SLICE_S = 0.5  # a client open is tried in slices this long, so a stopped open ends within one


def session_json5(
    listen: Sequence[str] = (), connect: Sequence[str] = (), connect_timeout_s: float = CONNECT_TIMEOUT_S
) -> str:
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
        "connect": {
            "endpoints": list(connect),
            "timeout_ms": int(connect_timeout_s * 1000),
            "exit_on_failure": True,
            "retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2},
        },
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    return json.dumps(config)


def add_zenoh_arguments(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup, *, prefix: str = "", side: str = ""
) -> None:
    """``--listen``/``--connect`` flags (optionally ``--<prefix>-listen`` for a second session)."""
    dash = f"{prefix}-" if prefix else ""
    where = f" on the {side} network" if side else ""
    parser.add_argument(
        f"--{dash}listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to listen on{where}, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    parser.add_argument(
        f"--{dash}connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"Zenoh endpoint of a peer to connect to{where}, e.g. tcp/192.168.1.5:7447 (repeatable)",
    )


def add_connect_timeout_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--connect-timeout-s``: how long a ``--connect`` waits at start for its hub."""
    parser.add_argument(
        "--connect-timeout-s",
        type=_timeout_arg,
        default=None,
        metavar="S",
        help=f"give up after S wall seconds if no --connect endpoint answers at start (default {CONNECT_TIMEOUT_S:g})",
    )


def _timeout_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def check_connect_timeout(value: Any, what: str = "connect_timeout_s") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ConfigError(what, f"must be a finite number of seconds > 0, got {value!r}")
    return float(value)


_RUST_LOCATION = re.compile(r"\s+at /\S+\.rs:\d+\.?")


def _zenoh_reason(exc: BaseException) -> str:
    """A ZError's text without the Rust source locations it carries."""
    text = _RUST_LOCATION.sub("", str(exc)).strip().rstrip(".")
    return re.sub(r"\s+", " ", text)


def open_session(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    *,
    stop: threading.Event | None = None,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
    network: str = "",
    flags: str = "",
) -> Any:
    """A Zenoh session (:func:`session_json5` settings), opened so that ``stop`` is honoured within :data:`POLL_S`.

    ``network`` names the network in errors ("vehicle"), ``flags`` the flag prefix ("--vehicle-") so the
    message says which flag to change. Raises :class:`ConfigError` without an endpoint,
    :class:`FaultError` saying which endpoint failed and why (port in use, hub unreachable within
    ``connect_timeout_s``), :class:`shared.lifecycle.Stopped` if ``stop`` is set first (the helper
    thread ends within :data:`OPEN_SLICE_S` and is joined first, so nothing is left inside zenoh.open).
    """
    from corobot.shared.lifecycle import Stopped

    dash = flags or "--"
    where = f" on the {network} network" if network else ""
    if not listen and not connect:
        raise ConfigError(
            f"{dash}listen",
            f"give {dash}listen ENDPOINT (this process is the hub{where}) or "
            f"{dash}connect ENDPOINT (the hub's address), e.g. tcp/127.0.0.1:7447",
        )
    check_connect_timeout(connect_timeout_s)
    result: dict[str, Any] = {}
    deadline = time.monotonic() + connect_timeout_s

    def opener() -> None:
        # A client open blocks in Rust for its whole connect timeout; it is tried in slices of at most
        # OPEN_SLICE_S so that after a stop this thread ends within a slice. A thread still inside
        # zenoh.open when the interpreter finalises aborts the process ("FATAL: exception not rethrown").
        import zenoh

        sliced = bool(connect) and not listen  # a listening peer binds its port: it is opened once
        while True:
            remaining = deadline - time.monotonic()
            slice_s = max(min(remaining, OPEN_SLICE_S), 0.05) if sliced else connect_timeout_s
            try:
                result["session"] = zenoh.open(
                    zenoh.Config.from_json5(session_json5(listen, connect, connect_timeout_s=slice_s))
                )
            except BaseException as exc:  # noqa: BLE001 - reported by the waiting thread
                unanswered = any(word in str(exc) for word in ("Unable to connect", "Timeout"))
                if sliced and unanswered and remaining > slice_s and not (stop is not None and stop.is_set()):
                    continue  # the hub did not answer within this slice: try the next one
                result["error"] = exc
            break
        if stop is not None and stop.is_set() and "session" in result:
            try:  # nobody is waiting for it any more
                result["session"].close()
            except Exception:  # noqa: BLE001
                pass

    if connect:
        logging.getLogger("corobot.zenoh").info(
            "waiting up to %g s for a Zenoh hub at %s%s", connect_timeout_s, ", ".join(connect), where
        )
    thread = threading.Thread(target=opener, name="zenoh-open", daemon=True)
    thread.start()
    while thread.is_alive():
        if stop is not None and stop.is_set():
            thread.join(OPEN_SLICE_S + 1.0)  # ends within a slice; the process must not exit while it runs
            raise Stopped(f"stopped while opening the Zenoh session{where}")
        thread.join(POLL_S)
    if stop is not None and stop.is_set():
        if "session" in result:
            result["session"].close()
        raise Stopped(f"stopped while opening the Zenoh session{where}")
    if "session" in result:
        return result["session"]
    reason = _zenoh_reason(result.get("error", "unknown error"))
    if "Address already in use" in reason or "listener" in reason.lower():
        port_in_use = "Address already in use" in reason
        bad = [e for e in listen if e in reason] or list(listen)
        raise FaultError(
            f"cannot listen on {', '.join(bad)}{where} ({dash}listen): "
            f"{'the port is already in use (another corobot process?)' if port_in_use else reason}"
        )
    if "Unable to connect" in reason or "Timeout" in reason:
        raise FaultError(
            f"no Zenoh hub answered at {', '.join(connect)}{where} ({dash}connect) within "
            f"{connect_timeout_s:g} s (--connect-timeout-s): is the process that listens there "
            f"running?"
        )
    raise FaultError(
        f"cannot open the Zenoh session{where} (listen {list(listen) or '-'}, connect {list(connect) or '-'}): {reason}"
    )
