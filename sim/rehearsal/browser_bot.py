"""A person stand-in at the web console: `corobot rehearse --operator web` driven from a real browser.

Theory of operation: :func:`run` starts ``corobot rehearse --operator web`` as a user
would (its own process), reads the console's login link from rehearse's output
(printed as soon as the station has it), opens it in the system Chromium through
Playwright's Python package (``executable_path``; never ``playwright install``),
and then, until rehearse exits, does what a person would: every ``think_s`` wall
seconds it answers the selected image with the buttons (``answer(image_id)``
decides; default alternately interesting / not), or leaves it waiting. A
``on_tick(pages, state)`` callback sees every page between answers (the
screenshot script shoots from there); when it returns True the bot stops
rehearse as Ctrl-C would. When rehearse has exited, the bot reads
what the page shows: whether the "mission ended" banner is visible, and its text.
The page keeps its last state after the station stops, so this is what the
person is left looking at.

Used by the end-of-mission benchmark (``benchmarks/bench_web_rehearsal_end.py``),
its test (``tests/system/test_rehearse_web_browser.py``) and the console's
screenshots (``docs/make_console_screenshots.py``). Needs the ``test`` extra
(playwright) and Chromium (``apt-get install -y chromium``).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

if TYPE_CHECKING:  # annotations only: playwright is imported when the bot runs
    from playwright.sync_api import ViewportSize

CHROMIUM = os.environ.get("COROBOT_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
DESKTOP: ViewportSize = {"width": 1280, "height": 800}
PHONE: ViewportSize = {"width": 390, "height": 844}


def chromium_path() -> str | None:
    """The system Chromium (``$COROBOT_CHROMIUM``, /usr/bin/chromium or on PATH), or None."""
    return CHROMIUM if os.access(CHROMIUM, os.X_OK) else shutil.which("chromium")


@dataclass
class Outcome:
    """What one driven rehearsal left on the page and in rehearse's output."""

    returncode: int | None
    ended_shown: bool = False
    ended_text: str = ""
    labels_clicked: int = 0
    url: str | None = None
    output: list[str] = field(default_factory=list)
    wall_s: float = 0.0


class _Lines:
    """rehearse's stdout, line by line, on a thread (so the bot never blocks on it)."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))

    def url(self) -> str | None:
        for line in list(self.lines):
            if m := re.match(r"operator console: (https?://\S+)", line):
                return m.group(1)
        return None


def _alternate() -> Callable[[int], bool | None]:
    n = [0]

    def answer(image_id: int) -> bool | None:
        n[0] += 1
        return n[0] % 2 == 1

    return answer


def run(
    out: Path,
    rehearse_args: list[str],
    *,
    chromium: str | None = None,
    think_s: float = 1.0,
    answer: Callable[[int], bool | None] | None = None,
    viewports: dict[str, ViewportSize] | None = None,
    on_tick: Callable[[dict, dict], bool | None] | None = None,
    timeout_s: float = 600.0,
) -> Outcome:
    """Rehearse with the bot at the console; see the module docstring. ``answer(image_id)`` returns True
    (interesting), False, or None (leave it waiting). ``viewports``: name -> size, one page each (the
    first one answers); default one desktop page."""
    from playwright.sync_api import sync_playwright

    chromium = chromium or chromium_path()
    if not chromium:
        raise RuntimeError("Chromium not found: apt-get install -y chromium, or set COROBOT_CHROMIUM")
    answer = answer or _alternate()
    viewports = viewports or {"desktop": DESKTOP}
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "corobot",
            "rehearse",
            "--out",
            str(out),
            "--operator",
            "web",
            "--web-port",
            "0",
            "--no-progress",
            *rehearse_args,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    lines = _Lines(proc.stdout)
    outcome = Outcome(returncode=None, output=lines.lines)
    try:
        while (url := lines.url()) is None and proc.poll() is None and time.monotonic() - t0 < timeout_s:
            time.sleep(0.1)
        outcome.url = url
        if url is None:
            proc.wait(timeout=max(1.0, timeout_s - (time.monotonic() - t0)))
            return outcome
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS, headless=True, timeout=30_000)
            try:
                pages = {}
                for name, size in viewports.items():
                    context = browser.new_context(
                        viewport=size,
                        device_scale_factor=1,
                        is_mobile=size["width"] < 600,
                        has_touch=size["width"] < 600,
                    )
                    page = context.new_page()
                    page.set_default_timeout(10_000)
                    page.goto(url)
                    pages[name] = page
                first = next(iter(pages.values()))
                state: dict[str, Any] = {"clicked": 0, "t0": t0}  # on_tick may keep its own keys here too
                while proc.poll() is None and time.monotonic() - t0 < timeout_s:
                    if on_tick is not None and on_tick(pages, state):  # enough: stop rehearse as Ctrl-C does
                        proc.send_signal(signal.SIGINT)
                        break
                    card = first.locator("#cards .card.selected[data-status=waiting]")
                    raw_id = card.first.get_attribute("data-image-id") if card.count() else None
                    if raw_id is not None and not first.locator("#ended").is_visible():
                        image_id = int(raw_id)
                        verdict = answer(image_id)
                        button = card.first.locator("button.yes" if verdict else "button.no")
                        if verdict is not None and button.is_visible():
                            try:
                                button.click(timeout=2_000)
                                state["clicked"] += 1
                            except Exception:  # noqa: BLE001 - the card went (answered, ended): next turn
                                pass
                    first.wait_for_timeout(think_s * 1000)
                outcome.labels_clicked = state["clicked"]
                proc.wait(timeout=max(1.0, timeout_s - (time.monotonic() - t0)))
                ended = first.locator("#ended")
                outcome.ended_shown = ended.is_visible()
                outcome.ended_text = ended.text_content() or ""
            finally:
                browser.close()
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)
        outcome.returncode = proc.returncode
        outcome.wall_s = time.monotonic() - t0
    return outcome
