"""Messages and the wire codec: round trips, exact rejections, and fuzzing.

The fuzz tests pin the codec's contract: for *any* input bytes ``decode``
returns a valid message or raises DecodeError, never anything else.
"""

from __future__ import annotations

import dataclasses
import math
import os
import struct

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from corobot.shared import codec
from corobot.shared.codec import (
    DEFAULT_MAX_BYTES,
    ENUM_CODES,
    SCHEMA_VERSION,
    TAG_TYPES,
    TYPE_TAGS,
    decode,
    encode,
    type_for_name,
    type_name,
    type_tag,
)
from corobot.shared.errors import CorobotError, DecodeError
from corobot.shared.messages import (
    KNOWN_SELECTORS,
    MESSAGE_TYPES,
    Ack,
    CameraImage,
    CommandKind,
    DetailRequest,
    Heartbeat,
    Label,
    LabelRequest,
    MissionState,
    MissionStatus,
    OperatorCommand,
    Refinement,
    Telemetry,
    ack_for,
    field_specs,
    message_id,
)

# COROBOT_FUZZ_EXAMPLES=20000 pytest tests/unit/test_messages_codec.py -k fuzz  for a deep run
FUZZ = settings(
    max_examples=int(os.environ.get("COROBOT_FUZZ_EXAMPLES", "200")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
ROUNDTRIP = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# ---------------------------------------------------------------- strategies

mission_ids = st.from_regex(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,31}", fullmatch=True)
uints = st.integers(0, 2**63 - 1) | st.integers(0, 300)
times = st.floats(min_value=0, max_value=1e10, allow_nan=False, allow_infinity=False)
f32s = st.floats(min_value=-1e30, max_value=1e30, allow_nan=False, allow_infinity=False)
_printable = st.characters(blacklist_categories=("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp", "Zs")) | st.just(" ")
names = st.text(_printable, min_size=1, max_size=64)
details = st.text(_printable | st.sampled_from("\n\t"), max_size=256)
jpegs = st.binary(max_size=600).map(lambda b: b"\xff\xd8" + b)
topic_vectors = st.none() | st.lists(st.floats(0, 1), min_size=1, max_size=40).map(tuple)

label_requests = st.builds(
    LabelRequest,
    mission_id=mission_ids,
    image_id=uints,
    stamp_s=times,
    north_m=f32s,
    east_m=f32s,
    cell_ix=uints,
    cell_iy=uints,
    jpeg=jpegs,
    topics=topic_vectors,
    selector=names,
    utility=st.none() | f32s,
    rank_of=st.none() | uints,
)
labels = st.builds(
    Label, mission_id=mission_ids, image_id=uints, interesting=st.booleans(), operator=names, stamp_s=times
)
acks = st.builds(
    Ack,
    mission_id=mission_ids,
    acked_type=st.sampled_from([t.__name__ for t in MESSAGE_TYPES]),
    acked_id=uints,
    stamp_s=times,
)
telemetries = st.builds(
    Telemetry,
    mission_id=mission_ids,
    stamp_s=times,
    north_m=f32s,
    east_m=f32s,
    depth_m=f32s,
    heading_rad=f32s,
    mission_step=uints,
    reward_collected=uints,
    reward_estimated=f32s,
    labels_known=uints,
    queries_pending=uints,
    queue_depth=uints,
    state=st.sampled_from(MissionState),
    autopilot_ok=st.booleans(),
)
heartbeats = st.builds(Heartbeat, mission_id=mission_ids, node=names, stamp_s=times, seq=uints)
statuses = st.builds(
    MissionStatus,
    mission_id=mission_ids,
    stamp_s=times,
    state=st.sampled_from(MissionState),
    step=uints,
    detail=details,
)
commands = st.one_of(
    st.builds(
        OperatorCommand,
        mission_id=mission_ids,
        command_id=uints,
        stamp_s=times,
        command=st.sampled_from([c for c in CommandKind if c is not CommandKind.SET_SELECTOR]),
    ),
    st.builds(
        OperatorCommand,
        mission_id=mission_ids,
        command_id=uints,
        stamp_s=times,
        command=st.just(CommandKind.SET_SELECTOR),
        selector=st.sampled_from(KNOWN_SELECTORS),
    ),
)
camera_images = st.tuples(st.integers(0, 6), st.integers(0, 6)).flatmap(
    lambda wh: st.builds(
        CameraImage,
        mission_id=mission_ids,
        image_id=uints,
        stamp_s=times,
        north_m=f32s,
        east_m=f32s,
        depth_m=f32s,
        heading_rad=f32s,
        width_px=st.just(wh[0]),
        height_px=st.just(wh[1]),
        rgb=st.binary(min_size=wh[0] * wh[1] * 3, max_size=wh[0] * wh[1] * 3),
        age_s=times,
        posed=st.booleans(),
        offset_forward_m=f32s,
        offset_right_m=f32s,
        meta=details,
    )
)
layered_ids = st.integers(0, (2**63 - 1) // 16) | st.integers(0, 300)
layers = st.integers(1, 4)
detail_requests = st.builds(
    DetailRequest,
    mission_id=mission_ids,
    image_id=layered_ids,
    layer=layers,
    max_bytes=st.integers(64, 65536),
    stamp_s=times,
)
webps = st.binary(max_size=600).map(lambda b: b"RIFF" + len(b).to_bytes(4, "little") + b"WEBP" + b)
refinements = st.builds(
    Refinement,
    mission_id=mission_ids,
    image_id=layered_ids,
    layer=layers,
    stamp_s=times,
    width_px=st.integers(1, 1024),
    height_px=st.integers(1, 1024),
    layer_data=jpegs | webps,
)
STRATEGIES = {
    LabelRequest: label_requests,
    Label: labels,
    Ack: acks,
    Telemetry: telemetries,
    Heartbeat: heartbeats,
    MissionStatus: statuses,
    OperatorCommand: commands,
    CameraImage: camera_images,
    DetailRequest: detail_requests,
    Refinement: refinements,
}
messages = st.one_of(*STRATEGIES.values())

msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=80)
    | st.binary(max_size=80),
    lambda children: st.lists(children, max_size=6) | st.dictionaries(st.text(max_size=5), children, max_size=4),
    max_leaves=12,
)

JPEG_300 = b"\xff\xd8\xff\xe0" + bytes(range(256)) + bytes(40)
assert len(JPEG_300) == 300


def typical_label() -> Label:
    return Label(mission_id="dive-042", image_id=1234, interesting=True, operator="alice", stamp_s=86460.5)


def typical_request(topics=None) -> LabelRequest:
    return LabelRequest(
        mission_id="dive-042",
        image_id=1234,
        stamp_s=86400.125,
        north_m=153.2,
        east_m=-88.5,
        cell_ix=38,
        cell_iy=22,
        jpeg=JPEG_300,
        topics=topics,
        selector="regret",
        utility=0.0423,
        rank_of=57,
    )


def typical_detail() -> DetailRequest:
    return DetailRequest(mission_id="dive-042", image_id=17, layer=1, max_bytes=1000, stamp_s=12.5)


def typical_refinement() -> Refinement:
    return Refinement(
        mission_id="dive-042",
        image_id=17,
        layer=1,
        stamp_s=13.0,
        width_px=96,
        height_px=96,
        layer_data=b"RIFF\x04\x00\x00\x00WEBPVP8 ",
    )


def typical_telemetry(**kw) -> Telemetry:
    base = dict(
        mission_id="dive-042",
        stamp_s=86400.1,
        north_m=1.0,
        east_m=2.0,
        depth_m=30.0,
        heading_rad=1.2,
        mission_step=300,
        reward_collected=12,
        reward_estimated=14.2,
        labels_known=20,
        queries_pending=2,
        queue_depth=3,
        state=MissionState.RUNNING,
        autopilot_ok=True,
    )
    base.update(kw)
    return Telemetry(**base)


def wire(msg) -> list:
    return msgpack.unpackb(encode(msg))


def rewire(msg, field: str, value) -> bytes:
    """Valid encoding of ``msg`` with one field's wire value replaced."""
    items = wire(msg)
    names = [s.name for s in field_specs(type(msg))]
    items[2 + names.index(field)] = value
    return msgpack.packb(items)


def decode_error(data, **kw) -> str:
    with pytest.raises(DecodeError) as info:
        decode(data, **kw)
    return str(info.value)


def assert_decodes_or_rejects(data: bytes) -> None:
    try:
        msg = decode(data)
    except DecodeError as exc:
        assert str(exc), "a DecodeError must say what is wrong"
        assert "codec bug" not in str(exc), str(exc)  # the catch-all guard must never be needed
        return
    assert type(msg) in MESSAGE_TYPES
    assert decode(encode(msg)) == msg


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_every_type_round_trips(cls):
    @ROUNDTRIP
    @given(STRATEGIES[cls])
    def check(msg):
        data = encode(msg)
        back = decode(data)
        assert type(back) is cls
        assert back == msg
        assert encode(back) == data  # deterministic, canonical
        assert decode(data, expect=cls) == msg

    check()


@settings(max_examples=100, deadline=None)
@given(messages)
def test_round_trip_any_message_and_hash(msg):
    back = decode(encode(msg))
    assert back == msg and hash(back) == hash(msg)


def test_every_type_has_a_strategy_and_tag():
    assert set(STRATEGIES) == set(MESSAGE_TYPES) == set(TYPE_TAGS)


# ---------------------------------------------------------------- wire format is stable


def test_type_tag_table_is_stable():
    assert {c.__name__: t for c, t in TYPE_TAGS.items()} == {
        "LabelRequest": 1,
        "Label": 2,
        "Ack": 3,
        "Telemetry": 4,
        "Heartbeat": 5,
        "MissionStatus": 6,
        "OperatorCommand": 7,
        "CameraImage": 8,
        "DetailRequest": 9,
        "Refinement": 10,
    }
    assert {t: c for c, t in TYPE_TAGS.items()} == TAG_TYPES
    assert SCHEMA_VERSION == 1


def test_enum_codes_are_stable():
    assert {m.value: c for m, c in ENUM_CODES[MissionState].items()} == {
        "idle": 0,
        "running": 1,
        "paused": 2,
        "hold": 3,
        "done": 4,
        "aborted": 5,
    }
    assert {m.value: c for m, c in ENUM_CODES[CommandKind].items()} == {
        "start": 0,
        "pause": 1,
        "resume": 2,
        "abort": 3,
        "set_selector": 4,
    }


def test_golden_label_bytes():
    # Pins the wire format: if this changes, bump SCHEMA_VERSION.
    expected = (
        b"\x97\x01\x02"
        + b"\xa8dive-042"
        + b"\xcd\x04\xd2"
        + b"\xc3"
        + b"\xa5alice"
        + b"\xcb"
        + struct.pack(">d", 86460.5)
    )
    assert encode(typical_label()) == expected


def test_layout_is_version_tag_then_fields_in_declared_order():
    msg = typical_request()
    items = wire(msg)
    assert items[0] == SCHEMA_VERSION and items[1] == TYPE_TAGS[LabelRequest]
    assert items[2:] == [getattr(msg, f.name) for f in dataclasses.fields(LabelRequest)]


def test_float_widths():
    # stamp_s float64 (9 bytes); north, east, depth, heading, reward_estimated float32 (5 bytes)
    t = typical_telemetry()
    data = encode(t)
    stamp_at = 3 + 2 + 1 + len(t.mission_id)  # array16 header, version, tag, fixstr mission id
    assert data[stamp_at] == 0xCB and data[stamp_at + 9] == 0xCA
    assert [data[stamp_at + 9 + 5 * i] for i in range(4)] == [0xCA] * 4
    assert t.reward_estimated == struct.unpack(">f", struct.pack(">f", 14.2))[0]


def test_stamp_keeps_sub_millisecond_precision_over_days():
    for stamp in (86400.0 * 7 + 0.001, 86400.0 * 30 + 0.0005):
        msg = dataclasses.replace(typical_label(), stamp_s=stamp)
        assert decode(encode(msg)).stamp_s == stamp


def test_typical_sizes_fit_the_link():
    label = encode(typical_label())
    request = encode(typical_request())
    request_z = encode(typical_request(topics=(0.1,) * 10))
    assert len(label) <= 32  # one WHOI Micro-Modem FSK frame
    assert len(request) <= 300 + 60  # JPEG plus < 60 bytes of envelope
    assert len(request_z) == len(request) - 1 + 1 + 10 * 5
    assert len(encode(typical_telemetry())) <= 64


# ---------------------------------------------------------------- construction


def test_messages_are_frozen_slotted_keyword_only():
    msg = typical_label()
    with pytest.raises(dataclasses.FrozenInstanceError):
        msg.image_id = 3  # type: ignore[misc]
    assert not hasattr(msg, "__dict__")
    with pytest.raises(TypeError):
        Label("m", 1, True, "op", 0.0)  # type: ignore[misc]
    for cls in MESSAGE_TYPES:
        assert cls.__doc__ and dataclasses.is_dataclass(cls)


def test_construction_normalises_numpy_and_strings():
    msg = LabelRequest(
        mission_id="m1",
        image_id=np.int64(3),
        stamp_s=1,
        north_m=np.float32(1.5),
        east_m=2,
        cell_ix=np.uint16(4),
        cell_iy=5,
        jpeg=bytearray(b"\xff\xd8\x00"),
        topics=np.array([0.25, 0.75]),
        selector="entropy",
        utility=np.float64(0.1),
        rank_of=7,
    )
    assert type(msg.image_id) is int and type(msg.cell_ix) is int
    assert type(msg.stamp_s) is float and msg.stamp_s == 1.0
    assert msg.topics == (0.25, 0.75) and type(msg.topics) is tuple
    assert type(msg.jpeg) is bytes
    assert msg.utility == struct.unpack(">f", struct.pack(">f", 0.1))[0]
    tel = typical_telemetry(state="paused", autopilot_ok=np.bool_(False))
    assert tel.state is MissionState.PAUSED and tel.autopilot_ok is False
    cmd = OperatorCommand(mission_id="m", command_id=1, stamp_s=0, command="abort")
    assert cmd.command is CommandKind.ABORT


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: dataclasses.replace(typical_request(), cell_ix=-3), "LabelRequest.cell_ix: expected int >= 0, got -3"),
        (
            lambda: dataclasses.replace(typical_request(), image_id=True),
            "LabelRequest.image_id: expected int >= 0, got bool True",
        ),
        (lambda: dataclasses.replace(typical_label(), interesting=1), "Label.interesting: expected bool, got 1"),
        (
            lambda: dataclasses.replace(typical_request(), north_m=math.inf),
            "LabelRequest.north_m: expected finite float",
        ),
        (
            lambda: dataclasses.replace(typical_request(), north_m=1.3e30),
            "LabelRequest.north_m: expected finite float with |x| <= 2**100 (about 1.3e30)",
        ),
        (
            lambda: dataclasses.replace(typical_label(), stamp_s=-1.0),
            "Label.stamp_s: expected finite float >= 0, got -1.0",
        ),
        (
            lambda: dataclasses.replace(typical_request(), topics=(0.5, 1.5)),
            "LabelRequest.topics[1]: expected float in [0, 1], got 1.5",
        ),
        (
            lambda: dataclasses.replace(typical_request(), topics=()),
            "LabelRequest.topics: expected 1-256 values, got 0",
        ),
        (lambda: dataclasses.replace(typical_request(), topics="abc"), "LabelRequest.topics: expected a sequence"),
        (
            lambda: dataclasses.replace(typical_request(), jpeg=b"PNG..."),
            "LabelRequest.jpeg: expected JPEG bytes starting with the SOI marker ffd8",
        ),
        (
            lambda: dataclasses.replace(typical_request(), jpeg=b"\xff\xd8" + bytes(65536)),
            "LabelRequest.jpeg: expected at most 65536 bytes, got 65538",
        ),
        (lambda: dataclasses.replace(typical_label(), mission_id="a/b"), "Label.mission_id: expected 1-32 chars"),
        (lambda: dataclasses.replace(typical_label(), mission_id="x" * 33), "Label.mission_id: expected 1-32 chars"),
        (lambda: dataclasses.replace(typical_label(), operator=""), "Label.operator: expected 1-64 chars, got 0"),
        (lambda: dataclasses.replace(typical_label(), operator="bob\x00"), "Label.operator: expected printable text"),
        (
            lambda: MissionStatus(mission_id="m", stamp_s=0, state="idle", step=0, detail="d" * 257),
            "MissionStatus.detail: expected 0-256 chars, got 257",
        ),
        (
            lambda: typical_telemetry(state="sleeping"),
            "Telemetry.state: expected a MissionState (idle, running, paused, hold, done, aborted), got 'sleeping'",
        ),
        (
            lambda: OperatorCommand(mission_id="m", command_id=1, stamp_s=0, command="set_selector"),
            "OperatorCommand.selector: required for command set_selector",
        ),
        (
            lambda: OperatorCommand(mission_id="m", command_id=1, stamp_s=0, command="start", selector="regret"),
            "OperatorCommand.selector: must be None unless command is set_selector",
        ),
        (
            lambda: OperatorCommand(mission_id="m", command_id=1, stamp_s=0, command="set_selector", selector="greedy"),
            "OperatorCommand.selector: expected one of random, uniform, entropy, infogain, regret, got 'greedy'",
        ),
        (
            lambda: Ack(mission_id="m", acked_type="Nope", acked_id=1, stamp_s=0),
            "Ack.acked_type: expected a message type name",
        ),
    ],
)
def test_construction_rejects_with_field_named(make, message):
    with pytest.raises(ValueError) as info:
        make()
    assert str(info.value).startswith(message), str(info.value)


