"""vehicle.perception_numpy (the vehicle's perception, no compiled code) against its oracles: the numba kernel
(perception_kernel), scikit-image's local_binary_pattern and resize, and a whole learned sequence run with
implementation="compiled".

Discrete outputs (LBP codes, nearest-centre labels) are compared exactly; floats within RTOL (they agree to
the bit on the machines tried: the same operations in the same order; another CPU's pow or cbrt may differ
in the last bit)."""

from __future__ import annotations

import numpy as np
import pytest
from skimage.feature import local_binary_pattern
from skimage.transform import resize as skimage_resize

from corobot.vehicle import perception_kernel, perception_numpy
from corobot.vehicle.perception import _SCALE, Perception, PerceptionConfig

RTOL = 1e-12


def _images(seed, m=5, px=32):
    rng = np.random.default_rng(seed)
    smooth = rng.uniform(size=(m, px // 4, px // 4, 3)).repeat(4, 1).repeat(4, 2)  # flat areas: LBP ties
    noisy = rng.uniform(size=(m, px, px, 3))
    return np.where(rng.uniform(size=(m, 1, 1, 1)) < 0.5, smooth, noisy)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("with_flat", [False, True])
def test_descriptors_are_the_kernel_s(seed, with_flat):
    stack = _images(seed)
    flat = np.random.default_rng(seed + 100).uniform(0.0, 1.0, (32, 32, 3)) if with_flat else None
    if flat is not None:
        flat[0, 0] = 0.0  # the 1e-3 floor
    got = perception_numpy.describe_batch(stack, flat, 8, 4, _SCALE)
    want = perception_kernel.describe_batch(stack, flat, 8, 4, _SCALE)
    assert got.shape == want.shape == (5, 49, len(_SCALE))
    np.testing.assert_array_equal(got[..., 5:], want[..., 5:])  # LBP fractions: counts / 64, exact
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=1e-13)


def test_descriptors_for_another_patch_grid_are_the_kernel_s():
    stack = _images(7, m=2, px=40)
    np.testing.assert_allclose(
        perception_numpy.describe_batch(stack, None, 10, 3, _SCALE),
        perception_kernel.describe_batch(stack, None, 10, 3, _SCALE),
        rtol=RTOL,
        atol=1e-13,
    )


def test_lbp_codes_are_scikit_image_s():
    rng = np.random.default_rng(3)
    grey = np.stack([rng.integers(0, 256, (32, 32)), rng.integers(0, 4, (32, 32)) * 60]).astype(np.uint8)
    got = perception_numpy.lbp_uniform(grey)
    for g, codes in zip(grey, got):
        np.testing.assert_array_equal(codes, local_binary_pattern(g, 8, 1, "uniform").astype(int))


@pytest.mark.parametrize("shape", [(128, 128, 3), (100, 77, 3), (9, 12, 3), (32, 1000, 3), (8, 8, 3)])
def test_resize_is_scikit_image_s(shape):
    rgb = np.random.default_rng(sum(shape)).uniform(size=shape)
    np.testing.assert_allclose(
        perception_numpy.resize(rgb, 32),
        skimage_resize(rgb, (32, 32), order=1, anti_aliasing=True, mode="reflect"),
        rtol=RTOL,
        atol=1e-15,
    )


@pytest.mark.parametrize("seed", range(3))
def test_lloyd_is_the_kernel_s(seed):
    rng = np.random.default_rng(seed)
    sample = np.concatenate([rng.normal(loc, 0.3, size=(700, 15)) for loc in rng.normal(0, 2, size=(6, 15))])
    centres = sample[rng.choice(len(sample), 8, replace=False)]
    centres[7] = 50.0  # a centre no patch is nearest to: stays put
    got_c, got_l = perception_numpy.lloyd(sample, centres, 5)
    want_c, want_l = perception_kernel.lloyd(sample, centres, 5)
    np.testing.assert_array_equal(got_l, want_l)
    np.testing.assert_allclose(got_c, want_c, rtol=RTOL)
    np.testing.assert_array_equal(got_c[7], centres[7])


def test_a_learned_sequence_of_camera_images_gives_the_compiled_path_s_topics():
    """128 px images (resized), flat field, re-description and four refinements: both paths the same."""
    rng = np.random.default_rng(11)
    kinds = rng.uniform(30, 220, size=(3, 3))
    models = {impl: Perception(PerceptionConfig(implementation=impl, refine_every=5)) for impl in ("numpy", "compiled")}
    for i in range(20):
        img = np.clip(kinds[i % 3] + rng.normal(0, 25, (128, 128, 3)), 0, 255).astype(np.uint8)
        refined = {impl: m.observe(img) for impl, m in models.items()}
        assert refined["numpy"] == refined["compiled"]
    np.testing.assert_allclose(models["numpy"].topics.centres_, models["compiled"].topics.centres_, rtol=RTOL)
    np.testing.assert_allclose(models["numpy"].z_recent(), models["compiled"].z_recent(), rtol=RTOL, atol=1e-15)


def test_an_unknown_implementation_is_refused_naming_the_field():
    from corobot.shared.errors import ConfigError

    with pytest.raises(ConfigError, match="implementation"):
        PerceptionConfig(implementation="numba").validate()
