"""The simulated autopilot's protocol core: decoded MAVLink in, MAVLink to send out, time passed in.

Theory of operation
-------------------
:class:`AutopilotCore` is the whole autopilot minus the socket. The shell
(:mod:`sim.autopilot.server`) feeds it each decoded message with
``handle(msg, now_s)`` and calls ``step(now_s)`` once per loop turn; both
return the list of pymavlink message objects to send (all outgoing traffic is
broadcast on every link, as a flight controller does). It reads no clock and
does no I/O, so tests drive it with hand-made messages and a fake ``now``.

Identity: ``MAV_TYPE_SUBMARINE`` with ``MAV_AUTOPILOT_ARDUPILOTMEGA`` and
ArduSub's custom mode numbers (MANUAL 19, GUIDED 4, AUTO 3, POSHOLD 16,
SURFACE 9). Claiming ArduPilot's mode numbering lets MAVProxy, QGroundControl,
MAVSDK and pymavlink show and set modes by name. With it comes ArduPilot's
mission convention: item 0 of a MISSION list is the home position and is never
flown; execution starts at item 1.

Modes (what the kinematic target is):

* disarmed, or MANUAL (no pilot here): no target, the vehicle stops;
* POSHOLD: hold the position and depth where the mode was entered;
* SURFACE: hold the horizontal position, ascend to depth 0;
* GUIDED: the latest SET_POSITION_TARGET_* (held position when none; velocity
  setpoints expire after ``CRB_GUID_TMO`` s, then hold);
* AUTO: the current mission item; within the acceptance radius (item param2,
  else ``CRB_WP_RADIUS``) and after the hold time (param1, s) it emits
  MISSION_ITEM_REACHED and advances; after the last item it holds there with
  mission_state COMPLETE.

Streams: each message id has an interval (default rates in
:data:`DEFAULT_RATES_HZ`), changed by MAV_CMD_SET_MESSAGE_INTERVAL or the
legacy REQUEST_DATA_STREAM. Commands (COMMAND_LONG and COMMAND_INT) always get
a COMMAND_ACK: ACCEPTED, DENIED for bad parameters or a refused state change,
UNSUPPORTED for anything not listed in :data:`SUPPORTED_COMMANDS`.

Invariants: every command addressed to us is acknowledged exactly once per
copy received; kinematic limits always equal the parameter values in force;
``time_boot_ms`` counts from the first ``now`` seen.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from shared.errors import ConfigError
from sim.autopilot.missions import LOCAL_FRAMES, MISSION, MissionItem, MissionProtocol
from sim.autopilot.params import ParamStore
from sim.kinematics import BatteryModel, GeoOrigin, KinematicLimits, KinematicState, KinematicVehicle, Target, wrap_pi

log = logging.getLogger(__name__)

# ArduSub custom modes (the subset this simulator implements).
MODE_MANUAL = mavlink.SUB_MODE_MANUAL
MODE_GUIDED = mavlink.SUB_MODE_GUIDED
MODE_AUTO = mavlink.SUB_MODE_AUTO
MODE_POSHOLD = mavlink.SUB_MODE_POSHOLD
MODE_SURFACE = mavlink.SUB_MODE_SURFACE
MODE_NAMES = {MODE_MANUAL: "MANUAL", MODE_GUIDED: "GUIDED", MODE_AUTO: "AUTO",
              MODE_POSHOLD: "POSHOLD", MODE_SURFACE: "SURFACE"}

FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255  # 0.1.0, FIRMWARE_VERSION_TYPE_OFFICIAL

CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)

MSG = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in (
    "HEARTBEAT", "SYS_STATUS", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE",
    "BATTERY_STATUS", "MISSION_CURRENT", "HOME_POSITION", "AUTOPILOT_VERSION")}

DEFAULT_RATES_HZ: dict[int, float] = {
    MSG["HEARTBEAT"]: 1.0,
    MSG["SYS_STATUS"]: 1.0,
    MSG["LOCAL_POSITION_NED"]: 5.0,
    MSG["GLOBAL_POSITION_INT"]: 5.0,
    MSG["ATTITUDE"]: 5.0,
    MSG["BATTERY_STATUS"]: 1.0,
    MSG["MISSION_CURRENT"]: 1.0,
    MSG["HOME_POSITION"]: 0.2,
}
ONE_SHOT_ONLY = {MSG["AUTOPILOT_VERSION"]}

# REQUEST_DATA_STREAM groups (ArduPilot's grouping, restricted to what we produce).
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (MSG["SYS_STATUS"], MSG["MISSION_CURRENT"]),
    mavlink.MAV_DATA_STREAM_POSITION: (MSG["LOCAL_POSITION_NED"], MSG["GLOBAL_POSITION_INT"]),
    mavlink.MAV_DATA_STREAM_EXTRA1: (MSG["ATTITUDE"],),
    mavlink.MAV_DATA_STREAM_EXTRA3: (MSG["BATTERY_STATUS"],),
}
DATA_STREAMS[mavlink.MAV_DATA_STREAM_ALL] = tuple(m for ids in DATA_STREAMS.values() for m in ids)

SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)

RESULT_NAMES = {getattr(mavlink, n): n for n in dir(mavlink) if n.startswith("MAV_RESULT_") and n != "MAV_RESULT_ENUM_END"}

TYPEMASK_X, TYPEMASK_Y, TYPEMASK_Z = 1, 2, 4
TYPEMASK_VX, TYPEMASK_VY, TYPEMASK_VZ = 8, 16, 32
TYPEMASK_YAW = 1024


@dataclass(frozen=True, slots=True, kw_only=True)
class AutopilotConfig:
    system_id: int = 1
    component_id: int = 1  # MAV_COMP_ID_AUTOPILOT1
    origin: GeoOrigin = field(default_factory=GeoOrigin)
    battery: BatteryModel = field(default_factory=BatteryModel)
    start_north_m: float = 0.0
    start_east_m: float = 0.0
    start_depth_m: float = 0.0
    start_heading_deg: float = 0.0
    mission_item_timeout_s: float = 1.5
    mission_max_retries: int = 5

    def validate(self) -> None:
        if not 1 <= self.system_id <= 255:
            raise ConfigError("system_id", f"must be in 1..255, got {self.system_id!r}")
        if not 1 <= self.component_id <= 255:
            raise ConfigError("component_id", f"must be in 1..255, got {self.component_id!r}")
        if not self.mission_item_timeout_s > 0:
            raise ConfigError("mission_item_timeout_s", f"must be > 0, got {self.mission_item_timeout_s!r}")
        if self.mission_max_retries < 0:
            raise ConfigError("mission_max_retries", f"must be >= 0, got {self.mission_max_retries!r}")
        if self.start_depth_m < 0:
            raise ConfigError("start_depth_m", f"must be >= 0, got {self.start_depth_m!r}")
        self.origin.validate()
        self.battery.validate()


@dataclass(frozen=True, slots=True, kw_only=True)
class SimState:
    """What the simulator exposes each step (e.g. to a camera renderer). Local NED metres."""

    stamp_s: float
    north_m: float
    east_m: float
    depth_m: float
    heading_rad: float
    speed_m_s: float
    lat_deg: float
    lon_deg: float
    armed: bool
    mode: str
    battery_pct: float
    mission_seq: int


def _text(value: Any) -> str:
    if isinstance(value, bytes):
        value = value.decode("ascii", errors="replace")
    return str(value).split("\x00", 1)[0]


class AutopilotCore:
    """Pure autopilot state machine. See the module doc."""

    def __init__(self, config: AutopilotConfig | None = None, params: ParamStore | None = None) -> None:
        self.config = config or AutopilotConfig()
        self.config.validate()
        self.params = params or ParamStore()
        c = self.config
        self.vehicle = KinematicVehicle(
            self._limits(), c.battery,
            KinematicState(north_m=c.start_north_m, east_m=c.start_east_m, depth_m=c.start_depth_m,
                           heading_rad=wrap_pi(math.radians(c.start_heading_deg))))
        self._apply_params()
        self.missions = MissionProtocol(item_timeout_s=c.mission_item_timeout_s,
                                        max_retries=c.mission_max_retries)
        self.armed = False
        self.mode = MODE_MANUAL
        self.heartbeats_enabled = True  # a test hook: False mimics a silent autopilot
        self._boot_s: float | None = None
        self._last_step_s: float | None = None
        self._intervals_s: dict[int, float | None] = {m: 1.0 / hz for m, hz in DEFAULT_RATES_HZ.items()}
        self._next_due_s: dict[int, float] = {}
        # Guided
        self._guided: Target | None = None
        self._guided_is_velocity = False
        self._guided_stamp_s = 0.0
        self._hold: Target | None = None
        self._speed_override: float | None = None
        # Mission execution
        self._mission_rev = self.missions.revision[MISSION]
        self.mission_seq = 1
        self.mission_state = mavlink.MISSION_STATE_NO_MISSION
        self._hold_until_s: float | None = None
        self._last_mission_current: tuple[int, int, int] | None = None
        self._handlers: dict[str, Callable[[Any, float], list[Any]]] = {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_set_position_target_global_int,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
        }

    # -- parameters -> kinematics ----------------------------------------------------------
    def _limits(self) -> KinematicLimits:
        p = self.params
        return KinematicLimits(max_speed_m_s=p.get("CRB_SPEED_MAX"),
                               max_turn_rate_rad_s=math.radians(p.get("CRB_TURN_RATE")),
                               max_vertical_rate_m_s=p.get("CRB_DEPTH_RATE"))

    def _apply_params(self) -> None:
        self.vehicle.set_limits(self._limits())
        self.vehicle.battery = replace(self.vehicle.battery, idle_drain_pct_per_h=self.params.get("CRB_BATT_IDLE"),
                                       drain_pct_per_h_per_m_s=self.params.get("CRB_BATT_SPEED"))

    # -- time -----------------------------------------------------------------------------
    def _time_boot_ms(self, now_s: float) -> int:
        if self._boot_s is None:
            self._boot_s = now_s
        return max(0, int(round((now_s - self._boot_s) * 1000.0))) & 0xFFFFFFFF

    # -- public API -----------------------------------------------------------------------
    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get(self.mode, f"MODE_{self.mode}")

    def message_interval_s(self, msg_id: int) -> float | None:
        """Current stream interval (None = off)."""
        return self._intervals_s.get(msg_id)

    def sim_state(self, now_s: float) -> SimState:
        s = self.vehicle.state
        lat, lon, _ = self.config.origin.ned_to_geodetic(s.north_m, s.east_m, s.depth_m)
        return SimState(stamp_s=now_s, north_m=s.north_m, east_m=s.east_m, depth_m=s.depth_m,
                        heading_rad=s.heading_rad, speed_m_s=s.speed_m_s, lat_deg=lat, lon_deg=lon,
                        armed=self.armed, mode=self.mode_name, battery_pct=s.battery_pct,
                        mission_seq=self.mission_seq)

    def handle(self, msg: Any, now_s: float) -> list[Any]:
        """One decoded message in, replies out. Unknown or malformed traffic is logged and ignored."""
        self._time_boot_ms(now_s)
        kind = msg.get_type()
        if kind == "BAD_DATA":
            log.debug("ignoring undecodable bytes: %s", getattr(msg, "reason", "?"))
            return []
        if not self._addressed_to_us(msg):
            return []
        try:
            handler = self._handlers.get(kind)
            if handler is not None:
                return handler(msg, now_s)
            if kind.startswith("MISSION_"):
                out = self.missions.on_message(msg, now_s)
                out += self._sync_mission(now_s)
                return out
        except Exception:  # a malformed field must never take the autopilot down
            log.exception("error handling %s; ignored", kind)
        return []

    def step(self, now_s: float) -> list[Any]:
        """Advance the simulation to ``now_s`` and return what is due to be sent."""
        self._time_boot_ms(now_s)
        out: list[Any] = []
        dt = 0.0 if self._last_step_s is None else max(0.0, now_s - self._last_step_s)
        self._last_step_s = now_s if self._last_step_s is None else max(self._last_step_s, now_s)
        out += self.missions.poll(now_s)
        out += self._sync_mission(now_s)
        self.vehicle.set_target(self._current_target(now_s))
        if dt > 0:
            self.vehicle.step(dt)
        out += self._advance_mission(now_s)
        out += self._streams(now_s)
        return out

    # -- addressing -----------------------------------------------------------------------
    def _addressed_to_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.config.system_id) and tc in (0, self.config.component_id)

    # -- target selection -----------------------------------------------------------------
    def _hold_here(self) -> Target:
        s = self.vehicle.state
        return Target(north_m=s.north_m, east_m=s.east_m, depth_m=s.depth_m)

    def _current_target(self, now_s: float) -> Target | None:
        if not self.armed or self.mode == MODE_MANUAL:
            return None
        if self.mode in (MODE_POSHOLD, MODE_SURFACE):
            if self._hold is None:
                self._hold = self._hold_here()
                if self.mode == MODE_SURFACE:
                    self._hold = replace(self._hold, depth_m=0.0)
            return self._hold
        if self.mode == MODE_GUIDED:
            if self._guided is not None and self._guided_is_velocity and \
                    now_s - self._guided_stamp_s > self.params.get("CRB_GUID_TMO"):
                log.info("guided velocity setpoint expired; holding")
                self._guided = None
            if self._guided is None:
                self._guided = self._hold_here()
                self._guided_is_velocity = False
            return replace(self._guided, speed_m_s=self._speed_override)
        if self.mode == MODE_AUTO:
            item = self._current_item()
            if item is None:
                if self._hold is None:
                    self._hold = self._hold_here()
                return self._hold
            return replace(self._item_target(item), speed_m_s=self._speed_override)
        return None

    def _item_target(self, item: MissionItem) -> Target:
        north, east, depth = self._item_ned(item)
        return Target(north_m=north, east_m=east, depth_m=max(0.0, depth))

    def _item_ned(self, item: MissionItem) -> tuple[float, float, float]:
        o = self.config.origin
        if item.frame in LOCAL_FRAMES:
            return item.x / 1e4, item.y / 1e4, item.z
        north, east, down = o.geodetic_to_ned(item.x / 1e7, item.y / 1e7, o.alt_m)
        if item.frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            return north, east, o.alt_m - item.z  # AMSL altitude
        return north, east, -item.z  # relative to home (the surface): negative altitude = depth

    # -- mission execution ----------------------------------------------------------------
    def _flyable(self) -> list[MissionItem]:
        return self.missions.lists[MISSION]

    def _current_item(self) -> MissionItem | None:
        items = self._flyable()
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE or not 1 <= self.mission_seq < len(items):
            return None
        return items[self.mission_seq]

    def _sync_mission(self, now_s: float) -> list[Any]:
        """Notice a new/cleared mission list and restart execution at item 1."""
        rev = self.missions.revision[MISSION]
        if rev == self._mission_rev:
            return []
        self._mission_rev = rev
        self.mission_seq = 1
        self._hold_until_s = None
        self._hold = None
        n = len(self._flyable())
        if n <= 1:
            self.mission_state = mavlink.MISSION_STATE_NO_MISSION
            if self.mode == MODE_AUTO:
                self.mode = MODE_POSHOLD  # nothing left to fly: keep station
        else:
            self.mission_state = (mavlink.MISSION_STATE_ACTIVE if self.mode == MODE_AUTO
                                  else mavlink.MISSION_STATE_NOT_STARTED)
        return [self._mission_current()]

    def _advance_mission(self, now_s: float) -> list[Any]:
        if self.mode != MODE_AUTO or not self.armed:
            return []
        item = self._current_item()
        if item is None:
            return []
        north, east, depth = self._item_ned(item)
        s = self.vehicle.state
        radius = item.param2 if item.param2 > 0 else self.params.get("CRB_WP_RADIUS")
        dist = math.hypot(north - s.north_m, east - s.east_m)
        if dist > radius or abs(max(0.0, depth) - s.depth_m) > max(radius, 0.5):
            return []
        if item.param1 > 0:
            if self._hold_until_s is None:
                self._hold_until_s = now_s + item.param1
            if now_s < self._hold_until_s:
                return []
        self._hold_until_s = None
        out: list[Any] = [mavlink.MAVLink_mission_item_reached_message(item.seq)]
        if self.mission_seq + 1 < len(self._flyable()):
            self.mission_seq += 1
        else:
            self.mission_state = mavlink.MISSION_STATE_COMPLETE
            self._hold = Target(north_m=north, east_m=east, depth_m=max(0.0, depth))
            out.append(self._statustext(mavlink.MAV_SEVERITY_INFO, "Mission complete"))
        out.append(self._mission_current())
        return out

    def _mission_current(self) -> Any:
        n = len(self._flyable())
        mode = 1 if self.mode == MODE_AUTO else 2
        seq = self.mission_seq if n > 1 else 0
        return mavlink.MAVLink_mission_current_message(seq, n, self.mission_state, mode)

    def _set_mission_seq(self, seq: int, now_s: float) -> bool:
        n = len(self._flyable())
        if not 0 <= seq < n:
            return False
        self.mission_seq = max(1, seq) if n > 1 else 0
        self._hold_until_s = None
        if n > 1:
            self.mission_state = (mavlink.MISSION_STATE_ACTIVE if self.mode == MODE_AUTO
                                  else mavlink.MISSION_STATE_NOT_STARTED)
        return True

    # -- modes -----------------------------------------------------------------------------
    def _set_mode(self, custom_mode: int) -> tuple[bool, str]:
        if custom_mode not in MODE_NAMES:
            return False, f"mode {custom_mode} not supported"
        if custom_mode == MODE_AUTO and len(self._flyable()) <= 1:
            return False, "AUTO needs a mission with at least one waypoint after home"
        if custom_mode != self.mode:
            self._hold = None
            if custom_mode == MODE_GUIDED:
                self._guided = None
            if custom_mode == MODE_AUTO:
                if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
                    self.mission_seq = 1  # re-entering AUTO after completion flies the mission again
                self.mission_state = mavlink.MISSION_STATE_ACTIVE
            elif self.mode == MODE_AUTO and self.mission_state == mavlink.MISSION_STATE_ACTIVE:
                self.mission_state = mavlink.MISSION_STATE_PAUSED
            self.mode = custom_mode
        return True, ""

    def _mode_from_base(self, base_mode: int, custom_mode: int) -> int | None:
        if base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return custom_mode
        if base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED:
            return MODE_AUTO
        if base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED:
            return MODE_GUIDED
        if base_mode & (mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED):
            return MODE_MANUAL
        return None

    # -- message handlers ------------------------------------------------------------------
    def _on_set_mode(self, msg: Any, now_s: float) -> list[Any]:
        mode = self._mode_from_base(msg.base_mode, msg.custom_mode)
        ok, why = (False, "no mode in base_mode") if mode is None else self._set_mode(int(mode))
        if not ok:
            return [self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Mode change refused: {why}")]
        return [self._heartbeat()]

    def _on_command_long(self, msg: Any, now_s: float) -> list[Any]:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        return self._command(msg, msg.command, params, now_s)

    def _on_command_int(self, msg: Any, now_s: float) -> list[Any]:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
        return self._command(msg, msg.command, params, now_s)

    def _command(self, msg: Any, command: int, p: list[float], now_s: float) -> list[Any]:
        handler = SUPPORTED_COMMANDS.get(command)
        extra: list[Any] = []
        if handler is None:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        elif not all(math.isfinite(v) for v in p[:4]):
            result = mavlink.MAV_RESULT_DENIED
        else:
            result, extra = handler(self, p, now_s)
        ack = mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        log.debug("command %d -> %s", command, RESULT_NAMES.get(result, result))
        return [ack] + extra

    def _cmd_arm(self, p: list[float], now_s: float) -> tuple[int, list[Any]]:
        if p[0] == 1.0:
            if not self.armed and self.vehicle.state.battery_pct < self.params.get("CRB_BATT_ARM_MIN"):
                return mavlink.MAV_RESULT_DENIED, [self._statustext(mavlink.MAV_SEVERITY_ERROR, "Arm: battery low")]
            if not self.armed:
                self.armed = True
                self._guided = None
                self._hold = None
            return mavlink.MAV_RESULT_ACCEPTED, [self._heartbeat()]
        if p[0] == 0.0:
            self.armed = False
            return mavlink.MAV_RESULT_ACCEPTED, [self._heartbeat()]
        return mavlink.MAV_RESULT_DENIED, []

    def _cmd_do_set_mode(self, p: list[float], now_s: float) -> tuple[int, list[Any]]:
        mode = self._mode_from_base(int(p[0]), int(p[1]))
        if mode is None:
            return mavlink.MAV_RESULT_DENIED, []
        ok, why = self._set_mode(mode)
        if not ok:
            return mavlink.MAV_RESULT_DENIED, [self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Mode change refused: {why}")]
        return mavlink.MAV_RESULT_ACCEPTED, [self._heartbeat()]

    def _cmd_mission_start(self, p: list[float], now_s: float) -> tuple[int, list[Any]]:
        if len(self._flyable()) <= 1:
            return mavlink.MAV_RESULT_DENIED, [self._statustext(mavlink.MAV_SEVERITY_WARNING, "No mission to start")]
        if not self.armed:
            return mavlink.MAV_RESULT_DENIED, [self._statustext(mavlink.MAV_SEVERITY_WARNING, "Arm before mission start")]
        first = int(p[0])
        if not self._set_mission_seq(first, now_s):
            return mavlink.MAV_RESULT_DENIED, []
        self.mission_state = mavlink.MISSION_STATE_NOT_STARTED
        self._set_mode(MODE_AUTO)
        self.mission_state = mavlink.MISSION_STATE_ACTIVE
        return mavlink.MAV_RESULT_ACCEPTED, [self._heartbeat(), self._mission_current()]

    def _cmd_set_mission_current(self, p: list[float], now_s: float) -> tuple[int, list[Any]]:
        if not self._set_mission_seq(int(p[0]), now_s):
            return mavlink.MAV_RESULT_DENIED, []
        return mavlink.MAV_RESULT_ACCEPTED, [self._mission_current()]

    def _cmd_rtl(self, p: list[float], now_s: float) -> tuple[int, list[Any]]:
        self._set_mode(MODE_GUIDED)
        self._guided = Target(north_m=0.0, east_m=0.0, depth_m=0.0)
        self._guided_is_velocity = False
        return mavlink.MAV_RESULT_ACCEPTED, [self._heartbeat()]

    def _cmd_change_speed(self, p: list[float], now_s: float) -> tuple[int, list[Any]]:
        speed = p[1]
        if speed == -1.0:
            return mavlink.MAV_RESULT_ACCEPTED, []
        if speed == -2.0:
            self._speed_override = None
            return mavlink.MAV_RESULT_ACCEPTED, []
        if not 0.0 < speed <= self.params.get("CRB_SPEED_MAX"):
            return mavlink.MAV_RESULT_DENIED, []
        self._speed_override = speed
        return mavlink.MAV_RESULT_ACCEPTED, []

    def _cmd_set_message_interval(self, p: list[float], now_s: float) -> tuple[int, list[Any]]:
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id not in DEFAULT_RATES_HZ or msg_id == MSG["HEARTBEAT"]:
            return mavlink.MAV_RESULT_DENIED, []  # cannot stream it (or must not stop the heartbeat)
        if interval_us == -1:
            self._intervals_s[msg_id] = None
        elif interval_us == 0:
            self._intervals_s[msg_id] = 1.0 / DEFAULT_RATES_HZ[msg_id]
        elif interval_us > 0:
            self._intervals_s[msg_id] = max(interval_us / 1e6, 0.01)  # at most 100 Hz
        else:
            return mavlink.MAV_RESULT_DENIED, []
        self._next_due_s.pop(msg_id, None)
        return mavlink.MAV_RESULT_ACCEPTED, []

    def _cmd_get_message_interval(self, p: list[float], now_s: float) -> tuple[int, list[Any]]:
        msg_id = int(p[0])
        if msg_id in DEFAULT_RATES_HZ:
            iv = self._intervals_s.get(msg_id)
            interval_us = -1 if iv is None else int(round(iv * 1e6))
        else:
            interval_us = 0  # not available
        return mavlink.MAV_RESULT_ACCEPTED, [mavlink.MAVLink_message_interval_message(msg_id, interval_us)]

    def _cmd_request_message(self, p: list[float], now_s: float) -> tuple[int, list[Any]]:
        msg = self._one_shot(int(p[0]), now_s)
        if msg is None:
            return mavlink.MAV_RESULT_DENIED, []
        return mavlink.MAV_RESULT_ACCEPTED, [msg]

    def _cmd_request_capabilities(self, p: list[float], now_s: float) -> tuple[int, list[Any]]:
        if p[0] != 1.0:
            return mavlink.MAV_RESULT_DENIED, []
        return mavlink.MAV_RESULT_ACCEPTED, [self._autopilot_version()]

    def _on_request_data_stream(self, msg: Any, now_s: float) -> list[Any]:
        ids = DATA_STREAMS.get(msg.req_stream_id)
        if ids is None:
            return []
        on = msg.start_stop != 0 and msg.req_message_rate > 0
        for mid in ids:
            self._intervals_s[mid] = 1.0 / msg.req_message_rate if on else None
            self._next_due_s.pop(mid, None)
        return []

    # -- parameters -----------------------------------------------------------------------
    def _param_value(self, index: int) -> Any:
        name, value = self.params.by_index(index)
        return mavlink.MAVLink_param_value_message(name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32,
                                                   len(self.params), index)

    def _on_param_request_list(self, msg: Any, now_s: float) -> list[Any]:
        return [self._param_value(i) for i in range(len(self.params))]

    def _on_param_request_read(self, msg: Any, now_s: float) -> list[Any]:
        if msg.param_index >= 0:
            index = msg.param_index if self.params.by_index(msg.param_index) else None
        else:
            index = self.params.index_of(_text(msg.param_id))
        if index is None:
            log.info("PARAM_REQUEST_READ for unknown parameter %r / index %d", _text(msg.param_id), msg.param_index)
            return []
        return [self._param_value(index)]

    def _on_param_set(self, msg: Any, now_s: float) -> list[Any]:
        name = _text(msg.param_id)
        index = self.params.index_of(name)
        if index is None:
            log.info("PARAM_SET for unknown parameter %r ignored", name)
            return []
        if self.params.set(name, msg.param_value):
            self._apply_params()
        else:
            spec = self.params.spec(name)
            log.info("PARAM_SET %s=%r refused (range %g..%g)", name, msg.param_value, spec.min, spec.max)
        return [self._param_value(index)]  # the value in force, whether or not it changed

    # -- guided setpoints ------------------------------------------------------------------
    def _guided_from_mask(self, mask: int, pos: tuple[float, float, float] | None,
                          vel: tuple[float, float, float], yaw: float, now_s: float) -> list[Any]:
        if self.mode != MODE_GUIDED:
            log.debug("position target ignored: not in GUIDED (mode %s)", self.mode_name)
            return []
        values = [*(pos or (0.0, 0.0, 0.0)), *vel, yaw]
        if not all(math.isfinite(v) for v in values):
            log.info("position target with non-finite fields ignored")
            return []
        t: dict[str, float] = {}
        use_pos_xy = pos is not None and not mask & (TYPEMASK_X | TYPEMASK_Y)
        use_vel_xy = not mask & (TYPEMASK_VX | TYPEMASK_VY)
        if use_pos_xy:
            t.update(north_m=pos[0], east_m=pos[1])
        elif use_vel_xy:
            t.update(vn_m_s=vel[0], ve_m_s=vel[1])
        if pos is not None and not mask & TYPEMASK_Z:
            t["depth_m"] = max(0.0, pos[2])
        elif not mask & TYPEMASK_VZ:
            t["vd_m_s"] = vel[2]
        if not mask & TYPEMASK_YAW:
            t["yaw_rad"] = wrap_pi(yaw)
        if not t:
            log.info("position target with every supported field ignored (type_mask 0x%x): dropped", mask)
            return []
        s = self.vehicle.state
        if "north_m" not in t and "vn_m_s" not in t:
            t.update(north_m=s.north_m, east_m=s.east_m)  # keep station horizontally
        if "depth_m" not in t and "vd_m_s" not in t:
            t["depth_m"] = s.depth_m
        self._guided = Target(**t)
        self._guided_is_velocity = "vn_m_s" in t or "vd_m_s" in t
        self._guided_stamp_s = now_s
        return []

    def _on_set_position_target_local_ned(self, msg: Any, now_s: float) -> list[Any]:
        s = self.vehicle.state
        if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED:
            pos = (msg.x, msg.y, msg.z)
        elif msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
            pos = (s.north_m + msg.x, s.east_m + msg.y, s.depth_m + msg.z)
        else:
            log.info("SET_POSITION_TARGET_LOCAL_NED frame %d unsupported (use LOCAL_NED or LOCAL_OFFSET_NED)",
                     msg.coordinate_frame)
            return []
        return self._guided_from_mask(msg.type_mask, pos, (msg.vx, msg.vy, msg.vz), msg.yaw, now_s)

    def _on_set_position_target_global_int(self, msg: Any, now_s: float) -> list[Any]:
        o = self.config.origin
        if msg.coordinate_frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            alt_amsl = msg.alt
        elif msg.coordinate_frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt_amsl = o.alt_m + msg.alt
        else:
            log.info("SET_POSITION_TARGET_GLOBAL_INT frame %d unsupported", msg.coordinate_frame)
            return []
        north, east, down = o.geodetic_to_ned(msg.lat_int / 1e7, msg.lon_int / 1e7, alt_amsl)
        return self._guided_from_mask(msg.type_mask, (north, east, down), (msg.vx, msg.vy, msg.vz), msg.yaw, now_s)

    def _on_mission_set_current(self, msg: Any, now_s: float) -> list[Any]:
        if not self._set_mission_seq(msg.seq, now_s):
            return [self._statustext(mavlink.MAV_SEVERITY_ERROR, f"MISSION_SET_CURRENT: no item {msg.seq}")]
        return [self._mission_current()]

    # -- outgoing messages -----------------------------------------------------------------
    def _statustext(self, severity: int, text: str) -> Any:
        return mavlink.MAVLink_statustext_message(severity, text[:50].encode())

    def _heartbeat(self) -> Any:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode in (MODE_GUIDED, MODE_AUTO, MODE_POSHOLD, MODE_SURFACE):
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.mode == MODE_AUTO:
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if self.mode == MODE_MANUAL:
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                 base, self.mode, status, 3)

    def _autopilot_version(self) -> Any:
        return mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            0x434F524F424F5400 | self.config.system_id, [0] * 18)

    def _one_shot(self, msg_id: int, now_s: float) -> Any | None:
        if msg_id == MSG["AUTOPILOT_VERSION"]:
            return self._autopilot_version()
        if msg_id in DEFAULT_RATES_HZ:
            return self._make(msg_id, now_s)
        return None

    def _make(self, msg_id: int, now_s: float) -> Any:
        s = self.vehicle.state
        o = self.config.origin
        t_ms = self._time_boot_ms(now_s)
        if msg_id == MSG["HEARTBEAT"]:
            return self._heartbeat()
        if msg_id == MSG["SYS_STATUS"]:
            v = self.vehicle
            return mavlink.MAVLink_sys_status_message(
                SENSORS, SENSORS, SENSORS, 100, int(round(v.battery_voltage_v() * 1000)),
                int(round(v.battery_current_a() * 100)), int(s.battery_pct), 0, 0, 0, 0, 0, 0)
        if msg_id == MSG["LOCAL_POSITION_NED"]:
            return mavlink.MAVLink_local_position_ned_message(t_ms, s.north_m, s.east_m, s.depth_m,
                                                              s.vn_m_s, s.ve_m_s, s.vd_m_s)
        if msg_id == MSG["GLOBAL_POSITION_INT"]:
            lat, lon, alt = o.ned_to_geodetic(s.north_m, s.east_m, s.depth_m)
            hdg = int(round(math.degrees(s.heading_rad) * 100)) % 36000
            return mavlink.MAVLink_global_position_int_message(
                t_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                int(round(-s.depth_m * 1000)), int(round(s.vn_m_s * 100)), int(round(s.ve_m_s * 100)),
                int(round(s.vd_m_s * 100)), hdg)
        if msg_id == MSG["ATTITUDE"]:
            return mavlink.MAVLink_attitude_message(t_ms, 0.0, 0.0, s.heading_rad, 0.0, 0.0, s.yaw_rate_rad_s)
        if msg_id == MSG["BATTERY_STATUS"]:
            v = self.vehicle
            mv = int(round(v.battery_voltage_v() * 1000))
            return mavlink.MAVLink_battery_status_message(
                0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LION, 32767,
                [mv] + [65535] * 9, int(round(v.battery_current_a() * 100)), int(round(s.consumed_mah)), -1,
                int(s.battery_pct))
        if msg_id == MSG["MISSION_CURRENT"]:
            return self._mission_current()
        if msg_id == MSG["HOME_POSITION"]:
            return mavlink.MAVLink_home_position_message(
                int(round(o.lat_deg * 1e7)), int(round(o.lon_deg * 1e7)), int(round(o.alt_m * 1000)),
                0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(t_ms) * 1000)
        raise KeyError(msg_id)

    def _streams(self, now_s: float) -> list[Any]:
        out = []
        for msg_id, interval in self._intervals_s.items():
            if interval is None:
                continue
            if msg_id == MSG["HEARTBEAT"] and not self.heartbeats_enabled:
                continue
            due = self._next_due_s.get(msg_id)
            if due is None or now_s >= due:
                out.append(self._make(msg_id, now_s))
                nxt = (due if due is not None else now_s) + interval
                self._next_due_s[msg_id] = nxt if nxt > now_s else now_s + interval
        return out

    def next_deadline(self) -> float | None:
        """Earliest time something is due (stream or mission retry); the shell may sleep until then."""
        times = [t for t in self._next_due_s.values()]
        d = self.missions.next_deadline()
        if d is not None:
            times.append(d)
        return min(times) if times else None


SUPPORTED_COMMANDS: dict[int, Callable[[AutopilotCore, list[float], float], tuple[int, list[Any]]]] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: AutopilotCore._cmd_arm,
    mavlink.MAV_CMD_DO_SET_MODE: AutopilotCore._cmd_do_set_mode,
    mavlink.MAV_CMD_MISSION_START: AutopilotCore._cmd_mission_start,
    mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: AutopilotCore._cmd_set_mission_current,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: AutopilotCore._cmd_rtl,
    mavlink.MAV_CMD_DO_CHANGE_SPEED: AutopilotCore._cmd_change_speed,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: AutopilotCore._cmd_set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: AutopilotCore._cmd_get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: AutopilotCore._cmd_request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: AutopilotCore._cmd_request_capabilities,
}
