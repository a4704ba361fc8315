"""The spatial observation model (vehicle/spatial.py) against hand-computed kernel sums."""

import numpy as np
import pytest

from corobot.sim.study.experiment import StudyConfig
from corobot.vehicle.spatial import SpatialConfig, SpatialTopicModel

NX, NY, K = 30, 20, 3


def by_hand(observations, cell, config, prior_mean):
    """The module docstring's formula, one observation at a time, with explicit loops."""
    h = config.bandwidth_cells
    radius = int(config.truncate * h + 0.5)
    a = config.prior_strength * np.asarray(prior_mean, dtype=float)
    for (ox, oy), z in observations.items():
        dx, dy = cell[0] - ox, cell[1] - oy
        if abs(dx) <= radius and abs(dy) <= radius:
            a = a + np.exp(-(dx * dx + dy * dy) / (2 * h * h)) * np.asarray(z)
    return a / a.sum()


# the kernel predictor's tests say so: the default predictor is the nearest observation's
KERNEL = SpatialConfig(predictor="kernel")


def model_with(observations, config=KERNEL, incremental=True):
    m = SpatialTopicModel((NX, NY), K, config)
    for (ix, iy), z in observations.items():
        m.add(ix * NY + iy, np.asarray(z, dtype=float), smooth=incremental)
    if not incremental:
        m.rebuild()
    m.update()
    return m


OBS = {(5, 5): [1.0, 0.0, 0.0], (7, 6): [0.8, 0.2, 0.0], (20, 14): [0.0, 0.1, 0.9]}


def test_observed_cells_are_reproduced():
    m = model_with(OBS)
    for (ix, iy), z in OBS.items():
        np.testing.assert_allclose(m.mean_[ix * NY + iy], z)
        assert m.uncertainty()[ix * NY + iy] == 0.0


def test_far_from_data_the_prediction_is_uninformed():
    m = model_with({(2, 2): [1.0, 0.0, 0.0]})
    far = 28 * NY + 18
    np.testing.assert_allclose(m.mean_[far], np.full(K, 1 / K))
    assert m.uncertainty()[far] == 1.0
    empty = model_with({})
    np.testing.assert_allclose(empty.mean_, 1 / K)


@pytest.mark.parametrize("cell", [(6, 5), (9, 9), (12, 10), (19, 14), (4, 0)])
def test_unvisited_cells_match_the_hand_computed_kernel_posterior(cell):
    config = SpatialConfig(predictor="kernel", bandwidth_cells=3.0, prior_strength=0.7)
    m = model_with(OBS, config)
    expected = by_hand(OBS, cell, config, np.full(K, 1 / K))
    np.testing.assert_allclose(m.mean_[cell[0] * NY + cell[1]], expected, rtol=1e-9)


def test_incremental_updates_equal_a_rebuild_even_with_revisits():
    rng = np.random.default_rng(0)
    inc = SpatialTopicModel((NX, NY), K, KERNEL)
    batch = SpatialTopicModel((NX, NY), K, KERNEL)
    for _ in range(60):
        flat = int(rng.integers(0, 40))  # few cells: many revisits
        z = rng.dirichlet(np.ones(K))
        inc.add(flat, z)
        batch.add(flat, z, smooth=False)
    batch.rebuild()
    np.testing.assert_allclose(inc._smooth, batch._smooth, atol=1e-9)
    np.testing.assert_allclose(inc.update(), batch.update(), atol=1e-9)


