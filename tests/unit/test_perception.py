"""Perception: image -> descriptors -> online topics -> z (vehicle/perception.py).

The textures here are made in the test, independently of the simulator's
camera, so the topic model is judged on images it was never told about.
"""

import numpy as np
import pytest
from sklearn.metrics import homogeneity_score

from corobot.vehicle.perception import (
    N_FEATURES,
    ImageError,
    Perception,
    PerceptionConfig,
    canonical,
    check_image,
    patch_features,
)

PX = 32


def stripes(rng, colour=(200, 180, 120)):
    """Sandy ripples: bright stripes at a random phase."""
    yy, xx = np.mgrid[0:PX, 0:PX]
    p = 0.5 + 0.5 * np.sin(2 * np.pi * (xx / 6.0) + rng.uniform(0, 2 * np.pi))
    return np.clip(np.array(colour) * (0.5 + 0.5 * p)[..., None], 0, 255).astype(np.uint8)


def speckle(rng, colour=(70, 110, 90)):
    """Dark green gravel: per-pixel speckle."""
    p = rng.random((PX, PX)) ** 2
    return np.clip(np.array(colour) * (0.4 + 0.6 * p)[..., None], 0, 255).astype(np.uint8)


def half_and_half(rng):
    img = stripes(rng)
    img[:, PX // 2 :] = speckle(rng)[:, PX // 2 :]
    return img


def stream(n, seed=0):
    """(images, kinds) with kind 0 = stripes, 1 = speckle, 2 = half of each."""
    rng = np.random.default_rng(seed)
    kinds = rng.integers(0, 3, n)
    makers = (stripes, speckle, half_and_half)
    return [makers[k](rng) for k in kinds], kinds


def learn(images, config=PerceptionConfig(n_topics=4, refine_every=5)):
    perception = Perception(config)
    for img in images:
        perception.observe(img)
    return perception, perception.z_recent()


def test_two_unseen_textures_get_different_topics_and_mixtures_share_them():
    images, kinds = stream(60)
    _, z = learn(images)
    pure = kinds < 2
    # a texture may split over several topics, but no topic may hold both textures
    assert homogeneity_score(kinds[pure], z[pure].argmax(1)) == pytest.approx(1.0)
    # each topic belongs to the texture whose pure images give it more mass
    owner = np.stack([z[kinds == 0].mean(0), z[kinds == 1].mean(0)]).argmax(0)
    assert set(owner) == {0, 1}
    share_of_own = np.where(kinds == 0, z[:, owner == 0].sum(1), z[:, owner == 1].sum(1))
    assert np.all(share_of_own[pure] > 0.85)
    mixed_stripes = z[kinds == 2][:, owner == 0].sum(1)
    assert np.all(np.abs(mixed_stripes - 0.5) < 0.2)


def test_z_is_a_distribution_and_uniform_before_any_image():
    perception = Perception(PerceptionConfig(n_topics=5))
    f = patch_features(stripes(np.random.default_rng(0)) / 255.0, perception.config)
    assert f.shape == (PerceptionConfig().n_patches, N_FEATURES)
    np.testing.assert_allclose(perception.transform(f[None]), np.full((1, 5), 0.2))
    images, _ = stream(12)
    _, z = learn(images)
    assert np.all(z > 0)
    np.testing.assert_allclose(z.sum(1), 1.0)


def test_learning_is_a_deterministic_function_of_the_images():
    images, _ = stream(25, seed=3)
    p1, z1 = learn(images)
    p2, z2 = learn(images)
    np.testing.assert_array_equal(z1, z2)
    np.testing.assert_array_equal(p1.topics.centres_, p2.topics.centres_)


def test_a_large_photograph_is_resized_to_the_canonical_square():
    rng = np.random.default_rng(1)
    photo = np.kron(stripes(rng), np.ones((15, 20, 1), dtype=np.uint8))  # 480 x 640
    assert canonical(photo, 32).shape == (32, 32, 3)
    perception = Perception()
    perception.observe(photo)
    assert perception._features[0].shape == (PerceptionConfig().n_patches, N_FEATURES)
    assert np.isfinite(perception.z_latest()).all()


def test_memory_and_refinement_sample_are_bounded():
    config = PerceptionConfig(n_topics=3, refine_patches=100, refine_every=4, max_images=7)
    perception, z = learn(stream(20)[0], config)
    assert len(perception._images) == 7 and z.shape == (7, 3)
    assert len(perception._sample()) == 100


def test_remembered_images_are_described_again_under_the_current_flat_field():
    """Once the round robin has passed, every remembered image reads as a fresh description would."""
    config = PerceptionConfig(n_topics=3, redescribe_per_step=3)
    perception = Perception(config)
    images = stream(12)[0]
    perception.observe(images[0])
    stale = perception._features[0].copy()  # described under its own blur only
    for img in images[1:]:
        perception.observe(img)
    perception.flat_field.update = lambda rgb: None  # hold the illumination estimate still
    for img in stream(5, seed=9)[0]:
        perception.observe(img)
    for rgb, features in zip(perception._images, perception._features):
        np.testing.assert_allclose(features, perception._describe(rgb.astype(float)))
    assert not np.allclose(stale, perception._features[0])  # the first image's early description moved


def test_flat_field_removes_a_shared_vignette():
    """The same texture under a bright centre and dark corners reads like it does under even light."""
    rng = np.random.default_rng(2)
    yy, xx = np.mgrid[0:PX, 0:PX] - (PX - 1) / 2
    vignette = np.exp(-(xx**2 + yy**2) / (2 * 12.0**2))[..., None]
    perception = Perception()
    for _ in range(30):
        perception.observe((speckle(rng) * vignette).astype(np.uint8))
    corrected = perception.flat_field.correct(speckle(rng).astype(float) / 255 * vignette)
    centre, corner = corrected[12:20, 12:20].mean(), corrected[:6, :6].mean()
    raw = speckle(rng).astype(float) * vignette
    assert raw[:6, :6].mean() < 0.5 * raw[12:20, 12:20].mean()  # the vignette is strong
    assert corner > 0.8 * centre  # and corrected away


@pytest.mark.parametrize(
    "bad, words",
    [
        (np.zeros((32, 32, 3), dtype=np.float32), "uint8"),
        (np.zeros((32, 32), dtype=np.uint8), "shape"),
        (np.zeros((32, 32, 4), dtype=np.uint8), "shape"),
        (np.zeros((4, 32, 3), dtype=np.uint8), "too small"),
        ([[1, 2, 3]], "numpy array"),
    ],
)
def test_bad_images_are_refused_with_a_reason(bad, words):
    with pytest.raises(ImageError, match=words):
        check_image(bad)


def test_bad_config_names_the_field():
    from corobot.shared.errors import ConfigError

    with pytest.raises(ConfigError, match="patch_px"):
        PerceptionConfig(patch_px=64).validate()
    with pytest.raises(ConfigError, match="n_topics"):
        PerceptionConfig(n_topics=1).validate()


def test_z_is_the_dirichlet_smoothed_sum_of_soft_responsibilities():
    """Hand-computed: two centres, three patches, z_k = (alpha + sum_p r_pk) / (K alpha + n)."""
    config = PerceptionConfig(n_topics=2, alpha=0.5, temperature=2.0)
    perception = Perception(config)
    perception.topics.centres_ = np.zeros((2, N_FEATURES))
    perception.topics.centres_[1, 0] = 2.0
    patches = np.zeros((1, 3, N_FEATURES))
    patches[0, :, 0] = [0.0, 1.5, 2.5]
    d2 = np.array([[0.0, 4.0], [2.25, 0.25], [6.25, 0.25]])
    r = np.exp(-d2 / 2.0)
    r /= r.sum(1, keepdims=True)
    expected = (0.5 + r.sum(0)) / (2 * 0.5 + 3)
    np.testing.assert_allclose(perception.transform(patches)[0], expected)


@pytest.mark.parametrize("implementation", ["numpy", "compiled"])
def test_nearest_centre_of_many_rows_is_scipys_in_every_block(implementation):
    """More rows than one block of the blocked pass (a re-quantisation of every remembered patch), and than
    the compiled pass's four rows at a time: each row's centre is the one scipy's cdist finds nearest,
    wherever a block starts or ends."""
    from scipy.spatial.distance import cdist

    from corobot.vehicle.perception import _NEAREST_BLOCK, PatchTopicModel

    rng = np.random.default_rng(11)
    features = rng.normal(size=(2 * _NEAREST_BLOCK + 37, 5))
    book = PatchTopicModel(PerceptionConfig(n_topics=12, flat_field=False, implementation=implementation))
    book.centres_ = rng.normal(size=(12, 5))
    d = cdist(features, book.centres_, "sqeuclidean")
    got = book._nearest(features)
    assert got.shape == (len(features),)
    gap = d[np.arange(len(d)), got] - d.min(1)  # 0 but for rounding where two centres tie
    assert gap.max() < 1e-9


def test_online_centres_follow_the_patches_they_summarise():
    """Without refinements, each centre ends near the mean of the patches nearest to it."""
    config = PerceptionConfig(n_topics=4, refine_every=10_000, flat_field=False)
    perception = Perception(config)
    images, _ = stream(40, seed=5)
    for img in images:
        perception.observe(img)
    feats = np.vstack(list(perception._features))
    centres = perception.topics.centres_
    nearest = perception.topics._nearest(feats)
    spread = feats.std(0).sum()
    for k in np.unique(nearest):
        gap = np.abs(centres[k] - feats[nearest == k].mean(0)).sum()
        assert gap < 0.25 * spread


def test_real_photographs_of_two_seabeds_get_different_topics():
    """Full-resolution crops of two photographs scikit-image ships (gravel, grass), as a user's camera gives."""
    import skimage.data

    rng = np.random.default_rng(4)
    sources = [
        np.repeat(skimage.data.gravel()[..., None], 3, axis=2),
        np.repeat(skimage.data.grass()[..., None], 3, axis=2),
    ]
    kinds = rng.integers(0, 2, 40)
    perception = Perception(PerceptionConfig(n_topics=4, refine_every=5))
    for k in kinds:
        r, c = rng.integers(0, 512 - 160, 2)
        perception.observe(np.ascontiguousarray(sources[k][r : r + 160, c : c + 160]))
    z = perception.z_recent()
    assert homogeneity_score(kinds, z.argmax(1)) > 0.9
