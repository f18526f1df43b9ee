"""Tests of the streaming EKF (imuarray.fusion.ekf).

Test data are made here, through imuarray.fusion.model, with seeded noise:
a smooth "hand-held" motion (sums of sinusoids with exact derivatives) and,
for the consistency tests, a motion drawn from the filter's own process model
so that NEES and NIS have exact χ² distributions to be held against.
"""

import copy
import subprocess
import sys
from typing import NamedTuple
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import chi2

from imuarray.fusion.ekf import ArrayEKF, FilterResult, UpdateResult, observability
from imuarray.errors import FilterDivergence
from imuarray.fusion.model import MOTION_SLICES, accel_physical, apply_intrinsics

from conftest import mimu4444_positions

ACCEL_STD = 0.02  # m/s²
GYRO_STD = np.deg2rad(0.2)  # rad/s
BOARD8 = [2, 3, 4, 5, 26, 27, 28, 29]


class Sample(NamedTuple):
    time: float
    accel: np.ndarray
    gyro: np.ndarray
    accel_valid: np.ndarray
    gyro_valid: np.ndarray


def board8():
    r = mimu4444_positions()[BOARD8]
    return r - r[0]


def handheld_motion(rng, t, amp=2.0):
    """Sums of sinusoids: |w| of several hundred °/s about changing axes,
    dw its exact derivative, s smooth around gravity."""
    f = rng.uniform(0.2, 1.5, (3, 4))
    a = amp * rng.uniform(0.5, 1.5, (3, 4))
    ph = rng.uniform(0, 2 * np.pi, (3, 4))
    arg = 2 * np.pi * f * t[:, None, None] + ph
    w = (a * np.sin(arg)).sum(-1)
    dw = (a * 2 * np.pi * f * np.cos(arg)).sum(-1)
    fs = rng.uniform(0.1, 1.0, (3, 2))
    s = (rng.uniform(1, 4, (3, 2)) * np.sin(2 * np.pi * fs * t[:, None, None]
                                           + rng.uniform(0, 6, (3, 2)))).sum(-1)
    return s + [0.0, 0.0, 9.81], w, dw


def readings(rng, s, w, dw, r, n_gyro):
    accel = accel_physical(s, w, dw, r) + ACCEL_STD * rng.standard_normal((len(s), len(r), 3))
    gyro = w[:, None, :] + GYRO_STD * rng.standard_normal((len(s), n_gyro, 3))
    return accel, gyro


def handheld_case(seed, n, n_gyro=8, rate=100.0):
    """The 8-IMU board, ``n`` samples of hand-held motion at ``rate`` Hz and
    their noisy readings, from ``default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    r = board8()
    t = np.arange(n) / rate
    s, w, dw = handheld_motion(rng, t)
    accel, gyro = readings(rng, s, w, dw, r, n_gyro)
    return r, t, accel, gyro


def samples(t, accel, gyro):
    K, G = accel.shape[1], gyro.shape[1]
    return [Sample(t[i], accel[i], gyro[i], np.ones(K, bool), np.ones(G, bool))
            for i in range(t.size)]


def random_filter(rng, K=5, G=3, **kw):
    """A filter at a random state with a random SPD covariance."""
    r = 0.01 * rng.standard_normal((K, 3))
    ekf = ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD, gate_probability=None, **kw)
    x = ekf.x
    x[MOTION_SLICES["s"]] = rng.normal(0, 5, 3)
    x[MOTION_SLICES["w"]] = rng.normal(0, 3, 3)
    x[MOTION_SLICES["dw"]] = rng.normal(0, 30, 3)
    ekf.x = x
    n = ekf.n_states
    scale = np.r_[np.full(3, 0.5), np.full(3, 0.05), np.full(3, 5.0), np.full(n - 9, 1e-3)]
    M = rng.standard_normal((n, n))
    ekf.P = (scale[:, None] * (M @ M.T / n + np.eye(n))) * scale[None]
    accel = ekf.linearize()[0] + rng.normal(0, 0.3, (K, 3))
    gyro = x[MOTION_SLICES["w"]] + rng.normal(0, 0.05, (G, 3))
    return ekf, accel, gyro


def filterpy_update(ekf, accel, gyro, keep_accel=None):
    """filterpy 2.0's ExtendedKalmanFilter.update with the dense H and R."""
    from filterpy.kalman import ExtendedKalmanFilter

    K, G = accel.shape[0], gyro.shape[0]
    H = ekf.measurement_matrix(G)
    h = np.r_[ekf.linearize()[0].ravel(), np.tile(ekf.omega, G)]
    z = np.r_[accel.ravel(), gyro.ravel()]
    R = np.diag(np.r_[np.full(3 * K, ACCEL_STD ** 2), np.full(3 * G, GYRO_STD ** 2)])
    rows = np.ones(3 * K + 3 * G, bool)
    if keep_accel is not None:
        rows[:3 * K] = np.repeat(keep_accel, 3)
    fp = ExtendedKalmanFilter(dim_x=ekf.n_states, dim_z=int(rows.sum()))
    fp.x = ekf.x.copy()
    fp.P = ekf.P
    fp.update(z[rows], lambda x: H[rows], lambda x: h[rows], R=R[np.ix_(rows, rows)])
    return fp.x, fp.P


