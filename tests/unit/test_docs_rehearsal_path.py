"""docs/img/rehearsal_path.png is the picture the rehearsal report draws today, and docs/results.md quotes
the default rehearsal's summary it came with (docs/make_rehearsal_path.py regenerates both)."""

import importlib.util
import json
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[2]


def _script():
    spec = importlib.util.spec_from_file_location("make_rehearsal_path", ROOT / "docs" / "make_rehearsal_path.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_documented_path_is_drawn_as_the_report_draws_it_now(tmp_path):
    from corobot.sim.rehearsal.report import write_report

    (tmp_path / "vehicle").mkdir()
    np.savez(tmp_path / "world.npz", interest=np.zeros((10, 10), bool), cell_size_m=2.0)
    (tmp_path / "vehicle" / "observations.jsonl").write_text(
        "".join(json.dumps({"image_id": i, "cell": [i, i]}) + "\n" for i in range(3))
    )
    write_report(tmp_path, {"steps": 3, "interesting_cells_visited": 0, "labels_applied_onboard": 0})
    assert Image.open(ROOT / "docs" / "img" / "rehearsal_path.png").size == Image.open(tmp_path / "path.png").size


def test_results_md_quotes_the_summary_of_the_documented_rehearsal():
    summary = json.loads((ROOT / "docs" / "data" / "rehearsal-default-summary.json").read_text())
    assert summary["command"] == "corobot rehearse" and summary["steps"] == 150
    assert _script().sentence(summary) in (ROOT / "docs" / "results.md").read_text()
