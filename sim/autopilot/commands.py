"""COMMAND_LONG / COMMAND_INT handling of the simulated autopilot: one function per supported command.

Theory of operation
-------------------
:func:`execute` answers every command addressed to us with exactly one
COMMAND_ACK per copy received, then whatever replies the command produced:

* UNSUPPORTED for a command not in :data:`SUPPORTED_COMMANDS`;
* DENIED when one of params 1-4 is not finite, or the handler refuses (bad
  parameter, or a state change the autopilot will not make, often with a
  STATUSTEXT saying why);
* ACCEPTED otherwise.

Each handler takes the core, the seven params as floats (COMMAND_INT's x and y
converted) and ``now_s``, and returns ``(MAV_RESULT, replies)``. Handlers
change the core only through its methods (``set_mode``, ``set_armed``,
``set_guided``, ``set_mission_seq``, ``streams``) and the plain
``armed`` / ``mission_state`` / ``speed_override_m_s`` fields, so the
invariants of :mod:`sim.autopilot.core` are kept there.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from corobot.sim.autopilot.kinematics import Target
from corobot.sim.autopilot.streams import autopilot_version, statustext

if TYPE_CHECKING:
    from corobot.sim.autopilot.core import AutopilotCore

log = logging.getLogger(__name__)

RESULT_NAMES = {
    getattr(mavlink, n): n for n in dir(mavlink) if n.startswith("MAV_RESULT_") and n != "MAV_RESULT_ENUM_END"
}


def execute(ap: AutopilotCore, msg: Any, command: int, p: list[float], now_s: float) -> list[Any]:
    """One COMMAND_LONG / COMMAND_INT (``p``: its seven params as floats): the COMMAND_ACK, then any replies."""
    handler = SUPPORTED_COMMANDS.get(command)
    extra: list[Any] = []
    if handler is None:
        result = mavlink.MAV_RESULT_UNSUPPORTED
    elif not all(math.isfinite(v) for v in p[:4]):
        result = mavlink.MAV_RESULT_DENIED
    else:
        result, extra = handler(ap, p, now_s)
    ack = mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
    log.debug("command %d -> %s", command, RESULT_NAMES.get(result, result))
    return [ack] + extra


def arm(ap: AutopilotCore, p: list[float], now_s: float) -> tuple[int, list[Any]]:
    if p[0] == 1.0:
        if not ap.armed and ap.vehicle.state.battery_pct < ap.params.get("CRB_BATT_ARM_MIN"):
            return mavlink.MAV_RESULT_DENIED, [statustext(mavlink.MAV_SEVERITY_ERROR, "Arm: battery low")]
        ap.set_armed(True)
        return mavlink.MAV_RESULT_ACCEPTED, [ap.heartbeat()]
    if p[0] == 0.0:
        ap.set_armed(False)
        return mavlink.MAV_RESULT_ACCEPTED, [ap.heartbeat()]
    return mavlink.MAV_RESULT_DENIED, []


def do_set_mode(ap: AutopilotCore, p: list[float], now_s: float) -> tuple[int, list[Any]]:
    mode = ap.frame.mode_from_base(int(p[0]), int(p[1]))
    if mode is None:
        return mavlink.MAV_RESULT_DENIED, []
    ok, why = ap.set_mode(mode)
    if not ok:
        return mavlink.MAV_RESULT_DENIED, [statustext(mavlink.MAV_SEVERITY_WARNING, f"Mode change refused: {why}")]
    return mavlink.MAV_RESULT_ACCEPTED, [ap.heartbeat()]


def mission_start(ap: AutopilotCore, p: list[float], now_s: float) -> tuple[int, list[Any]]:
    if len(ap.flyable()) <= 1:
        return mavlink.MAV_RESULT_DENIED, [statustext(mavlink.MAV_SEVERITY_WARNING, "No mission to start")]
    if not ap.armed:
        return mavlink.MAV_RESULT_DENIED, [statustext(mavlink.MAV_SEVERITY_WARNING, "Arm before mission start")]
    first = int(p[0])
    if not ap.set_mission_seq(first, now_s):
        return mavlink.MAV_RESULT_DENIED, []
    ap.mission_state = mavlink.MISSION_STATE_NOT_STARTED
    ap.set_mode(ap.frame.default_for_role["auto"])
    ap.mission_state = mavlink.MISSION_STATE_ACTIVE
    return mavlink.MAV_RESULT_ACCEPTED, [ap.heartbeat(), ap.mission_current()]


def set_mission_current(ap: AutopilotCore, p: list[float], now_s: float) -> tuple[int, list[Any]]:
    if not ap.set_mission_seq(int(p[0]), now_s):
        return mavlink.MAV_RESULT_DENIED, []
    return mavlink.MAV_RESULT_ACCEPTED, [ap.mission_current()]


def rtl(ap: AutopilotCore, p: list[float], now_s: float) -> tuple[int, list[Any]]:
    """The frame's RTL mode; ArduSub has none, so there GUIDED to home at the surface."""
    if "rtl" in ap.frame.default_for_role:
        ap.set_mode(ap.frame.default_for_role["rtl"])
    else:
        ap.set_mode(ap.frame.default_for_role["guided"])
        ap.set_guided(Target(north_m=0.0, east_m=0.0, depth_m=0.0), now_s)  # home, at the surface
    return mavlink.MAV_RESULT_ACCEPTED, [ap.heartbeat()]


