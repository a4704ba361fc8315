"""Unit tests for sim.world.image_maps: real-photo map and user map files."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from corobot.shared.errors import MapError
from corobot.sim.world.image_maps import (
    _real_image_topic_map,
    gaussian_blur_cells,
    labels_to_topic_map,
    load_topic_map,
    real_image_topic_map,
)
from corobot.sim.world.maps import TopicMap

# --- real-image map ---------------------------------------------------------------


@pytest.fixture(scope="module")
def china_small():
    return real_image_topic_map(n_topics=6, size=(40, 50), seed=0)


def test_real_image_map_shape_name_and_normalised(china_small):
    m = china_small
    assert isinstance(m, TopicMap) and m.name == "china-photo"
    assert m.z.shape == (40, 50, 6)
    np.testing.assert_allclose(m.z.sum(axis=2), 1.0, atol=1e-9)


def test_real_image_map_deterministic(china_small):
    _real_image_topic_map.cache_clear()  # recompute, not just hit the in-memory cache
    again = real_image_topic_map(n_topics=6, size=(40, 50), seed=0)
    assert again is not china_small
    assert np.array_equal(again.z, china_small.z)
    assert real_image_topic_map(n_topics=6, size=(40, 50), seed=0) is again


def test_real_image_map_uses_all_topics_and_is_mostly_concentrated(china_small):
    dominant = china_small.z.argmax(axis=2)
    counts = np.bincount(dominant.ravel(), minlength=6)
    assert (counts > 0).all(), counts
    # Smoothing mixes boundaries but interiors stay nearly pure.
    conc = china_small.z.max(axis=2)
    assert np.median(conc) > 0.8 and conc.min() < 0.9


def test_real_image_map_is_spatially_coherent(china_small):
    dominant = china_small.z.argmax(axis=2)
    same_as_neighbour = (dominant[1:] == dominant[:-1]).mean()
    assert same_as_neighbour > 0.7  # a photo's regions, not salt and pepper


def test_real_image_map_rejects_bad_arguments():
    with pytest.raises(MapError, match="n_topics"):
        real_image_topic_map(n_topics=1, size=(10, 10))
    with pytest.raises(MapError, match="size"):
        real_image_topic_map(size=(1, 10))


# --- blur and labels ------------------------------------------------------------------


def test_blur_preserves_constant_and_mass():
    field = np.ones((7, 9, 2))
    np.testing.assert_allclose(gaussian_blur_cells(field, 2.0), 1.0)
    spike = np.zeros((21, 21))
    spike[10, 10] = 1.0
    out = gaussian_blur_cells(spike, 1.5)
    assert out.sum() == pytest.approx(1.0) and out[10, 10] < 0.2
    assert np.array_equal(gaussian_blur_cells(spike, 0.0), spike)


def test_labels_sorted_order_and_one_hot():
    labels = np.array([[9, 3], [7, 3], [9, 9]])
    m = labels_to_topic_map(labels)
    assert m.n_topics == 3
    assert np.array_equal(m.z.argmax(axis=2), [[2, 0], [1, 0], [2, 2]])
    assert set(np.unique(m.z)) == {0.0, 1.0}


def test_labels_resize_nearest_and_smoothing():
    labels = np.repeat(np.array([[0, 1]]), 4, axis=0)  # (4, 2): west half 0, east half 1
    m = labels_to_topic_map(labels, size=(8, 8))
    assert m.shape == (8, 8)
    assert (m.z[:, :4, 0] == 1).all() and (m.z[:, 4:, 1] == 1).all()
    s = labels_to_topic_map(labels, size=(8, 8), smoothing_cells=1.0)
    np.testing.assert_allclose(s.z.sum(axis=2), 1.0)
    assert 0.3 < s.z[0, 3, 0] < 0.9 and s.z[0, 0, 0] > 0.95


def test_labels_errors():
    with pytest.raises(MapError, match="only one class"):
        labels_to_topic_map(np.zeros((3, 3), int))
    with pytest.raises(MapError, match="non-integer"):
        labels_to_topic_map(np.array([[0.5, 1.0], [0.0, 1.0]]))


# --- user files -------------------------------------------------------------------------


def dirichlet_z(shape=(5, 6), d=3, seed=0):
    return np.random.default_rng(seed).dirichlet(np.ones(d), size=shape)


def test_npy_distributions_round_trip(tmp_path):
    z = dirichlet_z()
    np.save(tmp_path / "seabed.npy", z)
    m = load_topic_map(tmp_path / "seabed.npy")
    assert m.name == "seabed"
    np.testing.assert_array_equal(m.z, z)


def test_npy_labels(tmp_path):
    np.save(tmp_path / "l.npy", np.array([[1, 2, 2], [5, 1, 1]], dtype=np.int16))
    m = load_topic_map(tmp_path / "l.npy", name="custom")
    assert m.name == "custom" and m.n_topics == 3


def test_npz_keys(tmp_path):
    z = dirichlet_z()
    np.savez(tmp_path / "a.npz", z=z)
    np.testing.assert_array_equal(load_topic_map(tmp_path / "a.npz").z, z)
    np.savez_compressed(tmp_path / "b.npz", labels=np.array([[0, 1], [1, 2]]))
    assert load_topic_map(tmp_path / "b.npz").n_topics == 3
    np.savez(tmp_path / "c.npz", topics=z, extra=np.zeros(3))
    with pytest.raises(MapError, match=r"c\.npz.*'z'.*'labels'.*\['extra', 'topics'\]"):
        load_topic_map(tmp_path / "c.npz")


def test_npz_z_must_be_3d(tmp_path):
    np.savez(tmp_path / "d.npz", z=np.zeros((3, 3)))
    with pytest.raises(MapError, match="key 'z'.*shape"):
        load_topic_map(tmp_path / "d.npz")


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda z: z.__setitem__((1, 2, 0), np.nan), r"non-finite.*cell \(1, 2\)"),
        (lambda z: z.__setitem__((0, 1), [1.2, -0.1, -0.1]), r"negative.*cell \(0, 1\)"),
        (lambda z: z.__setitem__((4, 5, 2), z[4, 5, 2] + 0.5), r"do not sum to 1.*cell \(4, 5\)"),
    ],
)
def test_npy_bad_values_name_file_and_cell(tmp_path, mutate, needle):
    z = dirichlet_z()
    mutate(z)
    np.save(tmp_path / "bad.npy", z)
    with pytest.raises(MapError, match="bad.npy") as info:
        load_topic_map(tmp_path / "bad.npy")
    assert __import__("re").search(needle, str(info.value)), str(info.value)


def test_npy_wrong_ndim(tmp_path):
    np.save(tmp_path / "v.npy", np.zeros(5))
    with pytest.raises(MapError, match=r"v\.npy.*got shape \(5,\)"):
        load_topic_map(tmp_path / "v.npy")


def test_label_png_round_trip_north_up(tmp_path):
    # Image drawn north-up: top row red (north), bottom rows blue; one green pixel at top-right.
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[:] = (0, 0, 255)
    rgb[0] = (255, 0, 0)
    rgb[0, 5] = (0, 255, 0)
    Image.fromarray(rgb).save(tmp_path / "mosaic.png")
    m = load_topic_map(tmp_path / "mosaic.png")
    assert m.shape == (4, 6) and m.n_topics == 3
    # Topics sorted by packed colour: blue (0x0000ff) < green (0x00ff00) < red (0xff0000).
    dominant = m.z.argmax(axis=2)
    assert (dominant[3, :5] == 2).all()  # ix = 3 is the northmost row
    assert dominant[3, 5] == 1  # north-east corner is green
    assert (dominant[:3] == 0).all()


@pytest.mark.parametrize("ext", [".bmp", ".tif", ".gif"])
def test_other_lossless_formats(tmp_path, ext):
    rgb = np.zeros((5, 5, 3), np.uint8)
    rgb[:, 2:] = (200, 100, 0)
    Image.fromarray(rgb).save(tmp_path / f"m{ext}")
    m = load_topic_map(tmp_path / f"m{ext}", size=(10, 10), smoothing_cells=1.0)
    assert m.shape == (10, 10) and m.n_topics == 2


def test_greyscale_label_image(tmp_path):
    Image.fromarray(np.array([[0, 10], [10, 20]], np.uint8), mode="L").save(tmp_path / "g.png")
    assert load_topic_map(tmp_path / "g.png").n_topics == 3


def test_too_many_colours_is_a_photo(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (20, 20, 3)).astype(np.uint8)
    Image.fromarray(rgb).save(tmp_path / "photo.png")
    with pytest.raises(MapError, match="photo.png.*distinct colours.*looks like a photograph, not a label image"):
        load_topic_map(tmp_path / "photo.png")


@pytest.mark.parametrize("name", ["labels.jpg", "labels.JPEG"])
def test_jpeg_rejected_with_reason(tmp_path, name):
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / name, format="JPEG")
    with pytest.raises(MapError, match=r"JPEG.*artefacts.*PNG"):
        load_topic_map(tmp_path / name)


def test_jpeg_data_with_png_name_rejected(tmp_path):
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "sneaky.png", format="JPEG")
    with pytest.raises(MapError, match="sneaky.png.*JPEG data"):
        load_topic_map(tmp_path / "sneaky.png")


def test_unknown_extension_missing_and_unreadable(tmp_path):
    with pytest.raises(MapError, match=r"map\.csv.*unknown map file extension '\.csv'.*\.npz"):
        load_topic_map(tmp_path / "map.csv")
    with pytest.raises(MapError, match=r"nothere\.npy.*not found"):
        load_topic_map(tmp_path / "nothere.npy")
    (tmp_path / "junk.npy").write_bytes(b"definitely not numpy")
    with pytest.raises(MapError, match=r"junk\.npy.*cannot read"):
        load_topic_map(tmp_path / "junk.npy")
    (tmp_path / "junk.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(MapError, match=r"junk\.png.*cannot read"):
        load_topic_map(tmp_path / "junk.png")
    (tmp_path / "dir.npz").mkdir()
    with pytest.raises(MapError, match=r"dir\.npz.*not a regular file"):
        load_topic_map(tmp_path / "dir.npz")


def test_pickled_object_array_refused(tmp_path):
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(MapError, match=r"obj\.npy.*cannot read"):
        load_topic_map(tmp_path / "obj.npy")


def test_blur_equals_scipys_gaussian_filter_to_the_last_bits():
    # scipy.ndimage is the independent oracle; the loop is kept for bit-for-bit default worlds (see its docstring)
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(7)
    field = rng.random((23, 17, 3))
    for sigma in (0.4, 1.0, 1.5, 2.2):
        radius = max(1, int(np.ceil(3 * sigma)))
        expected = gaussian_filter(field, sigma=sigma, mode="reflect", radius=radius, axes=(0, 1))
        np.testing.assert_allclose(gaussian_blur_cells(field, sigma), expected, rtol=0, atol=1e-15)
