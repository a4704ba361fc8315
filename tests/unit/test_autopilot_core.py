"""Autopilot protocol core driven by hand-made MAVLink messages and a fake 'now'."""

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from corobot.sim.autopilot.core import AutopilotCore
from corobot.sim.autopilot.missions import MissionProtocol
from corobot.sim.autopilot.modes import MODE_AUTO, MODE_GUIDED
from corobot.sim.autopilot.streams import CAPABILITIES

GCS = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)


def wire(msg):
    """Pack as a GCS would and decode as the autopilot would: realistic decoded messages."""
    return GCS.decode(bytearray(msg.pack(GCS)))


def of(out, kind):
    return [m for m in out if m.get_type() == kind]


def cmd(core, command, *params, now=0.0, use_int=False):
    p = list(params) + [0.0] * (7 - len(params))
    if use_int:
        msg = mavlink.MAVLink_command_int_message(1, 1, 0, command, 0, 0, *p[:4], int(p[4]), int(p[5]), p[6])
    else:
        msg = mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)
    out = core.handle(wire(msg), now)
    acks = of(out, "COMMAND_ACK")
    assert len(acks) == 1 and acks[0].command == command
    assert acks[0].target_system == 255 and acks[0].target_component == 190
    return acks[0].result, out


def armed_guided(core, now=0.0):
    assert cmd(core, mavlink.MAV_CMD_DO_SET_MODE, 1, MODE_GUIDED, now=now)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert cmd(core, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, now=now)[0] == mavlink.MAV_RESULT_ACCEPTED


def run(core, t0, t1, dt=0.1):
    out, t = [], t0
    while t < t1 - 1e-9:
        t = round(t + dt, 9)
        out += core.step(t)
    return out


def test_streams_default_rates_and_heartbeat_identity():
    core = AutopilotCore()
    out = run(core, -0.1, 10.0)
    assert len(of(out, "HEARTBEAT")) == 11  # t = 0, 1, ..., 10
    assert 45 <= len(of(out, "LOCAL_POSITION_NED")) <= 51
    for kind in ("SYS_STATUS", "GLOBAL_POSITION_INT", "ATTITUDE", "BATTERY_STATUS", "MISSION_CURRENT", "HOME_POSITION"):
        assert of(out, kind), kind
    hb = of(out, "HEARTBEAT")[0]
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert (
        hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    )


