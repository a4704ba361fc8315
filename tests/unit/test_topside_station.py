"""Station core with a fake publish function and a FakeClock: storing, labelling, resending, restart, config."""

import json

import numpy as np
import pytest

from corobot.shared import topics
from corobot.shared.clock import FakeClock
from corobot.shared.codec import encode
from corobot.shared.config import build_config
from corobot.shared.errors import ConfigError
from corobot.shared.messages import (
    Ack,
    CommandKind,
    Heartbeat,
    Label,
    LabelRequest,
    MissionStatus,
    OperatorCommand,
    Telemetry,
)
from corobot.topside.config import StationConfig, parse_command_at
from corobot.topside.core import StationCore
from corobot.topside.operators import OracleOperator, SlowOperator, delay_sampler
from corobot.topside.store import Store

M = "m1"
JPEG = b"\xff\xd8\xff\xe0hello\xff\xd9"
INTEREST = np.array([[True, False, True], [False, True, False]])


def request(image_id, ix=0, iy=0):
    return LabelRequest(
        mission_id=M,
        image_id=image_id,
        stamp_s=1.0,
        north_m=2.0,
        east_m=3.0,
        cell_ix=ix,
        cell_iy=iy,
        jpeg=JPEG,
        selector="entropy",
        utility=0.3,
    )


def ack_label(image_id, t=0.0):
    return Ack(mission_id=M, acked_type="Label", acked_id=image_id, stamp_s=t)


class Harness:
    """A StationCore whose publish records messages and what labels.jsonl held at that moment."""

    def __init__(self, tmp_path, operator=None, **config):
        config.setdefault("label_resend_s", 100.0)
        config.setdefault("label_resend_max_s", 400.0)
        config.setdefault("heartbeat_period_s", 1000.0)
        self.tmp_path = tmp_path
        self.config = StationConfig(mission=M, data_dir=str(tmp_path), **config)
        self.clock = FakeClock()
        self.sent = []
        self.labels_on_disk_at_publish = []
        self.core = StationCore(
            self.config, Store(tmp_path), operator or OracleOperator(INTEREST), self.publish, now=self.clock.now()
        )

    def publish(self, msg):
        self.sent.append(msg)
        if isinstance(msg, Label):
            path = self.tmp_path / "labels.jsonl"
            self.labels_on_disk_at_publish.append(
                [json.loads(line)["image_id"] for line in path.read_text().splitlines()]
            )

    def rx(self, msg, key=None):
        self.core.handle(key or topics.topside_in(M, topics.kind_of(msg)), encode(msg), self.clock.now())

    def tick(self, dt=0.0):
        self.clock.advance(dt)
        self.core.step(self.clock.now())

    def of(self, cls):
        return [m for m in self.sent if isinstance(m, cls)]

    def close(self):
        self.core.close()


def test_request_stored_once_acked_every_time_and_labelled(tmp_path):
    h = Harness(tmp_path)
    h.rx(request(5, 1, 1))
    h.rx(request(5, 1, 1))  # the vehicle resent: our first ack was lost
    h.tick()
    acks = h.of(Ack)
    assert [(a.acked_type, a.acked_id) for a in acks] == [("LabelRequest", 5)] * 2
    assert len((tmp_path / "requests.jsonl").read_text().splitlines()) == 1
    assert (tmp_path / "images" / "5.jpg").read_bytes() == JPEG
    rec = json.loads((tmp_path / "requests.jsonl").read_text())
    assert rec["image_id"] == 5 and rec["selector"] == "entropy" and "received_s" in rec and "jpeg" not in rec
    labels = h.of(Label)
    assert labels == [Label(mission_id=M, image_id=5, interesting=True, operator="oracle", stamp_s=0.0)]
    assert h.core.counters.requests == 1 and h.core.counters.duplicate_requests == 1
    h.close()


def test_label_is_on_disk_before_it_is_published(tmp_path):
    h = Harness(tmp_path)
    for i in range(3):
        h.rx(request(i, 0, i))
        h.tick(1.0)
    assert h.labels_on_disk_at_publish == [[0], [0, 1], [0, 1, 2]]
    h.close()


def test_resend_until_acked_with_capped_backoff(tmp_path):
    h = Harness(tmp_path)
    h.rx(request(1))
    h.tick()
    send_times = [0.0]
    for _ in range(1500):
        n = len(h.of(Label))
        h.tick(1.0)
        if len(h.of(Label)) > n:
            send_times.append(h.clock.now())
    gaps = np.diff(send_times)
    assert list(gaps[:4]) == [100.0, 200.0, 400.0, 400.0]  # backoff doubles, capped at label_resend_max_s
    assert h.core.counters.resends == len(send_times) - 1
    h.rx(ack_label(1))
    n = len(h.of(Label))
    h.tick(2000.0)
    assert len(h.of(Label)) == n and h.core.unacked == []
    assert json.loads((tmp_path / "acks.jsonl").read_text())["acked_id"] == 1
    h.close()