# ------------------------------------------------------------ equivalences --

@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("bias", [False, True])
def test_update_equals_filterpy_dense(seed, bias):
    rng = np.random.default_rng(seed)
    ekf, accel, gyro = random_filter(rng, K=6, G=4, reference=2,
                                     accel_bias_std=0.05 if bias else None)
    x_fp, P_fp = filterpy_update(ekf, accel, gyro)
    res = ekf.update(accel, gyro)
    assert isinstance(res, UpdateResult) and res.dof == 3 * 6 + 3
    nis = np.einsum("ki,ki->k", res.accel_innovation,
                    np.linalg.solve(res.accel_innovation_cov, res.accel_innovation[..., None])[..., 0])
    np.testing.assert_allclose(res.accel_nis, nis, rtol=1e-10)
    scale = np.sqrt(np.outer(np.diagonal(P_fp), np.diagonal(P_fp)))
    assert np.max(np.abs(ekf.P - P_fp) / scale) < 1e-9
    assert np.max(np.abs(ekf.x - x_fp) / np.sqrt(np.diagonal(P_fp))) < 1e-9


def test_masked_triads_equal_filterpy_without_their_rows():
    rng = np.random.default_rng(2)
    ekf, accel, gyro = random_filter(rng, K=6, G=4)
    valid = np.array([True, True, False, True, False, True])
    gvalid = np.array([True, False, True, True])
    x_fp, P_fp = filterpy_update(ekf, accel, np.where(gvalid[:, None], gyro, 0)[gvalid],
                                 keep_accel=valid)
    garbage = accel.copy()
    garbage[~valid] = [[1e6, np.nan, -3.0]]
    g_garbage = gyro.copy()
    g_garbage[~gvalid] = 1e9
    res = ekf.update(garbage, g_garbage, accel_valid=valid, gyro_valid=gvalid)
    np.testing.assert_array_equal(res.accel_used, valid)
    np.testing.assert_array_equal(res.gyro_used, gvalid)
    assert not res.accel_gated.any()
    scale = np.sqrt(np.outer(np.diagonal(P_fp), np.diagonal(P_fp)))
    assert np.max(np.abs(ekf.P - P_fp) / scale) < 1e-9
    assert np.max(np.abs(ekf.x - x_fp) / np.sqrt(np.diagonal(P_fp))) < 1e-9


def test_update_does_not_change_the_callers_arrays():
    rng = np.random.default_rng(3)
    ekf, accel, gyro = random_filter(rng)
    a0, g0 = accel.copy(), gyro.copy()
    x = ekf.x
    x0 = x.copy()
    ekf.update(accel, gyro)
    np.testing.assert_array_equal(accel, a0)
    np.testing.assert_array_equal(gyro, g0)
    np.testing.assert_array_equal(x, x0)  # the property returned a copy


