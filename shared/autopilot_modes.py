"""Which flight mode is "guided" and which is "mission" for the autopilot a HEARTBEAT names.

Theory of operation
-------------------
A HEARTBEAT carries the flight stack (``autopilot``, a MAV_AUTOPILOT) and the
vehicle type (``type``, a MAV_TYPE); ``custom_mode`` is then a number whose
meaning depends on both. :func:`mode_table` turns that pair into a
:class:`ModeTable`: the numbers of the two modes the vehicle flies in, how to
ask for them (MAV_CMD_DO_SET_MODE params 1-3), how to read a heartbeat's mode,
and the conventions that come with the family:

* **ArduPilot** (MAV_AUTOPILOT_ARDUPILOTMEGA): one custom-mode number per mode,
  a table per vehicle firmware. The tables are pymavlink's
  (``mavutil.mode_mapping_sub`` / ``_rover`` / ``_acm``, kept in step with
  ArduPilot's ``mode.h`` files and its "Flight modes" pages), and so is the
  MAV_TYPE -> firmware choice (``mavutil.AP_MAV_TYPE_MODE_MAP_DEFAULT``):
  ArduSub for MAV_TYPE_SUBMARINE, ArduRover for ground rovers and boats,
  ArduCopter for the multirotors and helicopters. Guided is GUIDED (positions
  as SET_POSITION_TARGET_LOCAL_NED), mission is AUTO; item 0 of a mission is
  home and is never flown.
* **PX4** (MAV_AUTOPILOT_PX4, any vehicle type): ``custom_mode`` packs a main
  mode in bits 16-23 and a sub mode in bits 24-31 (PX4's
  ``px4_custom_mode.h``; pymavlink's ``px4_map`` and ``PX4_CUSTOM_*``
  constants). Mission is AUTO.MISSION; guided is AUTO.LOITER ("Hold") with each
  position sent as MAV_CMD_DO_REPOSITION, which PX4 flies to and holds without
  needing the 2 Hz setpoint stream OFFBOARD mode fails safe without (a
  bandwidth-limited vehicle computer cannot promise that). Mission items start
  at 0 (no home item).

Anything else (ArduPlane, MAV_AUTOPILOT_GENERIC...) is refused with one line
naming the enum values it saw; ``override`` (the ``[mavlink] autopilot`` key)
names the family for an autopilot whose heartbeat does not say it, e.g. MAVSDK's
server-side autopilot, which reports MAV_AUTOPILOT_GENERIC but uses PX4's modes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Literal, Mapping

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from corobot.shared.errors import CorobotError  # noqa: E402

AUTOPILOT_CHOICES = ("auto", "ardusub", "ardurover", "arducopter", "px4")
PX4_MODE_MASK = 0xFFFF_0000  # main mode (bits 16-23) and sub mode (bits 24-31); the low half is reserved


class UnsupportedAutopilot(CorobotError):
    """The autopilot's heartbeat names a flight stack or vehicle type whose modes we do not know."""


@dataclass(frozen=True, slots=True, kw_only=True)
class FlightMode:
    name: str  # as the family's ground stations show it: "GUIDED", "AUTO.LOITER"
    custom_mode: int  # HEARTBEAT.custom_mode while in this mode
    set_mode_params: tuple[float, float, float]  # MAV_CMD_DO_SET_MODE param1 (base mode), param2, param3


@dataclass(frozen=True, slots=True, kw_only=True)
class ModeTable:
    family: str  # "ArduSub", "ArduRover", "ArduCopter", "PX4"
    guided: FlightMode
    mission: FlightMode
    names: Mapping[int, str]  # custom_mode (masked) -> name
    mode_mask: int = 0xFFFF_FFFF  # the bits of custom_mode that say which mode it is
    guided_by: Literal["local_ned", "reposition"] = "local_ned"  # how guided positions are sent
    home_item: bool = True  # mission item 0 is home (ArduPilot) rather than the first waypoint (PX4)

    def is_in(self, custom_mode: int, mode: FlightMode) -> bool:
        return (custom_mode & self.mode_mask) == (mode.custom_mode & self.mode_mask)

    def mode_name(self, custom_mode: int) -> str:
        return self.names.get(custom_mode & self.mode_mask, f"MODE_{custom_mode}")


def enum_name(enum: str, value: int) -> str:
    """'MAV_TYPE_SUBMARINE' for (MAV_TYPE, 12); the number itself when the enum has no such entry."""
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else f"{enum} {value}"


