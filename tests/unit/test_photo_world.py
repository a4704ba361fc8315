"""Photo worlds (sim/world/photo_world.py): crop geometry, mask shares, the interest rule, the world file
round trip and bad inputs refused before anything is written. Oracles are hand-computed on tiny mosaics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from corobot.shared.errors import ConfigError, MapError
from corobot.shared.world_file import cell_of, read_world
from corobot.sim.world.camera_config import CameraConfig
from corobot.sim.world.maps import TopicMap
from corobot.sim.world.photo_world import (
    PhotoCamera,
    PhotoMosaic,
    load_photo_world,
    mask_shares,
    parse_photo_spec,
    read_mask,
)
from corobot.sim.world.world_file import load_world, resolve_world, save_world


def _marker_camera(row: int, col: int, nx: int = 4, ny: int = 6, p: int = 4) -> PhotoCamera:
    """A black mosaic of nx x ny cells of p px with one white pixel at (row, col); tile_px = p, so at the
    config's altitude one tile pixel is one mosaic pixel and bilinear sampling lands on pixel centres."""
    rgb = np.zeros((nx * p, ny * p, 3), np.uint8)
    rgb[row, col] = 255
    photo = PhotoMosaic(rgb=rgb, cell_px=p, class_ids=np.arange(2))
    z = np.zeros((nx, ny, 2))
    z[..., 0] = 1.0
    return PhotoCamera(photo, TopicMap(z), tile_px=p, config=CameraConfig())


def _where(tile: np.ndarray) -> tuple[int, int]:
    grey = tile[..., 0].astype(float)
    assert grey.max() > 250, "the marker must be in the tile, at full brightness (it sits on a pixel centre)"
    return tuple(int(v) for v in np.unravel_index(grey.argmax(), grey.shape))


def test_a_known_pixel_lands_in_its_cell_north_up():
    # nx = 4: cell (ix=1, iy=2) is image rows (4-1-1)*4 = 8 .. 11, columns 8 .. 11; its north-east corner
    # pixel is (8, 11): at heading 0 (north up, east right) the tile's top-right pixel.
    cam = _marker_camera(8, 11)
    assert _where(cam.render(1, 2)) == (0, 3)
    # the neighbouring cells do not see it (footprint one cell), the cell south of it neither
    for ix, iy in [(0, 2), (2, 2), (1, 1), (1, 3)]:
        assert cam.render(ix, iy).max() < 5, (ix, iy)
    # and the NED position of the cell (2 m cells) is that cell
    assert cell_of(1 * 2.0 + 0.4, 2 * 2.0 - 0.6, 2.0) == (1, 2)


@pytest.mark.parametrize(
    "heading, expected",
    [
        (math.pi / 2, (0, 0)),  # heading east: east is up, north is to port (left): NE corner top-left
        (math.pi, (3, 0)),  # heading south: north is down, east is left: NE corner bottom-left
        (-math.pi / 2, (3, 3)),  # heading west: east is down, north right: NE corner bottom-right
    ],
)
def test_heading_turns_the_crop_direction_of_travel_up(heading, expected):
    cam = _marker_camera(8, 11)
    assert _where(cam.render(1, 2, heading_rad=heading)) == expected


def test_altitude_widens_the_footprint():
    # at twice the altitude the tile spans two cells: the marker one cell east of (1, 2)'s centre is in view
    cam = _marker_camera(9, 14)
    cam.photo.rgb[8:12, 12:16] = 255  # all of cell (1, 3), east of (1, 2)
    assert cam.render(1, 2).max() < 5
    wide = cam.render(1, 2, altitude_m=6.0)[..., 0]  # 8 px a side: the right column is past the cell's edge
    assert wide[1:3, 3].min() > 200 and wide[:, :2].max() < 5


def test_mask_shares_hand_computed():
    # a 4 x 6 px mask, 2 px cells: 2 x 3 cells; image row 0 is north, so the top block row is ix = 1
    mask = np.array([[7, 7, 3, 3, 3, 9], [7, 3, 3, 3, 9, 9], [3, 3, 7, 7, 9, 9], [3, 3, 7, 7, 9, 3]])
    z, ids = mask_shares(mask, 2, (2, 3))
    assert ids.tolist() == [3, 7, 9]  # topics in sorted order of class ids
    expected = np.zeros((2, 3, 3))
    expected[1, 0] = [1 / 4, 3 / 4, 0]  # top-left block: 7 7 / 7 3
    expected[1, 1] = [1, 0, 0]  # 3 3 / 3 3
    expected[1, 2] = [1 / 4, 0, 3 / 4]  # 3 9 / 9 9
    expected[0, 0] = [1, 0, 0]  # bottom-left: 3 3 / 3 3
    expected[0, 1] = [0, 1, 0]  # 7 7 / 7 7
    expected[0, 2] = [1 / 4, 0, 3 / 4]  # 9 9 / 9 3
    np.testing.assert_allclose(z, expected, atol=1e-12)


