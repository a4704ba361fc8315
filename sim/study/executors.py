"""Where the study's units run: this process, a local process pool, or a Dask cluster.

Theory of operation
-------------------
A study is a list of independent *units* (experiment, map, trial); each unit's
rollouts come back as one list of records, which :func:`sim.study.experiment.run_study`
appends to ``results.jsonl`` in one fsynced write the moment it arrives. So
the executor's only job is to run ``fn`` over the units and yield each result
as soon as it is done, in any order; whatever it is, an interrupted study
resumes from the units on disk.

* ``scheduler=None``: ``workers == 1`` runs the units here, one after another;
  otherwise a ``spawn`` :class:`multiprocessing.pool.Pool` of ``workers``
  processes (the default, and what the study always did).
* ``scheduler="local"``: a :class:`distributed.LocalCluster` of ``workers``
  single-threaded worker processes on this host; the same code path as a
  real cluster, for trying it out and for measuring scale-out.
* ``scheduler="tcp://HOST:8786"``: a running Dask scheduler (``dask scheduler``
  on one host, ``dask worker tcp://HOST:8786 --nthreads 1`` on each of the
  others, every host with corobot installed at the same version). One task per
  unit, results streamed back with :func:`distributed.as_completed`; a worker
  that dies has its unit rerun elsewhere by the scheduler.

Every unit runs with single-threaded BLAS (the matrices are tiny; BLAS
threads only fight the other workers), in each worker, whatever started it.
"""

from __future__ import annotations

import contextlib
import os
from typing import Any, Callable, Iterable, Iterator, Sequence

from corobot.shared.errors import ConfigError, FaultError
from corobot.shared.threads import single_threaded_blas


class _SingleThreaded:
    """``fn`` with single-threaded BLAS around it: picklable (module level), for any executor."""

    def __init__(self, fn: Callable[[Any], Any]) -> None:
        self.fn = fn

    def __call__(self, unit: Any) -> Any:
        single_threaded_blas()
        return self.fn(unit)


def check_scheduler(scheduler: str | None) -> str | None:
    """``None``, ``"local"`` or a ``tcp://HOST:PORT`` address; ConfigError naming ``--scheduler`` otherwise."""
    if scheduler is None or scheduler == "local":
        return scheduler
    if not isinstance(scheduler, str) or not scheduler.startswith(("tcp://", "tls://", "inproc://")):
        raise ConfigError(
            "--scheduler", f"expected 'local' or a Dask scheduler address like tcp://10.0.0.5:8786, got {scheduler!r}"
        )
    return scheduler


@contextlib.contextmanager
def unit_results(
    fn: Callable[[Any], list[dict]], units: Sequence[Any], *, workers: int | None = None, scheduler: str | None = None
) -> Iterator[Iterable[list[dict]]]:
    """Yields an iterable of ``fn(unit)`` results, each as soon as it is done (any order).

    The executor is shut down on leaving the block, also when the caller stops early (Ctrl-C).
    Raises FaultError naming the address when no Dask scheduler answers there.
    """
    scheduler = check_scheduler(scheduler)
    workers = workers or os.cpu_count() or 1
    task = _SingleThreaded(fn)
    if scheduler is None:
        if workers == 1 or len(units) <= 1:
            yield map(task, units)
            return
        from multiprocessing import get_context

        pool = get_context("spawn").Pool(workers)
        try:
            yield pool.imap_unordered(task, units)
        finally:
            pool.terminate()
            pool.join()
        return
    with _dask_client(scheduler, workers) as client:
        yield _streamed(client, task, units)


@contextlib.contextmanager
def _dask_client(scheduler: str, workers: int) -> Iterator[Any]:
    import logging

    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.ERROR)  # its INFO lines would bury the progress bar
    if scheduler == "local":
        # processes, one thread each: rollouts are pure Python + tiny numpy, the GIL would serialise threads
        with (
            LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            ) as cluster,
            Client(cluster) as client,
        ):
            yield client
        return
    try:
        client = Client(scheduler, timeout=10)
    except (OSError, TimeoutError) as exc:
        raise FaultError(
            f"no Dask scheduler answered at {scheduler} (--scheduler) within 10 s: is "
            f"`dask scheduler` running there? ({exc})"
        ) from None
    try:
        yield client
    finally:
        client.close()


def _streamed(client: Any, task: Callable[[Any], list[dict]], units: Sequence[Any]) -> Iterator[list[dict]]:
    from distributed import as_completed

    futures = [client.submit(task, unit, pure=False) for unit in units]
    try:
        for future in as_completed(futures):
            yield future.result()  # a unit that raised raises here, as with the process pool
            future.release()  # its records are on disk now: the cluster need not keep them
    finally:
        client.cancel([f for f in futures if not f.done()])
