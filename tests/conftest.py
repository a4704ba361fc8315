"""Test-wide settings: single-threaded BLAS (our matrices are tiny; threads only add jitter), and each
test marked by its layer's folder (``unit``, ``integration``, ``system``), so ``-m "not system"`` selects
by layer and no file can forget its marker. With ``-n`` (pytest-xdist, ``--dist loadgroup``) the system
tests share one group, so one worker runs them one at a time: each starts several processes (a rehearsal
starts five), and two at once on a 2-core machine would only slow each other past their timeouts. The
system files in ``_LIGHT_SYSTEM`` start one short process per test (a CLI error, a signal) and go to
any worker."""

from pathlib import Path

import pytest

from corobot.shared.threads import single_threaded_blas

single_threaded_blas()  # before numpy loads BLAS, so it loads with one thread

_LAYERS = ("unit", "integration", "system")
_TESTS = Path(__file__).parent
_LIGHT_SYSTEM = {"test_cli.py", "test_signals.py"}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        try:
            layer = Path(item.path).relative_to(_TESTS).parts[0]
        except ValueError:
            continue
        if layer in _LAYERS:
            item.add_marker(getattr(pytest.mark, layer))
        if layer == "system" and Path(item.path).name not in _LIGHT_SYSTEM:
            item.add_marker(pytest.mark.xdist_group("system"))
