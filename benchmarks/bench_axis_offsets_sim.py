"""The streaming filters with every accelerometer axis at its own sensing
point, on simulated logs whose bottom-side triads read their x and y axes
``--inject-um`` further along their own axis (as the real board does,
``benchmarks/RESULTS_size_effect.md``): which formulation to use.

Variants, each filter from the nominal layout (the online filter) or 1 mm
off it (``ArrayEKF``):

* ``none``: one sensing point per triad (the offsets ignored);
* ``exact``: the offsets' term in the model and in its motion Jacobian
  (``axis_offsets=``, the library's);
* ``corrected``: the term in the model but not in the Jacobian, i.e. the
  readings corrected by the term at the motion the filter linearises at
  (the ``ArrayEKF``'s prediction, the online filter's iterated per-sample
  motion);
* ``reversed``: the exact term with the offsets' sign flipped (a control).

Printed: RMS error of the 21 non-reference position coordinates against
the truth at the end, their NEES (the online filter's full covariance, the
``ArrayEKF``'s per-triad blocks), the online filter's misfit scale κ and
mean NIS/dof, and CPU per sample.

Run::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/bench_axis_offsets_sim.py \\
        [--seeds 0 1 2 3] [--duration 30] [--timing off|auto] [--filters online ekf]
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import time

import numpy as np

VARIANTS = ("none", "exact", "corrected", "reversed")


@contextlib.contextmanager
def offset_jacobian_left_out():
    """Inside: both filters take the offsets' term in their readings' model
    but not in its motion Jacobian (the ``corrected`` variant)."""
    from imuarray.fusion import _ekf_state, _online_parts, _online_timed, online
    from imuarray.fusion.model import axis_offset_linearization

    def value_only(w, dw, offsets):
        u, J = axis_offset_linearization(w, dw, offsets)
        return u, np.zeros_like(J)

    modules = (online, _online_parts, _online_timed, _ekf_state)
    for m in modules:
        m.axis_offset_linearization = value_only
    try:
        yield
    finally:
        for m in modules:
            m.axis_offset_linearization = axis_offset_linearization


def injected(K, along):
    """(K, 3, 3) m: the odd triads' x and y axes ``along`` m out along themselves."""
    d = np.zeros((K, 3, 3))
    d[1::2, 0, 0] = d[1::2, 1, 1] = along
    return d


def _offsets_for(variant, d):
    return {"none": None, "exact": d, "corrected": d, "reversed": -d}[variant]


def online_case(seed, duration, timing, d):
    from imuarray.calibration.solvers import truth_in_gauge
    from imuarray.datasets import mimu4444
    from imuarray.datasets.simulator import Regime
    from imuarray.fusion._threads import one_blas_thread
    from imuarray.fusion.online import OnlineCalibrator

    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"), n_poses=12, axis_offsets=d)
    if timing == "off":
        regime = dataclasses.replace(regime, timing=None)
    log = regime.simulate(mimu4444(corners=True), duration=duration, seed=seed)
    tr = log.truth
    truth = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain,
                           tr.gyro_bias).r
    for v in VARIANTS:
        with (offset_jacobian_left_out() if v == "corrected" else contextlib.nullcontext()):
            f = OnlineCalibrator(log.board.positions, n_gyro=log.n_gyro, timing=timing,
                                 axis_offsets=_offsets_for(v, d))
            t0 = time.process_time()
            with one_blas_thread():
                res = f.run(log)
            cpu = time.process_time() - t0
        e = (res.final_positions - truth)[1:].ravel()
        nees = e @ np.linalg.solve(res.final_position_cov.reshape(21, 21), e)
        yield v, dict(rms=np.sqrt(np.mean(e ** 2)), nees=nees, kappa=res.misfit_scale,
                      nis=res.mean_nis_dof, cpu=cpu / max(res.n_used, 1),
                      locked=f.timing_locked)


def ekf_case(seed, duration, d, rate=62.5):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_ekf import ACCEL_STD, GYRO_STD, board8, handheld_motion, samples

    from imuarray.fusion.ekf import ArrayEKF
    from imuarray.fusion.model import accel_physical, axis_offset_accel

    rng = np.random.default_rng(seed)
    r = board8()
    n = int(duration * rate)
    t = np.arange(n) / rate
    s, w, dw = handheld_motion(rng, t)
    accel = (accel_physical(s, w, dw, r) + axis_offset_accel(w, dw, d)
             + ACCEL_STD * rng.standard_normal((n, 8, 3)))
    gyro = w[:, None, :] + GYRO_STD * rng.standard_normal((n, 8, 3))
    r0 = r + 1e-3 * rng.standard_normal(r.shape)
    r0[0] = 0.0
    data = samples(t, accel, gyro)
    for v in VARIANTS:
        with (offset_jacobian_left_out() if v == "corrected" else contextlib.nullcontext()):
            f = ArrayEKF(r0, accel_std=ACCEL_STD, gyro_std=GYRO_STD,
                         axis_offsets=_offsets_for(v, d))
            t0 = time.process_time()
            res = f.run(data)
            cpu = time.process_time() - t0
        err = res.final_positions - r
        nees = sum(e @ np.linalg.solve(C, e) for e, C in zip(err[1:], res.final_position_cov[1:]))
        yield v, dict(rms=np.sqrt(np.mean(err[1:] ** 2)), nees=nees, kappa=np.nan,
                      nis=float(np.mean(res.nis / np.maximum(res.dof, 1))), cpu=cpu / n,
                      locked=False)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--timing", default="off", choices=["off", "auto"],
                    help="online filter: the regime's read-out timing and the filter's")
    ap.add_argument("--filters", nargs="+", default=["online", "ekf"], choices=["online", "ekf"])
    ap.add_argument("--inject-um", type=float, default=500.0)
    a = ap.parse_args(argv)
    d = injected(8, a.inject_um * 1e-6)
    print(f"machine: {os.uname().nodename}, {os.cpu_count()} cores; load average "
          f"{os.getloadavg()[0]:.2f}; {a.duration:g} s, timing {a.timing}, offsets "
          f"{a.inject_um:g} µm")
    print("| filter | seed | variant | RMS error (µm) | NEES (21) | κ | NIS/dof | ms CPU per sample |")
    print("|---|---|---|---|---|---|---|---|")
    for name in a.filters:
        for seed in a.seeds:
            rows = (online_case(seed, a.duration, a.timing, d) if name == "online"
                    else ekf_case(seed, a.duration, d))
            for v, o in rows:
                print(f"| {name} | {seed} | {v} | {1e6 * o['rms']:.1f} | {o['nees']:.1f} | "
                      f"{o['kappa']:.2f} | {o['nis']:.3f} | {1e3 * o['cpu']:.2f} |", flush=True)
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
