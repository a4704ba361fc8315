"""World files: spec parsing, save/load round trip, error messages, the cell <-> NED convention."""

import numpy as np
import pytest

from corobot.shared.errors import ConfigError, MapError
from corobot.sim.world.maps import make_world, voronoi_topic_map
from corobot.sim.world.world_file import (
    FORMAT_VERSION,
    REQUIRED_KEYS,
    WorldFile,
    cell_of,
    centre_cell,
    in_map,
    load_world,
    ned_of,
    parse_world_spec,
    resolve_world,
    save_world,
)

# -- specs ---------------------------------------------------------------------------------


def test_voronoi_spec_matches_direct_construction():
    w = parse_world_spec("voronoi:3,size=20,topics=5")
    ref = make_world(voronoi_topic_map(3, size=(20, 20), n_topics=5), seed=3)
    assert w.shape == (20, 20) and w.topic_map.n_topics == 5
    np.testing.assert_array_equal(w.topic_map.z, ref.topic_map.z)
    np.testing.assert_array_equal(w.interest, ref.interest)
    np.testing.assert_array_equal(w.profile, ref.profile)
    assert w.topic_map.name == "voronoi:3,size=20,topics=5"


def test_voronoi_defaults_and_option_order():
    w = parse_world_spec("  voronoi:1 ")
    assert w.shape == (100, 100) and w.topic_map.n_topics == 8
    a = parse_world_spec("voronoi:2,topics=4,size=12x9,regions=3")
    b = make_world(voronoi_topic_map(2, size=(12, 9), n_topics=4, n_regions=3), seed=2)
    assert a.shape == (12, 9)
    np.testing.assert_array_equal(a.topic_map.z, b.topic_map.z)


def test_image_spec():
    from corobot.sim.world.image_maps import real_image_topic_map

    w = parse_world_spec("image:4,size=10,topics=3")
    ref = make_world(real_image_topic_map(n_topics=3, size=(10, 10), seed=0), seed=4)
    np.testing.assert_array_equal(w.topic_map.z, ref.topic_map.z)
    np.testing.assert_array_equal(w.interest, ref.interest)


def test_file_spec_with_and_without_seed(tmp_path):
    labels = np.array([[0, 0, 1], [1, 2, 2], [0, 1, 2], [2, 2, 0]])
    path = tmp_path / "labels.npy"
    np.save(path, labels)
    w0 = parse_world_spec(f"file:{path}")
    w7 = parse_world_spec(f"file:{path}:7")
    assert w0.shape == (4, 3) and w0.topic_map.n_topics == 3
    np.testing.assert_array_equal(w7.interest, make_world(w7.topic_map, seed=7).interest)
    np.testing.assert_array_equal(w0.interest, make_world(w0.topic_map, seed=0).interest)
    assert parse_world_spec(f"file:{path}:7,size=8").shape == (8, 8)


def test_file_spec_path_with_comma(tmp_path):
    path = tmp_path / "a,b.npy"
    np.save(path, np.array([[0, 1], [1, 0]]))
    assert parse_world_spec(f"file:{path}").shape == (2, 2)


@pytest.mark.parametrize(
    "spec, needle",
    [
        ("", "empty world spec"),
        ("voronoi", "no KIND: prefix"),
        ("perlin:3", "unknown world kind 'perlin'"),
        ("voronoi:", "no SEED"),
        ("voronoi:abc", "SEED must be a whole number, got 'abc'"),
        ("voronoi:-2", "SEED must be >= 0"),
        ("voronoi:1,size=1", "size must be >= 2"),
        ("voronoi:1,size=4x", "size (east cells) must be a whole number"),
        ("voronoi:1,size=2x3x4", "size must be N or NXxNY"),
        ("voronoi:1,topics=1", "topics must be >= 2"),
        ("voronoi:1,colour=red", "unknown option 'colour=red'"),
        ("voronoi:1,size=5,size=6", "size= given twice"),
        ("image:1,regions=4", "option regions= does not apply to image: worlds"),
        ("file:", "no PATH"),
        ("file:x.npy,topics=3", "option topics= does not apply to file: worlds"),
    ],
)
def test_bad_specs_name_the_problem_and_the_forms(spec, needle):
    with pytest.raises(ConfigError) as info:
        parse_world_spec(spec)
    msg = str(info.value)
    assert info.value.field == "world"
    assert needle in msg
    assert "voronoi:SEED" in msg and "image:SEED" in msg and "file:PATH" in msg


