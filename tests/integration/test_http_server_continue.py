"""``Expect: 100-continue`` through topside/http_server.py: the loop sends the interim "100 Continue" once.

A client (curl, for a body over 1 KiB) may send its headers, wait for "100 Continue", then the body. The event
loop answers that itself while the body is still arriving; the handler, run later on the whole buffered request,
must not write a second one into its response (BaseHTTPRequestHandler would, unless told it was sent).
"""

from __future__ import annotations

import socket
import threading
from http.server import BaseHTTPRequestHandler

from corobot.topside.http_server import BoundedHTTPServer


class _Echo(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"

    def do_POST(self) -> None:
        body = self.rfile.read(int(self.headers["Content-Length"]))
        self.send_response(200)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Connection", "close")
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format, *args) -> None:  # quiet
        pass


def _read_until(sock: socket.socket, marker: bytes, got: bytes = b"") -> bytes:
    while marker not in got:
        chunk = sock.recv(4096)
        if not chunk:
            break
        got += chunk
    return got


def test_a_client_that_waits_for_100_continue_gets_it_once_then_the_response():
    server = BoundedHTTPServer(("127.0.0.1", 0), _Echo)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    body = b"x" * 2000
    try:
        with socket.create_connection(server.server_address, timeout=5.0) as sock:
            sock.sendall(
                b"POST /echo HTTP/1.1\r\nHost: t\r\nExpect: 100-continue\r\nContent-Length: %d\r\n\r\n" % len(body)
            )
            interim = _read_until(sock, b"\r\n\r\n")
            assert interim == b"HTTP/1.1 100 Continue\r\n\r\n"
            sock.sendall(body)
            response = _read_until(sock, body)
            while chunk := sock.recv(4096):  # until the server closes (Connection: close)
                response += chunk
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5.0)
    assert response.startswith(b"HTTP/1.1 200 ") and response.endswith(body)
    assert b"100 Continue" not in response  # not a second time, from the handler
