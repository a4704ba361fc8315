"""sim.study.stats.per_map_means, the one grouping by map of the summary, the claims and the calibration,
on hand-computed records: each filter, the averaging, map order, and a record of another kind left out."""

from __future__ import annotations

import pytest

from corobot.sim.study.stats import per_map_means, per_map_values, versus_lawnmower

RECORDS = [
    dict(kind="rollout", experiment="voronoi", selector="regret", period=10.0, map=1, trial=0, reward_rate=0.2),
    dict(kind="rollout", experiment="voronoi", selector="regret", period=10.0, map=1, trial=1, reward_rate=0.4),
    dict(kind="rollout", experiment="voronoi", selector="regret", period=10.0, map=0, trial=0, reward_rate=0.1),
    dict(kind="rollout", experiment="voronoi", selector="regret", period=1.0, map=0, trial=0, reward_rate=0.9),
    dict(kind="rollout", experiment="voronoi", selector="random", period=10.0, map=0, trial=0, reward_rate=0.7),
    dict(kind="rollout", experiment="real", selector="regret", period=10.0, map=0, trial=0, reward_rate=0.5),
    dict(kind="lawnmower", experiment="voronoi", map=0, path=0, reward_rate=0.05),
    dict(kind="lawnmower", experiment="voronoi", map=0, path=1, reward_rate=0.15),
    dict(kind="lawnmower", experiment="voronoi", map=1, path=0, reward_rate=0.3),
    dict(kind="example", experiment="voronoi", map=0),  # another kind: never read
]


def test_each_map_is_averaged_over_its_matching_records_in_order_of_appearance():
    got = per_map_means(RECORDS, "rollout", experiment="voronoi", selector="regret", period=10)
    assert list(got) == [1, 0]  # first appearance
    assert got == pytest.approx({1: 0.3, 0: 0.1}, abs=1e-12)
    assert per_map_values(RECORDS, "rollout", experiment="voronoi", selector="regret", period=10) == {
        1: [0.2, 0.4],
        0: [0.1],
    }


def test_filters_left_out_take_every_record_of_the_kind():
    # calibrate's use: no experiment or selector filter
    assert per_map_means(RECORDS, "rollout", period=10.0) == pytest.approx({1: 0.3, 0: (0.1 + 0.7 + 0.5) / 3})
    assert per_map_means(RECORDS, "rollout", experiment="voronoi", selector="regret") == pytest.approx(
        {1: 0.3, 0: 0.5}
    )  # periods 10 and 1 pooled on map 0
    assert per_map_means(RECORDS, "lawnmower", experiment="voronoi") == pytest.approx({0: 0.1, 1: 0.3})
    assert per_map_means(RECORDS, "rollout", experiment="voronoi", selector="entropy") == {}


def test_versus_lawnmower_pairs_the_per_map_means():
    # map 0: 0.1 - 0.1 = 0; map 1: 0.3 - 0.3 = 0 -> mean 0 over 2 maps from 3 rollouts
    e = versus_lawnmower(RECORDS, "voronoi", "regret", 10.0)
    assert (e.mean, e.n_maps, e.n) == (pytest.approx(0.0, abs=1e-12), 2, 3)
    # period 1: map 0 only, 0.9 - 0.1
    e = versus_lawnmower(RECORDS, "voronoi", "regret", 1.0)
    assert (e.mean, e.n_maps, e.n) == (pytest.approx(0.8), 1, 1)