def test_a_restarted_vehicle_gets_every_unacked_label_at_once(tmp_path):
    """Its heartbeat count starting again means it lost what it had not applied: no waiting out the backoff."""

    def hb(seq):
        return Heartbeat(mission_id=M, node="vehicle", stamp_s=1.0, seq=seq)

    h = Harness(tmp_path)
    for i in (0, 1, 2):
        h.rx(request(i, 0, i))
    h.tick()
    h.rx(ack_label(1))
    for seq in range(1, 6):
        h.rx(hb(seq))
        h.tick(1.0)
    assert len(h.of(Label)) == 3  # nothing is due yet (first resend after 100 s)
    h.rx(hb(5))  # the same count again (insecure mode, a duplicate): not a restart
    h.tick(1.0)
    assert len(h.of(Label)) == 3
    h.rx(hb(1))  # the vehicle restarted
    h.tick(1.0)
    assert sorted(m.image_id for m in h.of(Label)[3:]) == [0, 2]  # the unacked ones, once each
    h.rx(hb(2))
    h.tick(1.0)
    assert len(h.of(Label)) == 5  # then the usual backoff again
    h.tick(49.0)
    h.rx(hb(3))  # heard again after 50 s (half label_resend_s) of silence: the relay or the link was down
    h.tick()
    assert sorted(m.image_id for m in h.of(Label)[5:]) == [0, 2]
    h.close()


def test_restart_reasks_unlabelled_and_resends_unacked(tmp_path):
    op = SlowOperator(OracleOperator(INTEREST), delay_sampler("fixed", 50.0, None))
    h = Harness(tmp_path, operator=op)
    h.rx(request(1, 0, 0))
    h.rx(request(2, 0, 1))
    h.tick(50.0)
    assert sorted(m.image_id for m in h.of(Label)) == [1, 2]
    h.rx(ack_label(1))
    h.rx(request(3, 1, 1))  # asked, but the station stops before the operator answers
    h.tick(10.0)
    h.close()

    h2 = Harness(tmp_path)  # a fresh process: new clock at 0, immediate oracle
    assert h2.of(Label) == []
    h2.tick()
    sent = sorted((m.image_id, m.interesting) for m in h2.of(Label))
    assert sent == [(2, False), (3, True)]  # 2 resent (never acked), 3 answered now; 1 was acked
    assert h2.core.counters.resends == 1 and h2.core.counters.labels_sent == 1
    labelled = [json.loads(line)["image_id"] for line in (tmp_path / "labels.jsonl").read_text().splitlines()]
    assert labelled == [1, 2, 3]
    # the reloaded label keeps its original operator and verdict
    assert [m.operator for m in h2.of(Label) if m.image_id == 2] == ["slow+oracle"]
    h2.rx(request(2, 0, 1))  # duplicates of stored requests are acked, not re-stored or re-asked
    assert len((tmp_path / "requests.jsonl").read_text().splitlines()) == 3
    h2.close()


def test_labels_sent_before_the_vehicle_is_heard_after_a_restart_go_again_on_its_first_heartbeat(tmp_path):
    """A station restarted together with the relay sends its unacked and newly answered labels into a link
    that may not be up yet; the vehicle's first heartbeat proves the link is back, so they go again then
    (not after label_resend_s, which may outlast the mission). Labels sent after the vehicle was heard
    wait for their backoff as usual."""

    def hb(seq):
        return Heartbeat(mission_id=M, node="vehicle", stamp_s=1.0, seq=seq)

    h = Harness(tmp_path, operator=SlowOperator(OracleOperator(INTEREST), delay_sampler("fixed", 50.0, None)))
    h.rx(request(1, 0, 0))
    h.tick(50.0)
    h.rx(request(2, 0, 1))  # stored; the station is killed before its operator answers
    h.close()

    h2 = Harness(tmp_path)  # restarted: image 1 unacked (resent at once), image 2 answered now
    h2.tick()
    assert sorted(m.image_id for m in h2.of(Label)) == [1, 2]
    h2.tick(1.0)
    assert len(h2.of(Label)) == 2  # nothing due before the backoff...
    h2.rx(hb(7))  # ...but the vehicle is heard now: both were sent blind, both go again
    h2.tick()
    assert sorted(m.image_id for m in h2.of(Label)[2:]) == [1, 2]
    h2.rx(hb(8))
    h2.tick(1.0)
    assert len(h2.of(Label)) == 4  # once: the next heartbeat is no reason to send again
    h2.rx(request(3, 1, 1))
    h2.tick()
    h2.rx(hb(9))
    h2.tick(1.0)
    assert [m.image_id for m in h2.of(Label)[4:]] == [3]  # sent after the vehicle was heard: not blind
    h2.close()


