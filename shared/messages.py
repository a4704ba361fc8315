"""Every message that crosses between the vehicle and the topside station.

Theory of operation
-------------------
Each message is a frozen, slotted, keyword-only dataclass whose field names
carry their units (``stamp_s``, ``north_m``, ``heading_rad``). Construction
validates and normalises every field (``__post_init__``), so a message that
exists is a message the codec can send and the far side will accept:

* ints are builtin ``int`` (numpy integers are accepted and converted; ``bool``
  is *not* an int here), floats are builtin ``float`` (ints and numpy floats are
  accepted and converted), bytes are ``bytes``, ``topics`` is a ``tuple``;
* enums are coerced from their string value (``"running"`` ->
  ``MissionState.RUNNING``);
* fields the codec carries as float32 (positions, heading, depth, scores; see
  ``shared/codec.py`` for why) are *stored rounded to float32*. That keeps the
  invariant ``decode(encode(m)) == m`` exact for every valid message, so tests,
  dedup and logs can compare messages with ``==``. Times (``stamp_s``) stay
  float64: float32 would lose whole seconds after a few days.

Invalid values raise ``ValueError`` whose text names the field, e.g.
``"LabelRequest.cell_ix: expected int >= 0, got -3"``. The codec re-raises the
same text as :class:`~shared.errors.DecodeError` for bytes that arrive.

Invariants
----------
* All floats are finite (no NaN, no inf) -- so ``==`` and ``hash`` behave.
* All ints are in ``[0, 2**63 - 1]``.
* ``mission_id`` is 1-32 chars of ``[A-Za-z0-9_.-]`` starting with a letter,
  digit or ``_`` (it is also a Zenoh key chunk, a file name and a log column).
* Names (``operator``, ``node``, ``selector``) are 1-64 printable chars;
  ``MissionStatus.detail`` is 0-256 printable chars (newline and tab allowed).
* ``LabelRequest.jpeg`` is 2 B - 64 KiB and starts with the JPEG SOI marker, or is a
  WebP (``RIFF....WEBP``): the thumbnail codec chooses (vehicle/thumbnail.py); the
  field keeps its name so the wire stays as it was.
* ``Refinement.layer_data`` is 2 B - 64 KiB of JPEG or WebP; ``DetailRequest.layer`` and
  ``Refinement.layer`` are 1..:data:`LAYERS_MAX` (layer 0 is the LabelRequest's thumbnail).
* ``LabelRequest.topics`` (z) is ``None`` or 1-256 values, each in [0, 1].
"""

from __future__ import annotations

import enum
import math
import numbers
import re
import struct
from dataclasses import dataclass, fields
from typing import Any, Callable, ClassVar, NamedTuple

__all__ = [
    "MissionState",
    "CommandKind",
    "KNOWN_SELECTORS",
    "LabelRequest",
    "Label",
    "Ack",
    "Telemetry",
    "Heartbeat",
    "MissionStatus",
    "OperatorCommand",
    "DetailRequest",
    "Refinement",
    "Message",
    "MESSAGE_TYPES",
    "MESSAGE_TYPE_NAMES",
    "FieldSpec",
    "field_specs",
    "message_id",
    "ack_for",
    "check_mission_id",
    "MISSION_ID_MAX_CHARS",
    "NAME_MAX_CHARS",
    "DETAIL_MAX_CHARS",
    "JPEG_MAX_BYTES",
    "TOPICS_MAX_LEN",
    "INT_MAX",
    "FLOAT32_ABS_MAX",
    "LAYERS_MAX",
]


class MissionState(enum.StrEnum):
    """Where the vehicle's mission executive is."""

    IDLE = "idle"
    RUNNING = "running"
    PAUSED = "paused"
    HOLD = "hold"
    DONE = "done"
    ABORTED = "aborted"


class CommandKind(enum.StrEnum):
    """What the operator asks the vehicle to do."""

    START = "start"
    PAUSE = "pause"
    RESUME = "resume"
    ABORT = "abort"
    SET_SELECTOR = "set_selector"


#: Query selectors the vehicle implements (the paper's five): the one list of their names, which
#: vehicle.selectors, the study and its figures import.
KNOWN_SELECTORS: tuple[str, ...] = ("random", "uniform", "entropy", "infogain", "regret")

