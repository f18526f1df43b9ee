"""How much the streaming filter's read-out timing gain on the hand-held
regime moves with rounding-level changes of the readings it is given.

The records of ``tests/test_ekf_timing.py``: seeded 8 s records of
``Regime.preset("mimu4444-handheld")`` without poses, the filter
(``ArrayEKF.from_calibration``) from the truth with 50 µm prior σ. Per
record the readings as the timing corrects them (``readout.correct_log``,
what ``run()`` does with ``timing="auto"``) and the raw ones go to the
timing-free filter as they are and ``--draws`` times with 1e-12 m/s² and
1e-13 rad/s of seeded noise added (the size of the differences between
two implementations of the timed solve). Printed per record: the final
position error (RMS over the non-reference coordinates) with and without
the timing, their ratio for every draw, the largest move of the final
positions over the draws, and the share of accelerometer triad updates the
gate left out; then the median ratio of every draw over the records, the
number of records below 1, and the largest swing of a record's ratio.

``--subtraction`` runs the gate's second stage with the leave-one-out
covariance ``R − H P⁺ Hᵀ`` formed by subtraction from ``P⁺ = Λ⁺⁻¹`` (the
formulation the library replaced) instead of the library's, to compare.

Usage::

    nice python benchmarks/bench_ekf_timing_rounding.py [--seeds 1 12] [--draws 2]
        [--subtraction]
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import platform
from pathlib import Path

import numpy as np

from imuarray.datasets import ArrayLog, mimu4444
from imuarray.datasets.simulator import Regime
from imuarray.fusion import _ekf_update
from imuarray.fusion.ekf import ArrayEKF


def truth_calibration(log_):
    """The simulator's truth as a calibration, built as the test builds it
    (``tests/test_ekf_timing.py``)."""
    spec = importlib.util.spec_from_file_location(
        "test_ekf_timing", Path(__file__).resolve().parents[1] / "tests" / "test_ekf_timing.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod._truth_calibration(log_)


def subtraction_leave_one_out(self, sol, J, C, keep, nu):
    """The leave-one-out statistic with ``R − H P⁺ Hᵀ`` by subtraction."""
    from imuarray.fusion._batched import quadratic3
    from imuarray.fusion._ekf_state import spd_inverse_from_factor

    P = spd_inverse_from_factor(sol.L, reversed_order=True)
    dx = sol.dx
    K = self.n_accel
    dr = np.zeros((K, 3))
    dr[self._nonref] = dx[self._pos].reshape(-1, 3)
    eps = nu - J @ dx[:9] - dr @ C.T
    if self._bias is not None:
        eps -= dx[self._own[:, 3:6]]
    S = np.empty((K, 3, 3))
    self._kernels().triad_stats(J, C, np.zeros((K, 3)), self._accel_var, keep,
                                np.ascontiguousarray(P[:9]), self._own_blocks(P), self._own,
                                self._own_kind, S, np.empty(K))
    D = -S[keep]
    D[:, [0, 1, 2], [0, 1, 2]] += 2.0 * self._accel_var[keep]
    out = np.zeros(K)
    out[keep] = quadratic3(D, eps[keep])
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs=2, default=[1, 12], help="range, end excluded")
    ap.add_argument("--draws", type=int, default=2)
    ap.add_argument("--subtraction", action="store_true")
    args = ap.parse_args(argv)
    if args.subtraction:
        _ekf_update.GatedUpdate._leave_one_out = subtraction_leave_one_out
    print(f"# {platform.node()}, numpy {np.__version__}, leave-one-out "
          f"{'by subtraction' if args.subtraction else 'of the library'}")
    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"), n_poses=0)
    ratios, swings = [], []
    for seed in range(*args.seeds):
        log_ = regime.simulate(mimu4444(corners=True), duration=8.0, seed=seed)
        cal = truth_calibration(log_)
        ya, yg = ArrayEKF.from_calibration(cal).readout.correct_log(
            log_.time, log_.accel, log_.gyro, log_.accel_valid, log_.gyro_valid)
        rng = np.random.default_rng(seed)
        res = {}
        for timed, (a, g) in ((True, (ya, yg)), (False, (log_.accel, log_.gyro))):
            for d in range(args.draws + 1):
                da = 0.0 if d == 0 else 1e-12 * rng.standard_normal(a.shape)
                dg = 0.0 if d == 0 else 1e-13 * rng.standard_normal(g.shape)
                res[timed, d] = ArrayEKF.from_calibration(cal, timing=False).run(ArrayLog(
                    log_.time, a + da, g + dg, board=log_.board, accel_valid=log_.accel_valid,
                    gyro_valid=log_.gyro_valid))
        err = {k: np.sqrt(np.mean((r.final_positions - cal.positions)[1:] ** 2))
               for k, r in res.items()}
        r = np.array([err[True, d] / err[False, d] for d in range(args.draws + 1)])
        move = max(np.abs(res[t, d].final_positions - res[t, 0].final_positions).max()
                   for t in (True, False) for d in range(1, args.draws + 1))
        gated = np.mean([res[k].accel_gated.sum() / (res[k].n_samples * len(cal.positions))
                         for k in res])
        ratios.append(r)
        swings.append(r.max() - r.min())
        print(f"seed {seed:3d}: error with / without timing {err[True, 0] * 1e6:7.1f} / "
              f"{err[False, 0] * 1e6:7.1f} um, ratio per draw {np.round(r, 3)}, final positions "
              f"move up to {move * 1e6:.4f} um, gated {gated:.2f}", flush=True)
    R = np.array(ratios)
    print(f"median ratio per draw {np.round(np.median(R, axis=0), 3)}, records below 1 "
          f"{(R < 1).sum(axis=0)} of {len(R)}, largest swing of a record's ratio "
          f"{max(swings):.3f}")


if __name__ == "__main__":
    main()
