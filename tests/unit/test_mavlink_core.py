"""vehicle.mavlink_core.MavlinkCore driven by a scripted autopilot (hand-made heartbeats and acks) and a fake 'now'.

The mode numbers expected here are typed from the flight stacks' own documentation, not read from the code
under test: ArduSub and ArduCopter GUIDED 4 / AUTO 3, ArduRover GUIDED 15 / AUTO 10 (ArduPilot's "Flight
modes" pages and mode.h); PX4 custom_mode = main_mode << 16 | sub_mode << 24 with AUTO = 4, LOITER = 3,
MISSION = 4 (px4_custom_mode.h).
"""

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from corobot.vehicle.mavlink_core import MavlinkConfig, MavlinkCore

AP = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARDU, PX4 = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_AUTOPILOT_PX4
PX4_LOITER = 4 << 16 | 3 << 24  # 0x03040000
PX4_MISSION = 4 << 16 | 4 << 24  # 0x04040000
FAMILIES = [  # (autopilot, MAV_TYPE, boot custom mode, guided DO_SET_MODE params 1-3, mission params, heartbeat modes)
    pytest.param(ARDU, mavlink.MAV_TYPE_SUBMARINE, 19, (CUSTOM, 4, 0), (CUSTOM, 3, 0), (4, 3), id="ArduSub"),
    pytest.param(ARDU, mavlink.MAV_TYPE_GROUND_ROVER, 0, (CUSTOM, 15, 0), (CUSTOM, 10, 0), (15, 10), id="ArduRover"),
    pytest.param(
        ARDU, mavlink.MAV_TYPE_SURFACE_BOAT, 0, (CUSTOM, 15, 0), (CUSTOM, 10, 0), (15, 10), id="ArduRover-boat"
    ),
    pytest.param(ARDU, mavlink.MAV_TYPE_QUADROTOR, 0, (CUSTOM, 4, 0), (CUSTOM, 3, 0), (4, 3), id="ArduCopter"),
    pytest.param(ARDU, mavlink.MAV_TYPE_HEXAROTOR, 0, (CUSTOM, 4, 0), (CUSTOM, 3, 0), (4, 3), id="ArduCopter-hexa"),
    pytest.param(
        PX4, mavlink.MAV_TYPE_SUBMARINE, 1 << 16, (None, 4, 3), (None, 4, 4), (PX4_LOITER, PX4_MISSION), id="PX4"
    ),
]


def wire(msg, mav=AP):
    """Pack as the autopilot would and decode as the adapter would: realistic decoded messages."""
    return mav.decode(bytearray(msg.pack(mav)))


def of(out, kind):
    return [m for m in out if m.get_type() == kind]