def test_missing_map_file_is_a_map_error(tmp_path):
    with pytest.raises(MapError, match="map file not found"):
        parse_world_spec(f"file:{tmp_path / 'nope.png'}:3")


# -- save / load -----------------------------------------------------------------------------


def small_world(seed=5):
    return make_world(voronoi_topic_map(seed, size=(9, 7), n_topics=4), seed=seed)


def test_round_trip(tmp_path):
    w = small_world()
    path = save_world(tmp_path / "sub" / "world.npz", w, cell_size_m=2.5, camera_seed=11, name="my world")
    assert path == tmp_path / "sub" / "world.npz" and path.is_file()
    assert [p.name for p in path.parent.iterdir()] == ["world.npz"]  # no temporary left behind
    wf = load_world(path)
    assert isinstance(wf, WorldFile)
    assert (wf.cell_size_m, wf.camera_seed, wf.name, wf.shape) == (2.5, 11, "my world", (9, 7))
    np.testing.assert_array_equal(wf.world.topic_map.z, w.topic_map.z)
    np.testing.assert_array_equal(wf.world.interest, w.interest)
    np.testing.assert_array_equal(wf.world.profile, w.profile)
    with np.load(path, allow_pickle=False) as data:
        assert set(REQUIRED_KEYS) <= set(data.files)
        assert data["topic_z"].dtype == np.float64 and data["topic_z"].shape == (9, 7, 4)
        assert data["interest"].dtype == np.bool_ and data["interest"].shape == (9, 7)
        assert data["profile"].shape == (4,)
        assert data["cell_size_m"].shape == () and int(data["format_version"]) == FORMAT_VERSION


