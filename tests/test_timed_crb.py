"""The Cramér–Rao bound with the read-out timing unknown
(:mod:`imuarray.calibration.timed_crb`): against a dense Fisher information
built by finite differences of the shared model, and against the bound of
simultaneous readings."""

import numpy as np
import pytest

from imuarray.calibration import position_crb, timed_position_crb
from imuarray.fusion.model import accel_timed, gyro_timed, readout_delay

SA, SG = 0.04, 0.0035  # m/s², rad/s


def _motion(rng, n):
    t = np.arange(n) / 62.5
    w = 8.0 * rng.normal(size=(n, 3))
    dw = 300.0 * rng.normal(size=(n, 3))
    sdot = 200.0 * rng.normal(size=(n, 3))
    dwg = dw + 20.0 * rng.normal(size=(n, 3))
    return t, w, dw, sdot, dwg


def _dense_crb(t, w, dw, sdot, dwg, r, phase, beat, lag, period, eps_std):
    """Every unknown in one vector — per sample [s, ω, ω̇, ṡ, ω̇_g] and each
    chip's remainder ε, the positions (not the reference's), the phases' and
    beats' departures from the given ones, the lag — the readings' Jacobian
    by central differences of the shared model, the remainder's prior
    added; the position block of the inverse."""
    n, K = w.shape[0], r.shape[0]
    tau0 = readout_delay(t, phase, beat, period=period)
    tc = t - t.mean()

    def readings(x):
        z = x[:15 * n].reshape(n, 15)
        i = 15 * n
        eps = x[i:i + n * K].reshape(n, K)
        i += n * K
        rr = np.vstack([np.zeros(3), x[i:i + 3 * (K - 1)].reshape(K - 1, 3)])
        i += 3 * (K - 1)
        dph, dbt, c = x[i:i + K], x[i + K:i + 2 * K], x[i + 2 * K]
        tau = tau0 + period * (dph[None] + dbt[None] * tc[:, None]) + eps
        a = accel_timed(z[:, 0:3], z[:, 3:6], z[:, 6:9], z[:, 9:12], rr, tau)
        g = gyro_timed(z[:, 3:6], z[:, 12:15], tau, c)
        return np.concatenate([(a / SA).ravel(), (g / SG).ravel()])

    x0 = np.concatenate([np.concatenate([np.zeros((n, 3)), w, dw, sdot, dwg], axis=1).ravel(),
                         np.zeros(n * K), r[1:].ravel(), np.zeros(2 * K), [lag]])
    J = np.empty((2 * n * K * 3, x0.size))
    for j in range(x0.size):
        e = np.zeros_like(x0)
        e[j] = 1e-4 if j < 15 * n else 1e-7
        J[:, j] = (readings(x0 + e) - readings(x0 - e)) / (2 * e[j])
    F = J.T @ J
    i = 15 * n
    F[i:i + n * K, i:i + n * K] += np.eye(n * K) / eps_std ** 2
    C = np.linalg.inv(F)
    p = slice(15 * n + n * K, 15 * n + n * K + 3 * (K - 1))
    return C[p, p]


def test_timed_bound_matches_a_dense_fisher_information():
    """The structured bound (the remainder marginalised by Woodbury, the
    motion by a Schur complement per sample) equals the inverse of the dense
    information within 1e-5."""
    rng = np.random.default_rng(3)
    n, K = 30, 4
    t, w, dw, sdot, dwg = _motion(rng, n)
    beat = np.array([0.3, -2.5, 0.8, 1.1])
    phase = rng.uniform(size=K)
    r = np.array([[0, 0, 0], [0.03, 0.001, 0.0], [0.0, 0.03, 0.002], [0.02, 0.01, 0.03]])
    lag, period, eps_std = 1.5e-3, 1e-3, 0.06e-3
    dense = _dense_crb(t, w, dw, sdot, dwg, r, phase, beat, lag, period, eps_std)
    C = timed_position_crb(t, w, dw, r, phase=phase, beat=beat, lag=lag, period=period,
                           remainder_std=eps_std, accel_std=SA, gyro_std=SG, sdot=sdot,
                           dw_gyro=dwg, full=True)[3:, 3:]
    np.testing.assert_allclose(C, dense, rtol=1e-5, atol=1e-5 * np.abs(dense).max())


def test_simultaneous_readings_give_the_plain_bound():
    """Period, remainder and lag zero, the lag known: the bound of
    simultaneous readings, to 1e-9."""
    rng = np.random.default_rng(4)
    n, K = 400, 6
    t, w, dw, _, _ = _motion(rng, n)
    r = 0.02 * rng.normal(size=(K, 3))
    r[0] = 0
    timed = timed_position_crb(t, w, dw, r, phase=np.zeros(K), beat=np.zeros(K), lag=0.0,
                               period=0.0, remainder_std=0.0, accel_std=SA, gyro_std=SG,
                               full=True, known="lag")
    plain = position_crb(w, dw, r, accel_std=SA, gyro_std=SG, n_gyro=K, full=True)
    np.testing.assert_allclose(timed, plain, rtol=1e-9, atol=1e-9 * np.abs(plain).max())


