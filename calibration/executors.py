"""Where the tasks of a Monte Carlo study or a fleet run execute: any
:class:`concurrent.futures.Executor`, and the helpers both kinds of run
share (the task loop, BLAS limited to one thread per task, the progress
bar). The public name is :class:`SerialExecutor`; the rest is internal API
of :mod:`.montecarlo` and :mod:`.fleet`.

The executor is

- ``None``: a local :class:`~concurrent.futures.ProcessPoolExecutor` with
  ``os.cpu_count()`` workers (fewer when there are fewer tasks), started and
  shut down by the call;
- :class:`SerialExecutor`: every task in the calling process, in order
  (debuggers and profilers work; nothing is pickled);
- any other executor, e.g. a Dask cluster's
  ``dask.distributed.Client(address).get_executor()``; the caller owns it.

Every task runs with one BLAS thread (``threadpoolctl``, set inside the
task, restored after it) and one calibration thread (``calibrate(...,
workers=1)`` unless the caller asks for more): workers do not fight over
cores, and a result does not depend on how many threads BLAS had, so the
same seed gives bit-identical numbers in every executor (on machines of one
CPU family; BLAS kernels differ between instruction sets).

What a process or Dask worker runs must be picklable: a module-level
function or a callable object such as :class:`.montecarlo.AccuracyTrial`.
The local pool uses the platform's start method: with ``fork`` (Linux,
Python < 3.14) a function defined in a notebook cell works; with
``forkserver`` or ``spawn`` (Python >= 3.14, macOS, Windows) define it in a
module the workers can import. Dask ships functions with cloudpickle, so
notebook functions work there too.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import contextmanager

log = logging.getLogger(__name__)

__all__ = ["SerialExecutor", "ONE_BLAS_THREAD", "executor_for", "drive", "progress_bar",
           "failure_reason"]


class SerialExecutor(Executor):
    """Run every submitted call at once in the calling thread.

    For debugging and for small jobs: no process is started and nothing is
    pickled. ``submit`` returns a finished future (holding the result or the
    exception).

    Examples
    --------
    >>> SerialExecutor().submit(pow, 2, 10).result()
    1024
    """

    def submit(self, fn, /, *args, **kwargs):
        future = Future()
        future.set_running_or_notify_cancel()
        try:
            result = fn(*args, **kwargs)
        except Exception as exc:  # handed to the caller through the future
            future.set_exception(exc)
        else:
            future.set_result(result)
        return future


class OneBlasThread:
    """BLAS limited to one thread while any task of this process runs.

    Reference-counted, so that tasks running in threads of one worker (a
    Dask worker with several threads) do not restore each other's limit.
    The libraries are scanned once per process, after numpy's and scipy's
    BLAS are loaded (a full ``threadpool_limits`` scan costs ~1 ms a task).
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._depth = 0
        self._controller = None
        self._limit = None

    def __enter__(self):
        with self._lock:
            if self._depth == 0:
                if self._controller is None:
                    import scipy.linalg  # noqa: F401 - load scipy's own BLAS before the scan
                    from threadpoolctl import ThreadpoolController

                    self._controller = ThreadpoolController()
                self._limit = self._controller.limit(limits=1)
            self._depth += 1
        return self

    def __exit__(self, *exc):
        with self._lock:
            self._depth -= 1
            if self._depth == 0:
                self._limit.restore_original_limits()
                self._limit = None
        return False


ONE_BLAS_THREAD = OneBlasThread()


@contextmanager
def executor_for(executor, n_tasks):
    """The caller's executor, or a process pool owned (and shut down) here."""
    if executor is not None:
        if not isinstance(executor, Executor):
            raise TypeError(f"executor must be a concurrent.futures.Executor (or None for a "
                            f"local process pool); got {type(executor).__name__}")
        yield executor
        return
    workers = max(1, min(os.cpu_count() or 1, n_tasks))
    pool = ProcessPoolExecutor(max_workers=workers)
    log.info("local process pool with %d workers", workers)
    try:
        yield pool
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def drive(executor, fn, tasks, handle):
    """Submit ``fn(*task)`` for every task and call ``handle(i, future)`` in
    this thread as each finishes (also between submissions, so a serial
    executor reports as it goes). Whatever is still pending when ``handle``
    raises (or on KeyboardInterrupt) is cancelled."""
    done = queue.SimpleQueue()
    futures = []
    handled = 0
    try:
        for i, task in enumerate(tasks):
            future = executor.submit(fn, *task)
            futures.append(future)
            future.add_done_callback(lambda _, i=i: done.put(i))
            while True:  # handle what has finished meanwhile
                try:
                    j = done.get_nowait()
                except queue.Empty:
                    break
                handle(j, futures[j])
                handled += 1
        while handled < len(futures):
            try:
                j = done.get(timeout=0.2)  # a timeout keeps Ctrl-C responsive
            except queue.Empty:
                continue
            handle(j, futures[j])
            handled += 1
    finally:
        for future in futures:
            future.cancel()


def progress_bar(progress, total, desc, unit):
    """A tqdm bar on stderr over ``total`` tasks, shown only with ``progress``."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not progress, leave=False)


def failure_reason(exc):
    """An exception as one line, ``"TypeName: message"``, for a summary row."""
    text = " ".join(str(exc).split()) or "(no message)"
    return f"{type(exc).__name__}: {text}"
