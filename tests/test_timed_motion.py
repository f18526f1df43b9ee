"""The per-sample timed motion solve (fusion.timed_motion): equal to a
direct evaluation of the timed model with dense per-chip Jacobians, the
cost never rises, and with zero ages it is the timing-free motion."""

import numpy as np
import pytest

from conftest import mimu4444_positions
from imuarray.fusion import timed_motion as tm
from imuarray.fusion.model import (
    accel_timed,
    accel_timed_jacobian,
    gyro_timed,
    readout_delay,
)


def _problem(seed, n=300, K=6, sawtooth=True):
    """Readings of K chips with gains, biases, per-chip ages and a lag, from
    the shared model; noise at the MIMU4444's levels."""
    rng = np.random.default_rng(seed)
    r = mimu4444_positions()[:K]
    r = r - r[0]
    Ta = np.eye(3) + rng.normal(0, 0.01, (K, 3, 3))
    Tg = np.eye(3) + rng.normal(0, 0.01, (K, 3, 3))
    ba, bg = rng.normal(0, 0.1, (K, 3)), rng.normal(0, 0.01, (K, 3))
    sa, sg = rng.uniform(0.03, 0.05, K), rng.uniform(0.003, 0.004, K)
    s, w = rng.normal(0, 10, (n, 3)), rng.normal(0, 15, (n, 3))
    dw, sd, dwg = rng.normal(0, 300, (n, 3)), rng.normal(0, 2000, (n, 3)), rng.normal(0, 300, (n, 3))
    t = np.arange(n) / 62.5
    tau = (readout_delay(t, rng.uniform(0, 1, K), rng.uniform(-2, 1, K), period=1e-3)
           if sawtooth else np.zeros((n, K)))
    eps = rng.normal(0, 0.06e-3, (n, K)) if sawtooth else np.zeros((n, K))
    lag = 1.45e-3 if sawtooth else 0.0
    ua = accel_timed(s, w, dw, sd, r, tau + eps)
    ug = gyro_timed(w, dwg, tau + eps, lag)
    ya = np.einsum("kij,nkj->nki", Ta, ua) + ba + rng.normal(0, 1, (n, K, 3)) * sa[:, None]
    yg = np.einsum("kij,nkj->nki", Tg, ug) + bg + rng.normal(0, 1, (n, K, 3)) * sg[:, None]
    va, vg = rng.uniform(size=(n, K)) > 0.05, rng.uniform(size=(n, K)) > 0.05
    va[:, 0] = True
    z0 = np.concatenate([s, w, dw, sd, dwg], axis=1) + rng.normal(0, 0.05, (n, 15)) * np.repeat(
        [1, 0.1, 10, 100, 10], 3)
    return dict(ya=ya, yg=yg, va=va, vg=vg, Ta=Ta, ba=ba, Tg=Tg, bg=bg, r=r, sa=sa, sg=sg,
                tau=tau, lag=lag, z0=z0)


def _dense_residuals(p, z, tau, lag):
    """The timed model's whitened residuals (n, 6K), their dense Jacobian
    (n, 6K, 15) and d/dτ' (n, 6K), chip by chip from fusion.model."""
    n, K = tau.shape
    s, w, dw, sd, dwg = (z[:, i:i + 3] for i in range(0, 15, 3))
    wa = (p["va"] / p["sa"][None])[..., None]
    wg = (p["vg"] / p["sg"][None])[..., None]
    ra = (p["ya"] - np.einsum("kij,nkj->nki", p["Ta"], accel_timed(s, w, dw, sd, p["r"], tau))
          - p["ba"]) * wa
    rg = (p["yg"] - np.einsum("kij,nkj->nki", p["Tg"], gyro_timed(w, dwg, tau, lag))
          - p["bg"]) * wg
    Jm, Jt, _ = accel_timed_jacobian(w, dw, sd, p["r"], tau)
    A = np.zeros((n, 2 * K, 3, 15))
    A[:, :K, :, 0:12] = (p["Ta"][None] @ Jm) * wa[..., None]
    A[:, K:, :, 3:6] = p["Tg"][None] * wg[..., None]
    A[:, K:, :, 12:15] = p["Tg"][None] * ((lag - tau)[..., None, None] * wg[..., None])
    Dt = np.zeros((n, 2 * K, 3))
    Dt[:, :K] = np.einsum("kij,nkj->nki", p["Ta"], Jt) * wa
    Dt[:, K:] = -np.einsum("kij,nj->nki", p["Tg"], dwg) * wg
    res = np.concatenate([ra.reshape(n, -1), rg.reshape(n, -1)], axis=1)
    return res, A.reshape(n, 6 * K, 15), Dt.reshape(n, 6 * K)


def _args(p):
    return dict(ops=tm.timed_operators(p["r"], p["Ta"], p["sa"], p["Tg"], p["sg"]),
                accel_valid=p["va"], gyro_valid=p["vg"], accel_bias=p["ba"], gyro_bias=p["bg"],
                accel_std=p["sa"], gyro_std=p["sg"])


