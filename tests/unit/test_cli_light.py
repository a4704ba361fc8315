"""CLI modules are light: importing one (what `corobot COMMAND --help` does) loads no scikit-learn, numba or
foxglove (issue 20: `corobot vehicle --help` cost 2.3 s of CPU importing the executive and scikit-learn).

Each module is imported in a fresh interpreter, so what another test imported cannot hide a heavy import.
The CPU-time target itself (<= 0.5 s per --help on an idle machine) is a figure, not a test: see the report
of the commit that added this file."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from corobot.cli import COMMANDS

HEAVY = ("sklearn", "numba", "foxglove")


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_importing_a_command_s_cli_module_loads_no_heavy_library(command):
    module = COMMANDS[command][0]
    code = (
        f"import sys, json; import {module}; "
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [], f"{module} imports them at import"
