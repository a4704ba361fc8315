"""The one wire codec: messages <-> msgpack bytes, versioned, tagged, validated.

Theory of operation
-------------------
A message goes on the wire as one msgpack array::

    [SCHEMA_VERSION, type_tag, field_1, field_2, ...]   # fields in declared order

Why an array and not a map: on an 80 bps acoustic link every byte is 0.1 s of
air time. Field names would cost 5-20 bytes each (a Label would grow from ~25 to
~80 bytes); positional fields cost nothing, and the schema version says which
positions mean what. The price is that adding a field means bumping
``SCHEMA_VERSION`` -- both ends must run the same build, which a decoder that
says "unsupported schema version 2 (this build speaks 1)" makes obvious.

Per-field encodings (see ``FieldSpec.wire`` in ``shared/messages.py``):

* ``stamp_s`` -> float64 (9 bytes). float32 has a 24-bit mantissa: after 2.3
  days (2**17 s) its step is 16 ms, so millisecond stamps over a multi-day
  mission need float64.
* positions, depth, heading, utility, reward estimate, topic proportions ->
  float32 (5 bytes instead of 9). Steps: 0.5 mm at 10 km, 1e-7 rad, 6e-8 of a
  probability -- far below sensor noise or anything a decision turns on. A
  Telemetry saves 20 bytes, a LabelRequest with 10 topics 48 bytes.
  Messages store these fields already rounded to float32 (construction does
  it), so ``decode(encode(m)) == m`` holds exactly.
* enums -> small int codes (1 byte instead of 5-13 bytes of text), from the
  explicit, append-only tables below. ``Ack.acked_type`` -> the type tag.
* ints -> msgpack's smallest int form; str -> msgpack str (UTF-8); ``jpeg`` ->
  msgpack bin (no base64); optional fields -> nil (1 byte) when absent.

Decoding trusts nothing: size, msgpack framing, version, type tag, field count,
then every field through the same checks construction uses. Any failure raises
:class:`~shared.errors.DecodeError` -- and only that, for any input bytes --
with a message naming the field, e.g. ``"LabelRequest.cell_ix: expected int >=
0, got -3"``.

Invariants: the type-tag and enum-code tables are append-only (a number, once
shipped, never changes meaning); ``encode`` is deterministic, so equal
messages give equal bytes.
"""

from __future__ import annotations

import struct
from typing import Any, TypeVar, overload

import msgpack

from corobot.shared.errors import DecodeError
from corobot.shared.messages import (
    MESSAGE_TYPES,
    Ack,
    CameraImage,
    CommandKind,
    DetailRequest,
    FieldSpec,
    Heartbeat,
    Label,
    LabelRequest,
    Message,
    MissionState,
    MissionStatus,
    OperatorCommand,
    Refinement,
    Telemetry,
    field_specs,
)

__all__ = [
    "SCHEMA_VERSION",
    "DEFAULT_MAX_BYTES",
    "TYPE_TAGS",
    "TAG_TYPES",
    "ENUM_CODES",
    "DecodeError",
    "encode",
    "decode",
    "type_name",
    "type_tag",
    "type_for_name",
]

SCHEMA_VERSION = 1
DEFAULT_MAX_BYTES = 128 * 1024

#: Stable, append-only. 0 is reserved (never a valid tag).
TYPE_TAGS: dict[type, int] = {
    LabelRequest: 1,
    Label: 2,
    Ack: 3,
    Telemetry: 4,
    Heartbeat: 5,
    MissionStatus: 6,
    OperatorCommand: 7,
    CameraImage: 8,
    DetailRequest: 9,
    Refinement: 10,
}
TAG_TYPES: dict[int, type] = {tag: cls for cls, tag in TYPE_TAGS.items()}
_NAME_TYPES: dict[str, type] = {cls.__name__: cls for cls in TYPE_TAGS}

#: Stable, append-only wire codes per enum.
ENUM_CODES: dict[Any, dict[Any, int]] = {
    MissionState: {
        MissionState.IDLE: 0,
        MissionState.RUNNING: 1,
        MissionState.PAUSED: 2,
        MissionState.HOLD: 3,
        MissionState.DONE: 4,
        MissionState.ABORTED: 5,
    },
    CommandKind: {
        CommandKind.START: 0,
        CommandKind.PAUSE: 1,
        CommandKind.RESUME: 2,
        CommandKind.ABORT: 3,
        CommandKind.SET_SELECTOR: 4,
    },
}
_CODE_ENUMS: dict[Any, dict[int, Any]] = {e: {c: m for m, c in t.items()} for e, t in ENUM_CODES.items()}

assert set(TYPE_TAGS) == set(MESSAGE_TYPES)
for _e, _table in ENUM_CODES.items():
    assert set(_table) == set(_e), f"{_e.__name__}: every member needs a wire code"


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------


