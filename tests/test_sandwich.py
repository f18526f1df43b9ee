"""The sandwich σ with few score blocks: the leverage-corrected (CR3)
covariance against the exact delete-one-block jackknife of a linear model,
the per-block informations against the accumulated one, and a seeded Monte
Carlo of the σ that ``calibrate`` reports by default."""

import numpy as np
import pytest

from imuarray.calibration import calibrate
from imuarray.calibration._sandwich import BlockInformations, block_informations, cluster_covariance
from imuarray.calibration.solvers import truth_in_gauge
from imuarray.datasets import mimu4444, simulate

PERFECT = dict(accel_gain_std=0.0, accel_bias_std=0.0, gyro_gain_std=0.0, gyro_bias_std=0.0)


def test_cr3_is_the_delete_one_block_jackknife_of_a_linear_model():
    # Linear least squares y = X θ + e in 12 blocks of 9 rows, 7 parameters:
    # the corrected sandwich must equal Σ_b (θ̂₋b − θ̂)(θ̂₋b − θ̂)ᵀ from
    # refitting without each block, and the plain one C (Σ ĝ ĝᵀ) C.
    rng = np.random.default_rng(3)
    n_blocks, rows, p = 12, 9, 7
    X = rng.normal(size=(n_blocks * rows, p)) * np.linspace(0.5, 3.0, p)
    y = X @ rng.normal(size=p) + rng.normal(size=n_blocks * rows)
    block = np.repeat(np.arange(n_blocks), rows)
    S = X.T @ X
    C = np.linalg.inv(S)
    theta = C @ X.T @ y
    e = y - X @ theta
    scores = np.stack([X[block == b].T @ e[block == b] for b in range(n_blocks)])
    S_b = np.stack([X[block == b].T @ X[block == b] for b in range(n_blocks)])
    jack = np.zeros((p, p))
    for b in range(n_blocks):
        keep = block != b
        d = np.linalg.lstsq(X[keep], y[keep], rcond=None)[0] - theta
        jack += np.outer(d, d)
    cov, lev = cluster_covariance(C, scores, S_b, power=1.0)
    np.testing.assert_allclose(cov, jack, rtol=1e-6, atol=1e-9 * np.abs(jack).max())
    assert 0 < lev < 1
    plain, _ = cluster_covariance(C, scores)
    np.testing.assert_allclose(plain, C @ scores.T @ scores @ C, rtol=1e-12)
    # the correction only ever adds: every block's factor (1 − μ)⁻¹ ≥ 1
    assert np.all(np.diag(cov) > np.diag(plain))


def test_cr2_is_unbiased_on_a_linear_model():
    # E[ê_b ê_bᵀ] = I − H_bb for homoskedastic errors, so the expectation of
    # CR2 is C exactly; the plain sandwich's is C − C Σ_b S_b C S_b C.
    rng = np.random.default_rng(4)
    n_blocks, rows, p = 6, 5, 8
    X = rng.normal(size=(n_blocks * rows, p))
    block = np.repeat(np.arange(n_blocks), rows)
    S = X.T @ X
    C = np.linalg.inv(S)
    Mres = np.eye(len(X)) - X @ C @ X.T  # ê = Mres e
    S_b = np.stack([X[block == b].T @ X[block == b] for b in range(n_blocks)])
    # E[cov] is linear in e eᵀ: average the estimator over e = unit vectors
    # (E[e eᵀ] = I = Σ_i u_i u_iᵀ)
    mean_cr2 = np.zeros((p, p))
    mean_plain = np.zeros((p, p))
    for i in range(len(X)):
        ehat = Mres[:, i]
        scores = np.stack([X[block == b].T @ ehat[block == b] for b in range(n_blocks)])
        mean_cr2 += cluster_covariance(C, scores, S_b, power=0.5)[0]
        mean_plain += cluster_covariance(C, scores)[0]
    np.testing.assert_allclose(mean_cr2, C, atol=1e-10 * np.abs(C).max())
    assert np.all(np.diag(mean_plain) < 0.9 * np.diag(C))  # biased low by far


