import numpy as np
import pytest

from corobot.vehicle.executive import Executive, ExecutiveConfig, ImageObservation, LabelEvent, StepInput
from corobot.vehicle.observation import OracleObservationModel


def topic_map(n=20, d=4, seed=0):
    z = np.random.default_rng(seed).dirichlet(np.ones(d), size=(n, n))
    return z


def make(selector="regret", seed=0, **kw):
    return Executive(ExecutiveConfig(selector=selector, seed=seed, **kw), OracleObservationModel(topic_map()))


def observe(exe, t, cell, labels=(), released=(), slot=True):
    return exe.step(
        StepInput(
            now_s=float(t),
            position=tuple(map(float, cell)),
            heading_rad=0.0,
            observation=ImageObservation(image_id=t, stamp_s=float(t), cell=cell),
            labels=tuple(labels),
            released=tuple(released),
            query_slot_open=slot,
        )
    )


def test_first_step_asks_about_the_only_image_and_plans_inside_the_map():
    exe = make()
    out = observe(exe, 0, (10, 10))
    assert out.query is not None and out.query.image_id == 0 and out.query.n_candidates == 1
    assert out.waypoints.shape == (25, 2)
    assert np.all((out.waypoints > -0.5) & (out.waypoints < 19.5))
    assert exe.visited.sum() == 1


def test_one_pending_query_at_a_time_and_labels_reopen_the_slot():
    exe = make("uniform")
    assert observe(exe, 0, (10, 10)).query.image_id == 0
    assert observe(exe, 1, (10, 11)).query is None  # still waiting for label 0
    out = observe(exe, 2, (10, 12), labels=[LabelEvent(image_id=0, interesting=True)])
    assert out.query.image_id == 2  # uniform: the latest image
    assert exe.labels == {0: True} and set(exe.pending) == {2} and 2 not in exe.unlabelled


def test_image_is_in_exactly_one_set():
    exe = make("random")
    rng = np.random.default_rng(0)
    for t in range(30):
        labels = [LabelEvent(image_id=i, interesting=bool(rng.random() < 0.5)) for i in list(exe.pending)]
        observe(exe, t, (t % 20, (3 * t) % 20), labels=labels)
        sets = [set(exe.unlabelled), set(exe.pending), set(exe.labels)]
        assert sum(len(s) for s in sets) == len(exe.images)
        assert set.union(*sets) == set(exe.images)


def test_unknown_or_repeated_labels_change_nothing():
    exe = make()
    observe(exe, 0, (5, 5))
    observe(exe, 1, (5, 6), labels=[LabelEvent(image_id=0, interesting=True)])
    before = exe.model.weights_.copy()
    observe(
        exe, 2, (5, 7), labels=[LabelEvent(image_id=0, interesting=False), LabelEvent(image_id=99, interesting=True)]
    )
    assert exe.stats.labels_ignored == 2 and exe.labels[0] is True
    np.testing.assert_array_equal(before, exe.model.weights_)


def test_released_request_returns_to_candidates_and_closed_slot_sends_nothing():
    exe = make("uniform")
    observe(exe, 0, (5, 5))
    assert observe(exe, 1, (5, 6), released=[0], slot=False).query is None
    assert 0 in exe.unlabelled and not exe.pending
    assert observe(exe, 2, (5, 7)).query.image_id == 2


def test_a_selection_chooses_among_the_most_recent_max_candidates_images():
    """With no label every image has entropy ln 2, so the entropy selector picks the first candidate it is
    offered: the oldest of the window. A request released back to the candidates re-joins as the newest."""
    exe = make("entropy", max_candidates=3)
    for t in range(6):
        observe(exe, t, (5, 5 + t), slot=False)
    out = observe(exe, 6, (5, 11))
    assert out.query.image_id == 4 and out.query.n_candidates == 3 and out.n_candidates == 6
    observe(exe, 7, (5, 12), released=[4], slot=False)  # 4 is a candidate again, the most recent but one
    assert observe(exe, 8, (5, 13)).query.image_id == 7  # window: 7, 4, 8
    uncapped = make("entropy")
    for t in range(6):
        observe(uncapped, t, (5, 5 + t), slot=False)
    assert observe(uncapped, 6, (5, 11)).query.image_id == 0
    from corobot.shared.errors import ConfigError

    with pytest.raises(ConfigError, match="max_candidates"):
        make(max_candidates=0)


def test_observation_outside_map_is_an_error_naming_the_cell():
    with pytest.raises(ValueError, match=r"\(20, 3\) is outside the 20x20 map"):
        observe(make(), 0, (20, 3))


def test_same_seed_same_outputs_and_planner_stream_shared_across_selectors():
    """Common random numbers: with no labels the plan cannot depend on the selector."""
    paths = []
    for selector in ("random", "regret", "random"):
        exe = make(selector, seed=3)
        pos = (10.0, 10.0)
        path = []
        for t in range(15):
            cell = (int(round(pos[0])), int(round(pos[1])))
            out = exe.step(
                StepInput(
                    now_s=t,
                    position=pos,
                    heading_rad=0.0,
                    observation=ImageObservation(image_id=t, stamp_s=t, cell=cell),
                )
            )
            pos = tuple(out.waypoints[0])
            path.append(cell)
        paths.append(path)
    assert paths[0] == paths[1] == paths[2]


def test_set_selector_and_bad_config_are_clear():
    exe = make()
    exe.set_selector("entropy")
    assert exe.selector.name == "entropy"
    with pytest.raises(ValueError, match="unknown selector"):
        exe.set_selector("nope")
    from corobot.shared.errors import ConfigError

    with pytest.raises(ConfigError, match="reward_C"):
        make(reward_C=0.0)


@pytest.mark.parametrize("rule", ["constant", "penalised"])
def test_a_dull_label_marks_its_topic_dull_only_under_the_penalised_rule(rule):
    """Every label so far "not interesting": the paper's rule predicts one constant everywhere, so the
    planner cannot tell a place like the dull image from any other; the penalised rule scores cells like
    the dull image lower than the rest."""
    z = np.zeros((20, 20, 4))
    z[:10, :, 0] = 1.0  # west half topic 0, east half topic 1
    z[10:, :, 1] = 1.0
    z = 0.97 * z + 0.01
    exe = Executive(ExecutiveConfig(selector="uniform", reward_one_class=rule), OracleObservationModel(z))
    observe(exe, 0, (2, 2))
    assert exe.model.one_class == rule  # before any label too: the regret selector's first refits use it
    observe(exe, 1, (2, 3), labels=[LabelEvent(image_id=0, interesting=False)])
    assert exe.model.one_class == rule and exe.model.n_labels_ == 1
    p = exe.model.predict_proba(z.reshape(-1, 4)).reshape(20, 20)
    if rule == "constant":
        assert p == pytest.approx(np.full((20, 20), 1 / 3))  # (0 + 1) / (1 + 2) everywhere
    else:
        assert p[:10].max() < p[10:].min() - 0.05  # the dull image's topic below the other half's


def test_an_unknown_one_class_rule_is_refused_by_name():
    from corobot.shared.errors import ConfigError

    with pytest.raises(ConfigError, match="reward_one_class"):
        make(reward_one_class="laplace")