def _files(tmp_path, mask: np.ndarray, p: int = 2):
    h, w = mask.shape
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[..., 0] = (mask * 40).astype(np.uint8)
    Image.fromarray(rgb).save(tmp_path / "mosaic.png")
    Image.fromarray(mask.astype(np.uint8)).save(tmp_path / "mask.png")
    np.save(tmp_path / "mask.npy", mask)
    return tmp_path / "mosaic.png"


MASK = np.array([[0, 0, 1, 1, 2, 2], [0, 0, 1, 1, 2, 1], [1, 1, 0, 0, 2, 2], [1, 0, 0, 0, 2, 2]])


def test_interest_rule_and_png_npy_masks_agree(tmp_path):
    mosaic = _files(tmp_path, MASK)
    worlds = [
        load_photo_world(f"photo:{mosaic},mask={tmp_path / name},interesting=1+2,min_share=0.5,cell_px=2")
        for name in ("mask.png", "mask.npy")
    ]
    a, b = worlds
    np.testing.assert_array_equal(a.world.topic_map.z, b.world.topic_map.z)
    assert a.photo.shape == (2, 3) and a.photo.class_ids.tolist() == [0, 1, 2]
    np.testing.assert_array_equal(a.world.profile, [0, 1, 1])
    # shares of classes {1, 2}: top row (ix=1): 0, 1, 1; bottom row (ix=0): 3/4, 1/4, 1
    np.testing.assert_array_equal(a.world.interest, [[True, False, True], [False, True, True]])
    # the mask at half resolution covers the same extent: resampled to the mosaic's pixels
    np.save(tmp_path / "half.npy", MASK[::2, ::2])
    c = load_photo_world(f"photo:{mosaic},mask={tmp_path / 'half.npy'},cell_px=2")
    assert c.photo.shape == (2, 3)


def test_world_file_round_trip(tmp_path):
    mosaic = _files(tmp_path, MASK)
    wf = resolve_world(f"photo:{mosaic},mask={tmp_path / 'mask.png'},interesting=2,cell_px=2,view=1.5", cell_size_m=2.0)
    path = save_world(
        tmp_path / "w.npz",
        wf.world,
        cell_size_m=2.0,
        camera_seed=3,
        photo=wf.photo,
        photo_view_cells=wf.photo_view_cells,
        camera=CameraConfig.underwater(),
    )
    with np.load(path) as data:
        assert int(data["format_version"]) == 2
    back = load_world(path)
    np.testing.assert_array_equal(back.photo.rgb, wf.photo.rgb)
    np.testing.assert_array_equal(back.photo.class_ids, wf.photo.class_ids)
    np.testing.assert_array_equal(back.world.interest, wf.world.interest)
    np.testing.assert_allclose(back.topic_map.z, wf.topic_map.z, atol=0)
    assert back.photo.cell_px == 2 and back.photo_view_cells == 1.5 and back.camera_seed == 3
    # the vehicle and the station read the file without loading the mosaic
    arrays = read_world(path)
    assert arrays.photo_rgb is None and arrays.photo_cell_px == 2
    # the camera of the loaded world is the photo camera and renders the same tiles
    from corobot.sim.world.photo_world import world_camera

    t1 = world_camera(wf, tile_px=8, config=CameraConfig()).render(1, 2, heading_rad=0.3)
    t2 = world_camera(back, tile_px=8, config=CameraConfig()).render(1, 2, heading_rad=0.3)
    np.testing.assert_array_equal(t1, t2)
    # a procedural world stays version 1, so older readers still read it
    plain = save_world(tmp_path / "plain.npz", resolve_world("voronoi:1,size=8").world, cell_size_m=1.0)
    with np.load(plain) as data:
        assert int(data["format_version"]) == 1


def test_world_file_version_checks(tmp_path):
    mosaic = _files(tmp_path, MASK)
    wf = resolve_world(f"photo:{mosaic},mask={tmp_path / 'mask.png'},cell_px=2")
    path = save_world(tmp_path / "w.npz", wf.world, cell_size_m=1.0, photo=wf.photo)
    with np.load(path) as data:
        arrays = dict(data)
    for change, needle in [
        ({"format_version": np.int64(3)}, "format_version 3"),
        ({"format_version": np.int64(1)}, "photo world is version 2"),
    ]:
        np.savez(tmp_path / "bad.npz", **{**arrays, **change})
        with pytest.raises(MapError, match=needle):
            read_world(tmp_path / "bad.npz")
    np.savez(tmp_path / "bad.npz", **{k: v for k, v in arrays.items() if k != "photo_cell_px"})
    with pytest.raises(MapError, match="lacks key 'photo_cell_px'"):
        read_world(tmp_path / "bad.npz")
    np.savez(tmp_path / "bad.npz", **{**arrays, "photo_rgb": arrays["photo_rgb"][:-1]})
    with pytest.raises(MapError, match="photo_rgb"):
        load_world(tmp_path / "bad.npz")