def test_a_coarse_prior_map_is_learned_through_what_the_vehicle_sees():
    """Two survey classes (north / south half); the vehicle sees topic 0 in the north, 2 in the south."""
    classes = np.zeros((NX, NY, 2))
    classes[: NX // 2, :, 0] = 1
    classes[NX // 2 :, :, 1] = 1
    m = SpatialTopicModel((NX, NY), K, SpatialConfig(predictor="kernel", bandwidth_cells=1.0), prior_classes=classes)
    for iy in range(0, NY, 4):
        m.add(2 * NY + iy, np.array([0.9, 0.05, 0.05]))
        m.add((NX - 3) * NY + iy, np.array([0.05, 0.05, 0.9]))
    m.update()
    north_far, south_far = 10 * NY + 10, 20 * NY + 10  # > 3 bandwidths from every observation
    assert m.mean_[north_far].argmax() == 0 and m.mean_[south_far].argmax() == 2
    assert m.uncertainty()[north_far] == 1.0  # the prior informs the mean, not the evidence


def test_changed_cells_cover_exactly_the_kernel_window():
    m = SpatialTopicModel((NX, NY), K, SpatialConfig(predictor="kernel", bandwidth_cells=2.0, truncate=2.0))
    window = m.add(10 * NY + 10, np.array([1.0, 0.0, 0.0]))
    before = m.update().copy()
    changed = np.zeros(NX * NY, bool)
    changed[window] = True
    assert np.all(np.isclose(before[~changed], 1 / K))
    assert len(window) == (2 * 4 + 1) ** 2


def test_compiled_kernel_updates_and_the_batched_rebuild_are_the_numpy_code_bit_for_bit():
    """vehicle.spatial_kernel.bump against the numpy window update (adds, revisits, edges), and add_many +
    the box-limited rebuild against one add at a time + a rebuild of the whole grid."""
    from scipy.ndimage import correlate1d

    rng = np.random.default_rng(4)
    fast = SpatialTopicModel((NX, NY), K, SpatialConfig(predictor="kernel", bandwidth_cells=2.5), compiled=True)
    slow = SpatialTopicModel((NX, NY), K, SpatialConfig(predictor="kernel", bandwidth_cells=2.5))
    cells = np.r_[rng.integers(0, NX * NY, 40), [0, NX * NY - 1, 5, 5, 5]]  # corners and revisits
    zs = rng.dirichlet(np.ones(K), len(cells))
    for flat, z in zip(cells, zs):
        np.testing.assert_array_equal(fast.add(flat, z), slow.add(flat, z))
        assert fast._smooth.tobytes() == slow._smooth.tobytes()
    assert fast.update().tobytes() == slow.update().tobytes()
    batch = SpatialTopicModel((NX, NY), K, SpatialConfig(predictor="kernel", bandwidth_cells=2.5))
    batch.add_many(cells[5:15], zs[5:15])
    one = SpatialTopicModel((NX, NY), K, SpatialConfig(predictor="kernel", bandwidth_cells=2.5))
    for flat, z in zip(cells[5:15], zs[5:15]):
        one.add(flat, z, smooth=False)
    assert batch._sum.tobytes() == one._sum.tobytes() and batch._count.tobytes() == one._count.tobytes()
    batch.rebuild()
    whole = np.zeros((NX * NY, K + 1))  # the rebuild over the whole grid, as it was
    seen = one.observed
    whole[seen, :-1] = one._cell_z(np.flatnonzero(seen))
    whole[seen, -1] = 1.0
    whole = whole.reshape(NX, NY, -1)
    for axis in (0, 1):
        whole = correlate1d(whole, one._kernel, axis=axis, mode="constant")
    assert batch._smooth.tobytes() == whole.reshape(NX * NY, -1).tobytes()


# ----------------------------------------------------------- the nearest-observation predictor

NEAREST = SpatialConfig(predictor="nearest", reach_cells=3.0)


def nearest_by_hand(observations, cell, reach, prior_mean):
    """The module docstring's nearest formula with explicit loops: the closest observation (ties: the lowest
    flat index), its z weighted by exp(-d^2 / 2 r^2) against the prior mean."""
    best = min(observations, key=lambda o: ((cell[0] - o[0]) ** 2 + (cell[1] - o[1]) ** 2, o[0] * NY + o[1]))
    d2 = (cell[0] - best[0]) ** 2 + (cell[1] - best[1]) ** 2
    lam = np.exp(-d2 / (2 * reach * reach))
    return lam * np.asarray(observations[best]) + (1 - lam) * np.asarray(prior_mean)


@pytest.mark.parametrize("cell", [(6, 5), (6, 6), (9, 9), (12, 10), (19, 14), (4, 0), (29, 0)])
def test_nearest_predictor_matches_the_hand_computed_formula(cell):
    m = model_with(OBS, NEAREST)
    expected = nearest_by_hand(OBS, cell, 3.0, np.full(K, 1 / K))
    np.testing.assert_allclose(m.mean_[cell[0] * NY + cell[1]], expected, rtol=1e-12)


def test_nearest_predictor_keeps_a_boundary_sharp_where_the_kernel_blurs_it():
    """Two patches side by side, seen along a line across them: one cell off the line, next to the
    boundary, the nearest predictor says the patch it is in; the kernel's average is close to a mixture."""
    obs = {(10, y): ([1.0, 0.0, 0.0] if y < 10 else [0.0, 0.0, 1.0]) for y in range(4, 16)}
    cell = 11 * NY + 9  # in topic 0's patch, beside the boundary at y = 9.5
    near, kernel = model_with(obs, NEAREST).mean_[cell], model_with(obs).mean_[cell]
    assert near[0] > 0.8 and near[2] < 0.1
    assert kernel[0] < 0.6 and kernel[2] > 0.3


def test_nearest_ties_do_not_depend_on_the_order_of_observation_and_a_rebuild_agrees():
    rng = np.random.default_rng(3)
    cells = rng.choice(NX * NY, size=50, replace=False)
    zs = rng.dirichlet(np.ones(K), size=50)
    forward = SpatialTopicModel((NX, NY), K, NEAREST)
    backward = SpatialTopicModel((NX, NY), K, NEAREST)
    batch = SpatialTopicModel((NX, NY), K, NEAREST)
    for c, z in zip(cells, zs):
        forward.update(forward.add(int(c), z))  # incremental: only the cells add() says changed
    for c, z in zip(cells[::-1], zs[::-1]):
        backward.add(int(c), z)
    batch.add_many(cells, zs)
    batch.rebuild()
    np.testing.assert_array_equal(forward._near, backward._near)
    np.testing.assert_array_equal(forward._near, batch._near)
    np.testing.assert_allclose(forward.mean_, batch.update(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(backward.update(), batch.mean_, rtol=0, atol=1e-12)


def test_nearest_changed_cells_include_every_cell_whose_nearest_observation_moved():
    m = SpatialTopicModel((NX, NY), K, NEAREST)
    m.update(m.add(0, np.array([1.0, 0.0, 0.0])))  # the only observation: every cell's nearest
    before = m.mean_.copy()
    changed = m.add(0, np.array([0.0, 1.0, 0.0]))  # a revisit moves cell 0's mean
    m.update(changed)
    full = SpatialTopicModel((NX, NY), K, NEAREST)
    full.add_many(np.array([0, 0]), np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    full.rebuild()
    np.testing.assert_allclose(m.mean_, full.update(), atol=1e-12)
    assert len(changed) == NX * NY and not np.allclose(before, m.mean_)


def test_spatial_config_names_a_bad_predictor_or_reach():
    from corobot.shared.errors import ConfigError

    with pytest.raises(ConfigError, match="spatial.predictor"):
        SpatialConfig(predictor="kriging").validate()
    with pytest.raises(ConfigError, match="reach_cells"):
        SpatialConfig(predictor="nearest", reach_cells=0.0).validate()


def test_a_cell_halfway_between_two_observations_takes_the_lower_flat_index():
    obs = {(10, 9): [0.0, 0.0, 1.0], (10, 5): [1.0, 0.0, 0.0]}  # (10, 7) is 2 cells from both
    for incremental in (True, False):
        m = model_with(obs, NEAREST, incremental=incremental)
        lam = np.exp(-4 / (2 * 3.0**2))
        np.testing.assert_allclose(m.mean_[10 * NY + 7], lam * np.array([1.0, 0, 0]) + (1 - lam) / K, rtol=1e-12)


def test_experiment_flags_choose_the_predictor_for_the_seen_and_learned_missions():
    import argparse

    from corobot.shared.errors import ConfigError
    from corobot.sim.study import experiment_cli
    from corobot.sim.study.experiment import mission_config

    p = argparse.ArgumentParser()
    experiment_cli.add_arguments(p)
    config = experiment_cli.study_config(
        p.parse_args(["--observation", "oracle,seen", "--spatial-predictor", "nearest", "--reach-cells", "5"])
    )
    spatial = mission_config(config, "regret", 5, observation="seen").spatial
    assert (spatial.predictor, spatial.reach_cells) == ("nearest", 5.0)
    kernel = experiment_cli.study_config(p.parse_args(["--observation", "seen", "--spatial-predictor", "kernel"]))
    assert mission_config(kernel, "regret", 5, observation="seen").spatial.predictor == "kernel"
    assert "spatial-predictor=kernel" in str(experiment_cli.default_out(kernel, full=False))  # not the default
    default = experiment_cli.study_config(p.parse_args(["--observation", "seen"]))
    assert mission_config(default, "regret", 5, observation="seen").spatial == SpatialConfig()
    assert SpatialConfig().predictor == "nearest"
    with pytest.raises(ConfigError, match="reach_cells"):
        experiment_cli.study_config(p.parse_args(["--spatial-predictor", "nearest", "--reach-cells", "-1"]))


def test_vehicle_flags_and_config_table_choose_the_predictor(tmp_path):
    import argparse

    from corobot.shared.errors import ConfigError
    from corobot.vehicle import cli

    area = ["--area", "20x20", "--cell-size-m", "2"]
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    flags = cli.config_from_args(p.parse_args([*area, "--spatial-predictor", "kernel", "--reach-cells", "4"]))
    assert (flags.spatial.predictor, flags.spatial.reach_cells) == ("kernel", 4.0)
    toml = tmp_path / "vehicle.toml"
    toml.write_text('[spatial]\npredictor = "kernel"\n')
    assert cli.config_from_args(p.parse_args([*area, "--config", str(toml)])).spatial.predictor == "kernel"
    default = cli.config_from_args(p.parse_args(area))
    assert (default.spatial.predictor, default.perception.model) == ("nearest", "words")
    toml.write_text('[spatial]\npredictor = "splines"\n')
    with pytest.raises(ConfigError, match="spatial.predictor"):
        cli.config_from_args(p.parse_args([*area, "--config", str(toml)]))


def test_nearest_cells_survive_a_reset_and_follow_a_smaller_observed_set():
    """reset() + the same cells again (a learned model re-reading its images) keeps the nearest cells; a
    rebuild over fewer cells than before recomputes them as a fresh model would."""
    rng = np.random.default_rng(5)
    cells = rng.choice(NX * NY, size=30, replace=False)
    zs = rng.dirichlet(np.ones(K), size=30)
    m = SpatialTopicModel((NX, NY), K, NEAREST)
    for c, z in zip(cells, zs):
        m.add(int(c), z)
    for subset in (slice(None), slice(0, 12)):
        m.reset()
        m.add_many(cells[subset], zs[subset][::-1])  # other z at the same cells
        m.rebuild()
        fresh = SpatialTopicModel((NX, NY), K, NEAREST)
        fresh.add_many(cells[subset], zs[subset][::-1])
        fresh.rebuild()
        np.testing.assert_array_equal(m._near, fresh._near)
        np.testing.assert_allclose(m.update(), fresh.update(), rtol=0, atol=1e-12)


def test_a_study_summary_names_the_spatial_model_and_perception_of_the_modes_that_use_them():
    from corobot.sim.study.summary import _protocol_line

    base = {"n_maps": 3, "observations": ["oracle", "seen"], "spatial_predictor": "kernel", "reach_cells": 8.0}
    line = _protocol_line(base)
    assert "spatial_predictor: kernel" in line and "reach_cells" not in line  # the kernel has no reach
    assert "perception" not in line  # seen mode does not see
    line = _protocol_line({**base, "spatial_predictor": "nearest", "reach_cells": 5.0})
    assert "spatial_predictor: nearest" in line and "reach_cells: 5" in line
    oracle_only = _protocol_line({**base, "observations": ["oracle"], "spatial_predictor": "nearest"})
    assert "spatial" not in oracle_only and "perception" not in oracle_only  # the oracle uses neither
    learned = _protocol_line({"n_maps": 3, "observations": ["oracle", "learned"], "perception": "words"})
    assert "perception: words" in learned


def test_a_study_json_without_the_fields_reads_as_what_it_ran_with_before_the_defaults_changed(tmp_path):
    """The published studies' study.json files predate the words/nearest defaults; they ran with k-means and
    the kernel, and are captioned, summarised and resumed as such."""
    from corobot.sim.study.experiment import StudyConfig, protocol_field
    from corobot.sim.study.plots import protocol_text
    from corobot.sim.study.summary import _protocol_line

    assert (StudyConfig().perception, StudyConfig().spatial_predictor) == ("words", "nearest")
    old = {"n_maps": 3, "observations": ["oracle", "seen", "learned"]}
    assert protocol_field(old, "perception") == "kmeans" and protocol_field(old, "spatial_predictor") == "kernel"
    assert protocol_field(old, "reach_cells") == StudyConfig().reach_cells  # a field that kept its default
    assert "perception: kmeans" in _protocol_line(old) and "spatial_predictor: kernel" in _protocol_line(old)
    records = [{"kind": "rollout", "experiment": "voronoi", "map": 0, "observation": "learned"}]
    caption = protocol_text(old, "voronoi", records)
    assert "spatial kernel" in caption and "perception kmeans" in caption
    new = {**old, "perception": "words", "spatial_predictor": "nearest", "reach_cells": 8.0}
    caption = protocol_text(new, "voronoi", records)
    assert "spatial nearest (reach 8)" in caption and "perception words" in caption
    odd = protocol_text({**new, "reach_cells": "eight"}, "voronoi", records)  # a hand-edited study.json
    assert "spatial nearest (reach eight)" in odd
    unknown = protocol_text({}, "voronoi", records)  # no study.json: nothing is said of either
    assert "spatial" not in unknown and "perception" not in unknown and "spatial" not in _protocol_line({})


def test_resuming_a_study_made_before_the_defaults_changed_needs_its_settings(tmp_path):
    """A study.json without perception/spatial_predictor ran with k-means and the kernel: resuming it with
    today's defaults would mix two protocols in one folder, so it is refused, naming what it ran with; with
    its own settings it goes. An oracle-only study uses neither, so it resumes under any (the paper's)."""
    import dataclasses
    import json

    from corobot.shared.errors import ConfigError
    from corobot.sim.study.experiment import _check_protocol, _protocol

    modes = ("oracle", "seen", "learned")
    legacy = StudyConfig(observations=modes, perception="kmeans", spatial_predictor="kernel")
    for folder, config in (("learned", legacy), ("oracle", dataclasses.replace(legacy, observations=("oracle",)))):
        saved = {k: v for k, v in _protocol(config).items() if k not in ("perception", "spatial_predictor")}
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "study.json").write_text(json.dumps(saved))
    with pytest.raises(ConfigError, match="perception='kmeans'"):
        _check_protocol(tmp_path / "learned", StudyConfig(observations=modes))
    with pytest.raises(ConfigError, match="spatial_predictor='kernel'"):
        _check_protocol(tmp_path / "learned", dataclasses.replace(legacy, spatial_predictor="nearest"))
    _check_protocol(tmp_path / "learned", legacy)  # no error
    _check_protocol(tmp_path / "oracle", StudyConfig())  # no error: the oracle has no perception
