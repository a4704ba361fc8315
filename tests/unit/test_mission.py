import numpy as np
import pytest

from corobot.sim.study.rollout import (
    FixedPeriodChannel,
    MissionConfig,
    lawnmower_reward_rates,
    map_cross_entropy,
    run_mission,
)
from corobot.sim.world.maps import make_world, voronoi_topic_map
from corobot.vehicle.executive import ExecutiveConfig


@pytest.fixture(scope="module")
def world():
    return make_world(voronoi_topic_map(1, size=(40, 40), n_topics=4), seed=1)


def mission(world, selector="regret", period=5.0, steps=60, seed=2):
    config = MissionConfig(n_steps=steps, labelling_period_steps=period, executive=ExecutiveConfig(selector=selector))
    return run_mission(world.topic_map.z, world.interest, config, trial_seed=seed)


def test_mission_is_deterministic_end_to_end(world):
    a, b = mission(world), mission(world)
    np.testing.assert_array_equal(a.path, b.path)
    assert (a.reward_rate, a.cross_entropy, a.queries) == (b.reward_rate, b.cross_entropy, b.queries)


def test_mission_metrics_are_consistent(world):
    r = mission(world, period=5.0, steps=60)
    assert r.path.shape == (60, 2)
    assert np.all(np.abs(np.diff(r.path, axis=0)).max(1) <= 1)  # one cell per step
    visited = {tuple(c) for c in r.path}
    assert r.interesting_visited == sum(bool(world.interest[c]) for c in visited)
    assert r.reward_rate == pytest.approx(r.interesting_visited / 60)
    # request at 0, 5, 10, ...; each label arrives 5 steps later and reopens the slot
    assert r.n_queries == 12 and r.n_labels == 11
    assert r.cross_entropy == pytest.approx(map_cross_entropy(world.interest, r.reward_map))


def test_labels_teach_the_model(world):
    """With frequent labels the final map is predicted better than with none."""
    informed = mission(world, selector="entropy", period=1.0, steps=80)
    blind = mission(world, selector="entropy", period=1000.0, steps=80)
    assert blind.n_labels == 0
    assert informed.cross_entropy < blind.cross_entropy


def request(image_id, cell=(0, 0)):
    from corobot.vehicle.executive import QueryRequest

    return QueryRequest(
        image_id=image_id, stamp_s=0.0, cell=cell, z=np.zeros(2), selector="uniform", utility=0.0, n_candidates=1
    )


def test_fixed_period_channel_delivers_on_time():
    ch = FixedPeriodChannel(3, np.ones((2, 2), bool))
    ch.send(request(7), now=2.0)
    assert ch.poll(4.9) == ((), ())
    (label,), released = ch.poll(5.0)
    assert (label.image_id, label.interesting, label.stamp_s) == (7, True, 5.0)


def test_lawnmower_rates(world):
    rates = lawnmower_reward_rates(world.interest, 60)
    assert len(rates) == 8 and all(0 <= r <= 1 for r in rates)


def test_cross_entropy_of_perfect_and_uninformed_predictions():
    interest = np.array([[True, False], [False, True]])
    assert map_cross_entropy(interest, interest.astype(float)) < 1e-8
    assert map_cross_entropy(interest, np.full((2, 2), 0.5)) == pytest.approx(np.log(2))


def test_link_mode_labels_come_back_through_the_link_model(world):
    from corobot.sim.study.link_channel import nominal_period_steps

    config = MissionConfig(
        n_steps=60, labelling="link", link_preset="whoi-psk5", executive=ExecutiveConfig(selector="uniform")
    )
    r = run_mission(world.topic_map.z, world.interest, config, trial_seed=2)
    period = nominal_period_steps("whoi-psk5")
    assert r.n_labels >= 1
    # one request at a time, each taking at least the idle round trip
    assert r.n_queries <= 60 / period + 1
    assert [q[0] for q in r.queries][1] >= period


def test_link_mode_request_lost_for_good_is_released_after_the_timeout(world):
    config = MissionConfig(
        n_steps=80,
        labelling="link",
        link_preset="lan",
        request_timeout_steps=10,
        executive=ExecutiveConfig(selector="uniform"),
    )
    from corobot.sim.study.link_channel import LinkChannel
    from corobot.sim.world.camera import Camera

    channel = LinkChannel("lan", interest=world.interest, camera=Camera(world.topic_map), loss_probability=1.0)
    r = run_mission(world.topic_map.z, world.interest, config, trial_seed=2, channel=channel)
    assert r.n_labels == 0
    assert [q[0] for q in r.queries][:3] == [0, 10, 20]  # each unanswered request released after 10 steps
