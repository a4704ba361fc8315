import numpy as np
import pytest

from corobot.vehicle.planner import Planner, PlannerConfig, TrajectorySet


def sample(position=(50.0, 50.0), heading=0.0, shape=(100, 100), seed=0, visited=None, config=PlannerConfig()):
    visited = np.zeros(shape[0] * shape[1], bool) if visited is None else visited
    return Planner(config).sample(position, heading, shape, visited, np.random.default_rng(seed))


def test_primitives_are_the_papers_13_angles():
    angles = np.rad2deg(Planner().relative_angles_)
    assert len(angles) == 13
    assert angles[0] == pytest.approx(-135) and angles[-1] == pytest.approx(135)
    assert np.diff(angles) == pytest.approx(np.full(12, 22.5))


def test_trajectory_shapes_and_unit_steps():
    t = sample()
    assert t.positions.shape == (50, 25, 2) and t.cells.shape == (50, 25)
    start = np.array([50.0, 50.0])
    steps = np.diff(np.concatenate([np.tile(start, (50, 1, 1)), t.positions], 1), axis=1)
    np.testing.assert_allclose(np.linalg.norm(steps, axis=2), 1.0)


def test_each_primitive_is_straight_and_turns_are_primitive_angles():
    t = sample(heading=0.3)
    seg = t.headings.reshape(50, 5, 5)
    assert np.ptp(seg, axis=2).max() < 1e-12  # straight within a primitive
    first = seg[:, 0, 0] - 0.3
    turns = np.diff(np.concatenate([np.full((50, 1), 0.3), seg[:, :, 0]], 1), axis=1)
    for rel in (first, turns.ravel()):
        k = np.round(np.rad2deg(rel) / 22.5)
        assert np.all(np.abs(k) <= 6)
        np.testing.assert_allclose(np.rad2deg(rel), 22.5 * k, atol=1e-9)


@pytest.mark.parametrize(
    "position, heading",
    [((0.0, 0.0), np.deg2rad(225)), ((99.0, 99.0), np.deg2rad(45)), ((0.0, 50.0), np.pi), ((3.0, 97.0), 2.0)],
)
def test_trajectories_never_leave_the_map(position, heading):
    for seed in range(20):
        t = sample(position=position, heading=heading, seed=seed)
        p = t.positions
        assert np.all((p > -0.5) & (p < 99.5))


def test_tiny_map_stays_put_rather_than_failing():
    t = sample(position=(1.0, 1.0), shape=(3, 3))
    assert np.all((t.positions >= -0.5) & (t.positions <= 2.5))


def test_scores_count_each_unvisited_cell_once():
    cells = np.array([[0, 1, 1, 2], [3, 3, 3, 3]])
    visited = np.zeros(4, bool)
    visited[2] = True
    from corobot.vehicle.planner import _first_unvisited

    counted = _first_unvisited(cells, visited)
    assert counted.tolist() == [[True, True, False, False], [True, False, False, False]]
    t = TrajectorySet(positions=np.zeros((2, 4, 2)), headings=np.zeros((2, 4)), cells=cells, counted=counted)
    reward = np.array([0.1, 0.2, 0.9, 0.4])
    assert t.scores(reward) == pytest.approx([0.3, 0.4])
    unique, M = t.incidence()
    assert M @ reward[unique] == pytest.approx([0.3, 0.4])


def test_deterministic_by_seed_and_fast_path_equals_edge_path():
    a, b = sample(seed=4), sample(seed=4)
    np.testing.assert_array_equal(a.positions, b.positions)
    planner = Planner()
    u = np.random.default_rng(4).random((50, 5))
    pos, head = planner._sample_near_edges((50.0, 50.0), 0.0, 100, 100, u)
    np.testing.assert_allclose(pos, a.positions, atol=1e-9)


REFERENCE = PlannerConfig(implementation="reference")


def random_cases(n, seed=0):
    """Seeded start poses everywhere on square, narrow and tiny maps, on cell centres and off them."""
    rng = np.random.default_rng(seed)
    for case in range(n):
        shape = (100, 100) if case % 4 else (int(rng.integers(3, 40)), int(rng.integers(3, 40)))
        x, y = rng.uniform(-0.49, shape[0] - 0.51), rng.uniform(-0.49, shape[1] - 0.51)
        if case % 3 == 0:
            x, y = round(x), round(y)  # the vehicle sits on cell centres
        visited = rng.random(shape[0] * shape[1]) < 0.3
        yield (float(x), float(y)), float(rng.uniform(-7, 7)), shape, visited, case


def test_fast_sampler_is_the_reference_bit_for_bit():
    fast, reference = Planner(), Planner(REFERENCE)
    paths = {"centre": 0, "edge": 0}
    for position, heading, shape, visited, seed in random_cases(600):
        a = fast.sample(position, heading, shape, visited, np.random.default_rng(seed))
        b = reference.sample(position, heading, shape, visited, np.random.default_rng(seed))
        for name in ("positions", "headings", "cells", "counted"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=f"{name} at {position}")
        paths["centre" if 25.5 <= min(position) and max(position) < shape[0] - 26 else "edge"] += 1
    assert min(paths.values()) > 50  # both the far-from-edges path and the edge walk were compared


def test_fast_sampler_turns_back_and_stays_put_like_the_reference():
    fast, reference = Planner(), Planner(REFERENCE)
    for position, heading, shape in [
        ((0.0, 0.0), np.deg2rad(225), (100, 100)),
        ((1.0, 1.0), 0.0, (3, 3)),
        ((0.0, 2.0), np.pi, (2, 60)),
        ((99.0, 99.0), 0.78, (100, 100)),
        ((-3.0, 50.0), np.pi, (100, 100)),
        ((40.0, 104.0), 0.0, (100, 100)),
    ]:  # off the map
        visited = np.zeros(shape[0] * shape[1], bool)
        for seed in range(10):
            a = fast.sample(position, heading, shape, visited, np.random.default_rng(seed))
            b = reference.sample(position, heading, shape, visited, np.random.default_rng(seed))
            np.testing.assert_array_equal(a.positions, b.positions)
            np.testing.assert_array_equal(a.headings, b.headings)
            np.testing.assert_array_equal(a.cells, b.cells)  # clipped to the map where the start is off it


def test_unknown_implementation_is_a_config_error():
    from corobot.shared.errors import ConfigError

    with pytest.raises(ConfigError, match="planner.implementation"):
        PlannerConfig(implementation="turbo").validate()


def test_compiled_draw_picks_what_the_plain_draw_picks():
    """The kernel's draw against Planner._draw: random admissible sets, none admissible, all admissible,
    and the uniforms at the ends of [0, 1)."""
    from corobot.vehicle.planner_kernel import draw

    rng = np.random.default_rng(3)
    ok = rng.random((400, 13)) < rng.random((400, 1))
    ok[:20] = False
    ok[20:40] = True
    u = rng.random(400)
    u[::7] = 0.0
    u[3::7] = np.nextafter(1.0, 0.0)
    np.testing.assert_array_equal([draw(row, v) for row, v in zip(ok, u)], Planner._draw(ok, u))