def test_unknown_timing_costs_position_information():
    """The timing unknown can only widen the bound; on a hand-held-like
    motion it widens it by a measurable amount, and a looser remainder
    prior widens it further."""
    rng = np.random.default_rng(5)
    n, K = 600, 8
    t, w, dw, _, _ = _motion(rng, n)
    r = 0.03 * rng.normal(size=(K, 3))
    r[0] = 0
    kw = dict(phase=rng.uniform(size=K), beat=rng.uniform(-2.6, 1.1, K), lag=1.5e-3,
              period=1e-3, accel_std=SA, gyro_std=SG)
    plain = np.trace(position_crb(w, dw, r, accel_std=SA, gyro_std=SG, n_gyro=K),
                     axis1=1, axis2=2)[1:]
    tight = np.trace(timed_position_crb(t, w, dw, r, remainder_std=0.06e-3, **kw),
                     axis1=1, axis2=2)[1:]
    loose = np.trace(timed_position_crb(t, w, dw, r, remainder_std=0.6e-3, **kw),
                     axis1=1, axis2=2)[1:]
    assert np.all(tight >= plain * (1 - 1e-9)) and np.all(loose >= tight * (1 - 1e-9))
    assert np.median(tight / plain) > 1.01, np.median(tight / plain)


def test_bad_shapes_are_refused():
    rng = np.random.default_rng(6)
    t, w, dw, _, _ = _motion(rng, 20)
    r = 0.02 * rng.normal(size=(3, 3))
    with pytest.raises(ValueError, match="one value per chip"):
        timed_position_crb(t, w, dw, r, phase=np.zeros(2), beat=np.zeros(3), lag=0.0,
                           period=1e-3, remainder_std=0.0, accel_std=SA, gyro_std=SG)
    with pytest.raises(ValueError, match="known must name"):
        timed_position_crb(t, w, dw, r, phase=np.zeros(3), beat=np.zeros(3), lag=0.0,
                           period=1e-3, remainder_std=0.0, accel_std=SA, gyro_std=SG,
                           known=("delay",))
    with pytest.raises(ValueError, match="accel_valid"):
        timed_position_crb(t, w, dw, r, phase=np.zeros(3), beat=np.zeros(3), lag=0.0,
                           period=1e-3, remainder_std=0.0, accel_std=SA, gyro_std=SG,
                           accel_valid=np.ones((20, 2), bool))


