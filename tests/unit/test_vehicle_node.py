"""The vehicle node's core with scripted fakes for the vehicle, camera and transport (real store on disk)."""

import numpy as np
import pytest

from shared.messages import (Ack, CameraImage, CommandKind, Heartbeat, Label, LabelRequest, MissionState,
                             MissionStatus, OperatorCommand, Telemetry)
from vehicle.interface import VehicleState
from vehicle.node import VehicleNode, VehicleNodeConfig
from vehicle.store import VehicleStore

N = 12


class FakeVehicle:
    """Teleports to the first waypoint it is given (one cell per step)."""

    def __init__(self):
        self.pose = (5.0, 5.0)
        self.link_ok = True
        self.holds = 0

    def setup(self): pass
    def shutdown(self): pass
    def step(self, now): pass

    def state(self):
        return VehicleState(stamp_s=0.0, north_m=self.pose[0], east_m=self.pose[1], link_ok=self.link_ok)

    def goto(self, waypoints):
        self.pose = waypoints[0]

    def hold(self):
        self.holds += 1


class FakeCamera:
    def __init__(self, vehicle):
        self.vehicle = vehicle

    def capture(self):
        n, e = self.vehicle.pose
        return CameraImage(mission_id="t", image_id=0, stamp_s=0.0, north_m=n, east_m=e, depth_m=0.0,
                           heading_rad=0.0, width_px=4, height_px=4, rgb=bytes(range(48)))


class FakeTransport:
    def __init__(self):
        self.sent, self.inbox = [], []

    def publish(self, msg):
        self.sent.append(msg)

    def receive(self):
        out, self.inbox = self.inbox, []
        return out

    def of(self, cls):
        return [m for m in self.sent if isinstance(m, cls)]


def make(tmp_path, **kw):
    z = np.random.default_rng(0).dirichlet(np.ones(3), size=(N, N))
    vehicle = FakeVehicle()
    transport = FakeTransport()
    config = VehicleNodeConfig(mission_id="t", n_steps=20, step_period_s=1.0, thumbnail_bytes=400,
                               telemetry_period_s=5.0, **kw)
    node = VehicleNode(config, topic_z=z, cell_size_m=2.0, vehicle=vehicle, camera=FakeCamera(vehicle),
                       transport=transport, store=VehicleStore(tmp_path))
    return node, vehicle, transport


def run(node, t0, t1, dt=0.5):
    t = t0
    while t <= t1:
        node.step(t)
        t += dt
    return t


def label(image_id, interesting=True, stamp=0.0):
    return Label(mission_id="t", image_id=image_id, interesting=interesting, operator="bot", stamp_s=stamp)


def test_steps_on_schedule_requests_one_at_a_time_and_publishes_telemetry(tmp_path):
    node, vehicle, tx = make(tmp_path)
    node.setup(0.0)
    run(node, 0.0, 4.9)
    assert node.step_index == 5  # t = 0, 1, 2, 3, 4
    (request,) = tx.of(LabelRequest)  # no label back yet: one request outstanding
    assert request.jpeg.startswith(b"\xff\xd8") and len(request.jpeg) <= 400 and request.image_id == 0
    assert request.north_m == request.cell_ix * 2.0
    assert tx.of(Telemetry) and tx.of(Heartbeat) and tx.of(MissionStatus)[0].state is MissionState.RUNNING
    assert (tmp_path / "images" / "0.png").exists()


def test_label_is_applied_persisted_acknowledged_and_reopens_the_slot(tmp_path):
    node, vehicle, tx = make(tmp_path)
    node.setup(0.0)
    run(node, 0.0, 2.0)
    tx.inbox.append(label(0, True))
    run(node, 2.5, 3.0)
    assert node.executive.labels == {0: True}
    acks = [a for a in tx.of(Ack) if a.acked_type == "Label"]
    assert [a.acked_id for a in acks] == [0]
    assert len(tx.of(LabelRequest)) == 2
    tx.inbox.append(label(0, True))  # a resend (our ack was lost): acknowledged again, applied once
    run(node, 3.5, 4.0)
    assert [a.acked_id for a in tx.of(Ack) if a.acked_type == "Label"] == [0, 0]
    assert (tmp_path / "labels.jsonl").read_text().count('"image_id": 0') == 1