class ScriptedAutopilot:
    """Answers the core like a flight controller: heartbeats, acks, AUTOPILOT_VERSION, HOME_POSITION, positions.

    ``refuse[command] = MAV_RESULT`` refuses that command; ``silent`` commands get no ack at all.
    DO_SET_MODE takes param2 as the custom mode (ArduPilot) or param2/param3 as PX4's main/sub mode.
    """

    def __init__(
        self, autopilot=ARDU, mav_type=mavlink.MAV_TYPE_SUBMARINE, mode=19, home=(42.0, -71.0, 5.0), px4_modes=None
    ):
        self.autopilot, self.mav_type, self.mode, self.armed = autopilot, mav_type, mode, False
        self.px4_modes = autopilot == PX4 if px4_modes is None else px4_modes
        self.home = home
        self.pos = (0.0, 0.0, 0.0)
        self.refuse: dict[int, int] = {}
        self.silent: set[int] = set()
        self.heartbeats = True
        self.commands = []  # (command, params) as received
        self.command_ints = []
        self.statustext = None
        self.mission, self.mission_count = [], 0

    def heartbeat(self):
        base = CUSTOM | (ARMED if self.armed else 0)
        return wire(
            mavlink.MAVLink_heartbeat_message(
                self.mav_type, self.autopilot, base, self.mode, mavlink.MAV_STATE_ACTIVE, 3
            )
        )

    def telemetry(self, now):
        n, e, d = self.pos
        return [wire(mavlink.MAVLink_local_position_ned_message(int(now * 1000), n, e, d, 0.0, 0.0, 0.0))]

    def react(self, out):
        replies = []
        for m in out:
            kind = m.get_type()
            if kind == "COMMAND_LONG":
                self.commands.append((m.command, (m.param1, m.param2, m.param3)))
                replies += self._command(m.command, m)
            elif kind == "COMMAND_INT":
                self.command_ints.append(m)
                replies += self._command(m.command, m)
            elif kind == "MISSION_COUNT":  # the mission protocol, autopilot side: request each item in turn
                self.mission, self.mission_count = [], m.count
                replies.append(wire(mavlink.MAVLink_mission_request_int_message(255, 190, 0, 0)))
            elif kind == "MISSION_ITEM_INT" and m.seq == len(self.mission):
                self.mission.append(m)
                replies.append(
                    wire(
                        mavlink.MAVLink_mission_request_int_message(255, 190, m.seq + 1, 0)
                        if len(self.mission) < self.mission_count
                        else mavlink.MAVLink_mission_ack_message(255, 190, mavlink.MAV_MISSION_ACCEPTED, 0)
                    )
                )
        return replies

    def _command(self, command, m):
        if command in self.silent:
            return []
        result = self.refuse.get(command, mavlink.MAV_RESULT_ACCEPTED)
        replies = [wire(mavlink.MAVLink_command_ack_message(command, result, 0, 0, 255, 190))]
        if self.statustext and result != mavlink.MAV_RESULT_ACCEPTED:
            replies.append(
                wire(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_WARNING, self.statustext.encode()))
            )
        if result != mavlink.MAV_RESULT_ACCEPTED:
            return replies
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            self.mode = (int(m.param2) << 16 | int(m.param3) << 24) if self.px4_modes else int(m.param2)
        elif command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = m.param1 == 1
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE and m.param1 == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            replies.append(
                wire(
                    mavlink.MAVLink_autopilot_version_message(
                        mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0
                    )
                )
            )
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE and m.param1 == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            lat, lon, alt = self.home
            replies.append(
                wire(
                    mavlink.MAVLink_home_position_message(
                        round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
                    )
                )
            )
        return replies


class Run:
    """The core and a scripted autopilot exchanging messages each 0.1 s of fake time."""

    def __init__(self, ap=None, **config):
        self.ap = ap or ScriptedAutopilot()
        self.core = MavlinkCore(MavlinkConfig(**config))
        self.t = 0.0
        self.sent = []

    def turn(self, dt=0.1):
        self.t = round(self.t + dt, 9)
        inbound = ([self.ap.heartbeat()] if self.ap.heartbeats else []) + self.ap.telemetry(self.t)
        out = []
        for msg in inbound:
            out += self.core.handle(msg, self.t)
        out += self.core.step(self.t)
        while out:  # replies may cause more traffic (acks -> next command) within the same turn
            self.sent += out
            replies = self.ap.react(out)
            out = [m for r in replies for m in self.core.handle(r, self.t)]
        return self

    def until(self, cond, max_s=30.0, what="condition"):
        end = self.t + max_s
        while self.t < end:
            self.turn()
            if cond():
                return self.t
        raise AssertionError(f"{what} not reached in {max_s} s: {self.core.setup_failure()}")


@pytest.mark.parametrize("autopilot,mav_type,boot,guided,mission,hb_modes", FAMILIES)
def test_each_family_gets_its_own_mode_numbers(autopilot, mav_type, boot, guided, mission, hb_modes):
    run = Run(ScriptedAutopilot(autopilot, mav_type, boot), mode="mission")
    run.until(run.core.ready, what="ready")
    assert run.ap.armed and run.ap.mode == hb_modes[0]
    set_modes = [p for c, p in run.ap.commands if c == mavlink.MAV_CMD_DO_SET_MODE]
    assert set_modes and set_modes[0][1:] == guided[1:]
    assert int(set_modes[0][0]) & CUSTOM
    run.core.goto([(10.0, 0.0), (10.0, 10.0)])
    run.until(lambda: run.ap.mode == hb_modes[1], what="mission mode")
    set_modes = [p for c, p in run.ap.commands if c == mavlink.MAV_CMD_DO_SET_MODE]
    assert set_modes[-1][1:] == mission[1:]
    run.turn()  # the next heartbeat says so
    assert run.core.state().mode == run.core.modes.mission.name