def test_predict_equals_control_and_van_loan():
    rng = np.random.default_rng(4)
    ekf, _, _ = random_filter(rng, K=4)
    for dt in (1e-3, 0.016, 0.37):
        Phi, Q = ekf.discretize(dt)
        P0, x0 = ekf.P, ekf.x
        ekf.predict(dt)
        F = np.eye(ekf.n_states)
        F[:9, :9] = Phi
        Qf = np.zeros_like(P0)
        Qf[:9, :9] = Q
        # the closed form the filter applies is the same pair to rounding
        Lq, Q_closed = ekf._noise_factors(dt)
        np.testing.assert_allclose(Lq @ Lq.T, Q, rtol=1e-12, atol=1e-15 * np.abs(Q).max())
        np.testing.assert_allclose(Q_closed, Q, rtol=1e-12, atol=1e-15 * np.abs(Q).max())
        # P is recovered from the information matrix the filter keeps: equal
        # in units of σ_i σ_j to what a Cholesky inversion can give
        P_ref = F @ P0 @ F.T + Qf
        scale = np.sqrt(np.outer(np.diagonal(P_ref), np.diagonal(P_ref)))
        assert np.max(np.abs(ekf.P - P_ref) / scale) < 1e-9
        np.testing.assert_allclose(ekf.x, F @ x0, rtol=1e-13, atol=1e-13)
    with pytest.raises(ValueError, match="dt must be a positive"):
        ekf.predict(0.0)


def test_dropped_sample_equals_a_fully_masked_one():
    rng = np.random.default_rng(5)
    r = board8()
    t = np.arange(60) / 100.0
    t = t + rng.uniform(-2e-4, 2e-4, t.size)  # jittered timestamps
    s, w, dw = handheld_motion(rng, t)
    accel, gyro = readings(rng, s, w, dw, r, 8)
    full = samples(t, accel, gyro)
    masked = list(full)
    masked[30] = full[30]._replace(accel_valid=np.zeros(8, bool), gyro_valid=np.zeros(8, bool))
    dropped = full[:30] + full[31:]
    kw = dict(accel_std=ACCEL_STD, gyro_std=GYRO_STD, position_std=1e-3)
    a, b = ArrayEKF(r, **kw), ArrayEKF(r, **kw)
    ra, rb = a.run(masked), b.run(dropped)
    assert ra.n_samples == 60 and rb.n_samples == 59 and ra.dof[30] == 0
    np.testing.assert_allclose(a.x, b.x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(a.P, b.P, rtol=1e-9, atol=1e-9 * np.abs(a.P).max())


# ------------------------------------------------------------- robustness --

def test_spike_on_one_accelerometer_is_gated():
    r, t, accel, gyro = handheld_case(6, 300)
    spiked = accel.copy()
    spiked[150, 5] += [3.0, -2.0, 4.0]  # a glitch of ~250 σ
    kw = dict(accel_std=ACCEL_STD, gyro_std=GYRO_STD, position_std=1e-3)
    a = ArrayEKF(r, **kw)
    ra = a.run(samples(t, spiked, gyro))
    assert ra.accel_gated[5] == 1 and ra.accel_gated.sum() == 1
    assert ra.gyro_gated.sum() == 0
    # gating the triad is the same as masking it at that sample
    b = ArrayEKF(r, **kw)
    masked = samples(t, accel, gyro)
    masked[150] = masked[150]._replace(accel_valid=np.arange(8) != 5)
    b.run(masked)
    np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-12)
    # without the gate the spike is absorbed: the estimates move
    c = ArrayEKF(r, gate_probability=None, **kw)
    c.run(samples(t, spiked, gyro))
    assert np.abs(c.positions - a.positions).max() > 1e-6


def test_gate_covariance_is_the_prior_one_or_larger():
    # The per-triad gate uses the exact motion rows of P and own-state blocks
    # that may be a few updates old; with constant positions those only
    # shrink, so the reported S may exceed the exact H P Hᵀ + R, never fall
    # short of it
    r, t, accel, gyro = handheld_case(12, 120)
    ekf = ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD, position_std=1e-3)
    ekf.initialize(accel[0], gyro[0])
    lagged = exact = 0
    for i in range(t.size):
        if i:
            ekf.predict(t[i] - t[i - 1])
        ref = copy.deepcopy(ekf)  # recovering P on the copy leaves ekf alone
        H = ref.measurement_matrix(8)[:24]
        S_full = H @ ref.P @ H.T
        S_exact = np.einsum("kikj->kij", S_full.reshape(8, 3, 8, 3)) + ACCEL_STD ** 2 * np.eye(3)
        res = ekf.update(accel[i], gyro[i])
        D = res.accel_innovation_cov - S_exact
        scale = np.abs(S_exact).max()
        assert np.linalg.eigvalsh(D).min() > -1e-9 * scale
        if np.abs(D).max() > 1e-9 * scale:
            lagged += 1
        else:
            exact += 1
    assert lagged > 0 and exact > 0  # both cases were exercised