def test_arm_disarm_mode_and_heartbeat_flags():
    core = AutopilotCore()
    armed_guided(core)
    hb = of(core.step(0.0), "HEARTBEAT")[0]
    assert hb.custom_mode == MODE_GUIDED and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert cmd(core, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert not core.armed


def test_unsupported_and_denied_commands():
    core = AutopilotCore()
    assert cmd(core, mavlink.MAV_CMD_NAV_TAKEOFF)[0] == mavlink.MAV_RESULT_UNSUPPORTED
    assert cmd(core, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)[0] == mavlink.MAV_RESULT_UNSUPPORTED
    assert cmd(core, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 7)[0] == mavlink.MAV_RESULT_DENIED
    assert cmd(core, mavlink.MAV_CMD_DO_SET_MODE, 1, 42)[0] == mavlink.MAV_RESULT_DENIED  # unknown mode
    assert cmd(core, mavlink.MAV_CMD_DO_SET_MODE, 1, MODE_AUTO)[0] == mavlink.MAV_RESULT_DENIED  # no mission
    assert cmd(core, mavlink.MAV_CMD_MISSION_START)[0] == mavlink.MAV_RESULT_DENIED
    assert cmd(core, mavlink.MAV_CMD_REQUEST_MESSAGE, 9999)[0] == mavlink.MAV_RESULT_DENIED
    # COMMAND_INT goes through the same table
    assert cmd(core, mavlink.MAV_CMD_NAV_LAND, use_int=True)[0] == mavlink.MAV_RESULT_UNSUPPORTED


def test_commands_for_another_system_are_ignored():
    core = AutopilotCore()
    msg = mavlink.MAVLink_command_long_message(7, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert core.handle(wire(msg), 0.0) == [] and not core.armed


def test_autopilot_version_both_ways():
    core = AutopilotCore()
    res, out = cmd(core, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert res == mavlink.MAV_RESULT_ACCEPTED
    av = of(out, "AUTOPILOT_VERSION")[0]
    assert av.capabilities == CAPABILITIES
    for bit in (
        "MISSION_INT",
        "COMMAND_INT",
        "SET_POSITION_TARGET_LOCAL_NED",
        "SET_POSITION_TARGET_GLOBAL_INT",
        "MAVLINK2",
        "PARAM_FLOAT",
    ):
        assert av.capabilities & getattr(mavlink, "MAV_PROTOCOL_CAPABILITY_" + bit)
    assert not av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP
    res, out = cmd(core, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert res == mavlink.MAV_RESULT_ACCEPTED and of(out, "AUTOPILOT_VERSION")


def test_set_and_get_message_interval_and_data_stream():
    core = AutopilotCore()
    pos = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert cmd(core, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, pos, 500_000)[0] == mavlink.MAV_RESULT_ACCEPTED
    out = run(core, -0.05, 10.0, dt=0.05)
    assert 19 <= len(of(out, "LOCAL_POSITION_NED")) <= 21
    res, out = cmd(core, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, pos)
    assert of(out, "MESSAGE_INTERVAL")[0].interval_us == 500_000
    assert cmd(core, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, pos, -1)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert not of(run(core, 10.0, 12.0), "LOCAL_POSITION_NED")
    assert cmd(core, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, pos, 0)[0] == mavlink.MAV_RESULT_ACCEPTED  # default
    assert of(run(core, 12.0, 13.0), "LOCAL_POSITION_NED")
    assert cmd(core, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 77777, 1000)[0] == mavlink.MAV_RESULT_DENIED
    assert cmd(core, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, -1)[0] == mavlink.MAV_RESULT_DENIED  # heartbeat
    core.handle(wire(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_ALL, 2, 1)), 13.0)
    out = run(core, 13.0, 18.0)
    assert 9 <= len(of(out, "ATTITUDE")) <= 11


def test_params_list_read_set_and_set_changes_kinematics():
    core = AutopilotCore()
    out = core.handle(wire(mavlink.MAVLink_param_request_list_message(1, 1)), 0.0)
    names = [m.param_id for m in out]
    assert "CRB_SPEED_MAX" in names and all(m.param_count == len(out) for m in out)
    assert [m.param_index for m in out] == list(range(len(out)))
    read = core.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"CRB_TURN_RATE", -1)), 0.0)
    assert read[0].param_value == pytest.approx(30.0)
    out = core.handle(
        wire(mavlink.MAVLink_param_set_message(1, 1, b"CRB_SPEED_MAX", 0.5, mavlink.MAV_PARAM_TYPE_REAL32)), 0.0
    )
    assert out[0].param_id == "CRB_SPEED_MAX" and out[0].param_value == pytest.approx(0.5)
    out = core.handle(
        wire(mavlink.MAVLink_param_set_message(1, 1, b"CRB_SPEED_MAX", 999.0, mavlink.MAV_PARAM_TYPE_REAL32)), 0.0
    )
    assert out[0].param_value == pytest.approx(0.5)  # refused: the value in force is reported
    armed_guided(core)
    core.handle(
        wire(
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, 100, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        ),
        0.0,
    )
    run(core, 0.0, 10.0)
    assert core.vehicle.state.north_m == pytest.approx(5.0, abs=0.1)  # 0.5 m/s for 10 s
    assert core.handle(wire(mavlink.MAVLink_param_set_message(1, 1, b"NO_SUCH", 1.0, 9)), 0.0) == []


