"""Efficiency of the default calibration on simulated readings with
read-out timing, against the Cramér–Rao bound that includes the timing
(:func:`imuarray.calibration.simulated_timed_crb`).

The efficiency configurations of ``benchmarks/bench_calibration.py``
(positions model, 100 Hz random motion without static poses) simulated
with every chip's sawtooth and the accelerometer lag
(``benchmarks/bench_timing_efficiency.py`` runs all four with 40 seeds;
``benchmarks/RESULTS_timing_efficiency.md``)."""

import numpy as np
import pytest

from imuarray.calibration import calibrate, position_crb, simulated_timed_crb
from imuarray.datasets import mimu4444, simulate
from imuarray.datasets.readout import ReadoutTiming

PERFECT = dict(accel_gain_std=0, accel_bias_std=0, gyro_gain_std=0, gyro_bias_std=0)


def _runs(K, seconds, seeds, timing):
    """Per run: squared errors, timed-bound and plain-bound variances of
    the non-reference coordinates, whether the timing was estimated, and
    the reported σ's variances."""
    out = []
    for seed in seeds:
        lg = simulate(mimu4444(corners=K == 8), duration=seconds, rate=100.0, seed=seed,
                      n_poses=0, timing=ReadoutTiming(), **PERFECT)
        t = lg.truth
        cal = calibrate(lg, model="positions", accel_std=t.accel_std, gyro_std=t.gyro_std,
                        timing=timing)
        err2 = ((np.asarray(cal.positions) - (t.positions - t.positions[0]))[1:] ** 2)
        bound = np.diagonal(simulated_timed_crb(lg), axis1=1, axis2=2)[1:]
        plain = np.diagonal(position_crb(t.w, t.dw, t.positions, accel_std=t.accel_std,
                                         gyro_std=t.gyro_std, n_gyro=lg.n_gyro,
                                         accel_valid=lg.accel_valid,
                                         gyro_axis_valid=lg.gyro_axis_valid),
                            axis1=1, axis2=2)[1:]
        out.append((err2, bound, plain, cal.timing is not None,
                    np.asarray(cal.position_std)[1:] ** 2))
    return out


@pytest.mark.parametrize("K, seconds", [(8, 20.0), (32, 2.0)])
def test_default_is_efficient_against_the_timed_bound(K, seconds):
    """√(mean error²) / √(mean timed bound) over 16 seeded runs × the
    non-reference coordinates is at most 1.20, with the timing found in
    every run; ``timing="off"`` on the same records is at least 1.5 (the
    timing's terms then bias the positions). The reported σ is honest:
    error/σ RMS in [0.9, 1.1] (a σ 20 % off either way leaves it).

    Measured with these seeds: 8 IMUs, 20 s: 0.870 (off 1.922); 32 IMUs,
    2 s: 0.865 (off 2.347); the timed bound's σ is 1.10 and 1.04 times the
    bound of simultaneous readings. error/σ RMS 1.018 and 1.026 with the σ
    widened by the timing's cost (``metadata["timing_position_std_factor"]``);
    Eq. 1's σ on the corrected readings alone gave 1.15 and 1.05 over the
    40 seeds of the benchmark. The slow motion (median |ω̇| about 40 rad/s²) has no
    sample above 200 rad/s²: the timing is found where the gyroscopes'
    noise lets a reading measure its age
    (:func:`imuarray.calibration.timing.fast_threshold`)."""
    runs = _runs(K, seconds, range(16), "auto")
    assert all(r[3] for r in runs), [r[3] for r in runs]
    err2 = np.array([r[0] for r in runs])
    bound = np.array([r[1] for r in runs])
    plain = np.array([r[2] for r in runs])
    assert np.all(bound.mean(axis=0) >= plain.mean(axis=0))
    eff = float(np.sqrt(err2.mean() / bound.mean()))
    assert eff <= 1.20, eff
    z = float(np.sqrt((err2 / np.array([r[4] for r in runs])).mean()))
    assert 0.9 <= z <= 1.1, z
    off = _runs(K, seconds, range(16), "off")
    eff_off = float(np.sqrt(np.array([r[0] for r in off]).mean() / bound.mean()))
    assert eff_off >= 1.5, eff_off
