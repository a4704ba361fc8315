"""A bounded HTTP/1.1 server for the operator console: a slow or hostile client costs only itself.

Theory of operation
-------------------
One thread runs a :mod:`selectors` loop over non-blocking sockets. A
connection costs one descriptor and a bounded buffer, never a thread: the loop
reads bytes until a whole request is there (the header block up to a blank
line, then ``Content-Length`` bytes of body), and only then hands it to the
request handler -- a :class:`http.server.BaseHTTPRequestHandler` subclass, run
unchanged over in-memory files (:func:`_run_handler`) -- and queues the bytes it
wrote for sending. Handlers never touch a socket, so a client that sends or
reads slowly can stall nobody but itself.

Bounds, each counted in :attr:`BoundedHTTPServer.counters`:

* **per-connection timeouts** -- a request's header block must be complete
  within ``header_timeout_s`` of its first byte (of the accept, for the first
  request), its body within ``body_timeout_s`` of the header block; a kept-alive
  connection may sit idle ``idle_timeout_s``; a response must drain within
  ``write_timeout_s``. A timed-out connection is closed (a 408 is sent if a
  request had begun).
* **sizes** -- a header block over ``max_header_bytes`` gets 431 and is closed;
  a body over ``max_body_bytes`` is not read: the handler sees the headers only
  (and answers 413, as it always did) and the connection closes after it.
* **connections** -- at most ``max_connections``, and never more than the
  process's descriptor limit less ``fd_headroom`` and the descriptors already
  open (so the station always has descriptors left for its files: labels and
  images are never lost to a flood of sockets); at most ``max_per_client`` from
  one IP address. Over a limit, the connection that has *waited longest
  without completing a request* is closed to make room (of that client, for the
  per-client limit): an idle or slowloris connection is the one that goes, never
  a client that sends its request promptly. Only if every connection is busy
  sending a response is the newcomer refused with 503.
* **descriptor exhaustion** anyway (``accept`` fails with EMFILE/ENFILE: other
  parts of the process hold them) -- the oldest waiting connection is closed,
  accepting pauses ``accept_pause_s``, one log line per minute, never a
  traceback.

A peer that resets or goes away mid-response (BrokenPipe, ECONNRESET) is a
counted close (``broken_pipe``), not a log line.

The interface is the part of :class:`socketserver.TCPServer` the console
uses: ``server_address``, ``serve_forever(poll_interval)``, ``shutdown()``,
``server_close()``, and attributes set on the server are visible to handlers as
``self.server.<name>``.

Why not a library: the console's routes are a ``BaseHTTPRequestHandler`` and
stay one (so their behaviour is unchanged). Tornado (installed) has header and
body timeouts but no connection limit, and an ``accept`` failing with EMFILE
propagates from its accept handler to the IOLoop's error log on every loop
turn; uvicorn has no timeout on receiving a request (its issue #157); aiohttp
would add a dependency and an event loop for one page polled once a second and
still need the descriptor budget and the eviction. What is needed here is framing (blank line,
Content-Length) and bounds, about 400 lines with no dependency.
"""

from __future__ import annotations

import collections
import errno
import io
import logging
import os
import selectors
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler
from typing import Any, Callable

__all__ = ["BoundedHTTPServer", "ServerLimits", "descriptor_budget"]

log = logging.getLogger(__name__)

_READ, _WRITE = selectors.EVENT_READ, selectors.EVENT_WRITE
_EXHAUSTED = (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM)


class ServerLimits:
    """The server's bounds (see the module docstring); keyword arguments override the defaults."""

    max_connections = 512
    max_per_client = 64
    fd_headroom = 64
    header_timeout_s = 10.0
    body_timeout_s = 10.0
    idle_timeout_s = 30.0
    write_timeout_s = 10.0
    max_header_bytes = 16 * 1024
    max_body_bytes = 16 * 1024
    accept_pause_s = 0.1
    backlog = socket.SOMAXCONN  # a burst of connects waits in the kernel, not in SYN retries of 1, 3, 7 s

    def __init__(self, **overrides: Any) -> None:
        for key, value in overrides.items():
            if not hasattr(ServerLimits, key):
                raise TypeError(f"unknown server limit {key!r}")
            setattr(self, key, value)


def descriptor_budget(headroom: int) -> int:
    """Descriptors this process may still open for connections: the soft RLIMIT_NOFILE less those already
    open and ``headroom`` (for the station's own files, Zenoh's sockets, a thumbnail being written)."""
    try:
        import resource

        soft, _hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    except (ImportError, OSError, ValueError):
        return 1 << 30
    if soft == resource.RLIM_INFINITY:
        return 1 << 30
    try:
        in_use = len(os.listdir("/proc/self/fd"))
    except OSError:
        in_use = 16
    return max(4, soft - in_use - headroom)


