"""A study records what made it, and ``corobot --version`` says it (issue 20: a user must be able to tell
why a study differs between machines)."""

import dataclasses
import json
import logging

import numpy
import pytest
import scipy
import sklearn

from corobot import cli
from corobot.provenance import provenance
from corobot.sim.study.experiment import PROTOCOL_FILE, StudyConfig, run_study

TINY = StudyConfig(
    experiments=("voronoi",),
    n_maps=1,
    n_trials=1,
    periods=(8,),
    selectors=("random",),
    n_steps=10,
    map_size=12,
    n_topics=4,
    seed=5,
)


def test_provenance_names_the_libraries_as_they_report_themselves():
    p = provenance()
    assert p["libraries"]["numpy"] == numpy.__version__
    assert p["libraries"]["scipy"] == scipy.__version__
    assert p["libraries"]["scikit-learn"] == sklearn.__version__
    assert p["revision"] is None or len(p["revision"].split("+")[0]) == 40


def test_study_json_records_its_provenance_and_each_resume_by_something_else(tmp_path, caplog):
    config = dataclasses.replace(TINY)
    run_study(config, tmp_path, workers=1, progress=False)
    saved = json.loads((tmp_path / PROTOCOL_FILE).read_text())
    assert saved["provenance"] == provenance() and "resumed_with" not in saved
    run_study(config, tmp_path, workers=1, progress=False)  # the same code: nothing to say
    assert "resumed_with" not in json.loads((tmp_path / PROTOCOL_FILE).read_text())
    other = dict(saved["provenance"], libraries=dict(saved["provenance"]["libraries"], numpy="1.0.0"))
    (tmp_path / PROTOCOL_FILE).write_text(json.dumps(dict(saved, provenance=other)))
    with caplog.at_level(logging.WARNING, logger="corobot.study"):
        run_study(config, tmp_path, workers=1, progress=False)
    resumed = json.loads((tmp_path / PROTOCOL_FILE).read_text())
    assert resumed["provenance"] == other and resumed["resumed_with"] == [provenance()]
    assert "records may differ" in caplog.text


def test_version_flag_prints_one_line_and_exits_zero(capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["--version"])
    assert stop.value.code == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith("corobot ") and f"numpy {numpy.__version__}" in out[0]
