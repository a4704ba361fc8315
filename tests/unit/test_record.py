"""The mission record's writer (shared/record.py): schemas, files per run, drops, crash tolerance."""

import json
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from corobot.shared.errors import ConfigError
from corobot.shared.messages import (
    Ack,
    CameraImage,
    CommandKind,
    Heartbeat,
    Label,
    LabelRequest,
    MissionState,
    MissionStatus,
    OperatorCommand,
    Telemetry,
)
from corobot.shared.record import (
    MissionRecorder,
    claim_data_folder,
    json_schema,
    message_json,
    read_record,
    record_files,
)

M = "t"
SAMPLES = [
    LabelRequest(
        mission_id=M,
        image_id=7,
        stamp_s=1.5,
        north_m=2.0,
        east_m=4.0,
        cell_ix=1,
        cell_iy=2,
        jpeg=b"\xff\xd8\xff\xe0" + bytes(40),
        selector="regret",
        utility=0.25,
        rank_of=9,
    ),
    LabelRequest(
        mission_id=M,
        image_id=8,
        stamp_s=1.5,
        north_m=2.0,
        east_m=4.0,
        cell_ix=1,
        cell_iy=2,
        jpeg=b"\xff\xd8",
        topics=(0.5, 0.5),
        selector="random",
    ),
    Label(mission_id=M, image_id=7, interesting=True, operator="oracle", stamp_s=3.0),
    Ack(mission_id=M, acked_type="Label", acked_id=7, stamp_s=3.5),
    Telemetry(
        mission_id=M,
        stamp_s=4.0,
        north_m=1.0,
        east_m=2.0,
        depth_m=3.0,
        heading_rad=0.5,
        mission_step=3,
        reward_collected=1,
        reward_estimated=2.5,
        labels_known=1,
        queries_pending=0,
        queue_depth=2,
        state=MissionState.RUNNING,
        autopilot_ok=True,
    ),
    Heartbeat(mission_id=M, node="vehicle", stamp_s=5.0, seq=3),
    MissionStatus(mission_id=M, stamp_s=6.0, state=MissionState.DONE, step=10, detail="done"),
    OperatorCommand(mission_id=M, command_id=2, stamp_s=7.0, command=CommandKind.SET_SELECTOR, selector="entropy"),
    CameraImage(
        mission_id=M,
        image_id=1,
        stamp_s=0.0,
        north_m=0,
        east_m=0,
        depth_m=0,
        heading_rad=0,
        width_px=2,
        height_px=1,
        rgb=bytes(6),
    ),
]


def conforms(value, schema) -> bool:
    """A small JSON-schema check (type, enum, anyOf, required, additionalProperties, items): enough
    for the schemas the recorder writes, written here independently of the code under test."""
    if "anyOf" in schema:
        return any(conforms(value, s) for s in schema["anyOf"])
    kind = schema.get("type")
    ok = {
        "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
        "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
        "string": lambda v: isinstance(v, str),
        "boolean": lambda v: isinstance(v, bool),
        "null": lambda v: v is None,
        "array": lambda v: isinstance(v, list),
        "object": lambda v: isinstance(v, dict),
        None: lambda v: True,
    }[kind]
    if not ok(value) or ("enum" in schema and value not in schema["enum"]):
        return False
    if kind == "array":
        return all(conforms(v, schema.get("items", {})) for v in value)
    if kind == "object":
        props = schema.get("properties", {})
        if any(k not in value for k in schema.get("required", ())):
            return False
        if schema.get("additionalProperties") is False and set(value) - set(props):
            return False
        return all(conforms(v, props[k]) for k, v in value.items() if k in props)
    return True


def test_the_label_schema_is_the_one_written_by_hand():
    assert json_schema(Label) == {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "corobot.Label",
        "type": "object",
        "properties": {
            "mission_id": {"type": "string"},
            "image_id": {"type": "integer"},
            "interesting": {"type": "boolean"},
            "operator": {"type": "string"},
            "stamp_s": {"type": "number"},
        },
        "required": ["mission_id", "image_id", "interesting", "operator", "stamp_s"],
        "additionalProperties": False,
    }


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_every_message_as_json_conforms_to_its_schema_and_survives_json(msg):
    record = message_json(msg)
    schema = json_schema(type(msg))
    assert conforms(record, schema)
    assert json.loads(json.dumps(record)) == record  # plain JSON: no bytes, enums or tuples left
    for name, value in record.items():
        if name.endswith("_bytes"):
            assert value == len(getattr(msg, name[: -len("_bytes")]))


def test_the_checker_is_not_blind():
    schema = json_schema(Telemetry)
    good = message_json(SAMPLES[4])
    assert not conforms({**good, "state": "flying"}, schema)  # not a MissionState
    assert not conforms({k: v for k, v in good.items() if k != "stamp_s"}, schema)
    assert not conforms({**good, "extra": 1}, schema)
    assert not conforms({**good, "mission_step": 1.5}, schema)


