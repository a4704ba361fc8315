"""The study's camera can move as the rehearsal's does (``--camera-speed-mps``): each learned-mode image is
rendered at the vehicle's heading and with that speed's motion blur; without it, at heading 0 and still."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from corobot.shared.errors import ConfigError
from corobot.sim.study import experiment as E
from corobot.sim.study.rollout import MissionConfig, run_mission
from corobot.sim.world.camera import Camera
from corobot.sim.world.camera_config import preset
from corobot.sim.world.maps import make_world, voronoi_topic_map


class RecordingCamera:
    """The underwater camera, noting the pose of every render."""

    def __init__(self, topic_map):
        self.camera = Camera(topic_map, seed=3, config=preset("underwater"))
        self.poses: list[tuple[float, float]] = []

    def render(self, ix, iy, *, heading_rad=0.0, speed_mps=0.0, altitude_m=None):
        self.poses.append((heading_rad, speed_mps))
        return self.camera.render(ix, iy, heading_rad=heading_rad, speed_mps=speed_mps, altitude_m=altitude_m)

    def __getattr__(self, name):
        return getattr(self.camera, name)


def _run(speed):
    world = make_world(voronoi_topic_map(1, size=(16, 16), n_topics=4, n_regions=6), seed=1)
    camera = RecordingCamera(world.topic_map)
    config = MissionConfig(n_steps=30, observation="learned", camera=preset("underwater"), camera_speed_mps=speed)
    result = run_mission(world.topic_map.z, world.interest, config, trial_seed=4, camera=camera)
    return camera.poses, result


def test_a_moving_study_camera_renders_at_the_vehicle_s_heading_and_speed():
    poses, _ = _run(1.0)
    assert len(poses) == 30 and {s for _, s in poses} == {1.0}
    headings = np.array([h for h, _ in poses])
    assert np.ptp(headings) > 1.0  # the vehicle turned, and its images turned with it


def test_the_paper_protocol_s_camera_stays_at_heading_0_and_still():
    poses, _ = _run(None)
    assert set(poses) == {(0.0, 0.0)}


def test_camera_speed_is_checked_and_reaches_only_the_learned_modes():
    with pytest.raises(ConfigError, match="camera_speed_mps"):
        MissionConfig(camera_speed_mps=-1.0).validate()
    config = dataclasses.replace(E.StudyConfig(), camera_speed_mps=1.0)
    with pytest.raises(ConfigError, match="camera_speed_mps"):
        dataclasses.replace(config, camera_speed_mps=float("nan")).validate()
    assert E.mission_config(config, "regret", 5.0, observation="learned").camera_speed_mps == 1.0
    assert E.mission_config(config, "regret", 5.0, observation="oracle").camera_speed_mps is None


def test_lockstep_rollouts_with_a_moving_camera_equal_rollouts_run_alone():
    """Forked rollouts share one observation model while they see the same images: with a moving camera that
    is the same cell *and* heading (a shared model fed another heading's image was out of lockstep)."""
    config = E.StudyConfig(
        experiments=("voronoi",),
        n_maps=1,
        n_trials=1,
        periods=(2.0, 5.0, 10.0),
        selectors=("regret", "uniform", "random"),
        n_steps=80,
        map_size=20,
        n_topics=4,
        n_regions=6,
        observations=("learned",),
        camera="underwater",
        camera_speed_mps=1.0,
    )
    shared = E.run_unit((config, "voronoi", 0, 0))
    alone = E.run_unit((config, "voronoi", 0, 0), share_prefix=False)
    strip = lambda rs: [{k: v for k, v in r.items() if k != "seconds"} for r in rs]  # noqa: E731
    assert strip(shared) == strip(alone)
