"""Screenshots of the operator console for docs/console.md: ``python docs/make_console_screenshots.py``.

Theory of operation: a real rehearsal with the defaults a person gets --
``corobot rehearse --operator web`` (the ``voronoi:1`` world, the underwater camera,
the vehicle learning what it sees, the whoi-psk5 link, x2) -- with a browser bot at
the console (sim/rehearsal/browser_bot.py: the system Chromium through Playwright,
``/usr/bin/chromium`` or ``$COROBOT_CHROMIUM``), one page at 1280 x 800 and one on a
390 x 844 phone. The pretend scientist answers the first ``--labels`` images from the
world's true interest at the image's cell, then leaves the next one waiting; once it
has waited ``--wait-s`` wall seconds (the "waiting for you" banner is up), the script
saves::

    docs/img/console-desktop.png   1280 x 800, the first screen (what a person sees without scrolling)
    docs/img/console-phone.png     390 x 844, the first screen
    docs/img/console-zoom.png      the zoom of the selected image (key z)

and stops the rehearsal with Ctrl-C. About two minutes on a loaded 2-core machine. The
images are the simulator's; the times and the path differ a little from run to run
(four processes on a shared machine).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from corobot.sim.rehearsal import browser_bot  # noqa: E402

BRIEF = "Coral patches and anything man-made (debris, moorings); not bare sand or plain rock"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "img"), help="folder for the PNGs (default docs/img)")
    parser.add_argument(
        "--chromium",
        default=os.environ.get("COROBOT_CHROMIUM", "/usr/bin/chromium"),
        help="the Chromium binary (default /usr/bin/chromium or $COROBOT_CHROMIUM)",
    )
    parser.add_argument("--labels", type=int, default=4, help="images the bot answers before it leaves one waiting")
    parser.add_argument(
        "--wait-s", type=float, default=12.0, help="wall seconds the unanswered image waits before the screenshots"
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shots: list[Path] = []
    with tempfile.TemporaryDirectory() as tmp:
        mission = Path(tmp) / "mission"
        answered: list[int] = []

        def truth(image_id: int) -> bool | None:
            """The world's interest at the image's cell (the pretend scientist knows), for the first --labels."""
            if len(answered) >= args.labels:
                return None
            world = np.load(mission / "world.npz")
            for line in (mission / "topside" / "requests.jsonl").read_text().splitlines():
                rec = json.loads(line)
                if rec.get("image_id") == image_id:
                    answered.append(image_id)
                    return bool(world["interest"][rec["cell_ix"], rec["cell_iy"]])
            return None

        waiting_since: list[float] = []

        def on_tick(pages: dict, state: dict) -> bool:
            desk = pages["desktop"]
            if len(answered) < args.labels or not desk.locator("#waiting").is_visible():
                return False
            if not desk.locator('.card.selected[data-status="waiting"]').count():
                return False
            if not waiting_since:
                waiting_since.append(time.monotonic())
            if time.monotonic() - waiting_since[0] < args.wait_s:
                return False
            for name, page in pages.items():
                page.wait_for_function(
                    "() => [...document.images].every(i => !i.src || (i.complete && i.naturalWidth))"
                )
                page.evaluate("window.scrollTo(0, 0)")
                path = out / f"console-{name}.png"
                page.screenshot(path=str(path))  # the first screen: what a person sees without scrolling
                shots.append(path)
            desk.keyboard.press("z")
            desk.wait_for_function("() => document.getElementById('zoom-img').naturalWidth > 0")
            path = out / "console-zoom.png"
            desk.screenshot(path=str(path))
            shots.append(path)
            desk.keyboard.press("Escape")
            return True

        outcome = browser_bot.run(
            mission,
            ["--brief", BRIEF],
            chromium=args.chromium,
            think_s=3.0,
            answer=truth,
            viewports={"desktop": browser_bot.DESKTOP, "phone": browser_bot.PHONE},
            on_tick=on_tick,
            timeout_s=900,
        )
        if not shots:
            print("no screenshots: the rehearsal ended first\n" + "\n".join(outcome.output), file=sys.stderr)
            return 1
    for path in shots:
        print(f"wrote {path} ({path.stat().st_size // 1024} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