def test_guided_position_global_and_velocity_targets_with_type_mask():
    core = AutopilotCore()
    armed_guided(core)
    # velocity only (position ignore bits set), yaw ignored
    core.handle(
        wire(
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0, 0.0, 1.0, 0.2, 0, 0, 0, 0, 0
            )
        ),
        0.0,
    )
    run(core, 0.0, 2.0)
    s = core.vehicle.state
    assert s.east_m > 0.5 and s.depth_m == pytest.approx(0.4, abs=0.05)
    run(core, 2.0, 6.0)  # velocity setpoints expire after CRB_GUID_TMO (3 s): it holds
    east_then = core.vehicle.state.east_m
    run(core, 6.0, 8.0)
    assert core.vehicle.state.east_m == pytest.approx(east_then, abs=1e-6)
    # global target 20 m north of the origin at 2 m depth (relative altitude -2)
    o = core.config.origin
    lat, lon, _ = o.ned_to_geodetic(20.0, 0.0, 0.0)
    core.handle(
        wire(
            mavlink.MAVLink_set_position_target_global_int_message(
                0,
                1,
                1,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                0b110111111000,
                int(lat * 1e7),
                int(lon * 1e7),
                -2.0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        ),
        8.0,
    )
    run(core, 8.0, 60.0)
    s = core.vehicle.state
    assert (s.north_m, s.east_m, s.depth_m) == pytest.approx((20.0, 0.0, 2.0), abs=0.05)


def test_position_targets_ignored_outside_guided():
    core = AutopilotCore()
    cmd(core, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    core.handle(
        wire(
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, 10, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        ),
        0.0,
    )
    run(core, 0.0, 5.0)
    assert core.vehicle.state.north_m == 0.0


# -- mission protocol ----------------------------------------------------------------------------


def item(
    seq,
    north,
    east,
    depth=0.0,
    command=mavlink.MAV_CMD_NAV_WAYPOINT,
    frame=mavlink.MAV_FRAME_LOCAL_NED,
    mission_type=0,
    legacy=False,
):
    if legacy:
        return mavlink.MAVLink_mission_item_message(
            1, 1, seq, frame, command, 0, 1, 0, 0, 0, 0, north, east, depth, mission_type
        )
    return mavlink.MAVLink_mission_item_int_message(
        1, 1, seq, frame, command, 0, 1, 0, 0, 0, 0, int(north * 1e4), int(east * 1e4), depth, mission_type
    )


def upload(core, items, now=0.0, mission_type=0):
    out = core.handle(wire(mavlink.MAVLink_mission_count_message(1, 1, len(items), mission_type)), now)
    for it in items:
        req = of(out, "MISSION_REQUEST_INT") + of(out, "MISSION_REQUEST")
        assert req and req[0].seq == it.seq, out
        out = core.handle(wire(it), now)
    return out


def test_mission_upload_download_and_execute():
    core = AutopilotCore()
    items = [item(0, 0, 0), item(1, 10, 0, 1.0), item(2, 10, 10, 1.0)]
    out = upload(core, items)
    ack = of(out, "MISSION_ACK")[0]
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.target_system == 255
    # download
    out = core.handle(wire(mavlink.MAVLink_mission_request_list_message(1, 1, 0)), 0.0)
    assert of(out, "MISSION_COUNT")[0].count == 3
    got = core.handle(wire(mavlink.MAVLink_mission_request_int_message(1, 1, 2, 0)), 0.0)[0]
    assert (got.get_type(), got.seq, got.x, got.y) == ("MISSION_ITEM_INT", 2, 100000, 100000)
    legacy = core.handle(wire(mavlink.MAVLink_mission_request_message(1, 1, 1, 0)), 0.0)[0]
    assert legacy.get_type() == "MISSION_ITEM" and legacy.x == pytest.approx(10.0)
    bad = core.handle(wire(mavlink.MAVLink_mission_request_int_message(1, 1, 9, 0)), 0.0)
    assert of(bad, "MISSION_ACK")[0].type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    # execute: arm, mission start
    cmd(core, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    res, out = cmd(core, mavlink.MAV_CMD_MISSION_START, 0, 0)
    assert res == mavlink.MAV_RESULT_ACCEPTED and core.mode == MODE_AUTO
    out = run(core, 0.0, 60.0)
    assert [m.seq for m in of(out, "MISSION_ITEM_REACHED")] == [1, 2]  # item 0 is home, never flown
    cur = of(out, "MISSION_CURRENT")[-1]
    assert cur.mission_state == mavlink.MISSION_STATE_COMPLETE and cur.total == 3
    s = core.vehicle.state
    assert math.hypot(s.north_m - 10, s.east_m - 10) <= 1.0 and s.depth_m == pytest.approx(1.0, abs=0.6)


def test_mission_request_resent_on_timeout_then_cancelled():
    core = AutopilotCore()
    out = core.handle(wire(mavlink.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    assert of(out, "MISSION_REQUEST_INT")[0].seq == 0
    resent = []
    t = 0.0
    for _ in range(100):
        t += 0.1
        resent += [m for m in core.step(t) if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK")]
    reqs = [m for m in resent if m.get_type() == "MISSION_REQUEST_INT"]
    assert len(reqs) == 5 and all(m.seq == 0 for m in reqs)  # 5 retries at 1.5 s
    acks = [m for m in resent if m.get_type() == "MISSION_ACK"]
    assert len(acks) == 1 and acks[0].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert not core.missions.busy and core.missions.items() == []


def test_out_of_sequence_items_and_unsupported_commands_and_legacy_items():
    core = AutopilotCore()
    out = core.handle(wire(mavlink.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0)
    out = core.handle(wire(item(0, 0, 0)), 0.0)
    assert of(out, "MISSION_REQUEST_INT")[0].seq == 1
    out = core.handle(wire(item(2, 5, 5)), 0.0)  # skipped ahead: re-request 1
    assert of(out, "MISSION_REQUEST_INT")[0].seq == 1
    assert core.handle(wire(item(0, 0, 0)), 0.0) == []  # duplicate: ignored
    out = core.handle(wire(item(1, 3, 3, command=mavlink.MAV_CMD_NAV_LAND)), 0.0)
    assert of(out, "MISSION_ACK")[0].type == mavlink.MAV_MISSION_UNSUPPORTED and not core.missions.busy
    out = upload(core, [item(0, 0, 0, frame=mavlink.MAV_FRAME_BODY_FRD)])
    assert of(out, "MISSION_ACK")[0].type == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    assert core.missions.items() == []  # failed uploads never replace the stored list
    out = upload(core, [item(0, 0, 0, legacy=True), item(1, 4.0, 2.0, legacy=True)])
    assert of(out, "MISSION_ACK")[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert core.missions.items()[1].x == 40000


def test_second_uploader_denied_and_types_stored_separately_and_clear():
    core = AutopilotCore()
    upload(core, [item(0, 0, 0), item(1, 1, 1)])
    fence = [item(0, 1, 1, command=mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mission_type=1)]
    assert of(upload(core, fence, mission_type=1), "MISSION_ACK")[0].type == mavlink.MAV_MISSION_ACCEPTED
    rally = [item(0, 2, 2, command=mavlink.MAV_CMD_NAV_RALLY_POINT, mission_type=2)]
    assert of(upload(core, rally, mission_type=2), "MISSION_ACK")[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert [len(core.missions.items(t)) for t in (0, 1, 2)] == [2, 1, 1]
    # another GCS while an upload is in progress is denied
    core.handle(wire(mavlink.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    other = mavlink.MAVLink(None, srcSystem=254, srcComponent=1)
    m = mavlink.MAVLink_mission_count_message(1, 1, 1, 0)
    out = core.handle(other.decode(bytearray(m.pack(other))), 0.0)
    assert of(out, "MISSION_ACK")[0].type == mavlink.MAV_MISSION_DENIED
    # clear the fence only, then all
    out = core.handle(wire(mavlink.MAVLink_mission_clear_all_message(1, 1, 1)), 0.0)
    assert of(out, "MISSION_ACK")[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert [len(core.missions.items(t)) for t in (0, 1, 2)] == [2, 0, 1]
    core.handle(wire(mavlink.MAVLink_mission_clear_all_message(1, 1, mavlink.MAV_MISSION_TYPE_ALL)), 0.0)
    assert [len(core.missions.items(t)) for t in (0, 1, 2)] == [0, 0, 0]


def test_set_current_and_reack_of_lost_final_ack():
    core = AutopilotCore()
    items = [item(0, 0, 0), item(1, 5, 0), item(2, 5, 5)]
    upload(core, items)
    out = core.handle(wire(items[-1]), 0.5)  # GCS lost our ACK and resent the last item
    assert of(out, "MISSION_ACK")[0].type == mavlink.MAV_MISSION_ACCEPTED
    out = core.handle(wire(mavlink.MAVLink_mission_set_current_message(1, 1, 2)), 1.0)
    assert of(out, "MISSION_CURRENT")[0].seq == 2
    out = core.handle(wire(mavlink.MAVLink_mission_set_current_message(1, 1, 7)), 1.0)
    assert of(out, "STATUSTEXT")


def test_malformed_and_non_finite_inputs_are_ignored():
    core = AutopilotCore()
    armed_guided(core)
    bad = mavlink.MAVLink_bad_data(b"\xfd\x00garbage", "invalid MAVLink CRC")
    assert core.handle(bad, 0.0) == []
    nan_target = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, float("nan"), 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    core.handle(wire(nan_target), 0.0)
    run(core, 0.0, 2.0)
    assert math.isfinite(core.vehicle.state.north_m)
    assert cmd(core, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, float("nan"))[0] == mavlink.MAV_RESULT_DENIED


def test_mission_protocol_validates_its_arguments():
    with pytest.raises(ValueError, match="item_timeout_s"):
        MissionProtocol(item_timeout_s=0)


# ------------------------------------------------------------------ the simulator keeps its vehicle across restarts
def test_sim_server_saves_its_vehicle_state_and_a_restart_resumes_there(tmp_path):
    import json

    from corobot.shared.clock import FakeClock
    from corobot.sim.autopilot.kinematics import Target
    from corobot.sim.autopilot.server import SimServer, SimServerConfig

    path = tmp_path / "sim-state.json"
    config = SimServerConfig(state_file=str(path))
    clock = FakeClock()
    first = SimServer(config, clock)  # no setup(): no sockets, the core alone
    assert first.resumed_state is None and not path.exists()
    core = first.core
    core.set_armed(True)
    assert core.set_mode(MODE_GUIDED)[0]
    core.set_guided(Target(north_m=30.0, east_m=-12.0, depth_m=4.0), 0.0)
    for _ in range(600):
        clock.advance(0.1)
        core.step(clock.now())
    s = core.vehicle.state
    assert math.hypot(s.north_m - 30.0, s.east_m + 12.0) < 1.0
    first.save_state()
    saved = json.loads(path.read_text())
    assert saved["mode_name"] == "GUIDED" and saved["armed"] is True
    again = SimServer(config, FakeClock())
    r = again.core.vehicle.state
    assert (r.north_m, r.east_m, r.depth_m, r.heading_rad) == pytest.approx(
        (s.north_m, s.east_m, s.depth_m, s.heading_rad)
    )
    assert again.core.armed and again.core.mode == MODE_GUIDED
    again.core.step(0.0)
    again.core.step(5.0)  # holds where it resumed (no guided target yet)
    assert math.hypot(again.core.vehicle.state.north_m - s.north_m, again.core.vehicle.state.east_m - s.east_m) < 0.5


def test_an_unusable_sim_state_file_starts_afresh(tmp_path, caplog):
    from corobot.sim.autopilot.server import SimServer, SimServerConfig

    path = tmp_path / "sim-state.json"
    path.write_text('{"north_m": "x"}')
    server = SimServer(SimServerConfig(state_file=str(path)))
    assert server.resumed_state is None and "unusable" in caplog.text
    assert server.core.vehicle.state.north_m == 0.0


# -- frames and modes --------------------------------------------------------------------------------------
# pymavlink's tables (mavutil.mode_mapping_sub / _rover / _acm) are the independent oracle for the numbers.
def pymavlink_modes(mav_type):
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    return {name: number for number, name in mavutil.mode_mapping_bynumber(mav_type).items()}


@pytest.mark.parametrize(
    "frame, mav_type, boot",
    [
        ("sub", mavlink.MAV_TYPE_SUBMARINE, "MANUAL"),
        ("rover", mavlink.MAV_TYPE_GROUND_ROVER, "MANUAL"),
        ("copter", mavlink.MAV_TYPE_QUADROTOR, "STABILIZE"),
    ],
)
def test_each_frame_claims_its_vehicle_type_and_mode_numbers(frame, mav_type, boot):
    from corobot.sim.autopilot.core import AutopilotConfig

    core = AutopilotCore(AutopilotConfig(frame=frame))
    hb = of(core.step(0.0), "HEARTBEAT")[0]
    numbers = pymavlink_modes(mav_type)
    assert hb.type == mav_type and hb.custom_mode == numbers[boot]
    upload(core, [item(0, 0, 0), item(1, 5, 0)])
    for name in ("GUIDED", "AUTO", "ACRO"):
        result, out = cmd(core, mavlink.MAV_CMD_DO_SET_MODE, 1, numbers[name])
        assert result == mavlink.MAV_RESULT_ACCEPTED and core.mode_name == name
        assert of(out, "HEARTBEAT")[0].custom_mode == numbers[name]
    result, out = cmd(core, mavlink.MAV_CMD_DO_SET_MODE, 1, numbers["CIRCLE"])  # cleanly refused, says which
    assert result == mavlink.MAV_RESULT_DENIED and "CIRCLE not supported" in of(out, "STATUSTEXT")[0].text


def test_a_bad_frame_is_a_one_line_config_error():
    from corobot.shared.errors import ConfigError
    from corobot.sim.autopilot.core import AutopilotConfig

    with pytest.raises(ConfigError, match="frame: must be one of sub, rover, copter, got 'boat'"):
        AutopilotConfig(frame="boat").validate()


def fly(core, mode_number, t1=30.0, start=(0.0, 0.0), guide_s=60.0):
    """Armed in GUIDED towards ``start`` (north, east, depth 3 m) for ``guide_s``, then ``mode_number`` for ``t1`` s."""
    from corobot.sim.autopilot.kinematics import Target

    guided = core.frame.default_for_role["guided"]  # 4 in ArduSub and ArduCopter, 15 in ArduRover
    assert cmd(core, mavlink.MAV_CMD_DO_SET_MODE, 1, guided)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert cmd(core, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == mavlink.MAV_RESULT_ACCEPTED
    core.set_guided(Target(north_m=start[0], east_m=start[1], depth_m=3.0), 0.0)
    run(core, 0.0, guide_s)
    before = core.vehicle.state
    assert cmd(core, mavlink.MAV_CMD_DO_SET_MODE, 1, mode_number, now=guide_s)[0] == mavlink.MAV_RESULT_ACCEPTED
    run(core, guide_s, guide_s + t1)
    return before, core.vehicle.state


@pytest.mark.parametrize("name", ["STABILIZE", "ACRO", "MANUAL"])
def test_sub_pilot_modes_stop_the_vehicle_without_a_pilot(name):
    before, after = fly(
        AutopilotCore(), pymavlink_modes(mavlink.MAV_TYPE_SUBMARINE)[name], start=(100.0, 0.0), guide_s=10.0
    )
    assert before.speed_m_s > 0.5  # it was under way ...
    assert after.speed_m_s == pytest.approx(0.0, abs=1e-6)  # ... and with no pilot input it stops
    core = AutopilotCore()
    fly(core, pymavlink_modes(mavlink.MAV_TYPE_SUBMARINE)[name], start=(100.0, 0.0), guide_s=10.0)
    here = core.vehicle.state.north_m
    target = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, here + 50.0, 0, 3.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    core.handle(wire(target), 40.0)
    run(core, 40.0, 50.0)
    assert core.vehicle.state.north_m == pytest.approx(here)  # a pilot mode ignores guided setpoints


def test_sub_alt_hold_holds_depth_and_position_and_surface_ascends():
    core = AutopilotCore()
    numbers = pymavlink_modes(mavlink.MAV_TYPE_SUBMARINE)
    before, after = fly(core, numbers["ALT_HOLD"], start=(8.0, 0.0))
    assert after.depth_m == pytest.approx(before.depth_m, abs=0.2) and after.depth_m > 2.0
    assert math.hypot(after.north_m - before.north_m, after.east_m - before.east_m) < 1.5
    assert cmd(core, mavlink.MAV_CMD_DO_SET_MODE, 1, numbers["SURFACE"], now=90.0)[0] == mavlink.MAV_RESULT_ACCEPTED
    run(core, 90.0, 120.0)
    assert core.vehicle.state.depth_m == pytest.approx(0.0, abs=0.05)


def test_rover_rtl_and_copter_land_go_home_and_down():
    from corobot.sim.autopilot.core import AutopilotConfig

    rover = AutopilotCore(AutopilotConfig(frame="rover"))
    before, after = fly(rover, pymavlink_modes(mavlink.MAV_TYPE_GROUND_ROVER)["RTL"], t1=60.0, start=(15.0, 5.0))
    assert math.hypot(before.north_m - 15.0, before.east_m - 5.0) < 1.5  # it went out ...
    assert math.hypot(after.north_m, after.east_m) < 1.5  # ... and came home
    assert after.depth_m == pytest.approx(0.0, abs=0.05)
    copter = AutopilotCore(AutopilotConfig(frame="copter"))
    before, after = fly(copter, pymavlink_modes(mavlink.MAV_TYPE_QUADROTOR)["LAND"], start=(4.0, 0.0))
    assert after.depth_m == pytest.approx(0.0, abs=0.05)  # "depth" 0 is the ground for a copter
    assert math.hypot(after.north_m - before.north_m, after.east_m - before.east_m) < 1.5
    # MAV_CMD_NAV_RETURN_TO_LAUNCH enters the frame's RTL mode
    assert cmd(copter, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, now=100.0)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert copter.mode_name == "RTL"


def test_a_saved_mode_of_another_frame_is_not_resumed(tmp_path):
    import json

    from corobot.sim.autopilot.core import AutopilotConfig
    from corobot.sim.autopilot.server import SimServer, SimServerConfig

    path = tmp_path / "sim-state.json"
    path.write_text(
        json.dumps(
            {
                "north_m": 1.0,
                "east_m": 2.0,
                "depth_m": 0.0,
                "heading_rad": 0.0,
                "armed": False,
                "mode": mavlink.SUB_MODE_POSHOLD,
                "frame": "sub",
            }
        )
    )
    rover = SimServer(SimServerConfig(state_file=str(path), autopilot=AutopilotConfig(frame="rover")))
    assert rover.core.mode_name == "MANUAL"  # 16 is INITIALISING for a rover: not resumed as such
    sub = SimServer(SimServerConfig(state_file=str(path)))
    assert sub.core.mode_name == "POSHOLD"


# -- what ground stations ask for on connect ----------------------------------------------------------------
def test_gps_vfr_hud_and_extended_sys_state_streamed_and_on_request():
    core = AutopilotCore()
    out = run(core, -0.1, 10.0)
    assert 10 <= len(of(out, "GPS_RAW_INT")) <= 11 and 20 <= len(of(out, "VFR_HUD")) <= 21
    assert 10 <= len(of(out, "EXTENDED_SYS_STATE")) <= 11
    gps = of(out, "GPS_RAW_INT")[-1]
    assert gps.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX and (gps.lat, gps.lon) == (423601000, -710942000)
    assert of(out, "EXTENDED_SYS_STATE")[-1].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    for msg_id, kind in (
        (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, "GPS_RAW_INT"),
        (mavlink.MAVLINK_MSG_ID_VFR_HUD, "VFR_HUD"),
        (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, "EXTENDED_SYS_STATE"),
    ):
        result, replies = cmd(core, mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id, now=10.0)
        assert result == mavlink.MAV_RESULT_ACCEPTED and of(replies, kind), kind
        assert (
            cmd(core, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 100_000, now=10.0)[0] == mavlink.MAV_RESULT_ACCEPTED
        )
        assert core.message_interval_s(msg_id) == pytest.approx(0.1)
    armed_guided(core, now=10.0)
    from corobot.sim.autopilot.kinematics import Target

    core.set_guided(Target(north_m=30.0, east_m=0.0, depth_m=0.0), 10.0)
    out = run(core, 10.0, 20.0)
    hud = of(out, "VFR_HUD")[-1]
    assert hud.groundspeed == pytest.approx(core.vehicle.state.speed_m_s, abs=0.2) and hud.groundspeed > 1.0
    assert hud.heading in (0, 359) and 60 <= hud.throttle <= 100
    assert of(out, "EXTENDED_SYS_STATE")[-1].landed_state == mavlink.MAV_LANDED_STATE_IN_AIR


def test_home_position_and_protocol_version_answered(tmp_path):
    core = AutopilotCore()
    result, out = cmd(core, mavlink.MAV_CMD_GET_HOME_POSITION, now=1.0)
    assert result == mavlink.MAV_RESULT_ACCEPTED and of(out, "HOME_POSITION")[0].latitude == 423601000
    result, out = cmd(core, mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1, now=1.0)
    assert result == mavlink.MAV_RESULT_ACCEPTED
    pv = of(out, "PROTOCOL_VERSION")[0]
    assert (pv.version, pv.min_version, pv.max_version) == (200, 100, 200)
    assert cmd(core, mavlink.MAV_CMD_REQUEST_MESSAGE, 300, now=1.0)[0] == mavlink.MAV_RESULT_ACCEPTED
    # Oracle for the wire format: pymavlink's own generator (mavgen) builds a dialect from common.xml's
    # definition of PROTOCOL_VERSION; that dialect's parser must decode our frame (length, CRC extra, fields).
    import importlib.util

    from pymavlink.generator import mavgen

    xml = tmp_path / "protocol_version.xml"
    xml.write_text(
        '<?xml version="1.0"?><mavlink><version>3</version><messages>'
        '<message id="300" name="PROTOCOL_VERSION"><description>d</description>'
        '<field type="uint16_t" name="version">v</field><field type="uint16_t" name="min_version">v</field>'
        '<field type="uint16_t" name="max_version">v</field>'
        '<field type="uint8_t[8]" name="spec_version_hash">h</field>'
        '<field type="uint8_t[8]" name="library_version_hash">h</field></message></messages></mavlink>'
    )
    out_py = tmp_path / "pv_dialect.py"
    assert mavgen.mavgen(mavgen.Opts(str(out_py), wire_protocol="2.0", language="Python3", validate=False), [str(xml)])
    spec = importlib.util.spec_from_file_location("pv_dialect", out_py)
    dialect = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(dialect)
    frame = bytearray(pv.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1)))
    got = dialect.MAVLink(None).decode(frame)
    assert got.get_type() == "PROTOCOL_VERSION" and (got.version, got.min_version, got.max_version) == (200, 100, 200)
    assert dialect.MAVLink_protocol_version_message.crc_extra == 217


def test_sys_status_raises_no_false_alarm():
    status = of(AutopilotCore().step(0.0), "SYS_STATUS")[0]
    present, enabled, health = (
        status.onboard_control_sensors_present,
        status.onboard_control_sensors_enabled,
        status.onboard_control_sensors_health,
    )
    assert present & enabled == present and health & present == present  # what we have works
    # What MAVProxy's fence and warning modules read: a 0 health bit is an error ("fence breach", "status MAG").
    for bit in (
        mavlink.MAV_SYS_STATUS_GEOFENCE,
        mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE,
        mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG,
        mavlink.MAV_SYS_STATUS_AHRS,
        mavlink.MAV_SYS_STATUS_TERRAIN,
        mavlink.MAV_SYS_STATUS_LOGGING,
        mavlink.MAV_SYS_STATUS_PREARM_CHECK,
    ):
        assert health & bit, bit
    assert not present & mavlink.MAV_SYS_STATUS_GEOFENCE  # the fence is stored, not enforced: not claimed


def ftp_request(opcode, data=b"", seq=7, target_network=0):
    """A MAVFTP request packed by MAVProxy's own FTP_OP (the third-party client's layout)."""
    from MAVProxy.modules.mavproxy_ftp import FTP_OP

    body = FTP_OP(seq, 0, opcode, len(data), 0, 0, 0, bytearray(data)).pack()
    return wire(mavlink.MAVLink_file_transfer_protocol_message(target_network, 1, 1, list(body.ljust(251, b"\0"))))


def test_mavftp_requests_get_an_immediate_proper_answer():
    from MAVProxy.modules import mavproxy_ftp as mp

    core = AutopilotCore()
    cases = [
        (mp.OP_OpenFileRO, b"@PARAM/param.pck?withdefaults=1", mp.OP_Nack, mp.ERR_FileNotFound),
        (mp.OP_ListDirectory, b"/", mp.OP_Nack, mp.ERR_FileNotFound),
        (mp.OP_BurstReadFile, b"", mp.OP_Nack, mp.ERR_InvalidSession),
        (mp.OP_CreateFile, b"/x", mp.OP_Nack, mp.ERR_FileProtected),
        (200, b"", mp.OP_Nack, mp.ERR_UnknownCommand),
        (mp.OP_ResetSessions, b"", mp.OP_Ack, None),
        (mp.OP_TerminateSession, b"", mp.OP_Ack, None),
    ]
    for opcode, data, kind, error in cases:
        out = core.handle(ftp_request(opcode, data, seq=65535), 0.0)
        assert len(out) == 1 and out[0].get_type() == "FILE_TRANSFER_PROTOCOL", opcode
        reply = out[0]
        assert (reply.target_system, reply.target_component, reply.target_network) == (255, 190, 0)
        payload = bytes(reply.payload)
        seq, _session, op, size, req_opcode = int.from_bytes(payload[0:2], "little"), *payload[2:6]
        assert (seq, op, req_opcode) == (0, kind, opcode), opcode  # seq + 1 (wrapping), answering this opcode
        assert (size, payload[12] if size else None) == ((1, error) if error is not None else (0, None)), opcode
    # not for us / not MAVFTP: no answer, counted
    assert core.handle(ftp_request(mp.OP_OpenFileRO, b"/", target_network=3), 0.0) == []
    assert core.dropped_ftp == 1


def test_do_change_speed_items_set_the_speed_and_may_end_the_mission():
    from corobot.sim.autopilot.core import AutopilotConfig

    core = AutopilotCore(AutopilotConfig())
    speed = mavlink.MAVLink_mission_item_int_message(
        1,
        1,
        2,
        mavlink.MAV_FRAME_MISSION,
        mavlink.MAV_CMD_DO_CHANGE_SPEED,
        0,
        1,
        1.0,
        0.5,
        -1.0,
        0.0,
        0,
        0,
        float("nan"),
        0,
    )
    last = mavlink.MAVLink_mission_item_int_message(
        1,
        1,
        4,
        mavlink.MAV_FRAME_MISSION,
        mavlink.MAV_CMD_DO_CHANGE_SPEED,
        0,
        1,
        1.0,
        99.0,
        -1.0,
        0.0,
        0,
        0,
        float("nan"),
        0,
    )
    out = upload(core, [item(0, 0, 0), item(1, 3, 0), speed, item(3, 10, 0), last])
    assert of(out, "MISSION_ACK")[0].type == mavlink.MAV_MISSION_ACCEPTED
    cmd(core, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(core, mavlink.MAV_CMD_MISSION_START)
    speeds, t = [], 0.0
    out = []
    while t < 60.0:
        t = round(t + 0.1, 9)
        out += core.step(t)
        if core.mission_seq == 3:
            speeds.append(core.vehicle.state.speed_m_s)
    assert [m.seq for m in of(out, "MISSION_ITEM_REACHED")] == [1, 3]  # DO items are executed, not "reached"
    assert max(speeds) == pytest.approx(0.5, abs=0.01)  # the leg after the DO_CHANGE_SPEED at 0.5 m/s
    assert core.speed_override_m_s == pytest.approx(1.5)  # 99 m/s clamps to CRB_SPEED_MAX
    assert of(out, "MISSION_CURRENT")[-1].mission_state == mavlink.MISSION_STATE_COMPLETE


def test_random_mavftp_payloads_never_raise_and_are_answered_or_counted():
    import random

    rng = random.Random(20200531)
    core = AutopilotCore()
    for _ in range(500):
        payload = [rng.randrange(256) for _ in range(rng.randrange(0, 252))]
        msg = wire(
            mavlink.MAVLink_file_transfer_protocol_message(
                rng.choice([0, 0, 0, 7]), 1, 1, payload + [0] * (251 - len(payload))
            )
        )
        out = core.handle(msg, 0.0)
        assert len(out) == (0 if msg.target_network else 1)
    assert core.dropped_ftp > 50


def test_frame_from_the_command_line_and_from_toml(tmp_path):
    from corobot.cli import build_parser
    from corobot.sim.autopilot.cli import config_from_args

    def config(*argv):
        parser, _ = build_parser(["sim", *argv])
        return config_from_args(parser.parse_args(["sim", *argv]))

    assert config().autopilot.frame == "sub"
    assert config("--frame", "rover").autopilot.frame == "rover"
    toml = tmp_path / "sim.toml"
    toml.write_text('[autopilot]\nframe = "copter"\n')
    assert config("--config", str(toml)).autopilot.frame == "copter"
    assert config("--config", str(toml), "--frame", "sub").autopilot.frame == "sub"  # the flag beats the file
    parser, _ = build_parser(["sim"])
    help_text = parser._subparsers._group_actions[0].choices["sim"].format_help()
    assert help_text.split("\n\n")[1].startswith("Run a simulated vehicle")  # user text first, after usage
    assert "the only place" not in help_text and "corobot sim --frame copter" in help_text


def test_legacy_set_mode_is_acknowledged_as_ardupilot_does():
    core = AutopilotCore()
    for custom_mode, result in (
        (mavlink.SUB_MODE_ALT_HOLD, mavlink.MAV_RESULT_ACCEPTED),
        (mavlink.SUB_MODE_CIRCLE, mavlink.MAV_RESULT_DENIED),
    ):
        out = core.handle(
            wire(mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)), 0.0
        )
        ack = of(out, "COMMAND_ACK")
        assert len(ack) == 1 and (ack[0].command, ack[0].result) == (mavlink.MAVLINK_MSG_ID_SET_MODE, result)
        assert (ack[0].target_system, ack[0].target_component) == (255, 190)
    assert core.mode_name == "ALT_HOLD"