def test_save_without_npz_suffix_keeps_the_name_and_overwrites(tmp_path):
    path = tmp_path / "world.bin"
    save_world(path, small_world(1), cell_size_m=1.0)
    save_world(path, small_world(2), cell_size_m=1.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["world.bin"]
    np.testing.assert_array_equal(load_world(path).world.interest, small_world(2).interest)
    assert load_world(path).name == small_world(2).topic_map.name


def _write(path, **arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _good_arrays():
    w = small_world()
    return dict(
        topic_z=w.topic_map.z,
        interest=w.interest,
        profile=w.profile,
        cell_size_m=np.float64(1.0),
        camera_seed=np.int64(0),
        name=np.str_("w"),
    )


@pytest.mark.parametrize("key", REQUIRED_KEYS)
def test_missing_key_is_named(tmp_path, key):
    arrays = _good_arrays()
    del arrays[key]
    _write(tmp_path / "w.npz", **arrays)
    with pytest.raises(MapError, match=f"missing key '{key}'") as info:
        load_world(tmp_path / "w.npz")
    assert str(tmp_path / "w.npz") in str(info.value)


def test_bad_values_are_named(tmp_path):
    cases = {
        "cell_size_m": (np.float64(-1.0), "'cell_size_m' must be a finite number > 0"),
        "camera_seed": (np.float64(1.5), "'camera_seed' must be an integer"),
        "name": (np.int64(3), "'name' must be a string"),
        "interest": (np.zeros((9, 7), dtype=np.int8), "'interest' must be a bool"),
        "profile": (np.full(4, 2.0), "probabilities in [0, 1]"),
        "topic_z": (np.ones((9, 7, 4)), "do not sum to 1"),
    }
    for key, (value, needle) in cases.items():
        arrays = _good_arrays()
        arrays[key] = value
        _write(tmp_path / "w.npz", **arrays)
        with pytest.raises(MapError) as info:
            load_world(tmp_path / "w.npz")
        assert needle in str(info.value), key
    arrays = _good_arrays()
    arrays["interest"] = np.zeros((3, 3), dtype=bool)
    _write(tmp_path / "w.npz", **arrays)
    with pytest.raises(MapError, match="interest map: expected shape"):
        load_world(tmp_path / "w.npz")
    arrays = _good_arrays()
    arrays["format_version"] = np.int64(99)
    _write(tmp_path / "w.npz", **arrays)
    with pytest.raises(MapError, match="format_version 99"):
        load_world(tmp_path / "w.npz")


def test_not_a_world_file(tmp_path):
    with pytest.raises(MapError, match="world file not found"):
        load_world(tmp_path / "nope.npz")
    (tmp_path / "junk.npz").write_bytes(b"this is not a zip file")
    with pytest.raises(MapError, match="not a readable .npz world file"):
        load_world(tmp_path / "junk.npz")
    np.save(tmp_path / "arr.npy", np.zeros(3))
    with pytest.raises(MapError, match="single .npy array"):
        load_world(tmp_path / "arr.npy")
    with pytest.raises(MapError, match="not a regular file"):
        load_world(tmp_path)


def test_resolve_world(tmp_path):
    wf = resolve_world("voronoi:2,size=6")
    assert (wf.cell_size_m, wf.camera_seed, wf.name) == (1.0, 0, "voronoi:2,size=6")
    wf = resolve_world("voronoi:2,size=6", cell_size_m=3.0, camera_seed=4)
    path = save_world(tmp_path / "w.npz", wf.world, cell_size_m=wf.cell_size_m, camera_seed=wf.camera_seed)
    back = resolve_world(str(path))
    assert (back.cell_size_m, back.camera_seed) == (3.0, 4)
    assert resolve_world(str(path), cell_size_m=3.0, camera_seed=4).shape == (6, 6)
    with pytest.raises(ConfigError, match="says 3 m"):
        resolve_world(str(path), cell_size_m=1.0)
    with pytest.raises(ConfigError, match="says 4"):
        resolve_world(str(path), camera_seed=0)


# -- geometry --------------------------------------------------------------------------------


def test_cell_ned_helpers():
    assert ned_of(3, 4, 2.0) == (6.0, 8.0)
    assert cell_of(6.0, 8.0, 2.0) == (3, 4)
    assert cell_of(6.9, 7.1, 2.0) == (3, 4)  # within half a cell of the centre
    assert cell_of(-0.4, 0.4, 1.0) == (0, 0)
    assert cell_of(-0.6, 0.6, 1.0) == (-1, 1)
    for ix in range(-3, 10):
        for iy in (0, 5, 17):
            for c in (0.5, 1.0, 3.7):
                assert cell_of(*ned_of(ix, iy, c), c) == (ix, iy)
    assert all(isinstance(v, int) for v in cell_of(1.2, 3.4, 1.0))
    assert in_map(0, 0, (5, 6)) and in_map(4, 5, (5, 6))
    assert not in_map(5, 0, (5, 6)) and not in_map(0, 6, (5, 6)) and not in_map(-1, 0, (5, 6))
    assert centre_cell((9, 7)) == (4, 3) and centre_cell((10, 10)) == (5, 5)
    with pytest.raises(ConfigError, match="cell_size_m"):
        cell_of(0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        cell_of(float("nan"), 0.0, 1.0)
    wf = WorldFile(world=small_world(), cell_size_m=2.0)
    assert wf.centre_ned() == (8.0, 6.0) and wf.cell_of(8.0, 6.0) == (4, 3) and wf.in_map(8, 6)


# -- the camera config in the file ---------------------------------------------------------


def test_camera_config_round_trips_and_old_files_load_procedural(tmp_path):
    from corobot.sim.world.camera_config import PRESETS, CameraConfig

    world = make_world(voronoi_topic_map(1, size=(6, 6), n_topics=3), seed=1)
    old = load_world(save_world(tmp_path / "old.npz", world, cell_size_m=1.0))
    assert old.camera == CameraConfig()
    uw = CameraConfig.underwater(water="5C", altitude_m=4.5)
    wf = load_world(save_world(tmp_path / "uw.npz", world, cell_size_m=1.0, camera=uw))
    assert wf.camera == uw
    assert resolve_world(str(tmp_path / "uw.npz")).camera == uw
    assert resolve_world(str(tmp_path / "uw.npz"), camera=PRESETS["photo"]).camera == PRESETS["photo"]
    assert resolve_world("voronoi:1,size=4").camera == CameraConfig()
    assert resolve_world("voronoi:1,size=4", camera=uw).camera == uw


def test_bad_camera_json_is_a_map_error(tmp_path):
    world = make_world(voronoi_topic_map(1, size=(4, 4), n_topics=2), seed=1)
    path = save_world(tmp_path / "w.npz", world, cell_size_m=1.0)
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["camera_json"] = np.str_('{"water": "IV", "zoom": 2}')
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(MapError, match="camera_json.*zoom"):
        load_world(tmp_path / "bad.npz")
