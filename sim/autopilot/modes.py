"""The simulated autopilot's vehicle frames and flight modes: which ArduPilot vehicle it claims to be.

Theory of operation
-------------------
The simulator is one kinematic vehicle; what it *claims* to be is a
:class:`Frame`: the heartbeat's MAV_TYPE and the custom mode numbers of one
ArduPilot vehicle (``--frame``): ArduSub (default, MAV_TYPE_SUBMARINE),
ArduRover (MAV_TYPE_GROUND_ROVER) or ArduCopter (MAV_TYPE_QUADROTOR). Claiming
ArduPilot's numbering (with MAV_AUTOPILOT_ARDUPILOTMEGA) lets MAVProxy,
QGroundControl, MAVSDK and pymavlink show and set modes by name; the numbers
are ArduPilot's (pymavlink's ``mode_mapping_sub`` / ``_rover`` / ``_acm``,
ardupilot.org's "Flight Modes" pages of each vehicle). Rover and copter exist
for clients that cannot drive a submarine: MAVSDK 4.1 translates flight modes
(``Mission.start_mission()``, ``Action.hold()``) only for copters, planes and
rovers.

Each custom mode number the frame accepts maps to one :data:`Role`, what the
kinematic vehicle does in it (the core, :mod:`sim.autopilot.core`, steers by
role, never by number):

* ``manual``: no pilot input here, so the vehicle stops (ArduSub MANUAL,
  STABILIZE, ACRO; Rover MANUAL, ACRO, STEERING; Copter STABILIZE, ACRO);
* ``hold``: hold the position and depth where the mode was entered (ArduSub
  POSHOLD, ALT_HOLD -- depth hold with no pilot also holds station; Rover HOLD,
  LOITER; Copter LOITER, POSHOLD, ALT_HOLD, BRAKE);
* ``surface``: hold the horizontal position, go to depth 0 (ArduSub SURFACE;
  Copter LAND, "depth" 0 being the ground there);
* ``rtl``: go home (local 0, 0) at depth 0 (Rover RTL, SMART_RTL; Copter RTL,
  SMART_RTL, AUTO_RTL);
* ``guided``: the latest SET_POSITION_TARGET_*;
* ``auto``: fly the mission.

Every other mode of that vehicle is refused (MAV_RESULT_DENIED with a
STATUSTEXT "Mode change refused: ... not supported"): ArduSub CIRCLE,
MOTORDETECT, SURFTRAK; Rover LEARNING, FOLLOW, SIMPLE, DOCK, CIRCLE,
INITIALISING; Copter CIRCLE, DRIFT, SPORT, FLIP, AUTOTUNE, THROW, FOLLOW,
ZIGZAG and the rest. Kinematics are the same in every frame: a rover's or
copter's altitude is minus the simulated depth, clamped at 0.

A mode request comes either as a custom mode (the CUSTOM_MODE_ENABLED flag
set) or, from generic clients, as base-mode flags only; :meth:`Frame.mode_from_base`
maps the latter to the frame's mode for the nearest role.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pymavlink.dialects.v20 import ardupilotmega as mavlink

Role = Literal["manual", "hold", "surface", "rtl", "guided", "auto"]


@dataclass(frozen=True, slots=True, kw_only=True)
class Frame:
    """One ArduPilot vehicle: heartbeat type, the modes implemented (number -> name, role), the default per role."""

    name: str
    mav_type: int
    enum: str  # the dialect's enum of this vehicle's modes (names of refused modes come from it)
    modes: dict[int, tuple[str, Role]]
    boot_mode: int
    default_for_role: dict[Role, int]

    def role(self, custom_mode: int) -> Role | None:
        entry = self.modes.get(custom_mode)
        return None if entry is None else entry[1]

    def mode_name(self, custom_mode: int) -> str:
        """The vehicle's name for ``custom_mode`` (also for a mode we refuse), else ``MODE_<n>``."""
        entry = self.modes.get(custom_mode)
        if entry is not None:
            return entry[0]
        known = mavlink.enums[self.enum].get(custom_mode)
        if known is None or known.name.endswith("ENUM_END"):
            return f"MODE_{custom_mode}"
        return known.name.removeprefix(self.enum + "_")

    def mode_from_base(self, base_mode: int, custom_mode: int) -> int | None:
        """The custom mode a SET_MODE / MAV_CMD_DO_SET_MODE asks for, or None if its flags name none."""
        if base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return custom_mode
        if base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED:
            return self.default_for_role["auto"]
        if base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED:
            return self.default_for_role["guided"]
        if base_mode & (mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED):
            return self.default_for_role["manual"]
        return None


