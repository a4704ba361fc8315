"""The spatial observation model (vehicle/spatial.py) against hand-computed kernel sums."""

import numpy as np
import pytest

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


def model_with(observations, config=SpatialConfig(), incremental=True):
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
    config = SpatialConfig(bandwidth_cells=3.0, prior_strength=0.7)
    m = model_with(OBS, config)
    expected = by_hand(OBS, cell, config, np.full(K, 1 / K))
    np.testing.assert_allclose(m.mean_[cell[0] * NY + cell[1]], expected, rtol=1e-9)


def test_incremental_updates_equal_a_rebuild_even_with_revisits():
    rng = np.random.default_rng(0)
    inc = SpatialTopicModel((NX, NY), K)
    batch = SpatialTopicModel((NX, NY), K)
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
    m = SpatialTopicModel((NX, NY), K, SpatialConfig(bandwidth_cells=1.0), prior_classes=classes)
    for iy in range(0, NY, 4):
        m.add(2 * NY + iy, np.array([0.9, 0.05, 0.05]))
        m.add((NX - 3) * NY + iy, np.array([0.05, 0.05, 0.9]))
    m.update()
    north_far, south_far = 10 * NY + 10, 20 * NY + 10  # > 3 bandwidths from every observation
    assert m.mean_[north_far].argmax() == 0 and m.mean_[south_far].argmax() == 2
    assert m.uncertainty()[north_far] == 1.0  # the prior informs the mean, not the evidence


def test_changed_cells_cover_exactly_the_kernel_window():
    m = SpatialTopicModel((NX, NY), K, SpatialConfig(bandwidth_cells=2.0, truncate=2.0))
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
    fast = SpatialTopicModel((NX, NY), K, SpatialConfig(bandwidth_cells=2.5), compiled=True)
    slow = SpatialTopicModel((NX, NY), K, SpatialConfig(bandwidth_cells=2.5))
    cells = np.r_[rng.integers(0, NX * NY, 40), [0, NX * NY - 1, 5, 5, 5]]  # corners and revisits
    zs = rng.dirichlet(np.ones(K), len(cells))
    for flat, z in zip(cells, zs):
        np.testing.assert_array_equal(fast.add(flat, z), slow.add(flat, z))
        assert fast._smooth.tobytes() == slow._smooth.tobytes()
    assert fast.update().tobytes() == slow.update().tobytes()
    batch = SpatialTopicModel((NX, NY), K, SpatialConfig(bandwidth_cells=2.5))
    batch.add_many(cells[5:15], zs[5:15])
    one = SpatialTopicModel((NX, NY), K, SpatialConfig(bandwidth_cells=2.5))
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
