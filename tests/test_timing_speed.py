"""The read-out timing's fast paths give the results of the direct ones:
the beat search in blocks equals the full periodogram grid (its refinement
too, with the refinements' exponentials shared), a calibration started from
an earlier one (the timing's passes) reaches the same optimum as one from
the closed form, the first pass's deferred sandwich is the sandwich, a
provisional first pass taken on to ``tol`` is the calibration solved to
``tol`` at once, and the sandwich from the scores accumulated once at the
optimum is that of scores accumulated in every iteration."""

import importlib

import numpy as np
import pytest

from imuarray.calibration import solvers
from imuarray.calibration import timing as tmod

cm = importlib.import_module("imuarray.calibration.calibrate")


def _direct_fit_tone(t, tau, w, *, period, lo, hi, step):
    """The tone fit with every periodogram value summed directly."""
    nus = np.arange(lo, hi + step / 2, step)
    j = int(np.argmax(np.abs(tmod.tone_periodogram(t, tau, w, nus, period=period))))
    fine = np.linspace(nus[max(j - 1, 0)], nus[min(j + 1, len(nus) - 1)], 201)
    pf = tmod.tone_periodogram(t, tau, w, fine, period=period)
    k = int(np.argmax(np.abs(pf)))
    return fine[k], (np.angle(pf[k]) / (2 * np.pi)) % 1.0


def _tone_series(rng, n, *, span, beat_max, noise):
    """A chip's noisy sawtooth ages (s) at n random times over ``span`` s,
    weights (a fifth zero), and the beat (Hz) and phase (cycles) drawn."""
    t = np.sort(rng.uniform(0, span, n))
    nu, ph = rng.uniform(-beat_max, beat_max), rng.uniform()
    tau = 1e-3 * ((ph + nu * t) % 1) + rng.normal(0, noise, n)
    w = rng.uniform(0, 2, n) * (rng.uniform(size=n) > 0.2)
    return t, tau, w, nu, ph


@pytest.mark.parametrize("seed", [41, 42, 43])
def test_beat_search_in_blocks_equals_the_full_grid(seed):
    t, tau, w, nu, _ = _tone_series(np.random.default_rng(seed), 3000, span=200.0,
                                    beat_max=2.9, noise=2e-4)
    w = (w > 0).astype(float)
    full = _direct_fit_tone(t, tau, w, period=1e-3, lo=-3.0, hi=3.0, step=2e-3)
    a, b = tmod._tone_peak(t, tau, w, period=1e-3, lo=-3.0, hi=3.0, step=2e-3)
    fast = tmod._fit_tone(t, tau, w, period=1e-3, lo=a, hi=b, step=2e-3)
    assert abs(full[0] - fast[0]) < 1e-12 and abs(full[1] - fast[1]) < 1e-9
    assert abs(full[0] - nu) < 2e-3  # and it is the tone (a resolution of 1/200 s)
    # the blocked sums are the periodogram's, on the whole grid
    nus = np.arange(-3.0, 3.0 + 1e-3, 2e-3)
    p = np.abs(tmod.tone_periodogram(t, tau, w, nus, period=1e-3))
    j = int(np.argmax(p))
    assert (a, b) == (nus[j - 1], nus[j + 1])
    # with the grid's exponentials computed once for several series
    tables = tmod._grid_tables(t, -3.0, 2e-3, nus.size)
    for shift in (0.0, 3e-4):
        x = (tau + shift) % 1e-3
        assert tmod._tone_peak(t, x, w, period=1e-3, lo=-3.0, hi=3.0, step=2e-3,
                               tables=tables) == tmod._tone_peak(t, x, w, period=1e-3, lo=-3.0,
                                                                 hi=3.0, step=2e-3)