SUB = Frame(
    name="sub",
    mav_type=mavlink.MAV_TYPE_SUBMARINE,
    enum="SUB_MODE",
    boot_mode=mavlink.SUB_MODE_MANUAL,
    modes={
        mavlink.SUB_MODE_STABILIZE: ("STABILIZE", "manual"),
        mavlink.SUB_MODE_ACRO: ("ACRO", "manual"),
        mavlink.SUB_MODE_ALT_HOLD: ("ALT_HOLD", "hold"),
        mavlink.SUB_MODE_AUTO: ("AUTO", "auto"),
        mavlink.SUB_MODE_GUIDED: ("GUIDED", "guided"),
        mavlink.SUB_MODE_SURFACE: ("SURFACE", "surface"),
        mavlink.SUB_MODE_POSHOLD: ("POSHOLD", "hold"),
        mavlink.SUB_MODE_MANUAL: ("MANUAL", "manual"),
    },
    default_for_role={
        "manual": mavlink.SUB_MODE_MANUAL,
        "hold": mavlink.SUB_MODE_POSHOLD,
        "surface": mavlink.SUB_MODE_SURFACE,
        "guided": mavlink.SUB_MODE_GUIDED,
        "auto": mavlink.SUB_MODE_AUTO,
    },
)

ROVER = Frame(
    name="rover",
    mav_type=mavlink.MAV_TYPE_GROUND_ROVER,
    enum="ROVER_MODE",
    boot_mode=mavlink.ROVER_MODE_MANUAL,
    modes={
        mavlink.ROVER_MODE_MANUAL: ("MANUAL", "manual"),
        mavlink.ROVER_MODE_ACRO: ("ACRO", "manual"),
        mavlink.ROVER_MODE_STEERING: ("STEERING", "manual"),
        mavlink.ROVER_MODE_HOLD: ("HOLD", "hold"),
        mavlink.ROVER_MODE_LOITER: ("LOITER", "hold"),
        mavlink.ROVER_MODE_AUTO: ("AUTO", "auto"),
        mavlink.ROVER_MODE_RTL: ("RTL", "rtl"),
        mavlink.ROVER_MODE_SMART_RTL: ("SMART_RTL", "rtl"),
        mavlink.ROVER_MODE_GUIDED: ("GUIDED", "guided"),
    },
    default_for_role={
        "manual": mavlink.ROVER_MODE_MANUAL,
        "hold": mavlink.ROVER_MODE_HOLD,
        "rtl": mavlink.ROVER_MODE_RTL,
        "guided": mavlink.ROVER_MODE_GUIDED,
        "auto": mavlink.ROVER_MODE_AUTO,
    },
)

COPTER = Frame(
    name="copter",
    mav_type=mavlink.MAV_TYPE_QUADROTOR,
    enum="COPTER_MODE",
    boot_mode=mavlink.COPTER_MODE_STABILIZE,
    modes={
        mavlink.COPTER_MODE_STABILIZE: ("STABILIZE", "manual"),
        mavlink.COPTER_MODE_ACRO: ("ACRO", "manual"),
        mavlink.COPTER_MODE_ALT_HOLD: ("ALT_HOLD", "hold"),
        mavlink.COPTER_MODE_AUTO: ("AUTO", "auto"),
        mavlink.COPTER_MODE_GUIDED: ("GUIDED", "guided"),
        mavlink.COPTER_MODE_LOITER: ("LOITER", "hold"),
        mavlink.COPTER_MODE_RTL: ("RTL", "rtl"),
        mavlink.COPTER_MODE_LAND: ("LAND", "surface"),
        mavlink.COPTER_MODE_POSHOLD: ("POSHOLD", "hold"),
        mavlink.COPTER_MODE_BRAKE: ("BRAKE", "hold"),
        mavlink.COPTER_MODE_SMART_RTL: ("SMART_RTL", "rtl"),
        mavlink.COPTER_MODE_AUTO_RTL: ("AUTO_RTL", "rtl"),
    },
    default_for_role={
        "manual": mavlink.COPTER_MODE_STABILIZE,
        "hold": mavlink.COPTER_MODE_LOITER,
        "surface": mavlink.COPTER_MODE_LAND,
        "rtl": mavlink.COPTER_MODE_RTL,
        "guided": mavlink.COPTER_MODE_GUIDED,
        "auto": mavlink.COPTER_MODE_AUTO,
    },
)

FRAME_BY_NAME = {f.name: f for f in (SUB, ROVER, COPTER)}
#: The ArduPilot vehicles the simulator can claim to be (``AutopilotConfig.frame``).
FRAMES = tuple(FRAME_BY_NAME)

# ArduSub numbers, kept for callers that drive the default frame.
MODE_MANUAL = mavlink.SUB_MODE_MANUAL
MODE_GUIDED = mavlink.SUB_MODE_GUIDED
MODE_AUTO = mavlink.SUB_MODE_AUTO
MODE_POSHOLD = mavlink.SUB_MODE_POSHOLD
MODE_SURFACE = mavlink.SUB_MODE_SURFACE
MODE_NAMES = {number: name for number, (name, _) in SUB.modes.items()}


def mode_from_base(base_mode: int, custom_mode: int) -> int | None:
    """ArduSub's :meth:`Frame.mode_from_base` (the default frame)."""
    return SUB.mode_from_base(base_mode, custom_mode)