class _Conn:
    __slots__ = (
        "sock",
        "fd",
        "ip",
        "addr",
        "buf",
        "out",
        "state",
        "since",
        "deadline",
        "begun",
        "close_after",
        "body_needed",
        "header_end",
        "force_close",
    )

    def __init__(self, sock: socket.socket, addr: Any, now: float, limits: ServerLimits) -> None:
        self.sock = sock
        self.fd = sock.fileno()
        self.addr = addr
        self.ip = addr[0] if isinstance(addr, tuple) else str(addr)
        self.buf = bytearray()
        self.out = bytearray()
        self.state = "request"  # waiting for (part of) a request | "write": sending a response
        self.since = now  # when it began waiting for this request (eviction order)
        self.deadline = now + limits.header_timeout_s
        self.begun = False  # a byte of this request has arrived
        self.close_after = False  # close once ``out`` has drained
        self.header_end = -1  # index just past the blank line, once found
        self.body_needed = 0
        self.force_close = False


class _ContinueSent(BaseHTTPRequestHandler):
    """Mixed in before the caller's handler class: the loop already sent "100 Continue" if the client waited
    for it, so the handler (run on the whole buffered request) must not write a second one."""

    def handle_expect_100(self) -> bool:
        return True


def _run_handler(handler_class: type[BaseHTTPRequestHandler], raw: bytes, addr: Any, server: Any) -> tuple[bytes, bool]:
    """Run a BaseHTTPRequestHandler subclass on one buffered request: (the bytes it wrote, close after)."""
    wfile = io.BytesIO()
    handler = handler_class.__new__(handler_class)
    handler.request = None
    handler.client_address = addr
    handler.server = server
    handler.rfile = io.BytesIO(raw)
    handler.wfile = wfile
    handler.close_connection = True
    try:
        handler.handle_one_request()
    except Exception:  # noqa: BLE001 - a handler that raises past its own guard still must not stop the loop
        log.exception("web: the request handler failed")
        return b"", True
    return wfile.getvalue(), bool(handler.close_connection)


