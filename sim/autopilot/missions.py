"""Autopilot side of the MAVLink mission protocol (upload, download, clear), sans I/O.

Theory of operation
-------------------
:class:`MissionProtocol` stores three independent item lists, one per
``MAV_MISSION_TYPE`` (MISSION, FENCE, RALLY), and runs at most one upload
transaction at a time. It is fed decoded messages with ``on_message(msg, now)``
and polled with ``poll(now)``; both return the messages to send. It never
reads a clock or touches a socket.

Upload (GCS -> vehicle), as mavlink.io specifies::

    GCS  MISSION_COUNT(n)        -> vehicle
         MISSION_REQUEST_INT(0)  <-
         MISSION_ITEM_INT(0)     ->
         ...                        (one request per item, in order)
         MISSION_ACK(ACCEPTED)   <-   after item n-1; the new list replaces the old atomically

* ``n == 0`` clears that list and is acknowledged at once.
* The vehicle drives the transfer: if the requested item does not arrive
  within ``item_timeout_s`` the request is sent again, up to ``max_retries``
  times; then the upload is abandoned with ``MISSION_ACK(OPERATION_CANCELLED)``
  and the old list is kept.
* An item with a lower seq than expected (a duplicate crossing our next
  request) is ignored; one with a higher seq makes us re-request the expected
  one at once. A duplicate of the last item after completion is re-acked (the
  GCS lost our ACK).
* An item that cannot be executed aborts the upload with the specific error
  (``MAV_MISSION_UNSUPPORTED`` for commands, ``MAV_MISSION_UNSUPPORTED_FRAME``
  for frames, ``MAV_MISSION_INVALID_PARAM5_X`` / ``PARAM6_Y`` for bad
  coordinates). A second uploader while one is in progress gets ``DENIED``; a
  new MISSION_COUNT from the same uploader restarts the transfer. A MISSION_ACK
  from the uploader cancels it.
* Legacy MISSION_ITEM (float coordinates) is accepted too.
* MISSION holds NAV_WAYPOINT and DO_CHANGE_SPEED (what MAVSDK's Mission plugin
  adds for an item's ``speed_m_s``); a DO item has no position, so its frame
  and x / y / z are not checked.

Download (vehicle -> GCS) is served statelessly: MISSION_REQUEST_LIST gets
MISSION_COUNT, each MISSION_REQUEST_INT (or legacy MISSION_REQUEST) gets the
item (MISSION_ITEM_INT or MISSION_ITEM), an out-of-range seq gets
``MISSION_ACK(INVALID_SEQUENCE)``. The GCS owns the retries, as the protocol
says; the final MISSION_ACK from the GCS needs no answer.

MISSION_CLEAR_ALL clears one list, or all three for ``MAV_MISSION_TYPE_ALL``.

Invariants: a stored list is always complete (never a partial upload); each
list's ``revision`` increases on every change, so the executor can notice a
new plan.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

log = logging.getLogger(__name__)

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY
ALL = mavlink.MAV_MISSION_TYPE_ALL
TYPES = (MISSION, FENCE, RALLY)
MAX_ITEMS = 500

GLOBAL_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}
LOCAL_FRAMES = {mavlink.MAV_FRAME_LOCAL_NED}
SUPPORTED_FRAMES = GLOBAL_FRAMES | LOCAL_FRAMES

#: Mission items without a position, executed the moment they become current.
DO_COMMANDS = {mavlink.MAV_CMD_DO_CHANGE_SPEED}

SUPPORTED_COMMANDS = {
    MISSION: {mavlink.MAV_CMD_NAV_WAYPOINT} | DO_COMMANDS,
    FENCE: {
        mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT,
        mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    },
    RALLY: {mavlink.MAV_CMD_NAV_RALLY_POINT},
}


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionItem:
    """One stored item in MISSION_ITEM_INT form: global x/y in degE7, local x/y in m*1e4."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MISSION

    @classmethod
    def from_msg(cls, msg: Any) -> "MissionItem":
        """From a decoded MISSION_ITEM_INT or (legacy, float) MISSION_ITEM."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            if not (math.isfinite(x) and math.isfinite(y)):
                x, y = 2**31, 2**31  # forces an INVALID_PARAM error below
            elif msg.frame in LOCAL_FRAMES:
                x, y = round(x * 1e4), round(y * 1e4)
            else:
                x, y = round(x * 1e7), round(y * 1e7)
        return cls(
            seq=msg.seq,
            frame=msg.frame,
            command=msg.command,
            current=msg.current,
            autocontinue=msg.autocontinue,
            param1=msg.param1,
            param2=msg.param2,
            param3=msg.param3,
            param4=msg.param4,
            x=int(x),
            y=int(y),
            z=msg.z,
            mission_type=getattr(msg, "mission_type", MISSION),
        )

    def to_int_msg(self, target_system: int, target_component: int) -> Any:
        return mavlink.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )

    def to_float_msg(self, target_system: int, target_component: int) -> Any:
        scale = 1e4 if self.frame in LOCAL_FRAMES else 1e7
        return mavlink.MAVLink_mission_item_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x / scale,
            self.y / scale,
            self.z,
            self.mission_type,
        )


def validate_item(item: MissionItem) -> int:
    """MAV_MISSION_ACCEPTED or the MAV_MISSION_RESULT saying what is wrong with ``item``."""
    if item.command not in SUPPORTED_COMMANDS.get(item.mission_type, ()):
        return mavlink.MAV_MISSION_UNSUPPORTED
    if item.mission_type == MISSION and item.command in DO_COMMANDS:
        for i, p in enumerate((item.param1, item.param2, item.param3), start=1):
            if not math.isfinite(p):
                return getattr(mavlink, f"MAV_MISSION_INVALID_PARAM{i}")
        return mavlink.MAV_MISSION_ACCEPTED
    if item.frame not in SUPPORTED_FRAMES:
        # Fence/rally radius-only or polygon items still carry a position; a frame is needed.
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    if item.frame in GLOBAL_FRAMES:
        if not -90e7 <= item.x <= 90e7:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not -180e7 <= item.y <= 180e7:
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    if not math.isfinite(item.z):
        return mavlink.MAV_MISSION_INVALID_PARAM7
    for i, p in enumerate((item.param1, item.param2, item.param3), start=1):
        if not math.isfinite(p):
            return getattr(mavlink, f"MAV_MISSION_INVALID_PARAM{i}")
    return mavlink.MAV_MISSION_ACCEPTED


@dataclass(slots=True)
class _Upload:
    partner: tuple[int, int]
    mission_type: int
    count: int
    use_int: bool
    items: list[MissionItem]
    deadline_s: float
    retries_left: int


class MissionProtocol:
    """Mission storage + upload state machine. See the module doc."""

    def __init__(self, *, item_timeout_s: float = 1.5, max_retries: int = 5, reack_window_s: float = 5.0) -> None:
        if not item_timeout_s > 0:
            raise ValueError(f"item_timeout_s must be > 0, got {item_timeout_s!r}")
        if max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {max_retries!r}")
        self.item_timeout_s = item_timeout_s
        self.max_retries = max_retries
        self.reack_window_s = reack_window_s
        self.lists: dict[int, list[MissionItem]] = {t: [] for t in TYPES}
        self.revision: dict[int, int] = {t: 0 for t in TYPES}
        self._upload: _Upload | None = None
        self._last_done: tuple[tuple[int, int], int, int, float] | None = None  # partner, type, last seq, until

    # -- queries ----------------------------------------------------------------------
    @property
    def busy(self) -> bool:
        return self._upload is not None

    def items(self, mission_type: int = MISSION) -> list[MissionItem]:
        return list(self.lists[mission_type])

    # -- direct edits (used by the core for MAV_CMD-driven changes and by tests) ---------
    def replace(self, mission_type: int, items: list[MissionItem]) -> None:
        self.lists[mission_type] = [replace(it, seq=i, mission_type=mission_type) for i, it in enumerate(items)]
        self.revision[mission_type] += 1

    def clear(self, mission_type: int) -> None:
        types = TYPES if mission_type == ALL else (mission_type,)
        for t in types:
            self.lists[t] = []
            self.revision[t] += 1
            if self._upload is not None and self._upload.mission_type == t:
                self._upload = None

    # -- protocol -----------------------------------------------------------------------
    def on_message(self, msg: Any, now_s: float) -> list[Any]:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        handler = getattr(self, "_on_" + kind.lower(), None)
        if handler is None:
            return []
        return handler(msg, src, now_s)

    def poll(self, now_s: float) -> list[Any]:
        up = self._upload
        if up is None or now_s < up.deadline_s:
            return []
        if up.retries_left <= 0:
            log.warning(
                "mission upload from %s abandoned: item %d never arrived after %d retries",
                up.partner,
                len(up.items),
                self.max_retries,
            )
            self._upload = None
            return [self._ack(up.partner, mavlink.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)]
        up.retries_left -= 1
        up.deadline_s = now_s + self.item_timeout_s
        return [self._request(up)]

    def next_deadline(self) -> float | None:
        return None if self._upload is None else self._upload.deadline_s

    # -- handlers ----------------------------------------------------------------------
    @staticmethod
    def _ack(partner: tuple[int, int], result: int, mission_type: int) -> Any:
        return mavlink.MAVLink_mission_ack_message(partner[0], partner[1], result, mission_type)

    @staticmethod
    def _request(up: _Upload) -> Any:
        seq = len(up.items)
        if up.use_int:
            return mavlink.MAVLink_mission_request_int_message(up.partner[0], up.partner[1], seq, up.mission_type)
        return mavlink.MAVLink_mission_request_message(up.partner[0], up.partner[1], seq, up.mission_type)

    def _on_mission_count(self, msg: Any, src: tuple[int, int], now_s: float) -> list[Any]:
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype not in TYPES:
            return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
        if self._upload is not None and self._upload.partner != src:
            return [self._ack(src, mavlink.MAV_MISSION_DENIED, mtype)]
        if msg.count > MAX_ITEMS:
            self._upload = None
            return [self._ack(src, mavlink.MAV_MISSION_NO_SPACE, mtype)]
        if msg.count == 0:
            self._upload = None
            self.clear(mtype)
            return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mtype)]
        self._upload = _Upload(
            partner=src,
            mission_type=mtype,
            count=msg.count,
            use_int=True,
            items=[],
            deadline_s=now_s + self.item_timeout_s,
            retries_left=self.max_retries,
        )
        self._last_done = None
        return [self._request(self._upload)]

    def _on_mission_item_int(self, msg: Any, src: tuple[int, int], now_s: float) -> list[Any]:
        return self._on_item(msg, src, now_s)

    def _on_mission_item(self, msg: Any, src: tuple[int, int], now_s: float) -> list[Any]:
        return self._on_item(msg, src, now_s)

    def _on_item(self, msg: Any, src: tuple[int, int], now_s: float) -> list[Any]:
        mtype = getattr(msg, "mission_type", MISSION)
        up = self._upload
        if up is None or up.partner != src or up.mission_type != mtype:
            done = self._last_done
            if done and done[0] == src and done[1] == mtype and done[2] == msg.seq and now_s <= done[3]:
                return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mtype)]
            log.debug("ignoring %s seq %d from %s: no upload in progress", msg.get_type(), msg.seq, src)
            return []
        expected = len(up.items)
        if msg.seq < expected:
            return []  # duplicate: our next request is already on its way
        if msg.seq > expected:
            up.deadline_s = now_s + self.item_timeout_s
            return [self._request(up)]
        if msg.get_type() == "MISSION_ITEM":
            up.use_int = False  # answer a legacy uploader in its own dialect
        item = MissionItem.from_msg(msg)
        result = validate_item(item)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self._upload = None
            log.info(
                "mission upload rejected at item %d (command %d, frame %d): result %d",
                item.seq,
                item.command,
                item.frame,
                result,
            )
            return [self._ack(src, result, mtype)]
        up.items.append(replace(item, current=0))
        if len(up.items) < up.count:
            up.deadline_s = now_s + self.item_timeout_s
            up.retries_left = self.max_retries
            return [self._request(up)]
        self._upload = None
        self.lists[mtype] = up.items
        self.revision[mtype] += 1
        self._last_done = (src, mtype, up.count - 1, now_s + self.reack_window_s)
        return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mtype)]

    def _on_mission_request_list(self, msg: Any, src: tuple[int, int], now_s: float) -> list[Any]:
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype not in TYPES:
            return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
        return [mavlink.MAVLink_mission_count_message(src[0], src[1], len(self.lists[mtype]), mtype)]

    def _serve(self, msg: Any, src: tuple[int, int], as_int: bool) -> list[Any]:
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype not in TYPES:
            return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
        items = self.lists[mtype]
        if not 0 <= msg.seq < len(items):
            return [self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)]
        item = items[msg.seq]
        return [item.to_int_msg(*src) if as_int else item.to_float_msg(*src)]

    def _on_mission_request_int(self, msg: Any, src: tuple[int, int], now_s: float) -> list[Any]:
        return self._serve(msg, src, as_int=True)

    def _on_mission_request(self, msg: Any, src: tuple[int, int], now_s: float) -> list[Any]:
        return self._serve(msg, src, as_int=False)

    def _on_mission_ack(self, msg: Any, src: tuple[int, int], now_s: float) -> list[Any]:
        up = self._upload
        if up is not None and up.partner == src and up.mission_type == getattr(msg, "mission_type", MISSION):
            log.info("mission upload cancelled by %s (ack type %d)", src, msg.type)
            self._upload = None
        return []

    def _on_mission_clear_all(self, msg: Any, src: tuple[int, int], now_s: float) -> list[Any]:
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype not in TYPES and mtype != ALL:
            return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
        self.clear(mtype)
        return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mtype)]
