"""More detail on request: layers that build on the thumbnail, vehicle core -> link -> station and back.

The round trip runs the real cores (VehicleNode with scripted vehicle/camera fakes, the sans-IO
link simulator with the default queues, StationCore with a real store on disk); only the
autopilot and the camera are fakes.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from corobot.link.presets import DEFAULT_QUEUES, preset
from corobot.link.simulator import TOPSIDE, VEHICLE, LinkSimulator
from corobot.shared import topics
from corobot.shared.codec import decode, encode
from corobot.shared.imagelayers import apply_layer, compose, decode_image
from corobot.shared.messages import DetailRequest, LabelRequest, Refinement
from corobot.shared.survey import SurveyArea
from corobot.topside.config import StationConfig
from corobot.topside.core import StationCore
from corobot.topside.operators import OracleOperator
from corobot.topside.store import Store
from corobot.vehicle.node import VehicleNode, VehicleNodeConfig
from corobot.vehicle.observation import make_observation_model
from corobot.vehicle.store import VehicleStore
from corobot.vehicle.thumbnail import fit_best_thumbnail, fit_refinement, fit_thumbnail
from tests.harness.vehicle_fakes import FakeVehicle, camera_image

M = "t"
N = 8
PX = 96
AREA = SurveyArea(nx=N, ny=N, cell_size_m=2.0)


def seabed(ix: int, iy: int, px: int = PX) -> np.ndarray:
    """A textured test image that differs from cell to cell (stripes of a cell-dependent period and hue)."""
    rng = np.random.default_rng([ix, iy])
    yy, xx = np.mgrid[0:px, 0:px]
    period = 4 + (ix * 3 + iy) % 9
    stripes = 0.5 + 0.5 * np.sin(2 * np.pi * (xx * np.cos(ix) + yy * np.sin(iy + 1)) / period)
    hue = rng.uniform(40, 220, 3)
    img = hue * (0.4 + 0.6 * stripes[..., None]) + rng.normal(0, 6, (px, px, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def rms(a: np.ndarray, b: np.ndarray) -> float:
    if a.shape != b.shape:
        a = np.asarray(Image.fromarray(a).resize(b.shape[1::-1], Image.Resampling.BICUBIC))
    return float(np.sqrt(np.mean((a.astype(float) - b.astype(float)) ** 2)))


# ----------------------------------------------------------------------------- the codec of layers


def test_best_thumbnail_fits_and_is_closer_than_the_legacy_jpeg():
    img = seabed(2, 3)
    legacy = fit_thumbnail(img, max_bytes=300)
    best = fit_best_thumbnail(img, max_bytes=300)
    assert len(best.data) <= 300 and best.format in ("webp", "jpeg")
    assert rms(decode_image(best.data), img) == pytest.approx(best.rms_error, abs=0.5)
    assert best.rms_error < rms(decode_image(legacy.data), img)


def test_a_refinement_fits_its_budget_and_brings_the_picture_closer():
    img = seabed(5, 1)
    base = fit_best_thumbnail(img, max_bytes=300)
    layer = fit_refinement(img, [base.data], max_bytes=1000)
    assert len(layer.data) <= 1000
    refined = compose(base.data, [layer.data])
    assert refined.shape[:2] == (layer.height_px, layer.width_px)
    assert rms(refined, img) < 0.8 * rms(decode_image(base.data), img)
    layer2 = fit_refinement(img, [base.data, layer.data], max_bytes=1000)
    assert rms(compose(base.data, [layer.data, layer2.data]), img) < rms(refined, img)


def test_a_layer_is_a_residual_not_a_copy():
    """Applied to another image's thumbnail, a layer does not produce this image: it only corrects its own base."""
    img, other = seabed(1, 1), seabed(6, 4)
    base = fit_best_thumbnail(img, max_bytes=300)
    layer = fit_refinement(img, [base.data], max_bytes=1000)
    wrong = apply_layer(decode_image(fit_best_thumbnail(other, max_bytes=300).data), layer.data)
    assert rms(wrong, img) > 2 * rms(compose(base.data, [layer.data]), img)


@pytest.mark.parametrize("data", [b"", b"\xff\xd8", b"\xff\xd8garbage", b"RIFF\x00\x00\x00\x00WEBPxx", b"GIF89a"])
def test_bad_bytes_are_a_value_error_never_a_pillow_exception(data):
    base = fit_best_thumbnail(seabed(0, 0), max_bytes=300).data
    with pytest.raises(ValueError, match="^(not a thumbnail|bad refinement)"):
        compose(base, [data])
    with pytest.raises(ValueError, match="^not a thumbnail"):
        decode_image(data)