def test_divergence_is_reported_not_returned_as_nan():
    rng = np.random.default_rng(7)
    ekf, accel, gyro = random_filter(rng)
    ekf.P = -np.eye(ekf.n_states)
    with pytest.raises(FilterDivergence, match="not positive definite"):
        ekf.update(accel, gyro)
    ekf2, accel, gyro = random_filter(rng)

    def source():  # the covariance breaks down between two samples
        yield Sample(0.0, accel, gyro, np.ones(5, bool), np.ones(3, bool))
        ekf2.P = -np.eye(ekf2.n_states)
        yield Sample(0.01, accel, gyro, np.ones(5, bool), np.ones(3, bool))

    with pytest.raises(FilterDivergence, match=r"at t=0\.010000 s: the state covariance is not"):
        ekf2.run(source())


def test_run_skips_non_increasing_time_and_keeps_decimated_history(capfd):
    r, t, accel, gyro = handheld_case(8, 100, n_gyro=2)
    src = samples(t, accel, gyro)
    src.insert(50, src[49])  # a repeated timestamp
    ekf = ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD)
    res = ekf.run(iter(src), decimate=10)
    assert isinstance(res, FilterResult)
    assert res.n_samples == 100 and res.n_skipped == 1
    assert res.time.shape == (10,) and res.positions.shape == (10, 8, 3)
    P = ekf.P
    assert np.array_equal(P, P.T)  # symmetric to the last bit after 100 steps
    assert np.linalg.eigvalsh(P).min() > 0
    np.testing.assert_allclose(res.time, t[::10])
    assert np.all(res.position_std[:, 0] == 0) and np.all(res.position_std[:, 1:] > 0)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # the library prints nothing


def test_from_calibration_removes_intrinsics():
    rng = np.random.default_rng(9)
    K, G = 5, 2
    r = 0.01 * rng.standard_normal((K, 3))
    r -= r[1]
    gain = np.eye(3) + 0.02 * rng.standard_normal((K, 3, 3))
    bias = 0.1 * rng.standard_normal((K, 3))
    ggain = np.eye(3) + 0.01 * rng.standard_normal((G, 3, 3))
    gbias = 0.01 * rng.standard_normal((G, 3))
    cov = np.tile(1e-8 * np.eye(3), (K, 1, 1))
    cov[1] = 0.0
    cal = SimpleNamespace(positions=r, position_cov=cov, reference=1, accel_gain=gain,
                          accel_bias=bias, gyro_gain=ggain, gyro_bias=gbias,
                          accel_std=ACCEL_STD, gyro_std=GYRO_STD)
    s, w, dw = np.array([[0.0, 1, 9.8]]), np.array([[2.0, -1, 3]]), np.array([[10.0, 5, -8]])
    u = accel_physical(s, w, dw, r)[0]
    g = np.tile(w, (G, 1))
    raw_a = apply_intrinsics(u[None], gain, bias)[0]
    raw_g = apply_intrinsics(g[None], ggain, gbias)[0]
    a = ArrayEKF.from_calibration(cal)
    b = ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD, position_std=cov + 1e-12 * np.eye(3),
                 reference=1)
    assert a.reference == 1 and a.n_states == 9 + 3 * (K - 1)
    np.testing.assert_allclose(a.position_cov[0], 1e-8 * np.eye(3) + 1e-12 * np.eye(3))
    ra, rb = a.update(raw_a, raw_g), b.update(u, g)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ra.nis, rb.nis, rtol=1e-8)


def test_bad_arguments_say_what_to_do():
    r = board8()
    with pytest.raises(ValueError, match=r"shape \(K, 3\)"):
        ArrayEKF(r[:, :2], accel_std=1, gyro_std=1)
    with pytest.raises(ValueError, match="reference=8"):
        ArrayEKF(r, accel_std=1, gyro_std=1, reference=8)
    with pytest.raises(ValueError, match="accel_std must be"):
        ArrayEKF(r, accel_std=np.ones(3), gyro_std=1)
    ekf = ArrayEKF(r, accel_std=1, gyro_std=1)
    with pytest.raises(ValueError, match=r"accel must have shape \(8, 3\)"):
        ekf.update(np.zeros((7, 3)), np.zeros((1, 3)))


# ----------------------------------------------------------- observability --

