"""Slow and idle clients cost only themselves (topside/http_server.py behind topside/web.py).

The station runs in a process of its own with a 128-descriptor limit
(tests/integration/console_station.py: the real StationCore, Store and web
console); this process holds 200 connections open that never finish a request,
and meanwhile labels every image through the API as the page would. Every
request must be answered within a second, the station must keep running, and
every label request and label must be on disk. The thread-per-connection
server failed all three: its threads held every descriptor, the real client
was never accepted, and the store's next thumbnail failed with EMFILE.
"""

from __future__ import annotations

import json
import socket
import time

import pytest

from tests.integration import console_station as cs

N_IDLE = 200
N_REQUESTS = 6


@pytest.mark.parametrize("max_per_client", [0, 1000], ids=["default-limits", "descriptor-budget-alone"])
def test_two_hundred_idle_connections_under_a_128_descriptor_limit(tmp_path, max_per_client):
    proc, info = cs.start(
        tmp_path / "data", nofile=128, requests=N_REQUESTS, every_s=0.4, linger_s=8.0, max_per_client=max_per_client
    )
    idle = []
    try:
        idle = cs.idle_connections(info["url"], N_IDLE)
        slowest = 0.0
        labelled: set[int] = set()
        deadline = time.monotonic() + 30
        while len(labelled) < N_REQUESTS and time.monotonic() < deadline and proc.poll() is None:
            status, body, seconds = cs.real_request(info["url"], info["token"], "GET", "/api/state", timeout_s=1.0)
            slowest = max(slowest, seconds)
            assert status == 200
            for item in json.loads(body)["pending"]:
                status, _, seconds = cs.real_request(
                    info["url"],
                    info["token"],
                    "POST",
                    "/api/label",
                    {"image_id": item["image_id"], "interesting": True},
                    timeout_s=1.0,
                )
                slowest = max(slowest, seconds)
                assert status == 200
                labelled.add(item["image_id"])
            time.sleep(0.1)
        out, err = proc.communicate(timeout=30)
    finally:
        for s in idle:
            s.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err[-3000:]
    assert "Traceback" not in err and "Broken pipe" not in err, err[-3000:]
    result = json.loads(out.strip().splitlines()[-1])
    assert labelled == set(range(1, N_REQUESTS + 1))
    assert result["requests_stored"] == N_REQUESTS and result["images_on_disk"] == N_REQUESTS
    assert result["labels_stored"] == N_REQUESTS
    assert slowest < 1.0
    # the idle connections were closed to make room, not served, and within the descriptor budget: accept()
    # never ran out of descriptors (the station's files always had some left)
    server = result["server"]
    assert server.get("evicted_full", 0) + server.get("evicted_per_client", 0) > 0
    assert server.get("accept_exhausted", 0) == 0


def test_header_and_body_timeouts_close_a_slowloris(tmp_path):
    """A client that never finishes its header block, or its body, is closed at the timeout (408)."""
    from corobot.topside.http_server import BoundedHTTPServer, ServerLimits
    from corobot.topside.web import WebOperator, _Handler

    op = WebOperator(tmp_path / "images", port=0, undo_grace_s=0)
    op.setup()
    try:
        # a server of its own with short timeouts, serving the same handler
        server = BoundedHTTPServer(
            ("127.0.0.1", 0), _Handler, ServerLimits(header_timeout_s=0.3, body_timeout_s=0.3, idle_timeout_s=0.3)
        )
        server.operator = op
        op.port = server.server_address[1]  # the Host check compares the port
        import threading

        t = threading.Thread(target=server.serve_forever, daemon=True)
        t.start()
        try:
            heads = socket.create_connection(server.server_address, timeout=3)
            heads.sendall(b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\n")
            body = socket.create_connection(server.server_address, timeout=3)
            body.sendall(b'POST /api/label HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 40\r\n\r\n{"im')
            silent = socket.create_connection(server.server_address, timeout=3)
            for s in (heads, body):
                assert s.recv(100).startswith(b"HTTP/1.1 408")
            assert silent.recv(100) == b""  # nothing begun: closed without a word
            assert server.counters["timeout_header"] == 1 and server.counters["timeout_body"] == 1
            assert server.counters["timeout_idle"] == 1
        finally:
            server.shutdown()
            server.server_close()
    finally:
        op.close()


def test_a_deeply_nested_json_post_is_400_not_500(tmp_path):
    op = WebOperator_with_request(tmp_path)
    try:
        body = b"[" * (16 * 1024 - 2) + b"]"
        import http.client

        conn = http.client.HTTPConnection("127.0.0.1", op.port, timeout=5)
        conn.request(
            "POST",
            "/api/label",
            body=body,
            headers={"Authorization": f"Bearer {op.token}", "Content-Type": "application/json"},
        )
        resp = conn.getresponse()
        assert resp.status == 400, resp.read()
        assert "nested too deeply" in json.loads(resp.read())["error"]
    finally:
        op.close()


def WebOperator_with_request(tmp_path):  # noqa: N802 - reads as what it returns
    from corobot.topside.web import WebOperator

    op = WebOperator(tmp_path / "images", port=0, undo_grace_s=0)
    op.setup()
    return op
