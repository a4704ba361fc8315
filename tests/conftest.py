"""Test-wide settings: single-threaded BLAS (our matrices are tiny; threads only add jitter)."""

from threadpoolctl import threadpool_limits

threadpool_limits(1)