def change_speed(ap: AutopilotCore, p: list[float], now_s: float) -> tuple[int, list[Any]]:
    speed = p[1]
    if speed == -1.0:
        return mavlink.MAV_RESULT_ACCEPTED, []
    if speed == -2.0:
        ap.speed_override_m_s = None
        return mavlink.MAV_RESULT_ACCEPTED, []
    if not 0.0 < speed <= ap.params.get("CRB_SPEED_MAX"):
        return mavlink.MAV_RESULT_DENIED, []
    ap.speed_override_m_s = speed
    return mavlink.MAV_RESULT_ACCEPTED, []


def set_message_interval(ap: AutopilotCore, p: list[float], now_s: float) -> tuple[int, list[Any]]:
    if not ap.streams.set_message_interval(int(p[0]), p[1]):
        return mavlink.MAV_RESULT_DENIED, []
    return mavlink.MAV_RESULT_ACCEPTED, []


def get_message_interval(ap: AutopilotCore, p: list[float], now_s: float) -> tuple[int, list[Any]]:
    msg_id = int(p[0])
    interval_us = ap.streams.message_interval_us(msg_id)
    return mavlink.MAV_RESULT_ACCEPTED, [mavlink.MAVLink_message_interval_message(msg_id, interval_us)]


def request_message(ap: AutopilotCore, p: list[float], now_s: float) -> tuple[int, list[Any]]:
    msg = ap.one_shot(int(p[0]), now_s)
    if msg is None:
        return mavlink.MAV_RESULT_DENIED, []
    return mavlink.MAV_RESULT_ACCEPTED, [msg]


def get_home_position(ap: AutopilotCore, p: list[float], now_s: float) -> tuple[int, list[Any]]:
    return mavlink.MAV_RESULT_ACCEPTED, [ap.one_shot(mavlink.MAVLINK_MSG_ID_HOME_POSITION, now_s)]


def request_protocol_version(ap: AutopilotCore, p: list[float], now_s: float) -> tuple[int, list[Any]]:
    if p[0] != 1.0:
        return mavlink.MAV_RESULT_DENIED, []
    return mavlink.MAV_RESULT_ACCEPTED, [ap.one_shot(300, now_s)]  # PROTOCOL_VERSION


def request_capabilities(ap: AutopilotCore, p: list[float], now_s: float) -> tuple[int, list[Any]]:
    if p[0] != 1.0:
        return mavlink.MAV_RESULT_DENIED, []
    return mavlink.MAV_RESULT_ACCEPTED, [autopilot_version(ap.config.system_id)]


SUPPORTED_COMMANDS: dict[int, Callable[[AutopilotCore, list[float], float], tuple[int, list[Any]]]] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: arm,
    mavlink.MAV_CMD_DO_SET_MODE: do_set_mode,
    mavlink.MAV_CMD_MISSION_START: mission_start,
    mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: set_mission_current,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: rtl,
    mavlink.MAV_CMD_DO_CHANGE_SPEED: change_speed,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: request_capabilities,
    mavlink.MAV_CMD_GET_HOME_POSITION: get_home_position,
    mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: request_protocol_version,
}
