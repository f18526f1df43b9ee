"""Read-out timing in the online self-calibrating filter: the per-sample
timed fit, the phase tracker, the acquisition's decision, and the filter on
simulated boards with and without per-chip timing."""


import numpy as np
import pytest

from imuarray.datasets import Board, simulate
from imuarray.fusion._online_timed import common_level, timed_fit
from imuarray.fusion._readout_tracker import ReadoutTracker, sawtooth
from imuarray.fusion.model import accel_timed, gyro_timed
from imuarray.fusion.online import OnlineCalibrator

from conftest import mimu4444_positions

R8 = mimu4444_positions()[[2, 3, 4, 5, 26, 27, 28, 29]]
R8 = R8 - R8[0]
P = 1e-3


def _timed_sample(rng, tau, lag):
    """Readings of one sample under the timed model (intrinsics, no noise)."""
    K = R8.shape[0]
    s, w = rng.normal(0, 5, 3), rng.normal(0, 10, 3)
    dw, sd, dwg = rng.normal(0, 800, 3), rng.normal(0, 2000, 3), rng.normal(0, 800, 3)
    Ta = np.eye(3) + 0.01 * rng.normal(size=(K, 3, 3))
    Tg = np.eye(3) + 0.01 * rng.normal(size=(K, 3, 3))
    ba, bg = 0.2 * rng.normal(size=(K, 3)), 0.01 * rng.normal(size=(K, 3))
    ua = accel_timed(s[None], w[None], dw[None], sd[None], R8, tau[None])[0]
    ug = gyro_timed(w[None], dwg[None], tau[None], lag)[0]
    ya = np.einsum("kij,kj->ki", Ta, ua) + ba
    yg = np.einsum("kij,kj->ki", Tg, ug) + bg
    from imuarray.fusion.model import accel_physical
    y0 = np.einsum("kij,kj->ki", Ta, accel_physical(s[None], w[None], dw[None], R8)[0]) + ba
    g0 = np.einsum("kij,j->ki", Tg, w) + bg
    return ya, yg, Ta, ba, Tg, bg, np.r_[s, w, dw], y0, g0


def test_timed_fit_recovers_the_readings_at_the_sample_instant():
    """Noiseless readings taken at every chip's own age, the fit started
    from a perturbed motion at the true sawtooth: readings minus the timing
    terms are Eq. 1 at the sample's instant, and the lag's score is zero."""
    rng = np.random.default_rng(3)
    K = R8.shape[0]
    tau = rng.uniform(0.1e-3, 0.9e-3, K)
    ya, yg, Ta, ba, Tg, bg, m, y0, g0 = _timed_sample(rng, tau, 1.5e-3)
    da, dg, z, tau_meas, info, h_c, s_c = timed_fit(
        ya, yg, np.full(K, 1 / 0.04), np.full(K, 1 / 0.0035), Ta, ba, Tg, bg, R8,
        m + rng.normal(0, 0.1, 9), tau, 1.5e-3, period=P, remainder_std=0.06e-3, iterations=3)
    np.testing.assert_allclose(ya - da, y0, atol=1e-6)
    np.testing.assert_allclose(yg - dg, g0, atol=1e-8)
    np.testing.assert_allclose(tau_meas, tau, atol=1e-9)
    assert h_c > 0 and abs(s_c) / np.sqrt(h_c) < 1e-6


