"""What the simulated autopilot sends unasked: telemetry streams, their rates, and the messages in them.

Theory of operation
-------------------
Each streamable message id has an interval (default rates in
:data:`DEFAULT_RATES_HZ`; None = off). :class:`StreamSchedule` keeps those
intervals and when each stream is next due; the core asks it which streams are
due at ``now`` (:meth:`StreamSchedule.due`) and builds each message from the
vehicle's state at that instant. MAV_CMD_SET_MESSAGE_INTERVAL and the legacy
REQUEST_DATA_STREAM (ArduPilot's stream groups, :data:`DATA_STREAMS`) change
the intervals; the heartbeat can be slowed but never stopped.

Due times are kept on a grid (``previous due + interval``) so a late loop
turn does not drift the rate, but never in the past: a stall of several
intervals sends one message, not a burst.

The message builders here need only the vehicle and the geodetic origin; the
HEARTBEAT, MISSION_CURRENT and EXTENDED_SYS_STATE depend on mode, mission and
arming state and are built by the core (:mod:`sim.autopilot.core`).

What a ground station checks on connect is there so it raises no false alarm:
GPS_RAW_INT reports a 3D fix (the simulated position is exact), SYS_STATUS
marks every sensor it claims present, enabled and healthy, and sets the health
bit of everything it does not have (geofence, terrain, logging, airspeed...):
in MAVLink a health bit of 0 means *an error*, so MAVProxy reads a missing
geofence bit as "fence breach".

PROTOCOL_VERSION (id 300) is not in pymavlink's ArduPilot dialect (ArduPilot
does not send it); :class:`ProtocolVersionMessage` packs it by the common.xml
definition (CRC extra 217) so MAV_CMD_REQUEST_PROTOCOL_VERSION can be answered.
"""

from __future__ import annotations

import math
import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from corobot.sim.autopilot.kinematics import GeoOrigin, KinematicVehicle

FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255  # 0.1.0, FIRMWARE_VERSION_TYPE_OFFICIAL

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)

MSG = {
    name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
    for name in (
        "HEARTBEAT",
        "SYS_STATUS",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "ATTITUDE",
        "BATTERY_STATUS",
        "MISSION_CURRENT",
        "HOME_POSITION",
        "AUTOPILOT_VERSION",
        "GPS_RAW_INT",
        "VFR_HUD",
        "EXTENDED_SYS_STATE",
    )
}
MSG["PROTOCOL_VERSION"] = 300

DEFAULT_RATES_HZ: dict[int, float] = {
    MSG["HEARTBEAT"]: 1.0,
    MSG["SYS_STATUS"]: 1.0,
    MSG["LOCAL_POSITION_NED"]: 5.0,
    MSG["GLOBAL_POSITION_INT"]: 5.0,
    MSG["ATTITUDE"]: 5.0,
    MSG["BATTERY_STATUS"]: 1.0,
    MSG["MISSION_CURRENT"]: 1.0,
    MSG["HOME_POSITION"]: 0.2,
    MSG["GPS_RAW_INT"]: 1.0,
    MSG["VFR_HUD"]: 2.0,
    MSG["EXTENDED_SYS_STATE"]: 1.0,
}
ONE_SHOT_ONLY = {MSG["AUTOPILOT_VERSION"], MSG["PROTOCOL_VERSION"]}

# REQUEST_DATA_STREAM groups (ArduPilot's grouping, restricted to what we produce).
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        MSG["SYS_STATUS"],
        MSG["MISSION_CURRENT"],
        MSG["GPS_RAW_INT"],
        MSG["EXTENDED_SYS_STATE"],
    ),
    mavlink.MAV_DATA_STREAM_POSITION: (MSG["LOCAL_POSITION_NED"], MSG["GLOBAL_POSITION_INT"]),
    mavlink.MAV_DATA_STREAM_EXTRA1: (MSG["ATTITUDE"],),
    mavlink.MAV_DATA_STREAM_EXTRA2: (MSG["VFR_HUD"],),
    mavlink.MAV_DATA_STREAM_EXTRA3: (MSG["BATTERY_STATUS"],),
}
DATA_STREAMS[mavlink.MAV_DATA_STREAM_ALL] = tuple(m for ids in DATA_STREAMS.values() for m in ids)