def test_bad_specs_and_files(tmp_path):
    mosaic = _files(tmp_path, MASK)
    with pytest.raises(ConfigError, match="no mask="):
        parse_photo_spec(f"photo:{mosaic}")
    with pytest.raises(ConfigError, match="unknown option 'colour=3'"):
        parse_photo_spec(f"photo:{mosaic},mask=kmeans:3,colour=3")
    with pytest.raises(ConfigError, match="cell_px= or size="):
        parse_photo_spec(f"photo:{mosaic},mask=kmeans:3,cell_px=2,size=4")
    with pytest.raises(MapError, match="mosaic not found"):
        load_photo_world(f"photo:{tmp_path / 'nope.png'},mask=kmeans:3")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(MapError, match="cannot read the mosaic"):
        load_photo_world(f"photo:{tmp_path / 'junk.png'},mask=kmeans:3")
    np.save(tmp_path / "wide.npy", np.zeros((4, 12), int))
    with pytest.raises(MapError, match="does not cover the mosaic's extent"):
        load_photo_world(f"photo:{mosaic},mask={tmp_path / 'wide.npy'},cell_px=2")
    with pytest.raises(ConfigError, match="interesting= class 5 is not in the mask"):
        load_photo_world(f"photo:{mosaic},mask={tmp_path / 'mask.npy'},interesting=5,cell_px=2")
    noisy = np.random.default_rng(0).integers(0, 256, (40, 60, 3), dtype=np.uint8)  # a photograph as its own mask
    Image.fromarray(noisy).save(tmp_path / "photo.png")
    with pytest.raises(MapError, match="classes over the grid"):
        load_photo_world(f"photo:{tmp_path / 'photo.png'},mask={tmp_path / 'photo.png'},cell_px=2")
    Image.fromarray(np.zeros((4, 6, 3), np.uint8)).save(tmp_path / "mask.jpg")
    with pytest.raises(MapError, match="JPEG masks"):
        read_mask(tmp_path / "mask.jpg")


def _cli(argv, capsys):
    from corobot.cli import main

    status = main(argv)
    return status, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize(
    "map_file", ["photo:{d}/nope.png,mask=kmeans:3", "photo:{d}/mosaic.png,mask={d}/wide.npy", "{d}/labels.jpg"]
)
def test_experiment_refuses_a_bad_map_file_before_writing(tmp_path, capsys, map_file):
    _files(tmp_path, MASK)
    np.save(tmp_path / "wide.npy", np.zeros((4, 12), int))
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(tmp_path / "labels.jpg")
    out = tmp_path / "study"
    status, err = _cli(
        [
            "experiment",
            "--experiments",
            "file",
            "--map-file",
            map_file.format(d=tmp_path),
            "--maps",
            "1",
            "--trials",
            "1",
            "--periods",
            "5",
            "--selectors",
            "uniform",
            "--steps",
            "5",
            "--no-plots",
            "--no-progress",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert status == 2
    assert len(err) == 1 and err[0].startswith("corobot experiment: error:"), err
    assert not out.exists()  # no study.json, no empty results.jsonl, no folder


def test_study_unit_on_a_photo_world_sees_the_photo(tmp_path):
    import dataclasses

    from corobot.sim.study.experiment import QUICK, build_world, run_unit, unit_camera

    mosaic = _files(tmp_path, np.kron(MASK, np.ones((4, 4), int)))  # 16 x 24 px, 2 px cells: 8 x 12 cells
    config = dataclasses.replace(
        QUICK,
        experiments=("file",),
        map_file=f"photo:{mosaic},mask=kmeans:3,cell_px=2",
        n_maps=1,
        n_trials=1,
        periods=(5.0,),
        selectors=("uniform",),
        n_steps=12,
        observations=("oracle", "learned"),
        interest="khot:1",
    )
    config.validate()
    topic_map, world = build_world(config, "file", 0)
    assert topic_map.shape == (8, 12) and world.interest.shape == (8, 12)
    camera = unit_camera(config, topic_map, 0, "file")()
    assert isinstance(camera.camera, PhotoCamera)
    records = run_unit((config, "file", 0, 0))
    assert {r["observation"] for r in records if r["kind"] == "rollout"} == {"oracle", "learned"}


def test_operator_examples_of_a_photo_world_are_crops_of_its_purest_cells(tmp_path):
    from corobot.sim.world.examples import write_examples

    mosaic = _files(tmp_path, MASK)
    wf = resolve_world(f"photo:{mosaic},mask={tmp_path / 'mask.npy'},cell_px=2")
    with np.load(write_examples(tmp_path / "ex.npz", wf, tile_px=8, n_per_topic=2)) as data:
        images, topics = data["images"], data["topics"]
    assert images.shape[1:] == (8, 8, 3) and images.dtype == np.uint8
    # every topic has a cell at least half its own, so every topic gets examples
    assert sorted(set(topics.tolist())) == [0, 1, 2]
