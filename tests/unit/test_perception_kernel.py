"""The compiled perception path against the plain one (scikit-image's LBP and Lab, numpy's gradient and means).

LBP codes are integers and must equal scikit-image's exactly; float descriptors are compared within 1e-12
relative (the sums run in another order); a whole learned observation model fed the same rendered images
through either path must end with the same topics and the same z to 1e-9.
"""

import dataclasses

import numpy as np
import pytest
from skimage.feature import local_binary_pattern

from corobot.vehicle.perception import _SCALE, PatchTopicModel, Perception, PerceptionConfig, patch_features
from corobot.vehicle.perception_kernel import _LBP_C, _LBP_R, describe_batch, lbp_uniform, lloyd


def _images(rng, n):
    """Noise, blocky plateaus (LBP ties everywhere: equal neighbours) and smooth ramps."""
    out = []
    for i in range(n):
        kind = i % 3
        if kind == 0:
            out.append(rng.random((32, 32, 3)))
        elif kind == 1:
            out.append(np.repeat(np.repeat(rng.integers(0, 4, (8, 8, 3)) / 3.0, 4, 0), 4, 1))
        else:
            x = np.linspace(0, 1, 32)
            out.append(
                np.clip(
                    np.stack([np.add.outer(x, x) / 2, np.outer(x, x), 1 - np.add.outer(x, 0 * x)], -1)
                    + rng.normal(0, 0.02, (32, 32, 3)),
                    0,
                    1,
                )
            )
    return out


def test_lbp_codes_equal_scikit_image():
    rng = np.random.default_rng(0)
    for i in range(60):
        grey = (rng.integers(0, 256, (32, 32)) if i % 2 else rng.integers(0, 3, (32, 32)) * 100).astype(np.uint8)
        ref = local_binary_pattern(grey, 8, 1, "uniform").astype(int)
        np.testing.assert_array_equal(lbp_uniform(grey, _LBP_R, _LBP_C), ref)


@pytest.mark.parametrize("flat", [False, True])
def test_descriptors_equal_the_reference_to_round_off(flat):
    rng = np.random.default_rng(1)
    config = PerceptionConfig()
    images = _images(rng, 12)
    field = rng.random((32, 32, 3)) * 0.8 + 0.2 if flat else None
    got = describe_batch(np.stack(images), field, config.patch_px, config.stride_px, _SCALE)
    for rgb, g in zip(images, got):
        corrected = np.clip(rgb / np.maximum(field, 1e-3) * 0.5, 0, 1) if flat else rgb
        ref = patch_features(corrected, config)
        np.testing.assert_allclose(g, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_lloyd_equals_the_numpy_iterations():
    rng = np.random.default_rng(2)
    sample = np.concatenate([rng.normal(c, 0.3, (300, 4)) for c in (0.0, 2.0, 5.0)])
    config = PerceptionConfig(n_topics=3, refine_iter=4)
    ref, fast = PatchTopicModel(config), PatchTopicModel(dataclasses.replace(config, implementation="compiled"))
    ref.config = dataclasses.replace(config, implementation="reference")
    start = sample[[0, 1, 2]].copy()
    ref.centres_, fast.centres_ = start.copy(), start.copy()
    ref.refine(sample)
    fast.refine(sample)
    np.testing.assert_allclose(fast.centres_, ref.centres_, rtol=1e-12)
    np.testing.assert_array_equal(fast._counts, ref._counts)
    centres, labels = lloyd(sample, start, 0)  # no iteration: the nearest start centre of each patch
    np.testing.assert_array_equal(centres, start)
    np.testing.assert_array_equal(labels, ((sample[:, None] - start[None]) ** 2).sum(2).argmin(1))


def test_a_whole_perception_run_is_the_same_either_way():
    """Rendered underwater tiles (flat field, refinements, redescription in batches) through both paths."""
    from corobot.sim.world.camera import Camera
    from corobot.sim.world.camera_config import preset
    from corobot.sim.world.maps import voronoi_topic_map

    topic_map = voronoi_topic_map(4, size=(30, 30), n_topics=4, n_regions=10)
    camera = Camera(topic_map, seed=3, config=preset("underwater"))
    runs = {}
    for impl in ("reference", "compiled"):
        p = Perception(PerceptionConfig(n_topics=4, refine_every=6, seed=5, implementation=impl))
        for k in range(40):
            p.observe(camera.render(k % 30, (7 * k) % 30))
        runs[impl] = p
    a, b = runs["reference"], runs["compiled"]
    np.testing.assert_allclose(b.topics.centres_, a.topics.centres_, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(b.z_recent(), a.z_recent(), rtol=1e-9, atol=1e-12)


def test_the_implementation_is_checked():
    from corobot.shared.errors import ConfigError

    with pytest.raises(ConfigError, match="implementation"):
        PerceptionConfig(implementation="gpu").validate()


def test_compiled_online_step_and_transform_equal_the_numpy_code():
    """macqueen_step and soft_counts against PatchTopicModel's numpy path, image by image."""
    rng = np.random.default_rng(5)
    config = PerceptionConfig(n_topics=4, count_cap=60)
    fast = PatchTopicModel(config)
    ref = PatchTopicModel(dataclasses.replace(config, implementation="reference"))
    first = rng.normal(0, 1, (49, 6))
    fast.partial_fit(first)
    ref.centres_, ref._counts = fast.centres_.copy(), fast._counts.copy()
    for i in range(30):  # enough images that the capped counts bind
        f = rng.normal(i % 3, 1, (49, 6))
        fast.partial_fit(f)
        ref.partial_fit(f)
        np.testing.assert_allclose(fast.centres_, ref.centres_, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(fast._counts, ref._counts)
    stack = rng.normal(1, 1.5, (7, 49, 6))
    np.testing.assert_allclose(fast.transform(stack), ref.transform(stack), rtol=1e-12)
