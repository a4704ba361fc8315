"""Wire format of endpoint frames: a few bytes of header, struct-packed, no msgpack.

Theory of operation
-------------------
At 80 bps every byte costs a tenth of a second, so framing is hand-packed.
A frame is one header byte followed by records, and a CRC where the format
has one. Two formats; an endpoint speaks one and refuses the other (counted
as ``wrong_version``, never parsed)::

    frame v1 := header record* crc              header := u8  1 << 6 | node_id (bits 5-0, 0..63)
    frame v2 := header record* [crc]            header := u8  2 << 6 | has_crc (bit 5) | node_id (bits 4-0, 0..31)
    frame v3 := header record* [crc]            header := u8  3 << 6 | has_crc (bit 5) | node_id (bits 4-0, 0..31)
    crc      := u8   CRC-8 (poly 0x07) of everything before it
    record   := data | frag | frag_last | ack
    type     := u8   kind (bits 7-6) | ack_required (bit 5) | to_end (bit 4) | class (bits 3-0)
    data      (kind 0): type  u16 msg_id          [len varint]  bytes   -- a whole message
    datagram  (kind 0): type                      [len varint]  bytes   -- v2: a whole one, no ack_required
    frag      (kind 1): type  u16 msg_id  offset  [len varint]  bytes   -- a middle piece
    frag_last (kind 3): type  u16 msg_id  offset  [len varint]  bytes   -- the final piece
    piece     (kind 1/3): type  u8 seq << 5 | index  [len varint]  bytes   -- v3: a piece, no ack_required
    ack       (kind 2): u8 (2 << 6 | n), n = 1..63, then n x u16 msg_id

Integers are big-endian; ``varint`` is unsigned LEB128 (1 byte below 128, 2
below 16384, at most 3). ``to_end`` means the record runs to the end of the
frame (before the CRC, if any), so the last record needs no length byte.
``class`` is the index of the message class in the endpoints' sorted class
table (both ends must share it).

v1 is the original format, byte for byte. v2 differs in three things:

* **The CRC is optional** (``has_crc``). Its byte is for what a modem cannot
  see: truncation by a relay or driver, a peer speaking another version,
  bytes that were never a frame. Where the driver already delivers exactly the
  bytes that were sent -- a Micro-Modem frame checked by the modem's own CRC
  and handed over in an NMEA sentence with its checksum and hex length; an SBD
  message with its length and checksum -- the frame carries none (1 byte of
  32 at FSK rate 0). A transparent serial modem (COBS on a raw byte stream)
  keeps it. A receiver that needs a CRC refuses a frame without one.
* **Payloads are packed** (:func:`pack_payload`): a sealed message (the
  13-byte envelope of ``shared/auth.py``, marker ``0xE0 | sender``) whose
  codec bytes start, after their 3-byte head, with the mission id (the string
  both link halves were started with: ``elide``) crosses without it, its
  marker byte turned into ``0x80 | sender`` to say so; the receiver puts it
  back, so the seal verifies unchanged. A payload that itself starts with
  ``0x80..0x8F`` (never a codec message nor an envelope) is escaped with one
  ``0x80``. For mission ``dive7`` that is 6 bytes off every message; with the
  other two changes the topside's acknowledgement of a label request (33-36
  bytes sealed, 29-30 packed) fits one 32-byte Micro-Modem frame instead of
  two.
* **A whole message that needs no ack has no id** (a datagram: 2 bytes
  less). The id is for acks, for merging pieces and for de-duplicating
  retransmissions; such a message is sent once and never resent, so the
  receiver delivers it without a dedup entry (the seal's replay guard,
  ``shared/auth.py``, still refuses a copy a modem might repeat).

v3 is v2 with one more change: **a piece of a message that needs no ack is
numbered, not placed** (``piece``: 1 byte of header after the type instead
of 3-4). Such a message is sent once and never resent, so no retransmission
is ever cut differently from the first attempt, and a class finishes the
message it has started before it sends another (:mod:`link.queues`): the
receiver needs only the pieces' order, and to tell one message of a class
from the next. So a piece carries its index (0..30) and the class's message
sequence number modulo 8 (``seq``); the receiver holds one message per
(sender, class), knows it whole when it has pieces 0 to the one marked last,
and starts afresh when a piece says another message has begun (another
``seq``, or an index it holds with other bytes). Merging the
pieces of two messages would need the eight in between lost whole within the
reassembly timeout -- and the seal of every message (``shared/auth.py``)
would still refuse the result. At FSK rate 0 a 380-byte label request goes in
14 pieces, and this is 2.6 bytes of 32 off each. The byte 0xFF
(``LONG_PIECE``) says the long form follows instead (u16 msg_id, offset),
for a message too long for 31 pieces.

An old (v1) receiver never misparses a v2 or v3 frame: it checks the CRC, then that
the version bits say 1, and a v2 header says 2 (v3: 3), so the frame is a counted
drop either way; a v2 and a v3 end refuse each other's frames the same way. v2 and v3 have 5 bits of
node id (0..31; the link uses 0 and 1).

Fragments carry a *byte offset* rather than "index i of n": a piece can then be
cut to whatever room is left in a frame (after acks or another message), and
a retransmission may be cut differently from the first attempt while the
receiver still merges the bytes it already has. The total length becomes
known when the ``frag_last`` piece arrives (``offset + len``). A fragment costs
4-5 bytes of header (type, id, 1-2 byte offset) against 3 for a whole message
(1 for a v2 datagram).

Invariant: :func:`decode_frame` either returns records that re-encode to the
same semantic content or raises :class:`FrameError`; it never raises anything
else, whatever bytes it is given. So does :func:`unpack_payload`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Literal

VERSION = 1  # the original format (u16 ids, CRC-8 trailer)
VERSION_2 = 2  # optional CRC, packed payloads
VERSION_3 = 3  # v2 + numbered pieces for messages that need no ack
VERSIONS = (VERSION, VERSION_2, VERSION_3)
MAX_NODE_ID = 63
MAX_NODE_ID_V2 = 31
_V2_CRC = 0x20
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
LONG_PIECE = 0xFF  # v3: as a piece's seq/index byte, "the long form (u16 id, offset) follows"
MAX_PIECES = 31  # v3: indices 0..30 (index 31 is only ever the escape's)
PIECE_SEQS = 8  # v3: a class's message sequence number, modulo this, in the piece byte's top 3 bits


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

    ``last`` marks the final piece; a whole message is both first and last. ``indexed`` (a v3 ``piece``):
    ``offset`` is the piece's index and ``wire_id`` its class's message sequence number (0..7).
    """

    class_index: int
    wire_id: int | None  # None: a v2 datagram (a whole message that needs no ack carries no id)
    ack_required: bool
    data: bytes
    offset: int | None = None
    last: bool = True
    indexed: bool = False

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


