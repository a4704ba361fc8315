"""The visual-word topic model (vehicle/perception_words.py) on hand-built word streams, and end to end.

The core cases have a known answer: images whose words come from disjoint word sets must fall into
different topics; an image whose words are shared by both sets takes the topic of its neighbours; a word
set never seen before gives birth to a topic; replaying the same images rebuilds the same model.
"""

from __future__ import annotations

import numpy as np
import pytest

from corobot.shared.errors import ConfigError
from corobot.vehicle.observation import LearnedObservationModel
from corobot.vehicle.perception import PerceptionConfig, make_perception
from corobot.vehicle.perception_words import WordsPerception, WordTopicModel

V = 12  # one word type, 12 words: topic A uses 0-3, B 4-7, C 8-11
T = 40  # tokens per image


def _config(**changes) -> PerceptionConfig:
    return PerceptionConfig(model="words", vocab_size=V, **changes)


def _image_words(rng, words) -> np.ndarray:
    return rng.choice(np.asarray(words), size=T)


def _model(**changes) -> WordTopicModel:
    return WordTopicModel(_config(**changes), (V,))


def _add(model, key, cell, words):
    model.add(key, cell, np.asarray(words)[:, None])  # a token of one word type


def _two_topics(model, rng, n=12):
    """n images of A at cells x = 0..n-1, y = 0, and n of B at y = 50 (no two sets are neighbours)."""
    for i in range(n):
        _add(model, 2 * i, (i, 0), _image_words(rng, range(0, 4)))
        _add(model, 2 * i + 1, (i, 50), _image_words(rng, range(4, 8)))


def test_two_word_distributions_separate_into_two_topics():
    rng = np.random.default_rng(0)
    model = _model()
    _two_topics(model, rng)
    a = {int(model.z(2 * i).argmax()) for i in range(12)}
    b = {int(model.z(2 * i + 1).argmax()) for i in range(12)}
    assert len(a) == 1 and len(b) == 1 and a != b, (a, b)
    assert int(model.active.sum()) == 2  # no spurious topic for images like those already seen
    za, zb = model.z(0), model.z(1)
    assert za.max() > 0.8 and zb.max() > 0.8, (za, zb)  # each image nearly pure


def test_patch_tokens_separate_on_the_one_type_that_differs():
    """token="patch": a token has a word of each type, all from its topic. Colour words (type 0) are the
    same for A and B; only the texture words (type 1, global ids 8-15) tell them apart."""
    rng = np.random.default_rng(6)
    model = WordTopicModel(_config(token="patch"), (8, 8))
    for i in range(12):
        for key, y, texture in ((2 * i, 0, range(8, 12)), (2 * i + 1, 50, range(12, 16))):
            tokens = np.stack([_image_words(rng, range(0, 4)), _image_words(rng, texture)], -1)
            model.add(key, (i, y), tokens)
    a = {int(model.z(2 * i).argmax()) for i in range(12)}
    b = {int(model.z(2 * i + 1).argmax()) for i in range(12)}
    assert len(a) == 1 and len(b) == 1 and a != b, (a, b)
    assert abs(model.n_wk[:8].sum() - 24 * T) < 1e-9 and abs(model.n_wk[8:].sum() - 24 * T) < 1e-9


def test_z_is_on_the_simplex_and_positive():
    rng = np.random.default_rng(1)
    model = _model()
    _two_topics(model, rng, n=4)
    for key in range(8):
        z = model.z(key)
        assert z.shape == (10,)
        assert abs(z.sum() - 1.0) < 1e-12 and (z > 0).all()


