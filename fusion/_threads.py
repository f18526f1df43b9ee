"""BLAS limited to one thread around a loop of small products.

On 2-core machines multithreaded BLAS makes the small matrix products of a
filter step or a per-sample pass 5 to 20 times slower; every estimator of
the library runs its loop inside :func:`one_blas_thread`. Internal API of
:mod:`imuarray.fusion` and :mod:`imuarray.calibration`.
"""

from __future__ import annotations

import threading

__all__ = ["one_blas_thread", "available_cores"]


class _OneBlasThread:
    """BLAS limited to one thread while any user of this process runs.

    Reference-counted, so that tasks running in threads of one process (a
    Dask worker with several threads) do not restore each other's limit.
    The libraries are scanned once per process, after numpy's and scipy's
    BLAS are loaded (a full ``threadpool_limits`` scan costs ~1 ms).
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
                self._limit = self._controller.limit(limits=1, user_api="blas")
            self._depth += 1
        return self

    def __exit__(self, *exc):
        with self._lock:
            self._depth -= 1
            if self._depth == 0:
                self._limit.restore_original_limits()
                self._limit = None
        return False


_ONE_BLAS_THREAD = _OneBlasThread()


def one_blas_thread():
    """Context manager: BLAS held at one thread inside, restored after.

    Re-entrant and shared by the threads of a process (the original limits
    come back when the last user leaves).

    Examples
    --------
    >>> from threadpoolctl import threadpool_info
    >>> with one_blas_thread():
    ...     inside = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    >>> set(inside) <= {1}
    True
    """
    return _ONE_BLAS_THREAD


def available_cores(limit=4):
    """The cores this process may use (its CPU affinity where the system
    reports it), at most ``limit``: the default thread count of the passes
    over the samples."""
    import os

    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, int(limit)))
