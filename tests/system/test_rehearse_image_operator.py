"""`corobot rehearse --operator image`: a judge that sees only what the link carries, and asks for more detail."""

import json
import subprocess

from tests.harness.rehearsal import rehearse_argv


def test_the_image_judge_labels_from_thumbnails_and_gets_refinements_over_the_real_link(tmp_path):
    out = tmp_path / "mission"
    result = subprocess.run(
        rehearse_argv(out, no_progress=True, steps=40, preset="whoi-psk5", time_scale=20, operator="image"),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    (topside_line,) = [line for line in (out / "commands.txt").read_text().splitlines() if " topside " in line]
    assert "--operator image" in topside_line and f"--examples {out / 'examples.npz'}" in topside_line
    summary = json.loads((out / "summary.json").read_text())
    assert summary["labels_applied_onboard"] >= 1
    # unsure images were refined: authenticated DetailRequests down, Refinements up, applied in order and kept
    refinements = [json.loads(line) for line in (out / "topside" / "refinements.jsonl").read_text().splitlines()]
    assert refinements and all(r["layer"] == 1 and r["layer_bytes"] <= 1000 for r in refinements)
    for r in refinements:
        assert (out / "topside" / "images" / f"{r['image_id']}.view.png").stat().st_size > 0
    log = (out / "topside.out").read_text()
    assert "more detail asked" in log and "refused a message" not in log and "dropped refinement" not in log
