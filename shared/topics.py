"""Zenoh key expressions: the only place topic strings are spelled.

Scheme
------
Every key starts with ``corobot/<mission_id>/`` so two missions on one network
never see each other's traffic (subscribe to ``corobot/<mission_id>/**`` and you
get exactly one mission). Then::

    corobot/<m>/vehicle/out/<kind>     vehicle  -> relay    (published by the vehicle process)
    corobot/<m>/topside/in/<kind>      relay    -> topside  (the same message after the link)
    corobot/<m>/topside/out/<kind>     topside  -> relay    (published by the operator station)
    corobot/<m>/vehicle/in/<kind>      relay    -> vehicle  (the same message after the link)
    corobot/<m>/onboard/camera/image   onboard only, never crosses the link
    corobot/<m>/onboard/camera/request
    corobot/<m>/link/stats             the relay's counters (JSON), local diagnostics

The side is the process at that end; ``out``/``in`` is the hop. A message goes
``<src>/out/<kind>`` -> (link relay: shaping, loss, delay) -> ``<dst>/in/<kind>``
with the same kind: see :func:`relay_destination`. The vehicle never subscribes
to ``topside/out`` (that would bypass the link), and the relay subscribes only to
``*/out/*``, so no message can be relayed twice.

Kinds and which way they go (:data:`VEHICLE_TO_TOPSIDE`, :data:`TOPSIDE_TO_VEHICLE`):
``label_request``, ``telemetry``, ``status``, ``refinement`` go up; ``label``,
``command``, ``detail_request`` go down; ``ack`` and ``heartbeat`` go both ways. Asking for a key that sends a kind
the wrong way raises ValueError -- that is a wiring bug, not a feature.

Mission ids are 1-32 chars of ``[A-Za-z0-9_.-]``, not starting with ``.`` or
``-`` (no ``/ * $ ? #`` or spaces, which would change a key expression's
meaning); the rule is :func:`shared.messages.check_mission_id`, shared with the
messages' ``mission_id`` field.
"""

from __future__ import annotations

import enum
from typing import Any, NamedTuple

from corobot.shared.messages import (
    Ack,
    DetailRequest,
    Heartbeat,
    Label,
    LabelRequest,
    MissionStatus,
    OperatorCommand,
    Refinement,
    Telemetry,
    check_mission_id,
)

__all__ = [
    "ROOT",
    "ALL_MISSIONS",
    "VEHICLE",
    "TOPSIDE",
    "ONBOARD",
    "OUT",
    "IN",
    "Kind",
    "LABEL_REQUEST",
    "LABEL",
    "ACK",
    "TELEMETRY",
    "HEARTBEAT",
    "STATUS",
    "COMMAND",
    "DETAIL_REQUEST",
    "REFINEMENT",
    "VEHICLE_TO_TOPSIDE",
    "TOPSIDE_TO_VEHICLE",
    "KIND_OF_TYPE",
    "CAMERA_IMAGE",
    "CAMERA_REQUEST",
    "vehicle_out",
    "topside_in",
    "topside_out",
    "vehicle_in",
    "vehicle_out_all",
    "topside_in_all",
    "topside_out_all",
    "vehicle_in_all",
    "vehicle_out_for",
    "topside_out_for",
    "onboard_camera_image",
    "onboard_camera_request",
    "onboard_all",
    "link_stats",
    "topside_run",
    "mission_all",
    "kind_of",
    "relay_destination",
    "ParsedKey",
    "parse",
    "validate_mission_id",
]

ROOT = "corobot"
#: Every corobot key of every mission (recorders, debugging).
ALL_MISSIONS = f"{ROOT}/**"

VEHICLE = "vehicle"
TOPSIDE = "topside"
ONBOARD = "onboard"
OUT = "out"
IN = "in"


class Kind(enum.StrEnum):
    """The last chunk of a cross-link key: what kind of message it carries."""

    LABEL_REQUEST = "label_request"
    LABEL = "label"
    ACK = "ack"
    TELEMETRY = "telemetry"
    HEARTBEAT = "heartbeat"
    STATUS = "status"
    COMMAND = "command"
    DETAIL_REQUEST = "detail_request"
    REFINEMENT = "refinement"


LABEL_REQUEST = Kind.LABEL_REQUEST
LABEL = Kind.LABEL
ACK = Kind.ACK
TELEMETRY = Kind.TELEMETRY
HEARTBEAT = Kind.HEARTBEAT
STATUS = Kind.STATUS
COMMAND = Kind.COMMAND
DETAIL_REQUEST = Kind.DETAIL_REQUEST  # "more detail of this image, please" (topside -> vehicle)
REFINEMENT = Kind.REFINEMENT  # the further bytes of an image (vehicle -> topside)