@pytest.mark.parametrize("seed", [46, 47])
def test_tone_refinement_in_blocks_equals_the_direct_sums(seed):
    # the 201-point refinement between the grid peak's neighbours, as the
    # timing fit calls it (a bracket of three grid points), and at the
    # grid's edge (two)
    t, tau, w, nu, ph = _tone_series(np.random.default_rng(seed), 4000, span=300.0,
                                     beat_max=2.5, noise=1e-4)
    step = 1e-4
    a = np.round(nu / step) * step - step
    for lo, hi in ((a, a + 2 * step), (a + step, a + 2 * step), (a, a)):
        fast = tmod._fit_tone(t, tau, w, period=1e-3, lo=lo, hi=hi, step=step)
        slow = _direct_fit_tone(t, tau, w, period=1e-3, lo=lo, hi=hi, step=step)
        assert fast[0] == slow[0]
        assert abs((fast[1] - slow[1] + 0.5) % 1 - 0.5) < 1e-12
    assert abs(fast[0] - nu) < 2 * step and abs((fast[1] - ph + 0.5) % 1 - 0.5) < 0.05


@pytest.mark.parametrize("seed", [46, 51])
def test_refinements_with_shared_exponentials_equal_their_own(seed):
    # the refinements of every chip and round share one table per grid step
    # (_shifted_grid_sums): the same beats, the phases to rounding
    rng = np.random.default_rng(seed)
    shared = {}
    for _ in range(4):
        t, tau, w, nu, ph = _tone_series(rng, 3000, span=300.0, beat_max=2.5, noise=1e-4)
        t = np.linspace(0, 300.0, 3000)  # one time axis, as in a timing fit
        tau = 1e-3 * ((ph + nu * t) % 1) + rng.normal(0, 1e-4, t.size)
        step = 1e-4
        a = np.round(nu / step) * step - step
        for lo, hi in ((a, a + 2 * step), (a + step, a + 2 * step), (a, a)):
            own = tmod._fit_tone(t, tau, w, period=1e-3, lo=lo, hi=hi, step=step)
            fast = tmod._fit_tone(t, tau, w, period=1e-3, lo=lo, hi=hi, step=step,
                                  shifted=shared)
            assert fast[0] == own[0]
            assert abs((fast[1] - own[1] + 0.5) % 1 - 0.5) < 1e-12
        assert tmod._tone_peak(t, tau, w, period=1e-3, lo=nu - 0.01, hi=nu + 0.01, step=step,
                               shifted=shared) == tmod._tone_peak(
            t, tau, w, period=1e-3, lo=nu - 0.01, hi=nu + 0.01, step=step)
    z = w * np.exp(2j * np.pi * tau / 1e-3)
    lo = nu - 0.01
    np.testing.assert_allclose(tmod._shifted_grid_sums(t, z, lo, step, 201, shared),
                               tmod._grid_sums(t, z, lo, step, 201), rtol=0,
                               atol=1e-10 * np.abs(z).sum())
    assert len(shared) <= 4  # a table per step and size, not per call


def _full_log(seed):
    from imuarray.datasets import mimu4444, simulate

    return simulate(mimu4444(corners=True), duration=4.0, rate=100.0, seed=seed, n_poses=12)


def test_deferred_sandwich_is_the_sandwich():
    log_ = _full_log(48)
    kw = dict(model="full", method="gauss-newton", reference=0, initial=None, accel_std=None,
              gyro_std=None, max_iter=30, tol=1e-10, progress=False, gravity=9.81,
              segment_seconds=0.5, excitation_threshold=1e-3, workers=1)
    direct = cm._calibrate(log_, covariance="sandwich", **kw)
    white = cm._calibrate(log_, covariance="white", **kw)
    first, finish = cm._calibrate(log_, covariance="sandwich", defer_sandwich=True, **kw)
    assert first == white and finish() == direct
    assert "sandwich" in direct.sigma and "white" in first.sigma
    ratio = direct.position_std[1:] / first.position_std[1:]
    assert np.all(np.isfinite(ratio)) and np.abs(ratio - 1).max() > 1e-3  # not the same σ