def data_record_size(
    n_data: int,
    *,
    offset: int | None = None,
    to_end: bool,
    with_id: bool = True,
    piece: Literal["indexed", "long"] | None = None,
) -> int:
    """Bytes a data/fragment record with ``n_data`` payload bytes takes on the wire (``with_id=False``: a v2
    datagram, a whole message with no ack and no id; ``piece``: a v3 piece of a message that needs no ack,
    numbered or in the long form after its escape byte)."""
    if piece == "indexed":
        return 2 + n_data + (0 if to_end else varint_len(n_data))  # type, seq/index
    size = DATA_HEADER_BYTES + n_data - (0 if with_id else ACK_ID_BYTES) + (1 if piece == "long" else 0)
    if offset is not None:
        size += varint_len(offset)
    if not to_end:
        size += varint_len(n_data)
    return size


def record_size(rec: DataRecord, *, version: int, to_end: bool) -> int:
    """Bytes ``rec`` takes on the wire in a frame of ``version`` (the size :func:`encode_frame` writes)."""
    return sized(len(rec.data), version=version, offset=rec.offset, to_end=to_end, ack_required=rec.ack_required,
                 indexed=rec.indexed)  # fmt: skip


def sized(n_data: int, *, version: int, offset: int | None, to_end: bool, ack_required: bool, indexed: bool) -> int:
    """:func:`record_size` of a record with ``n_data`` payload bytes and these fields, before it is made."""
    piece: Literal["indexed", "long"] | None = None
    if version == VERSION_3 and offset is not None and not ack_required:
        piece = "indexed" if indexed else "long"
    with_id = version == VERSION or offset is not None or ack_required
    return data_record_size(n_data, offset=offset, to_end=to_end, with_id=with_id, piece=piece)


