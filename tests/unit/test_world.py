"""Unit tests for sim.world.maps: validation, Voronoi maps, interest worlds."""

from __future__ import annotations

import numpy as np
import pytest

from corobot.shared.errors import MapError
from corobot.sim.world.maps import (
    TopicMap,
    World,
    make_world,
    random_interest_profile,
    validate_topic_map,
    voronoi_topic_map,
)


def uniform_z(nx=4, ny=5, d=3):
    return np.full((nx, ny, d), 1.0 / d)


# --- validation -----------------------------------------------------------------


def test_validate_returns_float64_copy():
    z = uniform_z().astype(np.float32)
    out = validate_topic_map(z)
    assert out.dtype == np.float64 and out.shape == (4, 5, 3)
    assert out is not z


@pytest.mark.parametrize(
    "z, needle",
    [
        (np.full((4, 5), 0.5), "3-D"),
        (np.full((1, 5, 2), 0.5), "at least 2x2"),
        (np.ones((4, 5, 1)), "at least 2 topics"),
        ([["a"]], "not a numeric array"),
    ],
)
def test_validate_shape_errors(z, needle):
    with pytest.raises(MapError, match=needle):
        validate_topic_map(z)


def test_validate_nan_names_cell():
    z = uniform_z()
    z[2, 3, 1] = np.nan
    with pytest.raises(MapError, match=r"non-finite.*cell \(2, 3\) topic 1"):
        validate_topic_map(z, what="my map")


def test_validate_inf_names_cell():
    z = uniform_z()
    z[0, 1, 0] = np.inf
    with pytest.raises(MapError, match=r"cell \(0, 1\)"):
        validate_topic_map(z)


def test_validate_negative_names_cell():
    z = np.zeros((3, 3, 2))
    z[..., 0] = 1.0
    z[1, 2] = [1.5, -0.5]
    with pytest.raises(MapError, match=r"negative.*cell \(1, 2\) topic 1: -0.5"):
        validate_topic_map(z)


def test_validate_not_summing_names_cell_and_sum():
    z = uniform_z()
    z[3, 4, 0] += 0.01
    with pytest.raises(MapError, match=r"do not sum to 1.*cell \(3, 4\) with sum 1.01"):
        validate_topic_map(z)


def test_validate_tolerates_rounding():
    z = uniform_z()
    z[0, 0, 0] += 5e-7
    validate_topic_map(z)


def test_what_appears_in_message():
    with pytest.raises(MapError, match="^seabed: "):
        validate_topic_map(np.ones((3, 3)), what="seabed")


# --- TopicMap --------------------------------------------------------------------


def test_topic_map_properties_and_readonly():
    z = np.random.default_rng(0).dirichlet(np.ones(3), size=(4, 5))
    m = TopicMap(z, name="t")
    assert m.shape == (4, 5) and m.n_topics == 3
    flat = m.flat()
    assert flat.shape == (20, 3)
    assert np.array_equal(flat[2 * 5 + 3], z[2, 3])  # row = ix*ny + iy
    assert np.shares_memory(flat, m.z)
    with pytest.raises(ValueError):
        m.z[0, 0, 0] = 1.0
    with pytest.raises(ValueError):
        flat[0, 0] = 1.0
    z[0, 0] = [1, 0, 0]  # caller's array is copied, not aliased
    assert not np.array_equal(m.z[0, 0], [1, 0, 0])


def test_topic_map_rejects_bad_input_with_name():
    with pytest.raises(MapError, match="'bad'"):
        TopicMap(np.ones((3, 3, 2)), name="bad")


# --- Voronoi maps ----------------------------------------------------------------


def test_voronoi_shape_and_normalised():
    m = voronoi_topic_map(0, size=(40, 30), n_topics=5, n_regions=10)
    assert m.z.shape == (40, 30, 5)
    np.testing.assert_allclose(m.z.sum(axis=2), 1.0, atol=1e-12)
    assert (m.z >= 0).all()


def test_voronoi_default_is_paper_size():
    m = voronoi_topic_map(3)
    assert m.shape == (100, 100) and m.n_topics == 8


def test_voronoi_deterministic_and_seed_dependent():
    a = voronoi_topic_map(7, size=(30, 30))
    b = voronoi_topic_map(7, size=(30, 30))
    c = voronoi_topic_map(8, size=(30, 30))
    assert np.array_equal(a.z, b.z)
    assert not np.allclose(a.z, c.z)