@pytest.mark.parametrize("model, seed, poses", [("full", 48, 12), ("positions", 50, 0)])
def test_provisional_first_pass_taken_on_to_tol_is_the_calibration(model, seed, poses):
    # the timing's first pass stops at a looser tolerance; when it is the
    # result, finish() resumes its Gauss–Newton solve (accumulation and
    # damping) to tol: the calibration solved to tol at once, bit for bit.
    # The positions model without poses takes its noise levels from a first
    # solve's residuals: only the last solve stops early.
    from imuarray.datasets import mimu4444, simulate

    log_ = simulate(mimu4444(corners=True), duration=4.0, rate=100.0, seed=seed, n_poses=poses)
    kw = dict(model=model, method="gauss-newton", reference=0, initial=None, accel_std=None,
              gyro_std=None, max_iter=30, tol=1e-10, progress=False, gravity=9.81,
              segment_seconds=0.5, excitation_threshold=1e-3, workers=1)
    direct = cm._calibrate(log_, covariance="sandwich", **kw)
    first, finish = cm._calibrate(log_, covariance="sandwich", defer_sandwich=True,
                                  provisional_tol=1e-4, **kw)
    assert first.iterations < direct.iterations and "tol 0.0001" in first.metadata["solver"]
    # stopped short of the optimum, near it
    assert 0 < np.abs(first.positions - direct.positions).max() < 0.1 * direct.position_std[1:].min()
    assert finish() == direct
    assert finish() == direct  # and again: finish() leaves the provisional state as it was


def test_sandwich_from_scores_at_the_optimum_equals_scores_in_every_iteration(monkeypatch):
    # Gauss–Newton's iterations accumulate no reduced scores; the sandwich
    # takes them from one accumulation at the optimum. Against the solver
    # accumulating them in every iteration and handing back the last:
    log_ = _full_log(49)
    at_optimum = cm.calibrate(log_, model="full", timing="off", workers=1)
    seen = {}
    segments = cm._segments

    def recorded(n, rate, seconds, minimum=30):
        seen["seg"] = segments(n, rate, seconds, minimum)
        return seen["seg"]

    def scoring(data, st, layout, **kw):
        seg, n_seg = seen["seg"]
        assert seg.shape == (data.n,)  # no sample left out
        return gauss_newton(data, st, layout, score_segment=seg, n_segments=n_seg, **kw)

    gauss_newton = solvers.gauss_newton
    monkeypatch.setattr(cm, "_segments", recorded)
    monkeypatch.setattr(solvers, "gauss_newton", scoring)
    every = cm.calibrate(log_, model="full", timing="off", workers=1)
    np.testing.assert_array_equal(every.positions, at_optimum.positions)
    np.testing.assert_allclose(every.position_cov, at_optimum.position_cov, rtol=1e-10,
                               atol=1e-10 * np.abs(at_optimum.position_cov).max())
    np.testing.assert_allclose(every.accel_gain_std, at_optimum.accel_gain_std, rtol=1e-9)
    assert "leverage-corrected" in every.sigma and every.sigma == at_optimum.sigma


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


def test_timing_fit_without_sigma_is_the_same_fit():
    # an estimate that only starts the next pass skips its σ: the fit itself
    # is unchanged, its σ NaN
    from test_timing import simulate_timed

    t, acc, gyr, r, motion, _ = simulate_timed(23, duration=8.0)
    n, K = acc.shape[:2]
    eye, zero = np.tile(np.eye(3), (K, 1, 1)), np.zeros((K, 3))
    ones = np.ones((n, K), bool)
    pb = tmod.TimingData(t, acc, gyr, ones, ones, eye, zero, eye, zero, r, np.full(K, 0.04),
                         np.full(K, 0.0035))
    full, z, tau = tmod.estimate_timing(pb, motion, period=1e-3, remainder_std=0.06e-3)
    bare, z2, tau2 = tmod.estimate_timing(pb, motion, period=1e-3, remainder_std=0.06e-3,
                                          sigma=False)
    for f in ("phase", "beat", "lag", "remainder_rms", "explained"):
        np.testing.assert_array_equal(getattr(bare, f), getattr(full, f))
    np.testing.assert_array_equal(z2, z)
    np.testing.assert_array_equal(tau2, tau)
    assert np.all(np.isnan(bare.phase_std)) and np.all(np.isnan(bare.beat_std))
    assert np.isnan(bare.lag_std)
    assert np.all(np.isfinite(full.phase_std) & (full.phase_std > 0))
    assert np.isfinite(full.lag_std) and full.lag_std > 0