VEHICLE_TO_TOPSIDE: frozenset[Kind] = frozenset({LABEL_REQUEST, TELEMETRY, STATUS, ACK, HEARTBEAT, REFINEMENT})
TOPSIDE_TO_VEHICLE: frozenset[Kind] = frozenset({LABEL, COMMAND, ACK, HEARTBEAT, DETAIL_REQUEST})

#: Which kind (key) carries each message type.
KIND_OF_TYPE: dict[type, Kind] = {
    LabelRequest: LABEL_REQUEST,
    Label: LABEL,
    Ack: ACK,
    Telemetry: TELEMETRY,
    Heartbeat: HEARTBEAT,
    MissionStatus: STATUS,
    OperatorCommand: COMMAND,
    DetailRequest: DETAIL_REQUEST,
    Refinement: REFINEMENT,
}

#: Onboard-only kinds (two chunks: ``camera/image``).
CAMERA_IMAGE = "camera/image"
CAMERA_REQUEST = "camera/request"
_ONBOARD_KINDS = (CAMERA_IMAGE, CAMERA_REQUEST)

# side -> which kinds that side's out (and the other side's in) may carry
_UPLINK = {VEHICLE: VEHICLE_TO_TOPSIDE, TOPSIDE: TOPSIDE_TO_VEHICLE}
_OTHER = {VEHICLE: TOPSIDE, TOPSIDE: VEHICLE}


def validate_mission_id(mission_id: Any) -> str:
    """Return ``mission_id`` if it is a valid key chunk, else raise ValueError saying why."""
    try:
        return check_mission_id(mission_id)
    except ValueError as exc:
        raise ValueError(f"mission id: {exc}") from None


def _kind(kind: Any) -> Kind:
    if isinstance(kind, Kind):
        return kind
    try:
        return Kind(kind)
    except ValueError:
        raise ValueError(f"unknown message kind {kind!r} (known: {', '.join(k.value for k in Kind)})") from None


def _key(mission_id: str, sender: str, side: str, direction: str, kind: Any) -> str:
    m = validate_mission_id(mission_id)
    k = _kind(kind)
    allowed = _UPLINK[sender]
    if k not in allowed:
        raise ValueError(
            f"kind {k.value!r} does not go {sender} -> {_OTHER[sender]} "
            f"({sender}->{_OTHER[sender]} kinds: {', '.join(sorted(allowed))})"
        )
    return f"{ROOT}/{m}/{side}/{direction}/{k.value}"


def vehicle_out(mission_id: str, kind: Kind | str) -> str:
    """``corobot/<m>/vehicle/out/<kind>``: the vehicle publishes here; the relay listens."""
    return _key(mission_id, VEHICLE, VEHICLE, OUT, kind)


def topside_in(mission_id: str, kind: Kind | str) -> str:
    """``corobot/<m>/topside/in/<kind>``: the relay delivers vehicle messages here; topside listens."""
    return _key(mission_id, VEHICLE, TOPSIDE, IN, kind)


def topside_out(mission_id: str, kind: Kind | str) -> str:
    """``corobot/<m>/topside/out/<kind>``: the topside publishes here; the relay listens."""
    return _key(mission_id, TOPSIDE, TOPSIDE, OUT, kind)


def vehicle_in(mission_id: str, kind: Kind | str) -> str:
    """``corobot/<m>/vehicle/in/<kind>``: the relay delivers topside messages here; the vehicle listens."""
    return _key(mission_id, TOPSIDE, VEHICLE, IN, kind)


def _all(mission_id: str, side: str, direction: str) -> str:
    return f"{ROOT}/{validate_mission_id(mission_id)}/{side}/{direction}/*"


def vehicle_out_all(mission_id: str) -> str:
    """``corobot/<m>/vehicle/out/*`` (the relay's uplink subscription)."""
    return _all(mission_id, VEHICLE, OUT)


def topside_in_all(mission_id: str) -> str:
    """``corobot/<m>/topside/in/*`` (everything the topside receives)."""
    return _all(mission_id, TOPSIDE, IN)


def topside_out_all(mission_id: str) -> str:
    """``corobot/<m>/topside/out/*`` (the relay's downlink subscription)."""
    return _all(mission_id, TOPSIDE, OUT)


def vehicle_in_all(mission_id: str) -> str:
    """``corobot/<m>/vehicle/in/*`` (everything the vehicle receives)."""
    return _all(mission_id, VEHICLE, IN)


def kind_of(msg_or_type: Any) -> Kind:
    """The kind (key suffix) that carries a message or message type."""
    cls = msg_or_type if isinstance(msg_or_type, type) else type(msg_or_type)
    try:
        return KIND_OF_TYPE[cls]
    except KeyError:
        raise TypeError(
            f"no topic kind for {cls.__name__} (known: {', '.join(t.__name__ for t in KIND_OF_TYPE)})"
        ) from None


def vehicle_out_for(msg: Any) -> str:
    """The key the vehicle publishes ``msg`` on: ``vehicle_out(msg.mission_id, kind_of(msg))``."""
    return vehicle_out(msg.mission_id, kind_of(msg))


