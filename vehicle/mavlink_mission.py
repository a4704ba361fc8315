"""The vehicle's mission-protocol client: upload, download and clear autopilot missions over MAVLink.

Theory of operation
-------------------
:class:`MissionClient` is the ground-station side of the MAVLink mission
protocol (mavlink.io "Mission Protocol"), sans-IO: it sends through the
``send(msg)`` function it was given, is fed the MISSION_* messages the
adapter receives (:meth:`MissionClient.on_message`) and is pumped
(:meth:`MissionClient.pump`) with ``now``. It runs at most one
:class:`MissionTransfer` at a time; starting another cancels the one in
progress (MISSION_ACK OPERATION_CANCELLED to the autopilot).

* **upload**: MISSION_COUNT(n); the autopilot drives the transfer with one
  MISSION_REQUEST_INT (or legacy MISSION_REQUEST, answered with a float
  MISSION_ITEM) per item; its MISSION_ACK ends it (ACCEPTED: done; anything
  else: failed, with the result's name).
* **download**: MISSION_REQUEST_LIST; MISSION_COUNT(n); we request each item in
  order with MISSION_REQUEST_INT and end with *our* MISSION_ACK(ACCEPTED).
* **clear**: MISSION_CLEAR_ALL; the autopilot's MISSION_ACK ends it (for any
  mission type: ``MAV_MISSION_TYPE_ALL`` is answered per type by some autopilots).

Retries: the last message sent is sent again ``timeout_s`` after it went out,
at most ``retries`` times in a row; any progress (an item requested or
received) renews the allowance. Then the transfer fails with "timeout".
Messages of another mission type, or arriving when nothing is busy, are
ignored, as are out-of-order items (the retry recovers them).

Invariants: a transfer ends exactly once, in ``done`` or ``failed``, and
``on_finish`` is called for every end except :meth:`abandon` (the caller
already knows why).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Callable, Literal

from pymavlink.dialects.v20 import ardupilotmega as mavlink

log = logging.getLogger("corobot.vehicle.mavlink_adapter")  # one logger for the adapter and its mission client

MISSION_RESULT_NAMES = {
    getattr(mavlink, n): n
    for n in dir(mavlink)
    if n.startswith("MAV_MISSION_") and not n.startswith("MAV_MISSION_TYPE")
}


@dataclass(slots=True)
class MissionTransfer:
    """One mission-protocol operation run by the adapter. ``state``: busy, done or failed."""

    kind: Literal["upload", "download", "clear"]
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION
    items: list[Any] = field(default_factory=list)  # upload: to send; download: received (MISSION_ITEM_INT)
    count: int | None = None
    state: str = "busy"
    result: str = ""
    last_sent: Any = None
    retries_left: int = 0
    deadline_s: float = 0.0


class MissionClient:
    """At most one :class:`MissionTransfer` at a time; see the module docstring.

    ``on_finish(transfer, ok, result)`` is called when a transfer ends by the protocol (or by timeout).
    """

    def __init__(
        self,
        send: Callable[[Any], None],
        *,
        timeout_s: float,
        retries: int,
        on_finish: Callable[[MissionTransfer, bool, str], None] | None = None,
    ) -> None:
        self.send = send
        self.timeout_s = timeout_s
        self.retries = retries
        self.on_finish = on_finish
        self.transfer: MissionTransfer | None = None

    @property
    def busy(self) -> bool:
        return self.transfer is not None and self.transfer.state == "busy"

    # -- starting ------------------------------------------------------------------------------
    def upload(self, target: tuple[int, int], items: list[Any], mission_type: int, now_s: float) -> MissionTransfer:
        """Upload pymavlink MISSION_ITEM_INT messages (seq 0..n-1) of ``mission_type``."""
        return self._start(
            MissionTransfer(kind="upload", mission_type=mission_type, items=list(items), count=len(items)),
            mavlink.MAVLink_mission_count_message(*target, len(items), mission_type),
            target,
            now_s,
        )

    def download(self, target: tuple[int, int], mission_type: int, now_s: float) -> MissionTransfer:
        return self._start(
            MissionTransfer(kind="download", mission_type=mission_type),
            mavlink.MAVLink_mission_request_list_message(*target, mission_type),
            target,
            now_s,
        )

    def clear(self, target: tuple[int, int], mission_type: int, now_s: float) -> MissionTransfer:
        return self._start(
            MissionTransfer(kind="clear", mission_type=mission_type),
            mavlink.MAVLink_mission_clear_all_message(*target, mission_type),
            target,
            now_s,
        )

    def _start(self, t: MissionTransfer, first: Any, target: tuple[int, int] | None, now_s: float) -> MissionTransfer:
        if self.busy:
            self.cancel(target)
        t.retries_left = self.retries
        self.transfer = t
        self._send(t, first, now_s)
        return t

    # -- ending early --------------------------------------------------------------------------
    def cancel(self, target: tuple[int, int] | None) -> None:
        """Stop the busy transfer (failed, "cancelled") and tell the autopilot, if we know which it is."""
        t = self.transfer
        if t is None or t.state != "busy":
            return
        t.state, t.result = "failed", "cancelled"
        if target is not None:
            self.send(
                mavlink.MAVLink_mission_ack_message(*target, mavlink.MAV_MISSION_OPERATION_CANCELLED, t.mission_type)
            )

    def abandon(self, result: str) -> MissionTransfer | None:
        """Mark the busy transfer failed with ``result`` (e.g. link lost) without a word to anyone; return it."""
        t = self.transfer
        if t is None or t.state != "busy":
            return None
        t.state, t.result = "failed", result
        return t

    # -- running -------------------------------------------------------------------------------
    def pump(self, now_s: float) -> None:
        """Resend the last message if its timeout passed, or give up after ``retries`` resends."""
        t = self.transfer
        if t is None or t.state != "busy" or now_s < t.deadline_s:
            return
        if t.retries_left <= 0:
            self._finish(t, False, f"timeout after {self.retries} retries")
            return
        t.retries_left -= 1
        self._send(t, t.last_sent, now_s)

    def on_message(self, msg: Any, target: tuple[int, int], now_s: float) -> None:
        """One received MISSION_* message from the autopilot ``target``."""
        t = self.transfer
        if (
            t is None
            or t.state != "busy"
            or getattr(msg, "mission_type", 0) != t.mission_type
            and not (t.kind == "clear" and msg.get_type() == "MISSION_ACK")
        ):
            return
        kind = msg.get_type()
        if kind == "MISSION_ACK":
            ok = msg.type == mavlink.MAV_MISSION_ACCEPTED
            if t.kind == "download" and ok:
                return  # a download ends with *our* ack
            self._finish(t, ok, MISSION_RESULT_NAMES.get(msg.type, str(msg.type)))
            return
        if t.kind == "upload" and kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if not 0 <= msg.seq < len(t.items):
                return
            item = t.items[msg.seq]
            if kind == "MISSION_REQUEST":  # legacy float item
                item = mavlink.MAVLink_mission_item_message(
                    item.target_system,
                    item.target_component,
                    item.seq,
                    item.frame,
                    item.command,
                    item.current,
                    item.autocontinue,
                    item.param1,
                    item.param2,
                    item.param3,
                    item.param4,
                    item.x / 1e7,
                    item.y / 1e7,
                    item.z,
                    item.mission_type,
                )
            t.retries_left = self.retries
            self._send(t, item, now_s)
        elif t.kind == "download" and kind == "MISSION_COUNT":
            if t.count is None:
                t.count = msg.count
            if msg.count == 0:
                self.send(mavlink.MAVLink_mission_ack_message(*target, mavlink.MAV_MISSION_ACCEPTED, t.mission_type))
                self._finish(t, True, "empty")
                return
            self._request_next(t, target, now_s)
        elif t.kind == "download" and kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if t.count is None or msg.seq != len(t.items):
                return
            t.items.append(msg)
            t.retries_left = self.retries
            if len(t.items) == t.count:
                self.send(mavlink.MAVLink_mission_ack_message(*target, mavlink.MAV_MISSION_ACCEPTED, t.mission_type))
                self._finish(t, True, f"{t.count} items")
            else:
                self._request_next(t, target, now_s)

    # -- helpers -------------------------------------------------------------------------------
    def _send(self, t: MissionTransfer, msg: Any, now_s: float) -> None:
        t.last_sent = msg
        t.deadline_s = now_s + self.timeout_s
        self.send(msg)

    def _request_next(self, t: MissionTransfer, target: tuple[int, int], now_s: float) -> None:
        self._send(t, mavlink.MAVLink_mission_request_int_message(*target, len(t.items), t.mission_type), now_s)

    def _finish(self, t: MissionTransfer, ok: bool, result: str) -> None:
        t.state, t.result = ("done" if ok else "failed"), result
        log.log(
            logging.INFO if ok else logging.WARNING,
            "mission %s (type %d) %s: %s",
            t.kind,
            t.mission_type,
            t.state,
            result,
        )
        if self.on_finish is not None:
            self.on_finish(t, ok, result)