class BoundedHTTPServer:
    """Serve ``handler_class`` on ``address`` with bounded connections; see the module docstring."""

    def __init__(
        self,
        address: tuple[str, int],
        handler_class: type[BaseHTTPRequestHandler],
        limits: ServerLimits | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.limits = limits or ServerLimits()
        combined = type(handler_class.__name__, (_ContinueSent, handler_class), {})
        assert issubclass(combined, BaseHTTPRequestHandler)  # for mypy: type() is typed as making any class
        self.handler_class = combined
        self._clock = clock
        host = address[0]
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.socket = socket.socket(family, socket.SOCK_STREAM)
        try:
            self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.socket.bind(address)
            self.socket.listen(self.limits.backlog)
        except OSError:
            self.socket.close()
            raise
        self.socket.setblocking(False)
        self.server_address = self.socket.getsockname()[:2]
        #: The connection bound in force: max_connections within the descriptor budget at start.
        self.max_connections = max(1, min(self.limits.max_connections, descriptor_budget(self.limits.fd_headroom)))
        self.counters: collections.Counter[str] = collections.Counter()
        self._conns: dict[int, _Conn] = {}
        self._waiting: collections.OrderedDict[int, None] = collections.OrderedDict()  # oldest wait first
        self._per_ip: collections.Counter[str] = collections.Counter()
        self._sel = selectors.DefaultSelector()
        self._sel.register(self.socket, _READ)
        self._accept_paused_until = 0.0
        self._accepting = True
        self._exhausted_logged_s = -float("inf")
        self._next_expire = 0.0
        self._stop = threading.Event()
        self._stopped = threading.Event()
        self._stopped.set()

    # -- socketserver's interface ------------------------------------------

    def serve_forever(self, poll_interval: float = 0.05) -> None:
        self._stopped.clear()
        try:
            while not self._stop.is_set():
                self.serve_once(poll_interval)
        finally:
            self._stopped.set()

    def shutdown(self) -> None:
        self._stop.set()
        self._stopped.wait(5.0)

    def server_close(self) -> None:
        for conn in list(self._conns.values()):
            self._close(conn)
        try:
            self._sel.unregister(self.socket)
        except (KeyError, ValueError):
            pass
        self.socket.close()
        self._sel.close()

    @property
    def open_connections(self) -> int:
        return len(self._conns)

    # -- the loop ------------------------------------------------------------

    def serve_once(self, timeout: float) -> None:
        """One turn: wait at most ``timeout`` s for events, handle them, expire what is overdue."""
        now = self._clock()
        if not self._accepting and now >= self._accept_paused_until:
            self._sel.register(self.socket, _READ)
            self._accepting = True
        for key, events in self._sel.select(timeout):
            if key.fileobj is self.socket:
                self._accept()
                continue
            conn = self._conns.get(key.fd)
            if conn is None:
                continue
            if events & _READ:
                self._on_readable(conn)
            if conn.fd in self._conns and events & _WRITE:
                self._flush(conn)
        now = self._clock()
        if now >= self._next_expire:  # timeouts are seconds: a scan every 50 ms is plenty
            self._next_expire = now + 0.05
            self._expire(now)

    def _pause_accepting(self, now: float) -> None:
        if self._accepting:
            self._sel.unregister(self.socket)
            self._accepting = False
        self._accept_paused_until = now + self.limits.accept_pause_s

    def _accept(self) -> None:
        # a few at a time, so the requests that arrived meanwhile are read (and dispatched: no longer
        # evictable) between bursts of connects
        for _ in range(16):
            try:
                sock, addr = self.socket.accept()
            except BlockingIOError:
                return
            except InterruptedError:
                continue
            except ConnectionAbortedError:
                continue
            except OSError as exc:
                if exc.errno not in _EXHAUSTED:
                    raise
                now = self._clock()
                self.counters["accept_exhausted"] += 1
                if now - self._exhausted_logged_s >= 60.0:
                    self._exhausted_logged_s = now
                    log.warning(
                        "web: cannot accept a connection (%s); closing the longest-waiting of %d and "
                        "pausing %g s (%d times so far)",
                        os.strerror(exc.errno),
                        len(self._conns),
                        self.limits.accept_pause_s,
                        self.counters["accept_exhausted"],
                    )
                self._evict_oldest(None, "evicted_exhausted")
                self._pause_accepting(now)
                return
            self._admit(sock, addr)

    def _admit(self, sock: socket.socket, addr: Any) -> None:
        now = self._clock()
        sock.setblocking(False)
        conn = _Conn(sock, addr, now, self.limits)
        self.counters["accepted"] += 1
        if self._per_ip[conn.ip] >= self.limits.max_per_client:
            self._evict_oldest(conn.ip, "evicted_per_client")
        if len(self._conns) >= self.max_connections and not self._evict_oldest(None, "evicted_full"):
            self.counters["refused_busy"] += 1
            try:
                sock.send(
                    b"HTTP/1.1 503 Service Unavailable\r\nContent-Length: 0\r\nConnection: close\r\n"
                    b"Retry-After: 1\r\n\r\n"
                )
            except OSError:
                pass
            sock.close()
            return
        self._conns[conn.fd] = conn
        self._per_ip[conn.ip] += 1
        self._waiting[conn.fd] = None
        self._sel.register(sock, _READ)
        self._on_readable(conn)  # a prompt client's request is usually here already: serve it before any eviction

    def _evict_oldest(self, ip: str | None, reason: str) -> bool:
        """Close the connection (of ``ip``, or any) that has waited longest for a complete request."""
        for fd in self._waiting:
            conn = self._conns[fd]
            if ip is None or conn.ip == ip:
                self.counters[reason] += 1
                self._close(conn)
                return True
        return False

    def _close(self, conn: _Conn) -> None:
        if self._conns.pop(conn.fd, None) is None:
            return
        self._waiting.pop(conn.fd, None)
        self._per_ip[conn.ip] -= 1
        if self._per_ip[conn.ip] <= 0:
            del self._per_ip[conn.ip]
        try:
            self._sel.unregister(conn.sock)
        except (KeyError, ValueError):
            pass
        try:
            conn.sock.close()
        except OSError:
            pass

    def _expire(self, now: float) -> None:
        overdue = [c for c in self._conns.values() if c.deadline <= now]
        for conn in overdue:
            if conn.state == "write":
                self.counters["timeout_write"] += 1
            elif conn.header_end >= 0:
                self.counters["timeout_body"] += 1
            elif conn.begun:
                self.counters["timeout_header"] += 1
            else:
                self.counters["timeout_idle"] += 1
            if conn.state == "request" and conn.begun:
                try:  # best effort: the client may not be reading either
                    conn.sock.send(b"HTTP/1.1 408 Request Timeout\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")
                except OSError:
                    pass
            self._close(conn)

    # -- reading a request -----------------------------------------------------

    def _on_readable(self, conn: _Conn) -> None:
        try:
            data = conn.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.counters["reset"] += 1
            self._close(conn)
            return
        if not data:
            self._close(conn)  # the peer closed (a kept-alive browser connection, usually)
            return
        if conn.state != "request":
            if len(conn.buf) + len(data) > self.limits.max_header_bytes + self.limits.max_body_bytes:
                self._close(conn)  # pipelining beyond reason while we still send
                return
            conn.buf += data
            return
        self._take(conn, data)

    def _take(self, conn: _Conn, data: bytes) -> None:
        now = self._clock()
        if not conn.begun and data:
            conn.begun = True
            conn.deadline = now + self.limits.header_timeout_s
        conn.buf += data
        if conn.header_end < 0:
            end = conn.buf.find(b"\r\n\r\n")
            if end < 0:
                lf = conn.buf.find(b"\n\n")  # bare-LF clients, as BaseHTTPRequestHandler accepts them
                end, skip = (lf, 2) if lf >= 0 else (-1, 0)
            else:
                skip = 4
            if end < 0:
                if len(conn.buf) > self.limits.max_header_bytes:
                    self.counters["header_too_large"] += 1
                    self._respond(
                        conn,
                        b"HTTP/1.1 431 Request Header Fields Too Large\r\nContent-Type: "
                        b"application/json\r\nContent-Length: 43\r\nConnection: close\r\n\r\n"
                        b'{"error": "request header block too large"}',
                        close=True,
                    )
                return
            if end + skip > self.limits.max_header_bytes:
                self.counters["header_too_large"] += 1
                self._respond(
                    conn,
                    b"HTTP/1.1 431 Request Header Fields Too Large\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
                    close=True,
                )
                return
            conn.header_end = end + skip
            conn.body_needed, conn.force_close = self._body_length(bytes(conn.buf[: conn.header_end]))
            conn.deadline = now + self.limits.body_timeout_s
            if (
                conn.body_needed
                and len(conn.buf) < conn.header_end + conn.body_needed
                and b"100-continue" in bytes(conn.buf[: conn.header_end]).lower()
            ):
                conn.out += b"HTTP/1.1 100 Continue\r\n\r\n"
                self._flush(conn)
                if conn.fd not in self._conns:
                    return
        total = conn.header_end + conn.body_needed
        if len(conn.buf) < total:
            return
        raw, rest = bytes(conn.buf[:total]), conn.buf[total:]
        conn.buf = bytearray(rest)
        self._dispatch(conn, raw)

    def _body_length(self, head: bytes) -> tuple[int, bool]:
        """(body bytes to read, close after the response) from a header block."""
        length, close = 0, False
        for line in head.split(b"\n")[1:]:
            name, sep, value = line.partition(b":")
            if not sep:
                continue
            name = name.strip().lower()
            if name == b"content-length":
                try:
                    length = int(value.strip())
                except ValueError:
                    return 0, True  # the handler answers 400; what follows cannot be framed
            elif name == b"transfer-encoding":
                close = True  # not supported: the handler sees no body, and the rest is not read
        if length < 0:
            return 0, True
        if length > self.limits.max_body_bytes:
            return 0, True  # not read: the handler answers 413 from the headers alone
        return length, close

    def _dispatch(self, conn: _Conn, raw: bytes) -> None:
        self._waiting.pop(conn.fd, None)
        self.counters["requests"] += 1
        out, close = _run_handler(self.handler_class, raw, conn.addr, self)
        self._respond(conn, out, close=close or conn.force_close)

    # -- writing a response ----------------------------------------------------

    def _respond(self, conn: _Conn, data: bytes, *, close: bool) -> None:
        self._waiting.pop(conn.fd, None)
        conn.state = "write"
        conn.close_after = close
        conn.out += data
        conn.deadline = self._clock() + self.limits.write_timeout_s
        self._flush(conn)

    def _flush(self, conn: _Conn) -> None:
        while conn.out:
            try:
                sent = conn.sock.send(conn.out)
            except (BlockingIOError, InterruptedError):
                self._sel.modify(conn.sock, _READ | _WRITE)
                return
            except OSError:  # BrokenPipe, ECONNRESET: the client went away; counted, never a traceback
                self.counters["broken_pipe"] += 1
                self._close(conn)
                return
            del conn.out[:sent]
        if conn.state != "write":
            return  # an interim "100 Continue" went out; the request is still being read
        if conn.close_after:
            self.counters["served"] += 1
            try:
                conn.sock.shutdown(socket.SHUT_WR)
            except OSError:
                pass
            self._close(conn)
            return
        self.counters["served"] += 1
        self._sel.modify(conn.sock, _READ)
        now = self._clock()
        conn.state, conn.begun, conn.header_end, conn.body_needed, conn.force_close = "request", False, -1, 0, False
        conn.since, conn.deadline = now, now + self.limits.idle_timeout_s
        self._waiting[conn.fd] = None  # to the end: it waits again, newest
        if conn.buf:  # a pipelined request already arrived
            pending, conn.buf = bytes(conn.buf), bytearray()
            self._take(conn, pending)