def test_plain_information_with_weights_matches_the_timed_one_at_zero_timing():
    """Eq. 1's position information of ``timing_sigma_factor`` (its own
    elimination of ``[s, ω, ω̇]``) equals ``position_information`` without
    weights, and, with per-sample weights, the timed information at zero
    period, remainder and lag (an independent elimination) to 1e-9."""
    from imuarray.calibration import position_information
    from imuarray.calibration.timed_crb import _plain_position_information, timed_information

    rng = np.random.default_rng(7)
    n, K = 300, 5
    t, w, dw, _, _ = _motion(rng, n)
    r = 0.02 * rng.normal(size=(K, 3))
    r[0] = 0
    av = rng.uniform(size=(n, K)) > 0.1
    gv = rng.uniform(size=(n, K)) > 0.1
    ones = np.ones((n, K, 3))
    # (position_information also drops the samples with fewer than three
    # accelerometers, as the calibrator does: compared without masks)
    plain = _plain_position_information(w, dw, r, np.full(K, SA), np.full(K, SG), ones, ones, 0)
    ref = position_information(w, dw, r, accel_std=SA, gyro_std=SG, n_gyro=K)
    np.testing.assert_allclose(plain, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
    wa, wg = rng.uniform(0.05, 1, n), rng.uniform(0.05, 1, n)
    weighted = _plain_position_information(w, dw, r, np.full(K, SA), np.full(K, SG),
                                           ones * (av * wa[:, None])[..., None],
                                           ones * (gv * wg[:, None])[..., None], 0)
    timed = timed_information(t, w, dw, r, phase=np.zeros(K), beat=np.zeros(K), lag=0.0,
                              period=0.0, remainder_std=0.0, accel_std=SA, gyro_std=SG,
                              accel_valid=av, gyro_valid=gv, accel_weight=wa,
                              gyro_weight=wg)[:3 * K, :3 * K]
    np.testing.assert_allclose(weighted, timed, rtol=1e-9, atol=1e-9 * np.abs(timed).max())
    assert not np.allclose(weighted, plain, rtol=0.05)


def _factor_case(seed, n, K=8):
    """A record's motion, an 8-chip layout, a fitted-looking timing, the
    timed motion ``z`` and the noise and mask arguments of the σ factor."""
    from imuarray.calibration.timing import TimingEstimate

    rng = np.random.default_rng(seed)
    t, w, dw, sdot, dwg = _motion(rng, n)
    r = 0.03 * rng.normal(size=(K, 3))
    r[0] = 0
    nan = np.full(K, np.nan)
    tm = TimingEstimate(period=1e-3, phase=rng.uniform(size=K), phase_std=nan,
                        beat=rng.uniform(-2.6, 1.1, K), beat_std=nan, lag=1.5e-3,
                        lag_std=np.nan, remainder_std=0.06e-3, remainder_rms=0.06e-3)
    z = np.concatenate([np.zeros((n, 3)), w, dw, sdot, dwg], axis=1)
    valid = np.ones((n, K), bool)
    kw = dict(accel_std=SA, gyro_std=SG, accel_valid=valid, gyro_valid=valid)
    return t, w, dw, sdot, dwg, r, tm, z, kw


def test_sigma_factor_is_the_ratio_of_the_two_bounds():
    """``timing_sigma_factor`` is √(timed bound / Eq. 1's bound) per
    coordinate, 1 at the reference; over every 4th sample it stays within
    3 % of the factor over all of them."""
    from imuarray.calibration.timed_crb import timing_sigma_factor

    t, w, dw, sdot, dwg, r, tm, z, kw = _factor_case(8, 2000)
    K = r.shape[0]
    f = timing_sigma_factor(t, z, r, tm, **kw)
    timed = timed_position_crb(t, w, dw, r, phase=tm.phase, beat=tm.beat, lag=tm.lag,
                               period=1e-3, remainder_std=0.06e-3, sdot=sdot, dw_gyro=dwg,
                               **kw)
    plain = position_crb(w, dw, r, n_gyro=K, **kw)
    expect = np.sqrt(np.diagonal(timed, axis1=1, axis2=2) / np.diagonal(plain, axis1=1, axis2=2)
                     .clip(1e-300))
    np.testing.assert_allclose(f[1:], expect[1:], rtol=1e-8)
    assert np.all(f[0] == 1.0) and np.all(f[1:] > 1.0)
    f4 = timing_sigma_factor(t, z, r, tm, stride=4, **kw)
    np.testing.assert_allclose(f4, f, rtol=0.03)


def test_known_ages_are_the_sawtooth_with_its_phases_and_beats_known():
    """``delay=`` the ages themselves gives the bound of the sawtooth with its
    phases and beats known (the lag still unknown), to 1e-9."""
    rng = np.random.default_rng(9)
    n, K = 500, 6
    t, w, dw, sdot, dwg = _motion(rng, n)
    r = 0.03 * rng.normal(size=(K, 3))
    r[0] = 0
    phase, beat = rng.uniform(size=K), rng.uniform(-2.6, 1.1, K)
    kw = dict(lag=1.5e-3, period=1e-3, remainder_std=0.0, accel_std=SA, gyro_std=SG,
              sdot=sdot, dw_gyro=dwg)
    saw = timed_position_crb(t, w, dw, r, phase=phase, beat=beat, known=("phase", "beat"), **kw)
    ages = timed_position_crb(t, w, dw, r, phase=None, beat=None,
                              delay=readout_delay(t, phase, beat, period=1e-3), **kw)
    np.testing.assert_allclose(ages, saw, rtol=1e-9, atol=1e-9 * np.abs(saw).max())


def test_sigma_factor_of_a_weighted_estimator_in_sandwich_form():
    """With the readings' variance factors ``v`` the factor is the ratio of
    sandwiches ``A⁻¹ B A⁻¹``: the bound's ratio where the weights are ``1/v``
    (then ``B = A``), to 1e-8; for an unweighted estimator under a variance
    that grows with |ω̇| it differs from the white-noise ratio."""
    from imuarray.calibration.timed_crb import timing_sigma_factor

    t, w, dw, sdot, dwg, r, tm, z, kw = _factor_case(10, 1500)
    n = t.size
    va = 1.0 + (np.linalg.norm(dw, axis=1) / 300.0) ** 2
    vg = 1.0 + 0.5 * (np.linalg.norm(dw, axis=1) / 300.0) ** 2
    weighted = timing_sigma_factor(t, z, r, tm, accel_weight=1 / va, gyro_weight=1 / vg, **kw)
    sandwich = timing_sigma_factor(t, z, r, tm, accel_weight=1 / va, gyro_weight=1 / vg,
                                   accel_var=va, gyro_var=vg, **kw)
    np.testing.assert_allclose(sandwich, weighted, rtol=1e-8)
    white = timing_sigma_factor(t, z, r, tm, **kw)
    uniform = timing_sigma_factor(t, z, r, tm, accel_var=va, gyro_var=vg, **kw)
    np.testing.assert_allclose(timing_sigma_factor(t, z, r, tm, accel_var=np.ones(n),
                                                   gyro_var=np.ones(n), **kw), white, rtol=1e-8)
    assert np.abs(uniform[1:] / white[1:] - 1).max() > 0.005