MISSION_ID_MAX_CHARS = 32
NAME_MAX_CHARS = 64
DETAIL_MAX_CHARS = 256
JPEG_MAX_BYTES = 64 * 1024
RGB_MAX_BYTES = 256 * 256 * 3
TOPICS_MAX_LEN = 256
LAYERS_MAX = 4  # refinements per image (shared.imagelayers.MAX_LAYERS)
IMAGE_ID_LAYERED_MAX = (2**63 - 1) // 16  # DetailRequest/Refinement: image_id * 16 + layer stays an int
INT_MAX = 2**63 - 1
#: float32-carried fields must be within this magnitude (float32 max is ~3.4e38).
#: A power of two, so it is exactly a float32 and rounding never crosses it.
FLOAT32_ABS_MAX = 2.0**100

_MISSION_ID_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,31}")
_F32 = struct.Struct(">f")


# --------------------------------------------------------------------------
# Field checks: each takes any object, returns the normalised value or raises
# ValueError with the problem (without the "Type.field: " prefix).
# --------------------------------------------------------------------------


def _show(value: Any) -> str:
    """A short, safe description of a bad value for an error message."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        b = bytes(value)
        head = b[:8].hex()
        return f"{type(value).__name__} of {len(b)} bytes ({head}{'...' if len(b) > 8 else ''})"
    if isinstance(value, bool) or value is None:
        return f"{type(value).__name__} {value!r}" if isinstance(value, bool) else "None"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        r = repr(value)
        return r if len(r) <= 48 else f"str {r[:48]}... ({len(value)} chars)"
    if isinstance(value, (list, tuple, dict)):
        return f"{type(value).__name__} of length {len(value)}"
    return type(value).__name__


def _is_numpy_bool(value: Any) -> bool:
    t = type(value)
    return t.__module__ == "numpy" and t.__name__ in ("bool_", "bool")  # numpy 1.x / 2.x


def check_int(value: Any) -> int:
    """int in [0, INT_MAX]; bool rejected; numpy integers converted."""
    if type(value) is not int:
        if isinstance(value, bool) or _is_numpy_bool(value) or not isinstance(value, numbers.Integral):
            raise ValueError(f"expected int >= 0, got {_show(value)}")
        value = int(value)
    if not 0 <= value <= INT_MAX:
        raise ValueError(f"expected int >= 0, got {value}" if value < 0 else f"expected int <= 2**63-1, got {value}")
    return value


def _to_float(value: Any, what: str) -> float:
    if type(value) is float:
        return value
    if isinstance(value, bool) or _is_numpy_bool(value) or not isinstance(value, numbers.Real):
        raise ValueError(f"expected {what}, got {_show(value)}")
    try:
        return float(value)
    except (OverflowError, ValueError, TypeError):
        raise ValueError(f"expected {what}, got {_show(value)}") from None


def check_f64(value: Any) -> float:
    """Finite float (carried as float64)."""
    v = _to_float(value, "finite float")
    if not math.isfinite(v):
        raise ValueError(f"expected finite float, got {v!r}")
    return v


def check_time(value: Any) -> float:
    """Finite float >= 0 (mission seconds, carried as float64)."""
    v = _to_float(value, "finite float >= 0")
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"expected finite float >= 0, got {v!r}")
    return v


def round_f32(v: float) -> float:
    """Nearest float32 value (as a Python float)."""
    return _F32.unpack(_F32.pack(v))[0]


def check_f32(value: Any) -> float:
    """Finite float with |x| <= FLOAT32_ABS_MAX, rounded to float32."""
    v = _to_float(value, "finite float")
    if not (math.isfinite(v) and -FLOAT32_ABS_MAX <= v <= FLOAT32_ABS_MAX):
        raise ValueError(f"expected finite float with |x| <= 2**100 (about 1.3e30), got {v!r}")
    return round_f32(v)


def check_bool(value: Any) -> bool:
    if type(value) is bool:
        return value
    if _is_numpy_bool(value):
        return bool(value)
    raise ValueError(f"expected bool, got {_show(value)}")


def check_mission_id(value: Any) -> str:
    """1-32 chars of [A-Za-z0-9_.-], first not '.' or '-'. Also used by shared.topics."""
    if not isinstance(value, str):
        raise ValueError(f"expected mission id str, got {_show(value)}")
    if not _MISSION_ID_RE.fullmatch(value):
        raise ValueError(
            f"expected 1-{MISSION_ID_MAX_CHARS} chars of letters, digits, '_', '.', '-' "
            f"(not starting with '.' or '-'), got {_show(value)}"
        )
    return str(value)


def _check_str(value: Any, *, min_chars: int, max_chars: int, multiline: bool) -> str:
    if not isinstance(value, str):
        raise ValueError(f"expected str, got {_show(value)}")
    n = len(value)
    if not min_chars <= n <= max_chars:
        raise ValueError(f"expected {min_chars}-{max_chars} chars, got {n}")
    probe = value.replace("\n", "").replace("\t", "") if multiline else value
    if not probe.isprintable():
        bad = next(c for c in probe if not c.isprintable())
        raise ValueError(f"expected printable text, got control or unprintable character {bad!r}")
    return str(value)


def check_name(value: Any) -> str:
    """1-64 printable chars (operator, node, selector names)."""
    return _check_str(value, min_chars=1, max_chars=NAME_MAX_CHARS, multiline=False)


def check_detail(value: Any) -> str:
    """0-256 printable chars, newline and tab allowed."""
    return _check_str(value, min_chars=0, max_chars=DETAIL_MAX_CHARS, multiline=True)


def check_jpeg(value: Any) -> bytes:
    """A thumbnail: JPEG (SOI marker ffd8) or WebP (RIFF....WEBP), at most 64 KiB."""
    if not isinstance(value, (bytes, bytearray, memoryview)):
        raise ValueError(f"expected JPEG bytes, got {_show(value)}")
    b = bytes(value)
    if len(b) > JPEG_MAX_BYTES:
        raise ValueError(f"expected at most {JPEG_MAX_BYTES} bytes, got {len(b)}")
    if not (b.startswith(b"\xff\xd8") or (len(b) >= 12 and b[:4] == b"RIFF" and b[8:12] == b"WEBP")):
        raise ValueError(
            f"expected JPEG bytes starting with the SOI marker ffd8 (or a RIFF WEBP image), got {_show(b)}"
        )
    return b


def check_layer(value: Any) -> int:
    """A refinement layer number, 1..LAYERS_MAX."""
    v = check_int(value)
    if not 1 <= v <= LAYERS_MAX:
        raise ValueError(f"expected a layer number 1-{LAYERS_MAX}, got {v}")
    return v


def check_bytes_budget(value: Any) -> int:
    """A byte budget for one refinement layer: 64..JPEG_MAX_BYTES."""
    v = check_int(value)
    if not 64 <= v <= JPEG_MAX_BYTES:
        raise ValueError(f"expected a byte budget of 64-{JPEG_MAX_BYTES}, got {v}")
    return v


def check_rgb(value: Any) -> bytes:
    if not isinstance(value, (bytes, bytearray, memoryview)):
        raise ValueError(f"expected raw RGB bytes, got {_show(value)}")
    b = bytes(value)
    if len(b) > RGB_MAX_BYTES:
        raise ValueError(f"expected at most {RGB_MAX_BYTES} bytes, got {len(b)}")
    return b


def check_topics(value: Any) -> tuple[float, ...]:
    """1-256 floats, each in [0, 1], rounded to float32; lists and numpy arrays accepted."""
    if isinstance(value, (str, bytes, bytearray, memoryview)):
        raise ValueError(f"expected a sequence of floats in [0, 1], got {_show(value)}")
    if not isinstance(value, (list, tuple)):
        tolist = getattr(value, "tolist", None)  # numpy arrays, without importing numpy
        if not callable(tolist):
            raise ValueError(f"expected a sequence of floats in [0, 1], got {_show(value)}")
        value = tolist()
        if not isinstance(value, list):
            raise ValueError("expected a 1-D sequence of floats in [0, 1], got a scalar")
    if not 1 <= len(value) <= TOPICS_MAX_LEN:
        raise ValueError(f"expected 1-{TOPICS_MAX_LEN} values, got {len(value)}")
    out = []
    for i, x in enumerate(value):
        try:
            v = _to_float(x, "float in [0, 1]")
        except ValueError as exc:
            raise ValueError(f"[{i}]: {exc}") from None
        if not 0.0 <= v <= 1.0:  # also rejects NaN
            raise ValueError(f"[{i}]: expected float in [0, 1], got {v!r}")
        out.append(round_f32(v))
    return tuple(out)


def check_selector(value: Any) -> str:
    if not isinstance(value, str) or value not in KNOWN_SELECTORS:
        raise ValueError(f"expected one of {', '.join(KNOWN_SELECTORS)}, got {_show(value)}")
    return str(value)


def _check_enum(cls: type[enum.StrEnum]) -> Callable[[Any], Any]:
    def check(value: Any) -> Any:
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            try:
                return cls(value)
            except ValueError:
                pass
        raise ValueError(f"expected a {cls.__name__} ({', '.join(m.value for m in cls)}), got {_show(value)}")

    check.__name__ = f"check_{cls.__name__}"
    return check


def check_type_name(value: Any) -> str:
    if not isinstance(value, str) or value not in MESSAGE_TYPE_NAMES:
        raise ValueError(f"expected a message type name ({', '.join(MESSAGE_TYPE_NAMES)}), got {_show(value)}")
    return str(value)


class FieldSpec(NamedTuple):
    """How one field is checked and carried.

    ``wire`` tells the codec the encoding: ``"uint"``, ``"f64"``, ``"f32"``,
    ``"str"``, ``"bin"``, ``"bool"``, ``"f32_array"``, ``"enum"``, ``"type_tag"``.
    """

    name: str
    check: Callable[[Any], Any]
    wire: str
    optional: bool = False
    enum: type[enum.StrEnum] | None = None


def _spec(
    name: str,
    check: Callable[[Any], Any],
    wire: str,
    *,
    optional: bool = False,
    enum_cls: type[enum.StrEnum] | None = None,
) -> FieldSpec:
    return FieldSpec(name, check, wire, optional, enum_cls)


_MISSION = lambda: _spec("mission_id", check_mission_id, "str")  # noqa: E731
_STAMP = lambda: _spec("stamp_s", check_time, "f64")  # noqa: E731


class _Validated:
    """Mixin: ``__post_init__`` runs every field's check and stores the normalised value."""

    __slots__ = ()
    _SPECS: ClassVar[tuple[FieldSpec, ...]]

    def __post_init__(self) -> None:
        cls = type(self).__name__
        for spec in self._SPECS:
            value = getattr(self, spec.name)
            if value is None and spec.optional:
                continue
            try:
                normalised = spec.check(value)
            except ValueError as exc:
                text = str(exc)  # "[3]: ..." problems index into the field
                sep = "" if text.startswith("[") else ": "
                raise ValueError(f"{cls}.{spec.name}{sep}{text}") from None
            if normalised is not value:
                object.__setattr__(self, spec.name, normalised)
        self._check_together()

    def _check_together(self) -> None:
        """Cross-field rules; overridden where there are any."""


