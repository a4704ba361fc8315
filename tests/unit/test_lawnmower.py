import numpy as np
import pytest

from corobot.vehicle.lawnmower import lawnmower_paths


def test_eight_paths_from_centre_one_cell_per_step_inside_their_quadrant():
    paths = lawnmower_paths((100, 100), 300)
    assert len(paths) == 8
    corners = set()
    for p in paths:
        assert p.shape == (301, 2) and tuple(p[0]) == (50, 50)
        assert np.all(np.abs(np.diff(p, axis=0)).sum(1) == 1)  # one 4-connected cell per step
        assert len({tuple(c) for c in p}) == 301  # never revisits
        direction = np.sign(p[-1] - p[0])
        corners.add(tuple(direction))
        assert np.all((p - p[0]) * direction >= 0)  # stays in its quadrant
    assert corners == {(1, 1), (1, -1), (-1, 1), (-1, -1)}


def test_small_map_covered_then_holds():
    p = lawnmower_paths((10, 10), 100, lane_spacing=1)[0]
    assert len({tuple(c) for c in p}) == 25  # the whole 5x5 quadrant, then it stays
    sparse = lawnmower_paths((10, 10), 100, lane_spacing=5)[0]
    assert {int(c[1]) for c in sparse} == {5, 6, 7, 8, 9} and len({tuple(c) for c in sparse}) == 13
    assert np.all(p[-1] == p[-5])


# A 6 x 6 interest map written out by hand, indexed [x, y] (row = x, column = y).
INTEREST_6x6 = np.array(
    [
        [0, 0, 1, 0, 0, 0],  # x = 0: (0, 2)
        [0, 1, 0, 0, 1, 0],  # x = 1: (1, 1), (1, 4)
        [1, 0, 0, 1, 0, 1],  # x = 2: (2, 0), (2, 3), (2, 5)
        [0, 0, 0, 1, 0, 0],  # x = 3: (3, 3), the start
        [0, 0, 1, 0, 1, 1],  # x = 4: (4, 2), (4, 4), (4, 5)
        [1, 1, 0, 0, 1, 0],  # x = 5: (5, 0), (5, 1), (5, 4)
    ],
    dtype=bool,
)

# The first 8 cells of each path from the centre (3, 3) with lane_spacing 1, traced by hand:
# corners (+,+), (+,-), (-,+), (-,-) x lanes along x then along y, the order lawnmower_paths uses.
HAND_PATHS_8 = [
    [(3, 3), (4, 3), (5, 3), (5, 4), (4, 4), (3, 4), (3, 5), (4, 5)],  # (+,+) along x: 4 interesting
    [(3, 3), (3, 4), (3, 5), (4, 5), (4, 4), (4, 3), (5, 3), (5, 4)],  # (+,+) along y: 4
    [(3, 3), (4, 3), (5, 3), (5, 2), (4, 2), (3, 2), (3, 1), (4, 1)],  # (+,-) along x: 2
    [(3, 3), (3, 2), (3, 1), (3, 0), (4, 0), (4, 1), (4, 2), (4, 3)],  # (+,-) along y: 2
    [(3, 3), (2, 3), (1, 3), (0, 3), (0, 4), (1, 4), (2, 4), (3, 4)],  # (-,+) along x: 3
    [(3, 3), (3, 4), (3, 5), (2, 5), (2, 4), (2, 3), (1, 3), (1, 4)],  # (-,+) along y: 4
    [(3, 3), (2, 3), (1, 3), (0, 3), (0, 2), (1, 2), (2, 2), (3, 2)],  # (-,-) along x: 3
    [(3, 3), (3, 2), (3, 1), (3, 0), (2, 0), (2, 1), (2, 2), (2, 3)],  # (-,-) along y: 3
]


def test_lawnmower_rate_on_a_hand_computed_6x6_map():
    """Reward rate = interesting cells visited / steps, counted by hand on the map above."""
    from corobot.sim.study.rollout import lawnmower_reward_rates

    for path, hand in zip(lawnmower_paths((6, 6), 8, lane_spacing=1), HAND_PATHS_8):
        assert [tuple(int(v) for v in c) for c in path[:8]] == hand
    rates = lawnmower_reward_rates(INTEREST_6x6, n_steps=8, lane_spacing=1)
    assert rates == pytest.approx([4 / 8, 4 / 8, 2 / 8, 2 / 8, 3 / 8, 4 / 8, 3 / 8, 3 / 8])


def test_lawnmower_rate_counts_each_interesting_cell_once_after_the_quadrant_is_covered():
    """20 steps cover each path's quadrant and then hold still: a held cell is not collected again.

    Quadrants from the centre: x 3..5 / y 3..5 holds (3,3), (4,4), (4,5), (5,4): 4; x 3..5 / y 0..3
    holds (3,3), (4,2), (5,0), (5,1): 4; x 0..3 / y 3..5 holds (1,4), (2,3), (2,5), (3,3): 4;
    x 0..3 / y 0..3 holds (0,2), (1,1), (2,0), (2,3), (3,3): 5.
    """
    from corobot.sim.study.rollout import lawnmower_reward_rates

    rates = lawnmower_reward_rates(INTEREST_6x6, n_steps=20, lane_spacing=1)
    assert rates == pytest.approx([4 / 20, 4 / 20, 4 / 20, 4 / 20, 4 / 20, 4 / 20, 5 / 20, 5 / 20])
    assert lawnmower_reward_rates(np.zeros((6, 6), bool), 8, 1) == [0.0] * 8
    assert lawnmower_reward_rates(np.ones((6, 6), bool), 8, 1) == [1.0] * 8  # 8 distinct cells in 8 steps