def test_empty_detail_is_fine_and_multiline_allowed():
    s = MissionStatus(mission_id="m", stamp_s=0, state="hold", step=2, detail="line1\nline2\tx")
    assert decode(encode(s)) == s
    assert MissionStatus(mission_id="m", stamp_s=0, state="done", step=0).detail == ""


def test_ack_for_and_message_id():
    req = typical_request()
    ack = ack_for(req, stamp_s=5.0)
    assert ack == Ack(mission_id="dive-042", acked_type="LabelRequest", acked_id=1234, stamp_s=5.0)
    assert decode(encode(ack)) == ack
    cmd = OperatorCommand(mission_id="m", command_id=9, stamp_s=0, command="pause")
    assert message_id(cmd) == 9 and ack_for(cmd, stamp_s=1).acked_type == "OperatorCommand"


def test_registry_helpers():
    assert type_name(typical_label()) == "Label" and type_name(Label) == "Label"
    assert type_tag(Telemetry) == 4 and type_for_name("Ack") is Ack
    with pytest.raises(KeyError, match="unknown message type 'Bogus'"):
        type_for_name("Bogus")
    with pytest.raises(TypeError, match="expected a corobot message"):
        type_name(42)
    with pytest.raises(TypeError, match="expected a corobot message"):
        encode({"image_id": 3})  # type: ignore[arg-type]