#: What SYS_STATUS says the vehicle has (present and enabled; all healthy).
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
#: Health: a bit of 1 means no error, so every sensor bit (all below the flag saying extended fields are used).
HEALTHY = mavlink.MAV_SYS_STATUS_EXTENSION_USED - 1


class StreamSchedule:
    """Per message id: the stream interval in seconds (None = off) and the next due time."""

    def __init__(self) -> None:
        self._intervals_s: dict[int, float | None] = {m: 1.0 / hz for m, hz in DEFAULT_RATES_HZ.items()}
        self._next_due_s: dict[int, float] = {}

    def interval_s(self, msg_id: int) -> float | None:
        """Current stream interval (None = off, or not a stream)."""
        return self._intervals_s.get(msg_id)

    def set_message_interval(self, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics (-1 off, 0 default, > 0 microseconds); False: refused."""
        if msg_id not in DEFAULT_RATES_HZ or msg_id == MSG["HEARTBEAT"]:
            return False  # cannot stream it (or must not stop the heartbeat)
        if interval_us == -1:
            self._intervals_s[msg_id] = None
        elif interval_us == 0:
            self._intervals_s[msg_id] = 1.0 / DEFAULT_RATES_HZ[msg_id]
        elif interval_us > 0:
            self._intervals_s[msg_id] = max(interval_us / 1e6, 0.01)  # at most 100 Hz
        else:
            return False
        self._next_due_s.pop(msg_id, None)
        return True

    def message_interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL's field: microseconds, -1 when off, 0 for a message that is not a stream."""
        if msg_id not in DEFAULT_RATES_HZ:
            return 0  # not available
        iv = self._intervals_s.get(msg_id)
        return -1 if iv is None else int(round(iv * 1e6))

    def request_data_stream(self, stream_id: int, rate_hz: float, start: bool) -> None:
        """Legacy REQUEST_DATA_STREAM: turn a group on at ``rate_hz`` or off; unknown groups are ignored."""
        ids = DATA_STREAMS.get(stream_id)
        if ids is None:
            return
        on = start and rate_hz > 0
        for mid in ids:
            self._intervals_s[mid] = 1.0 / rate_hz if on else None
            self._next_due_s.pop(mid, None)

    def due(self, now_s: float, *, heartbeat: bool = True) -> list[int]:
        """The message ids to send at ``now_s`` (in a fixed order), each then scheduled for its next time."""
        out = []
        for msg_id, interval in self._intervals_s.items():
            if interval is None:
                continue
            if msg_id == MSG["HEARTBEAT"] and not heartbeat:
                continue
            due = self._next_due_s.get(msg_id)
            if due is None or now_s >= due:
                out.append(msg_id)
                nxt = (due if due is not None else now_s) + interval
                self._next_due_s[msg_id] = nxt if nxt > now_s else now_s + interval
        return out

    def next_deadline(self) -> float | None:
        """Earliest time a stream is due, or None before the first :meth:`due`."""
        return min(self._next_due_s.values(), default=None)


class ProtocolVersionMessage(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (id 300, common.xml): MAVLink versions spoken x100 and two 8-byte hashes (ours: zeros)."""

    id = 300
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    ordered_fieldnames = fieldnames
    fieldtypes = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    native_format = bytearray(b"<HHHBB")
    orders = [0, 1, 2, 3, 4]
    lengths = [1, 1, 1, 8, 8]
    array_lengths = [0, 0, 0, 8, 8]
    crc_extra = 217  # MAVLINK_MSG_ID_PROTOCOL_VERSION_CRC in the C library
    unpacker = struct.Struct("<HHH8s8s")
    instance_field = None
    instance_offset = -1

    def __init__(
        self,
        version: int = 200,
        min_version: int = 100,
        max_version: int = 200,
        spec_version_hash: bytes = bytes(8),
        library_version_hash: bytes = bytes(8),
    ) -> None:
        mavlink.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = self.instance_field
        self._instance_offset = self.instance_offset
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash, self.library_version_hash = spec_version_hash, library_version_hash

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        body = self.unpacker.pack(
            self.version,
            self.min_version,
            self.max_version,
            bytes(self.spec_version_hash),
            bytes(self.library_version_hash),
        )
        return self._pack(mav, self.crc_extra, body, force_mavlink1=force_mavlink1)


def statustext(severity: int, text: str) -> Any:
    """STATUSTEXT, cut to the 50 characters the message holds."""
    return mavlink.MAVLink_statustext_message(severity, text[:50].encode())


def autopilot_version(system_id: int) -> Any:
    """AUTOPILOT_VERSION with our capabilities; the uid spells COROBOT plus the system id."""
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES,
        FLIGHT_SW_VERSION,
        0,
        0,
        0,
        [0] * 8,
        [0] * 8,
        [0] * 8,
        0,
        0,
        0x434F524F424F5400 | system_id,
        [0] * 18,
    )


def vehicle_message(msg_id: int, vehicle: KinematicVehicle, origin: GeoOrigin, t_ms: int) -> Any:
    """One telemetry message about the vehicle itself (position, attitude, battery, home); KeyError otherwise."""
    v, s, o = vehicle, vehicle.state, origin
    if msg_id == MSG["SYS_STATUS"]:
        return mavlink.MAVLink_sys_status_message(
            SENSORS,
            SENSORS,
            HEALTHY,
            100,
            int(round(v.battery_voltage_v() * 1000)),
            int(round(v.battery_current_a() * 100)),
            int(s.battery_pct),
            0,
            0,
            0,
            0,
            0,
            0,
        )
    if msg_id == MSG["LOCAL_POSITION_NED"]:
        return mavlink.MAVLink_local_position_ned_message(
            t_ms, s.north_m, s.east_m, s.depth_m, s.vn_m_s, s.ve_m_s, s.vd_m_s
        )
    if msg_id == MSG["GLOBAL_POSITION_INT"]:
        lat, lon, alt = o.ned_to_geodetic(s.north_m, s.east_m, s.depth_m)
        hdg = int(round(math.degrees(s.heading_rad) * 100)) % 36000
        return mavlink.MAVLink_global_position_int_message(
            t_ms,
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            int(round(-s.depth_m * 1000)),
            int(round(s.vn_m_s * 100)),
            int(round(s.ve_m_s * 100)),
            int(round(s.vd_m_s * 100)),
            hdg,
        )
    if msg_id == MSG["ATTITUDE"]:
        return mavlink.MAVLink_attitude_message(t_ms, 0.0, 0.0, s.heading_rad, 0.0, 0.0, s.yaw_rate_rad_s)
    if msg_id == MSG["BATTERY_STATUS"]:
        mv = int(round(v.battery_voltage_v() * 1000))
        return mavlink.MAVLink_battery_status_message(
            0,
            mavlink.MAV_BATTERY_FUNCTION_ALL,
            mavlink.MAV_BATTERY_TYPE_LION,
            32767,
            [mv] + [65535] * 9,
            int(round(v.battery_current_a() * 100)),
            int(round(s.consumed_mah)),
            -1,
            int(s.battery_pct),
        )
    if msg_id == MSG["HOME_POSITION"]:
        return mavlink.MAVLink_home_position_message(
            int(round(o.lat_deg * 1e7)),
            int(round(o.lon_deg * 1e7)),
            int(round(o.alt_m * 1000)),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(t_ms) * 1000,
        )
    if msg_id == MSG["GPS_RAW_INT"]:
        lat, lon, alt = o.ned_to_geodetic(s.north_m, s.east_m, s.depth_m)
        cog = int(round(math.degrees(math.atan2(s.ve_m_s, s.vn_m_s)) * 100)) % 36000 if s.speed_m_s > 0.01 else 65535
        return mavlink.MAVLink_gps_raw_int_message(
            t_ms * 1000,
            mavlink.GPS_FIX_TYPE_3D_FIX,
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            100,
            100,
            int(round(math.hypot(s.vn_m_s, s.ve_m_s) * 100)),
            cog,
            12,
        )
    if msg_id == MSG["VFR_HUD"]:
        _, _, alt = o.ned_to_geodetic(s.north_m, s.east_m, s.depth_m)
        throttle = int(round(100 * min(1.0, s.speed_m_s / v.limits.max_speed_m_s)))
        hdg = int(round(math.degrees(s.heading_rad))) % 360
        return mavlink.MAVLink_vfr_hud_message(s.speed_m_s, s.speed_m_s, hdg, throttle, alt, -s.vd_m_s)
    raise KeyError(msg_id)
