"""Unit tests for the photographic, underwater camera: physics with independent expectations, config errors."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from corobot.shared.errors import ConfigError
from corobot.sim.world.camera import PRESETS, Camera, CameraConfig
from corobot.sim.world.maps import TopicMap
from corobot.sim.world.underwater import GAMMA, JERLOV_KD, Optics, attenuation_rgb

D = 6
CLEAR = CameraConfig(textures="photo")  # image formation is the identity
LIT = CameraConfig(textures="photo", lights="vehicle", light_power=16.0)  # lamps, clear water, nothing else


def pure_map(d=D):
    """Cell (k, 0) is pure topic k; (k, 1) mixes topics k and k+1 60/40."""
    z = np.zeros((d, 2, d))
    for k in range(d):
        z[k, 0, k] = 1.0
        z[k, 1, k], z[k, 1, (k + 1) % d] = 0.6, 0.4
    return TopicMap(z)


@pytest.fixture(scope="module")
def tmap():
    return pure_map()


def linear(tile):
    return (tile.astype(float) / 255) ** GAMMA


def test_mean_intensity_falls_with_altitude(tmap):
    cam = Camera(tmap, seed=1, config=CameraConfig.underwater(noise=False, jpeg_quality=None))
    means = [np.mean([cam.render(k, 0, altitude_m=a).mean() for k in range(D)]) for a in (1.5, 2, 3, 4, 6)]
    assert all(np.diff(means) < 0), means


@pytest.mark.parametrize("water", ["I", "II", "1C"])
def test_red_is_lost_first(tmap, water):
    clear = Camera(tmap, seed=2, config=LIT)
    wet = Camera(tmap, seed=2, config=dataclasses.replace(LIT, water=water, backscatter=0.0))
    ratio = np.mean(
        [linear(wet.render(k, 0)).mean(axis=(0, 1)) / linear(clear.render(k, 0)).mean(axis=(0, 1)) for k in range(D)],
        axis=0,
    )  # (R, G, B) kept fraction
    r, g, b = ratio
    assert r < g and r < b, ratio
    # Independent expectation at nadir: the kept fraction is about exp(-2 k_c a) at a = 3 m.
    np.testing.assert_allclose(ratio, np.exp(-2 * attenuation_rgb(water) * 3.0), rtol=0.25)


def test_red_band_uses_jerlov_red_wavelengths():
    k = attenuation_rgb("1C")
    table = dict(zip((400, 425, 450, 475, 500, 525, 550, 575, 600, 625, 650, 675, 700), JERLOV_KD["1C"]))
    assert k[0] == pytest.approx(np.mean([table[w] for w in (600, 625, 650)]))
    assert attenuation_rgb("none").tolist() == [0, 0, 0]


def test_inverse_square_falloff():
    optics = Optics(LIT, 32)
    g2, _ = optics.light_maps(2.0)
    g4, _ = optics.light_maps(4.0)
    np.testing.assert_allclose(g2 / g4, 4.0)  # clear water: only 1/R^2 changes, R doubles
    centre = g2[15:17, 15:17, 1].mean()
    assert centre == pytest.approx(16.0 / 4.0, rel=0.01)  # P cos(theta) / a^2 at nadir


def test_backscatter_veil_grows_with_altitude_and_vanishes_without_water():
    cfg = dataclasses.replace(LIT, water="3C")
    optics = Optics(cfg, 16)
    veils = [optics.light_maps(a)[1].mean() for a in (1.0, 2.0, 4.0, 8.0)]
    assert all(np.diff(veils) > 0) and veils[0] > 0, veils
    assert Optics(LIT, 16).light_maps(4.0)[1].max() == 0
    assert Optics(dataclasses.replace(cfg, backscatter=0.0), 16).light_maps(4.0)[1].max() == 0


def test_no_effects_gives_the_unlit_mosaic_exactly(tmap):
    cam = Camera(tmap, seed=3, tile_px=24, config=CLEAR)
    for cell in [(0, 0), (2, 1), (5, 1)]:
        for pose in ({}, {"altitude_m": 5.0, "heading_rad": 0.7}):
            albedo = cam.albedo(*cell, **{k: v for k, v in pose.items()})
            np.testing.assert_array_equal(cam.render(*cell, speed_mps=2.0, **pose), np.rint(albedo).astype(np.uint8))
    # At the configured pose a pure cell is an exact crop of its topic's texture canvas: no resampling.
    tile = cam.render(0, 0).astype(float)
    canvas = cam._canvas(0)[0]
    hits = [
        (r, c)
        for r in range(canvas.shape[0] - 23)
        for c in range(canvas.shape[1] - 23)
        if np.array_equal(np.rint(canvas[r : r + 24, c : c + 24]), tile)
    ]
    assert len(hits) == 1


def test_default_config_is_the_legacy_camera(tmap):
    legacy, configured = Camera(tmap, seed=4), Camera(tmap, seed=4, config=CameraConfig())
    for ix in range(D):
        for iy in range(2):
            np.testing.assert_array_equal(configured.render(ix, iy), legacy.render(ix, iy))
    # The general (posed) sampling path, with nothing to turn or zoom, agrees too.
    general = Camera(tmap, seed=4, config=CameraConfig(altitude_m=3.0, exposure_s=0.0))
    np.testing.assert_array_equal(general.albedo(1, 1), legacy.render(1, 1))


def test_same_seed_same_tile_any_call_order(tmap):
    cfg = PRESETS["underwater"]
    a, b = Camera(tmap, seed=5, config=cfg), Camera(tmap, seed=5, config=cfg)
    first = a.render(2, 1, altitude_m=3.7, heading_rad=1.1, speed_mps=0.8)
    for k in range(D):
        a.render(k, 0, altitude_m=2.0 + k)
    np.testing.assert_array_equal(a.render(2, 1, altitude_m=3.7, heading_rad=1.1, speed_mps=0.8), first)
    np.testing.assert_array_equal(b.render(2, 1, altitude_m=3.7, heading_rad=1.1, speed_mps=0.8), first)
    assert not np.array_equal(
        Camera(tmap, seed=6, config=cfg).render(2, 1, altitude_m=3.7, heading_rad=1.1, speed_mps=0.8), first
    )


@pytest.mark.parametrize("cell", [(0, 0), (3, 1)])
@pytest.mark.parametrize("textures", ["photo", "procedural"])
def test_heading_pi_rotates_the_image_by_180_degrees(tmap, cell, textures):
    cam = Camera(tmap, seed=7, tile_px=32, config=CameraConfig(textures=textures))
    np.testing.assert_array_equal(cam.render(*cell, heading_rad=np.pi), np.rot90(cam.render(*cell), 2))
    assert not np.array_equal(cam.render(*cell, heading_rad=0.5), cam.render(*cell))


def test_heading_keeps_the_mixture_shares_exact(tmap):
    cam = Camera(tmap, seed=8, config=CLEAR)
    for heading in (0.0, 0.4, 2.0):
        u = cam.mixing_field(1, 1, heading_rad=heading)
        np.testing.assert_allclose(np.sort(u.ravel()), (np.arange(u.size) + 0.5) / u.size)


def test_higher_altitude_shows_finer_texture(tmap):
    cam = Camera(tmap, seed=9, tile_px=48, config=CLEAR)

    def detail(tile):  # mean absolute difference between neighbouring pixels
        g = tile.astype(float).mean(axis=2)
        return np.abs(np.diff(g, axis=0)).mean() + np.abs(np.diff(g, axis=1)).mean()

    low = np.mean([detail(cam.render(k, 0, altitude_m=2.0)) for k in range(D)])
    high = np.mean([detail(cam.render(k, 0, altitude_m=6.0)) for k in range(D)])
    assert high > 1.2 * low


def test_motion_blur_lowers_high_frequencies_along_travel(tmap):
    cfg = dataclasses.replace(CLEAR, exposure_s=0.1)
    cam = Camera(tmap, seed=10, tile_px=48, config=cfg)

    def energy(tile, axis):
        return (np.diff(tile.astype(float), axis=axis) ** 2).mean()

    still = [cam.render(k, 0, speed_mps=0.0) for k in range(D)]
    moving = [cam.render(k, 0, speed_mps=2.0) for k in range(D)]  # 0.2 m at 3 m altitude: about 2.8 px
    along = np.mean([energy(m, 0) / energy(s, 0) for s, m in zip(still, moving)])
    across = np.mean([energy(m, 1) / energy(s, 1) for s, m in zip(still, moving)])
    assert along < 0.7 and along < across - 0.2, (along, across)


def test_noise_and_jpeg(tmap):
    base = CameraConfig.underwater(noise=False, jpeg_quality=None)
    raw = Camera(tmap, seed=11, config=base).render(0, 0).astype(float)
    noisy = Camera(tmap, seed=11, config=dataclasses.replace(base, noise=True)).render(0, 0).astype(float)
    assert 0.5 < np.std(noisy - raw) < 10
    errs = [
        np.abs(Camera(tmap, seed=11, config=dataclasses.replace(base, jpeg_quality=q)).render(0, 0) - raw).mean()
        for q in (10, 90)
    ]
    assert errs[0] > errs[1] > 0


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"altitude_m": -1.0}, "altitude_m"),
        ({"water": "IV"}, "water"),
        ({"textures": "lego"}, "textures"),
        ({"jpeg_quality": 0}, "jpeg_quality"),
        ({"jpeg_quality": 96}, "jpeg_quality"),
        ({"lights": "sun"}, "lights"),
        ({"exposure_s": -0.1}, "exposure_s"),
    ],
)
def test_bad_settings_name_the_field(changes, field):
    with pytest.raises(ConfigError) as info:
        CameraConfig(**changes).validate()
    assert info.value.field == field and "\n" not in str(info.value)


def test_textures_too_small_for_the_tile(tmap):
    with pytest.raises(ConfigError, match="covers only") as info:
        Camera(tmap, config=CameraConfig(textures="photo", altitude_m=20.0))
    assert info.value.field == "altitude_m"
    with pytest.raises(ConfigError, match="magnified") as info:
        Camera(tmap, tile_px=512, config=CameraConfig(textures="photo", altitude_m=2.0))
    assert info.value.field == "tile_px"
    cam = Camera(tmap, config=CLEAR)
    with pytest.raises(ConfigError) as info:
        cam.render(0, 0, altitude_m=-2.0)
    assert info.value.field == "altitude_m"
    with pytest.raises(ConfigError, match="covers only"):
        cam.render(0, 0, altitude_m=30.0)


def test_round_trip_and_unknown_keys():
    for cfg in PRESETS.values():
        assert CameraConfig.from_dict(json.loads(json.dumps(dataclasses.asdict(cfg)))) == cfg
        assert CameraConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(ConfigError, match="altitude, colour") as info:
        CameraConfig.from_dict({"altitude": 3, "colour": "red", "water": "I"})
    assert info.value.field == "camera.altitude"
    with pytest.raises(ConfigError) as info:
        CameraConfig.from_dict({"noise": "yes"})
    assert info.value.field == "noise"
    assert CameraConfig.from_dict({"altitude_m": 4}).altitude_m == 4.0
    assert set(PRESETS) >= {"procedural", "photo", "underwater"}
    uw = CameraConfig.underwater()
    assert (uw.textures, uw.altitude_m, uw.lights) == ("photo", 3.0, "vehicle") and uw.noise and uw.jpeg_quality
