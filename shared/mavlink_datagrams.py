"""Reading MAVLink from a pymavlink connection, one UDP datagram at a time.

Theory of operation: MAVLink over UDP puts whole frames in each datagram.
pymavlink's ``mavudp.recv_msg`` nevertheless feeds every datagram into one
parser buffer shared with the next ones, so a datagram holding a partial frame
(a lone ``0xFD`` start byte, random bytes with a plausible header) makes the
parser wait for the rest of that "frame" in the following datagrams and
swallow the real frames there (their bytes end up in a frame that fails its
CRC). It also returns None for a datagram that yields no message, which a
"drain until None" loop takes for "nothing queued", leaving a backlog behind
a flood of garbage.

:func:`receive_messages` fixes both for UDP connections: each datagram is
parsed on its own, from an empty parse state (pymavlink's parser, on the
connection's own ``MAVLink`` object so signing and sequence bookkeeping are
kept), and every frame in it is returned; whatever is left unparsed at the end
of the datagram (a truncated frame) is reported as one ``BAD_DATA`` and
discarded. Garbage therefore always comes out as ``BAD_DATA`` messages (the
callers count and drop them) and never delays or eats a later datagram.
Stream links (TCP, serial) are parsed as streams, as before: there a frame may
span reads.

Who gets our stream: pymavlink's ``udpin`` adds the sender of *every*
datagram to the addresses it sends to, so anyone who can reach the port gets
the whole MAVLink stream (and, on ``udpout`` broadcast, takes it over). Here a
datagram's sender is added only once the datagram held a frame that counts:
with signing on, one whose signature verified (:class:`shared.mavlink_signing.
SignatureGuard`), even if its timestamp is refused as old -- a peer whose
clock is behind ours must still get our frames, whose newer timestamps it
adopts, or the two would never meet; without signing, any frame with a valid
CRC (signing off trusts whoever can reach the port; that is what it means). With signing on, a
frame of an unknown message id (which pymavlink returns without checking its
signature) is reported as ``BAD_DATA``.

Invariant: after :func:`receive_messages` returns, a UDP connection's parser
buffer is empty.
"""

from __future__ import annotations

import errno
import os
import time
from typing import Any, Iterator

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set first)
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from corobot.shared.mavlink_signing import guard_of  # noqa: E402


def is_datagram(conn: Any) -> bool:
    """True for pymavlink UDP connections (udpin/udpout/udpbcast), where frames never span datagrams."""
    return isinstance(conn, mavutil.mavudp)


def _reset_parser(mav: Any) -> None:
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


def parse_datagram(conn: Any, data: bytes) -> list[Any]:
    """Every message in one datagram (garbage as ``BAD_DATA``), parsed from an empty parser state."""
    mav = conn.mav
    _reset_parser(mav)
    out: list[Any] = []
    try:
        if data:
            out = list(mav.parse_buffer(data) or [])
            if mav.buf_len() > 0:  # a frame cut short by the end of the datagram: never completed by the next
                out.append(mavlink.MAVLink_bad_data(bytes(mav.buf[mav.buf_index :]), "truncated frame"))
        else:
            out = [mavlink.MAVLink_bad_data(b"", "empty datagram")]
    except mavlink.MAVError as exc:  # robust parsing reports BAD_DATA; this is a belt over the braces
        out.append(mavlink.MAVLink_bad_data(bytes(data), str(exc)))
    finally:
        _reset_parser(mav)
    if mav.signing.secret_key is not None:  # pymavlink returns unknown ids unverified: not on a signed link
        out = [
            mavlink.MAVLink_bad_data(bytes(m.get_msgbuf()), "unknown message id on a signed link (unverified)")
            if isinstance(m, mavlink.MAVLink_unknown)
            else m
            for m in out
        ]
    for msg in out:
        if msg.get_type() != "BAD_DATA":
            conn.post_message(msg)
    return out


def _adopt_sender(conn: Any, address: Any) -> None:
    """What pymavlink's ``mavudp.recv`` does with every sender, done only for one that sent a frame that counts."""
    if conn.udp_server:
        conn.clients.add(address)
        conn.clients_last_alive[address] = time.time()
    elif conn.broadcast:
        conn.last_address = address


def _recv_datagram(conn: Any) -> tuple[bytes, Any] | None:
    try:
        return conn.port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
    except (BlockingIOError, InterruptedError):
        return None
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
            return None
        raise


def receive_messages(conn: Any, max_reads: int = 1000) -> Iterator[Any]:
    """Everything queued on ``conn`` now, without blocking: messages in order, garbage as ``BAD_DATA``.

    UDP: up to ``max_reads`` datagrams, each parsed on its own (see the module docstring).
    Streams: up to ``max_reads`` calls of ``recv_msg`` (a frame may span reads). A generator, so
    a socket error raised part way comes after the messages read before it.
    """
    if is_datagram(conn):
        guard = guard_of(conn)
        for _ in range(max_reads):
            conn.pre_message()
            got = _recv_datagram(conn)
            if got is None:
                return
            data, address = got
            before = guard.signed_by_key if guard is not None else 0
            msgs = parse_datagram(conn, data)
            if guard is not None:
                counts = guard.signed_by_key > before
            else:
                counts = any(m.get_type() != "BAD_DATA" for m in msgs)
            if counts:
                _adopt_sender(conn, address)
            yield from msgs
        return
    for _ in range(max_reads):
        msg = conn.recv_msg()
        if msg is None:
            return
        yield msg
