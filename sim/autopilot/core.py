"""The simulated autopilot's protocol core: decoded MAVLink in, MAVLink to send out, time passed in.

Theory of operation
-------------------
:class:`AutopilotCore` is the whole autopilot minus the socket. The shell
(:mod:`sim.autopilot.server`) feeds it each decoded message with
``handle(msg, now_s)`` and calls ``step(now_s)`` once per loop turn; both
return the list of pymavlink message objects to send (all outgoing traffic is
broadcast on every link, as a flight controller does). It reads no clock and
does no I/O, so tests drive it with hand-made messages and a fake ``now``.

Identity: ``MAV_AUTOPILOT_ARDUPILOTMEGA`` and the MAV_TYPE and custom mode
numbers of the ArduPilot vehicle ``AutopilotConfig.frame`` names (ArduSub by
default; :mod:`sim.autopilot.modes` lists every mode, implemented or refused).
Claiming ArduPilot's numbering lets MAVProxy, QGroundControl, MAVSDK and
pymavlink show and set modes by name. With it comes ArduPilot's mission
convention: item 0 of a MISSION list is the home position and is never flown;
execution starts at item 1.

Each mode has a role, and the role is what the kinematic target is:

* disarmed, or ``manual`` (MANUAL, STABILIZE, ACRO: no pilot here): no
  target, the vehicle stops;
* ``hold`` (POSHOLD, ALT_HOLD, HOLD, LOITER...): hold the position and depth
  where the mode was entered;
* ``surface`` (SURFACE, copter LAND): hold the horizontal position, go to depth 0;
* ``rtl`` (rover / copter RTL): home, at depth 0;
* ``guided``: the latest SET_POSITION_TARGET_* (held position when none;
  velocity setpoints expire after ``CRB_GUID_TMO`` s, then hold);
* ``auto``: the current mission item; within the acceptance radius (item
  param2, else ``CRB_WP_RADIUS``) and after the hold time (param1, s) it emits
  MISSION_ITEM_REACHED and advances; a DO item (DO_CHANGE_SPEED) is executed
  the moment it becomes current; after the last item it holds there with
  mission_state COMPLETE.

The rest lives beside this module, along the same lines:

* :mod:`sim.autopilot.modes`: the frames, their mode numbers and roles, and reading a mode from SET_MODE;
* :mod:`sim.autopilot.commands`: COMMAND_LONG / COMMAND_INT, one function per
  command, each acknowledged (ACCEPTED, DENIED, UNSUPPORTED);
* :mod:`sim.autopilot.guided`: SET_POSITION_TARGET_* -> a kinematic target;
* :mod:`sim.autopilot.streams`: telemetry stream rates and messages;
* :mod:`sim.autopilot.missions`: the mission protocol (upload / download);
* :mod:`sim.autopilot.params`: the parameter table;
* :mod:`sim.autopilot.ftp`: MAVFTP requests, refused at once (there are no files).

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

from corobot.shared.errors import ConfigError
from corobot.sim.autopilot import commands, ftp
from corobot.sim.autopilot.guided import global_int_position, guided_target, is_velocity_target, local_ned_position
from corobot.sim.autopilot.kinematics import (
    BatteryModel,
    GeoOrigin,
    KinematicLimits,
    KinematicState,
    KinematicVehicle,
    Target,
    wrap_pi,
)
from corobot.sim.autopilot.missions import DO_COMMANDS, LOCAL_FRAMES, MISSION, MissionItem, MissionProtocol
from corobot.sim.autopilot.modes import FRAME_BY_NAME, FRAMES, Role
from corobot.sim.autopilot.params import ParamStore
from corobot.sim.autopilot.streams import (
    DEFAULT_RATES_HZ,
    MSG,
    ProtocolVersionMessage,
    StreamSchedule,
    autopilot_version,
    statustext,
    vehicle_message,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True, kw_only=True)
class AutopilotConfig:
    frame: str = "sub"  # which ArduPilot vehicle to claim: "sub" (ArduSub), "rover" (ArduRover), "copter" (ArduCopter)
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
        if self.frame not in FRAMES:
            raise ConfigError("frame", f"must be one of {', '.join(FRAMES)}, got {self.frame!r}")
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
            self._limits(),
            c.battery,
            KinematicState(
                north_m=c.start_north_m,
                east_m=c.start_east_m,
                depth_m=c.start_depth_m,
                heading_rad=wrap_pi(math.radians(c.start_heading_deg)),
            ),
        )
        self._apply_params()
        self.missions = MissionProtocol(item_timeout_s=c.mission_item_timeout_s, max_retries=c.mission_max_retries)
        self.armed = False
        self.frame = FRAME_BY_NAME[c.frame]
        self.mode = self.frame.boot_mode  # the custom mode number, as in the heartbeat
        self.heartbeats_enabled = True  # a test hook: False mimics a silent autopilot
        self.answers_ftp = True  # a benchmark hook: False mimics the simulator before MAVFTP was refused
        self._boot_s: float | None = None
        self._last_step_s: float | None = None
        self.streams = StreamSchedule()
        # Guided
        self._guided: Target | None = None
        self._guided_is_velocity = False
        self._guided_stamp_s = 0.0
        self._hold: Target | None = None
        self.speed_override_m_s: float | None = None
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
            "FILE_TRANSFER_PROTOCOL": self._on_file_transfer_protocol,
        }
        self.dropped_ftp = 0  # FILE_TRANSFER_PROTOCOL requests too malformed to answer

    # -- parameters -> kinematics ----------------------------------------------------------
    def _limits(self) -> KinematicLimits:
        p = self.params
        return KinematicLimits(
            max_speed_m_s=p.get("CRB_SPEED_MAX"),
            max_turn_rate_rad_s=math.radians(p.get("CRB_TURN_RATE")),
            max_vertical_rate_m_s=p.get("CRB_DEPTH_RATE"),
        )

    def _apply_params(self) -> None:
        self.vehicle.set_limits(self._limits())
        self.vehicle.battery = replace(
            self.vehicle.battery,
            idle_drain_pct_per_h=self.params.get("CRB_BATT_IDLE"),
            drain_pct_per_h_per_m_s=self.params.get("CRB_BATT_SPEED"),
        )

    # -- time -----------------------------------------------------------------------------
    def _time_boot_ms(self, now_s: float) -> int:
        if self._boot_s is None:
            self._boot_s = now_s
        return max(0, int(round((now_s - self._boot_s) * 1000.0))) & 0xFFFFFFFF

    # -- public API -----------------------------------------------------------------------
    @property
    def mode_name(self) -> str:
        return self.frame.mode_name(self.mode)

    @property
    def role(self) -> Role | None:
        """What the current mode makes the vehicle do (:mod:`sim.autopilot.modes`)."""
        return self.frame.role(self.mode)

    def message_interval_s(self, msg_id: int) -> float | None:
        """Current stream interval (None = off)."""
        return self.streams.interval_s(msg_id)

    def sim_state(self, now_s: float) -> SimState:
        s = self.vehicle.state
        lat, lon, _ = self.config.origin.ned_to_geodetic(s.north_m, s.east_m, s.depth_m)
        return SimState(
            stamp_s=now_s,
            north_m=s.north_m,
            east_m=s.east_m,
            depth_m=s.depth_m,
            heading_rad=s.heading_rad,
            speed_m_s=s.speed_m_s,
            lat_deg=lat,
            lon_deg=lon,
            armed=self.armed,
            mode=self.mode_name,
            battery_pct=s.battery_pct,
            mission_seq=self.mission_seq,
        )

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
        out += self._run_do_items(now_s)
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
        role = self.role
        if not self.armed or role == "manual":
            return None
        if role in ("hold", "surface"):
            if self._hold is None:
                self._hold = self._hold_here()
                if role == "surface":
                    self._hold = replace(self._hold, depth_m=0.0)
            return self._hold
        if role == "rtl":
            return Target(north_m=0.0, east_m=0.0, depth_m=0.0, speed_m_s=self.speed_override_m_s)
        if role == "guided":
            if (
                self._guided is not None
                and self._guided_is_velocity
                and now_s - self._guided_stamp_s > self.params.get("CRB_GUID_TMO")
            ):
                log.info("guided velocity setpoint expired; holding")
                self._guided = None
            if self._guided is None:
                self._guided = self._hold_here()
                self._guided_is_velocity = False
            return replace(self._guided, speed_m_s=self.speed_override_m_s)
        if role == "auto":
            item = self._current_item()
            if item is None:
                if self._hold is None:
                    self._hold = self._hold_here()
                return self._hold
            return replace(self._item_target(item), speed_m_s=self.speed_override_m_s)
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
    def flyable(self) -> list[MissionItem]:
        return self.missions.lists[MISSION]

    def _current_item(self) -> MissionItem | None:
        items = self.flyable()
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
        n = len(self.flyable())
        if n <= 1:
            self.mission_state = mavlink.MISSION_STATE_NO_MISSION
            if self.role == "auto":
                self.mode = self.frame.default_for_role["hold"]  # nothing left to fly: keep station
        else:
            self.mission_state = (
                mavlink.MISSION_STATE_ACTIVE if self.role == "auto" else mavlink.MISSION_STATE_NOT_STARTED
            )
        return [self.mission_current()]

    def _run_do_items(self, now_s: float) -> list[Any]:
        """Execute the DO items (no position) at the mission's current seq, each once, moving past them."""
        out: list[Any] = []
        while self.role == "auto" and self.armed:
            item = self._current_item()
            if item is None or item.command not in DO_COMMANDS:
                break
            if item.command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
                speed = item.param2
                if speed > 0:  # beyond the limit the vehicle goes as fast as it can; -1 (or 0) leaves it
                    self.speed_override_m_s = min(speed, self.params.get("CRB_SPEED_MAX"))
                elif speed == -2:
                    self.speed_override_m_s = None
            out += self._next_item(self._hold_here())
        return out

    def _next_item(self, here: Target) -> list[Any]:
        """Make the next item current, or, after the last, complete the mission holding at ``here``."""
        out: list[Any] = []
        if self.mission_seq + 1 < len(self.flyable()):
            self.mission_seq += 1
        else:
            self.mission_state = mavlink.MISSION_STATE_COMPLETE
            self._hold = here
            out.append(statustext(mavlink.MAV_SEVERITY_INFO, "Mission complete"))
        out.append(self.mission_current())
        return out

    def _advance_mission(self, now_s: float) -> list[Any]:
        if self.role != "auto" or not self.armed:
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
        return [mavlink.MAVLink_mission_item_reached_message(item.seq)] + self._next_item(
            Target(north_m=north, east_m=east, depth_m=max(0.0, depth))
        )

    def mission_current(self) -> Any:
        n = len(self.flyable())
        mode = 1 if self.role == "auto" else 2
        seq = self.mission_seq if n > 1 else 0
        return mavlink.MAVLink_mission_current_message(seq, n, self.mission_state, mode)

    def set_mission_seq(self, seq: int, now_s: float) -> bool:
        n = len(self.flyable())
        if not 0 <= seq < n:
            return False
        self.mission_seq = max(1, seq) if n > 1 else 0
        self._hold_until_s = None
        if n > 1:
            self.mission_state = (
                mavlink.MISSION_STATE_ACTIVE if self.role == "auto" else mavlink.MISSION_STATE_NOT_STARTED
            )
        return True

    # -- state changes (the command handlers in sim.autopilot.commands use these too) ---------
    def set_armed(self, armed: bool) -> None:
        """Arm or disarm. Arming forgets old guided and hold targets: the vehicle starts from where it is."""
        if armed and not self.armed:
            self._guided = None
            self._hold = None
        self.armed = armed

    def set_guided(self, target: Target, now_s: float) -> None:
        """Steer towards ``target`` in GUIDED; a velocity target expires ``CRB_GUID_TMO`` s after ``now_s``."""
        self._guided = target
        self._guided_is_velocity = is_velocity_target(target)
        self._guided_stamp_s = now_s

    def set_mode(self, custom_mode: int) -> tuple[bool, str]:
        """Enter ``custom_mode``; ``(False, why)`` if refused (a mode we lack, AUTO without a mission)."""
        role = self.frame.role(custom_mode)
        if role is None:
            return False, f"{self.frame.mode_name(custom_mode)} not supported"
        if role == "auto" and len(self.flyable()) <= 1:
            return False, "AUTO needs a mission with at least one waypoint after home"
        if custom_mode != self.mode:
            self._hold = None
            if role == "guided":
                self._guided = None
            if role == "auto":
                if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
                    self.mission_seq = 1  # re-entering AUTO after completion flies the mission again
                self.mission_state = mavlink.MISSION_STATE_ACTIVE
            elif self.role == "auto" and self.mission_state == mavlink.MISSION_STATE_ACTIVE:
                self.mission_state = mavlink.MISSION_STATE_PAUSED
            self.mode = custom_mode
        return True, ""

    # -- message handlers ------------------------------------------------------------------
    def _on_set_mode(self, msg: Any, now_s: float) -> list[Any]:
        """Legacy SET_MODE, answered as ArduPilot does: a COMMAND_ACK whose command is SET_MODE's message id."""
        mode = self.frame.mode_from_base(msg.base_mode, msg.custom_mode)
        ok, why = (False, "no mode in base_mode") if mode is None else self.set_mode(int(mode))
        ack = mavlink.MAVLink_command_ack_message(
            mavlink.MAVLINK_MSG_ID_SET_MODE,
            mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED,
            0,
            0,
            msg.get_srcSystem(),
            msg.get_srcComponent(),
        )
        if not ok:
            return [ack, statustext(mavlink.MAV_SEVERITY_WARNING, f"Mode change refused: {why}")]
        return [ack, self.heartbeat()]

    def _on_command_long(self, msg: Any, now_s: float) -> list[Any]:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        return commands.execute(self, msg, msg.command, params, now_s)

    def _on_command_int(self, msg: Any, now_s: float) -> list[Any]:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
        return commands.execute(self, msg, msg.command, params, now_s)

    def _on_request_data_stream(self, msg: Any, now_s: float) -> list[Any]:
        self.streams.request_data_stream(msg.req_stream_id, msg.req_message_rate, msg.start_stop != 0)
        return []

    # -- parameters -----------------------------------------------------------------------
    def _param_value(self, index: int) -> Any:
        entry = self.params.by_index(index)
        assert entry is not None, f"parameter index {index} out of range"  # callers pass a known parameter's index
        name, value = entry
        return mavlink.MAVLink_param_value_message(
            name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32, len(self.params), index
        )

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
            spec = self.params.specs[index]
            log.info("PARAM_SET %s=%r refused (range %g..%g)", name, msg.param_value, spec.min, spec.max)
        return [self._param_value(index)]  # the value in force, whether or not it changed

    # -- guided setpoints ------------------------------------------------------------------
    def _on_set_position_target_local_ned(self, msg: Any, now_s: float) -> list[Any]:
        pos = local_ned_position(msg, self.vehicle.state)
        if pos is None:
            return []
        return self._guide(msg.type_mask, pos, (msg.vx, msg.vy, msg.vz), msg.yaw, now_s)

    def _on_set_position_target_global_int(self, msg: Any, now_s: float) -> list[Any]:
        pos = global_int_position(msg, self.config.origin)
        if pos is None:
            return []
        return self._guide(msg.type_mask, pos, (msg.vx, msg.vy, msg.vz), msg.yaw, now_s)

    def _guide(
        self, mask: int, pos: tuple[float, float, float], vel: tuple[float, float, float], yaw: float, now_s: float
    ) -> list[Any]:
        if self.role != "guided":
            log.debug("position target ignored: not in GUIDED (mode %s)", self.mode_name)
            return []
        target = guided_target(mask, pos, vel, yaw, self.vehicle.state)
        if target is not None:
            self.set_guided(target, now_s)
        return []

    def _on_file_transfer_protocol(self, msg: Any, now_s: float) -> list[Any]:
        if not self.answers_ftp:
            return []
        answer = ftp.reply(msg)
        if answer is None:
            self.dropped_ftp += 1
            return []
        return [answer]

    def _on_mission_set_current(self, msg: Any, now_s: float) -> list[Any]:
        if not self.set_mission_seq(msg.seq, now_s):
            return [statustext(mavlink.MAV_SEVERITY_ERROR, f"MISSION_SET_CURRENT: no item {msg.seq}")]
        return [self.mission_current()]

    # -- outgoing messages -----------------------------------------------------------------
    def heartbeat(self) -> Any:
        """HEARTBEAT for the current mode and arming state (the frame's MAV_TYPE and mode numbers)."""
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        role = self.role
        if role in ("guided", "auto", "hold", "surface", "rtl"):
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if role == "auto":
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if role == "manual":
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            self.frame.mav_type, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, status, 3
        )

    def one_shot(self, msg_id: int, now_s: float) -> Any | None:
        """The message MAV_CMD_REQUEST_MESSAGE asks for, or None if we do not produce it."""
        if msg_id == MSG["AUTOPILOT_VERSION"]:
            return autopilot_version(self.config.system_id)
        if msg_id == MSG["PROTOCOL_VERSION"]:
            return ProtocolVersionMessage()
        if msg_id in DEFAULT_RATES_HZ:
            return self._make(msg_id, now_s)
        return None

    def _make(self, msg_id: int, now_s: float) -> Any:
        t_ms = self._time_boot_ms(now_s)
        if msg_id == MSG["HEARTBEAT"]:
            return self.heartbeat()
        if msg_id == MSG["MISSION_CURRENT"]:
            return self.mission_current()
        if msg_id == MSG["EXTENDED_SYS_STATE"]:
            landed = mavlink.MAV_LANDED_STATE_IN_AIR if self.armed else mavlink.MAV_LANDED_STATE_ON_GROUND
            return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)
        return vehicle_message(msg_id, self.vehicle, self.config.origin, t_ms)

    def _streams(self, now_s: float) -> list[Any]:
        return [self._make(msg_id, now_s) for msg_id in self.streams.due(now_s, heartbeat=self.heartbeats_enabled)]

    def next_deadline(self) -> float | None:
        """Earliest time something is due (stream or mission retry); the shell may sleep until then."""
        times = [t for t in (self.streams.next_deadline(), self.missions.next_deadline()) if t is not None]
        return min(times, default=None)