def test_restart_tolerates_a_torn_labels_file(tmp_path):
    h = Harness(tmp_path)
    h.rx(request(1))
    h.tick()
    h.close()
    path = tmp_path / "labels.jsonl"
    path.write_bytes(path.read_bytes()[:-7])  # torn: as if the label was never written
    h2 = Harness(tmp_path)
    h2.tick()
    assert [m.image_id for m in h2.of(Label)] == [1]  # re-asked and labelled again
    assert len(path.read_text().splitlines()) == 1
    h2.close()


def test_garbage_never_raises_and_is_counted(tmp_path):
    h = Harness(tmp_path)
    for kind in (topics.LABEL_REQUEST, topics.ACK, topics.TELEMETRY, topics.HEARTBEAT, topics.STATUS):
        key = topics.topside_in(M, kind)
        for junk in (b"", b"\x00", b"\xff" * 100, b"\x93\x01\x02\x03", encode(ack_label(1))[:-1], 12345, None):
            h.core.handle(key, junk, 0.0)
    h.core.handle(topics.topside_in(M, topics.ACK), encode(request(1)), 0.0)  # wrong type for the key
    h.core.handle("corobot/m1/topside/in/bogus", encode(request(1)), 0.0)  # not a key of ours
    h.core.handle(topics.topside_in("other", topics.LABEL_REQUEST), encode(request(1)), 0.0)
    other = LabelRequest(
        mission_id="other", image_id=1, stamp_s=0.0, north_m=0, east_m=0, cell_ix=0, cell_iy=0, jpeg=JPEG, selector="x"
    )
    h.core.handle(topics.topside_in(M, topics.LABEL_REQUEST), encode(other), 0.0)  # message of another mission
    assert h.core.counters.malformed == 5 * 7 + 4
    assert h.core.requests == {}
    h.rx(request(1))
    h.tick()
    assert [m.image_id for m in h.of(Label)] == [1]
    h.close()


def test_out_of_map_request_is_an_error_not_a_crash(tmp_path, caplog):
    h = Harness(tmp_path)
    h.rx(request(1, 9, 9))
    h.tick()
    assert h.core.counters.operator_errors == 1 and h.of(Label) == []
    assert "outside the 2x3 interest map" in caplog.text
    assert [a.acked_id for a in h.of(Ack)] == [1]  # still stored and acknowledged
    h.close()


def test_telemetry_status_and_heartbeats(tmp_path):
    h = Harness(tmp_path, heartbeat_period_s=1.0)
    h.rx(
        Telemetry(
            mission_id=M,
            stamp_s=1.0,
            north_m=1,
            east_m=2,
            depth_m=3,
            heading_rad=0.5,
            mission_step=4,
            reward_collected=1,
            reward_estimated=2.5,
            labels_known=1,
            queries_pending=0,
            queue_depth=2,
            state="running",
            autopilot_ok=True,
        )
    )
    h.rx(MissionStatus(mission_id=M, stamp_s=2.0, state="paused", step=4, detail="operator pause"))
    h.rx(Heartbeat(mission_id=M, node="vehicle", stamp_s=2.0, seq=0))
    lines = [json.loads(line) for line in (tmp_path / "telemetry.jsonl").read_text().splitlines()]
    assert [r["type"] for r in lines] == ["Telemetry", "MissionStatus"]
    assert lines[1]["state"] == "paused" and lines[0]["queue_depth"] == 2
    for _ in range(5):
        h.tick(0.5)
    hb = h.of(Heartbeat)
    assert [b.seq for b in hb] == [0, 1, 2] and all(b.node == "topside" for b in hb)
    assert h.core.counters.telemetry == 2 and h.core.counters.heartbeats_rx == 1
    assert "vehicle_heard=" in h.core.status_line(h.clock.now())
    h.close()


