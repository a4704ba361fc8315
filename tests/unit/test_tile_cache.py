"""The study's per-unit tile cache: exactly the camera's tiles, read-only, and a study unit's records unchanged."""

import numpy as np
import pytest

from corobot.sim.study.tile_cache import TileCache
from corobot.sim.world.camera import Camera
from corobot.sim.world.camera_config import preset
from corobot.sim.world.maps import voronoi_topic_map


def test_a_cached_tile_is_the_camera_s_for_every_pose():
    topic_map = voronoi_topic_map(1, size=(12, 12), n_topics=4, n_regions=5)
    camera = Camera(topic_map, seed=2, config=preset("underwater"))
    cache = TileCache(Camera(topic_map, seed=2, config=preset("underwater")))
    poses = [dict(), dict(heading_rad=0.7), dict(speed_mps=1.5), dict(altitude_m=3.0), dict(heading_rad=0.7)]
    for cell in [(0, 0), (5, 7), (0, 0)]:
        for pose in poses:
            tile = cache.render(*cell, **pose)
            np.testing.assert_array_equal(tile, camera.render(*cell, **pose))
            with pytest.raises(ValueError):
                tile[0, 0, 0] = 1  # read-only: no caller can change a later rollout's image
    assert cache.misses == 2 * 4 and cache.hits == 3 * 5 - 8
    assert cache.tile_px == camera.tile_px  # other attributes pass through


def test_a_unit_s_records_are_the_same_with_and_without_the_shared_camera(monkeypatch):
    import corobot.sim.study.experiment as E

    config = E.StudyConfig(
        experiments=("voronoi",),
        n_maps=1,
        n_trials=1,
        periods=(3.0, 8.0),
        selectors=("regret", "uniform"),
        n_steps=25,
        map_size=16,
        n_topics=4,
        n_regions=6,
        observations=("oracle", "seen", "learned"),
        camera="underwater",
    )
    shared = E.run_unit((config, "voronoi", 0, 0))
    monkeypatch.setattr(
        E, "unit_camera", lambda config, topic_map, seed, experiment="voronoi": lambda: None
    )  # each mission its own
    alone = E.run_unit((config, "voronoi", 0, 0))
    strip = lambda rs: [{k: v for k, v in r.items() if k != "seconds"} for r in rs]  # noqa: E731
    assert strip(shared) == strip(alone)
