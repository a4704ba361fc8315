"""MAVFTP (FILE_TRANSFER_PROTOCOL) for the simulated autopilot: an empty, read-only file system that says so at once.

Theory of operation
-------------------
The simulator has no files, but ground stations ask for some on connect:
MAVProxy and QGroundControl first try to download the parameter table as
``@PARAM/param.pck`` over MAVFTP and fall back to PARAM_REQUEST_LIST only when
the autopilot refuses. Staying silent makes them retry until they time out
(MAVProxy: 12 s); refusing properly makes them fall back at once.

A MAVFTP request travels in FILE_TRANSFER_PROTOCOL's 251-byte payload (mavlink.io,
"File Transfer Protocol"), little-endian::

    0  seq_number  uint16   the reply carries seq_number + 1
    2  session     uint8
    3  opcode      uint8    the request; 128 ACK / 129 NAK in a reply
    4  size        uint8    bytes used in data
    5  req_opcode  uint8    in a reply: the opcode answered
    6  burst_complete uint8
    7  padding     uint8
    8  offset      uint32
    12 data        up to 239 bytes; a NAK's data[0] is the error code

:func:`reply` answers every request: ACK for TerminateSession and
ResetSessions (there is never a session, so either succeeds), NAK InvalidSession
for reads and writes in a session, NAK FileNotFound for anything that names a
file or directory to read (open, list, CRC), NAK FileProtected for anything
that would change the file system, NAK UnknownCommand otherwise. A request
with a non-zero target_network or a short payload is not ours or not MAVFTP:
None (no reply), so the caller counts it as a drop.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

HEADER = struct.Struct("<HBBBBBBI")  # seq_number, session, opcode, size, req_opcode, burst_complete, padding, offset
PAYLOAD_LEN = 251

OP_TERMINATE_SESSION, OP_RESET_SESSIONS, OP_LIST_DIRECTORY, OP_OPEN_FILE_RO, OP_READ_FILE = 1, 2, 3, 4, 5
OP_CREATE_FILE, OP_WRITE_FILE, OP_REMOVE_FILE, OP_CREATE_DIRECTORY, OP_REMOVE_DIRECTORY = 6, 7, 8, 9, 10
OP_OPEN_FILE_WO, OP_TRUNCATE_FILE, OP_RENAME, OP_CALC_FILE_CRC32, OP_BURST_READ_FILE = 11, 12, 13, 14, 15
OP_LIST_DIRECTORY_WITH_TIME = 16  # ArduPilot's extension
OP_ACK, OP_NAK = 128, 129

ERR_INVALID_SESSION, ERR_UNKNOWN_COMMAND, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = 4, 7, 9, 10

_ERROR_FOR = {
    OP_READ_FILE: ERR_INVALID_SESSION,
    OP_WRITE_FILE: ERR_INVALID_SESSION,
    OP_BURST_READ_FILE: ERR_INVALID_SESSION,
    OP_LIST_DIRECTORY: ERR_FILE_NOT_FOUND,
    OP_OPEN_FILE_RO: ERR_FILE_NOT_FOUND,
    OP_CALC_FILE_CRC32: ERR_FILE_NOT_FOUND,
    OP_LIST_DIRECTORY_WITH_TIME: ERR_FILE_NOT_FOUND,
    OP_CREATE_FILE: ERR_FILE_PROTECTED,
    OP_REMOVE_FILE: ERR_FILE_PROTECTED,
    OP_CREATE_DIRECTORY: ERR_FILE_PROTECTED,
    OP_REMOVE_DIRECTORY: ERR_FILE_PROTECTED,
    OP_OPEN_FILE_WO: ERR_FILE_PROTECTED,
    OP_TRUNCATE_FILE: ERR_FILE_PROTECTED,
    OP_RENAME: ERR_FILE_PROTECTED,
}


def reply(msg: Any) -> Any | None:
    """The FILE_TRANSFER_PROTOCOL answering request ``msg`` (addressed to its sender), or None if malformed."""
    payload = bytes(msg.payload)
    if msg.target_network != 0 or len(payload) < HEADER.size:
        return None
    seq, session, opcode, _size, _req, _burst, _pad, _offset = HEADER.unpack_from(payload)
    if opcode in (OP_TERMINATE_SESSION, OP_RESET_SESSIONS):
        kind, data = OP_ACK, b""
    else:
        kind, data = OP_NAK, bytes([_ERROR_FOR.get(opcode, ERR_UNKNOWN_COMMAND)])
    body = HEADER.pack((seq + 1) & 0xFFFF, session, kind, len(data), opcode, 0, 0, 0) + data
    return mavlink.MAVLink_file_transfer_protocol_message(
        0, msg.get_srcSystem(), msg.get_srcComponent(), list(body.ljust(PAYLOAD_LEN, b"\0"))
    )


def parse(payload: bytes) -> tuple[int, int, int, int, bytes]:
    """(seq_number, opcode, req_opcode, size, data) of a MAVFTP payload; for clients and tests."""
    seq, _session, opcode, size, req_opcode, _burst, _pad, _offset = HEADER.unpack_from(payload)
    return seq, opcode, req_opcode, size, bytes(payload[HEADER.size : HEADER.size + size])