def test_observability_rank():
    r = board8()
    rng = np.random.default_rng(10)
    w, dw = rng.normal(0, 3, (3, 3)), rng.normal(0, 30, (3, 3))
    n = 9 + 3 * 7
    rep = observability(r, w, dw)
    assert rep.full_rank and rep.n_states == n
    free = observability(r, w, dw, reference_free=True)
    assert free.n_states - free.rank == 3
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    one = observability(r, np.outer([4.0, 6.0], axis), np.outer([20.0, -5.0], axis))
    assert one.n_states - one.rank == 7  # K - 1 positions lose their axial part
    # the unobservable directions are the positions' components along the axis
    Pr = one.unobservable[9:].reshape(7, 3, -1)
    # the axial parts form an orthogonal 7 × 7 matrix: the basis spans every
    # triad's axial direction, each once
    axial = np.einsum("i,kij->kj", axis, Pr)
    np.testing.assert_allclose(axial.T @ axial, np.eye(7), atol=1e-8)
    resid = Pr - axis[None, :, None] * np.einsum("i,kij->kj", axis, Pr)[:, None]
    assert np.abs(resid).max() < 1e-8 and np.abs(one.unobservable[:9]).max() < 1e-8
    ekf = ArrayEKF(r, accel_std=1, gyro_std=1, accel_bias_std=0.1)
    assert ekf.observability(w, dw).n_states - ekf.observability(w, dw).rank == 3


def test_docstring_examples_run():
    import doctest

    import imuarray.fusion.ekf as module

    failed, tried = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert tried >= 4 and failed == 0


def test_position_random_walk_grows_only_the_position_variances():
    r = board8()
    ekf = ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD, position_density=1e-10,
                   accel_bias_std=0.1, accel_bias_density=1e-6)
    P0 = ekf.P
    ekf.predict(0.5)
    d = np.diagonal(ekf.P - P0)
    sl = ekf.state_slices()
    np.testing.assert_allclose(d[sl["positions"]], 0.5e-10, rtol=1e-6)
    np.testing.assert_allclose(d[sl["accel_bias"]], 0.5e-6, rtol=1e-9)


