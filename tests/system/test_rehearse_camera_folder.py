"""`corobot rehearse --camera-source folder`: the field's camera path end to end, checked by the sim's truth.

The simulator writes EXIF-timed stills, `corobot camera folder:` serves them, the vehicle places each
from its pose history (MAVLink position reports timed by the autopilot's clock). The threshold is
loose for a loaded shared host (measured with load ~18 on 2 cores: 97% at x4, 88% at x20; see the
report): a systematic timing error (a sign flipped, the age ignored, reports stamped before their read)
puts most images in a neighbouring cell at once.
"""

import json
import subprocess

import numpy as np

from corobot.sim.rehearsal.placement import camera_placement
from tests.harness.rehearsal import rehearse_argv


def test_folder_camera_rehearsal_places_images_where_they_were_taken(tmp_path):
    out = tmp_path / "mission"
    proc = subprocess.run(
        rehearse_argv(out, camera_source="folder", steps=40, time_scale=4, no_progress=True),
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "camera=0" in proc.stdout  # the camera node ran and stopped cleanly
    p = camera_placement(out)
    assert p["observed"] >= 30  # of 40 steps: refusals are counted, not the rule
    assert p["in_true_cell"] >= 0.8 * p["observed"], p
    assert abs(float(np.median(p["along_m"]))) < 0.3  # no timing bias (1 m/s: 0.3 s)
    first = json.loads((out / "vehicle" / "observations.jsonl").read_text().splitlines()[0])
    assert first["camera"]["time_from"] == "exif" and first["camera"]["source"] == "folder"