def test_residuals_and_normal_equations_equal_the_dense_model():
    p = _problem(31)
    tau = p["tau"]
    res_d, A, Dt_d = _dense_residuals(p, p["z0"], tau, p["lag"])
    res, Dt, Dc = tm.timed_residuals(p["ya"], p["yg"], z=p["z0"], delay=tau, lag=p["lag"],
                                     **_args(p))
    np.testing.assert_allclose(res, res_d, rtol=1e-10, atol=1e-10 * np.abs(res_d).max())
    np.testing.assert_allclose(Dt, Dt_d, rtol=1e-10, atol=1e-10 * np.abs(Dt_d).max())
    K = tau.shape[1]
    assert np.all(Dc[:, :3 * K] == 0) and np.allclose(Dc[:, 3 * K:], -Dt_d[:, 3 * K:])
    a = _args(p)
    pc = tm._piece_of(a["ops"], p["ya"], p["yg"], p["va"], p["vg"], p["ba"], p["bg"], p["sa"],
                      p["sg"])
    H, g = pc.normal(p["z0"], tau, p["lag"], res)
    At = np.swapaxes(A, 1, 2)
    H_d, g_d = At @ A, (At @ res_d[..., None])[..., 0]
    scale = np.sqrt(np.einsum("nii,njj->nij", H_d, H_d))
    assert np.abs((H - H_d) / scale).max() < 1e-10
    np.testing.assert_allclose(g, g_d, rtol=1e-8, atol=1e-9 * np.abs(g_d).max())


def _dense_timed_motion(p, z, eps, saw, lag, remainder_std, period, iterations):
    """The same block coordinate descent with the dense Jacobian."""
    K = eps.shape[1]
    onehot = (np.repeat(np.tile(np.arange(K), 2), 3)[:, None] == np.arange(K)[None]).astype(float)
    for _ in range(iterations):
        for _ in range(2):
            r, A, _ = _dense_residuals(p, z, saw + eps, lag)
            At = np.swapaxes(A, 1, 2)
            H = At @ A
            H += np.eye(15)[None] * (1e-12 * np.diagonal(H, axis1=1, axis2=2)[:, None, :] + 1e-300)
            z = z + np.linalg.solve(H, At @ r[..., None])[..., 0]
        r, _, Dt = _dense_residuals(p, z, saw + eps, lag)
        r0 = r + Dt * (eps @ onehot.T)
        srr, sdr, sdd = (r0 * r0) @ onehot, (Dt * r0) @ onehot, (Dt * Dt) @ onehot
        _, eps = tm._branch_eps(srr, sdr, sdd, saw, remainder_std, period)
    r, _, _ = _dense_residuals(p, z, saw + eps, lag)
    return z, eps, float((r ** 2).sum() + ((tm.remainder(eps, period) / remainder_std) ** 2).sum())


def test_timed_motion_equals_the_dense_descent_and_never_rises():
    p = _problem(32)
    n, K = p["tau"].shape
    eps0 = np.zeros((n, K))
    out = tm.timed_motion(p["ya"], p["yg"], z=p["z0"], eps=eps0, sawtooth=p["tau"], lag=p["lag"],
                          remainder_std=0.06e-3, period=1e-3, iterations=3, **_args(p))
    z_d, eps_d, cost_d = _dense_timed_motion(p, p["z0"], eps0, p["tau"], p["lag"], 0.06e-3, 1e-3, 3)
    scale = np.abs(z_d).max(axis=0)
    assert np.abs((out.z - z_d) / scale).max() < 1e-8
    assert np.abs(out.eps - eps_d).max() < 1e-12  # s: far below the 0.06 ms prior
    assert out.cost == pytest.approx(cost_d, rel=1e-9)
    costs = [tm.timed_motion(p["ya"], p["yg"], z=p["z0"], eps=eps0, sawtooth=p["tau"],
                             lag=p["lag"], remainder_std=0.06e-3, period=1e-3, iterations=i,
                             **_args(p)).cost for i in (0, 1, 2, 4)]
    assert np.all(np.diff(costs) <= 1e-9 * costs[0]), costs
    # white noise: the cost at the optimum is χ² with the readings less the 15
    # unknowns of each sample, less up to one per regularised remainder
    dof = 3 * (p["va"].sum() + p["vg"].sum()) - 15 * n
    assert dof - K * n < costs[-1] < dof + 4 * np.sqrt(2 * dof), (costs[-1], dof)