# ---------------------------------------------------------------- decode rejections


def test_decode_error_is_a_corobot_error():
    assert issubclass(DecodeError, CorobotError)


@pytest.mark.parametrize(
    "data, message",
    [
        (msgpack.packb([7, 2, "m", 1, True, "op", 0.0]), "unsupported schema version 7 (this build speaks 1)"),
        (msgpack.packb([7]), "unsupported schema version 7 (this build speaks 1)"),
        (msgpack.packb([True, 2]), "schema version: expected int, got bool True"),
        (msgpack.packb([1, 99, "m"]), "unknown type tag 99 (known: 1=LabelRequest"),
        (msgpack.packb([1, 0]), "unknown type tag 0"),
        (msgpack.packb([1, "Label"]), "type tag: expected int, got str 'Label'"),
        (msgpack.packb([1]), "expected a msgpack array [version, type_tag, fields...], got no type tag"),
        (msgpack.packb({"v": 1}), "expected a msgpack array [version, type_tag, fields...], got dict"),
        (msgpack.packb(5), "expected a msgpack array [version, type_tag, fields...], got 5"),
        (msgpack.packb([]), "expected a msgpack array"),
        (b"", "empty payload (0 bytes): truncated or not msgpack"),
        (b"\xc1", "truncated or not msgpack"),
        (encode(typical_label())[:-3], "truncated or not msgpack"),
        (encode(typical_label()) + b"\x00", "1 trailing bytes after the message"),
        (msgpack.packb([1, 1] + [0] * 11), "LabelRequest: expected 12 fields, got 11"),
        (msgpack.packb([1, 2, "m", 1, True, "op", 0.0, "extra"]), "Label: expected 5 fields, got 6"),
    ],
)
def test_decode_rejects_framing(data, message):
    assert decode_error(data).startswith(message)


