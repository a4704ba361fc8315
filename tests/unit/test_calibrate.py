"""Unit tests for sim.study.calibrate: the ratio estimator by hand, the one-selector premise, a tiny grid."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from corobot.shared.errors import ConfigError
from corobot.sim.study import calibrate as C
from corobot.sim.study import calibrate_cli
from corobot.sim.study.experiment import StudyConfig, run_unit


def test_ratio_gain_by_hand():
    # A = (2, 4), L = (1, 1): R = 3; e = A - 3 L = (-1, 1), sd sqrt(2); SE = sqrt(2)/(sqrt(2) * 1) = 1
    g = C.ratio_gain({0: 2.0, 1: 4.0}, {0: 1.0, 1: 1.0})
    assert g.gain == pytest.approx(2.0) and g.ci95 == pytest.approx(12.706205, abs=1e-5) and g.n_maps == 2
    # A = (1, 2, 3), L = (1, 1, 2): R = 2 / (4/3) = 1.5; e = (-0.5, 0.5, 0), sd 0.5;
    # SE = 0.5 / (sqrt(3) * 4/3) = 0.216506; t(0.975, 2) = 4.302653
    g = C.ratio_gain({0: 1.0, 1: 2.0, 2: 3.0, 9: 5.0}, {0: 1.0, 1: 1.0, 2: 2.0})  # map 9 has no lawnmower: left out
    assert g.gain == pytest.approx(0.5) and g.ci95 == pytest.approx(4.302653 * 0.216506, abs=1e-5)
    assert g.n_maps == 3 and g.covers(0.5) and not g.covers(2.0)


def test_ratio_gain_without_a_ci_or_a_lawnmower_reward_is_nan_not_infinite():
    one = C.ratio_gain({0: 2.0}, {0: 1.0})
    assert one.gain == pytest.approx(1.0) and math.isnan(one.ci95) and one.covers(1.0) is None
    assert math.isnan(C.ratio_gain({0: 0.5, 1: 0.2}, {0: 0.0, 1: 0.0}).gain)
    assert C.ratio_gain({}, {}).n_maps == 0


def test_distance_is_zero_at_the_paper_and_log_ratio_elsewhere():
    at = lambda g: C.Gain(g, 0.1, 10)  # noqa: E731
    assert C.distance_to_paper(at(2.30), at(0.297)) == pytest.approx(0.0, abs=1e-12)
    # ratios 3.3 x 1.1 and 1.297 exactly: distance ln(1.1)
    assert C.distance_to_paper(at(3.3 * 1.1 - 1), at(0.297)) == pytest.approx(math.log(1.1))
    assert math.isnan(C.distance_to_paper(at(math.nan), at(0.2)))


@pytest.mark.parametrize("period", [1.0, 1000.0])
def test_every_selector_gives_the_same_rollout_at_the_calibration_periods(period):
    # at period 1 one image is ever waiting, at a period beyond the mission no label arrives: there the
    # selector cannot matter (so the calibration's low period must be one where labels do arrive)
    config = StudyConfig(
        experiments=("voronoi",),
        n_maps=1,
        n_trials=1,
        periods=(period,),
        selectors=("uniform", "random", "entropy", "infogain", "regret"),
        n_steps=40,
        map_size=20,
        n_topics=4,
        interest="khot:1",
        n_regions=6,
    )
    rates = {
        r["selector"]: (r["reward_rate"], r["cross_entropy"])
        for r in run_unit((config, "voronoi", 0, 0))
        if r["kind"] == "rollout"
    }
    assert len(set(rates.values())) == 1, rates


def test_between_the_ends_selectors_do_differ():
    # the check above can fail: at a middle period the selectors choose differently
    config = StudyConfig(
        experiments=("voronoi",),
        n_maps=1,
        n_trials=1,
        periods=(6.0,),
        selectors=("uniform", "random", "entropy", "regret"),
        n_steps=60,
        map_size=20,
        n_topics=4,
        interest="khot:2",
        n_regions=6,
    )
    rates = {r["selector"]: r["cross_entropy"] for r in run_unit((config, "voronoi", 0, 0)) if r["kind"] == "rollout"}
    assert len(set(rates.values())) > 1, rates


TINY = C.CalibrationConfig(
    interests=("uniform", "khot:1"),
    regions=(4, 12),
    smoothing=(2.0,),
    n_maps=2,
    n_trials=1,
    n_topics=4,
    n_steps=30,
    map_size=16,
    high_period=1.0,
    low_period=14.0,
    seed=2,
)


def test_tiny_grid_writes_its_table_and_figures_and_resumes(tmp_path):
    rows = C.run_calibration(TINY, tmp_path, workers=1, progress=False)
    assert [r["regime"] for r in rows] == [
        "uniform / 4 regions / 2 cells",
        "uniform / 12 regions / 2 cells",
        "khot:1 / 4 regions / 2 cells",
        "khot:1 / 12 regions / 2 cells",
    ]
    for name in ("calibration.csv", "calibration.json", "calibration_surface.png", "calibration_gains.png"):
        assert (tmp_path / name).stat().st_size > 0
    saved = json.loads((tmp_path / "calibration.json").read_text())
    best = min((r for r in rows if math.isfinite(r["distance"])), key=lambda r: r["distance"])
    assert saved["nearest"] == best["regime"] and best["regime"] in saved["verdict"][0]
    # the table's numbers are the estimator's on the records
    records = C.read_records(tmp_path)
    mine = [r for r in records if r["regime"] == rows[2]["regime"]]
    lawn = {m: sum(r["reward_rate"] for r in mine if r["kind"] == "lawnmower" and r["map"] == m) / 8 for m in (0, 1)}
    high = {r["map"]: r["reward_rate"] for r in mine if r["kind"] == "rollout" and r["period"] == 1.0}
    assert rows[2]["gain_high"] == pytest.approx(C.ratio_gain(high, lawn).gain)
    assert len(records) == 4 * 2 * (2 + 8)  # regimes x maps x (2 rollouts + 8 lawnmower paths)
    lines = (tmp_path / "results.jsonl").read_text().count("\n")
    C.run_calibration(TINY, tmp_path, workers=1, progress=False)  # all on disk: nothing reruns
    assert (tmp_path / "results.jsonl").read_text().count("\n") == lines
    # a grown grid runs only its new regimes; other fixed fields are refused, naming the field
    C.run_calibration(dataclasses.replace(TINY, smoothing=(2.0, 4.0)), tmp_path, workers=1, progress=False)
    assert (tmp_path / "results.jsonl").read_text().count("\n") == 2 * lines
    with pytest.raises(ConfigError, match="n_steps"):
        C.run_calibration(dataclasses.replace(TINY, n_steps=31), tmp_path, workers=1, progress=False)


def test_garbage_in_results_is_skipped_not_fatal(tmp_path):
    (tmp_path / "results.jsonl").write_text('{"kind": "rollout"}\n[1, 2]\n{"regime": "x", "kind": "lawnm')
    assert C.read_records(tmp_path) == []
    # a hand-edited line with a list where a key field belongs: unhashable, so skipped too (not a TypeError)
    lines = [{"regime": ["x"], "kind": "rollout", "map": 0}, {"regime": "x", "kind": "rollout", "map": 0, "trial": [0]}]
    # and one short of a field done_units reads (a rollout's trial): a KeyError on resume before
    lines.append({"regime": "x", "kind": "rollout", "experiment": "voronoi", "map": 0, "selector": "regret"})
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    assert C.read_records(tmp_path) == [] and C.done_units(C.read_records(tmp_path)) == set()
    assert C.table(TINY, [{"regime": ["x"], "kind": "rollout"}])[0]["regime"] == C.regime_label(TINY.regimes()[0])


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(interests=("khot:7",)), "interest"),
        (dict(regions=()), "regions"),
        (dict(high_period=400.0), "periods"),
        (dict(smoothing=(1.0, 1.0)), "smoothing"),
    ],
)
def test_bad_grid_names_the_field(change, field):
    with pytest.raises(ConfigError, match=field):
        dataclasses.replace(TINY, **change).validate()


def test_cli_parses_the_grid_and_refuses_one_period():
    import argparse

    p = argparse.ArgumentParser()
    calibrate_cli.add_arguments(p)
    config = calibrate_cli.config_from_args(
        p.parse_args(
            [
                "--interest",
                "beta:0.5,2",
                "khot:2",
                "--regions",
                "10,30",
                "--smoothing-cells",
                "1.5",
                "--periods",
                "2,140",
            ]
        )
    )
    assert config.interests == ("beta:0.5,2", "khot:2") and config.regions == (10, 30)
    assert (config.smoothing, config.high_period, config.low_period) == ((1.5,), 2.0, 140.0)
    with pytest.raises(ConfigError, match="--periods"):
        calibrate_cli.config_from_args(p.parse_args(["--periods", "1"]))


def test_the_command_prints_the_table_and_the_nearest_regime(tmp_path, capsys):
    import argparse

    p = argparse.ArgumentParser()
    calibrate_cli.add_arguments(p)
    args = p.parse_args(
        [
            "--out",
            str(tmp_path),
            "--interest",
            "khot:1",
            "--regions",
            "4,8",
            "--smoothing-cells",
            "2",
            "--maps",
            "2",
            "--steps",
            "20",
            "--map-size",
            "12",
            "--topics",
            "3",
            "--workers",
            "1",
        ]
    )
    assert calibrate_cli.run(args) == 0
    out = capsys.readouterr().out
    assert "| khot:1 / 4 regions / 2 cells" in out and "| khot:1 / 8 regions / 2 cells" in out
    # 20 steps: labels arrive at steps k * ceil(period) < 20, two of them at period 5 of the study's grid, not 10
    assert "Nearest to the paper (+230% at period 1, +29.7% at period 5)" in out
    assert f"wrote {tmp_path / 'calibration_gains.png'}" in out


# ---------------------------------------------------------------- the low-bandwidth period


@pytest.mark.parametrize("period", [1.0, 5.0, 80.0, 99.0, 100.0, 149.0, 149.5, 150.0, 160.0, 320.0])
def test_labels_arriving_is_what_a_mission_receives(period):
    """The count by formula against a real 300-step mission's received labels."""
    from corobot.sim.study.experiment import build_world, mission_config, trial_seed
    from corobot.sim.study.rollout import labels_arriving, run_mission

    config = StudyConfig(experiments=("voronoi",), n_maps=1, n_trials=1, map_size=24, n_topics=4, n_regions=8)
    topic_map, world = build_world(config, "voronoi", 0)
    r = run_mission(
        topic_map.z,
        world.interest,
        mission_config(config, "uniform", period),
        trial_seed=trial_seed(config, "voronoi", 0, 0),
    )
    assert r.n_labels == labels_arriving(period, 300)
    # by hand: label k at step k * ceil(period) < 300
    assert labels_arriving(period, 300) == len([k for k in range(1, 400) if k * math.ceil(period) <= 299])


def test_the_low_period_is_the_longest_where_two_labels_arrive():
    from corobot.sim.study.rollout import longest_labelled_period

    grid = StudyConfig().periods  # 1 ... 320
    assert longest_labelled_period(grid, 300) == 80.0  # at 160 one label arrives, at 320 none
    assert longest_labelled_period(grid, 321) == 160.0  # 2 x 160 = 320 < 321
    assert longest_labelled_period(grid, 20) == 5.0 and longest_labelled_period((10.0, 20.0), 20) is None
    assert C.CalibrationConfig().low() == 80.0 and C.CalibrationConfig().regimes()[0].periods == (1.0, 80.0)
    assert C.SELECTOR == "regret"  # at period 80 the selector matters: the paper's
    with pytest.raises(ConfigError, match="periods"):
        C.CalibrationConfig(low_period=160.0).validate()
    C.CalibrationConfig(low_period=149.0).validate()  # 2 labels: steps 149 and 298
