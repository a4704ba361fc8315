"""The command line of a ``corobot rehearse`` run, as the system tests start it.

``rehearse_argv(out, steps=40, preset="lan", no_progress=True)`` is
``[python, -m, corobot, rehearse, --out, OUT, --steps, 40, --preset, lan, --no-progress]``: each keyword
becomes its flag (underscores to dashes), ``True`` a bare flag, ``False`` or ``None`` nothing, and any
other value its ``str()``; ``extra`` is appended as it is. One place, so a renamed flag is one edit.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path


def rehearse_argv(out: Path, *, extra: Sequence[str] = (), **flags: object) -> list[str]:
    argv = [sys.executable, "-m", "corobot", "rehearse", "--out", str(out)]
    for name, value in flags.items():
        flag = "--" + name.replace("_", "-")
        if value is True:
            argv.append(flag)
        elif value is not None and value is not False:
            argv += [flag, str(value)]
    return argv + list(extra)