def test_scripted_commands_publish_at_their_time_and_resend_until_acked(tmp_path):
    h = Harness(
        tmp_path, command_at=("10:start", "20:set-selector=regret"), command_resend_s=5.0, command_max_attempts=3
    )
    h.tick(9.0)
    assert h.of(OperatorCommand) == []
    h.tick(1.0)
    (start,) = h.of(OperatorCommand)
    assert start.command is CommandKind.START
    h.rx(Ack(mission_id=M, acked_type="OperatorCommand", acked_id=start.command_id, stamp_s=10.0))
    for _ in range(40):
        h.tick(1.0)
    cmds = h.of(OperatorCommand)
    sel = [c for c in cmds if c.command is CommandKind.SET_SELECTOR]
    assert len([c for c in cmds if c.command is CommandKind.START]) == 1
    assert len(sel) == 3 and sel[0].selector == "regret" and len({c.command_id for c in sel}) == 1
    h.close()
    h2 = Harness(
        tmp_path, command_at=("10:start", "20:set-selector=regret"), command_resend_s=5.0, command_max_attempts=3
    )
    h2.tick(30.0)
    # start was acked before the restart: not sent again; the unacked one resumes with its command_id
    assert [c.command_id for c in h2.of(OperatorCommand)] == [sel[0].command_id]
    h2.close()


def test_restart_skips_command_and_ack_lines_with_a_list_for_an_id(tmp_path):
    """A hand-edited commands.jsonl / acks.jsonl line with an unhashable id is a bad record, not a TypeError."""
    (tmp_path / "commands.jsonl").write_text(json.dumps({"script_index": [0], "command_id": 1}) + "\n")
    (tmp_path / "acks.jsonl").write_text(json.dumps({"acked_type": "OperatorCommand", "acked_id": [1]}) + "\n")
    h = Harness(tmp_path, command_at=("10:start",))
    h.tick(10.0)
    (start,) = h.of(OperatorCommand)  # sent afresh: the damaged line says nothing about it
    assert start.command is CommandKind.START
    h.close()


def test_parse_command_at():
    assert parse_command_at("5:start").command is CommandKind.START
    sc = parse_command_at("600:set-selector=infogain")
    assert (sc.at_s, sc.command, sc.selector) == (600.0, CommandKind.SET_SELECTOR, "infogain")
    for bad, msg in (
        ("start", "expected T:COMMAND"),
        ("x:start", "not a number"),
        ("5:jump", "unknown command"),
        ("5:set-selector", "needs a selector"),
        ("5:set-selector=best", "unknown selector 'best'"),
        ("5:pause=regret", "only set-selector"),
    ):
        with pytest.raises(ConfigError, match=msg):
            parse_command_at(bad)


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"epsilon": 1.5}, "epsilon"),
        ({"time_scale": 0}, "time_scale"),
        ({"label_resend_s": -1}, "label_resend_s"),
        ({"label_resend_s": 100, "label_resend_max_s": 50}, "label_resend_max_s"),
        ({"operator": "human"}, "operator"),
        ({"delay_dist": "gamma"}, "delay_dist"),
        ({"mission": "a/b"}, "mission"),
        ({"connect": ["localhost:7447"]}, "connect[0]"),
        ({"command_at": ["5:start", "zz"]}, "command_at[1]"),
        ({"epsilon": "lots"}, "epsilon"),
        ({"no_such": 1}, "no_such"),
    ],
)
def test_bad_config_names_the_field(overrides, field):
    with pytest.raises(ConfigError) as info:
        build_config(StationConfig, None, overrides)
    assert info.value.field == field


def test_config_from_toml(tmp_path):
    path = tmp_path / "topside.toml"
    path.write_text('mission = "dive7"\noperator = "noisy+slow"\nepsilon = 0.2\ncommand_at = ["5:start"]\n')
    config = build_config(StationConfig, path, {"epsilon": 0.3})
    assert (config.mission, config.operator, config.epsilon) == ("dive7", "noisy+slow", 0.3)
    assert config.scheduled_commands()[0].command is CommandKind.START


def test_a_final_status_is_acknowledged_every_time_and_no_other_is(tmp_path):
    h = Harness(tmp_path)
    h.rx(MissionStatus(mission_id=M, stamp_s=1.0, state="running", step=0, detail="started"))
    h.rx(MissionStatus(mission_id=M, stamp_s=2.0, state="paused", step=3, detail="paused by operator"))
    assert not h.of(Ack)  # only the end of the mission is acknowledged
    h.rx(MissionStatus(mission_id=M, stamp_s=9.0, state="done", step=20, detail="mission complete"))
    h.rx(MissionStatus(mission_id=M, stamp_s=14.0, state="done", step=20, detail="mission complete"))  # repeated
    assert [(a.acked_type, a.acked_id) for a in h.of(Ack)] == [("MissionStatus", 20)] * 2
    h.rx(MissionStatus(mission_id=M, stamp_s=20.0, state="aborted", step=21, detail="aborted by operator"))
    assert [(a.acked_type, a.acked_id) for a in h.of(Ack)][-1] == ("MissionStatus", 21)
    h.close()