def _cls_of(msg_or_cls: Any) -> type:
    cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
    if cls not in TYPE_TAGS:
        raise TypeError(
            f"expected a corobot message or message type "
            f"({', '.join(c.__name__ for c in TYPE_TAGS)}), got {cls.__name__}"
        )
    return cls


def type_name(msg_or_cls: Any) -> str:
    """``"LabelRequest"`` etc. for a message or message type; TypeError otherwise."""
    return _cls_of(msg_or_cls).__name__


def type_tag(msg_or_cls: Any) -> int:
    """The wire type tag of a message or message type."""
    return TYPE_TAGS[_cls_of(msg_or_cls)]


def type_for_name(name: str) -> type:
    """The message type called ``name``; KeyError naming the known types otherwise."""
    try:
        return _NAME_TYPES[name]
    except (KeyError, TypeError):
        raise KeyError(f"unknown message type {name!r} (known: {', '.join(_NAME_TYPES)})") from None


# --------------------------------------------------------------------------
# encode
# --------------------------------------------------------------------------

_F32 = struct.Struct(">Bf")
_F64 = struct.Struct(">Bd")
_NIL = b"\xc0"


def _array_header(n: int) -> bytes:
    if n < 16:
        return bytes((0x90 | n,))
    return struct.pack(">BH", 0xDC, n)  # n <= 65535 always here (topics <= 256, fields < 20)


def _enc_uint(v: int) -> bytes:
    return bytes((v,)) if v < 128 else msgpack.packb(v)


def _enc_f32_array(v: tuple[float, ...]) -> bytes:
    return _array_header(len(v)) + b"".join(_F32.pack(0xCA, x) for x in v)


_ENCODERS = {
    "uint": _enc_uint,
    "f64": lambda v: _F64.pack(0xCB, v),
    "f32": lambda v: _F32.pack(0xCA, v),
    "str": msgpack.packb,
    "bin": msgpack.packb,  # use_bin_type=True by default: bytes -> bin, str -> str
    "bool": lambda v: b"\xc3" if v else b"\xc2",
    "f32_array": _enc_f32_array,
    "type_tag": lambda v: _enc_uint(TYPE_TAGS[_NAME_TYPES[v]]),
}


def _encoder(spec: FieldSpec):
    if spec.wire == "enum":
        table = ENUM_CODES[spec.enum]
        return lambda v: _enc_uint(table[v])
    return _ENCODERS[spec.wire]


# per type: (header bytes, ((field name, encoder, optional), ...))
_PLANS = {
    cls: (
        _array_header(2 + len(field_specs(cls))) + bytes((SCHEMA_VERSION, tag)),
        tuple((s.name, _encoder(s), s.optional) for s in field_specs(cls)),
    )
    for cls, tag in TYPE_TAGS.items()
}


def encode(msg: Message) -> bytes:
    """msgpack bytes ``[SCHEMA_VERSION, type_tag, *fields]``. TypeError for a non-message.

    The message was validated when it was constructed, so this never fails for a
    real message.
    """
    try:
        header, plan = _PLANS[type(msg)]
    except (KeyError, TypeError):
        _cls_of(msg)  # raises the TypeError naming the known types
        raise
    parts = [header]
    for name, enc, optional in plan:
        value = getattr(msg, name)
        parts.append(_NIL if value is None and optional else enc(value))
    return b"".join(parts)


# --------------------------------------------------------------------------
# decode
# --------------------------------------------------------------------------


def _show(value: Any) -> str:
    if value is None:
        return "nil"
    if isinstance(value, bool):
        return f"bool {value!r}"
    if isinstance(value, int):
        return repr(value)
    if isinstance(value, str):
        r = repr(value)
        return f"str {r if len(r) <= 40 else r[:40] + '...'}"
    return type(value).__name__


def _wire_to_arg(cls: type, spec: FieldSpec, value: Any) -> Any:
    """Turn the wire form of enum and type-tag fields back into their Python form."""
    if spec.wire == "enum":
        assert spec.enum is not None  # an "enum" field names its enum (messages' _spec)
        if type(value) is not int:
            raise DecodeError(
                f"{cls.__name__}.{spec.name}: expected a {spec.enum.__name__} code (int), got {_show(value)}"
            )
        try:
            return _CODE_ENUMS[spec.enum][value]
        except KeyError:
            known = ", ".join(f"{c}={m.value}" for m, c in ENUM_CODES[spec.enum].items())
            raise DecodeError(
                f"{cls.__name__}.{spec.name}: unknown {spec.enum.__name__} code {value} (known: {known})"
            ) from None
    if spec.wire == "type_tag":
        if type(value) is not int:
            raise DecodeError(f"{cls.__name__}.{spec.name}: expected a type tag (int), got {_show(value)}")
        try:
            return TAG_TYPES[value].__name__
        except KeyError:
            raise DecodeError(f"{cls.__name__}.{spec.name}: {_unknown_tag(value)}") from None
    return value