def test_decode_rejects_too_large_before_parsing():
    assert decode_error(b"\x00" * 200000) == "message too large: 200000 bytes > 131072"
    assert DEFAULT_MAX_BYTES == 131072
    data = encode(typical_request())
    assert decode_error(data, max_bytes=100) == f"message too large: {len(data)} bytes > 100"


def test_decode_rejects_non_bytes():
    assert decode_error("hello") == "expected bytes to decode, got str"
    assert decode_error(12) == "expected bytes to decode, got int"


def test_decode_accepts_bytes_likes_and_zbytes_like():
    data = encode(typical_label())

    class FakeZBytes:
        def to_bytes(self):
            return data

    for form in (bytearray(data), memoryview(data), FakeZBytes()):
        assert decode(form) == typical_label()


def test_decode_expect():
    data = encode(typical_label())
    assert decode(data, expect=(Label, Ack)) == typical_label()
    assert decode_error(data, expect=Telemetry) == "expected Telemetry, got Label"
    assert decode_error(data, expect=(Telemetry, Ack)) == "expected Telemetry or Ack, got Label"


@pytest.mark.parametrize(
    "msg, field, value, message",
    [
        (typical_request(), "cell_ix", -3, "LabelRequest.cell_ix: expected int >= 0, got -3"),
        (
            typical_request(),
            "image_id",
            2**64 - 1,
            "LabelRequest.image_id: expected int <= 2**63-1, got 18446744073709551615",
        ),
        (typical_request(), "image_id", True, "LabelRequest.image_id: expected int >= 0, got bool True"),
        (typical_request(), "image_id", 1.0, "LabelRequest.image_id: expected int >= 0, got 1.0"),
        (typical_request(), "image_id", None, "LabelRequest.image_id: expected int >= 0, got None"),
        (typical_label(), "interesting", 1, "Label.interesting: expected bool, got 1"),
        (typical_label(), "interesting", "yes", "Label.interesting: expected bool, got 'yes'"),
        (typical_telemetry(), "autopilot_ok", 0, "Telemetry.autopilot_ok: expected bool, got 0"),
        (typical_label(), "stamp_s", math.nan, "Label.stamp_s: expected finite float >= 0, got nan"),
        (typical_label(), "stamp_s", math.inf, "Label.stamp_s: expected finite float >= 0, got inf"),
        (typical_label(), "stamp_s", True, "Label.stamp_s: expected finite float >= 0, got bool True"),
        (typical_label(), "stamp_s", "12.5", "Label.stamp_s: expected finite float >= 0, got '12.5'"),
        (
            typical_telemetry(),
            "heading_rad",
            -math.inf,
            "Telemetry.heading_rad: expected finite float with |x| <= 2**100 (about 1.3e30), got -inf",
        ),
        (
            typical_request(),
            "utility",
            math.nan,
            "LabelRequest.utility: expected finite float with |x| <= 2**100 (about 1.3e30), got nan",
        ),
        (typical_request(), "topics", [0.5, 2.0], "LabelRequest.topics[1]: expected float in [0, 1], got 2.0"),
        (typical_request(), "topics", [0.5, math.nan], "LabelRequest.topics[1]: expected float in [0, 1], got nan"),
        (typical_request(), "topics", [0.5, "x"], "LabelRequest.topics[1]: expected float in [0, 1], got 'x'"),
        (
            typical_request(),
            "topics",
            {"a": 1},
            "LabelRequest.topics: expected a sequence of floats in [0, 1], got dict",
        ),
        (
            typical_request(),
            "topics",
            b"\x00",
            "LabelRequest.topics: expected a sequence of floats in [0, 1], got bytes",
        ),
        (typical_request(), "jpeg", "not bytes", "LabelRequest.jpeg: expected JPEG bytes, got 'not bytes'"),
        (
            typical_request(),
            "jpeg",
            b"GIF89a",
            "LabelRequest.jpeg: expected JPEG bytes starting with the SOI marker ffd8",
        ),
        (
            typical_request(),
            "jpeg",
            b"\xff\xd8" + bytes(70000),
            "LabelRequest.jpeg: expected at most 65536 bytes, got 70002",
        ),
        (typical_request(), "selector", "", "LabelRequest.selector: expected 1-64 chars, got 0"),
        (typical_label(), "operator", "o" * 65, "Label.operator: expected 1-64 chars, got 65"),
        (typical_label(), "operator", b"alice", "Label.operator: expected str, got bytes of 5 bytes"),
        (
            typical_label(),
            "operator",
            "al\x1bice",
            "Label.operator: expected printable text, got control or unprintable character '\\x1b'",
        ),
        (typical_label(), "mission_id", "x" * 33, "Label.mission_id: expected 1-32 chars"),
        (typical_label(), "mission_id", "dive/042", "Label.mission_id: expected 1-32 chars"),
        (typical_label(), "mission_id", "*", "Label.mission_id: expected 1-32 chars"),
        (typical_label(), "mission_id", 42, "Label.mission_id: expected mission id str, got 42"),
        (
            MissionStatus(mission_id="m", stamp_s=0, state="idle", step=0),
            "detail",
            "d" * 257,
            "MissionStatus.detail: expected 0-256 chars, got 257",
        ),
        (
            typical_telemetry(),
            "state",
            9,
            "Telemetry.state: unknown MissionState code 9 "
            "(known: 0=idle, 1=running, 2=paused, 3=hold, 4=done, 5=aborted)",
        ),
        (
            typical_telemetry(),
            "state",
            "running",
            "Telemetry.state: expected a MissionState code (int), got str 'running'",
        ),
        (typical_telemetry(), "state", True, "Telemetry.state: expected a MissionState code (int), got bool True"),
        (
            OperatorCommand(mission_id="m", command_id=1, stamp_s=0, command="start"),
            "command",
            17,
            "OperatorCommand.command: unknown CommandKind code 17",
        ),
        (
            OperatorCommand(mission_id="m", command_id=1, stamp_s=0, command="start"),
            "selector",
            "regret",
            "OperatorCommand.selector: must be None unless command is set_selector",
        ),
        (
            OperatorCommand(mission_id="m", command_id=1, stamp_s=0, command="set_selector", selector="regret"),
            "selector",
            None,
            "OperatorCommand.selector: required for command set_selector",
        ),
        (
            OperatorCommand(mission_id="m", command_id=1, stamp_s=0, command="set_selector", selector="regret"),
            "selector",
            "greedy",
            "OperatorCommand.selector: expected one of random, uniform, entropy, infogain, regret, got 'greedy'",
        ),
        (ack_for(typical_label(), stamp_s=1.0), "acked_type", 99, "Ack.acked_type: unknown type tag 99"),
        (typical_detail(), "layer", 0, "DetailRequest.layer: expected a layer number 1-4, got 0"),
        (typical_detail(), "layer", 5, "DetailRequest.layer: expected a layer number 1-4, got 5"),
        (typical_detail(), "max_bytes", 10, "DetailRequest.max_bytes: expected a byte budget of 64-65536, got 10"),
        (typical_detail(), "image_id", -1, "DetailRequest.image_id: expected int >= 0, got -1"),
        (typical_detail(), "image_id", 2**62, "DetailRequest.image_id: expected int <= (2**63-1) // 16"),
        (
            typical_refinement(),
            "layer_data",
            b"GIF89a",
            "Refinement.layer_data: expected JPEG bytes starting with the SOI",
        ),
        (
            typical_refinement(),
            "layer_data",
            b"RIFF\0\0\0\0WAVE",
            "Refinement.layer_data: expected JPEG bytes starting",
        ),
        (typical_refinement(), "width_px", 0, "Refinement.width_px: expected a picture of 1-1024 px a side, got 0x96"),
        (
            typical_refinement(),
            "height_px",
            5000,
            "Refinement.width_px: expected a picture of 1-1024 px a side, got 96x5000",
        ),
        (typical_refinement(), "layer", "1", "Refinement.layer: expected int >= 0, got '1'"),
        (
            ack_for(typical_label(), stamp_s=1.0),
            "acked_type",
            "Label",
            "Ack.acked_type: expected a type tag (int), got str 'Label'",
        ),
    ],
)
def test_decode_rejects_bad_field_naming_it(msg, field, value, message):
    got = decode_error(rewire(msg, field, value), max_bytes=1 << 20)
    assert got.startswith(message), got


