"""How often a person at the web console sees the end of the mission: N web rehearsals, each driven to its
end by a browser bot (sim/rehearsal/browser_bot.py: the system Chromium through Playwright, answering
the selected image every second), and whether the page then shows the "mission ended" banner.

    .venv/bin/python benchmarks/bench_web_rehearsal_end.py            # 10 runs, the issue's set-up, shorter
    .venv/bin/python benchmarks/bench_web_rehearsal_end.py --runs 3 -- --steps 150 --time-scale 4

Prints one line per run and then "K of N showed the ended banner". Each run is a full rehearsal (four
processes): about a minute on a loaded 2-core machine with the default 40 steps at x4.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from corobot.sim.rehearsal import browser_bot  # noqa: E402

DEFAULT_ARGS = ["--steps", "40", "--preset", "whoi-psk5", "--time-scale", "4"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=10, help="rehearsals to drive (default 10)")
    p.add_argument("rehearse_args", nargs="*", help=f"rehearse's flags after -- (default: {' '.join(DEFAULT_ARGS)})")
    args = p.parse_args(argv)
    extra = args.rehearse_args or DEFAULT_ARGS
    shown = 0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            o = browser_bot.run(Path(tmp) / f"run{i}", [*extra, "--seed", str(i), "--mission", f"end{i}"])
            shown += o.ended_shown
            print(
                f"run {i + 1}/{args.runs}: ended banner {'shown' if o.ended_shown else 'NOT shown'} "
                f"({o.ended_text.strip()[:70]!r}), {o.labels_clicked} labels clicked, rehearse exit "
                f"{o.returncode}, {o.wall_s:.0f} s",
                flush=True,
            )
    print(f"{shown} of {args.runs} showed the ended banner (rehearse {' '.join(extra)})")
    return 0 if shown == args.runs else 1


if __name__ == "__main__":
    sys.exit(main())
