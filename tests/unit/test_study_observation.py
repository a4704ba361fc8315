"""The study across observation modes: protocol, records, resume, and the comparison figure and table.

One tiny real study (2 maps x 1 trial, 20x20 maps, 30 steps, 2 periods, 1 selector, oracle + learned) is
run once for the module; the comparison table is checked against numbers computed here by hand from
the records (numpy only, not sim.study.summary).
"""

import argparse
import csv
import dataclasses
import io
import json
import math

import numpy as np
import pytest

from corobot.shared.errors import ConfigError
from corobot.sim.study.experiment import (
    PROTOCOL_FILE,
    RESULTS_FILE,
    StudyConfig,
    completed_units,
    read_results,
    run_study,
    run_unit,
)

CONFIG = StudyConfig(
    experiments=("voronoi",),
    n_maps=2,
    n_trials=1,
    periods=(1, 8),
    selectors=("regret",),
    n_steps=30,
    map_size=20,
    n_topics=4,
    seed=5,
    observations=("oracle", "learned"),
)
T975_DF1 = 12.706205  # t(0.975, 1): the 95% CI multiplier with two maps


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("observation_study")
    records = run_study(CONFIG, out, workers=1, progress=False)
    return out, records


@pytest.fixture(scope="module")
def plotted(study, tmp_path_factory):
    """A copy of the study with its figures and summary regenerated as `corobot plot` does."""
    import shutil

    from corobot.sim.study.report import plot_study

    out = tmp_path_factory.mktemp("plotted") / "study"
    shutil.copytree(study[0], out)
    return out, {p.name for p in plot_study(out)}


def test_every_mode_runs_every_unit_and_records_say_which(study):
    out, records = study
    rollouts = [r for r in records if r["kind"] == "rollout"]
    assert CONFIG.rollouts_per_unit == 2 * 2 * 1
    assert len(rollouts) == CONFIG.n_rollouts == 2 * 1 * 2 * 1 * 2
    keys = {(r["map"], r["trial"], r["period"], r["selector"], r["observation"]) for r in rollouts}
    assert len(keys) == len(rollouts)
    assert {r["observation"] for r in rollouts} == {"oracle", "learned"}
    for r in rollouts:
        if r["observation"] == "learned":
            assert -1 <= r["ami_visited"] <= 1 and -1 <= r["ami_map"] <= 1
        else:
            assert "ami_visited" not in r and "ami_map" not in r
    lawn = [r for r in records if r["kind"] == "lawnmower"]
    assert len(lawn) == 2 * 8 and all("observation" not in r for r in lawn)  # one set per map, shared
    assert completed_units(CONFIG, records) == {("voronoi", 0, 0), ("voronoi", 1, 0)}
    assert json.loads((out / PROTOCOL_FILE).read_text())["observations"] == ["oracle", "learned"]


def test_resuming_runs_nothing_and_another_mode_set_is_refused(study):
    out, records = study
    before = (out / RESULTS_FILE).read_text()
    assert len(run_study(CONFIG, out, workers=1, progress=False)) == len(records)
    assert (out / RESULTS_FILE).read_text() == before
    with pytest.raises(ConfigError, match="observations"):
        run_study(
            dataclasses.replace(CONFIG, observations=("oracle", "learned", "learned+prior")),
            out,
            workers=1,
            progress=False,
        )
    with pytest.raises(ConfigError, match="camera"):
        run_study(dataclasses.replace(CONFIG, camera="underwater"), out, workers=1, progress=False)


def test_adding_a_mode_leaves_the_oracle_rollouts_as_they_were(study):
    """Common random numbers: a unit's oracle rollouts do not depend on which other modes run beside them."""
    _, records = study
    alone = run_unit((dataclasses.replace(CONFIG, observations=("oracle",)), "voronoi", 1, 0))
    strip = lambda rs: sorted((tuple(sorted((k, v) for k, v in r.items() if k != "seconds")) for r in rs))
    mixed = [r for r in records if r["map"] == 1 and (r["kind"] == "lawnmower" or r["observation"] == "oracle")]
    assert strip(alone) == strip(mixed)


def test_an_old_study_without_modes_reads_as_oracle(tmp_path):
    config = dataclasses.replace(CONFIG, n_maps=1, periods=(1,), n_steps=10, observations=("oracle",))
    run_study(config, tmp_path, workers=1, progress=False)
    protocol = json.loads((tmp_path / PROTOCOL_FILE).read_text())
    del protocol["observations"], protocol["camera"]
    (tmp_path / PROTOCOL_FILE).write_text(json.dumps(protocol))
    old = [{k: v for k, v in r.items() if k != "observation"} for r in read_results(tmp_path)]
    (tmp_path / RESULTS_FILE).write_text("".join(json.dumps(r) + "\n" for r in old))
    assert completed_units(config, old) == {("voronoi", 0, 0)}
    assert len(run_study(config, tmp_path, workers=1, progress=False)) == len(old)  # resumed: nothing to run
    with pytest.raises(ConfigError, match="observations"):
        run_study(dataclasses.replace(config, observations=("learned",)), tmp_path, workers=1, progress=False)


@pytest.mark.parametrize(
    "change", [dict(observations=("sonar",)), dict(observations=()), dict(observations=("learned", "learned"))]
)
def test_bad_observation_modes_name_the_field(change):
    with pytest.raises(ConfigError, match="observations"):
        dataclasses.replace(CONFIG, **change).validate()