def test_voronoi_concentration_higher_at_seeds_than_boundaries():
    # Reproduce the seed points from the same stream to know where centres are.
    seed, size, n_regions = 11, (60, 60), 12
    m = voronoi_topic_map(seed, size=size, n_regions=n_regions, n_topics=8)
    rng = np.random.default_rng(seed)
    seeds = rng.random((n_regions, 2)) * np.array(size)
    conc = m.z.max(axis=2)
    at_seeds = conc[seeds[:, 0].astype(int), seeds[:, 1].astype(int)]
    # Boundary cells: nearest and second-nearest seeds almost equidistant.
    cx, cy = np.meshgrid(np.arange(60) + 0.5, np.arange(60) + 0.5, indexing="ij")
    d = np.hypot(cx[..., None] - seeds[:, 0], cy[..., None] - seeds[:, 1])
    d.sort(axis=2)
    boundary = (d[..., 1] - d[..., 0]) < 1.0
    assert boundary.sum() > 50
    assert np.median(at_seeds) > 0.95
    assert conc[boundary].mean() < np.median(at_seeds) - 0.2
    # Concentration varies smoothly: neighbours differ by much less than the range.
    assert np.abs(np.diff(conc, axis=0)).max() < 0.5


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"size": (1, 10)}, "size"),
        ({"n_topics": 1}, "n_topics"),
        ({"n_regions": 0}, "n_regions"),
        ({"smoothing_cells": 0.0}, "smoothing_cells"),
    ],
)
def test_voronoi_rejects_bad_parameters(kwargs, needle):
    with pytest.raises(MapError, match=needle):
        voronoi_topic_map(0, **kwargs)


# --- interest worlds -------------------------------------------------------------


def test_random_profile_range():
    p = random_interest_profile(np.random.default_rng(0), 1000)
    assert p.shape == (1000,) and p.min() >= 0 and p.max() <= 1
    assert 0.45 < p.mean() < 0.55


def test_make_world_matches_bernoulli_rate():
    m = voronoi_topic_map(1)
    w = make_world(m, seed=5)
    rate = w.interest_probability
    assert w.interest.dtype == np.bool_ and w.interest.shape == (100, 100)
    np.testing.assert_allclose(rate, m.z @ w.profile)
    # 10 000 Bernoulli draws: total count within 5 standard deviations.
    expected, sd = rate.sum(), np.sqrt((rate * (1 - rate)).sum())
    assert abs(w.interest.sum() - expected) < 5 * sd
    # Calibration by rate bin: high-rate cells are interesting more often.
    lo, hi = rate < 0.3, rate > 0.7
    if lo.sum() > 200 and hi.sum() > 200:
        assert w.interest[hi].mean() > w.interest[lo].mean() + 0.3


def test_make_world_deterministic_and_readonly():
    m = voronoi_topic_map(2, size=(20, 20))
    a, b, c = make_world(m, 3), make_world(m, 3), make_world(m, 4)
    assert np.array_equal(a.interest, b.interest) and np.array_equal(a.profile, b.profile)
    assert not np.array_equal(a.profile, c.profile)
    with pytest.raises(ValueError):
        a.interest[0, 0] = True
    with pytest.raises(ValueError):
        a.profile[0] = 0.0


def test_explicit_profile_reuses_interest_stream():
    m = voronoi_topic_map(2, size=(20, 20))
    a = make_world(m, 3)
    b = make_world(m, 3, profile=a.profile)
    assert np.array_equal(a.interest, b.interest)


def test_extreme_profiles():
    m = voronoi_topic_map(2, size=(20, 20), n_topics=4)
    assert not make_world(m, 0, profile=np.zeros(4)).interest.any()
    assert make_world(m, 0, profile=np.ones(4)).interest.all()


@pytest.mark.parametrize(
    "profile, needle",
    [(np.ones(3) * 0.5, r"shape \(4,\)"), ([0.1, 0.2, 1.5, 0.0], "topic 2 is 1.5"), ([0, np.nan, 0, 0], "non-finite")],
)
def test_make_world_rejects_bad_profile(profile, needle):
    m = voronoi_topic_map(2, size=(10, 10), n_topics=4, n_regions=4)
    with pytest.raises(MapError, match=needle):
        make_world(m, 0, profile=profile)


def test_world_rejects_wrong_interest_shape():
    m = voronoi_topic_map(2, size=(10, 10), n_topics=4, n_regions=4)
    with pytest.raises(MapError, match="interest map"):
        World(topic_map=m, profile=np.full(4, 0.5), interest=np.zeros((5, 5), bool))


# --- interest priors (world regimes) ----------------------------------------------

from corobot.sim.world.maps import InterestPrior, parse_interest_prior  # noqa: E402


def test_default_prior_draws_the_profile_it_always_drew():
    # the uniform prior must consume the generator exactly as rng.random(d) did before priors existed
    m = voronoi_topic_map(11, size=(20, 20), n_topics=5)
    old = np.random.default_rng(np.random.SeedSequence(11).spawn(2)[0]).random(5)
    assert np.array_equal(make_world(m, 11).profile, old)
    assert np.array_equal(make_world(m, 11, prior="uniform").interest, make_world(m, 11).interest)


