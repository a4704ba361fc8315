"""Key expressions: scoping by mission, the two hops, parse, relay mapping."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from corobot.shared import topics as t
from corobot.shared.messages import MESSAGE_TYPES, CameraImage, Label, LabelRequest, Telemetry

mission_ids = st.from_regex(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,31}", fullmatch=True)
UP = sorted(t.VEHICLE_TO_TOPSIDE)
DOWN = sorted(t.TOPSIDE_TO_VEHICLE)


def test_key_layout():
    assert t.vehicle_out("dive-042", t.LABEL_REQUEST) == "corobot/dive-042/vehicle/out/label_request"
    assert t.topside_in("dive-042", "telemetry") == "corobot/dive-042/topside/in/telemetry"
    assert t.topside_out("dive-042", t.LABEL) == "corobot/dive-042/topside/out/label"
    assert t.vehicle_in("dive-042", t.COMMAND) == "corobot/dive-042/vehicle/in/command"
    assert t.onboard_camera_image("m1") == "corobot/m1/onboard/camera/image"
    assert t.onboard_camera_request("m1") == "corobot/m1/onboard/camera/request"


def test_wildcards():
    assert t.vehicle_out_all("m") == "corobot/m/vehicle/out/*"
    assert t.topside_in_all("m") == "corobot/m/topside/in/*"
    assert t.topside_out_all("m") == "corobot/m/topside/out/*"
    assert t.vehicle_in_all("m") == "corobot/m/vehicle/in/*"
    assert t.mission_all("m") == "corobot/m/**"
    assert t.onboard_all("m") == "corobot/m/onboard/**"
    assert t.ALL_MISSIONS == "corobot/**"


def test_directions_of_kinds():
    assert set(t.VEHICLE_TO_TOPSIDE) | set(t.TOPSIDE_TO_VEHICLE) == set(t.Kind)
    assert t.VEHICLE_TO_TOPSIDE & t.TOPSIDE_TO_VEHICLE == {t.ACK, t.HEARTBEAT}
    with pytest.raises(ValueError, match="kind 'label' does not go vehicle -> topside"):
        t.vehicle_out("m", t.LABEL)
    with pytest.raises(ValueError, match="kind 'label_request' does not go topside -> vehicle"):
        t.vehicle_in("m", t.LABEL_REQUEST)
    with pytest.raises(ValueError, match="kind 'telemetry' does not go topside -> vehicle"):
        t.topside_out("m", "telemetry")
    with pytest.raises(ValueError, match="unknown message kind 'lable'"):
        t.topside_out("m", "lable")


def test_every_message_type_has_a_kind_and_a_direction():
    # every message that crosses the link has a kind; CameraImage stays onboard
    assert set(t.KIND_OF_TYPE) == set(MESSAGE_TYPES) - {CameraImage}
    assert t.kind_of(LabelRequest) is t.LABEL_REQUEST
    assert t.kind_of(Label(mission_id="m", image_id=1, interesting=False, operator="bot", stamp_s=0)) is t.LABEL
    with pytest.raises(TypeError, match="no topic kind for int"):
        t.kind_of(3)


def test_key_for_message():
    label = Label(mission_id="m7", image_id=1, interesting=True, operator="bot", stamp_s=0)
    assert t.topside_out_for(label) == "corobot/m7/topside/out/label"
    with pytest.raises(ValueError, match="does not go vehicle -> topside"):
        t.vehicle_out_for(label)


@pytest.mark.parametrize(
    "bad",
    ["", "a/b", "a*", "**", "$x", "a?b", "a#b", "a b", " a", "x" * 33, "-lead", ".hidden", "tab\t", "ünïcode", None, 5],
)
def test_mission_ids_are_validated(bad):
    with pytest.raises(ValueError, match="mission id"):
        t.vehicle_out(bad, t.ACK)
    with pytest.raises(ValueError, match="mission id"):
        t.mission_all(bad)


def test_two_missions_do_not_mix():
    a, b = t.vehicle_out_all("alpha"), t.vehicle_out("beta", t.ACK)
    assert not _matches(a, b)
    assert _matches(a, t.vehicle_out("alpha", t.ACK))
    assert not _matches(t.mission_all("alpha"), t.mission_all("alpha2").replace("/**", "/vehicle/out/ack"))


def _matches(pattern: str, key: str) -> bool:
    """Minimal key-expression matcher for the wildcards we use ('*' one chunk, '**' trailing)."""
    p, k = pattern.split("/"), key.split("/")
    if p[-1] == "**":
        p, k = p[:-1], k[: len(p) - 1]
    return len(p) == len(k) and all(x in ("*", y) for x, y in zip(p, k))


@settings(max_examples=100, deadline=None)
@given(mission_ids, st.sampled_from(UP))
def test_parse_inverts_uplink_keys(mission, kind):
    assert t.parse(t.vehicle_out(mission, kind)) == (mission, "vehicle", "out", kind)
    assert t.parse(t.topside_in(mission, kind)) == (mission, "topside", "in", kind)
    assert t.relay_destination(t.vehicle_out(mission, kind)) == t.topside_in(mission, kind)


@settings(max_examples=100, deadline=None)
@given(mission_ids, st.sampled_from(DOWN))
def test_parse_inverts_downlink_keys(mission, kind):
    assert t.parse(t.topside_out(mission, kind)) == (mission, "topside", "out", kind)
    assert t.parse(t.vehicle_in(mission, kind)) == (mission, "vehicle", "in", kind)
    assert t.relay_destination(t.topside_out(mission, kind)) == t.vehicle_in(mission, kind)


def test_parse_returns_kind_enum_and_onboard_keys():
    parsed = t.parse("corobot/m/vehicle/out/telemetry")
    assert parsed.kind is t.TELEMETRY and parsed.mission_id == "m"
    assert t.parse(t.onboard_camera_image("m")) == ("m", "onboard", None, "camera/image")
    assert t.parse(t.onboard_camera_request("m")).kind == t.CAMERA_REQUEST


@pytest.mark.parametrize(
    "key, message",
    [
        ("zenoh/m/vehicle/out/ack", "not a corobot key"),
        ("corobot", "not a corobot key"),
        ("corobot/m/vehicle/out", "got 4 chunks"),
        ("corobot/m/vehicle/out/ack/x", "got 6 chunks"),
        ("corobot/a b/vehicle/out/ack", "mission id"),
        ("corobot/*/vehicle/out/ack", "mission id"),
        ("corobot/m/robot/out/ack", "unknown side 'robot'"),
        ("corobot/m/vehicle/up/ack", "unknown direction 'up'"),
        ("corobot/m/vehicle/out/*", "unknown message kind '*'"),
        ("corobot/m/vehicle/out/label", "kind 'label' does not go vehicle -> topside"),
        ("corobot/m/vehicle/in/telemetry", "kind 'telemetry' does not go topside -> vehicle"),
        ("corobot/m/onboard/camera/video", "unknown onboard key 'camera/video'"),
        (b"corobot/m/vehicle/out/ack", "expected a key expression str"),
    ],
)
def test_parse_rejects_foreign_keys(key, message):
    with pytest.raises(ValueError, match=message.replace("*", r"\*")):
        t.parse(key)


@pytest.mark.parametrize(
    "key", ["corobot/m/topside/in/telemetry", "corobot/m/vehicle/in/label", "corobot/m/onboard/camera/image", "other/x"]
)
def test_relay_only_forwards_out_keys(key):
    with pytest.raises(ValueError):
        t.relay_destination(key)


def test_no_relay_loop():
    # what the relay publishes is never something it subscribes to
    for m in ("a", "b"):
        for kind in UP:
            dest = t.relay_destination(t.vehicle_out(m, kind))
            assert not _matches(t.vehicle_out_all(m), dest) and not _matches(t.topside_out_all(m), dest)
        for kind in DOWN:
            dest = t.relay_destination(t.topside_out(m, kind))
            assert not _matches(t.vehicle_out_all(m), dest) and not _matches(t.topside_out_all(m), dest)


def test_keys_are_valid_zenoh_key_expressions():
    zenoh = pytest.importorskip("zenoh")
    keys = [t.vehicle_out("m-1.x_y", k) for k in UP] + [t.topside_out("m", k) for k in DOWN]
    keys += [
        t.vehicle_out_all("m"),
        t.topside_in_all("m"),
        t.mission_all("m"),
        t.onboard_all("m"),
        t.onboard_camera_image("m"),
        t.ALL_MISSIONS,
    ]
    for key in keys:
        assert str(zenoh.KeyExpr(key)) == key
    assert zenoh.KeyExpr(t.vehicle_out_all("m")).intersects(zenoh.KeyExpr(t.vehicle_out("m", t.TELEMETRY)))
    assert not zenoh.KeyExpr(t.vehicle_out_all("m")).intersects(zenoh.KeyExpr(t.vehicle_out("n", t.TELEMETRY)))
    assert not zenoh.KeyExpr(t.mission_all("alpha")).intersects(zenoh.KeyExpr(t.vehicle_out("alpha2", t.ACK)))
    assert zenoh.KeyExpr(t.mission_all("m")).intersects(zenoh.KeyExpr(t.onboard_camera_image("m")))


def test_telemetry_goes_up_only():
    assert t.kind_of(Telemetry) in t.VEHICLE_TO_TOPSIDE and t.kind_of(Telemetry) not in t.TOPSIDE_TO_VEHICLE
