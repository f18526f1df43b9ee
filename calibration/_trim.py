"""The robust second pass of :func:`.calibrate.calibrate` (``trim=c``): the
moving accelerometer readings whose residual exceeds ``c`` times their
triad's residual RMS are left out, and the samples that lose too much of
their array dropped.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from imuarray.calibration import solvers
from imuarray.errors import CalibrationError

log = logging.getLogger(__name__)

__all__ = ["check_trim", "trim_accel"]


def check_trim(trim):
    """``trim`` as a float > 1, or None."""
    if trim is None:
        return None
    ok = (isinstance(trim, (int, float, np.integer, np.floating))
          and not isinstance(trim, (bool, np.bool_)) and np.isfinite(trim) and trim > 1)
    if not ok:
        raise ValueError(f"trim must be None (off) or a finite number > 1, the residual "
                         f"threshold in units of each triad's residual RMS (e.g. 2 or 3); "
                         f"got {trim!r}")
    return float(trim)


def trim_accel(data, st, trim, reference, seg_id, *, chunk=20000):
    """The robust second pass's data: every accelerometer reading whose
    residual at ``st`` exceeds ``trim`` × its triad's residual RMS (per axis,
    over the triad's valid readings) on any axis marked invalid, then the
    samples that lose the reference triad or fall below 3 accelerometers
    dropped (with their motion and time segment).

    Returns
    -------
    data : Data
        A new instance (no cached structured accumulation); the poses are
        the same arrays.
    st : solvers.State
        ``st`` with the dropped samples' motion removed.
    seg_id : ndarray, shape (n_kept,)
    counts : dict
        ``trim``, ``trimmed_accel_readings``, ``trimmed_samples``.
    """
    n, K = data.accel_valid.shape
    dev = np.empty((n, K))  # largest-axis |residual|, m/s²
    ss = np.zeros(K)
    for a in range(0, n, chunk):
        rows = slice(a, min(a + chunk, n))
        ea, _, _ = solvers.dynamic_residuals(st.prm, st.x[rows], data, rows)
        ea = ea * data.accel_std[None, :, None]  # whitened → m/s² (0 where invalid)
        dev[rows] = np.abs(ea).max(axis=2)
        ss += (ea ** 2).sum(axis=(0, 2))
    axes = data.accel_axes()
    rms = np.sqrt(ss / np.maximum(axes.sum(axis=(0, 2)), 3))
    bad = axes.any(axis=2) & (dev > trim * rms[None])
    av = data.accel_valid & ~bad
    keep = av[:, reference] & (av.sum(axis=1) >= 3) & data.gyro_axes().any(axis=(1, 2))
    counts = {"trim": trim, "trimmed_accel_readings": int(bad.sum()),
              "trimmed_samples": int(n - keep.sum())}
    log.info("trim=%g: %d of %d moving accelerometer readings above the threshold, %d of %d "
             "samples dropped", trim, counts["trimmed_accel_readings"],
             int(data.accel_valid.sum()), counts["trimmed_samples"], n)
    if keep.sum() < 10:
        raise CalibrationError(
            f"trim={trim:g} leaves {int(keep.sum())} usable moving samples; give a larger trim "
            "(2 or 3) or none")
    dead = np.flatnonzero(~av[keep].any(axis=0))
    if dead.size:
        raise CalibrationError(
            f"trim={trim:g} leaves accelerometer(s) {', '.join(f'index {k}' for k in dead)} "
            "without a valid moving reading; give a larger trim (2 or 3) or none")
    avx = None if data.accel_axis_valid is None else (data.accel_axis_valid & ~bad[..., None])[keep]
    gvx = None if data.gyro_axis_valid is None else data.gyro_axis_valid[keep]
    new = replace(data, accel=data.accel[keep], gyro=data.gyro[keep], accel_valid=av[keep],
                  gyro_valid=data.gyro_valid[keep], accel_axis_valid=avx, gyro_axis_valid=gvx)
    return new, solvers.State(st.prm, st.x[keep], st.g), seg_id[keep], counts