@pytest.mark.parametrize(
    "spec, kind, params",
    [
        ("uniform", "uniform", ()),
        ("khot:2", "khot", (2.0,)),
        ("Bernoulli:0.25", "bernoulli", (0.25,)),
        ("beta:0.5,2", "beta", (0.5, 2.0)),
        ("fixed:0,1,0.5", "fixed", (0.0, 1.0, 0.5)),
    ],
)
def test_prior_specs_parse_and_print_canonically(spec, kind, params):
    prior = parse_interest_prior(spec)
    assert (prior.kind, prior.params) == (kind, params)
    assert parse_interest_prior(str(prior)) == prior  # the canonical text reads back as the same prior


@pytest.mark.parametrize(
    "spec, needle",
    [
        ("gauss", "unknown kind"),
        ("khot", "expected khot:K"),
        ("khot:1.5", "whole number"),
        ("khot:0", "whole number"),
        ("bernoulli:2", "probability"),
        ("beta:1,0", "> 0"),
        ("beta:1", "expected beta:A,B"),
        ("fixed:0.5", "one probability"),
        ("fixed:0.2,1.5", "probability"),
        ("khot:x", "numbers"),
        ("beta:nan,1", "finite"),
        ("uniform:3", "expected uniform"),
    ],
)
def test_bad_prior_specs_say_what_is_wrong(spec, needle):
    with pytest.raises(MapError, match=needle):
        parse_interest_prior(spec)


def test_prior_that_does_not_fit_the_map_is_refused():
    m = voronoi_topic_map(0, size=(10, 10), n_topics=3)
    with pytest.raises(MapError, match=r"K must be in \[1, 3\]"):
        make_world(m, 0, prior="khot:4")
    with pytest.raises(MapError, match="2 probabilities for a 3-topic map"):
        make_world(m, 0, prior="fixed:0.1,0.2")


def test_khot_marks_exactly_k_topics_and_varies_with_the_seed():
    m = voronoi_topic_map(0, size=(10, 10), n_topics=8)
    profiles = [make_world(m, s, prior="khot:2").profile for s in range(40)]
    assert all(sorted(p) == [0.0] * 6 + [1.0] * 2 for p in profiles)
    chosen = {tuple(np.flatnonzero(p)) for p in profiles}
    assert len(chosen) > 10  # 28 possible pairs: the choice is random, not fixed
    counts = np.sum(profiles, axis=0)
    assert counts.min() > 0  # every topic is chosen sometimes


def test_bernoulli_frequency_and_pure_topics_follow_the_profile():
    rng = np.random.default_rng(3)
    draws = np.array([parse_interest_prior("bernoulli:0.25").draw(rng, 8) for _ in range(4000)])
    assert set(np.unique(draws)) <= {0.0, 1.0}
    # 32000 Bernoulli(0.25) draws: SD of the mean 0.0024, so 0.25 +- 0.01 is over 4 SD
    assert abs(draws.mean() - 0.25) < 0.01
    # a pure cell of an uninteresting topic is never interesting, of an interesting one always
    z = np.zeros((6, 6, 2))
    z[:3, :, 0] = 1
    z[3:, :, 1] = 1
    w = make_world(TopicMap(z), 0, prior="fixed:0,1")
    assert not w.interest[:3].any() and w.interest[3:].all()


def test_beta_prior_mean_matches_a_over_a_plus_b():
    rng = np.random.default_rng(4)
    draws = np.array([InterestPrior(kind="beta", params=(0.5, 2.0)).draw(rng, 8) for _ in range(4000)])
    # Beta(0.5, 2): mean 0.2, SD 0.2138; over 32000 draws the mean's SD is 0.0012
    assert abs(draws.mean() - 0.2) < 0.006
    assert draws.min() >= 0 and draws.max() <= 1


def test_regions_and_smoothing_shape_the_map():
    few = voronoi_topic_map(2, size=(40, 40), n_topics=8, n_regions=4, smoothing_cells=3.0)
    many = voronoi_topic_map(2, size=(40, 40), n_topics=8, n_regions=100, smoothing_cells=3.0)
    # dominant-topic changes between neighbouring cells: more regions, more boundaries
    edges = lambda m: int((m.z.argmax(2)[1:] != m.z.argmax(2)[:-1]).sum())  # noqa: E731
    assert edges(many) > 3 * edges(few)
    sharp = voronoi_topic_map(2, size=(40, 40), n_regions=30, smoothing_cells=0.5)
    soft = voronoi_topic_map(2, size=(40, 40), n_regions=30, smoothing_cells=6.0)
    assert sharp.z.max(2).mean() > soft.z.max(2).mean() + 0.1  # wider mixing, less pure cells
