"""A whole recording through the streaming filter: the loop of
:meth:`imuarray.fusion.ekf.ArrayEKF.run`, over the filter's public methods.
"""

from __future__ import annotations

import logging

import numpy as np

from imuarray.errors import FilterDivergence
from imuarray.fusion._threads import one_blas_thread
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
    it = iter(source)
    if progress:
        import sys

        from tqdm import tqdm
        it = tqdm(it, total=_length(source), file=sys.stderr, unit="sample",
                  desc="filter")
    K = ekf.n_accel
    rec = {k: [] for k in ("t", "x", "sd", "nis", "dof")}
    gated_a = np.zeros(K, int)
    gated_g = None
    t_prev = None
    n_done = n_skipped = 0
    with one_blas_thread():
        for sample in it:
            t = float(sample.time)
            if t_prev is not None:
                if not t > t_prev:
                    n_skipped += 1
                    log.warning("sample at t=%.9f s is not after t=%.9f s; skipped",
                                t, t_prev)
                    continue
            elif initialize:
                ekf.initialize(sample.accel, sample.gyro,
                                accel_valid=sample.accel_valid,
                                gyro_valid=sample.gyro_valid)
            try:
                if t_prev is not None:
                    ekf.predict(t - t_prev)
                res = ekf.update(sample.accel, sample.gyro,
                                  accel_valid=sample.accel_valid,
                                  gyro_valid=sample.gyro_valid)
            except FilterDivergence as exc:
                raise FilterDivergence(f"at t={t:.6f} s: {exc}") from exc
            if gated_g is None:
                gated_g = np.zeros(res.gyro_gated.size, int)
            gated_a += res.accel_gated
            gated_g += res.gyro_gated
            if n_done % decimate == 0:
                # one copy of the state; split into motion and positions at the end
                rec["t"].append(t)
                rec["x"].append(ekf.x)
                if sd_held is None or (n_done // decimate) % std_every == 0:
                    sd_held = np.sqrt(np.diagonal(ekf.position_cov, axis1=1, axis2=2))
                rec["sd"].append(sd_held)
                rec["nis"].append(res.nis)
                rec["dof"].append(res.dof)
            n_done += 1
            t_prev = t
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
        n_samples=n_done, n_skipped=n_skipped, final_positions=ekf.positions,
        final_position_cov=ekf.position_cov)


def _length(source):
    try:
        return len(source)
    except TypeError:
        return None