def _ardupilot(family: str, table: Mapping[int, str]) -> ModeTable:
    by_name = {name: number for number, name in table.items()}

    def mode(name: str) -> FlightMode:
        return FlightMode(
            name=name,
            custom_mode=by_name[name],
            set_mode_params=(float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(by_name[name]), 0.0),
        )

    return ModeTable(family=family, guided=mode("GUIDED"), mission=mode("AUTO"), names=dict(table))


def px4_custom_mode(main_mode: int, sub_mode: int) -> int:
    """HEARTBEAT.custom_mode of a PX4 main/sub mode: main_mode << 16 | sub_mode << 24."""
    return (main_mode << 16) | (sub_mode << 24)


def _px4_name(custom_mode: int) -> str:
    name = mavutil.interpret_px4_mode(0, custom_mode)
    return f"AUTO.{name}" if (custom_mode >> 16) & 0xFF == mavutil.PX4_CUSTOM_MAIN_MODE_AUTO else name


def _px4() -> ModeTable:
    modes = {}
    for key in ("LOITER", "MISSION"):
        base, main, sub = mavutil.px4_map[key]
        cm = px4_custom_mode(main, sub)
        modes[key] = FlightMode(
            name=_px4_name(cm), custom_mode=cm, set_mode_params=(float(base), float(main), float(sub))
        )
    names = {
        px4_custom_mode(main, sub): _px4_name(px4_custom_mode(main, sub)) for _, main, sub in mavutil.px4_map.values()
    }
    return ModeTable(
        family="PX4",
        guided=modes["LOITER"],
        mission=modes["MISSION"],
        names=names,
        mode_mask=PX4_MODE_MASK,
        guided_by="reposition",
        home_item=False,
    )


TABLES = {
    "ardusub": _ardupilot("ArduSub", mavutil.mode_mapping_sub),
    "ardurover": _ardupilot("ArduRover", mavutil.mode_mapping_rover),
    "arducopter": _ardupilot("ArduCopter", mavutil.mode_mapping_acm),
    "px4": _px4(),
}
# ArduPilot picks its firmware's table by MAV_TYPE: pymavlink's default map (not the one a user's
# ~/.pymavlink/custom_mode_map.json may extend), restricted to the firmwares we drive.
_FIRMWARE_OF_TABLE = {
    id(mavutil.mode_mapping_sub): "ardusub",
    id(mavutil.mode_mapping_rover): "ardurover",
    id(mavutil.mode_mapping_acm): "arducopter",
}
ARDUPILOT_TYPES = {
    mav_type: _FIRMWARE_OF_TABLE[id(table)]
    for mav_type, table in mavutil.AP_MAV_TYPE_MODE_MAP_DEFAULT.items()
    if id(table) in _FIRMWARE_OF_TABLE
}


def mode_table(autopilot: int, mav_type: int, override: str = "auto") -> ModeTable:
    """The modes to fly an autopilot whose HEARTBEAT says (autopilot, type); see the module doc.

    ``override``: one of :data:`AUTOPILOT_CHOICES`; anything but "auto" takes that family whatever the
    heartbeat says. Raises :class:`UnsupportedAutopilot` (one line naming what the heartbeat said).
    """
    if override != "auto":
        if override not in TABLES:
            raise UnsupportedAutopilot(f"unknown autopilot family {override!r} (known: {', '.join(AUTOPILOT_CHOICES)})")
        return TABLES[override]
    seen = f"{enum_name('MAV_AUTOPILOT', autopilot)}, {enum_name('MAV_TYPE', mav_type)}"
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return TABLES["px4"]
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and mav_type in ARDUPILOT_TYPES:
        return TABLES[ARDUPILOT_TYPES[mav_type]]
    hint = (
        "corobot drives ArduSub, ArduRover, ArduCopter and PX4; if this autopilot uses one of their mode "
        f"numberings, say which with [mavlink] autopilot = one of {', '.join(AUTOPILOT_CHOICES[1:])}"
    )
    raise UnsupportedAutopilot(f"cannot drive the autopilot ({seen}): {hint}")


__all__ = [
    "AUTOPILOT_CHOICES",
    "ARDUPILOT_TYPES",
    "FlightMode",
    "ModeTable",
    "TABLES",
    "UnsupportedAutopilot",
    "enum_name",
    "mode_table",
    "px4_custom_mode",
]