def _unknown_tag(tag: int) -> str:
    known = ", ".join(f"{t}={c.__name__}" for c, t in TYPE_TAGS.items())
    return f"unknown type tag {tag} (known: {known})"


def bytes_of(data: Any) -> bytes | None:
    """bytes of bytes-like data or ``zenoh.ZBytes`` (without importing zenoh); None for anything else."""
    if isinstance(data, bytes):
        return data
    if isinstance(data, (bytearray, memoryview)):
        return bytes(data)
    to_bytes = getattr(data, "to_bytes", None)
    if callable(to_bytes) and not isinstance(data, int):  # int.to_bytes is not that
        try:
            out = to_bytes()
        except Exception:  # noqa: BLE001 - any failure here is "not bytes"
            return None
        if isinstance(out, (bytes, bytearray, memoryview)):
            return bytes(out)
    return None


def _as_bytes(data: Any) -> bytes:
    raw = bytes_of(data)
    if raw is not None:
        return raw
    raise DecodeError(f"expected bytes to decode, got {type(data).__name__}")


_M = TypeVar("_M", bound=Message)  # expect=OneType: decode returns that type (for the type checker)


@overload
def decode(data: Any, *, max_bytes: int = DEFAULT_MAX_BYTES, expect: type[_M]) -> _M: ...
@overload
def decode(data: Any, *, max_bytes: int = DEFAULT_MAX_BYTES, expect: tuple[type, ...] | None = None) -> Message: ...
def decode(data: Any, *, max_bytes: int = DEFAULT_MAX_BYTES, expect: type | tuple[type, ...] | None = None) -> Message:
    """Validate ``data`` and return the message it encodes.

    ``data``: bytes, bytearray, memoryview, or anything with ``to_bytes()``
    (``zenoh.ZBytes``). ``max_bytes``: larger payloads are refused before
    parsing. ``expect``: a message type (or tuple of types) the caller accepts;
    anything else is a DecodeError -- handy on a key that carries one type.

    Raises :class:`DecodeError` -- and no other exception -- for any bad input.
    """
    raw = _as_bytes(data)
    if len(raw) > max_bytes:
        raise DecodeError(f"message too large: {len(raw)} bytes > {max_bytes}")
    if not raw:
        raise DecodeError("empty payload (0 bytes): truncated or not msgpack")
    try:
        obj = msgpack.unpackb(raw, raw=False, use_list=True, strict_map_key=False)
    except msgpack.ExtraData as exc:
        raise DecodeError(
            f"{len(exc.extra)} trailing bytes after the message (two frames glued together, or corrupted)"
        ) from None
    except Exception as exc:  # noqa: BLE001 - msgpack raises several types; all mean the same
        raise DecodeError(f"truncated or not msgpack ({type(exc).__name__}: {exc})") from None
    try:
        return _decode_obj(obj, expect)
    except DecodeError:
        raise
    except Exception as exc:  # noqa: BLE001 - the contract: DecodeError only, whatever arrives
        raise DecodeError(
            f"could not decode ({type(exc).__name__}: {exc}); this is a codec bug, please report it with the payload"
        ) from None


def _decode_obj(obj: Any, expect: type | tuple[type, ...] | None) -> Message:
    if not isinstance(obj, list) or not obj:
        raise DecodeError(f"expected a msgpack array [version, type_tag, fields...], got {_show(obj)}")
    version = obj[0]
    if type(version) is not int:
        raise DecodeError(f"schema version: expected int, got {_show(version)}")
    if version != SCHEMA_VERSION:
        raise DecodeError(f"unsupported schema version {version} (this build speaks {SCHEMA_VERSION})")
    if len(obj) < 2:
        raise DecodeError("expected a msgpack array [version, type_tag, fields...], got no type tag")
    tag = obj[1]
    if type(tag) is not int:
        raise DecodeError(f"type tag: expected int, got {_show(tag)}")
    cls = TAG_TYPES.get(tag)
    if cls is None:
        raise DecodeError(_unknown_tag(tag))
    if expect is not None:
        wanted = expect if isinstance(expect, tuple) else (expect,)
        if cls not in wanted:
            raise DecodeError(f"expected {' or '.join(w.__name__ for w in wanted)}, got {cls.__name__}")
    specs = field_specs(cls)
    values = obj[2:]
    if len(values) != len(specs):
        raise DecodeError(f"{cls.__name__}: expected {len(specs)} fields, got {len(values)}")
    kwargs = {spec.name: _wire_to_arg(cls, spec, value) for spec, value in zip(specs, values)}
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise DecodeError(str(exc)) from None
