"""The vehicle's MAVLink protocol core: decoded messages in, messages to send out, time passed in.

Theory of operation
-------------------
:class:`MavlinkCore` is the whole ground-side adapter minus the socket (the way
:class:`sim.autopilot.core.AutopilotCore` is the autopilot minus its socket).
The shell (:mod:`vehicle.mavlink_adapter`) feeds it each decoded message with
``handle(msg, now_s)`` and calls ``step(now_s)`` once per loop turn; both
return the pymavlink messages to send. It reads no clock and does no I/O.

It is a *reconciler*: the executive states intent (``goto``, ``hold``); the
core keeps the autopilot converging on it:

* **which autopilot**: the first HEARTBEAT from an autopilot (not a GCS) picks
  the target and, from its ``autopilot`` and ``type``, the mode table
  (:func:`shared.autopilot_modes.mode_table`: ArduSub, ArduRover, ArduCopter,
  PX4). One it cannot drive sets :attr:`fatal`, a line naming what it saw,
  and nothing is ever commanded.
* **link**: no target HEARTBEAT for ``heartbeat_timeout_s`` mission seconds
  (and ``heartbeat_min_wall_s`` wall seconds, for a loaded host under a
  time-scaled rehearsal: ``wall_s`` is the shell's monotonic clock) makes
  ``link_ok`` False; in-flight commands and transfers are dropped and redone
  when it returns. Our GCS HEARTBEAT goes out every ``gcs_heartbeat_period_s``.
* **mode and arming**: guided (``mode="guided"``, or while holding) or mission
  (``mode="mission"`` once the plan is uploaded), armed. Whenever the
  heartbeat disagrees and no command is in flight, MAV_CMD_DO_SET_MODE (the
  table's params) or MAV_CMD_COMPONENT_ARM_DISARM goes out; retried every
  ``command_timeout_s`` (confirmation counting up) up to ``command_retries``
  times. An accepted command is given until the next heartbeat (at most
  ``command_timeout_s``) to show in it, except that arming follows an accepted
  mode change at once; after a refusal it waits twice that before asking
  again. So it re-modes after someone else changed the mode, and re-arms
  after a reboot.
  Before the first time it was ready, ``mode_refusals`` refusals in a row of
  the same request set :attr:`fatal` (with the refusal and the autopilot's
  last STATUSTEXT): setup fails in seconds with the reason, not at its timeout.
  Except in mission mode, where guided is only where the vehicle waits for its
  plan: an autopilot that refuses its guided mode (MAVSDK's server-side
  autopilot allows no Hold) is left in the mode it is in until the plan is
  uploaded (logged once, :attr:`guided_refused`), and a later ``hold()`` is
  flown as a one-waypoint mission at the position last reported.
* **guided plan**: the current waypoint is sent when it changes (and, for
  SET_POSITION_TARGET_LOCAL_NED, every ``setpoint_period_s``); within
  ``acceptance_radius_m`` the next becomes current; ``hold()`` targets the
  position last reported. ArduPilot gets SET_POSITION_TARGET_LOCAL_NED; PX4
  gets MAV_CMD_DO_REPOSITION (COMMAND_INT, lat/lon from the home position).
* **mission plan**: ``goto`` uploads the plan (:class:`MissionClient`), item 0
  home for ArduPilot, waypoints MAV_FRAME_GLOBAL_RELATIVE_ALT_INT at
  ``-depth_m``; then MAV_CMD_MISSION_START (ArduPilot only, best effort: a
  refusal or silence is logged, not retried) and the mission mode. Progress
  comes from MISSION_CURRENT.

Positions: local NED metres from LOCAL_POSITION_NED, heading from ATTITUDE;
local <-> geodetic through HOME_POSITION (:mod:`shared.geodesy`). An
autopilot that sends GLOBAL_POSITION_INT but no LOCAL_POSITION_NED (GPS only,
no local estimate) is placed in the same frame: HOME_POSITION gives home both
as latitude/longitude and as local x/y, so :func:`shared.geodesy.origin_of`
recovers the local origin and each GLOBAL_POSITION_INT becomes local metres
(down from ``relative_alt``, the height above home); ArduPilot guided
setpoints then go as SET_POSITION_TARGET_GLOBAL_INT (latitude/longitude from
the same origin), since a local NED setpoint needs the local estimate the
autopilot lacks. Until it has a position the core is not :meth:`ready`, and
:meth:`setup_failure` / :meth:`position_failure` say in one line which
messages are missing. Once LOCAL_POSITION_NED is heard, GLOBAL_POSITION_INT
is ignored (the autopilot's own local estimate wins). BAD_DATA is
counted and dropped; an exception while handling one message is logged and
that message dropped, never raised to the shell.
"""

from __future__ import annotations

import collections
import logging
import math
import os
from dataclasses import dataclass
from typing import Any, Callable, Literal, Sequence

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from corobot.shared import geodesy  # noqa: E402
from corobot.shared.autopilot_modes import (  # noqa: E402
    AUTOPILOT_CHOICES,
    FlightMode,
    ModeTable,
    UnsupportedAutopilot,
    enum_name,
)
from corobot.shared.autopilot_modes import mode_table as lookup_mode_table  # noqa: E402
from corobot.shared.errors import ConfigError, CorobotError  # noqa: E402
from corobot.vehicle.interface import VehicleState  # noqa: E402
from corobot.vehicle.mavlink_mission import MissionClient, MissionTransfer  # noqa: E402

