"""Wire format of endpoint frames: a few bytes of header, struct-packed, no msgpack.

Theory of operation
-------------------
At 80 bps every byte costs a tenth of a second, so framing is hand-packed.
A frame is one header byte followed by records::

    frame   := header record* crc
    header  := u8   version (bits 7-6, always 1) | node_id (bits 5-0, 0..63)
    crc     := u8   CRC-8 (poly 0x07) of everything before it
    record  := data | frag | frag_last | ack
    type    := u8   kind (bits 7-6) | ack_required (bit 5) | to_end (bit 4) | class (bits 3-0)
    data      (kind 0): type  u16 msg_id          [len varint]  bytes   -- a whole message
    frag      (kind 1): type  u16 msg_id  offset  [len varint]  bytes   -- a middle piece
    frag_last (kind 3): type  u16 msg_id  offset  [len varint]  bytes   -- the final piece
    ack       (kind 2): u8 (2 << 6 | n), n = 1..63, then n x u16 msg_id

Integers are big-endian; ``varint`` is unsigned LEB128 (1 byte below 128, 2
below 16384, at most 3). ``to_end`` means the record runs to the end of the
frame, so the last record needs no length byte. ``class`` is the index of the
message class in the endpoints' sorted class table (both ends must share it).

The CRC costs one byte per frame. Real modems already drop frames that fail
their own CRC, so this one is for what they cannot see: truncation by a relay
or driver, a peer speaking another version, bytes that were never a frame. It
lets about 1 in 256 random inputs through to the parser, which must then still
make sense of them.

Fragments carry a *byte offset* rather than "index i of n": a piece can then be
cut to whatever room is left in a frame (after acks or another message), and
a retransmission may be cut differently from the first attempt while the
receiver still merges the bytes it already has. The total length becomes
known when the ``frag_last`` piece arrives (``offset + len``). A fragment costs
4-5 bytes of header (type, id, 1-2 byte offset) against 3 for a whole message.

Invariant: :func:`decode_frame` either returns records that re-encode to the
same semantic content or raises :class:`FrameError`; it never raises anything
else, whatever bytes it is given.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

VERSION = 1
MAX_NODE_ID = 63
MAX_CLASSES = 16
MAX_ACKS_PER_RECORD = 63
MAX_VARINT = (1 << 21) - 1  # three LEB128 bytes

KIND_DATA = 0
KIND_FRAG = 1
KIND_ACK = 2
KIND_FRAG_LAST = 3

_U16 = struct.Struct(">H")

FRAME_HEADER_BYTES = 1
FRAME_TRAILER_BYTES = 1
FRAME_OVERHEAD_BYTES = FRAME_HEADER_BYTES + FRAME_TRAILER_BYTES
ACK_RECORD_BASE_BYTES = 1
ACK_ID_BYTES = 2
DATA_HEADER_BYTES = 3  # type + u16 id, before offset/length


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8 = _crc8_table()


def crc8(data: bytes) -> int:
    """CRC-8/SMBUS (poly 0x07, init 0): ``crc8(b"123456789") == 0xF4``."""
    crc = 0
    for byte in data:
        crc = _CRC8[crc ^ byte]
    return crc


class FrameError(ValueError):
    """A frame could not be parsed; the message says where."""


@dataclass(frozen=True, slots=True)
class DataRecord:
    """A whole message (``offset is None``) or one piece of one.

    ``last`` marks the final piece; a whole message is both first and last.
    """

    class_index: int
    wire_id: int
    ack_required: bool
    data: bytes
    offset: int | None = None
    last: bool = True

    @property
    def is_fragment(self) -> bool:
        return self.offset is not None


@dataclass(frozen=True, slots=True)
class AckRecord:
    wire_ids: tuple[int, ...]


Record = DataRecord | AckRecord


def varint_len(value: int) -> int:
    if value < 0 or value > MAX_VARINT:
        raise ValueError(f"varint out of range: {value}")
    if value < 0x80:
        return 1
    if value < 0x4000:
        return 2
    return 3


def _put_varint(out: bytearray, value: int) -> None:
    if value < 0 or value > MAX_VARINT:
        raise ValueError(f"varint out of range: {value}")
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return


def _get_varint(buf: bytes, pos: int) -> tuple[int, int]:
    value = 0
    for shift in (0, 7, 14):
        if pos >= len(buf):
            raise FrameError(f"truncated varint at byte {pos}")
        byte = buf[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, pos
    raise FrameError(f"varint longer than 3 bytes ending at byte {pos}")


def data_record_size(n_data: int, *, offset: int | None = None, to_end: bool) -> int:
    """Bytes a data/fragment record with ``n_data`` payload bytes takes on the wire."""
    size = DATA_HEADER_BYTES + n_data
    if offset is not None:
        size += varint_len(offset)
    if not to_end:
        size += varint_len(n_data)
    return size


def ack_record_size(n_ids: int) -> int:
    return ACK_RECORD_BASE_BYTES + ACK_ID_BYTES * n_ids


def encode_frame(node_id: int, records: list[Record]) -> bytes:
    """Pack records into one frame; the last data record is written ``to_end``."""
    if not 0 <= node_id <= MAX_NODE_ID:
        raise ValueError(f"node_id must be 0..{MAX_NODE_ID}, got {node_id}")
    out = bytearray([(VERSION << 6) | node_id])
    for i, rec in enumerate(records):
        last_record = i == len(records) - 1
        if isinstance(rec, AckRecord):
            n = len(rec.wire_ids)
            if not 1 <= n <= MAX_ACKS_PER_RECORD:
                raise ValueError(f"an ack record holds 1..{MAX_ACKS_PER_RECORD} ids, got {n}")
            out.append((KIND_ACK << 6) | n)
            for wid in rec.wire_ids:
                out += _U16.pack(wid)
            continue
        if not 0 <= rec.class_index < MAX_CLASSES:
            raise ValueError(f"class_index must be 0..{MAX_CLASSES - 1}, got {rec.class_index}")
        if rec.offset is None:
            kind = KIND_DATA
        else:
            kind = KIND_FRAG_LAST if rec.last else KIND_FRAG
        to_end = last_record
        out.append((kind << 6) | (0x20 if rec.ack_required else 0) | (0x10 if to_end else 0) | rec.class_index)
        out += _U16.pack(rec.wire_id)
        if rec.offset is not None:
            _put_varint(out, rec.offset)
        if not to_end:
            _put_varint(out, len(rec.data))
        out += rec.data
    out.append(crc8(bytes(out)))
    return bytes(out)


def decode_frame(frame: bytes) -> tuple[int, list[Record]]:
    """Parse a frame into ``(node_id, records)``. Raises :class:`FrameError` only."""
    try:
        return _decode(bytes(frame))
    except FrameError:
        raise
    except Exception as exc:  # belt and braces: a parser bug must not crash the receiver
        raise FrameError(f"unparseable frame ({type(exc).__name__}: {exc})") from None


def _decode(buf: bytes) -> tuple[int, list[Record]]:
    if len(buf) < FRAME_OVERHEAD_BYTES:
        raise FrameError(f"frame of {len(buf)} bytes is shorter than header + CRC")
    if crc8(buf[:-1]) != buf[-1]:
        raise FrameError("CRC mismatch (truncated or corrupted frame)")
    buf = buf[:-1]
    header = buf[0]
    if header >> 6 != VERSION:
        raise FrameError(f"unknown frame version {header >> 6}")
    node_id = header & 0x3F
    records: list[Record] = []
    pos = 1
    while pos < len(buf):
        rtype = buf[pos]
        pos += 1
        kind = rtype >> 6
        if kind == KIND_ACK:
            n = rtype & 0x3F
            if n == 0:
                raise FrameError(f"ack record with no ids at byte {pos - 1}")
            end = pos + ACK_ID_BYTES * n
            if end > len(buf):
                raise FrameError(f"truncated ack record at byte {pos - 1}")
            ids = tuple(_U16.unpack_from(buf, pos + 2 * k)[0] for k in range(n))
            records.append(AckRecord(ids))
            pos = end
            continue
        ack_required = bool(rtype & 0x20)
        to_end = bool(rtype & 0x10)
        class_index = rtype & 0x0F
        if pos + 2 > len(buf):
            raise FrameError(f"truncated message id at byte {pos}")
        (wire_id,) = _U16.unpack_from(buf, pos)
        pos += 2
        offset = None
        if kind in (KIND_FRAG, KIND_FRAG_LAST):
            offset, pos = _get_varint(buf, pos)
        if to_end:
            n_data = len(buf) - pos
        else:
            n_data, pos = _get_varint(buf, pos)
        if pos + n_data > len(buf):
            raise FrameError(f"record claims {n_data} bytes, {len(buf) - pos} left")
        if kind == KIND_FRAG and n_data == 0:
            raise FrameError("empty middle fragment")
        data = buf[pos : pos + n_data]
        pos += n_data
        records.append(DataRecord(class_index, wire_id, ack_required, data, offset, last=kind != KIND_FRAG))
        if to_end and pos != len(buf):  # cannot happen, but keep the invariant explicit
            raise FrameError("to_end record followed by data")
    return node_id, records


@dataclass(slots=True)
class Reassembly:
    """Pieces of one message received so far, merged by byte offset."""

    class_index: int
    ack_required: bool
    first_seen_s: float
    last_seen_s: float
    pieces: dict[int, bytes]
    total: int | None = None

    def add(self, rec: DataRecord, now: float) -> None:
        """Add a piece; raise :class:`FrameError` if it contradicts what we have."""
        assert rec.offset is not None
        if rec.class_index != self.class_index or rec.ack_required != self.ack_required:
            raise FrameError("fragment class/flags differ from earlier fragments of the same message")
        end = rec.offset + len(rec.data)
        if rec.last:
            if self.total is not None and self.total != end:
                raise FrameError(f"fragments disagree on message length ({self.total} vs {end})")
            self.total = end
        if self.total is not None:
            if end > self.total or any(off + len(d) > self.total for off, d in self.pieces.items()):
                raise FrameError("fragment beyond the end of the message")
        old = self.pieces.get(rec.offset)
        if old is None or len(rec.data) > len(old):
            self.pieces[rec.offset] = rec.data
        self.last_seen_s = now

    def complete(self) -> bytes | None:
        """The whole payload if every byte in ``[0, total)`` is covered, else None."""
        if self.total is None:
            return None
        covered = 0
        for off in sorted(self.pieces):
            if off > covered:
                return None
            covered = max(covered, off + len(self.pieces[off]))
        if covered < self.total:
            return None
        out = bytearray(self.total)
        for off in sorted(self.pieces):
            piece = self.pieces[off]
            out[off : off + len(piece)] = piece
        return bytes(out)

    @property
    def received_bytes(self) -> int:
        return sum(len(p) for p in self.pieces.values())
