"""The read-out timing's fast paths give the results of the direct ones:
the beat search in blocks equals the full periodogram grid, and a
calibration started from an earlier one (the timing's passes) reaches the
same optimum as one from the closed form."""

import importlib

import numpy as np
import pytest

from imuarray.calibration import timing as tmod


@pytest.mark.parametrize("seed", [41, 42, 43])
def test_beat_search_in_blocks_equals_the_full_grid(seed):
    rng = np.random.default_rng(seed)
    n = 3000
    t = np.sort(rng.uniform(0, 200, n))
    nu, ph = rng.uniform(-2.9, 2.9), rng.uniform()
    tau = 1e-3 * ((ph + nu * t) % 1) + rng.normal(0, 2e-4, n)
    w = (rng.uniform(size=n) > 0.3).astype(float)
    full = tmod._fit_tone(t, tau, w, period=1e-3, lo=-3.0, hi=3.0, step=2e-3)
    a, b = tmod._tone_peak(t, tau, w, period=1e-3, lo=-3.0, hi=3.0, step=2e-3)
    fast = tmod._fit_tone(t, tau, w, period=1e-3, lo=a, hi=b, step=2e-3)
    assert abs(full[0] - fast[0]) < 1e-12 and abs(full[1] - fast[1]) < 1e-9
    assert abs(full[0] - nu) < 2e-3  # and it is the tone (a resolution of 1/200 s)
    # the blocked sums are the periodogram's, on the whole grid
    nus = np.arange(-3.0, 3.0 + 1e-3, 2e-3)
    p = np.abs(tmod.tone_periodogram(t, tau, w, nus, period=1e-3))
    j = int(np.argmax(p))
    assert (a, b) == (nus[j - 1], nus[j + 1])


def test_calibration_from_an_earlier_one_reaches_the_same_optimum():
    from imuarray.datasets import mimu4444, simulate

    cm = importlib.import_module("imuarray.calibration.calibrate")
    log_ = simulate(mimu4444(corners=True), duration=6.0, rate=100.0, seed=44, n_poses=12)
    kw = dict(model="full", method="gauss-newton", reference=0, initial=None, accel_std=None,
              gyro_std=None, max_iter=30, tol=1e-12, progress=False, gravity=9.81,
              covariance="white", segment_seconds=0.5, excitation_threshold=1e-3, workers=1)
    cold = cm._calibrate(log_, **kw)
    rough = cm._calibrate(log_, **{**kw, "tol": 1e-3})
    warm = cm._calibrate(log_, **kw, start=rough)
    assert cold.converged and warm.converged
    sd = np.sqrt(np.diagonal(cold.position_cov, axis1=-2, axis2=-1))  # (K, 3), m
    assert np.abs(warm.positions - cold.positions).max() < 1e-3 * sd[1:].min()
    np.testing.assert_allclose(warm.accel_gain, cold.accel_gain, atol=1e-9)
    assert warm.iterations < cold.iterations, (warm.iterations, cold.iterations)