# ----------------------------------------------------------------------------- the round trip


class SeabedCamera:
    def __init__(self, vehicle):
        self.vehicle = vehicle

    def capture(self):
        n, e = self.vehicle.pose
        return camera_image(n, e, seabed(int(round(n / 2)), int(round(e / 2))), mission_id=M)


class Transport:
    def __init__(self):
        self.outbox, self.inbox, self.sent = [], [], []

    def publish(self, msg):
        self.outbox.append(msg)
        self.sent.append(msg)

    def receive(self):
        out, self.inbox = self.inbox, []
        return out


class Never:
    """An operator that never answers, so the requests stay open (what is asked is "more detail")."""

    name = "never"

    def ask(self, request, now):
        pass

    def poll(self, now):
        return []


class Mission:
    """VehicleNode <-> LinkSimulator (default queues, a PSK link) <-> StationCore, all in mission time."""

    def __init__(self, tmp_path, operator=None):
        self.vehicle = FakeVehicle(pose=(4.0, 6.0))
        self.tx = Transport()
        z = np.random.default_rng(0).dirichlet(np.ones(3), size=(N, N))
        self.node = VehicleNode(
            VehicleNodeConfig(mission_id=M, n_steps=40, step_period_s=2.0, thumbnail_bytes=300),
            observation_model=make_observation_model("oracle", AREA.shape, topic_z=z),
            area=AREA,
            vehicle=self.vehicle,
            camera=SeabedCamera(self.vehicle),
            transport=self.tx,
            store=VehicleStore(tmp_path / "vehicle"),
        )
        self.link = LinkSimulator(*preset("whoi-psk5"), DEFAULT_QUEUES, seed=1)
        self.station_out = []
        self.config = StationConfig(
            mission=M, data_dir=str(tmp_path / "topside"), heartbeat_period_s=1000.0, refinement_bytes=1000
        )
        self.station = StationCore(
            self.config, Store(tmp_path / "topside"), operator or Never(), self.station_out.append
        )
        self.on_wire = []  # (side that sent, message class) in the order the link delivered them
        self.t = 0.0
        self.node.setup(0.0)

    def run(self, until_s, dt=0.5):
        while self.t < until_s:
            self.t += dt
            self.node.step(self.t)
            for msg in self.tx.outbox:
                self.link.push(VEHICLE, topics.kind_of(msg).value, encode(msg), now=self.t)
            self.tx.outbox = []
            self.station.step(self.t)
            for msg in self.station_out:
                self.link.push(TOPSIDE, topics.kind_of(msg).value, encode(msg), now=self.t)
            self.station_out.clear()
            for _, side, d in self.link.run_until(self.t):
                self.on_wire.append((side, d.msg_class))
                if side == TOPSIDE:
                    self.station.handle(topics.topside_in(M, d.msg_class), d.payload, self.t)
                else:
                    self.node.transport.inbox.append(decode(d.payload))

    def run_until(self, cond, limit_s=600.0):
        while not cond():
            assert self.t < limit_s, "condition not reached"
            self.run(self.t + 0.5)


def _requests(m):
    return [x for x in m.tx.sent if isinstance(x, LabelRequest)]


def test_more_detail_round_trip_refines_exactly_the_asked_image(tmp_path):
    m = Mission(tmp_path, operator=OracleOperator(np.zeros((N, N), bool)))  # answers: the vehicle asks again
    m.run_until(lambda: len(m.station.requests) >= 2)
    first, second = sorted(m.station.requests)[:2]
    truth = m.node.store.load_image(first)
    other_before = m.station.store.read_image(second)
    base = m.station.store.read_image(first)
    assert m.station.image_bytes(first) == len(base) <= 300

    asked = m.station.request_detail(first, m.t)
    assert asked == DetailRequest(mission_id=M, image_id=first, layer=1, max_bytes=1000, stamp_s=asked.stamp_s)
    m.run_until(lambda: m.station.counters.refinements >= 1)
    [layer] = m.station.layers[first]
    assert second not in m.station.layers and m.station.store.read_image(second) == other_before
    refined = compose(base, [layer])
    assert rms(refined, truth) < 0.8 * rms(decode_image(base), truth)  # closer to the vehicle's own image
    assert m.station.image_bytes(first) == len(base) + len(layer) <= 1300
    view = np.asarray(Image.open(io.BytesIO((tmp_path / "topside" / "images" / f"{first}.view.png").read_bytes())))
    assert np.array_equal(view, refined)

    m.station.request_detail(first, m.t)  # layer 2 builds on layer 1
    m.run_until(lambda: m.station.counters.refinements >= 2)
    assert len(m.station.layers[first]) == 2
    assert rms(compose(base, m.station.layers[first]), truth) < rms(refined, truth)
    assert m.node.counters["refinements"] == 2 and m.station.counters.refinements_dropped == 0

    # the station restarts: what it received is still there, and the next request asks for layer 3
    m.station.close()
    again = StationCore(m.config, Store(tmp_path / "topside"), Never(), m.station_out.append, now=m.t)
    assert again.layers[first] == m.station.layers[first] and again.image_bytes(first) == m.station.image_bytes(first)
    assert again.request_detail(first, m.t).layer == 3
    again.close()