def test_px4_mode_is_read_from_main_and_sub_mode_bytes_only():
    ap = ScriptedAutopilot(PX4, mavlink.MAV_TYPE_QUADROTOR, 1 << 16)
    run = Run(ap)
    run.until(run.core.ready, what="ready")
    assert (ap.mode >> 16) & 0xFF == 4 and (ap.mode >> 24) & 0xFF == 3 and ap.mode == 0x0304_0000
    assert run.core.state().mode == "AUTO.LOITER"
    ap.mode |= 0x1234  # the reserved low half set by a newer PX4: still Hold, nothing to re-send
    before = len(ap.commands)
    run.until(lambda: run.t > 5)
    assert not [c for c, _ in ap.commands[before:] if c == mavlink.MAV_CMD_DO_SET_MODE]


def test_px4_guided_positions_go_as_do_reposition_in_latitude_longitude():
    ap = ScriptedAutopilot(PX4, mavlink.MAV_TYPE_SUBMARINE, 1 << 16, home=(42.0, -71.0, 0.0))
    run = Run(ap, depth_m=3.0)
    run.until(run.core.ready, what="ready")
    # 111.19508 m is 0.001 deg of latitude on the 6 371 008.8 m sphere (2 pi R / 360 = 111 195.08 m)
    run.core.goto([(111.19508, 0.0)])
    run.until(lambda: ap.command_ints, what="DO_REPOSITION")
    m = ap.command_ints[-1]
    assert m.command == mavlink.MAV_CMD_DO_REPOSITION and m.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert (m.x, m.y) == (420_010_000, -710_000_000) and m.z == -3.0
    assert m.param2 == mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE and math.isnan(m.param4)
    assert not of(run.sent, "SET_POSITION_TARGET_LOCAL_NED")  # PX4 Hold does not take those
    n = len(ap.command_ints)
    run.until(lambda: run.t > 8)
    assert len(ap.command_ints) == n  # said once (acknowledged), not streamed


def test_ardupilot_guided_positions_stream_as_local_ned_setpoints():
    run = Run(depth_m=2.0)
    run.until(run.core.ready, what="ready")
    run.core.goto([(5.0, -4.0)])
    t0 = run.t
    run.until(lambda: run.t > t0 + 3.05)
    sps = of(run.sent, "SET_POSITION_TARGET_LOCAL_NED")
    assert sps and (sps[-1].x, sps[-1].y, sps[-1].z) == (5.0, -4.0, 2.0)
    assert 3 <= len(sps) <= 5  # on change, then every setpoint_period_s (1 s)


@pytest.mark.parametrize("autopilot,first_seq", [(ARDU, 0), (PX4, 0)])
def test_mission_items_home_first_for_ardupilot_only(autopilot, first_seq):
    ap = ScriptedAutopilot(autopilot, mavlink.MAV_TYPE_SUBMARINE, 19 if autopilot == ARDU else 1 << 16)
    run = Run(ap, mode="mission")
    run.until(run.core.ready, what="ready")
    run.core.goto([(111.19508, 0.0)])
    run.turn()
    count = of(run.sent, "MISSION_COUNT")[-1]
    items = run.core.transfer.items
    assert count.count == len(items) == (2 if autopilot == ARDU else 1)
    assert items[-1].x == 420_010_000 and items[-1].frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    if autopilot == ARDU:
        assert (items[0].x, items[0].y) == (420_000_000, -710_000_000)  # home


@pytest.mark.parametrize(
    "autopilot,mav_type,names",
    [
        (mavlink.MAV_AUTOPILOT_GENERIC, mavlink.MAV_TYPE_SUBMARINE, ("MAV_AUTOPILOT_GENERIC", "MAV_TYPE_SUBMARINE")),
        (ARDU, mavlink.MAV_TYPE_FIXED_WING, ("MAV_AUTOPILOT_ARDUPILOTMEGA", "MAV_TYPE_FIXED_WING")),
        (mavlink.MAV_AUTOPILOT_PPZ, mavlink.MAV_TYPE_QUADROTOR, ("MAV_AUTOPILOT_PPZ", "MAV_TYPE_QUADROTOR")),
    ],
)
def test_an_autopilot_it_cannot_drive_is_refused_in_one_line_and_never_commanded(autopilot, mav_type, names):
    run = Run(ScriptedAutopilot(autopilot, mav_type, 0))
    run.until(lambda: run.core.fatal is not None, max_s=1.0, what="refusal")
    run.until(lambda: run.t > 5)
    msg = run.core.fatal
    assert "\n" not in msg and all(n in msg for n in names) and "[mavlink] autopilot" in msg
    assert run.core.setup_failure() == msg and not run.core.ready()
    assert not of(run.sent, "COMMAND_LONG") and not of(run.sent, "COMMAND_INT")
    assert of(run.sent, "HEARTBEAT")  # still a polite GCS