def record_some(folder, **kw):
    rec = MissionRecorder(folder, side="vehicle", mission_id=M, **kw)
    rec.start()
    for msg in SAMPLES[:-1]:
        rec.sent(msg)
    rec.received(SAMPLES[2])
    rec.camera(1, np.full((8, 8, 3), 200, np.uint8), 1.0)
    rec.pose(north_m=1.0, east_m=2.0, depth_m=0.0, heading_rad=0.0)
    rec.close()
    return rec


def test_each_run_writes_a_new_file_and_a_clean_close_leaves_a_complete_one(tmp_path):
    first, second = record_some(tmp_path), record_some(tmp_path)
    assert [p.name for p in record_files(tmp_path)] == ["mission.mcap", "mission-2.mcap"]
    assert first.path != second.path
    from mcap.reader import make_reader  # the seeking reader needs the summary a clean close writes

    with open(second.path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        schemas = {s.name: s.encoding for s in summary.schemas.values()}
        n = sum(1 for _ in reader.iter_messages())
    # 8 sent, 1 received, 2 thumbnails (the requests'), 1 labelled cell (label 7 sent after its request), 1 camera,
    # 1 pose
    assert n == 8 + 1 + 2 + 1 + 1 + 1
    assert "/vehicle/out/label_request" in topics and "/vehicle/in/label" in topics
    assert schemas["foxglove.CompressedImage"] == "protobuf" and schemas["corobot.Telemetry"] == "jsonschema"
    messages, truncated = read_record(second.path)
    assert not truncated
    (label,) = [json.loads(m.data) for m in messages if m.topic == "/vehicle/in/label"]
    assert label == message_json(SAMPLES[2])
    thumbs = [m for m in messages if m.topic == "/vehicle/thumbnail"]
    assert SAMPLES[0].jpeg in thumbs[0].data  # the JPEG bytes as sent, inside the CompressedImage
    (camera,) = [m for m in messages if m.topic == "/vehicle/camera"]
    assert b"\xff\xd8" in camera.data and b"jpeg" in camera.data


def test_a_pose_with_latitude_and_longitude_is_also_a_location_fix(tmp_path):
    rec = MissionRecorder(tmp_path, side="vehicle", mission_id=M)
    rec.start()
    rec.pose(north_m=1.0, east_m=2.0, depth_m=3.0, heading_rad=0.0)
    rec.pose(north_m=1.0, east_m=2.0, depth_m=3.0, heading_rad=0.0, lat_deg=41.5, lon_deg=-70.67)
    rec.close()
    messages, _ = read_record(rec.path)
    (fix,) = [m for m in messages if m.topic == "/vehicle/location"]
    assert fix.schema_name == "foxglove.LocationFix"
    import struct

    assert struct.pack("<d", 41.5) in fix.data and struct.pack("<d", -70.67) in fix.data  # protobuf doubles
    assert len([m for m in messages if m.topic == "/vehicle/pose"]) == 2


def test_a_full_queue_is_a_counted_drop_and_never_blocks(tmp_path):
    rec = MissionRecorder(tmp_path, side="vehicle", mission_id=M, max_queued=4)
    rec.start()
    gate = threading.Event()
    entered = threading.Event()
    real = rec._write_json

    def slow(*args):
        entered.set()
        gate.wait(10)
        real(*args)

    rec._write_json = slow
    rec.json("decision", {"n": 0})
    assert entered.wait(10)  # the writer is stuck on the first item
    for i in range(1, 21):
        rec.json("decision", {"n": i})  # returns at once though nothing is written
    assert rec.counters["dropped"] == 20 - 4
    gate.set()
    rec.close()
    messages, _ = read_record(rec.path)
    assert [json.loads(m.data)["n"] for m in messages if m.topic == "/vehicle/decision"] == [0, 1, 2, 3, 4]


def test_camera_images_waiting_in_the_queue_are_bounded_on_their_own(tmp_path):
    rec = MissionRecorder(tmp_path, side="vehicle", mission_id=M, max_queued_images=3)
    rec.start()
    gate = threading.Event()
    real = rec._write_json
    rec._write_json = lambda *a: (gate.wait(10), real(*a))
    rec.json("decision", {"n": 0})  # the writer waits on this
    for i in range(10):
        rec.camera(i, np.full((8, 8, 3), i, np.uint8), float(i))
    assert rec.counters["dropped"] == 7  # the queue had room; the image budget did not
    gate.set()
    rec.close()
    messages, _ = read_record(rec.path)
    assert len([m for m in messages if m.topic == "/vehicle/camera"]) == 3
    rec2 = MissionRecorder(tmp_path / "b", side="vehicle", mission_id=M, max_queued_images=3)
    rec2.start()
    for i in range(10):  # written as they come: the budget is released image by image
        rec2.camera(i, np.full((8, 8, 3), i, np.uint8), float(i))
        assert rec2.flush()
    rec2.close()
    assert rec2.counters["dropped"] == 0


def test_garbage_received_is_a_counted_error_and_the_record_goes_on(tmp_path):
    rec = MissionRecorder(tmp_path, side="topside", mission_id=M)
    rec.start()
    rec.received_bytes(b"\x93\x01\x02", sealed=b"junk")
    rec.received_bytes(b"", sealed=None)
    rec.sent(SAMPLES[2])
    rec.close()
    assert rec.counters["errors"] == 2
    messages, truncated = read_record(rec.path)
    assert [m.topic for m in messages] == ["/topside/out/label"] and not truncated


def test_the_topside_keeps_each_received_payload_sealed_as_it_came(tmp_path):
    from corobot.shared.codec import encode

    rec = MissionRecorder(tmp_path, side="topside", mission_id=M)
    rec.start()
    rec.received_bytes(encode(SAMPLES[0]), sealed=b"SEALED" + encode(SAMPLES[0]))
    rec.close()
    messages, _ = read_record(rec.path)
    by_topic = {m.topic: m for m in messages}
    sealed = by_topic["/topside/in/label_request/sealed"]
    assert sealed.data == b"SEALED" + encode(SAMPLES[0])
    assert sealed.metadata == {"mission_id": M, "kind": "label_request"}
    assert json.loads(by_topic["/topside/in/label_request"].data)["image_id"] == 7
    assert "/topside/thumbnail" in by_topic


CHILD = """
import os, signal, sys
sys.path.insert(0, {root!r})
from corobot.shared.record import MissionRecorder
rec = MissionRecorder({folder!r}, side="vehicle", mission_id="t", flush_period_s=3600)
rec.start()
for i in range(50):
    rec.json("decision", {{"n": i}})
assert rec.flush()
for i in range(50, 60):
    rec.json("decision", {{"n": i}})  # never flushed: lost with the process
print("flushed", flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_killed_process_leaves_a_record_readable_up_to_its_last_chunk(tmp_path):
    root = str(Path(__file__).resolve().parents[2])
    proc = subprocess.run(
        [sys.executable, "-c", CHILD.format(root=root, folder=str(tmp_path))],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == -signal.SIGKILL and "flushed" in proc.stdout, proc.stderr
    (path,) = record_files(tmp_path)
    messages, truncated = read_record(path)
    assert truncated  # no summary, no footer
    assert [json.loads(m.data)["n"] for m in messages] == list(range(50))


def test_a_data_folder_is_claimed_for_one_mission(tmp_path):
    folder = tmp_path / "topside-data"
    claim_data_folder(folder, "dive7")
    claim_data_folder(folder, "dive7")  # the same mission resumes
    with pytest.raises(ConfigError) as err:
        claim_data_folder(folder, "dive8", "--data")
    text = str(err.value)
    assert "dive7" in text and "dive8" in text and "--data" in text and "\n" not in text
    assert json.loads((folder / "mission-id.json").read_text()) == {"mission_id": "dive7"}


class _At:
    def __init__(self, t_ns, name):
        self.log_time_ns, self.name = t_ns, name


def test_the_replay_schedule_releases_messages_at_the_recorded_pace_divided_by_the_speed():
    from corobot.topside.replay import ReplaySchedule

    s = 1_000_000_000
    msgs = [_At(10 * s, "a"), _At(14 * s, "c"), _At(10 * s, "b"), _At(12 * s, "d")]  # out of order on purpose
    sched = ReplaySchedule(msgs, speed=2.0)  # 4 recorded seconds in 2 wall seconds
    assert [m.name for m in sched.due(0.0)] == ["a", "b"]  # ties keep file order
    assert sched.next_in_s(0.0) == 1.0 and sched.due(0.99) == []
    assert [m.name for m in sched.due(1.0)] == ["d"]
    assert sched.next_in_s(1.5) == 0.5 and not sched.done
    assert [m.name for m in sched.due(5.0)] == ["c"] and sched.done and sched.next_in_s(5.0) is None
    assert ReplaySchedule([], 1.0).done
    with pytest.raises(ValueError):
        ReplaySchedule(msgs, speed=0.0)


@pytest.mark.parametrize("content", [b"", b"not an mcap at all", b"\x89MCAP0\r\n" + bytes(range(256)) * 4])
def test_replay_of_a_folder_without_a_usable_record_is_one_line_exit_2(tmp_path, capsys, content):
    from corobot.cli import main

    (tmp_path / "mission.mcap").write_bytes(content)
    assert main(["replay", str(tmp_path), "--foxglove-port", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("corobot replay: error: MISSION_FOLDER: no message in")
    assert "Traceback" not in "".join(err)


def test_replay_of_a_record_without_sealed_payloads_refuses_to_publish(tmp_path, capsys):
    from corobot.cli import main

    record_some(tmp_path)  # a vehicle record: nothing the topside received
    assert main(["replay", str(tmp_path), "--connect", "tcp/127.0.0.1:9"]) == 2
    assert "nothing to re-publish" in capsys.readouterr().err


def test_a_record_that_cannot_be_written_is_one_fault_line_naming_the_way_out(tmp_path):
    from corobot.shared.errors import FaultError

    (tmp_path / "mission.mcap").mkdir()  # in the way of this run's file
    with pytest.raises(FaultError) as err:
        MissionRecorder(tmp_path, side="vehicle", mission_id=M).start()
    assert "mission.mcap" in str(err.value) and "--no-record" in str(err.value) and "\n" not in str(err.value)