def test_a_restarted_vehicle_codes_the_same_layers_again(tmp_path):
    m = Mission(tmp_path)
    m.run_until(lambda: len(m.station.requests) >= 1)
    iid = min(m.station.requests)
    m.station.request_detail(iid, m.t)
    m.run_until(lambda: m.station.counters.refinements >= 1)
    m.node._sent_layers.clear()  # what a restart loses: the layers are coded again from the stored image
    m.station.request_detail(iid, m.t)
    m.run_until(lambda: m.station.counters.refinements >= 2)
    assert m.station.counters.refinements_dropped == 0
    sent = [x for x in m.tx.sent if isinstance(x, Refinement)]
    assert [(r.image_id, r.layer) for r in sent] == [(iid, 1), (iid, 2)]


def test_refinement_travels_below_label_requests_on_the_link(tmp_path):
    m = Mission(tmp_path)
    m.run_until(lambda: len(m.station.requests) >= 1)
    m.station.request_detail(min(m.station.requests), m.t)
    m.run_until(lambda: m.station.counters.refinements >= 1)
    classes = [c for side, c in m.on_wire if side == TOPSIDE]
    assert "refinement" in classes and "label_request" in classes


def _station(tmp_path):
    config = StationConfig(mission=M, data_dir=str(tmp_path), heartbeat_period_s=1000.0)
    out = []
    core = StationCore(config, Store(tmp_path), OracleOperator(np.zeros((N, N), bool)), out.append)
    img = seabed(3, 3)
    base = fit_best_thumbnail(img, max_bytes=300)
    core.handle_message(
        LabelRequest(
            mission_id=M,
            image_id=7,
            stamp_s=1.0,
            north_m=0,
            east_m=0,
            cell_ix=1,
            cell_iy=1,
            jpeg=base.data,
            selector="regret",
        ),
        1.0,
    )
    return core, img, base


def refinement(layer_data, image_id=7, layer=1, w=96, h=96):
    return Refinement(
        mission_id=M, image_id=image_id, layer=layer, stamp_s=2.0, width_px=w, height_px=h, layer_data=layer_data
    )


def test_bad_refinements_are_counted_drops_that_change_nothing(tmp_path):
    core, img, base = _station(tmp_path)
    good = fit_refinement(img, [base.data], max_bytes=1000)
    bad = [
        refinement(good.data, image_id=8),  # an image the station has no thumbnail of
        refinement(good.data, layer=2),  # layer 1 missing
        refinement(b"\xff\xd8" + bytes(50)),  # does not decode
        refinement(good.data, w=good.width_px + 1),  # composes to another size than declared
    ]
    for msg in bad:
        core.handle_message(msg, 2.0)
    assert core.counters.refinements_dropped == len(bad) and core.layers == {}
    assert not (tmp_path / "refinements.jsonl").read_text()
    core.handle(topics.topside_in(M, topics.REFINEMENT), b"\x93\x01\x0a\x00", 2.0)  # malformed bytes
    assert core.counters.malformed == 1
    good_msg = refinement(good.data, w=good.width_px, h=good.height_px)
    core.handle(topics.topside_in(M, topics.REFINEMENT), encode(good_msg), 3.0)
    core.handle(topics.topside_in(M, topics.REFINEMENT), encode(good_msg), 3.5)  # the link's resend
    assert core.counters.refinements == 1 and core.counters.duplicate_refinements == 1
    core.close()


def test_the_vehicle_drops_detail_for_an_image_it_never_took(tmp_path):
    m = Mission(tmp_path)
    m.node.transport.inbox.append(DetailRequest(mission_id=M, image_id=999, layer=1, max_bytes=1000, stamp_s=0.0))
    m.node.step(0.5)
    assert m.node.counters["detail_dropped"] == 1
    assert not [x for x in m.tx.sent if isinstance(x, Refinement)]
