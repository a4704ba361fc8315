"""The Foxglove front's handshake translation (topside/foxglove_front.py), on hand-written requests."""

import socket
import threading

from corobot.topside.foxglove_front import NEW, OLD, SubprotocolFront, negotiate, rewrite_reply

REQUEST = (
    "GET / HTTP/1.1\r\nHost: 127.0.0.1:8765\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
    "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
    "Sec-WebSocket-Protocol: {}\r\n\r\n"
)


def test_a_client_of_the_old_name_is_offered_to_the_server_under_the_new_one_and_answered_in_its_own():
    head, reply_as = negotiate(REQUEST.format(OLD).encode())
    assert reply_as == OLD
    assert b"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n" in head and OLD.encode() not in head
    assert head.endswith(b"\r\n\r\n") and head.count(b"\r\n") == REQUEST.count("\r\n")
    reply = (
        b"HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Accept: s3pPLMBiTxaQ9kYGzzhZRbK+xOo=\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n"
    )
    back = rewrite_reply(reply, reply_as)
    assert b"Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n" in back and NEW.encode() not in back
    assert b"Sec-WebSocket-Accept: s3pPLMBiTxaQ9kYGzzhZRbK+xOo=" in back  # the key's proof is untouched


def test_the_new_name_and_anything_else_go_through_unchanged():
    for offer in (NEW, f"{OLD}, {NEW}", "mqtt"):
        request = REQUEST.format(offer).encode()
        assert negotiate(request) == (request, None)
    bare = b"GET / HTTP/1.1\r\nHost: x\r\n\r\n"
    assert negotiate(bare) == (bare, None)
    assert rewrite_reply(b"HTTP/1.1 400 Bad Request\r\n\r\n", None) == b"HTTP/1.1 400 Bad Request\r\n\r\n"


def test_the_front_relays_bytes_both_ways_and_drops_a_client_that_never_ends_its_head():
    backend = socket.create_server(("127.0.0.1", 0))
    seen = []

    def serve():
        conn, _ = backend.accept()
        data = b""
        while b"\r\n\r\n" not in data:
            data += conn.recv(4096)
        seen.append(data)
        conn.sendall(b"HTTP/1.1 101 Switching Protocols\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\nhello")
        seen.append(conn.recv(5))
        conn.close()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    front = SubprotocolFront("127.0.0.1", 0, backend.getsockname()[1])
    try:
        with socket.create_connection(("127.0.0.1", front.port), timeout=5) as c:
            c.sendall(REQUEST.format(OLD).encode())
            got = b""
            while not got.endswith(b"hello"):
                got += c.recv(4096)
            assert b"Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\nhello" in got
            c.sendall(b"world")
            t.join(timeout=5)
        assert b"Sec-WebSocket-Protocol: foxglove.sdk.v1" in seen[0] and seen[1] == b"world"
        with socket.create_connection(("127.0.0.1", front.port), timeout=5) as c:
            c.sendall(b"G" * 20000)  # no end of head within the limit: dropped, the backend never bothered
            assert c.recv(10) == b""
    finally:
        front.close()
        backend.close()