def test_the_autopilot_key_drives_a_generic_autopilot_with_px4_modes():
    run = Run(
        ScriptedAutopilot(mavlink.MAV_AUTOPILOT_GENERIC, mavlink.MAV_TYPE_SUBMARINE, 0, px4_modes=True), autopilot="px4"
    )
    run.until(run.core.ready, what="ready")
    assert run.core.fatal is None and run.ap.mode == PX4_LOITER


def test_remodes_and_rearms_after_someone_else_changes_the_mode():
    run = Run()
    run.until(run.core.ready, what="ready")
    run.ap.mode, run.ap.armed = 19, False  # a pilot switched to MANUAL and disarmed
    t0 = run.t
    run.until(lambda: run.ap.mode == 4 and run.ap.armed, max_s=5.0, what="GUIDED and armed again")
    assert run.t - t0 <= 3.0  # a command at once, the arming after the mode's ack back-off (1 s)


def test_refusals_before_setup_fail_fast_with_the_reason_and_the_autopilots_words():
    ap = ScriptedAutopilot(PX4, mavlink.MAV_TYPE_SUBMARINE, 1 << 16)
    ap.refuse[mavlink.MAV_CMD_DO_SET_MODE] = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    ap.statustext = "Hold mode not available"
    run = Run(ap)
    t = run.until(lambda: run.core.fatal is not None, max_s=20.0, what="fatal")
    assert t < 10.0  # 3 refusals, 2 s apart: not the 20-30 s setup timeout
    msg = run.core.fatal
    assert "AUTO.LOITER" in msg and "TEMPORARILY_REJECTED" in msg and "3 times" in msg
    assert "Hold mode not available" in msg and "\n" not in msg


def test_refusals_after_setup_are_retried_not_fatal():
    run = Run()
    run.until(run.core.ready, what="ready")
    run.ap.refuse[mavlink.MAV_CMD_DO_SET_MODE] = mavlink.MAV_RESULT_DENIED
    run.ap.mode = 19
    run.until(lambda: run.t > 30)
    assert run.core.fatal is None and "DENIED" in run.core.last_error
    del run.ap.refuse[mavlink.MAV_CMD_DO_SET_MODE]
    run.until(lambda: run.ap.mode == 4, max_s=5.0, what="GUIDED once allowed")


def test_silent_mission_start_does_not_block_the_mission_mode():
    ap = ScriptedAutopilot()
    ap.silent.add(mavlink.MAV_CMD_MISSION_START)
    run = Run(ap, mode="mission")
    run.until(run.core.ready, what="ready")
    run.core.goto([(3.0, 0.0)])
    run.until(lambda: ap.mode == 3, max_s=15.0, what="AUTO without a MISSION_START ack")
    starts = [c for c, _ in ap.commands if c == mavlink.MAV_CMD_MISSION_START]
    assert len(starts) == 6  # tried once (and its 5 retries), never again
    run.until(lambda: run.t > 40, max_s=60)
    assert len([c for c, _ in ap.commands if c == mavlink.MAV_CMD_MISSION_START]) == 6


def test_heartbeat_loss_drops_commands_and_link_returns():
    run = Run()
    run.until(run.core.ready, what="ready")
    run.ap.heartbeats = False
    run.until(lambda: not run.core.link_ok(), max_s=5.0, what="link loss")
    assert not run.core.state().link_ok and not run.core.ready()
    run.ap.heartbeats = True
    run.until(run.core.ready, max_s=5.0, what="ready again")


def test_bad_input_is_counted_never_raised():
    core = MavlinkCore(MavlinkConfig())
    bad = mavlink.MAVLink_bad_data(b"\xfd\x00", "invalid MAVLink CRC")
    assert core.handle(bad, 0.1) == [] and core.bad_packets == 1
    core.handle(ScriptedAutopilot().heartbeat(), 0.2)

    class Broken:  # a message whose fields do not decode as expected
        def get_type(self):
            return "COMMAND_ACK"

        def get_srcSystem(self):
            return 1

        def get_srcComponent(self):
            return 1

    core._cmd_inflight = None
    core.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,))
    core.step(0.3)
    assert core.handle(Broken(), 0.4) == [] and core.dropped == 1


