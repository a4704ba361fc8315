"""One BLAS thread per corobot process, set in one place.

Why: corobot's matrices are tiny (an image's 150 patches against 48 words, a 10 x 10 Newton step), so
BLAS threads only hand the work back and forth, add jitter, and fight a study's other workers. And a
product split across threads sums in another order, so its last bits, and a planner choice that hangs
on them, would depend on the machine's core count.

Why not only ``threadpoolctl.threadpool_limits(1)``: it limits the libraries already loaded, and numpy
loads OpenBLAS on its first import. Called before that (the CLI, the tests' conftest), it limited
nothing, and BLAS ran with a thread per core. So :func:`single_threaded_blas` also sets the libraries'
environment variables, which they read when they load (here and in every process started from here),
and then limits whatever is loaded already.
"""

from __future__ import annotations

import os

# read by OpenBLAS, OpenMP, MKL, BLIS and Apple's Accelerate when they load
BLAS_THREAD_VARIABLES = (
    "OPENBLAS_NUM_THREADS",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)


def single_threaded_blas() -> None:
    """One BLAS thread from now on: for the libraries loaded later (the environment) and those loaded."""
    for name in BLAS_THREAD_VARIABLES:
        os.environ[name] = "1"
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
