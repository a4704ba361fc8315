"""The ``seen`` observation mode: the true z at visited cells only, the learned modes' spatial model elsewhere.

The spatial prediction at an unvisited cell is checked against the kernel-smoothed Dirichlet written out
here with numpy (not vehicle.spatial), and the study's ratio columns against a hand computation from the
records of a tiny real study (oracle, seen and learned on the same worlds).
"""

import argparse
import csv
import io
import math

import numpy as np
import pytest

from corobot.shared.errors import ConfigError
from corobot.sim.study.experiment import StudyConfig, run_study
from corobot.vehicle.observation import (
    OBSERVATION_MODES,
    STUDY_OBSERVATION_MODES,
    SeenObservationModel,
    make_observation_model,
)
from corobot.vehicle.spatial import SpatialConfig

N, K = 9, 3


def _truth():
    """(N, N, K): topic 0 on the west half, topic 2 on the east half, one-hot (every cell's truth is sharp)."""
    z = np.zeros((N, N, K))
    z[:, : N // 2, 0] = 1.0
    z[:, N // 2 :, 2] = 1.0
    return z


def _by_hand(visited, truth, cell, h=4.0, strength=0.5):
    """The spatial model's mean at an unvisited cell: (strength/K + sum_i k(x, x_i) z_i), normalised."""
    a = np.full(K, strength / K)
    for v in visited:
        d2 = (v[0] - cell[0]) ** 2 + (v[1] - cell[1]) ** 2
        a += math.exp(-d2 / (2 * h * h)) * truth[v]
    return a / a.sum()


def test_a_visited_cell_reads_the_truth_and_an_unvisited_one_the_spatial_model():
    truth = _truth()
    kernel = SpatialConfig(predictor="kernel", bandwidth_cells=4.0)
    model = make_observation_model("seen", (N, N), topic_z=truth, spatial=kernel)
    assert isinstance(model, SeenObservationModel) and model.n_topics == K
    visited = [(4, 1), (4, 2), (5, 2)]  # all in the west half: topic 0
    for cell in visited:
        np.testing.assert_array_equal(model.observe(cell, None), truth[cell])  # no image needed
    flat = model.predict_map().reshape(N, N, K)
    for cell in visited:
        np.testing.assert_array_equal(flat[cell], truth[cell])
    east = (4, 7)  # never visited, truly topic 2; the spatial model has seen only topic 0
    np.testing.assert_allclose(flat[east], _by_hand(visited, truth, east), rtol=1e-12)
    assert flat[east].argmax() == 0 and abs(flat[east][2] - truth[east][2]) > 0.5
    assert 0 < model.uncertainty()[east[0] * N + east[1]] < 1 and model.uncertainty()[4 * N + 1] == 0


@pytest.mark.parametrize("predictor", ["kernel", "nearest"])
def test_the_study_s_compiled_seen_model_predicts_the_numpy_one_s_bits(predictor):
    """The study's perception setting gives the seen mode the spatial model's compiled kernel update (as the
    learned modes have it); along a random walk its predicted map and uncertainty are the numpy one's, bit for
    bit."""
    from corobot.vehicle.perception import PerceptionConfig

    rng = np.random.default_rng(3)
    truth = rng.dirichlet(np.ones(K), size=(N, N))
    spatial = SpatialConfig(predictor=predictor, bandwidth_cells=2.0)
    models = [
        make_observation_model(
            "seen", (N, N), topic_z=truth, spatial=spatial, perception=PerceptionConfig(implementation=impl)
        )
        for impl in ("numpy", "compiled")
    ]
    assert [m.spatial._compiled for m in models] == [False, True]
    cell = (4, 4)
    for _ in range(40):
        cell = tuple(int(v) for v in np.clip(np.add(cell, rng.integers(-1, 2, 2)), 0, N - 1))
        a, b = (m.observe(cell, None) for m in models)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(models[0].predict_map(), models[1].predict_map())
        np.testing.assert_array_equal(models[0].uncertainty(), models[1].uncertainty())


def test_a_revisit_changes_nothing_and_the_changed_cells_are_reported():
    """The changed cells are the cells whose prediction moved: with the nearest predictor (the default) the
    cells the new observation is now nearest to, by hand; with the kernel predictor its whole window."""
    for predictor in ("nearest", "kernel"):
        model = make_observation_model("seen", (N, N), topic_z=_truth(), spatial=SpatialConfig(predictor=predictor))
        model.observe((4, 4), None)
        v, before = model.version, model.predict_map().copy()
        model.observe((4, 4), None)
        assert model.version == v and np.array_equal(model.predict_map(), before)
        assert len(model.changed_cells(v)) == 0
        model.observe((0, 0), None)
        changed = model.changed_cells(v).tolist()
        moved = np.flatnonzero((model.predict_map() != before).any(1)).tolist()
        assert set(moved) <= set(changed)  # every moved cell is reported
        if predictor == "nearest":  # nearer (0, 0) than (4, 4); a tie goes to the lower flat index, (0, 0)'s
            nearer = [x * N + y for x in range(N) for y in range(N) if x * x + y * y <= (x - 4) ** 2 + (y - 4) ** 2]
            assert changed == moved == nearer and 0 < len(nearer) < N * N  # and only those
        else:  # the kernel (12 cells) spans this 9x9 grid; (4, 4)'s truth is all it predicts there
            assert changed == list(range(N * N)) and moved == [c for c in changed if c != 4 * N + 4]


def test_seen_is_a_study_mode_not_a_vehicle_one_and_needs_the_map():
    assert "seen" in STUDY_OBSERVATION_MODES and "seen" not in OBSERVATION_MODES
    with pytest.raises(ConfigError, match="observation"):
        make_observation_model("seen", (N, N))
    with pytest.raises(ConfigError, match="observation"):
        make_observation_model("seen", (N, N + 1), topic_z=_truth())


def test_a_seen_mission_never_learns_the_unvisited_truth():
    """Over a whole mission, the executive's map equals the truth at visited cells only."""
    from corobot.sim.study.rollout import MissionConfig, MissionRun
    from corobot.sim.world.maps import voronoi_topic_map

    topic_z = voronoi_topic_map(3, size=(20, 20), n_topics=4, n_regions=12, smoothing_cells=1).z
    interest = topic_z.argmax(2) == 0
    run = MissionRun(
        topic_z, interest, MissionConfig(n_steps=40, observation="seen", labelling_period_steps=5), trial_seed=1
    )
    assert run.camera is None  # seen reads no image
    while not run.done:
        run.end_step(*run.begin_step())
    predicted = run.executive.observation_model.predict_map().reshape(topic_z.shape)
    visited = np.zeros(interest.shape, dtype=bool)
    visited[run.path[:, 0], run.path[:, 1]] = True
    np.testing.assert_array_equal(predicted[visited], topic_z[visited])
    far = ~visited & (np.abs(predicted - topic_z).max(2) > 0.2)
    assert far.sum() > 0.5 * (~visited).sum()  # the unvisited map is a guess, mostly unlike the truth


# ------------------------------------------------------------------ the study's tables

CONFIG = StudyConfig(
    experiments=("voronoi",),
    n_maps=2,
    n_trials=1,
    periods=(4,),
    selectors=("regret",),
    n_steps=30,
    map_size=20,
    n_topics=4,
    seed=5,
    observations=("oracle", "seen", "learned"),
)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from corobot.sim.study.observation_summary import write_summary

    out = tmp_path_factory.mktemp("seen_study")
    records = run_study(CONFIG, out, workers=1, progress=False)
    write_summary(out, records, {}, ["voronoi"])
    return out, records


def test_the_tables_give_learned_over_seen_and_seen_over_oracle(study):
    out, records = study
    per = {
        m: np.array(
            [
                np.mean(
                    [
                        r["reward_rate"]
                        for r in records
                        if r["kind"] == "rollout" and r["observation"] == m and r["map"] == k
                    ]
                )
                for k in (0, 1)
            ]
        )
        for m in ("oracle", "seen", "learned")
    }
    rows = list(csv.DictReader(io.StringIO((out / "summary.csv").read_text())))
    row = [r for r in rows if r["observation"] == "learned"][0]
    approx = lambda x: pytest.approx(x, rel=1e-5)  # noqa: E731 -- the CSV keeps 6 significant digits
    assert float(row["reward_ratio_vs_seen"]) == approx(per["learned"].mean() / per["seen"].mean())
    assert float(row["seen_ratio_vs_oracle"]) == approx(per["seen"].mean() / per["oracle"].mean())
    assert float(row["reward_ratio_vs_oracle"]) == approx(per["learned"].mean() / per["oracle"].mean())
    assert float(row["d_reward_vs_seen_mean"]) == approx((per["learned"] - per["seen"]).mean())
    from scipy.stats import t as student_t

    def cochran(a, b):  # the linearised ratio estimator's 95% CI half-width over maps, by hand
        e = a - a.mean() / b.mean() * b
        return student_t.ppf(0.975, len(a) - 1) * e.std(ddof=1) / (np.sqrt(len(a)) * b.mean())

    assert float(row["reward_ratio_vs_seen_ci95"]) == approx(cochran(per["learned"], per["seen"]))
    assert float(row["seen_ratio_vs_oracle_ci95"]) == approx(cochran(per["seen"], per["oracle"]))
    assert float(row["reward_ratio_vs_oracle_ci95"]) == approx(cochran(per["learned"], per["oracle"]))
    assert cochran(per["learned"], per["oracle"]) != approx(cochran(per["oracle"], per["learned"]))
    seen_row = [r for r in rows if r["observation"] == "seen"][0]
    assert float(seen_row["reward_ratio_vs_oracle"]) == approx(per["seen"].mean() / per["oracle"].mean())
    assert float(seen_row["reward_ratio_vs_oracle_ci95"]) == approx(cochran(per["seen"], per["oracle"]))
    assert seen_row["reward_ratio_vs_seen"] == ""
    seen_ami = [r["ami_visited"] for r in records if r.get("observation") == "seen"]
    assert seen_ami and all(a == pytest.approx(1.0) for a in seen_ami)  # its visited cells are the truth
    md = (out / "summary.md").read_text()
    assert "×seen" in md and "learned/oracle = seen/oracle" in md
    ci = float(row["reward_ratio_vs_oracle_ci95"])
    assert f"| {float(row['reward_ratio_vs_oracle']):.3f} ± {ci:.3f} |" in md


def test_the_learned_claims_table_states_the_ratios(study):
    from corobot.sim.study.claims import claims_markdown

    _, records = study
    text, data = claims_markdown(records, {}, ["voronoi"])
    assert "Reward ratios: regret, learned/oracle = seen/oracle" in text
    learned = [e for e in data["experiments"] if e["observation"] == "learned"][0]
    r = learned["reward_ratios"]["4"]
    assert r["vs_oracle"] == pytest.approx(r["seen_vs_oracle"] * r["vs_seen"], rel=1e-12)


def test_cli_takes_seen():
    from corobot.sim.study.experiment_cli import add_arguments, study_config

    p = argparse.ArgumentParser()
    add_arguments(p)
    config = study_config(p.parse_args(["--observation", "oracle,seen,learned"]))
    assert config.observations == ("oracle", "seen", "learned")