def test_timing_nuisance_is_the_readings_jacobian_in_the_timing_unknowns():
    """The Jacobian the update eliminates with the motion equals central
    differences of the timed model's readings (gain and bias applied) in
    ``ṡ``, ``ω̇_g`` and every chip's age, at the fitted motion; the remainders'
    prior is the fit's."""
    rng = np.random.default_rng(8)
    K = R8.shape[0]
    tau = rng.uniform(0.1e-3, 0.9e-3, K)
    ya, yg, Ta, ba, Tg, bg, m, _, _ = _timed_sample(rng, tau, 1.5e-3)
    wa, wg = np.full(K, 25.0), np.full(K, 300.0)
    wa[3] = 0.0  # a triad left out: its rows stay zero
    out = timed_fit(ya, yg, wa, wg, Ta, ba, Tg, bg, R8, m, tau, 1.5e-3, period=P,
                    remainder_std=0.06e-3, iterations=3, nuisance=True)
    z, nuis = out[2], out[7]

    def readings(zeta):
        t = tau + zeta[6:]
        a = accel_timed(z[None, 0:3], z[None, 3:6], z[None, 6:9], zeta[None, 0:3], R8, t[None])[0]
        g = gyro_timed(z[None, 3:6], zeta[None, 3:6], t[None], 1.5e-3)[0]
        return (np.einsum("kij,kj->ki", Ta, a) + ba, np.einsum("kij,kj->ki", Tg, g) + bg)

    zeta0 = np.r_[z[9:15], np.zeros(K)]
    h = np.r_[np.full(6, 1e-2), np.full(K, 1e-7)]
    Ja, Jg = np.zeros((K, 3, 6 + K)), np.zeros((K, 3, 6 + K))
    for j in range(6 + K):
        d = np.zeros(6 + K)
        d[j] = h[j]
        (ap, gp), (am, gm) = readings(zeta0 + d), readings(zeta0 - d)
        Ja[..., j], Jg[..., j] = (ap - am) / (2 * h[j]), (gp - gm) / (2 * h[j])
    Ja[3] = 0.0
    np.testing.assert_allclose(nuis.accel, Ja, rtol=1e-6, atol=1e-6 * np.abs(Ja).max())
    np.testing.assert_allclose(nuis.gyro, Jg, rtol=1e-6, atol=1e-6 * np.abs(Jg).max())
    np.testing.assert_allclose(nuis.prior_info, np.r_[np.zeros(6), np.full(K, 0.06e-3 ** -2)],
                               rtol=1e-12)
    assert np.all(np.abs(nuis.prior_residual[6:]) < 1e-9)  # the true ages: ε ≈ 0


def test_timed_fit_measures_the_ages_relative_to_the_chips():
    """From a sawtooth 0.05 ms off per chip, one sample's measured ages are
    closer to the true ones (relative to each other: the motion absorbs a
    common part) than the sawtooth, by more than 3× in spread (measured
    3.7×); a measurement that ignored the data would not be."""
    rng = np.random.default_rng(6)
    K = R8.shape[0]
    tau = rng.uniform(0.1e-3, 0.9e-3, K)
    ya, yg, Ta, ba, Tg, bg, m, _, _ = _timed_sample(rng, tau, 1.5e-3)
    saw = tau + rng.normal(0, 0.05e-3, K)
    out = timed_fit(ya, yg, np.full(K, 25.0), np.full(K, 300.0), Ta, ba, Tg, bg, R8, m, saw,
                    1.5e-3, period=P, remainder_std=0.06e-3, iterations=3)
    dev = out[3] - tau
    assert np.ptp(dev) < np.ptp(saw - tau) / 3, (dev, saw - tau)


def test_timed_fit_scores_a_wrong_lag():
    """0.2 ms off in c, the Gauss–Newton step s_c / h_c points back to it."""
    rng = np.random.default_rng(4)
    K = R8.shape[0]
    tau = rng.uniform(0.1e-3, 0.9e-3, K)
    H = S = 0.0
    for _ in range(20):
        ya, yg, Ta, ba, Tg, bg, m, _, _ = _timed_sample(rng, tau, 1.5e-3)
        out = timed_fit(ya, yg, np.full(K, 25.0), np.full(K, 300.0), Ta, ba, Tg, bg, R8, m, tau,
                        1.3e-3, period=P, remainder_std=0.06e-3, iterations=3)
        H += out[5]
        S += out[6]
    assert 0.15e-3 < S / H < 0.25e-3, S / H


def test_common_level_takes_the_sawtooth_mean():
    tm = np.array([[1.0, 2.0, 3.0]]) * 1e-4
    saw = np.array([[5.0, 5.0, 8.0]]) * 1e-4
    out = common_level(tm, saw, np.ones((1, 3)))
    np.testing.assert_allclose(out.mean(), saw.mean())
    np.testing.assert_allclose(np.diff(out[0]), np.diff(tm[0]))


def test_tracker_follows_a_sawtooth_through_its_wraps():
    """Started 0.02 Hz and 0.1 cycle off, with 0.03-cycle measurement
    noise, the tracker ends within 3σ of the true beat and phase."""
    rng = np.random.default_rng(5)
    K = 4
    beat = rng.uniform(-2.5, 1.0, K)
    phase = rng.uniform(0, 1, K)
    tr = ReadoutTracker((phase + 0.1) % 1, beat + 0.02, 0.0, period=P, noise=np.full(K, 0.03),
                        phase_std=0.15, beat_std=0.03)
    for t in np.arange(1, 4000) / 62.5:
        tr.predict(t)
        true = sawtooth(np.array([t]), phase, beat, P)[0]
        tr.update((true + P * 0.03 * rng.standard_normal(K)) % P, np.ones(K, bool))
    sb = np.sqrt(tr.P[:, 1, 1])
    assert np.all(np.abs(tr.beat - beat) < 3 * sb), (tr.beat - beat, sb)
    d = (tr.phase - (phase + beat * tr.t) + 0.5) % 1 - 0.5
    assert np.all(np.abs(d) < 3 * np.sqrt(tr.P[:, 0, 0])), d