# --------------------------------------------------------------------------
# The messages. Field order is the wire order: append new fields at the end
# and bump SCHEMA_VERSION in shared/codec.py.
# --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class LabelRequest(_Validated):
    """Vehicle -> topside: please label this image (a JPEG thumbnail), and why it was chosen.

    ``north_m``/``east_m`` locate the image in the mission frame, ``cell_ix``/
    ``cell_iy`` the map cell; ``topics`` is the image's topic distribution z
    (optional, to save bytes); ``selector`` names the query strategy, ``utility``
    is the score it ranked by and ``rank_of`` how many candidates it beat.
    """

    mission_id: str
    image_id: int
    stamp_s: float
    north_m: float
    east_m: float
    cell_ix: int
    cell_iy: int
    jpeg: bytes
    topics: tuple[float, ...] | None = None
    selector: str
    utility: float | None = None
    rank_of: int | None = None

    _SPECS: ClassVar[tuple[FieldSpec, ...]] = (
        _MISSION(),
        _spec("image_id", check_int, "uint"),
        _STAMP(),
        _spec("north_m", check_f32, "f32"),
        _spec("east_m", check_f32, "f32"),
        _spec("cell_ix", check_int, "uint"),
        _spec("cell_iy", check_int, "uint"),
        _spec("jpeg", check_jpeg, "bin"),
        _spec("topics", check_topics, "f32_array", optional=True),
        _spec("selector", check_name, "str"),
        _spec("utility", check_f32, "f32", optional=True),
        _spec("rank_of", check_int, "uint", optional=True),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class Label(_Validated):
    """Topside -> vehicle: the operator's verdict on image ``image_id``."""

    mission_id: str
    image_id: int
    interesting: bool
    operator: str
    stamp_s: float

    _SPECS: ClassVar[tuple[FieldSpec, ...]] = (
        _MISSION(),
        _spec("image_id", check_int, "uint"),
        _spec("interesting", check_bool, "bool"),
        _spec("operator", check_name, "str"),
        _STAMP(),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class Ack(_Validated):
    """Either way: message ``acked_type`` (a type name, e.g. ``"Label"``) with id ``acked_id`` arrived.

    The id is the type's own id field (see :func:`message_id`); build one with
    :func:`ack_for`.
    """

    mission_id: str
    acked_type: str
    acked_id: int
    stamp_s: float

    _SPECS: ClassVar[tuple[FieldSpec, ...]] = (
        _MISSION(),
        _spec("acked_type", check_type_name, "type_tag"),
        _spec("acked_id", check_int, "uint"),
        _STAMP(),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class Telemetry(_Validated):
    """Vehicle -> topside: where the vehicle is and how the mission is going.

    ``reward_collected`` counts interesting images seen so far (known from
    labels), ``reward_estimated`` is the model's expected count; ``labels_known``
    the labels received, ``queries_pending`` the label requests not yet answered,
    ``queue_depth`` the messages waiting in the link queue.
    """

    mission_id: str
    stamp_s: float
    north_m: float
    east_m: float
    depth_m: float
    heading_rad: float
    mission_step: int
    reward_collected: int
    reward_estimated: float
    labels_known: int
    queries_pending: int
    queue_depth: int
    state: MissionState
    autopilot_ok: bool

    _SPECS: ClassVar[tuple[FieldSpec, ...]] = (
        _MISSION(),
        _STAMP(),
        _spec("north_m", check_f32, "f32"),
        _spec("east_m", check_f32, "f32"),
        _spec("depth_m", check_f32, "f32"),
        _spec("heading_rad", check_f32, "f32"),
        _spec("mission_step", check_int, "uint"),
        _spec("reward_collected", check_int, "uint"),
        _spec("reward_estimated", check_f32, "f32"),
        _spec("labels_known", check_int, "uint"),
        _spec("queries_pending", check_int, "uint"),
        _spec("queue_depth", check_int, "uint"),
        _spec("state", _check_enum(MissionState), "enum", enum_cls=MissionState),
        _spec("autopilot_ok", check_bool, "bool"),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class Heartbeat(_Validated):
    """Either way: node ``node`` is alive; ``seq`` counts up from 0 per node run."""

    mission_id: str
    node: str
    stamp_s: float
    seq: int

    _SPECS: ClassVar[tuple[FieldSpec, ...]] = (
        _MISSION(),
        _spec("node", check_name, "str"),
        _STAMP(),
        _spec("seq", check_int, "uint"),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionStatus(_Validated):
    """Vehicle -> topside: the executive changed state (or reports it), with a human-readable detail."""

    mission_id: str
    stamp_s: float
    state: MissionState
    step: int
    detail: str = ""

    _SPECS: ClassVar[tuple[FieldSpec, ...]] = (
        _MISSION(),
        _STAMP(),
        _spec("state", _check_enum(MissionState), "enum", enum_cls=MissionState),
        _spec("step", check_int, "uint"),
        _spec("detail", check_detail, "str"),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class OperatorCommand(_Validated):
    """Topside -> vehicle: start, pause, resume, abort, or switch query selector.

    ``selector`` is required for ``SET_SELECTOR`` (one of :data:`KNOWN_SELECTORS`)
    and must be ``None`` otherwise. ``command_id`` is unique per mission so the
    vehicle can ack and de-duplicate.
    """

    mission_id: str
    command_id: int
    stamp_s: float
    command: CommandKind
    selector: str | None = None

    _SPECS: ClassVar[tuple[FieldSpec, ...]] = (
        _MISSION(),
        _spec("command_id", check_int, "uint"),
        _STAMP(),
        _spec("command", _check_enum(CommandKind), "enum", enum_cls=CommandKind),
        _spec("selector", check_selector, "str", optional=True),
    )

    def _check_together(self) -> None:
        if self.command is CommandKind.SET_SELECTOR and self.selector is None:
            raise ValueError(
                f"OperatorCommand.selector: required for command set_selector (one of {', '.join(KNOWN_SELECTORS)})"
            )
        if self.command is not CommandKind.SET_SELECTOR and self.selector is not None:
            raise ValueError(
                f"OperatorCommand.selector: must be None unless command is "
                f"set_selector, got {self.selector!r} with command {self.command.value}"
            )


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraImage(_Validated):
    """Onboard only (camera -> vehicle process, never over the link): the full image at a pose.

    ``rgb`` is ``height_px * width_px * 3`` bytes, row-major, 8 bits per channel.

    Where it was taken: with ``posed`` True, ``north_m`` ... ``heading_rad`` are the pose
    the image was taken at (the simulator knows it). A real camera (``corobot camera``)
    does not know the pose: it sends ``posed`` False, zeros there, and ``age_s``, the
    mission seconds from the moment the image was taken to the moment of the reply,
    measured on the camera's own clock, so the vehicle places the image from its own
    pose history (:mod:`vehicle.camera.pose`) without the two processes' clocks having
    to agree. ``offset_forward_m``/``offset_right_m``: where the camera sits on the vehicle
    (body frame, from the point the autopilot reports), applied when placing an unposed image.
    ``stamp_s`` is the time of taking on the camera's clock (informational).
    ``meta``: a JSON object of at most 256 chars (source, exposure_s, iso, f_number,
    sharpness, time_from ...) kept in the vehicle's record, or "".
    """

    mission_id: str
    image_id: int
    stamp_s: float
    north_m: float
    east_m: float
    depth_m: float
    heading_rad: float
    width_px: int
    height_px: int
    rgb: bytes
    age_s: float = 0.0
    posed: bool = True
    offset_forward_m: float = 0.0
    offset_right_m: float = 0.0
    meta: str = ""

    _SPECS: ClassVar[tuple[FieldSpec, ...]] = (
        _MISSION(),
        _spec("image_id", check_int, "uint"),
        _STAMP(),
        _spec("north_m", check_f32, "f32"),
        _spec("east_m", check_f32, "f32"),
        _spec("depth_m", check_f32, "f32"),
        _spec("heading_rad", check_f32, "f32"),
        _spec("width_px", check_int, "uint"),
        _spec("height_px", check_int, "uint"),
        _spec("rgb", check_rgb, "bin"),
        _spec("age_s", check_time, "f64"),
        _spec("posed", check_bool, "bool"),
        _spec("offset_forward_m", check_f32, "f32"),
        _spec("offset_right_m", check_f32, "f32"),
        _spec("meta", check_detail, "str"),
    )

    def _check_together(self) -> None:
        if len(self.rgb) != self.width_px * self.height_px * 3:
            raise ValueError(
                f"CameraImage.rgb: expected {self.width_px}x{self.height_px}x3 = "
                f"{self.width_px * self.height_px * 3} bytes, got {len(self.rgb)}"
            )


@dataclass(frozen=True, slots=True, kw_only=True)
class DetailRequest(_Validated):
    """Topside -> vehicle: "more detail of image ``image_id``": send refinement ``layer``.

    The station has layers ``0 .. layer-1`` of the image (0 is the request's
    thumbnail); ``max_bytes`` bounds the layer's encoded size. It changes what
    the vehicle sends, so it is authenticated like a label. ``request_id`` is
    ``image_id * 16 + layer``: one id per (image, layer), so a resend is
    recognised (:func:`detail_request_id`).
    """

    mission_id: str
    image_id: int
    layer: int
    max_bytes: int
    stamp_s: float

    _SPECS: ClassVar[tuple[FieldSpec, ...]] = (
        _MISSION(),
        _spec("image_id", check_int, "uint"),
        _spec("layer", check_layer, "uint"),
        _spec("max_bytes", check_bytes_budget, "uint"),
        _STAMP(),
    )

    def _check_together(self) -> None:
        _check_layered_id(type(self).__name__, self.image_id)

    @property
    def request_id(self) -> int:
        return detail_request_id(self.image_id, self.layer)


def _check_layered_id(cls: str, image_id: int) -> None:
    if image_id > IMAGE_ID_LAYERED_MAX:
        raise ValueError(
            f"{cls}.image_id: expected int <= (2**63-1) // 16 (its request id is image_id * 16 + layer), got {image_id}"
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class Refinement(_Validated):
    """Vehicle -> topside: refinement layer ``layer`` of image ``image_id`` (see shared/imagelayers.py).

    ``layer_data`` is a residual image (JPEG or WebP) coded against layers
    ``0 .. layer-1``; ``width_px`` x ``height_px`` is the picture's size once it
    is applied. It means nothing on its own: applied to another image, or
    out of order, it makes garbage, so the station applies it only on top of
    exactly the layers before it.
    """

    mission_id: str
    image_id: int
    layer: int
    stamp_s: float
    width_px: int
    height_px: int
    layer_data: bytes

    _SPECS: ClassVar[tuple[FieldSpec, ...]] = (
        _MISSION(),
        _spec("image_id", check_int, "uint"),
        _spec("layer", check_layer, "uint"),
        _STAMP(),
        _spec("width_px", check_int, "uint"),
        _spec("height_px", check_int, "uint"),
        _spec("layer_data", check_jpeg, "bin"),
    )

    def _check_together(self) -> None:
        _check_layered_id(type(self).__name__, self.image_id)
        if not (1 <= self.width_px <= 1024 and 1 <= self.height_px <= 1024):
            raise ValueError(
                f"Refinement.width_px: expected a picture of 1-1024 px a side, got {self.width_px}x{self.height_px}"
            )

    @property
    def request_id(self) -> int:
        return detail_request_id(self.image_id, self.layer)


def detail_request_id(image_id: int, layer: int) -> int:
    """The id an (image, layer) pair's DetailRequest and Refinement share: ``image_id * 16 + layer``."""
    return image_id * 16 + layer


Message = (
    LabelRequest
    | Label
    | Ack
    | Telemetry
    | Heartbeat
    | MissionStatus
    | OperatorCommand
    | CameraImage
    | DetailRequest
    | Refinement
)

#: Every message type, in type-tag order (see shared/codec.py TYPE_TAGS).
MESSAGE_TYPES: tuple[type, ...] = (
    LabelRequest,
    Label,
    Ack,
    Telemetry,
    Heartbeat,
    MissionStatus,
    OperatorCommand,
    CameraImage,
    DetailRequest,
    Refinement,
)
MESSAGE_TYPE_NAMES: tuple[str, ...] = tuple(t.__name__ for t in MESSAGE_TYPES)

_ID_FIELD = {
    LabelRequest: "image_id",
    Label: "image_id",
    Ack: "acked_id",
    Telemetry: "mission_step",
    Heartbeat: "seq",
    MissionStatus: "step",
    OperatorCommand: "command_id",
    CameraImage: "image_id",
    DetailRequest: "request_id",
    Refinement: "request_id",
}


def field_specs(cls: type[_Validated]) -> tuple[FieldSpec, ...]:
    """The checks and wire encodings of a message type's fields, in wire order."""
    return cls._SPECS


for _t in MESSAGE_TYPES:  # the spec tables must mirror the dataclass fields exactly
    assert tuple(s.name for s in field_specs(_t)) == tuple(f.name for f in fields(_t)), _t


def message_id(msg: Message) -> int:
    """The id an :class:`Ack` refers to: image_id, command_id, seq, step or mission_step."""
    return getattr(msg, _ID_FIELD[type(msg)])


def ack_for(msg: Message, *, stamp_s: float) -> Ack:
    """The :class:`Ack` that acknowledges ``msg``."""
    return Ack(mission_id=msg.mission_id, acked_type=type(msg).__name__, acked_id=message_id(msg), stamp_s=stamp_s)