def test_import_stays_light():
    code = ("import imuarray.fusion, imuarray.fusion.ekf, sys; "
            "bad = [m for m in ('control', 'matplotlib', 'tqdm', 'threadpoolctl', 'numba') "
            "if m in sys.modules]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


# ------------------------------------------------------------ consistency --

def model_matched_run(seed, r, rate=100.0, duration=4.0):
    """Truth drawn from the filter's own process model and prior."""
    rng = np.random.default_rng(seed)
    K = len(r)
    kw = dict(accel_std=ACCEL_STD, gyro_std=GYRO_STD, position_std=1e-3,
              jerk_density=2.0, specific_force_density=1.0,
              omega_std=2.0, domega_std=5.0, specific_force_std=10.0)
    r_true = r + 1e-3 * rng.standard_normal(r.shape)  # drawn from the prior
    r_true[0] = 0.0
    ekf = ArrayEKF(r, **kw)
    n = int(rate * duration)
    dt = 1.0 / rate
    Phi, Q = ekf.discretize(dt)
    Lq = np.linalg.cholesky(Q)
    m = np.r_[rng.normal(0, 10, 3), rng.normal(0, 2, 3), rng.normal(0, 5, 3)]
    motion = np.empty((n, 9))
    for i in range(n):
        if i:
            m = Phi @ m + Lq @ rng.standard_normal(9)
        motion[i] = m
    s, w, dw = (motion[:, MOTION_SLICES[k]] for k in ("s", "w", "dw"))
    accel, gyro = readings(rng, s, w, dw, r_true, K)
    t = np.arange(n) * dt
    nees, nis, dof = np.empty(n), np.empty(n), np.empty(n)
    ekf.initialize(accel[0], gyro[0])  # as run() does: no linearisation at w = 0
    for i in range(n):
        if i:
            ekf.predict(dt)
        res = ekf.update(accel[i], gyro[i])
        err = ekf.x[ekf.state_slices()["positions"]] - r_true[1:].ravel()
        Pr = ekf.P[ekf.state_slices()["positions"], ekf.state_slices()["positions"]]
        nees[i] = err @ np.linalg.solve(Pr, err)
        nis[i], dof[i] = res.nis, res.dof
    return t, nees, nis, dof


def test_monte_carlo_nees_and_nis_are_consistent():
    r = board8()
    runs = [model_matched_run(100 + seed, r) for seed in range(16)]
    t = runs[0][0]
    M = len(runs)
    nees = np.mean([run[1] for run in runs], axis=0)
    nis = np.mean([run[2] for run in runs], axis=0)
    dof_nis = runs[0][3]
    late = t >= 1.0
    d = 3 * (len(r) - 1)
    lo, hi = chi2.ppf([0.025, 0.975], M * d) / M
    inside = (nees[late] >= lo) & (nees[late] <= hi)
    assert inside.mean() >= 0.9, (inside.mean(), nees[late].mean() / d)
    lo_n, hi_n = chi2.ppf(0.025, M * dof_nis) / M, chi2.ppf(0.975, M * dof_nis) / M
    inside_n = (nis[late] >= lo_n[late]) & (nis[late] <= hi_n[late])
    assert inside_n.mean() >= 0.9, (inside_n.mean(), (nis[late] / dof_nis[late]).mean())


def test_handheld_motion_reaches_the_batch_crb():
    from imuarray.calibration.crb import position_crb

    r = board8()
    rate, duration = 100.0, 20.0
    t = np.arange(int(rate * duration)) / rate
    errs, sds, crbs = [], [], []
    for seed in range(4):
        rng = np.random.default_rng(200 + seed)
        s, w, dw = handheld_motion(rng, t)
        assert np.percentile(np.linalg.norm(w, axis=1), 90) > np.deg2rad(300)
        accel, gyro = readings(rng, s, w, dw, r, 8)
        off = rng.standard_normal(r.shape)
        off *= 0.5e-3 / np.linalg.norm(off, axis=1, keepdims=True)
        off[0] = 0.0
        ekf = ArrayEKF(r + off, accel_std=ACCEL_STD, gyro_std=GYRO_STD, position_std=1e-3)
        res = ekf.run(samples(t, accel, gyro), decimate=50)
        assert res.accel_gated.sum() <= 1e-3 * t.size * len(r)  # false alarms only
        errs.append((ekf.positions - r)[1:])
        sds.append(np.sqrt(np.diagonal(ekf.position_cov, axis1=1, axis2=2))[1:])
        crb = position_crb(w, dw, r, accel_std=ACCEL_STD, gyro_std=GYRO_STD, n_gyro=8)
        crbs.append(np.diagonal(crb, axis1=1, axis2=2)[1:])
    rmse = np.sqrt(np.mean(np.square(errs)))
    crb_rms = np.sqrt(np.mean(crbs))
    sigma = np.sqrt(np.mean(np.square(sds)))
    assert rmse <= 1.5 * crb_rms, (rmse, crb_rms)
    assert 1 / 1.5 <= sigma / rmse <= 1.5, (sigma, rmse)


def test_run_recovers_sigma_at_decimated_states_and_the_final_covariance_exactly():
    r, t, accel, gyro = handheld_case(8, 120, n_gyro=2)
    every = ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD).run(samples(t, accel, gyro),
                                                                   std_every=1)
    held = ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD).run(samples(t, accel, gyro),
                                                                  std_every=50)
    # the same filter: reading σ changes nothing in it, so the states are
    # identical and the final covariance equal to rounding
    np.testing.assert_array_equal(held.positions, every.positions)
    np.testing.assert_allclose(held.final_position_cov, every.final_position_cov, rtol=1e-12)
    # σ recovered at states 0, 50, 100 and held in between
    for i in range(120):
        np.testing.assert_array_equal(held.position_std[i], every.position_std[50 * (i // 50)])
    assert not np.array_equal(every.position_std[49], every.position_std[0])
    with pytest.raises(ValueError, match="std_every must be >= 1"):
        ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD).run(samples(t, accel, gyro),
                                                                std_every=0)


def test_run_history_is_the_filter_state_with_any_reference():
    r, t, accel, gyro = handheld_case(8, 60, n_gyro=2)
    ekf = ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD, reference=3)
    res = ekf.run(samples(t, accel, gyro))
    np.testing.assert_array_equal(res.positions[-1], ekf.positions)
    assert np.all(res.positions[:, 3] == 0) and np.any(res.positions[:, 0] != 0)
    np.testing.assert_array_equal(res.omega[-1], ekf.omega)
    np.testing.assert_array_equal(res.domega[-1], ekf.domega)
    np.testing.assert_array_equal(res.specific_force[-1], ekf.specific_force)