def test_decode_accepts_int_where_float_expected():
    # a foreign encoder may write 0 for 0.0; nothing is lost, so accept it
    back = decode(rewire(typical_label(), "stamp_s", 12))
    assert back.stamp_s == 12.0 and type(back.stamp_s) is float


# ---------------------------------------------------------------- fuzzing


@FUZZ
@given(st.binary(max_size=200))
def test_fuzz_random_bytes(data):
    assert_decodes_or_rejects(data)


@FUZZ
@given(
    st.sampled_from(sorted(TAG_TYPES)),
    st.lists(msgpack_values, max_size=16),
    st.sampled_from([SCHEMA_VERSION, SCHEMA_VERSION, 0, 2]),
)
def test_fuzz_random_msgpack_structures(tag, fields, version):
    assert_decodes_or_rejects(msgpack.packb([version, tag, *fields]))


@FUZZ
@given(msgpack_values)
def test_fuzz_random_top_level_values(value):
    assert_decodes_or_rejects(msgpack.packb(value))


@FUZZ
@given(messages, st.data())
def test_fuzz_one_field_replaced(msg, data):
    items = wire(msg)
    index = data.draw(st.integers(2, len(items) - 1))
    items[index] = data.draw(msgpack_values)
    assert_decodes_or_rejects(msgpack.packb(items))


