import numpy as np

from vehicle.lawnmower import lawnmower_paths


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
