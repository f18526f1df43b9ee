"""Read-out timing: the model's timing terms and their Jacobians, the
calibration file with timing (schema 2, schema 1 still read), calibrate's
timing switch, recovery of simulated timing, and the real recordings."""

import numpy as np
import pytest

from conftest import mimu4444_data_dir, mimu4444_positions
from imuarray.calibration import _timing_sigma as tsig
from imuarray.calibration import timing as tmod
from imuarray.calibration.timing import TimingEstimate, estimate_timing
from imuarray.fusion.model import (
    accel_jacobian_position,
    accel_physical,
    accel_timed,
    accel_timed_jacobian,
    gyro_timed,
    gyro_timed_jacobian,
    readout_delay,
)

DATA = mimu4444_data_dir()


def _central(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


def test_accel_timed_jacobians_match_finite_differences():
    rng = np.random.default_rng(11)
    n, K = 5, 4
    s, w, dw, sd = (rng.normal(0, 20, (n, 3)) for _ in range(4))
    r = rng.normal(0, 0.01, (K, 3))
    tau = rng.uniform(0, 1e-3, (n, K))
    J, Jt, Jr = accel_timed_jacobian(w, dw, sd, r, tau)
    x = np.concatenate([s, w, dw, sd], axis=1)

    def f(xx):
        return accel_timed(xx[:, :3], xx[:, 3:6], xx[:, 6:9], xx[:, 9:12], r, tau)

    for j in range(12):
        e = np.zeros(12)
        e[j] = 1e-5
        fd = (f(x + e) - f(x - e)) / 2e-5
        np.testing.assert_allclose(fd, J[..., j], rtol=1e-6, atol=1e-7)
    fd = _central(lambda t_: accel_timed(s, w, dw, sd, r, t_), tau, 1e-7)
    # one delay per triad: the finite difference moves every triad's delay at once
    np.testing.assert_allclose(fd, Jt, rtol=1e-6, atol=1e-6)
    for k in range(K):
        for d in range(3):
            e = np.zeros((K, 3))
            e[k, d] = 1e-6
            fd = (accel_timed(s, w, dw, sd, r + e, tau) - accel_timed(s, w, dw, sd, r - e, tau))
            np.testing.assert_allclose(fd[:, k] / 2e-6, Jr[:, k, :, d], rtol=1e-6, atol=1e-6)


def test_gyro_timed_jacobians_match_finite_differences():
    rng = np.random.default_rng(12)
    n, G = 5, 3
    w, dwg = rng.normal(0, 20, (n, 3)), rng.normal(0, 500, (n, 3))
    tau, lag = rng.uniform(0, 1e-3, (n, G)), 1.4e-3
    J, Jt, Jc = gyro_timed_jacobian(dwg, tau, lag)
    x = np.concatenate([w, dwg], axis=1)
    for j in range(6):
        e = np.zeros(6)
        e[j] = 1e-4
        fd = (gyro_timed((x + e)[:, :3], (x + e)[:, 3:], tau, lag)
              - gyro_timed((x - e)[:, :3], (x - e)[:, 3:], tau, lag)) / 2e-4
        np.testing.assert_allclose(fd, J[..., j], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(_central(lambda t_: gyro_timed(w, dwg, t_, lag), tau, 1e-7), Jt,
                               rtol=1e-6)
    fd = (gyro_timed(w, dwg, tau, lag + 1e-7) - gyro_timed(w, dwg, tau, lag - 1e-7)) / 2e-7
    np.testing.assert_allclose(fd, Jc, rtol=1e-6)


def test_zero_delay_is_eq1():
    rng = np.random.default_rng(13)
    s, w, dw, sd = (rng.normal(0, 20, (6, 3)) for _ in range(4))
    r = mimu4444_positions()[:5]
    zero = np.zeros((6, 5))
    np.testing.assert_array_equal(accel_timed(s, w, dw, sd, r, zero), accel_physical(s, w, dw, r))
    np.testing.assert_array_equal(gyro_timed(w, dw, zero, 0.0), np.repeat(w[:, None], 5, axis=1))
    J, _, Jr = accel_timed_jacobian(w, dw, sd, r, zero)
    np.testing.assert_allclose(Jr, np.broadcast_to(accel_jacobian_position(w, dw)[:, None],
                                                   Jr.shape))


def test_readout_delay_is_a_sawtooth_in_range():
    t = np.arange(2000) / 62.5
    tau = readout_delay(t, [0.3, 0.9], [-2.5, 0.8], period=1e-3)
    assert tau.min() >= 0 and tau.max() < 1e-3
    # the age advances by period * beat / rate per sample, modulo the period
    step = np.diff(tau, axis=0) / 1e-3
    wrapped = (step - np.array([-2.5, 0.8]) / 62.5 + 0.5) % 1.0 - 0.5
    assert np.abs(wrapped).max() < 1e-9


def _timing(K=3):
    return TimingEstimate(period=1e-3, phase=np.linspace(0, 0.5, K), phase_std=np.full(K, 0.01),
                         beat=np.linspace(-2, 1, K), beat_std=np.full(K, 1e-3), lag=1.45e-3,
                         lag_std=3e-5, remainder_std=6e-5, remainder_rms=2e-4, explained=0.6)


@pytest.fixture(scope="module")
def small_cal():
    from imuarray.calibration import calibrate
    from imuarray.datasets import mimu4444, simulate

    log_ = simulate(mimu4444(corners=True), duration=6.0, rate=100.0, seed=3, n_poses=0)
    return log_, calibrate(log_, accel_std=0.04, gyro_std=0.0035, timing="off")


def test_schema_2_round_trip_and_schema_1_still_loads(tmp_path, small_cal):
    from dataclasses import replace

    from imuarray.calibration import Calibration
    from imuarray.calibration.schema import SCHEMA_VERSION, dump, to_dict

    _, cal = small_cal
    with_t = replace(cal, timing=_timing(cal.n_accel))
    for ext in ("yaml", "json"):
        p = tmp_path / f"c.{ext}"
        with_t.save(p)
        back = Calibration.load(p)
        assert back == with_t and back.timing == with_t.timing
    assert SCHEMA_VERSION == 2
    d = to_dict(cal)
    d["schema_version"] = 1
    del d["timing"]
    del d["units"]["timing"]
    p = tmp_path / "v1.yaml"
    p.write_text(dump(d, "yaml", cal.reference))
    v1 = Calibration.load(p)
    assert v1.timing is None and np.array_equal(v1.positions, cal.positions)
    d2 = to_dict(with_t)
    del d2["timing"]
    p2 = tmp_path / "bad.json"
    p2.write_text(dump(d2, "json", cal.reference))
    from imuarray.errors import SchemaError
    with pytest.raises(SchemaError, match="missing field 'timing'"):
        Calibration.load(p2)


def test_summary_shows_timing(small_cal):
    from dataclasses import replace

    _, cal = small_cal
    text = str(replace(cal, timing=_timing(cal.n_accel)))
    assert "read-out timing" in text and "c = 1.450 ± 0.030 ms" in text
    assert "-2.0000" in text  # the first chip's beat, Hz


def test_auto_leaves_simultaneous_readings_unchanged(small_cal):
    from imuarray.calibration import calibrate

    log_, off = small_cal
    auto = calibrate(log_, accel_std=0.04, gyro_std=0.0035)  # timing="auto" by default
    assert auto.timing is None
    assert auto == off


def test_bad_timing_argument(small_cal):
    from imuarray.calibration import calibrate

    log_, _ = small_cal
    with pytest.raises(ValueError, match="timing must be one of"):
        calibrate(log_, timing="sometimes")


def _drifting_tone(rng, *, walk, white, duration=60.0, rate=62.5):
    """Ages of one chip whose phase wanders as a random walk (``walk``
    cycles²/s, from t = 0) plus white noise of std ``white`` cycles at unit
    information; the information per sample is exponential. Returns the
    arrays for :func:`imuarray.calibration._timing_sigma.tone_sigma` and the line's error (phase at t = 0,
    cycles; beat, Hz) against the truth."""
    t = np.arange(int(duration * rate)) / rate + 5.0
    w = rng.exponential(1.0, t.size)
    x = np.sqrt(walk * t[0]) * rng.normal() + np.cumsum(rng.normal(0, np.sqrt(walk / rate), t.size))
    tau = 1e-3 * ((0.3 - 1.2 * t + x + rng.normal(0, white, t.size) / np.sqrt(w)) % 1.0)
    d = (tau / 1e-3 - 0.3 + 1.2 * t + 0.5) % 1.0 - 0.5
    X = np.stack([np.ones_like(t), t], axis=1)
    err = np.linalg.solve((X * w[:, None]).T @ X, (X * w[:, None]).T @ d)
    return t, tau, w, err


@pytest.mark.parametrize("walk, white", [(0.0, 0.03), (5e-5, 0.03), (2e-4, 0.005)])
def test_tone_sigma_follows_a_drifting_phase(walk, white):
    """The σ of a chip's beat and phase when its phase drifts (a random walk,
    as the MIMU4444's chips do by ±50 µs within a run) or not: over 300
    seeded records the error/σ RMS lies within [0.8, 1.25] (the same
    moment fit over all lags, where a walk that went one way looks like a
    beat, gives 2.5 with the walk)."""
    rng = np.random.default_rng(31)
    z = []
    for _ in range(300):
        t, tau, w, err = _drifting_tone(rng, walk=walk, white=white)
        sp, sb = tsig.tone_sigma(t, tau, w, 0.3, -1.2, period=1e-3, bins=tsig.drift_bins(t))
        z.append(err / [sp, sb])
    rms = np.sqrt(np.mean(np.square(z), axis=0))
    assert np.all((rms > 0.8) & (rms < 1.25)), rms


def simulate_timed(seed, *, duration, rate=62.5, lag=1.45e-3, period=1e-3):
    """A log of the 8 corner IMUs of the MIMU4444 whose chips read at their
    own instants: each accelerometer at t − τ_k, each gyroscope at
    t − τ_k + c, exactly (the motion is a sum of sinusoids); readings from
    the shared model (:func:`accel_physical` at the shifted instants)."""
    rng = np.random.default_rng(seed)
    r = mimu4444_positions()[[2, 3, 4, 5, 26, 27, 28, 29]]
    r = r - r[0]
    K = len(r)
    t = np.arange(int(duration * rate)) / rate
    f, A, ph = rng.uniform(0.5, 8, (3, 6)), rng.normal(0, 6, (3, 6)), rng.uniform(0, 6.3, (3, 6))
    fs, As, phs = rng.uniform(0.5, 15, (3, 6)), rng.normal(0, 8, (3, 6)), rng.uniform(0, 6.3, (3, 6))

    def w_at(tt):
        x = 2 * np.pi * f[None] * tt[:, None, None] + ph[None]
        return (A * np.sin(x)).sum(-1), (A * 2 * np.pi * f * np.cos(x)).sum(-1)

    def s_at(tt):
        x = 2 * np.pi * fs[None] * tt[:, None, None] + phs[None]
        return (As * np.sin(x)).sum(-1) + np.array([0, 0, 9.81])

    beat, phase = rng.uniform(-2.6, 1.2, K), rng.uniform(0, 1, K)
    tau = readout_delay(t, phase, beat, period=period)
    acc, gyr = np.empty((len(t), K, 3)), np.empty((len(t), K, 3))
    for k in range(K):
        ta = t - tau[:, k]
        w, dw = w_at(ta)
        acc[:, k] = accel_physical(s_at(ta), w, dw, r[k:k + 1])[:, 0]
        gyr[:, k] = w_at(t - tau[:, k] + lag)[0]
    acc += rng.normal(0, 0.04, acc.shape)
    gyr += rng.normal(0, 0.0035, gyr.shape)
    w0, dw0 = w_at(t)
    return t, acc, gyr, r, (s_at(t), w0, dw0), dict(beat=beat, phase=phase, lag=lag)


@pytest.mark.parametrize("seed", [21, 22])
def test_simulated_timing_is_recovered_within_sigma(seed):
    t, acc, gyr, r, motion, truth = simulate_timed(seed, duration=20.0)
    n, K = acc.shape[:2]
    eye, zero = np.tile(np.eye(3), (K, 1, 1)), np.zeros((K, 3))
    ones = np.ones((n, K), bool)
    pb = tmod.TimingData(t, acc, gyr, ones, ones, eye, zero, eye, zero, r, np.full(K, 0.04),
                       np.full(K, 0.0035))
    # the simulated beats are steady: no allowance for a change between runs
    tm, _, _ = estimate_timing(pb, motion, period=1e-3, remainder_std=0.06e-3,
                               beat_instability=0.0)
    err = tm.beat - truth["beat"]
    z_beat = (err - err.mean()) / tm.beat_std  # σ relative to the other chips
    dphase = (tm.phase - truth["phase"] + 0.5) % 1.0 - 0.5
    z_phase = dphase / tm.phase_std
    z_lag = (tm.lag - truth["lag"]) / tm.lag_std
    assert tm.explained > 0.2
    # the phases to 30 µs, half the remainder's prior: the motion handed in
    # is at the frame's instant (the chips' mean delay not absorbed), which
    # must not shift every phase alike
    assert np.all(np.abs(dphase) < 0.03), dphase
    assert np.all(np.abs(z_beat) < 3), z_beat
    assert abs(err.mean()) < 5e-3  # the common beat: a few mHz
    assert np.all(np.abs(z_phase) < 3), z_phase
    assert abs(z_lag) < 3, z_lag
    # and the σ are informative: beats to a few mHz, c to a fraction of a ms
    assert np.all(tm.beat_std < 5e-3) and tm.lag_std < 0.3e-3


def _record_line(time, age, beat_guess, *, period):
    """Beat and phase of the best line through each chip's true ages (n, K)."""
    fits = [tmod._fit_tone(time, age[:, k], np.ones(time.size), period=period,
                           lo=beat_guess[k] - 0.01, hi=beat_guess[k] + 0.01, step=1e-4)
            for k in range(age.shape[1])]
    return np.array([f[0] for f in fits]), np.array([f[1] for f in fits])


def test_simulator_handheld_timing_is_recovered_within_sigma():
    """The simulator's MIMU4444 hand-held regime (its read-out timing in the
    delay convention: beats −ν, phases −φ here, the same c), given the true
    intrinsics and motion: every chip's beat (relative to the others) and
    phase, and c, within 3 σ of the truth, the phase with no common offset.
    The truth is the best line through the chips' true ages (their beats
    drift slightly within the record)."""
    from imuarray.datasets import mimu4444
    from imuarray.datasets.simulator import Regime

    log_ = Regime.preset("mimu4444-handheld").simulate(mimu4444(corners=True), duration=20.0,
                                                       seed=3)
    tr = log_.truth
    moving = tr.pose < 0
    av = np.asarray(log_.accel_valid, bool) & moving[:, None]
    gv = np.asarray(log_.gyro_valid, bool) & moving[:, None]
    pb = tmod.TimingData(log_.time, np.where(av[..., None], log_.accel, 0.0),
                         np.where(gv[..., None], log_.gyro, 0.0), av, gv, tr.accel_gain,
                         tr.accel_bias, tr.gyro_gain, tr.gyro_bias,
                         tr.positions - tr.positions[0], tr.accel_std, tr.gyro_std)
    tm, _, _ = estimate_timing(pb, (tr.s, tr.w, tr.dw), period=tr.readout_period,
                               remainder_std=0.06e-3, beat_instability=0.0)
    beat, phase = _record_line(log_.time[moving], (-tr.readout_offset[moving]) % tr.readout_period,
                               -tr.beat_frequency, period=tr.readout_period)
    err = tm.beat - beat
    z_beat = (err - err.mean()) / tm.beat_std
    z_phase = ((tm.phase - phase + 0.5) % 1.0 - 0.5) / tm.phase_std
    z_lag = (tm.lag - tr.accel_delay) / tm.lag_std
    assert tm.explained > 0.2
    assert np.all(np.abs(z_beat) < 3), z_beat
    assert np.all(np.abs(z_phase) < 3), z_phase
    assert abs(z_lag) < 3, z_lag
    # informative: c to a tenth of a millisecond, the phases to a fifth of a
    # cycle (an offset of half a cycle common to the chips fails this)
    assert tm.lag_std < 0.15e-3
    assert np.all(np.abs((tm.phase - phase + 0.5) % 1.0 - 0.5) < 0.2)


needs_data = pytest.mark.skipif(DATA is None, reason="MIMU4444 recordings absent "
                                "(../shared/data/mimu4444 or $IMUARRAY_MIMU4444)")


@pytest.fixture(scope="module")
def real_fits():
    """The timing of runs 1, 3 and 5 of the same board, each fitted on its
    last 2500 moving samples (the fast hand-held part) given its calibration
    without timing."""
    from imuarray.calibration import calibrate
    from imuarray.datasets import load_mimu4444, segment_static

    fits = []
    for run in (1, 3, 5):
        log_ = load_mimu4444(DATA / f"exp_{run}" / "data.bin")
        log_ = log_.with_pose(segment_static(log_).pose)
        cal = calibrate(log_, model="full", timing="off")
        idx, pb, motion = tmod.moving_timing_data(log_, cal, log_.pose)
        keep = slice(len(idx) - 2500, None)
        sub = tmod.TimingData(*(getattr(pb, f)[keep] for f in ("time", "accel", "gyro",
                                                               "accel_valid", "gyro_valid")),
                            pb.Ta, pb.ba, pb.Tg, pb.bg, pb.r, pb.sa, pb.sg)
        tm, _, _ = estimate_timing(sub, tuple(m[keep] for m in motion), period=1e-3,
                                   remainder_std=0.06e-3)
        fits.append(tm)
    return fits


@needs_data
def test_real_timing_explains_the_gyro_misfit_and_beats_repeat(real_fits):
    """The sawtooth explains most of the gyroscope misfit; each chip's beat
    repeats across the two runs to 5 mHz once the common shift (host clock,
    under 50 mHz) is removed; the lag c agrees within its σ and lies near the
    1.45 ms of the full runs."""
    a, b = real_fits[:2]
    assert a.explained > 0.4 and b.explained > 0.4
    d = a.beat - b.beat
    shift = np.median(d)
    assert abs(shift) < 0.05
    assert np.all(np.abs(d - shift) < 5e-3), d - shift
    assert abs(a.lag - b.lag) < 3 * np.hypot(a.lag_std, b.lag_std)
    assert 1.0e-3 < a.lag < 2.0e-3


def _beats_chi2(beats, var, *, iterations=200):
    """χ² of beats (R runs, K chips) about a beat per chip plus a shift per
    run (mean zero), weighted by ``var``; and its degrees of freedom."""
    w = 1 / var
    R, K = beats.shape
    nu, shift = np.average(beats, axis=0, weights=w), np.zeros(R)
    for _ in range(iterations):  # alternating weighted means: exact at convergence
        shift = np.average(beats - nu, axis=1, weights=w)
        shift -= shift.mean()
        nu = np.average(beats - shift[:, None], axis=0, weights=w)
    return float(((beats - nu - shift[:, None]) ** 2 * w).sum()), R * K - K - (R - 1)


@needs_data
def test_real_beats_agree_within_sigma_plus_common_shift(real_fits):
    """Each chip's beat agrees across three runs within its σ once a shift
    common to the chips in each run (the host clock's rate) is removed: the
    χ² (14 degrees of freedom) lies between its 0.1 % and 99.9 % points.
    What this can see: the σ of one run's fit alone (without the
    between-run instability :data:`BEAT_INSTABILITY`) gives χ² ≈ 80 and
    fails; a σ 20 % too small moves χ² from about 17 to 26, past the 95 %
    point (24) but not the 99.9 % (36): three runs detect a σ off by 1.5×,
    not by 20 %."""
    from scipy.stats import chi2

    beats = np.array([f.beat for f in real_fits])
    var = np.array([f.beat_std for f in real_fits]) ** 2
    stat, dof = _beats_chi2(beats, var)
    assert chi2.ppf(0.001, dof) < stat < chi2.ppf(0.999, dof), (stat, dof)
    alone, _ = _beats_chi2(beats, var - tmod.BEAT_INSTABILITY ** 2)
    assert alone > chi2.ppf(0.999, dof), alone  # the test has the power it claims


def test_apply_brings_timed_readings_to_the_sample_instant():
    """A calibration that knows the simulated timing: apply() removes the
    timing terms, so the corrected gyroscopes read ω at the sample's
    instant (closer to the truth than the raw readings by far)."""
    from dataclasses import replace

    from imuarray.datasets import ArrayLog, Board

    t, acc, gyr, r, motion, truth = simulate_timed(23, duration=8.0)
    n, K = acc.shape[:2]
    board = Board.from_positions(r)
    log_ = ArrayLog(t, acc, gyr, board=board)
    from imuarray.calibration import calibrate

    cal = calibrate(log_, accel_std=0.04, gyro_std=0.0035, timing="off",
                    initial=r)
    tm = TimingEstimate(period=1e-3, phase=truth["phase"], phase_std=np.full(K, 1e-3),
                       beat=truth["beat"], beat_std=np.full(K, 1e-4), lag=truth["lag"],
                       lag_std=1e-5, remainder_std=6e-5)
    cal_t = replace(cal, timing=tm, positions=r, accel_gain=None, accel_bias=None,
                    gyro_gain=None, gyro_bias=None)
    out = cal_t.apply(log_)
    plain = replace(cal_t, timing=None).apply(log_)
    w = motion[1]
    err_t = np.sqrt(np.mean((out.gyro - w[:, None]) ** 2))
    err_0 = np.sqrt(np.mean((plain.gyro - w[:, None]) ** 2))
    assert err_t < 0.2 * err_0, (err_t, err_0)
    assert out.metadata["calibration"]["timing"]["lag"] == truth["lag"]