@pytest.mark.parametrize("model", ["positions", "full"])
def test_block_informations_add_up_to_the_accumulated_information(model, monkeypatch):
    # calibrate's own accumulation at its optimum: the blocks (time segments,
    # then poses) sum to S, the matrix-free operator applies them, and the
    # corrected σ is the one reported.
    import importlib

    mod = importlib.import_module("imuarray.calibration.calibrate")
    seen = {}
    original = mod.sandwich_covariance

    def spy(data, st, layout, acc, cov_white, seg_id, n_seg, *, full):
        seen.update(data=data, st=st, layout=layout, acc=acc, seg_id=seg_id, n_seg=n_seg,
                    full=full)
        return original(data, st, layout, acc, cov_white, seg_id, n_seg, full=full)

    monkeypatch.setattr(mod, "sandwich_covariance", spy)
    lg = _simulate(model, 7)
    cal = calibrate(lg, model=model, accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std)
    acc = seen["acc"]
    BS = block_informations(seen["data"], seen["st"], seen["layout"], seen["seg_id"],
                            seen["n_seg"], full=seen["full"])
    assert BS.shape[0] == acc.scores.shape[0] == seen["n_seg"] + (20 if model == "full" else 0)
    np.testing.assert_allclose(BS.sum(axis=0), acc.S, atol=1e-11 * np.abs(acc.S).max())
    # the operator calibrate uses applies the same matrices
    op = BlockInformations(seen["data"], seen["st"], seen["layout"], seen["seg_id"],
                           seen["n_seg"], full=seen["full"])
    X = np.random.default_rng(8).normal(size=(BS.shape[0], BS.shape[1]))
    want = np.einsum("bij,bj->bi", BS, X)
    np.testing.assert_allclose(op.matvec(X), want, atol=1e-10 * np.abs(want).max())
    assert "leverage-corrected (CR3" in cal.sigma
    plain = np.asarray(cal.metadata["uncorrected_sandwich_position_std_m"])[1:]
    assert np.all(cal.position_std[1:] > plain)


def _simulate(model, seed):
    """The efficiency configurations of ``benchmarks/bench_calibration.py``
    with 8 corner IMUs and 2 s of motion at 100 Hz."""
    board = mimu4444(corners=True)
    if model == "positions":
        return simulate(board, duration=2.0, rate=100.0, seed=seed, n_poses=0, **PERFECT)
    return simulate(board, duration=32.0, rate=100.0, seed=seed, n_poses=20, pose_duration=1.0)


def _z2_per_run(model, seeds):
    """Mean of (error/σ)² over the non-reference coordinates, per run, with
    the σ calibrate reports by default."""
    out = []
    for seed in seeds:
        lg = _simulate(model, seed)
        t = lg.truth
        cal = calibrate(lg, model=model, accel_std=t.accel_std, gyro_std=t.gyro_std)
        truth = (t.positions - t.positions[0] if model == "positions" else
                 truth_in_gauge(t.positions, t.accel_gain, t.accel_bias, t.gyro_gain,
                                t.gyro_bias, reference=0).r)
        z = (np.asarray(cal.positions) - truth)[1:] / np.asarray(cal.position_std)[1:]
        out.append(float(np.mean(z ** 2)))
    return np.array(out)


@pytest.mark.parametrize("model", ["positions", "full"])
def test_default_sigma_is_honest_with_few_blocks(model):
    """error/σ RMS, √mean((error/σ)²) over 100 seeded runs × 21 coordinates,
    lies in [0.9, 1.1] for the 8-IMU, 2 s configurations (about 30 time
    segments, and 20 poses in the full model, against 21 and 210 free
    parameters), with the σ calibrate reports by default.

    Measured with these seeds: 1.009 (positions model) and 0.951 (full
    model); Monte Carlo spread of the statistic (bootstrap over the runs)
    0.028 and 0.025 (the per-run values are heavy-tailed: the errors of one
    run are correlated across coordinates). The plain sandwich measured 1.06
    and 1.31 over the benchmark's seeds. A σ 20 % too small (statistic
    × 1.25) fails both by more than 3 spreads, a σ 20 % too large (× 0.83)
    by 2 (positions) and 4 (full). 34 s (full) and 2 s (positions) at load 5.
    """
    z2 = _z2_per_run(model, range(100, 200))
    stat = float(np.sqrt(z2.mean()))
    assert 0.9 <= stat <= 1.1, f"error/σ RMS {stat:.3f} over {z2.size} runs"