def test_commands_are_acknowledged_obeyed_once_and_pause_holds(tmp_path):
    node, vehicle, tx = make(tmp_path)
    node.setup(0.0)
    run(node, 0.0, 1.0)
    pause = OperatorCommand(mission_id="t", command_id=7, stamp_s=0.0, command=CommandKind.PAUSE)
    tx.inbox += [pause, pause]
    run(node, 1.5, 5.0)
    steps_when_paused = node.step_index
    assert node.state is MissionState.PAUSED and vehicle.holds >= 1
    assert [a.acked_id for a in tx.of(Ack) if a.acked_type == "OperatorCommand"] == [7, 7]
    tx.inbox.append(OperatorCommand(mission_id="t", command_id=8, stamp_s=0.0, command=CommandKind.SET_SELECTOR,
                                    selector="entropy"))
    tx.inbox.append(OperatorCommand(mission_id="t", command_id=9, stamp_s=0.0, command=CommandKind.RESUME))
    run(node, 5.5, 8.0)
    assert node.executive.selector.name == "entropy" and node.state is MissionState.RUNNING
    assert node.step_index > steps_when_paused


def test_autopilot_loss_holds_and_recovers_by_itself(tmp_path):
    node, vehicle, tx = make(tmp_path)
    node.setup(0.0)
    run(node, 0.0, 1.0)
    vehicle.link_ok = False
    run(node, 1.5, 4.0)
    assert node.state is MissionState.HOLD
    held_at = node.step_index
    vehicle.link_ok = True
    run(node, 4.5, 6.0)
    assert node.state is MissionState.RUNNING and node.step_index > held_at


def test_mission_completes_and_waits_for_start_when_asked(tmp_path):
    node, vehicle, tx = make(tmp_path / "a")
    node.setup(0.0)
    run(node, 0.0, 30.0)
    assert node.state is MissionState.DONE and node.step_index == 20 and node.finished
    idle, _, tx2 = make(tmp_path / "b", autostart=False)
    idle.setup(0.0)
    run(idle, 0.0, 3.0)
    assert idle.step_index == 0 and idle.state is MissionState.IDLE
    tx2.inbox.append(OperatorCommand(mission_id="t", command_id=1, stamp_s=0.0, command=CommandKind.START))
    run(idle, 3.5, 5.0)
    assert idle.state is MissionState.RUNNING and idle.step_index >= 1


def test_restart_restores_observations_labels_and_pending_requests(tmp_path):
    node, vehicle, tx = make(tmp_path)
    node.setup(0.0)
    run(node, 0.0, 2.0)
    tx.inbox.append(label(0, False))
    run(node, 2.5, 6.0)
    before = (dict(node.executive.labels), set(node.executive.pending), node.step_index, node.executive.visited.copy())
    node.shutdown(6.0)
    again, _, tx2 = make(tmp_path)
    again.setup(10.0)
    assert dict(again.executive.labels) == before[0]
    assert set(again.executive.pending) == before[1]
    assert again.step_index == before[2]
    np.testing.assert_array_equal(again.executive.visited, before[3])
    assert "resumed after restart" in tx2.of(MissionStatus)[0].detail


def test_messages_of_another_mission_are_ignored(tmp_path):
    node, _, tx = make(tmp_path)
    node.setup(0.0)
    tx.inbox.append(Label(mission_id="other", image_id=0, interesting=True, operator="x", stamp_s=0))
    run(node, 0.0, 2.0)
    assert node.executive.labels == {} and node.counters["ignored"] == 1


def test_bad_config_names_the_field():
    from shared.errors import ConfigError
    with pytest.raises(ConfigError, match="step_period_s"):
        VehicleNodeConfig(step_period_s=0).validate()
    with pytest.raises(ConfigError, match="mission_id"):
        VehicleNodeConfig(mission_id="a/b").validate()


def test_a_request_topside_never_acknowledged_is_chosen_again(tmp_path):
    node, vehicle, tx = make(tmp_path, request_ack_timeout_s=3.0)
    node.setup(0.0)
    run(node, 0.0, 2.0)
    assert len(tx.of(LabelRequest)) == 1
    run(node, 2.5, 3.5)  # t = 3: no Ack for 3 s -> released, a new request goes out
    assert len(tx.of(LabelRequest)) == 2
    tx.inbox.append(Ack(mission_id="t", acked_type="LabelRequest", acked_id=tx.of(LabelRequest)[1].image_id,
                        stamp_s=3.5))
    run(node, 4.0, 9.0)  # acknowledged: wait for the label, do not choose again
    assert len(tx.of(LabelRequest)) == 2