def test_targets_only_the_chosen_system_and_ignores_gcs_heartbeats():
    core = MavlinkCore(MavlinkConfig(target_system=7))
    gcs = wire(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
    core.handle(gcs, 0.1)
    core.handle(ScriptedAutopilot().heartbeat(), 0.2)  # system 1
    assert core.target is None
    seven = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    core.handle(wire(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SUBMARINE, ARDU, 0, 19, 4, 3), seven), 0.3)
    assert core.target == (7, 1) and core.modes.family == "ArduSub"


def test_a_camera_beside_the_autopilot_is_not_taken_for_it():
    core = MavlinkCore(MavlinkConfig())
    camera = mavlink.MAVLink(None, srcSystem=1, srcComponent=mavlink.MAV_COMP_ID_CAMERA)
    core.handle(
        wire(
            mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 4, 3),
            camera,
        ),
        0.1,
    )
    assert core.target is None and core.fatal is None
    core.handle(ScriptedAutopilot().heartbeat(), 0.2)
    assert core.target == (1, 1) and core.modes.family == "ArduSub" and core.fatal is None


class GpsOnlyAutopilot(ScriptedAutopilot):
    """Heartbeats and GLOBAL_POSITION_INT, no LOCAL_POSITION_NED (a GPS-only rover, an ArduSub without a local
    estimate). Home sits at local (5, -3, 0) m, so the local origin is not home itself."""

    def __init__(self, *args, global_position=True, home_xy=(5.0, -3.0), **kwargs):
        super().__init__(*args, **kwargs)
        self.global_position, self.home_xy = global_position, home_xy
        self.latlon = self.home[:2]
        self.relative_alt_m = 0.0

    def telemetry(self, now):
        if not self.global_position:
            return []
        lat, lon = self.latlon
        return [
            wire(
                mavlink.MAVLink_global_position_int_message(
                    int(now * 1000),
                    round(lat * 1e7),
                    round(lon * 1e7),
                    0,
                    round(self.relative_alt_m * 1000),
                    100,
                    0,
                    0,
                    9000,
                )
            )
        ]  # 1 m/s north, heading 90 deg

    def _command(self, command, m):
        replies = super()._command(command, m)
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE and m.param1 == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            lat, lon, alt = self.home
            replies[-1] = wire(
                mavlink.MAVLink_home_position_message(
                    round(lat * 1e7), round(lon * 1e7), round(alt * 1000), *self.home_xy, 0.0, [1, 0, 0, 0], 0, 0, 0
                )
            )
        return replies


def test_an_autopilot_with_only_global_position_is_placed_and_guided_through_its_home():
    """Hand-computed: 1 deg of latitude is R pi / 180 = 111 195.08 m (R = 6 371 008.8 m). The autopilot is
    20 m north and 10 m east of home, 2 m below it; home is at local (5, -3): the vehicle is at (25, 7, 2)."""
    ap = GpsOnlyAutopilot(home=(42.0, -71.0, 5.0))
    ap.latlon = (42.0 + 20.0 / 111_195.08, -71.0 + 10.0 / (111_195.08 * math.cos(math.radians(42.0))))
    ap.relative_alt_m = -2.0
    run = Run(ap)
    run.until(run.core.ready, what="ready on GLOBAL_POSITION_INT alone")
    s = run.core.state()
    assert (s.north_m, s.east_m, s.depth_m) == pytest.approx((25.0, 7.0, 2.0), abs=0.01)
    assert s.heading_rad == pytest.approx(math.pi / 2, abs=1e-6) and s.speed_m_s == pytest.approx(1.0)
    run.core.goto([(35.0, 7.0)])  # 10 m north of the vehicle: 30 m north of home, 10 m east
    run.until(lambda: of(run.sent, "SET_POSITION_TARGET_GLOBAL_INT"), max_s=3.0, what="a global setpoint")
    assert not of(run.sent, "SET_POSITION_TARGET_LOCAL_NED")  # it has no local estimate to aim in
    sp = of(run.sent, "SET_POSITION_TARGET_GLOBAL_INT")[-1]
    assert sp.coordinate_frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert sp.lat_int == round((42.0 + 30.0 / 111_195.08) * 1e7)
    assert sp.lon_int == round((-71.0 + 10.0 / (111_195.08 * math.cos(math.radians(42.0)))) * 1e7)
    assert sp.alt == pytest.approx(0.0)  # depth_m 0: home's height


