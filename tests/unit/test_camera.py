"""Unit tests for sim.world.camera: determinism, mixing proportions, distinct topics."""

from __future__ import annotations

import numpy as np
import pytest

from corobot.sim.world.camera import Camera
from corobot.sim.world.maps import TopicMap, voronoi_topic_map


@pytest.fixture(scope="module")
def vmap():
    return voronoi_topic_map(0, size=(30, 30), n_topics=6, n_regions=8)


def pure_map(d=5, nx=4, ny=3):
    """Cell (k, 0) is pure topic k (k < d); other cells uniform."""
    z = np.full((nx if nx >= d else d, ny, d), 1.0 / d)
    for k in range(d):
        z[k, 0] = np.eye(d)[k]
    return TopicMap(z)


def test_tile_shape_and_dtype(vmap):
    tile = Camera(vmap, tile_px=24).render(3, 4)
    assert tile.shape == (24, 24, 3) and tile.dtype == np.uint8


def test_render_deterministic_regardless_of_order(vmap):
    a, b = Camera(vmap, seed=4), Camera(vmap, seed=4)
    first = a.render(10, 20)
    for ix in range(5):  # disturb any shared state
        a.render(ix, ix)
    assert np.array_equal(a.render(10, 20), first)
    assert np.array_equal(b.render(10, 20), first)


def test_seed_changes_pixels(vmap):
    assert not np.array_equal(Camera(vmap, seed=1).render(5, 5), Camera(vmap, seed=2).render(5, 5))


def test_pure_topics_look_different():
    m = pure_map(d=8)
    cam = Camera(m, seed=0)
    tiles = [cam.render(k, 0).astype(float) for k in range(8)]
    for i in range(8):
        assert np.array_equal(tiles[i], cam.textures[i])
        for j in range(i + 1, 8):
            # Visibly different: mean absolute pixel difference well above JPEG noise.
            assert np.abs(tiles[i] - tiles[j]).mean() > 20, (i, j)
    colours = cam.topic_colours
    dists = np.linalg.norm(colours[:, None] - colours[None], axis=2)
    assert dists[np.triu_indices(8, 1)].min() > 25


def test_mixture_pixel_shares_match_z():
    z = np.zeros((2, 2, 3))
    z[...] = [0.7, 0.3, 0.0]
    z[1, 1] = [0.2, 0.5, 0.3]
    cam = Camera(TopicMap(z), seed=3, tile_px=32)
    for ix, iy in [(0, 0), (1, 1)]:
        tile = cam.render(ix, iy)
        shares = [np.all(tile == cam.textures[k], axis=2).mean() for k in range(3)]
        # Each pixel comes from exactly one texture; shares within a pixel or two
        # (textures may coincide on a few pixels, so allow a small excess).
        np.testing.assert_allclose(shares, z[ix, iy], atol=0.03)


def test_mixing_field_is_uniform_and_blobby(vmap):
    u = Camera(vmap).mixing_field(2, 3)
    assert u.min() > 0 and u.max() < 1
    np.testing.assert_allclose(np.sort(u.ravel()), (np.arange(u.size) + 0.5) / u.size)
    # Smooth, not white noise: neighbouring pixels are strongly correlated.
    assert np.corrcoef(u[:, :-1].ravel(), u[:, 1:].ravel())[0, 1] > 0.7


@pytest.mark.parametrize("heading", [0.0, 0.7])
def test_pixel_topics_show_the_mixture_in_its_exact_shares(vmap, heading):
    cam = Camera(vmap)
    for ix, iy in [(2, 3), (10, 17), (29, 0)]:
        pixels = cam.pixel_topics(ix, iy, heading)
        shares = np.bincount(pixels.ravel(), minlength=vmap.z.shape[-1]) / pixels.size
        np.testing.assert_allclose(shares, vmap.z[ix, iy], atol=1.0 / pixels.size)  # one pixel's rounding


@pytest.mark.parametrize("cell", [(-1, 0), (30, 0), (0, 30)])
def test_pixel_topics_refuse_a_cell_outside_the_map(vmap, cell):
    with pytest.raises(ValueError, match="outside the 30x30 map"):
        Camera(vmap).pixel_topics(*cell)


@pytest.mark.parametrize("cell", [(-1, 0), (0, -1), (30, 0), (0, 30)])
def test_out_of_map_raises(vmap, cell):
    with pytest.raises(ValueError, match="outside the 30x30 map"):
        Camera(vmap).render(*cell)


def test_non_integer_cell_raises(vmap):
    with pytest.raises(ValueError, match="integers"):
        Camera(vmap).render(1.5, 2)
    assert Camera(vmap).render(np.int64(1), np.int32(2)).shape == (32, 32, 3)


def test_bad_tile_px(vmap):
    with pytest.raises(ValueError, match="tile_px"):
        Camera(vmap, tile_px=2)


def test_mosaic(vmap):
    cam = Camera(vmap)
    full = cam.mosaic()
    assert full.shape == (30, 30, 3) and full.dtype == np.uint8
    assert cam.mosaic(stride=4).shape == (8, 8, 3)
    np.testing.assert_array_equal(cam.mosaic(stride=4), full[::4, ::4])
    with pytest.raises(ValueError, match="stride"):
        cam.mosaic(0)