@FUZZ
@given(messages, st.data())
def test_fuzz_bit_flips_of_valid_encodings(msg, data):
    raw = bytearray(encode(msg))
    for _ in range(data.draw(st.integers(1, 3))):
        bit = data.draw(st.integers(0, len(raw) * 8 - 1))
        raw[bit // 8] ^= 1 << (bit % 8)
    assert_decodes_or_rejects(bytes(raw))


@settings(max_examples=40, deadline=None)
@given(messages)
def test_fuzz_every_truncation_of_valid_encodings(msg):
    data = encode(msg)
    for n in range(len(data)):
        with pytest.raises(DecodeError):
            decode(data[:n])


def test_truncations_of_typical_messages():
    for msg in (typical_label(), typical_request(topics=(0.2, 0.8)), typical_telemetry()):
        data = encode(msg)
        for n in range(len(data)):
            assert_decodes_or_rejects(data[:n])
            with pytest.raises(DecodeError):
                decode(data[:n])


def test_deep_nesting_is_rejected_cleanly():
    assert_decodes_or_rejects(b"\x91" * 100000)
    assert_decodes_or_rejects(b"\x93\x01\x02" + b"\x91" * 5000 + b"\xc0")


def test_no_codec_bug_path_for_weird_ext_types():
    for value in (msgpack.ExtType(5, b"abc"), msgpack.Timestamp(1, 0)):
        assert_decodes_or_rejects(rewire(typical_label(), "operator", value))
        assert_decodes_or_rejects(rewire(typical_request(), "topics", value))
        assert "codec bug" not in decode_error(rewire(typical_label(), "stamp_s", value))


def test_codec_module_does_not_import_heavy_deps():
    import sys

    import corobot.shared.messages as messages_module

    for module in (codec, messages_module):
        source = open(module.__file__).read()
        assert "import numpy" not in source and "import zenoh" not in source
    assert "msgpack" in sys.modules