log = logging.getLogger("corobot.vehicle.mavlink_adapter")  # one logger for the adapter, its core and mission client

RESULT_NAMES = {
    getattr(mavlink, n): n for n in dir(mavlink) if n.startswith("MAV_RESULT_") and n != "MAV_RESULT_ENUM_END"
}
POSITION_ONLY_MASK = 0b0000_1101_1111_1000  # use x, y, z; ignore velocity, acceleration, yaw, yaw rate


@dataclass(frozen=True, slots=True, kw_only=True)
class MavlinkConfig:
    connection: str = "udpin:127.0.0.1:14550"  # where `corobot sim` (udpout:127.0.0.1:14550) sends
    source_system: int = 255
    source_component: int = 190  # MAV_COMP_ID_MISSIONPLANNER
    target_system: int = 0  # 0: the first autopilot heard
    target_component: int = 1
    baud: int = 57600  # serial links only
    autopilot: str = "auto"  # mode family: from the HEARTBEAT, or ardusub / ardurover / arducopter / px4
    mode: Literal["guided", "mission"] = "guided"
    acceptance_radius_m: float = 2.0
    depth_m: float = 0.0  # depth at which waypoints are flown
    heartbeat_timeout_s: float = 3.0
    # ...and at least this many wall seconds: under a time-scaled rehearsal (x40: 3 s is 75 ms of wall
    # time) a loaded host's stall of the loop must not read as a lost autopilot. No effect at x1.
    heartbeat_min_wall_s: float = 2.0
    setup_timeout_s: float = 30.0  # wall seconds setup() waits for the autopilot
    command_timeout_s: float = 1.0
    command_retries: int = 5
    mode_refusals: int = 3  # refusals in a row of a mode change or arming that fail the setup
    mission_timeout_s: float = 1.5
    mission_retries: int = 5
    setpoint_period_s: float = 1.0
    gcs_heartbeat_period_s: float = 1.0
    signing_key: str | None = None
    tlog_path: str = ""  # write every MAVLink message in and out here (tlog format); "" for none

    def validate(self) -> None:
        if not self.connection.strip():
            raise ConfigError("connection", "must name a MAVLink endpoint, e.g. udpin:127.0.0.1:14550")
        for name in ("source_system", "source_component"):
            if not 1 <= getattr(self, name) <= 255:
                raise ConfigError(name, f"must be in 1..255, got {getattr(self, name)!r}")
        if not 0 <= self.target_system <= 255:
            raise ConfigError("target_system", f"must be in 0..255, got {self.target_system!r}")
        if not (isinstance(self.baud, int) and self.baud > 0):
            raise ConfigError("baud", f"must be a positive whole number of bits/s, e.g. 57600, got {self.baud!r}")
        if self.autopilot not in AUTOPILOT_CHOICES:
            raise ConfigError("autopilot", f"must be one of {', '.join(AUTOPILOT_CHOICES)}, got {self.autopilot!r}")
        if self.mode not in ("guided", "mission"):
            raise ConfigError("mode", f"must be 'guided' or 'mission', got {self.mode!r}")
        for name in (
            "acceptance_radius_m",
            "heartbeat_timeout_s",
            "setup_timeout_s",
            "command_timeout_s",
            "mission_timeout_s",
            "setpoint_period_s",
            "gcs_heartbeat_period_s",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(name, f"must be > 0, got {getattr(self, name)!r}")
        for name in ("command_retries", "mission_retries"):
            if getattr(self, name) < 0:
                raise ConfigError(name, f"must be >= 0, got {getattr(self, name)!r}")
        if self.mode_refusals < 1:
            raise ConfigError("mode_refusals", f"must be >= 1, got {self.mode_refusals!r}")
        if self.depth_m < 0:
            raise ConfigError("depth_m", f"must be >= 0, got {self.depth_m!r}")
        if not self.heartbeat_min_wall_s >= 0:
            raise ConfigError("heartbeat_min_wall_s", f"must be >= 0, got {self.heartbeat_min_wall_s!r}")
        if self.signing_key is not None and not self.signing_key.strip():
            raise ConfigError("signing_key", "must not be empty (leave it unset to disable signing)")


@dataclass(frozen=True, slots=True)
class _Pose:
    """Local NED position (m) and horizontal velocity (m/s), from LOCAL_POSITION_NED or GLOBAL_POSITION_INT."""

    x: float
    y: float
    z: float
    vx: float
    vy: float


@dataclass(slots=True)
class _Command:
    command: int
    params: tuple[float, ...]  # 7 values; for COMMAND_INT params 5 and 6 are the int32 x and y
    on_done: Callable[[int | None], None]
    frame: int | None = None  # None: COMMAND_LONG; else COMMAND_INT in this frame
    attempts: int = 0
    deadline_s: float = 0.0


class MavlinkCore:
    """The adapter's pure state machine; see the module doc. handle()/step() return what to send."""

    def __init__(self, config: MavlinkConfig | None = None) -> None:
        self.config = config or MavlinkConfig()
        self.config.validate()
        self.target: tuple[int, int] | None = None
        self.modes: ModeTable | None = None
        self.identity = ""  # "MAV_AUTOPILOT_..., MAV_TYPE_..." of the target, once heard
        self.fatal: str | None = None  # why this autopilot cannot be driven (setup fails with it)
        self.first_heartbeat_s: float | None = None  # mission time the target was first heard
        self.capabilities: int | None = None
        self.flight_sw_version: int | None = None
        self.home: tuple[float, float, float, float, float, float] | None = None  # lat, lon, alt, x, y, z
        self.last_error: str | None = None
        self.last_statustext: str | None = None
        self.bad_packets = 0
        self.dropped = 0  # messages whose handling raised (logged, dropped)
        self._out: list[Any] = []
        self.missions = MissionClient(
            self._out.append,
            timeout_s=self.config.mission_timeout_s,
            retries=self.config.mission_retries,
            on_finish=self._on_transfer_finished,
        )
        self.mission_seq: int | None = None
        self.mission_total: int | None = None
        self._now = 0.0
        self._wall = 0.0
        self._last_hb_s: float | None = None
        self._last_hb_wall = -math.inf
        self._hb: Any = None
        self._link_was_ok = False
        self._ever_linked = False
        self._ever_ready = False
        self._pos: _Pose | None = None
        self._pos_stamp_s = 0.0
        self._local_seen = False  # a LOCAL_POSITION_NED was heard: GLOBAL_POSITION_INT is not used for position
        self._global_seen = False
        self._global_heading: float | None = None  # GLOBAL_POSITION_INT.hdg, radians, when it gives one
        self._yaw: float | None = None
        # every position report since the last take_position_reports(), with the autopilot's own time,
        # so images can be placed even when several reports were read in one go (vehicle/camera/pose.py)
        self._reports: collections.deque = collections.deque(maxlen=256)
        self._unmarked = 0  # reports since the shell last said when its read ended (mark_read)
        self._cmd_queue: list[_Command] = []
        self._cmd_inflight: _Command | None = None
        self._reconcile_after_s = 0.0  # no mode/arming command before this (after a refusal)
        self._settling: tuple[str, int | None, int, float] | None = None  # (kind, mode, heartbeats then, until)
        self._hb_count = 0
        self._refusals: tuple[str, int] = ("", 0)  # (what was refused, how many times in a row)
        self._next_gcs_hb_s = 0.0
        self._plan: list[tuple[float, float]] = []
        self._plan_index = 0
        self._holding = False
        self._hold_target: tuple[float, float, float] | None = None
        self._last_setpoint: tuple[float, float, float] | None = None
        self._next_setpoint_s = 0.0
        self._reposition_after_s = 0.0
        self._mission_uploaded = False  # the autopilot holds our current plan
        self._mission_started = False
        self._wanted: Literal["guided", "mission"] = "guided"
        self._av_requested_s: float | None = None
        self._home_requested_s: float | None = None
        self.guided_refused: str | None = None  # mission mode: why the guided mode is not asked for (see the doc)

    # -- the two entry points ----------------------------------------------------------------
    def handle(self, msg: Any, now_s: float, wall_s: float | None = None) -> list[Any]:
        """One received message; returns what to send. Never raises for a bad message."""
        self._now, self._wall = now_s, now_s if wall_s is None else wall_s
        try:
            self._dispatch(msg)
        except Exception:  # one odd message must not stop the vehicle process
            self.dropped += 1
            log.exception("error handling %s; dropped", getattr(msg, "get_type", lambda: "?")())
        return self._flush()

    def step(self, now_s: float, wall_s: float | None = None) -> list[Any]:
        """One loop turn at mission time ``now_s`` (``wall_s``: monotonic wall time); returns what to send."""
        self._now, self._wall = now_s, now_s if wall_s is None else wall_s
        link_ok = self.link_ok()
        if link_ok != self._link_was_ok:
            if link_ok:
                log.info("autopilot %s heartbeat %s", self.target, "regained" if self._ever_linked else "heard")
                self._ever_linked = True
            else:
                log.warning(
                    "autopilot %s heartbeat lost (> %g s); dropping in-flight commands",
                    self.target,
                    self.config.heartbeat_timeout_s,
                )
                self._on_link_lost()
            self._link_was_ok = link_ok
        if now_s >= self._next_gcs_hb_s:
            self._out.append(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
                )
            )
            self._next_gcs_hb_s = now_s + self.config.gcs_heartbeat_period_s
        if link_ok and self.target is not None and self.modes is not None and self.fatal is None:
            self._request_info(now_s)
            self._pump_commands(now_s)
            self.missions.pump(now_s)
            self._reconcile(now_s)
            self._fly(now_s)
            if not self._ever_ready and self.ready():
                self._ever_ready = True
        return self._flush()

    def hold_here(self) -> list[Any]:
        """The messages that leave the vehicle holding where it is (sent at shutdown)."""
        if self.link_ok() and self._pos is not None and self.target is not None and self.modes is not None:
            self._send_setpoint((self._pos.x, self._pos.y, self._pos.z))
            self._pump_commands(self._now)
        return self._flush()

    # -- intent ------------------------------------------------------------------------------
    def goto(self, waypoints_ned_m: Sequence[tuple[float, float]]) -> None:
        plan = [(float(n), float(e)) for n, e in waypoints_ned_m]
        for i, (n, e) in enumerate(plan):
            if not (math.isfinite(n) and math.isfinite(e)):
                raise ValueError(f"waypoint {i} is not finite: {(n, e)!r}")
        self._plan = plan
        self._plan_index = 0
        self._holding = not plan
        self._hold_target = None
        self._last_setpoint = None
        if self.config.mode == "mission" and plan:
            self._mission_uploaded = False
            self._mission_started = False
            if self.missions.busy and self.transfer is not None and self.transfer.kind == "upload":
                self.missions.cancel(self.target)
        # In mission mode guided is wanted until the plan is uploaded, then mission (see _fly_mission).
        self._wanted = "guided"

    def hold(self) -> None:
        if self.config.mode == "mission" and self.guided_refused is not None and self._pos is not None:
            log.info(
                "holding at (%.1f, %.1f) m as a one-waypoint mission: %s", self._pos.x, self._pos.y, self.guided_refused
            )
            self.goto([(self._pos.x, self._pos.y)])
            return
        self._plan = []
        self._plan_index = 0
        self._holding = True
        self._hold_target = None
        self._last_setpoint = None
        self._wanted = "guided"

    def command(
        self,
        command: int,
        params: Sequence[float],
        on_done: Callable[[int | None], None] | None = None,
        frame: int | None = None,
    ) -> None:
        """Queue a COMMAND_LONG (or COMMAND_INT in ``frame``); ``on_done(result)`` gets the MAV_RESULT, or None."""
        p = tuple(float(v) for v in params) + (0.0,) * (7 - len(params))
        self._cmd_queue.append(_Command(command, p[:7], on_done or (lambda result: None), frame))

    # -- mission operations beyond goto (download / clear), non-blocking ---------------------
    @property
    def transfer(self) -> MissionTransfer | None:
        """The latest mission transfer (busy, done or failed), or None."""
        return self.missions.transfer

    def start_mission_download(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> MissionTransfer:
        return self.missions.download(self._tgt(), mission_type, self._now)

    def start_mission_clear(self, mission_type: int = mavlink.MAV_MISSION_TYPE_ALL) -> MissionTransfer:
        return self.missions.clear(self._tgt(), mission_type, self._now)

    def start_mission_upload(
        self, items: list[Any], mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION
    ) -> MissionTransfer:
        """Upload pymavlink MISSION_ITEM_INT messages (seq 0..n-1) of ``mission_type``."""
        return self.missions.upload(self._tgt(), items, mission_type, self._now)

    def take_outgoing(self) -> list[Any]:
        """Messages queued outside handle()/step() (e.g. by start_mission_*); the shell sends them."""
        return self._flush()

    # -- queries -----------------------------------------------------------------------------
    def link_ok(self) -> bool:
        if self._last_hb_s is None:
            return False
        return (
            self._now - self._last_hb_s <= self.config.heartbeat_timeout_s
            or self._wall - self._last_hb_wall <= self.config.heartbeat_min_wall_s
        )

    def armed(self) -> bool:
        return bool(self._hb is not None and self._hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def mode_name(self) -> str:
        if self._hb is None:
            return "UNKNOWN"
        if self.modes is not None:
            return self.modes.mode_name(self._hb.custom_mode)
        try:
            return mavutil.mode_string_v10(self._hb)
        except Exception:
            return f"MODE_{self._hb.custom_mode}"

    @property
    def wanted_mode(self) -> FlightMode | None:
        """The mode to be in; None when any will do (mission mode, guided refused, no plan uploaded yet)."""
        if self.modes is None:
            return None
        if self._wanted == "mission":
            return self.modes.mission
        return None if self.guided_refused is not None else self.modes.guided

    def in_mode(self, mode: FlightMode | None) -> bool:
        if mode is None or self._hb is None:
            return False
        assert self.modes is not None, "a mode comes from the mode table, so there is one"
        return self.modes.is_in(self._hb.custom_mode, mode)

    def _mode_ok(self) -> bool:
        wanted = self.wanted_mode
        return (wanted is None and self.guided_refused is not None) or self.in_mode(wanted)

    def ready(self) -> bool:
        """Heard, driveable, capabilities read, home known where needed, armed, in the wanted mode."""
        if self.fatal is not None or not self.link_ok() or self.capabilities is None or self._hb is None:
            return False
        assert self.modes is not None, "a heartbeat was adopted and not fatal, so it picked a mode table"
        if self.home is None and (self.config.mode == "mission" or self.modes.guided_by == "reposition"):
            return False
        if self._pos is None:
            return False
        return self.armed() and self._mode_ok()

    @property
    def position_from_global(self) -> bool:
        """True when positions come from GLOBAL_POSITION_INT (no LOCAL_POSITION_NED heard)."""
        return self._pos is not None and not self._local_seen

    def position_failure(self) -> str | None:
        """Why there is no position, in one line, or None when there is one."""
        if self._pos is not None:
            return None
        if self._global_seen:
            return (
                "it sends GLOBAL_POSITION_INT but no LOCAL_POSITION_NED and never reported HOME_POSITION, "
                "so its positions cannot be placed in the survey's local frame"
            )
        return "it sends no position: neither LOCAL_POSITION_NED nor GLOBAL_POSITION_INT"

    def setup_failure(self) -> str:
        """Why :meth:`ready` is False, in one line (the shell adds where and how long it waited)."""
        if self.fatal is not None:
            return self.fatal
        if self._hb is None:
            return "no HEARTBEAT from an autopilot"
        assert self.modes is not None, "a heartbeat was adopted and not fatal, so it picked a mode table"
        who = f"autopilot {self.target} ({self.identity})"
        if self.capabilities is None:
            return f"{who} never answered the AUTOPILOT_VERSION request"
        if self.home is None and (self.config.mode == "mission" or self.modes.guided_by == "reposition"):
            return f"{who} never reported HOME_POSITION (needed to send it positions as latitude/longitude)"
        if self._pos is None:
            return f"{who} has no position: {self.position_failure()}"
        wanted = self.wanted_mode.name if self.wanted_mode is not None else self.mode_name()
        return (
            f"{who} did not reach mode {wanted} and armed (now mode {self.mode_name()}, "
            f"armed {self.armed()}; last error: {self.last_error})"
        )

    def mark_read(self, read_s: float) -> None:
        """The shell's read that delivered the latest reports ended at ``read_s``: none of them arrived later.

        Stamps are only ever moved later: a ``now`` read before a read that was then delayed (a loaded host)
        would make a report look early, and the least-delay mapping of vehicle/node.py would keep that error.
        """
        for i in range(len(self._reports) - self._unmarked, len(self._reports)):
            r = self._reports[i]
            if read_s > r[0]:
                self._reports[i] = (read_s, *r[1:])
        self._unmarked = 0

    def take_position_reports(self) -> list[tuple[float, float, float, float, float, float]]:
        """(arrival_s, autopilot_time_s, north_m, east_m, depth_m, heading_rad) of each LOCAL_POSITION_NED
        since the last call, oldest first (at most 256 kept)."""
        out = list(self._reports)
        self._reports.clear()
        self._unmarked = 0
        return out

    def state(self) -> VehicleState | None:
        if self._pos is None:
            return None
        p = self._pos
        heading = (
            self._yaw
            if self._yaw is not None
            else self._global_heading
            if self._global_heading is not None
            else math.atan2(p.vy, p.vx)
        )
        return VehicleState(
            stamp_s=self._pos_stamp_s,
            north_m=p.x,
            east_m=p.y,
            depth_m=p.z,
            heading_rad=heading,
            speed_m_s=math.hypot(p.vx, p.vy),
            armed=self.armed(),
            mode=self.mode_name(),
            link_ok=self.link_ok(),
        )

    # -- internals: receiving ----------------------------------------------------------------
    def _flush(self) -> list[Any]:
        out, self._out[:] = list(self._out), []
        return out

    def _tgt(self) -> tuple[int, int]:
        if self.target is None:
            raise CorobotError("no autopilot heard yet: call setup() first")
        return self.target

    def _dispatch(self, msg: Any) -> None:
        kind = msg.get_type()
        now_s = self._now
        if kind == "BAD_DATA":
            self.bad_packets += 1
            if self.bad_packets in (1, 10, 100) or self.bad_packets % 1000 == 0:
                log.info(
                    "ignored %d undecodable/unsigned MAVLink packets (last: %s)",
                    self.bad_packets,
                    getattr(msg, "reason", ""),
                )
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return
            if self.target is None:
                # Only the autopilot component itself (not a camera or gimbal beside it) says what to drive.
                if self.config.target_system not in (0, src[0]) or self.config.target_component not in (0, src[1]):
                    return
                self._adopt(msg, src)
            if src == self.target:
                self._hb = msg
                self._hb_count += 1
                if self.first_heartbeat_s is None:
                    self.first_heartbeat_s = now_s
                self._last_hb_s = now_s
                self._last_hb_wall = self._wall
            return
        if self.target is None or src[0] != self.target[0]:
            return
        ts = getattr(msg, "target_system", None)
        if ts not in (None, 0, self.config.source_system):
            return  # addressed to another GCS
        if kind == "LOCAL_POSITION_NED":
            self._pos, self._pos_stamp_s = _Pose(msg.x, msg.y, msg.z, msg.vx, msg.vy), now_s
            heading = self._yaw if self._yaw is not None else math.atan2(msg.vy, msg.vx)
            self._report_position(now_s, msg.time_boot_ms / 1000.0, msg.x, msg.y, msg.z, heading)
            if not self._local_seen and self._global_seen:
                log.info("autopilot sends LOCAL_POSITION_NED: positions from it, no longer from GLOBAL_POSITION_INT")
            self._local_seen = True
        elif kind == "GLOBAL_POSITION_INT":
            self._on_global_position(msg, now_s)
        elif kind == "ATTITUDE":
            self._yaw = msg.yaw
        elif kind == "AUTOPILOT_VERSION":
            if self.capabilities is None:
                log.info("autopilot capabilities 0x%x, flight sw 0x%08x", msg.capabilities, msg.flight_sw_version)
            self.capabilities, self.flight_sw_version = msg.capabilities, msg.flight_sw_version
        elif kind == "HOME_POSITION":
            self.home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0, msg.x, msg.y, msg.z)
        elif kind == "COMMAND_ACK":
            self._on_command_ack(msg, now_s)
        elif kind == "MISSION_CURRENT":
            self.mission_seq, self.mission_total = msg.seq, getattr(msg, "total", None)
        elif kind in (
            "MISSION_REQUEST_INT",
            "MISSION_REQUEST",
            "MISSION_ACK",
            "MISSION_COUNT",
            "MISSION_ITEM_INT",
            "MISSION_ITEM",
        ):
            self.missions.on_message(msg, self.target, now_s)
        elif kind == "STATUSTEXT":
            self.last_statustext = str(msg.text).split("\x00", 1)[0]
            log.info("autopilot says: %s", self.last_statustext)

    def _on_global_position(self, msg: Any, now_s: float) -> None:
        """GLOBAL_POSITION_INT -> local NED about the origin HOME_POSITION implies (see the module docstring)."""
        first = not self._global_seen
        self._global_seen = True
        if self._local_seen or self.home is None:
            return
        lat0, lon0, _ = self._origin()
        north, east, _ = geodesy.geodetic_to_ned(lat0, lon0, 0.0, msg.lat / 1e7, msg.lon / 1e7)
        down = self.home[5] - msg.relative_alt / 1000.0  # relative_alt: mm above home, which sits at local z_h
        if not all(math.isfinite(v) for v in (north, east, down)):
            return
        if self._pos is None or first:
            log.info(
                "autopilot sends no LOCAL_POSITION_NED: positions from GLOBAL_POSITION_INT about its "
                "HOME_POSITION (flat earth, shared/geodesy.py)"
            )
        self._pos, self._pos_stamp_s = _Pose(north, east, down, msg.vx / 100.0, msg.vy / 100.0), now_s
        self._global_heading = None if msg.hdg == 65535 else math.radians(msg.hdg / 100.0)
        heading = (
            self._yaw
            if self._yaw is not None
            else (self._global_heading if self._global_heading is not None else math.atan2(msg.vy, msg.vx))
        )
        self._report_position(now_s, msg.time_boot_ms / 1000.0, north, east, down, heading)

    def _report_position(
        self, now_s: float, autopilot_s: float, north: float, east: float, down: float, heading: float
    ) -> None:
        """One position report for the camera's pose history (:meth:`take_position_reports`)."""
        self._reports.append((now_s, autopilot_s, north, east, down, heading))
        self._unmarked = min(self._unmarked + 1, len(self._reports))

    def _adopt(self, hb: Any, src: tuple[int, int]) -> None:
        """The first autopilot heard becomes the target; its heartbeat picks the mode table."""
        self.target = (src[0], self.config.target_component or src[1])
        self.identity = f"{enum_name('MAV_AUTOPILOT', hb.autopilot)}, {enum_name('MAV_TYPE', hb.type)}"
        try:
            self.modes = lookup_mode_table(hb.autopilot, hb.type, self.config.autopilot)
        except UnsupportedAutopilot as exc:
            self.fatal = f"autopilot {self.target}: {exc}"
            log.error(self.fatal)
            return
        how = "" if self.config.autopilot == "auto" else f" (as {self.config.autopilot}, from the config)"
        log.info(
            "heard autopilot %d/%d: %s -> %s modes%s: guided %s, mission %s",
            *src,
            self.identity,
            self.modes.family,
            how,
            self.modes.guided.name,
            self.modes.mission.name,
        )

    def _on_link_lost(self) -> None:
        if self._cmd_inflight is not None:
            self._cmd_inflight.on_done(None)
        for cmd in self._cmd_queue:
            cmd.on_done(None)
        self._cmd_inflight = None
        self._cmd_queue = []
        lost = self.missions.abandon("link lost")
        if lost is not None and lost.kind == "upload" and self.config.mode == "mission":
            self._mission_uploaded = False  # upload again when the link returns
        self._av_requested_s = None if self.capabilities is None else self._av_requested_s
        self._last_setpoint = None
        self._reconcile_after_s = 0.0  # re-arm / re-mode as soon as the heartbeat returns
        self._settling = None
        if self.config.mode == "mission" and not self._mission_uploaded:
            self._mission_started = False

    # -- internals: commands -----------------------------------------------------------------
    def _pump_commands(self, now_s: float) -> None:
        c = self._cmd_inflight
        if c is not None and now_s >= c.deadline_s:
            if c.attempts > self.config.command_retries:
                self._cmd_inflight = None
                self.last_error = f"command {c.command} got no COMMAND_ACK after {c.attempts} attempts"
                log.warning(self.last_error)
                c.on_done(None)
            else:
                self._send_command(c, now_s)
        if self._cmd_inflight is None and self._cmd_queue:
            c = self._cmd_queue.pop(0)
            self._cmd_inflight = c
            self._send_command(c, now_s)

    def _send_command(self, c: _Command, now_s: float) -> None:
        if c.frame is None:
            self._out.append(
                mavlink.MAVLink_command_long_message(*self._tgt(), c.command, min(c.attempts, 255), *c.params)
            )
        else:
            p = c.params
            self._out.append(
                mavlink.MAVLink_command_int_message(
                    *self._tgt(), c.frame, c.command, 0, 0, *p[:4], int(p[4]), int(p[5]), p[6]
                )
            )
        c.attempts += 1
        c.deadline_s = now_s + self.config.command_timeout_s

    def _on_command_ack(self, msg: Any, now_s: float) -> None:
        c = self._cmd_inflight
        if c is None or msg.command != c.command:
            return
        if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
            c.deadline_s = now_s + self.config.command_timeout_s * 3
            return
        self._cmd_inflight = None
        if msg.result != mavlink.MAV_RESULT_ACCEPTED:
            self.last_error = f"command {c.command} refused: {RESULT_NAMES.get(msg.result, msg.result)}"
            log.warning(self.last_error)
        c.on_done(msg.result)

    def _request_info(self, now_s: float) -> None:
        retry = self.config.command_timeout_s * (self.config.command_retries + 1)
        if self.capabilities is None and (self._av_requested_s is None or now_s - self._av_requested_s > retry):
            self._av_requested_s = now_s

            def fallback(result: int | None) -> None:
                if result != mavlink.MAV_RESULT_ACCEPTED and self.capabilities is None:
                    self.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,))

            self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,), fallback)
        if self.home is None and (self._home_requested_s is None or now_s - self._home_requested_s > retry):
            self._home_requested_s = now_s
            self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_HOME_POSITION,))

    def _reconcile(self, now_s: float) -> None:
        """Bring mode and arming in line with what is wanted, one command at a time."""
        if now_s < self._reconcile_after_s or self._cmd_inflight is not None or self._cmd_queue or self._hb is None:
            return
        wanted = self.wanted_mode
        mode_ok = self._mode_ok()
        if self._settling is not None:  # an accepted command the heartbeat may not show yet
            kind, custom_mode, hb_count, until_s = self._settling
            if self._hb_count > hb_count or now_s >= until_s:
                self._settling = None  # a fresh heartbeat (or enough time) says how things are
            elif kind == "arming":
                return
            elif wanted is not None and custom_mode == wanted.custom_mode:
                mode_ok = True  # ArduPilot and PX4 ack a mode change once made: arm without waiting for a heartbeat
        if not mode_ok:
            if self._wanted == "mission" and not self._mission_uploaded:
                return
            # with a table, no wanted mode means guided was refused, and then any mode is ok (_mode_ok)
            assert self.modes is not None and wanted is not None, "_reconcile runs only from step()"
            what = f"mode {wanted.name} ({self.modes.family} custom mode {wanted.custom_mode})"
            self.command(
                mavlink.MAV_CMD_DO_SET_MODE, wanted.set_mode_params, self._reconciled(what, "mode", wanted.custom_mode)
            )
        elif not self.armed():
            self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,), self._reconciled("arming", "arming", None))

    def _reconciled(self, what: str, kind: str, custom_mode: int | None) -> Callable[[int | None], None]:
        def done(result: int | None) -> None:
            backoff = self.config.command_timeout_s
            if result == mavlink.MAV_RESULT_ACCEPTED:
                self._refusals = ("", 0)
                self._settling = (kind, custom_mode, self._hb_count, self._now + backoff)
                return
            self._reconcile_after_s = self._now + 2 * backoff  # after a refusal or silence, wait longer
            self._refusals = (what, self._refusals[1] + 1 if self._refusals[0] == what else 1)
            if not self._ever_ready and self._refusals[1] >= self.config.mode_refusals:
                why = "no COMMAND_ACK" if result is None else RESULT_NAMES.get(result, str(result))
                said = f"; it last said {self.last_statustext!r}" if self.last_statustext else ""
                assert self.modes is not None, "made by _reconcile, which runs only with a mode table"
                if (
                    self.config.mode == "mission"
                    and kind == "mode"
                    and self.guided_refused is None
                    and custom_mode == self.modes.guided.custom_mode
                ):
                    # guided is only where a mission-mode vehicle waits for its plan: wait in the mode it is in
                    self.guided_refused = f"the autopilot refused {what} {self._refusals[1]} times: {why}{said}"
                    self._refusals = ("", 0)
                    self._reconcile_after_s = self._now
                    log.warning(
                        "%s; waiting for the plan in mode %s, then %s",
                        self.guided_refused,
                        self.mode_name(),
                        self.modes.mission.name,
                    )
                    return
                self.fatal = (
                    f"autopilot {self.target} ({self.identity}, driven as {self.modes.family}) refused "
                    f"{what} {self._refusals[1]} times in a row: {why}{said}"
                )
                log.error(self.fatal)

        return done

    # -- internals: flying -------------------------------------------------------------------
    def _origin(self) -> tuple[float, float, float]:
        assert self.home is not None, "every caller checks for HOME_POSITION first"
        lat_h, lon_h, alt_h, x_h, y_h, _ = self.home
        return (*geodesy.origin_of(lat_h, lon_h, x_h, y_h), alt_h)

    def _send_setpoint(self, target: tuple[float, float, float]) -> None:
        north, east, depth = target
        assert self.modes is not None, "step() and hold_here() drive only once a heartbeat picked a mode table"
        if self.modes.guided_by == "local_ned" and self.position_from_global and self.home is not None:
            # no local estimate on the autopilot: the same point as latitude/longitude (frame relative to home)
            lat0, lon0, _ = self._origin()
            lat, lon, _ = geodesy.ned_to_geodetic(lat0, lon0, 0.0, north, east)
            self._out.append(
                mavlink.MAVLink_set_position_target_global_int_message(
                    0,
                    *self._tgt(),
                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    POSITION_ONLY_MASK,
                    round(lat * 1e7),
                    round(lon * 1e7),
                    self.home[5] - depth,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
            return
        if self.modes.guided_by == "local_ned":
            self._out.append(
                mavlink.MAVLink_set_position_target_local_ned_message(
                    0,
                    *self._tgt(),
                    mavlink.MAV_FRAME_LOCAL_NED,
                    POSITION_ONLY_MASK,
                    north,
                    east,
                    depth,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
            return
        if self.home is None:
            return
        lat0, lon0, _ = self._origin()
        lat, lon, _ = geodesy.ned_to_geodetic(lat0, lon0, 0.0, north, east)

        # PX4's "go to": ground speed default (-1), switch to Hold if not in it, yaw unchanged (NaN).
        def done(result: int | None) -> None:
            if result != mavlink.MAV_RESULT_ACCEPTED and self._last_setpoint == target:
                self._last_setpoint = None  # say it again after setpoint_period_s
                self._reposition_after_s = self._now + self.config.setpoint_period_s

        self.command(
            mavlink.MAV_CMD_DO_REPOSITION,
            (-1, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, math.nan, round(lat * 1e7), round(lon * 1e7), -depth),
            done,
            frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        )

    def _fly(self, now_s: float) -> None:
        if self.config.mode == "mission" and self._plan and not self._holding:
            self._fly_mission()
            return
        assert self.modes is not None, "step() and hold_here() drive only once a heartbeat picked a mode table"
        if not self.in_mode(self.modes.guided):
            self._last_setpoint = None  # say it again once back in guided
            return
        target: tuple[float, float, float] | None = None
        if self._plan and self._pos is not None:
            while self._plan_index < len(self._plan):
                n, e = self._plan[self._plan_index]
                if (
                    math.hypot(n - self._pos.x, e - self._pos.y) > self.config.acceptance_radius_m
                    or self._plan_index == len(self._plan) - 1
                ):
                    break
                self._plan_index += 1
            n, e = self._plan[self._plan_index]
            target = (n, e, self.config.depth_m)
        elif self._holding and self._pos is not None:
            if self._hold_target is None:
                self._hold_target = (self._pos.x, self._pos.y, self._pos.z)
            target = self._hold_target
        if target is None:
            return
        if self.modes.guided_by == "local_ned":  # a stream: said again every setpoint_period_s
            due = target != self._last_setpoint or now_s >= self._next_setpoint_s
        else:  # a command, acknowledged: said once, again only after a refusal (and a pause)
            due = target != self._last_setpoint and now_s >= self._reposition_after_s
        if due:
            self._send_setpoint(target)
            self._last_setpoint = target
            self._next_setpoint_s = now_s + self.config.setpoint_period_s

    def _mission_items(self) -> list[Any]:
        assert self.modes is not None and self.home is not None, "_fly_mission uploads only with both"
        lat0, lon0, alt_h = self._origin()
        tgt = self._tgt()
        items = []
        if self.modes.home_item:  # ArduPilot: item 0 is home, never flown
            lat_h, lon_h = self.home[0], self.home[1]
            items.append(
                mavlink.MAVLink_mission_item_int_message(
                    *tgt,
                    0,
                    mavlink.MAV_FRAME_GLOBAL_INT,
                    mavlink.MAV_CMD_NAV_WAYPOINT,
                    0,
                    1,
                    0,
                    0,
                    0,
                    0,
                    int(round(lat_h * 1e7)),
                    int(round(lon_h * 1e7)),
                    alt_h,
                    mavlink.MAV_MISSION_TYPE_MISSION,
                )
            )
        for n, e in self._plan:
            lat, lon, _ = geodesy.ned_to_geodetic(lat0, lon0, 0.0, n, e)
            items.append(
                mavlink.MAVLink_mission_item_int_message(
                    *tgt,
                    len(items),
                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    mavlink.MAV_CMD_NAV_WAYPOINT,
                    0,
                    1,
                    0,
                    self.config.acceptance_radius_m,
                    0,
                    float("nan"),
                    int(round(lat * 1e7)),
                    int(round(lon * 1e7)),
                    -self.config.depth_m,
                    mavlink.MAV_MISSION_TYPE_MISSION,
                )
            )
        return items

    def _fly_mission(self) -> None:
        assert self.modes is not None, "step() and hold_here() drive only once a heartbeat picked a mode table"
        if not self._mission_uploaded:
            if self.home is None or self.missions.busy:
                return
            self._wanted = "guided"
            self.start_mission_upload(self._mission_items())
            return
        if not self._mission_started and self._cmd_inflight is None:
            self._mission_started = True
            if self.modes.home_item:  # ArduPilot; PX4 starts the mission on entering AUTO.MISSION

                def started(result: int | None) -> None:
                    if result != mavlink.MAV_RESULT_ACCEPTED:  # the mode change below starts it as well
                        log.info(
                            "MISSION_START not accepted (%s); relying on the mode change",
                            "no ack" if result is None else RESULT_NAMES.get(result, result),
                        )

                self.command(mavlink.MAV_CMD_MISSION_START, (0, 0), started)
            self._wanted = "mission"
        if self.mission_seq is not None:
            first = 1 if self.modes.home_item else 0
            if self.mission_seq >= first:
                self._plan_index = min(self.mission_seq - first, len(self._plan) - 1)

    # -- internals: mission transfers --------------------------------------------------------
    def _on_transfer_finished(self, t: MissionTransfer, ok: bool, result: str) -> None:
        # In mission mode, whether the autopilot holds the MISSION list decides when to start (_fly_mission).
        if t.kind == "upload" and self.config.mode == "mission" and t.mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self._mission_uploaded = ok
            if not ok:
                self.last_error = f"mission upload failed: {result}"
