"""Placing camera images from the pose history (vehicle/camera/pose.py), and the vehicle node's use of it.

Oracles: hand-computed interpolations; and the simulator's kinematic vehicle as ground truth for
a camera with 0.5 s latency at 1.5 m/s (the issue's target: >= 99% of images in the true cell).
"""

import heapq
import math

import numpy as np
import pytest

from corobot.shared.messages import CameraImage
from corobot.sim.autopilot.kinematics import KinematicState, KinematicVehicle, Target
from corobot.vehicle.camera.frames import Frame, FrameBuffer, StreamClock
from corobot.vehicle.camera.pose import Pose, PoseHistory, PoseRefused, camera_point
from corobot.vehicle.camera.server import CameraServer, ServerSettings
from corobot.vehicle.interface import VehicleState

TOL = 1e-9
TRANSIT = 0.002  # a position report's way from the autopilot to the vehicle process (UDP on the LAN)


def history(*poses, **kw):
    h = PoseHistory(**kw)
    for p in poses:
        h.add(p)
    return h


def test_interpolates_between_reports_by_hand():
    h = history(
        Pose(stamp_s=10.0, north_m=0.0, east_m=0.0, heading_rad=0.0),
        Pose(stamp_s=11.0, north_m=2.0, east_m=-1.0, depth_m=4.0, heading_rad=0.5),
    )
    p = h.at(10.25)  # a quarter of the way
    assert abs(p.north_m - 0.5) < TOL and abs(p.east_m + 0.25) < TOL and abs(p.depth_m - 1.0) < TOL
    assert abs(p.heading_rad - 0.125) < TOL
    assert abs(h.at(10.0).north_m) < TOL and abs(h.at(11.0).north_m - 2.0) < TOL


def test_heading_takes_the_short_way_round():
    h = history(
        Pose(stamp_s=0.0, north_m=0, east_m=0, heading_rad=math.radians(170)),
        Pose(stamp_s=1.0, north_m=0, east_m=0, heading_rad=math.radians(-170)),
    )
    assert abs(abs(math.degrees(h.at(0.5).heading_rad)) - 180.0) < 1e-6  # through 180, not through 0


def test_extrapolates_a_little_past_the_newest_then_refuses():
    h = history(Pose(stamp_s=0.0, north_m=0.0, east_m=0.0), Pose(stamp_s=0.2, north_m=0.3, east_m=0.0), max_lead_s=0.5)
    assert abs(h.at(0.4).north_m - 0.6) < TOL  # the last segment's velocity, 1.5 m/s
    with pytest.raises(PoseRefused) as e:
        h.at(0.8)
    assert e.value.reason == "after_history"


def test_refusals_are_named():
    with pytest.raises(PoseRefused) as e:
        PoseHistory().at(1.0)
    assert e.value.reason == "no_pose"
    h = history(
        Pose(stamp_s=5.0, north_m=0, east_m=0),
        Pose(stamp_s=6.0, north_m=1, east_m=0),
        Pose(stamp_s=20.0, north_m=9, east_m=0),
        max_gap_s=2.0,
    )
    with pytest.raises(PoseRefused) as e:
        h.at(4.9)
    assert e.value.reason == "before_history"
    with pytest.raises(PoseRefused) as e:
        h.at(10.0)
    assert e.value.reason == "pose_gap"


def test_window_forgets_old_reports_and_ignores_stale_ones():
    h = PoseHistory(window_s=10.0)
    for t in range(30):
        h.add(Pose(stamp_s=float(t), north_m=float(t), east_m=0.0))
    h.add(Pose(stamp_s=3.0, north_m=0.0, east_m=0.0))
    assert h.stale == 1
    lo, hi = h.span_s
    assert hi == 29.0 and 18.0 <= lo <= 19.0
    with pytest.raises(PoseRefused):
        h.at(17.0)


def test_camera_offset_rotates_with_heading():
    # Heading east (pi/2): "ahead" is +east, "starboard" is -north (south).
    n, e = camera_point(Pose(stamp_s=0, north_m=10.0, east_m=20.0, heading_rad=math.pi / 2), forward_m=1.0, right_m=0.5)
    assert abs(n - 9.5) < 1e-9 and abs(e - 21.0) < 1e-9