def test_local_position_wins_over_global_once_heard():
    ap = GpsOnlyAutopilot()
    run = Run(ap)
    run.until(run.core.ready, what="ready")
    run.core.handle(wire(mavlink.MAVLink_local_position_ned_message(0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0)), run.t)
    run.until(lambda: run.t > 2.0, max_s=3.0)
    s = run.core.state()
    assert (s.north_m, s.east_m, s.depth_m) == (1.0, 2.0, 3.0) and not run.core.position_from_global


def test_no_position_at_all_is_never_ready_and_says_why_in_one_line():
    ap = GpsOnlyAutopilot(global_position=False)
    run = Run(ap)
    with pytest.raises(AssertionError):
        run.until(run.core.ready, max_s=10.0)
    why = run.core.setup_failure()
    assert "neither LOCAL_POSITION_NED nor GLOBAL_POSITION_INT" in why and "\n" not in why
    assert run.core.state() is None


class NoHoldPx4(ScriptedAutopilot):
    """PX4 modes, but Hold (AUTO.LOITER) is always TEMPORARILY_REJECTED, as MAVSDK's ActionServer does."""

    def __init__(self):
        super().__init__(PX4, mavlink.MAV_TYPE_SUBMARINE, 1 << 16)

    def _command(self, command, m):
        if command == mavlink.MAV_CMD_DO_SET_MODE and int(m.param3) == 3:
            return [
                wire(
                    mavlink.MAVLink_command_ack_message(
                        command, mavlink.MAV_RESULT_TEMPORARILY_REJECTED, 0, 0, 255, 190
                    )
                )
            ]
        return super()._command(command, m)


def test_mission_mode_waits_for_its_plan_in_any_mode_when_hold_is_refused_and_holds_by_mission():
    ap = NoHoldPx4()
    ap.pos = (4.0, 2.0, 0.0)
    run = Run(ap, mode="mission")
    t = run.until(run.core.ready, max_s=20.0, what="ready without Hold")
    assert t < 10.0 and run.core.fatal is None and ap.armed and ap.mode == 1 << 16  # still in its boot mode
    assert "TEMPORARILY_REJECTED" in run.core.guided_refused
    run.core.goto([(10.0, 0.0)])
    run.until(lambda: ap.mode == PX4_MISSION, max_s=10.0, what="AUTO.MISSION")
    assert len(ap.mission) == 1
    run.core.hold()  # PAUSE / autopilot trouble: station-keeping as a one-waypoint mission where it is
    run.until(
        lambda: len(ap.mission) == 1 and ap.mission[0].x == round(42.0 * 1e7 + 4.0 / 111_195.08 * 1e7),
        max_s=10.0,
        what="a hold mission at (4, 2)",
    )
    assert ap.mode == PX4_MISSION and run.core.fatal is None


def test_guided_mode_still_fails_fast_when_hold_is_refused():
    run = Run(NoHoldPx4())
    run.until(lambda: run.core.fatal is not None, max_s=20.0, what="fatal")
    assert "AUTO.LOITER" in run.core.fatal and run.core.guided_refused is None


def test_position_reports_keep_the_autopilots_time_and_are_stamped_no_earlier_than_the_read():
    run = Run()
    run.until(run.core.ready, what="ready")
    run.core.take_position_reports()
    run.ap.pos = (3.0, 4.0, 1.0)
    run.turn()  # one report at t, handled with now = t ...
    t = run.t
    run.core.mark_read(t + 0.25)  # ... by a read that ended 0.25 s later: it arrived by then, not by t
    run.core.mark_read(t + 9.0)  # a later read delivered nothing new: nothing moves
    (report,) = run.core.take_position_reports()
    arrival, autopilot_s, n, e, d, _heading = report
    assert arrival == pytest.approx(t + 0.25) and autopilot_s == pytest.approx(t, abs=1e-3)
    assert (n, e, d) == (3.0, 4.0, 1.0)
    assert run.core.take_position_reports() == []
