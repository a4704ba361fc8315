"""A front for the replay's Foxglove WebSocket server that also speaks to clients of the protocol's old name.

The Foxglove WebSocket protocol was renamed: foxglove-sdk's server (what ``corobot
replay`` runs) accepts only the subprotocol ``foxglove.sdk.v1`` and answers 400
"Missing expected sec-websocket-protocol header" to a client that offers only
``foxglove.websocket.v1`` -- older Foxglove apps, Lichtblick before 1.22, the
``foxglove-websocket`` Python client, roslibjs-foxglove. The two names carry the same
protocol (Foxglove's stated position; Lichtblick's PR #819 added the new name beside
the old on that basis), so the front only translates the name during the handshake.

Theory of operation: :func:`negotiate` (pure) reads a client's HTTP upgrade request:
if it offers ``foxglove.sdk.v1`` it goes on unchanged; if it offers only
``foxglove.websocket.v1`` its offer is rewritten to ``foxglove.sdk.v1``, and
:func:`rewrite_reply` (pure) writes the server's choice back under the name the client
asked for. :class:`SubprotocolFront` is the shell: it listens where the user asked, the
SDK's server on an ephemeral loopback port behind it; per connection it reads the
request head (at most :data:`MAX_HEAD_BYTES`, within :data:`HEAD_TIMEOUT_S`, else the
connection is dropped), forwards the rewritten head, rewrites the reply's head and then
copies bytes both ways unchanged until either side closes. At most
:data:`MAX_CLIENTS` connections at a time; a slow or hostile client costs only its own
threads.
"""

from __future__ import annotations

import logging
import re
import socket
import threading

log = logging.getLogger("corobot.replay")

NEW = "foxglove.sdk.v1"
OLD = "foxglove.websocket.v1"
MAX_HEAD_BYTES = 16 * 1024
HEAD_TIMEOUT_S = 10.0
MAX_CLIENTS = 16
_PROTOCOL_LINE = re.compile(rb"^sec-websocket-protocol:(.*)$", re.IGNORECASE | re.MULTILINE)


def _offers(head: bytes) -> list[str]:
    out = []
    for m in _PROTOCOL_LINE.finditer(head):
        out += [p.strip().decode("latin-1") for p in m.group(1).strip().split(b",") if p.strip()]
    return out


def negotiate(head: bytes) -> tuple[bytes, str | None]:
    """(the request head to forward, the name to answer with or None): see the module docstring.
    ``head`` is an HTTP request head ending in CRLF CRLF."""
    offers = _offers(head)
    if NEW in offers or OLD not in offers:
        return head, None  # already the server's name, or nothing to translate (the server answers)
    rewritten = _PROTOCOL_LINE.sub(
        lambda m: b"Sec-WebSocket-Protocol: " + NEW.encode() + (b"\r" if m.group(0).endswith(b"\r") else b""), head
    )
    return rewritten, OLD


def rewrite_reply(head: bytes, reply_as: str | None) -> bytes:
    """The server's response head, its chosen subprotocol renamed to ``reply_as`` (unchanged for None)."""
    if reply_as is None:
        return head
    return _PROTOCOL_LINE.sub(
        lambda m: b"Sec-WebSocket-Protocol: " + reply_as.encode() + (b"\r" if m.group(0).endswith(b"\r") else b""), head
    )


def _read_head(sock: socket.socket) -> tuple[bytes, bytes] | None:
    """(head up to and including CRLF CRLF, bytes read past it), or None (closed, too long, too slow)."""
    data = b""
    while b"\r\n\r\n" not in data:
        if len(data) > MAX_HEAD_BYTES:
            return None
        chunk = sock.recv(4096)
        if not chunk:
            return None
        data += chunk
    end = data.index(b"\r\n\r\n") + 4
    return data[:end], data[end:]


def _pump(src: socket.socket, dst: socket.socket) -> None:
    try:
        while chunk := src.recv(65536):
            dst.sendall(chunk)
    except OSError:
        pass
    finally:
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


class SubprotocolFront:
    """Listens on (host, port) -- port 0 picks one, see :attr:`port` -- for the server at 127.0.0.1:backend_port."""

    def __init__(self, host: str, port: int, backend_port: int) -> None:
        self.backend_port = backend_port
        self._listener = socket.create_server((host, port))
        self.port = self._listener.getsockname()[1]
        self._slots = threading.BoundedSemaphore(MAX_CLIENTS)
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._accept, name="foxglove-front", daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            if not self._slots.acquire(blocking=False):
                client.close()  # full: refuse, never queue without bound
                continue
            threading.Thread(target=self._serve, args=(client,), name="foxglove-front-client", daemon=True).start()

    def _serve(self, client: socket.socket) -> None:
        backend = None
        try:
            client.settimeout(HEAD_TIMEOUT_S)
            got = _read_head(client)
            if got is None:
                return
            head, rest = got
            head, reply_as = negotiate(head)
            backend = socket.create_connection(("127.0.0.1", self.backend_port), timeout=HEAD_TIMEOUT_S)
            backend.sendall(head + rest)
            got = _read_head(backend)
            if got is None:
                return
            reply, rest = got
            client.sendall(rewrite_reply(reply, reply_as) + rest)
            if reply_as is not None:
                log.info("foxglove: a client speaking %s is served as %s", reply_as, NEW)
            client.settimeout(None)
            backend.settimeout(None)
            up = threading.Thread(target=_pump, args=(client, backend), daemon=True)
            up.start()
            _pump(backend, client)
            up.join(timeout=5)
        except OSError:
            pass
        finally:
            for s in (client, backend):
                if s is not None:
                    s.close()
            self._slots.release()

    def close(self) -> None:
        self._closed.set()
        self._listener.close()
