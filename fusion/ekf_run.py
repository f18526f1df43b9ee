"""A whole recording through the streaming filter: the loop of
:meth:`imuarray.fusion.ekf.ArrayEKF.run`.

A source that holds its samples as arrays (an ``ArrayLog``) is checked once
and its rows go to the filter's unchecked update
(``GatedUpdate._update_core``, :mod:`imuarray.fusion._ekf_update`) with one
set of result buffers for the whole run; any other iterable of samples goes
through the public :meth:`~imuarray.fusion.ekf.ArrayEKF.update`, sample by
sample. Both give the same filter, bit for bit (``tests/test_ekf_run.py``).
With read-out timing (:attr:`~imuarray.fusion.ekf.ArrayEKF.readout`) the
readings of the whole source are first brought to the frame instants
(:mod:`imuarray.fusion._ekf_timing`), an iterable source read into arrays
for it.
"""

from __future__ import annotations

import logging

import numpy as np

from imuarray.errors import FilterDivergence
from imuarray.fusion._threads import one_blas_thread
from imuarray.fusion._ekf_update import update_buffers
from imuarray.fusion.results import FilterResult

__all__ = ["run_filter"]

log = logging.getLogger("imuarray.fusion.ekf")


def run_filter(ekf, source, *, progress=False, decimate=1, initialize=True, std_every=100):
    """Filter a whole recording with ``ekf``, keeping every ``decimate``-th
    state; see :meth:`imuarray.fusion.ekf.ArrayEKF.run`.

    Parameters
    ----------
    ekf : ArrayEKF — advanced in place
    source : iterable of samples (``time``, ``accel``, ``gyro``,
        ``accel_valid``, ``gyro_valid``)
    progress, decimate, initialize, std_every : as :meth:`~imuarray.fusion.ekf.ArrayEKF.run`

    Returns
    -------
    FilterResult
    """
    decimate, std_every = int(decimate), int(std_every)
    if decimate < 1:
        raise ValueError(f"decimate must be >= 1; got {decimate}")
    if std_every < 1:
        raise ValueError(f"std_every must be >= 1; got {std_every}")
    sd_held = None
    if progress:
        import sys

        from tqdm import tqdm
    K = ekf.n_accel
    rec = {k: [] for k in ("t", "x", "sd", "nis", "dof")}
    arrays = _log_arrays(source, K)
    if ekf.readout is not None:
        # every sample's readings at the frame's instant, before the loop
        # (imuarray.fusion._ekf_timing): an iterable source is read in first
        if arrays is None:
            arrays = _read_arrays(source, K)
        time_, accel, gyro, accel_valid, gyro_valid = arrays
        accel, gyro = ekf.readout.correct_log(time_, accel, gyro, accel_valid, gyro_valid)
        arrays = time_, accel, gyro, accel_valid, gyro_valid
    if arrays is not None:
        # a log held in arrays: its rows go to the update as they are (checked
        # once here), into one set of output buffers
        time_, accel, gyro, accel_valid, gyro_valid = arrays
        rows = zip(time_.tolist(), accel, gyro, accel_valid, gyro_valid)
        if progress:
            rows = tqdm(rows, total=time_.size, file=sys.stderr, unit="sample", desc="filter")
        out = update_buffers(K, gyro.shape[1])
        gated_step_a, gated_step_g = out[7], out[8]
        core = ekf._update_core
    else:
        rows = ((sample.time, sample.accel, sample.gyro, sample.accel_valid,
                 sample.gyro_valid) for sample in source)
        if progress:
            rows = tqdm(rows, total=_length(source), file=sys.stderr, unit="sample",
                        desc="filter")
        core = None
    gated_a = np.zeros(K, int)
    gated_g = None
    t_prev = None
    n_done = n_skipped = 0
    with one_blas_thread():
        for t, accel_i, gyro_i, av, gv in rows:
            t = float(t)
            if t_prev is not None:
                if not t > t_prev:
                    n_skipped += 1
                    log.warning("sample at t=%.9f s is not after t=%.9f s; skipped",
                                t, t_prev)
                    continue
            elif initialize:
                ekf.initialize(accel_i, gyro_i, accel_valid=av, gyro_valid=gv)
            try:
                if t_prev is not None:
                    ekf.predict(t - t_prev)
                if core is None:
                    res = ekf.update(accel_i, gyro_i, accel_valid=av, gyro_valid=gv)
                    nis, dof = res.nis, res.dof
                    gated_step_a, gated_step_g = res.accel_gated, res.gyro_gated
                else:
                    nis, dof = core(accel_i, gyro_i, av, gv, out)
            except FilterDivergence as exc:
                raise FilterDivergence(f"at t={t:.6f} s: {exc}") from exc
            if gated_g is None:
                gated_g = np.zeros(gated_step_g.size, int)
            gated_a += gated_step_a
            gated_g += gated_step_g
            if n_done % decimate == 0:
                # one copy of the state; split into motion and positions at the end
                rec["t"].append(t)
                rec["x"].append(ekf.x)
                if sd_held is None or (n_done // decimate) % std_every == 0:
                    # from the factor of this update: changes nothing in the filter
                    sd_held = np.sqrt(ekf.position_var)
                rec["sd"].append(sd_held)
                rec["nis"].append(nis)
                rec["dof"].append(dof)
            n_done += 1
            t_prev = t
        # the final covariance is recovered with LAPACK too: inside the limit
        final_positions, final_cov = ekf.positions, ekf.position_cov
    n_out = len(rec["t"])
    sl = ekf.state_slices()
    X = np.reshape(rec["x"], (n_out, ekf.n_states))
    pos = np.zeros((n_out, K, 3))
    pos[:, [k for k in range(K) if k != ekf.reference]] = X[:, sl["positions"]].reshape(
        n_out, K - 1, 3)
    sd = np.zeros((n_out, K, 3))
    if n_out:
        sd[:] = rec["sd"]
    return FilterResult(
        time=np.asarray(rec["t"], float), omega=X[:, sl["w"]], domega=X[:, sl["dw"]],
        specific_force=X[:, sl["s"]], positions=pos,
        position_std=sd, nis=np.asarray(rec["nis"], float),
        dof=np.asarray(rec["dof"], int), accel_gated=gated_a,
        gyro_gated=np.zeros(0, int) if gated_g is None else gated_g,
        n_samples=n_done, n_skipped=n_skipped, final_positions=final_positions,
        final_position_cov=final_cov)


def _length(source):
    try:
        return len(source)
    except TypeError:
        return None


def _read_arrays(source, K):
    """An iterable source's samples as the arrays of :func:`_log_arrays`."""
    cols = [[], [], [], [], []]
    for sample in source:
        for c, v in zip(cols, (sample.time, sample.accel, sample.gyro, sample.accel_valid,
                               sample.gyro_valid)):
            c.append(v)
    if not cols[0]:
        return (np.zeros(0), np.zeros((0, K, 3)), np.zeros((0, K, 3)), np.zeros((0, K), bool),
                np.zeros((0, K), bool))
    return (np.asarray(cols[0], float), np.asarray(cols[1], float), np.asarray(cols[2], float),
            np.asarray(cols[3], bool), np.asarray(cols[4], bool))


def _log_arrays(source, K):
    """``(time, accel, gyro, accel_valid, gyro_valid)`` of a source that holds
    them as arrays of consistent shapes ((n,), (n, K, 3), (n, G, 3), (n, K),
    (n, G); an ``ArrayLog``), as float64 / bool arrays with contiguous rows;
    None for any other source (it is then read sample by sample, each sample
    checked by :meth:`~imuarray.fusion.ekf.ArrayEKF.update`)."""
    names = ("time", "accel", "gyro", "accel_valid", "gyro_valid")
    got = [getattr(source, name, None) for name in names]
    if not all(isinstance(v, np.ndarray) for v in got):
        return None
    time_, accel, gyro, av, gv = got
    n = time_.shape[0] if time_.ndim == 1 else -1
    G = gyro.shape[1] if gyro.ndim == 3 else -1
    if (n < 0 or G < 1 or accel.shape != (n, K, 3) or gyro.shape != (n, G, 3)
            or av.shape != (n, K) or gv.shape != (n, G)):
        return None
    return (time_, np.ascontiguousarray(accel, dtype=float),
            np.ascontiguousarray(gyro, dtype=float), np.ascontiguousarray(av, dtype=bool),
            np.ascontiguousarray(gv, dtype=bool))