def ack_record_size(n_ids: int) -> int:
    return ACK_RECORD_BASE_BYTES + ACK_ID_BYTES * n_ids


def frame_overhead_bytes(version: int = VERSION, crc: bool = True) -> int:
    """Header and trailer bytes of a frame in ``version`` (with or without its CRC)."""
    return FRAME_HEADER_BYTES + (FRAME_TRAILER_BYTES if crc else 0)


def header_byte(node_id: int, version: int = VERSION, crc: bool = True) -> int:
    """The first byte of a frame from ``node_id``; ValueError for a node id or format the version cannot say."""
    if version == VERSION:
        if not crc:
            raise ValueError("a v1 frame always ends in a CRC")
        if not 0 <= node_id <= MAX_NODE_ID:
            raise ValueError(f"node_id must be 0..{MAX_NODE_ID}, got {node_id}")
        return (VERSION << 6) | node_id
    if version in (VERSION_2, VERSION_3):
        if not 0 <= node_id <= MAX_NODE_ID_V2:
            raise ValueError(f"node_id must be 0..{MAX_NODE_ID_V2} in a v{version} frame, got {node_id}")
        return (version << 6) | (_V2_CRC if crc else 0) | node_id
    raise ValueError(f"unknown frame version {version}")


def frame_format(frame: bytes) -> tuple[int, bool, int]:
    """``(version, has_crc, node_id)`` from a frame's header byte, unchecked; FrameError for an empty frame."""
    if not frame:
        raise FrameError("empty frame")
    header = frame[0]
    version = header >> 6
    if version in (VERSION_2, VERSION_3):
        return version, bool(header & _V2_CRC), header & MAX_NODE_ID_V2
    return version, True, header & MAX_NODE_ID


def encode_frame(node_id: int, records: list[Record], *, version: int = VERSION, crc: bool = True) -> bytes:
    """Pack records into one frame; the last data record is written ``to_end``."""
    out = bytearray([header_byte(node_id, version, crc)])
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
        if version == VERSION_3 and kind != KIND_DATA and not rec.ack_required:  # a piece
            if rec.indexed:
                assert rec.offset is not None
                if not 0 <= rec.offset < MAX_PIECES or rec.wire_id is None or not 0 <= rec.wire_id < PIECE_SEQS:
                    raise ValueError(f"a numbered piece needs index 0..{MAX_PIECES - 1} and seq 0..{PIECE_SEQS - 1}")
                out.append(rec.wire_id << 5 | rec.offset)
                if not to_end:
                    _put_varint(out, len(rec.data))
                out += rec.data
                continue
            out.append(LONG_PIECE)
        elif rec.indexed:
            raise ValueError("only a v3 piece of a message that needs no ack is numbered")
        if version == VERSION or kind != KIND_DATA or rec.ack_required:  # not a datagram: the id
            if rec.wire_id is None or not 0 <= rec.wire_id <= 0xFFFF:
                raise ValueError(f"this record needs a 16-bit wire id, got {rec.wire_id!r}")
            out += _U16.pack(rec.wire_id)
        if rec.offset is not None:
            _put_varint(out, rec.offset)
        if not to_end:
            _put_varint(out, len(rec.data))
        out += rec.data
    if crc:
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
    version, has_crc, node_id = frame_format(buf)
    if version not in VERSIONS:
        raise FrameError(f"unknown frame version {version}")
    if has_crc:
        if len(buf) < FRAME_OVERHEAD_BYTES:
            raise FrameError(f"frame of {len(buf)} bytes is shorter than header + CRC")
        if crc8(buf[:-1]) != buf[-1]:
            raise FrameError("CRC mismatch (truncated or corrupted frame)")
        buf = buf[:-1]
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
        wire_id: int | None = None
        offset: int | None = None
        indexed = False
        if version == VERSION_3 and kind != KIND_DATA and not ack_required:  # a piece
            if pos >= len(buf):
                raise FrameError(f"truncated piece number at byte {pos}")
            indexed = buf[pos] != LONG_PIECE
            if indexed:
                wire_id, offset = buf[pos] >> 5, buf[pos] & 0x1F
                if offset >= MAX_PIECES:
                    raise FrameError(f"piece index {offset} at byte {pos}")
            pos += 1
        if not indexed and (version == VERSION or kind != KIND_DATA or ack_required):
            if pos + 2 > len(buf):
                raise FrameError(f"truncated message id at byte {pos}")
            (wire_id,) = _U16.unpack_from(buf, pos)
            pos += 2
        if not indexed and kind in (KIND_FRAG, KIND_FRAG_LAST):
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
        records.append(DataRecord(class_index, wire_id, ack_required, data, offset, kind != KIND_FRAG, indexed))
        if to_end and pos != len(buf):  # cannot happen, but keep the invariant explicit
            raise FrameError("to_end record followed by data")
    return node_id, records