def test_estimate_motion_with_zero_ages_is_the_motion_without_timing():
    from imuarray.fusion.motion import estimate_motion

    p = _problem(33, sawtooth=False)
    kw = dict(accel_std=p["sa"], gyro_std=p["sg"], accel_valid=p["va"], gyro_valid=p["vg"],
              accel_gain=p["Ta"], accel_bias=p["ba"], gyro_gain=p["Tg"], gyro_bias=p["bg"])
    plain = estimate_motion(p["ya"], p["yg"], p["r"], **kw)
    timed = estimate_motion(p["ya"], p["yg"], p["r"], delay=np.zeros(p["tau"].shape), **kw)
    assert plain.sdot is None and timed.sdot is not None
    for f, scale in (("s", 10.0), ("w", 15.0), ("dw", 300.0)):
        assert np.abs(getattr(timed, f) - getattr(plain, f)).max() < 1e-9 * scale, f
    np.testing.assert_array_equal(timed.sdot, 0.0)  # not determined: left at its start
    np.testing.assert_allclose(timed.cov, plain.cov, rtol=1e-6, atol=1e-12)
    np.testing.assert_array_equal(timed.delay, 0.0)


def test_estimate_motion_with_timing_recovers_the_motion_and_matches_calibration():
    """On readings of the timed model, the timed estimate of ω̇ is far closer
    to the truth than the estimate without timing, its σ is consistent
    with its error, and it is the very solve the calibration uses."""
    from imuarray.calibration import timing as tmod
    from imuarray.fusion.motion import estimate_motion

    p = _problem(34, n=600)  # its gains, ages and masks; the motion drawn here
    rng = np.random.default_rng(34)
    n, K = p["tau"].shape
    kw = dict(accel_std=p["sa"], gyro_std=p["sg"], accel_valid=p["va"], gyro_valid=p["vg"],
              accel_gain=p["Ta"], accel_bias=p["ba"], gyro_gain=p["Tg"], gyro_bias=p["bg"])
    s, w, dw, sd, dwg = (rng.normal(0, sc, (n, 3)) for sc in (10, 15, 300, 2000, 300))
    tau = p["tau"]
    ua = accel_timed(s, w, dw, sd, p["r"], tau)
    ug = gyro_timed(w, dwg, tau, p["lag"])
    ya = np.einsum("kij,nkj->nki", p["Ta"], ua) + p["ba"] + rng.normal(0, 1, (n, K, 3)) * p["sa"][:, None]
    yg = np.einsum("kij,nkj->nki", p["Tg"], ug) + p["bg"] + rng.normal(0, 1, (n, K, 3)) * p["sg"][:, None]
    plain = estimate_motion(ya, yg, p["r"], **kw)
    timed = estimate_motion(ya, yg, p["r"], delay=tau, lag=p["lag"], timed_iterations=3, **kw)
    err_t, err_0 = timed.dw - dw, plain.dw - dw
    assert np.sqrt(np.mean(err_t ** 2)) < 0.2 * np.sqrt(np.mean(err_0 ** 2))
    z = (timed.w - w) / timed.std[:, 3:6]
    assert 0.8 < np.sqrt(np.mean(z ** 2)) < 1.2
    # the calibration's timed solve (every step taken): the same numbers
    # within 1e-6 of each σ (estimate_motion ends a converged descent early,
    # fusion.timed_motion.MOTION_TOL)
    pb = tmod.TimingData(np.arange(n) / 62.5, np.where(p["va"][..., None], ya, 0.0),
                         np.where(p["vg"][..., None], yg, 0.0), p["va"], p["vg"], p["Ta"],
                         p["ba"], p["Tg"], p["bg"], p["r"], p["sa"], p["sg"])
    z0 = np.concatenate([plain.s, plain.w, plain.dw, 0 * plain.s, plain.dw], axis=1)
    zc, _, _ = tmod.timed_motion(pb, z0, np.zeros((n, K)), tau, p["lag"], None, period=1e-3,
                                 iterations=3)
    assert np.abs((zc[:, 3:6] - timed.w) / timed.std[:, 3:6]).max() < 1e-6
    sd_std = np.sqrt(np.diagonal(np.linalg.inv(tm.timed_information(
        ya, yg, ops=tm.timed_operators(p["r"], p["Ta"], p["sa"], p["Tg"], p["sg"]),
        accel_valid=p["va"], gyro_valid=p["vg"], accel_bias=p["ba"], gyro_bias=p["bg"],
        accel_std=p["sa"], gyro_std=p["sg"], z=zc, delay=tau, lag=p["lag"])),
        axis1=1, axis2=2))[:, 9:12]
    assert np.abs((zc[:, 9:12] - timed.sdot) / sd_std).max() < 1e-6
    # on two threads of the compiled loop: the same to rounding
    two = estimate_motion(ya, yg, p["r"], delay=tau, lag=p["lag"], timed_iterations=3,
                          workers=2, **kw)
    for a, b in ((two.w, timed.w), (two.dw, timed.dw), (two.sdot, timed.sdot)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())
    with pytest.raises(ValueError, match="workers must be a positive whole number"):
        estimate_motion(ya, yg, p["r"], delay=tau, workers=0, **kw)


def test_estimate_motion_timing_refuses_bad_ages():
    from imuarray.fusion.motion import estimate_motion

    p = _problem(35, n=20)
    with pytest.raises(ValueError, match="delay must be finite read-out ages of shape"):
        estimate_motion(p["ya"], p["yg"], p["r"], accel_std=p["sa"], gyro_std=p["sg"],
                        delay=np.zeros((20, 2)))