def _board_log(seed):
    board = Board.from_positions(R8)
    return simulate(board, duration=20.0, rate=62.5, seed=seed, n_poses=8,
                    peak_rate=np.deg2rad(800.0))


def test_simultaneous_readings_leave_the_timing_off_and_the_result_unchanged():
    """The default simulator reads every chip at its frame's instant: the
    acquisition finds no sawtooth and the filter's result is bit for bit
    that of timing='off'."""
    log = _board_log(21)
    f_auto = OnlineCalibrator(log.board.positions, n_gyro=log.n_gyro)
    f_off = OnlineCalibrator(log.board.positions, n_gyro=log.n_gyro, timing="off")
    ra, ro = f_auto.run(log), f_off.run(log)
    assert f_auto.timing == "auto" and not f_auto.timing_locked
    assert f_auto._t_state == "off"  # decided, not still waiting
    np.testing.assert_array_equal(ra.final_positions, ro.final_positions)
    np.testing.assert_array_equal(ra.final_position_cov, ro.final_position_cov)
    assert ra.mean_nis_dof == ro.mean_nis_dof


@pytest.fixture(scope="module")
def handheld(handheld_runs):
    """60 s of the ``mimu4444-handheld`` regime (per-chip sawtooth, c = 1.5 ms),
    seed 0: the default filter from the nominal layout (shared with the NEES
    test) and the filter without timing."""
    run = handheld_runs[0]
    log = run["log"]
    f = OnlineCalibrator(log.board.positions, n_gyro=log.n_gyro, timing="off")
    return log, run["truth"], {"auto": (run["filter"], run["filter"].positions),
                               "off": (f, f.run(log).final_positions)}


def test_handheld_regime_locks(handheld):
    log, _, out = handheld
    assert out["auto"][0].timing_locked and not out["off"][0].timing_locked


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_handheld_regime_recovers_the_simulated_beats(handheld_runs, seed):
    """The simulator's beats are −ν in the age convention; the tracker's
    agree within 3σ plus 1 mHz relative to each other and 5 mHz in common
    (a common shift, which only the wraps see). Measured at the end of the
    60 s records: at most 1.2, 0.5, 0.5 and 1.2 mHz from the median on
    seeds 0–3 (3σ + 1 mHz: 2.9–3.0 mHz), common shifts −3.6, −0.0, 0.9 and
    −0.9 mHz."""
    run = handheld_runs[seed]
    f, log = run["filter"], run["log"]
    assert f.timing_locked
    d = f.readout_beat + log.truth.beat_frequency
    assert np.all(np.abs(d - np.median(d)) < 3 * f.readout_beat_std + 1e-3), d
    assert abs(np.median(d)) < 5e-3, d


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_handheld_regime_recovers_the_simulated_lag(handheld_runs, seed):
    """The lag ``c`` within 0.1 ms of the simulated 1.5 ms, as the batch
    calibration recovers it on this regime. Measured at the end of the 60 s
    records: 1.512, 1.520, 1.541 and 1.533 ms on seeds 0–3."""
    run = handheld_runs[seed]
    assert abs(run["filter"].lag - run["log"].truth.accel_delay) < 0.1e-3, run["filter"].lag


def test_handheld_regime_timing_brings_the_positions_closer(handheld):
    """With the timing (and the misfit weights it brings) the positions'
    error is smaller than without (measured 31.5 against 97.2 µm RMS at the
    end of the 60 s record)."""
    log, t, out = handheld
    err = {k: np.sqrt(np.mean((r - t.r)[1:] ** 2)) for k, (f, r) in out.items()}
    assert err["auto"] < 0.7 * err["off"], err


def test_timing_errors_say_what_to_do():
    with pytest.raises(ValueError, match="timing must be one of"):
        OnlineCalibrator(R8, n_gyro=8, timing="yes")
    with pytest.raises(ValueError, match="timing_beat must be 8 finite"):
        OnlineCalibrator(R8, n_gyro=8, timing_beat=[0.1, 0.2])
    with pytest.raises(ValueError, match="one gyroscope per accelerometer.*timing='off'"):
        OnlineCalibrator(R8, n_gyro=2, timing="on")
    assert OnlineCalibrator(R8, n_gyro=2).timing == "off"  # auto: nothing to look for
