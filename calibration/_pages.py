"""numpy's transparent huge pages off while a calibration runs.

numpy asks the kernel for transparent huge pages (``madvise(MADV_HUGEPAGE)``)
for every array of 4 MB or more. A calibration allocates and frees hundreds
of such temporaries (the per-chunk pieces of every accumulation, the timing
fits' tables); glibc gives the worker threads' arenas back to the kernel
between passes, so many of them land on fresh pages, and where the kernel
compacts memory for a huge page on demand (``defrag`` set to ``madvise``, a
common default) each fresh huge page can wait for that compaction. The time
is the kernel's (system CPU), it varies from call to call with the state of
the machine's memory, and a calibration that makes more passes pays it
more often. Measured on the shared 2-core development machine (KVM guest),
MIMU4444 exp_1, two workers, four calibrations of each kind in one process,
twice: the default calibration spent 0.44–1.25 s of kernel time with huge
pages and 0.12–0.18 s without, its user time 3.3–3.6 s either way; the
calibration without timing, offsets and weights 0.01–0.08 s with them and
0.07–0.11 s without, its user time 1.8–2.0 s (``benchmarks/RESULTS_timing.md``,
"Speed of the default calibration"). Small pages change where the numbers
are stored, never the numbers.

Internal API of :mod:`imuarray.calibration`.
"""

from __future__ import annotations

import importlib
import threading

__all__ = ["small_pages"]


def _hugepage_setter():
    """numpy's switch of its huge-page advice (``_set_madvise_hugepage``,
    which returns the previous setting), or None where this numpy has none."""
    for name in ("numpy._core.multiarray", "numpy.core.multiarray"):
        try:
            mod = importlib.import_module(name)
        except ImportError:
            continue
        setter = getattr(mod, "_set_madvise_hugepage", None)
        if setter is not None:
            return setter
    return None


class _SmallPages:
    """Huge-page advice off while any user of this process runs.

    Reference-counted, so that calibrations running in threads of one process
    do not restore each other's setting: the setting found by the first user
    comes back when the last one leaves."""

    def __init__(self):
        self._lock = threading.Lock()
        self._depth = 0
        self._saved = None
        self._setter = _hugepage_setter()

    def __enter__(self):
        with self._lock:
            if self._depth == 0 and self._setter is not None:
                self._saved = bool(self._setter(False))
            self._depth += 1
        return self

    def __exit__(self, *exc):
        with self._lock:
            self._depth -= 1
            if self._depth == 0 and self._setter is not None:
                self._setter(self._saved)
        return False


_SMALL_PAGES = _SmallPages()


def small_pages():
    """Context manager: numpy's huge-page advice off inside, restored after.

    Re-entrant and shared by the threads of a process. Without numpy's
    switch (another numpy version) it does nothing.

    Examples
    --------
    >>> import numpy as np
    >>> with small_pages():
    ...     x = np.zeros((1024, 1024))  # 8 MB, on ordinary pages
    >>> float(x.sum())
    0.0
    """
    return _SMALL_PAGES
