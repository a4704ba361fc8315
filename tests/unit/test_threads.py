"""One BLAS thread in every corobot process (shared/threads.py), including the tests' own.

threadpoolctl limits only the libraries already loaded: called before numpy's first import it limits
nothing, and BLAS starts a thread per core (results then hang on the core count in their last bits)."""

import json
import subprocess
import sys

from threadpoolctl import threadpool_info


def _blas_threads_after(code: str) -> list[int]:
    probe = f"""{code}
import json, numpy
from threadpoolctl import threadpool_info
print(json.dumps([i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]))
"""
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_the_test_suite_runs_with_one_blas_thread():
    import numpy  # noqa: F401  (its BLAS loaded, whichever test ran first)

    blas = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    assert blas and set(blas) == {1}


def test_limiting_before_numpy_loads_holds_once_it_loads():
    code = "from corobot.shared.threads import single_threaded_blas\nsingle_threaded_blas()"
    assert set(_blas_threads_after(code)) == {1}


def test_a_cli_command_that_loads_numpy_late_gets_one_blas_thread():
    """``corobot plot`` imports numpy only once it runs; its BLAS still has one thread (the exit status of
    a missing study folder is beside the point: the limit is set before the command runs)."""
    code = "import os\nfrom corobot import cli\ncli.main(['plot', os.devnull + '/no-such-study'])"
    assert set(_blas_threads_after(code)) == {1}