# ------------------------------------------------------------------ ground truth at 1.5 m/s, 0.5 s latency
def _trial(
    seed: int,
    *,
    latency_s=0.5,
    configured_latency_s=0.5,
    jitter_s=0.01,
    naive=False,
    seconds=900.0,
    cell_m=2.0,
    offset=(0.4, 0.0),
):
    """Fraction of images whose placed cell is the true cell (the sim's kinematic vehicle is the truth).

    The autopilot reports position at 5 Hz, :data:`TRANSIT` late; frames are taken at 30 fps, stamped
    with the sender's 90 kHz-like clock (offset arbitrarily), and reach the camera node ``latency_s``
    plus a queueing delay (exponential, mean ``jitter_s``) later; the node de-jitters them with
    :class:`StreamClock`, as the RTP source does; its clock is 1234.5 s off the vehicle's; queries
    every 2 s take 2 ms each way. ``naive``: place the image at the vehicle's newest pose at the query.
    """
    rng = np.random.default_rng(seed)
    kv = KinematicVehicle(initial=KinematicState(north_m=100.0, east_m=100.0))
    dt, t = 0.02, 0.0
    truth = {}  # loop step -> (north, east, heading)
    poses = PoseHistory()
    buffer = FrameBuffer(keep=60, max_age_s=5.0)
    server = CameraServer(
        ServerSettings(mission_id="t", width_px=8, height_px=8, offset_forward_m=offset[0], offset_right_m=offset[1]),
        buffer,
        lambda img, w, h: np.zeros((h, w, 3), np.uint8),
    )
    node_clock_offset = 1234.5
    stream_clock = StreamClock()
    pending = []  # heap of (arrival_t, seq, kind, what)
    next_report, next_frame, next_query = 0.0, 0.0, 3.0
    hits = total = seq = 0
    goal = None
    step = 0
    while t < seconds:
        s = kv.state
        if goal is None or math.hypot(goal[0] - s.north_m, goal[1] - s.east_m) < 1.0:
            goal = tuple(rng.uniform(20, 180, size=2))  # a new leg: a turn every ~10-150 m
            kv.set_target(Target(north_m=goal[0], east_m=goal[1]))
        truth[step] = (s.north_m, s.east_m, s.heading_rad)
        if t >= next_report:
            report_t = t + TRANSIT  # arrives a little later; stamped on arrival, as the node does
            heapq.heappush(
                pending,
                (
                    report_t,
                    seq := seq + 1,
                    "pose",
                    Pose(stamp_s=report_t, north_m=s.north_m, east_m=s.east_m, heading_rad=s.heading_rad),
                ),
            )
            next_report += 0.2
        if t >= next_frame:
            heapq.heappush(pending, (t + latency_s + rng.exponential(jitter_s), seq := seq + 1, "frame", step))
            next_frame += 1 / 30
        while pending and pending[0][0] <= t:
            arrival, _, kind, what = heapq.heappop(pending)
            if kind == "pose":
                poses.add(what)
            else:  # the node stamps by the sender's clock (offset 77.7 s), de-jittered, minus its latency
                stamped = stream_clock.stamp(what * dt + 77.7, arrival + node_clock_offset)
                buffer.push(Frame(taken_s=stamped - configured_latency_s, image=None, meta={"step": what}))
        if t >= next_query:
            next_query += 2.0
            frame = buffer.choose(t + 0.002 + node_clock_offset)
            image: CameraImage = server.answer(t + 0.002 + node_clock_offset)
            rtt = 0.004
            tn, te, th = truth[frame.meta["step"]]
            true_cell = camera_cell(Pose(stamp_s=0, north_m=tn, east_m=te, heading_rad=th), offset, cell_m)
            if naive:
                cell = camera_cell(poses.at(poses.span_s[1]), offset, cell_m)
            else:
                pose = poses.at(t + rtt / 2 - image.age_s)  # what vehicle/node.py does (reply made mid-query)
                cell = camera_cell(pose, (image.offset_forward_m, image.offset_right_m), cell_m)
            hits += cell == true_cell
            total += 1
        kv.step(dt)
        step += 1
        t = step * dt
    return hits / total, total


