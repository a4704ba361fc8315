"""Unit tests for vehicle.thumbnail: budgets, monotonic quality, decoding."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from corobot.sim.world.camera import Camera
from corobot.sim.world.maps import voronoi_topic_map
from corobot.vehicle.thumbnail import decode_thumbnail, encode_thumbnail, fit_thumbnail


@pytest.fixture(scope="module")
def tile():
    cam = Camera(voronoi_topic_map(0, size=(20, 20), n_regions=6), seed=0, tile_px=32)
    return cam.render(10, 10)


def psnr(a, b):
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return 10 * np.log10(255**2 / max(mse, 1e-9))


@pytest.mark.parametrize("budget", [200, 600])
def test_fits_budget_and_decodes(tile, budget):
    data = encode_thumbnail(tile, max_bytes=budget)
    assert len(data) <= budget
    out = decode_thumbnail(data)
    assert out.dtype == np.uint8 and out.ndim == 3 and out.shape[2] == 3


def test_600_bytes_keeps_full_size_colour(tile):
    th = fit_thumbnail(tile, max_bytes=600)
    assert (th.width_px, th.height_px, th.grayscale) == (32, 32, False)
    small = fit_thumbnail(tile, max_bytes=250)
    # Saturated synthetic stripes are hard for 4:2:0 JPEG; 600 B still beats 250 B clearly.
    assert psnr(decode_thumbnail(th.data), tile) > psnr(decode_thumbnail(small.data), tile) + 1.0 > 15


def test_rank_and_fidelity_monotonic_in_budget(tile):
    budgets = [150, 180, 200, 250, 300, 400, 600, 1000, 3000]
    ranks = []
    for b in budgets:
        th = fit_thumbnail(tile, max_bytes=b)
        assert len(th.data) <= b
        ranks.append((not th.grayscale, th.width_px, th.quality))
    assert ranks == sorted(ranks), ranks
    # Among full-size colour results, fidelity grows with budget too.
    full = [b for b, r in zip(budgets, ranks) if r[:2] == (True, 32)]
    scores = [psnr(decode_thumbnail(encode_thumbnail(tile, max_bytes=b)), tile) for b in full]
    assert len(full) >= 3 and scores == sorted(scores)


def test_tiny_budget_raises_clearly(tile):
    with pytest.raises(ValueError, match=r"cannot fit a JPEG thumbnail in 50 bytes.*smallest candidate"):
        encode_thumbnail(tile, max_bytes=50)


def test_halving_respects_min_side(tile):
    th = fit_thumbnail(tile, max_bytes=200, min_side_px=32)
    assert th.width_px == 32  # may not shrink, so falls back to grayscale
    assert th.grayscale


def test_no_metadata_and_standard_jpeg(tile):
    data = encode_thumbnail(tile, max_bytes=600)
    assert data[:2] == b"\xff\xd8" and data[-2:] == b"\xff\xd9"
    assert b"JFIF" not in data and b"Exif" not in data
    with Image.open(io.BytesIO(data)) as img:
        assert img.format == "JPEG" and img.mode == "RGB"
        assert "exif" not in img.info


def test_deterministic(tile):
    assert encode_thumbnail(tile, max_bytes=300) == encode_thumbnail(tile, max_bytes=300)


@pytest.mark.parametrize(
    "arr", [np.zeros((8, 8), np.uint8), np.zeros((8, 8, 4), np.uint8), np.zeros((8, 8, 3), np.float64)]
)
def test_rejects_bad_input(arr):
    with pytest.raises(ValueError, match=r"\(h, w, 3\) uint8"):
        encode_thumbnail(arr, max_bytes=1000)


def test_rejects_bad_budget(tile):
    with pytest.raises(ValueError, match="max_bytes"):
        encode_thumbnail(tile, max_bytes=0)


def test_non_square_and_large_image():
    rng = np.random.default_rng(0)
    img = np.kron(rng.integers(0, 256, (6, 10, 3)), np.ones((16, 16, 1))).astype(np.uint8)  # 96x160
    th = fit_thumbnail(img, max_bytes=800)
    assert len(th.data) <= 800
    assert decode_thumbnail(th.data).shape == (th.height_px, th.width_px, 3)


@pytest.mark.parametrize(
    "garbage",
    [b"", b"hello world", b"\xff\xd8\xff\xe0 truncated", b"\x89PNG\r\n\x1a\n", bytearray(b"\x00" * 10)],
)
def test_decode_garbage(garbage):
    with pytest.raises(ValueError, match="^not a JPEG thumbnail: "):
        decode_thumbnail(garbage)


def test_decode_rejects_png_and_non_bytes():
    buf = io.BytesIO()
    Image.new("RGB", (4, 4)).save(buf, "PNG")
    with pytest.raises(ValueError, match="not a JPEG thumbnail"):
        decode_thumbnail(buf.getvalue())
    with pytest.raises(ValueError, match="expected bytes"):
        decode_thumbnail("text")


def test_decode_truncated_thumbnail(tile):
    data = encode_thumbnail(tile, max_bytes=600)
    with pytest.raises(ValueError, match="not a JPEG thumbnail"):
        decode_thumbnail(data[: len(data) // 2])