def topside_out_for(msg: Any) -> str:
    """The key the topside publishes ``msg`` on: ``topside_out(msg.mission_id, kind_of(msg))``."""
    return topside_out(msg.mission_id, kind_of(msg))


def onboard_camera_image(mission_id: str) -> str:
    """``corobot/<m>/onboard/camera/image``: rendered/captured images, onboard only."""
    return f"{ROOT}/{validate_mission_id(mission_id)}/{ONBOARD}/{CAMERA_IMAGE}"


def onboard_camera_request(mission_id: str) -> str:
    """``corobot/<m>/onboard/camera/request``: the executive asks the camera for an image."""
    return f"{ROOT}/{validate_mission_id(mission_id)}/{ONBOARD}/{CAMERA_REQUEST}"


def onboard_all(mission_id: str) -> str:
    """``corobot/<m>/onboard/**``."""
    return f"{ROOT}/{validate_mission_id(mission_id)}/{ONBOARD}/**"


def link_stats(mission_id: str) -> str:
    """``corobot/<m>/link/stats``: the relay's counters as JSON, local diagnostics (never shaped)."""
    return f"{ROOT}/{validate_mission_id(mission_id)}/link/stats"


def topside_run(mission_id: str) -> str:
    """``corobot/<m>/topside/run``: the station's queryable telling ``corobot command`` the run (topside network
    only; outside ``topside/out/**``, so the relay never carries it). See shared/secure_port.py."""
    return f"{ROOT}/{validate_mission_id(mission_id)}/{TOPSIDE}/run"


def mission_all(mission_id: str) -> str:
    """``corobot/<m>/**``: every key of one mission (recorders, monitors)."""
    return f"{ROOT}/{validate_mission_id(mission_id)}/**"


class ParsedKey(NamedTuple):
    """A corobot key taken apart. Onboard keys have ``direction=None`` and kind ``camera/...``."""

    mission_id: str
    side: str  # "vehicle", "topside" or "onboard"
    direction: str | None  # "out", "in", or None for onboard keys
    kind: str  # a Kind value, or CAMERA_IMAGE / CAMERA_REQUEST


def parse(key: Any) -> ParsedKey:
    """Take a concrete corobot key apart; ValueError (saying why) for any other string.

    Wildcards are not keys and are rejected. Kinds are checked against their
    direction, so ``corobot/m/vehicle/out/label`` is rejected too.
    """
    if not isinstance(key, str):
        raise ValueError(f"expected a key expression str, got {type(key).__name__}")
    parts = str(key).split("/")
    if len(parts) < 2 or parts[0] != ROOT:
        raise ValueError(f"not a corobot key (must start with '{ROOT}/<mission>/'): {key!r}")
    if len(parts) != 5:
        raise ValueError(
            f"not a corobot key (expected {ROOT}/<mission>/<side>/<direction>/<kind>, got {len(parts)} chunks): {key!r}"
        )
    _, mission, side, middle, last = parts
    try:
        validate_mission_id(mission)
    except ValueError as exc:
        raise ValueError(f"{exc} in key {key!r}") from None
    if side == ONBOARD:
        kind = f"{middle}/{last}"
        if kind not in _ONBOARD_KINDS:
            raise ValueError(f"unknown onboard key {kind!r} (known: {', '.join(_ONBOARD_KINDS)}) in key {key!r}")
        return ParsedKey(mission, ONBOARD, None, kind)
    if side not in (VEHICLE, TOPSIDE):
        raise ValueError(f"unknown side {side!r} (known: {VEHICLE}, {TOPSIDE}, {ONBOARD}) in key {key!r}")
    if middle not in (OUT, IN):
        raise ValueError(f"unknown direction {middle!r} (known: {OUT}, {IN}) in key {key!r}")
    builder = {
        (VEHICLE, OUT): vehicle_out,
        (TOPSIDE, IN): topside_in,
        (TOPSIDE, OUT): topside_out,
        (VEHICLE, IN): vehicle_in,
    }[(side, middle)]
    try:
        builder(mission, last)  # validates the kind and its direction
    except ValueError as exc:
        raise ValueError(f"{exc} in key {key!r}") from None
    return ParsedKey(mission, side, middle, Kind(last))


def relay_destination(key: str) -> str:
    """Where the link relay republishes a message heard on ``key``.

    ``corobot/<m>/vehicle/out/<k>`` -> ``corobot/<m>/topside/in/<k>`` and
    ``corobot/<m>/topside/out/<k>`` -> ``corobot/<m>/vehicle/in/<k>``;
    ValueError for any other key (in keys, onboard keys, foreign keys).
    """
    p = parse(key)
    if p.direction != OUT:
        raise ValueError(f"only */out/* keys are relayed, got {key!r}")
    if p.side == VEHICLE:
        return topside_in(p.mission_id, p.kind)
    return vehicle_in(p.mission_id, p.kind)