def test_unknown_camera_preset_names_the_field():
    with pytest.raises(ConfigError, match="camera"):
        dataclasses.replace(CONFIG, camera="pinhole").validate()


def test_water_and_altitude_override_the_preset_and_are_checked():
    config = dataclasses.replace(CONFIG, camera="underwater", water="II", altitude_m=5.0)
    camera = config.camera_config()
    assert (camera.water, camera.altitude_m, camera.textures) == ("II", 5.0, "photo")
    with pytest.raises(ConfigError, match="water"):
        dataclasses.replace(CONFIG, water="murky").validate()
    with pytest.raises(ConfigError, match="altitude_m"):
        dataclasses.replace(CONFIG, altitude_m=-1.0).validate()


def test_cli_flags_reach_the_protocol():
    from corobot.sim.study.experiment_cli import add_arguments, study_config

    p = argparse.ArgumentParser()
    add_arguments(p)
    config = study_config(
        p.parse_args(
            [
                "--observation",
                "oracle,learned,learned+prior",
                "--camera",
                "underwater",
                "--water",
                "3c",
                "--altitude-m",
                "4",
            ]
        )
    )
    assert config.observations == ("oracle", "learned", "learned+prior") and config.camera == "underwater"
    assert (config.water, config.altitude_m) == ("3C", 4.0)
    assert config.rollouts_per_unit == 3 * len(config.periods) * len(config.selectors)
    with pytest.raises(ConfigError, match="observations"):
        study_config(p.parse_args(["--observation", "oracle,psychic"]))


def test_observation_figure_and_table_are_written(plotted):
    out, names = plotted
    assert {
        "voronoi_observation.png",
        "voronoi_reward_cross_entropy.png",
        "voronoi_learned_reward_cross_entropy.png",
        "voronoi_paired_vs_regret.png",
        "voronoi_learned_paired_vs_regret.png",
        "summary.md",
        "summary.csv",
    } <= names
    assert (out / "figures" / "voronoi_observation.png").read_bytes()[:4] == b"\x89PNG"
    md = (out / "summary.md").read_text()
    assert "## voronoi — observation modes compared" in md and "## voronoi — learned observation" in md
    assert "observations: oracle, learned" in md


def _by_map(values):
    """{map: [values]} -> per-map means in map order (numpy, independent of sim.study.summary)."""
    return np.array([np.mean(values[m]) for m in sorted(values)])


def _mean_ci(x):
    assert len(x) == 2
    return float(np.mean(x)), T975_DF1 * float(np.std(x, ddof=1)) / math.sqrt(len(x))


def test_table_matches_a_hand_computation_from_the_records(study, plotted):
    _, records = study
    rows = list(csv.DictReader(io.StringIO((plotted[0] / "summary.csv").read_text())))
    lawn: dict[int, list[float]] = {}
    for r in records:
        if r["kind"] == "lawnmower":
            lawn.setdefault(r["map"], []).append(r["reward_rate"])
    lawn_m = _by_map(lawn)
    checked = 0
    for period in CONFIG.periods:
        per = {mode: {} for mode in ("oracle", "learned")}
        ami = {k: {} for k in ("ami_visited", "ami_map")}
        for r in records:
            if r["kind"] == "rollout" and r["period"] == period:
                per[r["observation"]].setdefault(r["map"], []).append(r["reward_rate"])
                for k in ami:
                    if r["observation"] == "learned":
                        ami[k].setdefault(r["map"], []).append(r[k])
        oracle, learned = _by_map(per["oracle"]), _by_map(per["learned"])
        row = [r for r in rows if r["observation"] == "learned" and float(r["period"]) == period][0]
        approx = lambda x: pytest.approx(x, rel=1e-5, abs=1e-6)
        assert float(row["reward_ratio_vs_oracle"]) == approx(learned.mean() / oracle.mean())
        m, ci = _mean_ci(learned - lawn_m)  # paired by map
        assert float(row["d_reward_vs_lawnmower_mean"]) == approx(m)
        assert float(row["d_reward_vs_lawnmower_ci95"]) == approx(ci)
        m, ci = _mean_ci(learned - oracle)  # one trial: paired on (map, trial, period)
        assert float(row["d_reward_vs_oracle_mean"]) == approx(m)
        assert float(row["d_reward_vs_oracle_ci95"]) == approx(ci)
        for k in ami:
            m, ci = _mean_ci(_by_map(ami[k]))
            assert float(row[f"{k}_mean"]) == approx(m) and float(row[f"{k}_ci95"]) == approx(ci)
        orow = [r for r in rows if r["observation"] == "oracle" and float(r["period"]) == period][0]
        assert float(orow["reward_rate_mean"]) == approx(oracle.mean())
        assert orow["reward_ratio_vs_oracle"] == "" and orow["ami_map_mean"] == ""
        m, ci = _mean_ci(oracle - lawn_m)
        assert float(orow["d_reward_vs_lawnmower_mean"]) == approx(m)
        assert float(orow["d_reward_vs_lawnmower_ci95"]) == approx(ci)
        checked += 1
    assert checked == 2
    assert [r["observation"] for r in rows if r["selector"] == "lawnmower"] == [""]  # one shared row