# -- v2 payload packing ------------------------------------------------------------------------------------

SEALED_MARKER = 0xE0  # shared/auth.py: byte 0 of a compact envelope is 0xE0 | sender (1..15)
ELIDED_MARKER = 0x80  # byte 0 of a packed payload: 0x80 | sender (elided), or 0x80 alone (escaped)
ELIDE_AT = 16  # 13-byte envelope + the codec's 3-byte head (array, schema version, type tag): the mission id


def pack_payload(payload: bytes, elide: bytes | None) -> bytes:
    """``payload`` as a v2 frame carries it: the mission id ``elide`` left out of a sealed message (see the
    module docstring), a payload starting with 0x80..0x8F escaped, anything else unchanged."""
    if not payload:
        return payload
    first = payload[0]
    if elide and first & 0xF0 == SEALED_MARKER and first & 0x0F and payload[ELIDE_AT : ELIDE_AT + len(elide)] == elide:
        return bytes([ELIDED_MARKER | first & 0x0F]) + payload[1:ELIDE_AT] + payload[ELIDE_AT + len(elide) :]
    if first & 0xF0 == ELIDED_MARKER:
        return bytes([ELIDED_MARKER]) + payload
    return payload


def unpack_payload(data: bytes, elide: bytes | None) -> bytes:
    """The inverse of :func:`pack_payload` with the same ``elide``; raises :class:`FrameError` only."""
    if not data or data[0] & 0xF0 != ELIDED_MARKER:
        return bytes(data)
    if data[0] == ELIDED_MARKER:
        if len(data) < 2 or data[1] & 0xF0 != ELIDED_MARKER:
            raise FrameError("escaped payload that needed no escape")
        return bytes(data[1:])
    if not elide:
        raise FrameError("payload with an elided mission id, and no mission id to put back")
    if len(data) < ELIDE_AT:
        raise FrameError(f"packed payload of {len(data)} bytes is shorter than its envelope")
    return bytes([SEALED_MARKER | data[0] & 0x0F]) + bytes(data[1:ELIDE_AT]) + elide + bytes(data[ELIDE_AT:])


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


@dataclass(slots=True)
class NumberedReassembly:
    """The numbered pieces (v3) of the message of one (sender, class) that is coming in, merged by index.

    :meth:`add` returns False, adding nothing, for a piece of another message: another ``seq``, an index
    held with other bytes, or a disagreement on which piece is last. The caller then starts afresh with that
    piece (the sender never resends such a message, so the pieces held can never be completed).
    """

    seq: int
    last_seen_s: float
    pieces: dict[int, bytes]
    last_index: int | None = None

    def add(self, rec: DataRecord, now: float) -> bool:
        """Add a piece; False (nothing added) if it cannot belong to the message held."""
        assert rec.indexed and rec.offset is not None
        index = rec.offset
        old = self.pieces.get(index)
        if rec.wire_id != self.seq:
            return False
        if old is not None and (old != rec.data or rec.last != (index == self.last_index)):
            return False
        if rec.last:
            if (self.last_index is not None and self.last_index != index) or any(i > index for i in self.pieces):
                return False
            self.last_index = index
        elif self.last_index is not None and index >= self.last_index:
            return False
        self.pieces[index] = rec.data
        self.last_seen_s = now
        return True

    def complete(self) -> bytes | None:
        """The whole payload once pieces 0 to the last are all held, else None."""
        if self.last_index is None or len(self.pieces) != self.last_index + 1:
            return None
        return b"".join(self.pieces[i] for i in range(self.last_index + 1))