def test_the_spatial_prior_pulls_an_ambiguous_image_to_its_neighbours_topic():
    rng = np.random.default_rng(2)
    for side, topic_of in ((0, "A"), (50, "B")):
        model = _model(neighbour_weight=1.0)
        _two_topics(model, rng)
        # words 0, 1 (A) and 4, 5 (B) equally often: on its own it could be either topic
        ambiguous = np.tile([0, 1, 4, 5], T // 4)
        _add(model, 100, (5, side + 1), ambiguous)  # beside the A images at y=0 (or the B images at y=50)
        neighbours_topic = int(model.z(10).argmax() if side == 0 else model.z(11).argmax())
        assert int(model.z(100).argmax()) == neighbours_topic, (topic_of, model.z(100))


def test_without_the_prior_the_ambiguous_image_ignores_where_it_is():
    """The control of the case above: with the prior switched off, beside A or beside B gives the same z."""
    z = []
    for side in (0, 50):
        model = _model(neighbour_weight=0.0)
        _two_topics(model, np.random.default_rng(2))
        _add(model, 100, (5, side + 1), np.tile([0, 1, 4, 5], T // 4))
        z.append(model.z(100))
    np.testing.assert_allclose(z[0], z[1], rtol=0, atol=1e-12)


def test_a_novel_word_distribution_gives_birth_to_a_topic():
    rng = np.random.default_rng(3)
    model = _model()
    _two_topics(model, rng)
    before = int(model.active.sum())
    old = {int(model.z(k).argmax()) for k in range(24)}
    _add(model, 200, (30, 30), _image_words(rng, range(8, 12)))
    assert int(model.active.sum()) == before + 1
    assert int(model.z(200).argmax()) not in old


def test_a_few_novel_words_in_a_known_image_give_birth_to_nothing():
    """Fewer than birth_tokens novel tokens stay with the known topics: the offered topic is not born (were
    every offered topic born, those few tokens would keep it alive)."""
    rng = np.random.default_rng(5)
    model = _model(birth_tokens=20)
    _two_topics(model, rng)
    before = int(model.active.sum())
    words = np.concatenate([_image_words(rng, range(0, 4))[: T - 3], [8, 9, 10]])  # 3 tokens of C, 37 of A
    _add(model, 300, (3, 1), words)
    assert int(model.active.sum()) == before


def test_topics_never_grow_past_the_cap():
    rng = np.random.default_rng(4)
    model = WordTopicModel(_config(n_topics=3), (V,))
    for i, words in enumerate([range(0, 3), range(3, 6), range(6, 9), range(9, 12)] * 2):
        _add(model, i, (10 * i, 0), _image_words(rng, words))
    assert int(model.active.sum()) == 3


def test_forgetting_an_image_takes_its_tokens_out():
    rng = np.random.default_rng(5)
    model = _model()
    _two_topics(model, rng, n=6)
    model.remove(0)
    model.remove(1)
    assert abs(model.n_wk.sum() - 10 * T) < 1e-9
    assert (model.n_wk > -1e-9).all()
    assert 0 not in model._nbrs.get(2, [])


def test_bad_settings_are_config_errors():
    with pytest.raises(ConfigError, match="model"):
        PerceptionConfig(model="lda").validate()
    with pytest.raises(ConfigError, match="vocab_size"):
        PerceptionConfig(model="words", vocab_size=1000).validate()
    with pytest.raises(ConfigError, match="neighbour_weight"):
        PerceptionConfig(model="words", neighbour_weight=-1.0).validate()


# ------------------------------------------------------------------ images end to end
def _tiles(n, seed=0):
    """Two textures, 16 px: a red checkerboard and a blue-green noise, as (cell, image)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        if (i // 5) % 2 == 0:
            img = np.zeros((16, 16, 3), np.uint8)
            img[(np.add.outer(np.arange(16), np.arange(16)) // 2) % 2 == 0] = (200, 40, 40)
            img += rng.integers(0, 20, img.shape, dtype=np.uint8)
            cell = (i, 0)
        else:
            img = np.stack(
                [rng.integers(0, 60, (16, 16)), rng.integers(80, 200, (16, 16)), rng.integers(100, 220, (16, 16))], -1
            ).astype(np.uint8)
            cell = (i, 20)
        out.append((cell, img))
    return out


def test_replaying_the_same_images_rebuilds_the_same_model():
    # codebook_patches below the remembered patches: the vocabulary is refined on a (seeded) sample
    config = PerceptionConfig(
        model="words", canonical_px=16, stride_px=2, vocab_size=8, refine_every=5, codebook_patches=60
    )
    runs = []
    for _ in range(2):
        p = make_perception(config)
        assert isinstance(p, WordsPerception)
        for cell, img in _tiles(23):
            p.observe(img, cell=cell)
        runs.append(p.z_recent())
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-12)


def test_learned_observation_model_with_words_tells_two_textures_apart():
    config = PerceptionConfig(model="words", canonical_px=16, stride_px=2, vocab_size=8, refine_every=5, max_images=15)
    model = LearnedObservationModel((40, 40), config)
    tiles = _tiles(30)
    for cell, img in tiles:
        z = model.observe(cell, img)
        assert abs(z.sum() - 1) < 1e-9 and (z > 0).all()
    predicted = model.predict_map()
    labels = [int(predicted[ix * 40 + iy].argmax()) for (ix, iy), _ in tiles]
    first = {lab for lab, i in zip(labels, range(30)) if (i // 5) % 2 == 0}
    second = {lab for lab, i in zip(labels, range(30)) if (i // 5) % 2 == 1}
    assert first.isdisjoint(second), (first, second)
    assert model.perception.topics.n_wk.sum() == pytest.approx(15 * 3 * config.n_patches)  # memory bound held


def test_experiment_flag_selects_the_words_model():
    import argparse

    from corobot.sim.study import experiment_cli
    from corobot.sim.study.experiment import mission_config

    p = argparse.ArgumentParser()
    experiment_cli.add_arguments(p)
    config = experiment_cli.study_config(p.parse_args(["--perception", "kmeans", "--observation", "learned"]))
    perception = mission_config(config, "regret", 5, observation="learned").perception
    assert perception.model == "kmeans" and perception.implementation == "compiled"
    assert "perception=kmeans" in str(experiment_cli.default_out(config, full=False))  # not the default
    default = experiment_cli.study_config(p.parse_args([]))
    assert mission_config(default, "regret", 5, observation="learned").perception.model == "words"


def test_word_features_split_the_descriptor_by_type_in_its_own_metric():
    """Colour is L*a*b* (columns 0-2), contrast the spread and gradient (3-4), texture the square root of
    the LBP histogram (5-14: Euclidean on square roots is the Hellinger distance); for any stack shape."""
    from corobot.vehicle.perception_words import type_features, word_features

    d = np.zeros((2, 1, 15))
    d[..., :5] = [50.0, -3.0, 7.0, 4.0, 9.0]
    d[..., 5:] = [0.25, 0.0, 0.09, 0.16, 0.0, 0.04, 0.01, 0.36, 0.09, 0.0]
    colour, contrast, texture = word_features(d)
    np.testing.assert_array_equal(colour[1, 0], [50.0, -3.0, 7.0])
    np.testing.assert_array_equal(contrast[0, 0], [4.0, 9.0])
    np.testing.assert_allclose(texture[0, 0], [0.5, 0.0, 0.3, 0.4, 0.0, 0.2, 0.1, 0.6, 0.3, 0.0], rtol=1e-15)
    for t, f in enumerate((colour, contrast, texture)):
        np.testing.assert_array_equal(type_features(d.reshape(2, 15), t), f.reshape(2, -1))


def _assert_counts_are_the_tokens(m: WordTopicModel) -> None:
    """The word-topic counts are the remembered tokens' responsibilities summed, word by word (np.add.at's)."""
    n_wk = np.zeros_like(m.n_wk)
    for key, words in m._words.items():
        for t in range(words.shape[1]):
            rows = words[:, t] >= 0
            np.add.at(n_wk, words[rows, t], m._gamma[key][rows])
    np.testing.assert_allclose(m.n_wk, n_wk, rtol=0, atol=1e-9)


def test_the_compiled_cvb0_sweeps_are_the_numpy_sweeps():
    """The study's compiled CVB0 (vehicle/perception_words_kernel.py) makes numpy's operations in numpy's
    order, through births, deaths, forgetting, re-descriptions, requantised types and three word types of
    different sizes; K = 10 and 19 take
    numpy's pairwise sum past its 8-term block (K < 8 is a plain loop). With this machine's numpy the two
    are equal bit for bit; the test allows 1e-12, as another numpy may order a row's sum otherwise."""
    for k in (3, 10, 19):
        models = []
        for implementation in ("numpy", "compiled"):
            rng = np.random.default_rng(k)
            config = PerceptionConfig(model="words", n_topics=k, implementation=implementation, birth_tokens=8.0)
            m = WordTopicModel(config, (5, 9, 7))
            for key in range(40):
                words = np.full((30, 3), -1)  # one word per token, of a random type
                ty = rng.integers(0, 3, 30)
                third = key // 10 % 3  # every 10 images the words move to another third of each vocabulary
                local = (third * m.vocab[ty]) // 3 + rng.integers(0, 100, 30) % np.maximum(m.vocab[ty] // 3, 1)
                words[np.arange(30), ty] = m.offset[ty] + local
                m.add(key, (key % 7, key // 7), words)
                if key % 3 == 0:
                    m.refresh(key // 2)
                if key % 5 == 4:  # a re-description: an earlier image's words, shuffled
                    m.set_words(key - 2, rng.permutation(m._words[key - 2]))
                if key % 10 == 9:  # a refined vocabulary: one type's words of the last images again
                    t = key // 10 % 3
                    keys = [j for j in range(key - 5, key) if j in m._words]
                    ids = [m.offset[t] + rng.integers(0, m.vocab[t], (m._words[j][:, t] >= 0).sum()) for j in keys]
                    m.requantise(t, keys, ids)
                if key >= 30:
                    m.remove(key - 30)
            models.append(m)
        for m in models:
            _assert_counts_are_the_tokens(m)
        a, b = models
        assert a.n_births == b.n_births and a.n_births > 1
        close = {"rtol": 0, "atol": 1e-12}
        np.testing.assert_allclose(a.n_wk, b.n_wk, **close)
        np.testing.assert_allclose(a.n_tk, b.n_tk, **close)
        for key in a._gamma:
            np.testing.assert_allclose(a._gamma[key], b._gamma[key], **close)
            np.testing.assert_allclose(a.z(key), b.z(key), **close)


def test_patch_tokens_take_the_numpy_path_in_both_implementations():
    """A token with a word of every type (token="patch") has no one-word index, so the compiled model runs
    numpy's inference for it: the two implementations give the same z, to round-off."""
    models = []
    for implementation in ("numpy", "compiled"):
        rng = np.random.default_rng(4)
        m = WordTopicModel(PerceptionConfig(model="words", n_topics=4, implementation=implementation), (5, 6, 7))
        for key in range(12):
            lo = (key % 2) * 2  # two textures: the low or the high words of each type
            words = np.stack([m.offset[t] + lo + rng.integers(0, 3, 20) for t in range(3)], -1)
            m.add(key, (key, 0), words)
        assert all(m._single[k] is None for k in m._words)
        models.append(m)
    for key in models[0]._words:
        np.testing.assert_allclose(models[0].z(key), models[1].z(key), rtol=0, atol=1e-12)


def test_a_re_description_that_moves_tokens_between_types_re_finds_their_rows():
    """A refinement re-quantises one type's tokens by their rows, which the model keeps between refinements;
    after a re-description that changes which tokens have which type, the next one must use the new rows
    (the counts stay the tokens' sums, in both implementations alike)."""
    for implementation in ("numpy", "compiled"):
        rng = np.random.default_rng(2)
        m = WordTopicModel(PerceptionConfig(model="words", n_topics=4, implementation=implementation), (5, 6, 7))

        def one_word_tokens(types):
            words = np.full((len(types), 3), -1)
            words[np.arange(len(types)), types] = m.offset[types] + rng.integers(0, 5, len(types))
            return words

        for key in range(6):
            m.add(key, (key, 0), one_word_tokens(np.repeat([0, 1, 2], 10)))
        m.requantise(2, [3], [m.offset[2] + rng.integers(0, 7, 10)])  # rows of type 2 found and kept
        m.set_words(3, one_word_tokens(np.repeat([2, 1, 0], 10)))  # the types move to other rows
        m.requantise(2, [3], [m.offset[2] + rng.integers(0, 7, 10)])
        assert (m._words[3][:10, 2] >= m.offset[2]).all() and (m._words[3][20:, 2] == -1).all()
        _assert_counts_are_the_tokens(m)


def test_the_compiled_inference_reports_a_dead_topic_as_numpy_finds_one():
    """The compiled inference frees topics only when it reports one dead (an active topic with under half a
    token in every word type); the report must be numpy's test of the counts, case by case."""
    from corobot.vehicle.perception_words_kernel import infer_image

    rng = np.random.default_rng(7)
    seen = set()
    for _ in range(200):
        k, types = 6, 3
        n_tk = rng.choice([0.1, 0.4, 0.6, 5.0], size=(types, k))
        active = rng.random(k) < 0.7
        g = np.zeros((4, k))
        wid, ty = np.zeros(4, dtype=np.int64), np.zeros(4, dtype=np.int64)
        args = (np.zeros((3, k)), n_tk, wid, ty, np.full(4, 0.3), g, np.zeros((0, k)), active.copy())
        *_, dead = infer_image(*args, 0.5, 1.0, 1.0, 30.0, 0.1, 0)  # no sweep: the counts stay as drawn
        expected = bool((active & (n_tk.max(0) < 0.5)).any())
        assert dead == expected, (n_tk, active)
        seen.add(expected)
    assert seen == {True, False}


def test_a_refined_vocabulary_s_words_and_counts_are_its_nearest_words():
    """After refinements past the last rebuild, every remembered patch of the refined type reads as a
    nearest word of that codebook (in both token layouts), and the counts are the tokens' responsibilities
    summed (np.add.at's). The words a caller passed in are not written over."""
    from scipy.spatial.distance import cdist

    from corobot.vehicle.perception_words import type_features

    for token in ("word", "patch"):
        config = PerceptionConfig(
            model="words", canonical_px=16, stride_px=2, vocab_size=8, refine_every=5, rebuild_until=10, token=token
        )
        p = WordsPerception(config)
        for cell, img in _tiles(25, seed=4):  # rebuilds at 5 and 10, refinements of each type at 15, 20, 25
            assert p.observe(img, cell=cell) == ((p.n_images % 5) == 0)
        t = (25 // 5) % 3  # the type refined last, at the last image: its codebook has not moved since
        m = p.topics
        for key, f in zip(p._keys, p._features):
            words = m._words[key][:, t]
            # each patch's word is a nearest centre of the refined codebook: to 1e-9, as another CPU's BLAS
            # may round a near-tie the other way in a matrix of another height
            d = cdist(type_features(f, t), p.codebooks[t].centres_, "sqeuclidean")
            chosen = words[words >= 0] - m.offset[t]
            assert (d[np.arange(len(d)), chosen] - d.min(1)).max() < 1e-9
            if m._single[key] is not None:
                np.testing.assert_array_equal(m._single[key][0], m._words[key].max(1))
        _assert_counts_are_the_tokens(m)

    model = WordTopicModel(PerceptionConfig(model="words", n_topics=3), (4, 4, 4))
    mine = np.array([[0, 4, 8], [1, 5, 9]])
    model.add(0, (0, 0), mine)
    model.requantise(1, [0], np.array([[7, 6]]))
    np.testing.assert_array_equal(mine, [[0, 4, 8], [1, 5, 9]])
    np.testing.assert_array_equal(model._words[0], [[0, 7, 8], [1, 6, 9]])
    model.set_words(0, [[2, -1, 10], [-1, 5, -1]])  # another layout: type 1 only in the second token now
    model.requantise(1, [0], np.array([[4]]))
    np.testing.assert_array_equal(model._words[0], [[2, -1, 10], [-1, 4, -1]])


def test_the_study_s_compiled_path_gives_the_vehicle_s_z():
    """numba's descriptors and codebook steps agree with numpy's to round-off, and the words they give
    are the same ids here, so the topics agree to round-off too (1e-9 absolute)."""
    out = []
    for implementation in ("numpy", "compiled"):
        config = PerceptionConfig(
            model="words", canonical_px=16, stride_px=2, vocab_size=8, refine_every=5, implementation=implementation
        )
        p = make_perception(config)
        for cell, img in _tiles(23, seed=3):
            p.observe(img, cell=cell)
        out.append(p.z_recent())
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=1e-9)


def test_vehicle_flag_selects_the_words_model():
    import argparse

    from corobot.vehicle import cli

    area = ["--area", "20x20", "--cell-size-m", "2"]

    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    assert cli.config_from_args(p.parse_args([*area, "--perception", "kmeans"])).perception.model == "kmeans"
    assert cli.config_from_args(p.parse_args(area)).perception.model == "words"


def test_the_words_model_onboard_imports_no_heavy_library():
    """As tests/unit/test_vehicle_footprint.py for the default model: the numpy path of the words model (45
    images: k-means++ seeding, rebuilds at 10, 20 and 40 images, refinements) loads none of them."""
    import json
    import subprocess
    import sys

    code = """
import json, sys, numpy as np
from corobot.vehicle.observation import LearnedObservationModel
from corobot.vehicle.perception import PerceptionConfig
m = LearnedObservationModel((30, 30), PerceptionConfig(model="words"))
rng = np.random.default_rng(0)
for i in range(45):
    m.observe((i % 30, i // 30), rng.integers(0, 255, (128, 128, 3), dtype=np.uint8))
print(json.dumps([h for h in ("sklearn", "numba", "llvmlite", "scipy", "skimage") if h in sys.modules]))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_the_first_image_always_founds_a_topic():
    """Even an image with fewer tokens than birth_tokens: there is no other topic to put them in."""
    model = WordTopicModel(_config(birth_tokens=100.0), (V,))
    _add(model, 0, (0, 0), np.arange(8))
    assert int(model.active.sum()) == 1
    z = model.z(0)
    assert bool(model.active[int(z.argmax())])


def test_z_of_every_image_at_once_is_each_image_s_z():
    """z_recent's one-pass neighbour means are z's, image by image (neighbours at 1 cell: (i, 0) rows)."""
    config = PerceptionConfig(model="words", canonical_px=16, stride_px=2, vocab_size=8, refine_every=5)
    p = make_perception(config)
    for cell, img in _tiles(17, seed=4):
        p.observe(img, cell=cell)
    assert any(p.topics.neighbours(k) for k in p._keys)
    one_by_one = np.stack([p.topics.z(k) for k in p._keys])
    np.testing.assert_allclose(p.z_recent(), one_by_one, rtol=0, atol=1e-12)


def test_forgetting_leaves_no_neighbour_list_holding_a_forgotten_image():
    """Neighbour lists are capped one by one, so an image can keep a neighbour whose own list dropped it;
    forgetting that neighbour must still take it out of every list (it once stayed, and the next z of the
    image holding it raised KeyError: the vehicle stopped when its memory first filled)."""
    for seed in range(20):
        rng = np.random.default_rng(seed)
        cap, memory = int(rng.integers(1, 4)), int(rng.integers(3, 10))
        config = PerceptionConfig(model="words", n_topics=5, max_neighbours=cap, birth_tokens=2.0, cvb_iter=1)
        m = WordTopicModel(config, (6,))
        for key in range(40):
            m.add(key, tuple(rng.integers(0, 3, 2)), rng.integers(0, 6, (5, 1)))
            if key >= memory:
                m.remove(key - memory)
            for k in m._words:
                assert set(m.neighbours(k)) <= set(m._words) - {k}, (seed, key, k)
                assert np.isclose(m.z(k).sum(), 1.0)


def test_the_words_perception_keeps_observing_once_its_memory_is_full():
    """End to end: a small memory (12 images) over a 3 x 3 patch of cells, so images share neighbourhoods
    and the oldest are forgotten every step; z of every remembered image stays a distribution."""
    config = PerceptionConfig(
        model="words", canonical_px=16, stride_px=2, vocab_size=8, refine_every=5, max_images=12, max_neighbours=2
    )
    p = make_perception(config)
    rng = np.random.default_rng(0)
    for i in range(40):
        p.observe(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8), cell=(i % 3, i // 3 % 3))
    z = p.z_recent()
    assert z.shape[0] == 12 and np.allclose(z.sum(1), 1.0)


def test_forgotten_images_stay_in_the_map_as_one_sum_a_cell():
    """Past the memory, each forgotten image's z stays at its cell: kept as a sum per cell (bounded however
    long the mission), the rebuilt map equals one built from every forgotten (cell, z) in order."""
    from corobot.vehicle.observation import LearnedObservationModel
    from corobot.vehicle.spatial import SpatialTopicModel

    config = PerceptionConfig(
        model="words", canonical_px=16, stride_px=2, vocab_size=8, refine_every=5, max_images=12, max_neighbours=2
    )
    model = LearnedObservationModel((4, 4), config)
    rng = np.random.default_rng(1)
    forgotten = []
    for i in range(60):
        cell = (int(rng.integers(0, 4)), int(rng.integers(0, 2)))  # revisits: several images a cell
        if model.perception.memory_full:
            forgotten.append((model._recent_cells[0], model.perception.z_oldest()))
        model.observe(cell, rng.integers(0, 255, (32, 32, 3), dtype=np.uint8))
    assert len(forgotten) == 48 and model._frozen_sum.shape == (16, model.n_topics)
    np.testing.assert_array_equal(model._frozen_count, np.bincount([c for c, _ in forgotten], minlength=16))
    model._reread()
    oracle = SpatialTopicModel((4, 4), model.n_topics, model.spatial.config)
    oracle.add_many(np.array([c for c, _ in forgotten]), np.stack([z for _, z in forgotten]))
    oracle.add_many(np.fromiter(model._recent_cells, dtype=np.intp), model.perception.z_recent())
    oracle.rebuild()
    np.testing.assert_allclose(model.spatial.update(), oracle.update(), rtol=0, atol=1e-12)
