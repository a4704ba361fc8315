"""docs/img/rehearsal_path.png and the figures beside it in docs/results.md, from the default rehearsal.

``python docs/make_rehearsal_path.py`` runs ``corobot rehearse`` with its defaults (voronoi:1,
whoi-psk5, the oracle bot, regret, 150 steps at x20, the vehicle learning what it sees from the
underwater camera) into a temporary folder, copies its ``path.png`` to docs/img/rehearsal_path.png and
its summary to docs/data/rehearsal-default-summary.json (exit codes and the link's per-class details
left out), and prints the sentence docs/results.md quotes. tests/unit/test_docs_rehearsal_path.py checks
that the picture is the one the report draws today and that the sentence quotes the summary.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KEEP = (
    "steps",
    "interesting_cells_visited",
    "reward_rate",
    "requests_sent_by_vehicle",
    "requests_received_topside",
    "labels_sent_topside",
    "labels_applied_onboard",
    "labels_matching_truth",
    "label_round_trip",
)


def sentence(s: dict) -> str:
    """What docs/results.md says of the default rehearsal (the test compares the two)."""
    return (
        f"{s['steps']} steps in {s['wall_s']:.0f} s wall, {s['interesting_cells_visited']} interesting cells "
        f"visited, {s['requests_sent_by_vehicle']} label requests sent, {s['requests_received_topside']} "
        f"received topside, {s['labels_applied_onboard']} labels applied onboard "
        f"({s['labels_matching_truth']} matching the interest map)"
    )


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "mission"
        t0 = time.monotonic()
        result = subprocess.run(
            [sys.executable, "-m", "corobot", "rehearse", "--out", str(out), "--no-progress"],
            capture_output=True,
            text=True,
            timeout=900,
        )
        wall_s = time.monotonic() - t0
        if result.returncode != 0:
            print(result.stdout + result.stderr, file=sys.stderr)
            return 1
        summary = json.loads((out / "summary.json").read_text())
        keep = {k: summary[k] for k in KEEP} | {
            "wall_s": round(wall_s, 1),
            "command": "corobot rehearse",
            "up_utilisation": summary["link"]["directions"]["up"]["utilisation"],
        }
        shutil.copyfile(out / "path.png", ROOT / "docs" / "img" / "rehearsal_path.png")
    path = ROOT / "docs" / "data" / "rehearsal-default-summary.json"
    path.write_text(json.dumps(keep, indent=1) + "\n")
    print(f"wrote docs/img/rehearsal_path.png and {path.relative_to(ROOT)}\n{sentence(keep)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
