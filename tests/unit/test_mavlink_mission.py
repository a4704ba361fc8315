"""vehicle.mavlink_mission.MissionClient without sockets: a fake send, hand-made autopilot replies."""

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from corobot.vehicle.mavlink_mission import MissionClient

AP = (1, 1)
MISSION = mavlink.MAV_MISSION_TYPE_MISSION


def client(**kw):
    sent = []
    finished = []
    c = MissionClient(sent.append, timeout_s=1.0, retries=2, on_finish=lambda t, ok, r: finished.append((ok, r)), **kw)
    return c, sent, finished


def test_upload_answers_requests_and_ends_on_ack():
    c, sent, finished = client()
    items = [
        mavlink.MAVLink_mission_item_int_message(*AP, i, 0, 16, 0, 1, 0, 0, 0, 0, 0, 0, 0, MISSION) for i in range(2)
    ]
    t = c.upload(AP, items, MISSION, 0.0)
    assert sent[-1].get_type() == "MISSION_COUNT" and c.busy
    c.on_message(mavlink.MAVLink_mission_request_int_message(255, 190, 1, MISSION), AP, 0.1)
    assert sent[-1].seq == 1
    c.on_message(mavlink.MAVLink_mission_request_message(255, 190, 0, MISSION), AP, 0.2)
    assert sent[-1].get_type() == "MISSION_ITEM" and sent[-1].seq == 0  # legacy request: float item
    c.on_message(mavlink.MAVLink_mission_ack_message(255, 190, mavlink.MAV_MISSION_ACCEPTED, MISSION), AP, 0.3)
    assert (t.state, finished) == ("done", [(True, "MAV_MISSION_ACCEPTED")])


def test_download_resends_then_times_out():
    c, sent, finished = client()
    t = c.download(AP, MISSION, 0.0)
    c.pump(0.5)
    assert len(sent) == 1  # not due yet
    c.pump(1.0)
    c.pump(2.0)
    assert [m.get_type() for m in sent] == ["MISSION_REQUEST_LIST"] * 3
    c.pump(3.0)
    assert (t.state, finished) == ("failed", [(False, "timeout after 2 retries")])


def test_starting_another_cancels_and_abandon_is_silent():
    c, sent, finished = client()
    first = c.download(AP, MISSION, 0.0)
    second = c.clear(AP, mavlink.MAV_MISSION_TYPE_ALL, 0.0)
    assert (first.state, first.result) == ("failed", "cancelled")
    assert sent[1].get_type() == "MISSION_ACK" and sent[1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert c.abandon("link lost") is second and second.result == "link lost" and not c.busy
    assert finished == []