def camera_cell(pose, offset, cell_m):
    n, e = camera_point(pose, forward_m=offset[0], right_m=offset[1])
    return int(round(n / cell_m)), int(round(e / cell_m))


def test_images_land_in_the_true_cell_at_1_5_m_s_with_half_a_second_of_latency():
    fractions = [_trial(seed, seconds=600.0) for seed in range(3)]
    hits = sum(f * n for f, n in fractions) / sum(n for _, n in fractions)
    assert sum(n for _, n in fractions) >= 890
    assert hits >= 0.99, f"only {hits:.3f} of images placed in the true cell"


def test_placing_at_the_query_instead_would_miss_the_target():
    # The same world without the pose history: the check above is not passed by accident.
    frac, _ = _trial(0, naive=True, seconds=300.0)
    assert frac < 0.9


def test_a_latency_left_unconfigured_misplaces_images():
    frac, _ = _trial(0, configured_latency_s=0.0, seconds=300.0)
    assert frac < 0.9


# ------------------------------------------------------------------ the vehicle node places unposed images
class _Vehicle:
    def __init__(self):
        self.t = 0.0

    def setup(self):
        pass

    def shutdown(self):
        pass

    def step(self, now):
        self.t = now

    def goto(self, waypoints):
        pass

    def hold(self):
        pass

    def state(self):  # heading east at 1 m/s along y: east = t
        return VehicleState(stamp_s=self.t, north_m=4.0, east_m=self.t, heading_rad=math.pi / 2)


class _UnposedCamera:
    """A real camera's reply: no pose, 3 s old, mounted 1 m ahead; made 0.1 s after the step began."""

    def __init__(self):
        self.vehicle = None
        self.last_reply_s = None

    def capture(self):
        self.last_reply_s = self.vehicle.t + 0.1
        return CameraImage(
            mission_id="t",
            image_id=1,
            stamp_s=50.0,
            north_m=0.0,
            east_m=0.0,
            depth_m=0.0,
            heading_rad=0.0,
            width_px=16,
            height_px=16,
            rgb=bytes(16 * 16 * 3),
            age_s=3.0,
            posed=False,
            offset_forward_m=1.0,
            meta='{"exposure_s":0.01}',
        )


class _Transport:
    def publish(self, msg):
        pass

    def receive(self):
        return []


def test_vehicle_node_places_a_real_cameras_image_where_it_was_taken(tmp_path):
    from corobot.shared.survey import SurveyArea
    from corobot.vehicle.node import VehicleNode, VehicleNodeConfig
    from corobot.vehicle.observation import make_observation_model
    from corobot.vehicle.store import VehicleStore

    area = SurveyArea(nx=40, ny=40, cell_size_m=2.0)
    z = np.random.default_rng(0).dirichlet(np.ones(3), size=area.shape)
    node = VehicleNode(
        VehicleNodeConfig(mission_id="t", n_steps=30, step_period_s=10.0),
        observation_model=make_observation_model("oracle", area.shape, topic_z=z),
        area=area,
        vehicle=(vehicle := _Vehicle()),
        camera=(camera := _UnposedCamera()),
        transport=_Transport(),
        store=VehicleStore(tmp_path),
    )
    camera.vehicle = vehicle
    node.setup(0.0)
    for k in range(0, 221):
        node.step(k * 0.1)  # position reports every 0.1 s; mission steps at 0, 10, 20 s
    records = node.store.load().observations
    # step at 0 s: taken at 0 + 0.1 - 3 < oldest pose: refused; at 10 s and 20 s: taken 7.1 s and 17.1 s,
    # east = 7.1 / 17.1 plus 1 m ahead (east), north 4 m.
    assert node.camera_refusals == {"before_history": 1} and node.counters["camera_refused"] == 1
    assert [r["east_m"] for r in records] == pytest.approx([8.1, 18.1], abs=1e-6)
    assert [r["north_m"] for r in records] == pytest.approx([4.0, 4.0], abs=1e-6)
    assert [tuple(r["cell"]) for r in records] == [(2, 4), (2, 9)]
    assert records[0]["camera"] == {"exposure_s": 0.01} and records[0]["age_s"] == 3.0
