"""A station with the web console in a process of its own, for the slow-client test and benchmark.

``python -m tests.integration.console_station --data DIR --nofile N --requests K --every-s S``
lowers its soft RLIMIT_NOFILE to N, serves the console on a free port (port and
token written to ``DIR/console.json``), and feeds the real
:class:`~topside.core.StationCore` (with its real :class:`~topside.store.Store`,
which writes every thumbnail and record to DIR) K label requests, one every S
wall seconds, releasing the labels the page posts. It then waits up to
``--linger-s`` for the last labels, prints one JSON line (what it stored,
the HTTP server's counters) and exits 0; a store write that fails (EMFILE)
propagates and exits non-zero, as it would stop a real station.
"""

from __future__ import annotations

import argparse
import io
import json
import resource
import sys
import time
from pathlib import Path

from PIL import Image

from corobot.shared.messages import LabelRequest
from corobot.topside.config import StationConfig
from corobot.topside.core import StationCore
from corobot.topside.store import Store
from corobot.topside.web import WebOperator

MISSION = "slowclients"


def jpeg(i: int) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (24, 16), (i * 37 % 256, 90, 60)).save(buf, format="JPEG", quality=70)
    return buf.getvalue()


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--data", required=True)
    p.add_argument("--nofile", type=int, default=0, help="soft RLIMIT_NOFILE (0: unchanged)")
    p.add_argument("--requests", type=int, default=5)
    p.add_argument("--every-s", type=float, default=0.5)
    p.add_argument("--linger-s", type=float, default=10.0)
    p.add_argument("--max-per-client", type=int, default=0, help="the server's per-client limit (0: its default)")
    args = p.parse_args()
    if args.max_per_client:  # so a test can show the descriptor budget holds on its own
        from corobot.topside import http_server

        http_server.ServerLimits.max_per_client = args.max_per_client
    if args.nofile:
        _soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        resource.setrlimit(resource.RLIMIT_NOFILE, (args.nofile, hard))
    data = Path(args.data)
    config = StationConfig(mission=MISSION, data_dir=str(data), operator="web", web_port=0, insecure=True)
    published: list = []
    op = WebOperator(data / "images", port=0, undo_grace_s=0, data_dir=data)
    op.setup()
    core = StationCore(config, Store(data), op, published.append, now=0.0)
    (data / "console.json").write_text(
        json.dumps({"url": op.url, "token": op.token, "max_connections": getattr(op._server, "max_connections", None)})
    )
    t0 = time.monotonic()
    sent = 0
    while True:
        now = time.monotonic() - t0
        if sent < args.requests and now >= sent * args.every_s:
            sent += 1
            core.handle_message(
                LabelRequest(
                    mission_id=MISSION,
                    image_id=sent,
                    stamp_s=now,
                    north_m=1.0,
                    east_m=2.0,
                    cell_ix=1,
                    cell_iy=1,
                    jpeg=jpeg(sent),
                    selector="regret",
                    utility=0.1,
                    rank_of=3,
                ),
                now,
            )
        core.step(now)
        if sent >= args.requests and (
            len(core.labels) >= args.requests or now >= args.requests * args.every_s + args.linger_s
        ):
            break
        time.sleep(0.02)
    counters = dict(getattr(op._server, "counters", {}))
    core.close()
    op.close()
    print(
        json.dumps(
            {
                "requests_stored": len(core.requests),
                "labels_stored": len(core.labels),
                "images_on_disk": len(list((data / "images").glob("*.jpg"))),
                "server": counters,
            }
        )
    )
    return 0


# -- the client side (the test's and the benchmark's process) ---------------------------------------


def start(
    data: Path,
    *,
    nofile: int = 0,
    requests: int = 5,
    every_s: float = 0.5,
    linger_s: float = 10.0,
    max_per_client: int = 0,
    timeout_s: float = 60.0,
):
    """Start the station process; returns (Popen, console.json's dict) once it serves."""
    import os
    import subprocess

    root = Path(__file__).resolve().parents[2]
    data.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tests.integration.console_station",
            "--data",
            str(data),
            "--nofile",
            str(nofile),
            "--requests",
            str(requests),
            "--every-s",
            str(every_s),
            "--linger-s",
            str(linger_s),
            "--max-per-client",
            str(max_per_client),
        ],
        cwd=root,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(root)},
    )
    deadline = time.monotonic() + timeout_s
    info = data / "console.json"
    while not info.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            out, err = proc.communicate(timeout=10) if proc.poll() is not None else ("", "")
            raise RuntimeError(f"the station did not start: {err[-2000:]}")
        time.sleep(0.05)
    time.sleep(0.05)
    return proc, json.loads(info.read_text())


def host_port(url: str) -> tuple[str, int]:
    import urllib.parse

    u = urllib.parse.urlsplit(url)
    return u.hostname, u.port


def idle_connections(url: str, n: int, *, partial: bool = True) -> list:
    """``n`` connections that never finish a request (each sends half a header block if ``partial``)."""
    import socket

    addr = host_port(url)
    socks = []
    for _ in range(n):
        s = socket.create_connection(addr, timeout=5)
        if partial:
            s.sendall(b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        socks.append(s)
    return socks


def real_request(
    url: str, token: str, method: str, path: str, body: dict | None = None, timeout_s: float = 1.0
) -> tuple[int, bytes, float]:
    """(status, body, seconds) of one request as the page makes it, on a new connection."""
    import http.client

    host, port = host_port(url)
    t0 = time.perf_counter()
    conn = http.client.HTTPConnection(host, port, timeout=timeout_s)
    try:
        headers = {"Authorization": f"Bearer {token}", "Host": f"{host}:{port}"}
        data = None
        if body is not None:
            data = json.dumps(body).encode()
            headers["Content-Type"] = "application/json"
        conn.request(method, path, body=data, headers=headers)
        resp = conn.getresponse()
        return resp.status, resp.read(), time.perf_counter() - t0
    finally:
        conn.close()


if __name__ == "__main__":
    sys.exit(main())
