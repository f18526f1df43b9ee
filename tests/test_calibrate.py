"""The batch calibrator: efficiency against the CRB, the alternating
scheme's monotone cost and common optimum, convergence from a closed-form
start and from anywhere on the board, the full model, masks, excitation."""

import numpy as np
import pytest
from scipy.linalg import block_diag

from imuarray.calibration import CalibrationError, calibrate, position_crb
from imuarray.calibration.solvers import truth_in_gauge
from imuarray.datasets import mimu4444, simulate
from imuarray.fusion.model import accel_jacobian_motion, accel_jacobian_position

PERFECT = dict(accel_gain_std=0, accel_bias_std=0, gyro_gain_std=0, gyro_bias_std=0)


def sim_positions(seed, *, duration=3.0, board=None, **kw):
    board = board or mimu4444(corners=True)
    return simulate(board, duration=duration, rate=100.0, seed=seed, n_poses=0, **PERFECT, **kw)


def true_rel(log_):
    p = log_.truth.positions
    return p - p[0]


def crb_of(log_):
    t = log_.truth
    moving = log_.pose < 0 if log_.pose is not None else slice(None)
    return position_crb(t.w[moving], t.dw[moving], t.positions, accel_std=t.accel_std,
                        gyro_std=t.gyro_std, n_gyro=log_.n_gyro)


def test_positions_model_is_efficient():
    # Over 20 seeded runs the RMSE is within 10 % of the CRB.
    err2, crb2 = [], []
    for seed in range(20):
        lg = sim_positions(100 + seed)
        cal = calibrate(lg, accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std)
        assert cal.converged
        err2.append(np.sum((cal.positions - true_rel(lg))[1:] ** 2))
        crb2.append(np.trace(crb_of(lg)[1:], axis1=1, axis2=2).sum())
    ratio = np.sqrt(np.mean(err2) / np.mean(crb2))
    assert 0.85 < ratio < 1.10


def test_gauss_newton_converges_in_a_handful_of_iterations():
    lg = sim_positions(1)
    cal = calibrate(lg, accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std)
    assert cal.converged and cal.iterations <= 6
    assert np.all(np.diff(cal.cost_history) <= 0)


def test_crb_equals_the_dense_fisher_information():
    # The Schur-complement bound against the inverse of JᵀJ of the whole
    # problem (every sample's motion and the positions), formed densely.
    rng = np.random.default_rng(5)
    K, G, n = 4, 2, 25
    r = np.array([[0, 0, 0], [0.02, 0, 0.001], [0, 0.015, -0.002], [0.01, 0.01, 0.01]])
    w, dw = 8 * rng.normal(size=(n, 3)), 80 * rng.normal(size=(n, 3))
    sa, sg = 0.05, 0.01
    Jm = accel_jacobian_motion(w, r) / sa  # (n, K, 3, 9)
    Jr = accel_jacobian_position(w, dw) / sa  # (n, 3, 3)
    rows = []
    for i in range(n):
        A = np.zeros((3 * K + 3 * G, 9 * n + 3 * (K - 1)))
        for k in range(K):
            A[3 * k:3 * k + 3, 9 * i:9 * i + 9] = Jm[i, k]
            if k:
                A[3 * k:3 * k + 3, 9 * n + 3 * (k - 1):9 * n + 3 * k] = Jr[i]
        for j in range(G):
            A[3 * K + 3 * j:3 * K + 3 * j + 3, 9 * i + 3:9 * i + 6] = np.eye(3) / sg
        rows.append(A)
    J = np.concatenate(rows)
    cov = np.linalg.inv(J.T @ J)[9 * n:, 9 * n:]
    dense = block_diag(np.zeros((3, 3)), cov)
    ours = position_crb(w, dw, r, accel_std=sa, gyro_std=sg, n_gyro=G, full=True)
    np.testing.assert_allclose(ours, dense, rtol=1e-6, atol=1e-16)
    blocks = position_crb(w, dw, r, accel_std=sa, gyro_std=sg, n_gyro=G)
    np.testing.assert_allclose(blocks[2], dense[6:9, 6:9], rtol=1e-6)


def test_alternating_cost_falls_at_every_iteration_and_meets_gauss_newton():
    lg = sim_positions(2, duration=2.0)
    std = dict(accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std)
    gn = calibrate(lg, **std)
    alt = calibrate(lg, method="alternating", max_iter=3000, tol=1e-15, **std)
    hist = np.array(alt.cost_history)
    assert len(hist) > 10
    assert np.all(np.diff(hist) <= 1e-12 * hist[:-1])  # monotone, to rounding
    sigma = np.sqrt(np.trace(crb_of(lg)[1:], axis1=1, axis2=2) / 3)
    gap = np.linalg.norm(alt.positions - gn.positions, axis=1)[1:]
    assert np.all(gap < 0.01 * sigma)
    assert alt.iterations > 5 * gn.iterations


@pytest.mark.parametrize("seed", [10, 11, 12])
def test_converges_from_anywhere_on_the_board(seed):
    # Initial positions drawn uniformly over the 53 mm × 33 mm board.
    lg = sim_positions(seed)
    std = dict(accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std)
    ref = calibrate(lg, **std)
    rng = np.random.default_rng(seed)
    init = rng.uniform([-0.0265, -0.0165, -0.002], [0.0265, 0.0165, 0.002], size=(8, 3))
    cal = calibrate(lg, initial=init, **std)
    assert cal.converged
    np.testing.assert_allclose(cal.positions, ref.positions, atol=1e-8)


def test_closed_form_start_is_close_and_converges():
    from imuarray.calibration.solvers import closed_form_positions
    for seed in range(20, 25):
        lg = sim_positions(seed, board=mimu4444())
        r0 = closed_form_positions(lg.accel, lg.gyro, lg.time, lg.accel_valid, lg.gyro_valid,
                                   reference=0)
        assert np.abs(r0 - true_rel(lg)).max() < 2e-3  # within 2 mm before any iteration
        cal = calibrate(lg, accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std)
        assert cal.converged
        assert np.sqrt(np.mean((cal.positions - true_rel(lg)) ** 2)) < 3 * np.sqrt(
            np.mean(np.trace(crb_of(lg), axis1=1, axis2=2)) / 3)


def test_full_model_recovers_positions_and_intrinsics():
    lg = simulate(mimu4444(corners=True), duration=50.0, rate=100.0, seed=7, n_poses=20,
                  pose_duration=1.0)
    cal = calibrate(lg, model="full")
    assert cal.converged and cal.iterations <= 10
    t = lg.truth
    g = truth_in_gauge(t.positions, t.accel_gain, t.accel_bias, t.gyro_gain, t.gyro_bias)
    z_pos = (cal.positions - g.r)[1:] / cal.position_std[1:]
    z_ab = (cal.accel_bias - g.ba) / cal.accel_bias_std
    z_gb = (cal.gyro_bias - g.bg) / cal.gyro_bias_std
    for z in (z_pos, z_ab, z_gb):
        assert np.sqrt(np.mean(z ** 2)) < 2.0 and np.abs(z).max() < 5
    # the noise levels were estimated from the static poses
    np.testing.assert_allclose(cal.accel_std, t.accel_std, rtol=0.1)
    np.testing.assert_allclose(cal.gyro_std, t.gyro_std, rtol=0.1)
    # the gauge holds exactly
    assert np.all(cal.accel_gain[0][np.tril_indices(3, -1)] == 0)
    assert np.mean(np.diagonal(cal.gyro_gain, axis1=1, axis2=2)) == pytest.approx(1, abs=1e-12)


def test_masked_readings_are_left_out():
    from imuarray.datasets import ArrayLog
    lg = sim_positions(3)
    std = dict(accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std)
    av, gv = lg.accel_valid.copy(), lg.gyro_valid.copy()
    av[::7, 3] = False
    gv[::5, 2] = False
    garbage_a, garbage_g = lg.accel.copy(), lg.gyro.copy()
    garbage_a[~av] = 1e3  # what a saturated or broken reading might hold
    garbage_g[~gv] = np.nan
    cals = [calibrate(ArrayLog(lg.time, a, g, board=lg.board, accel_valid=av, gyro_valid=gv,
                               pose=lg.pose), **std)
            for a, g in ((lg.accel, lg.gyro), (garbage_a, garbage_g))]
    # what the masked readings held changes nothing
    np.testing.assert_array_equal(cals[0].positions, cals[1].positions)
    # and the estimate stays close to that from all readings
    clean = calibrate(lg, **std)
    sigma = np.sqrt(np.trace(crb_of(lg), axis1=1, axis2=2) / 3)
    assert np.all(np.linalg.norm(cals[1].positions - clean.positions, axis=1)[1:] < 2 * sigma[1:])
    assert cals[1].n_dynamic == lg.n_samples


def test_rotation_about_one_axis_is_refused_naming_z():
    lg = sim_positions(4, motion="single-axis")
    with pytest.raises(CalibrationError, match=r"does not determine index 1 z.*rotate the board about its x and y"):
        calibrate(lg, accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std)


def test_static_only_recording_is_refused():
    lg = simulate(mimu4444(corners=True), duration=40.0, rate=100.0, seed=5, n_poses=6,
                  pose_duration=4.0, **PERFECT)
    still = lg.slice_samples(0, int(np.flatnonzero(lg.pose >= 0)[-1]) + 1)
    still = still.with_pose(np.maximum(still.pose, 0))  # no moving samples at all
    with pytest.raises(CalibrationError, match="moving samples"):
        calibrate(still, accel_std=0.04, gyro_std=0.003)


def test_white_and_sandwich_sigma_agree_on_well_specified_data():
    lg = sim_positions(6, duration=10.0)
    cal = calibrate(lg, accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std)
    white = np.asarray(cal.metadata["white_position_std_m"])[1:]
    ratio = cal.position_std[1:] / white
    assert 0.6 < np.median(ratio) < 1.4
    assert "sandwich" in cal.sigma


def test_noise_levels_from_residuals_without_static_phase():
    lg = sim_positions(8)
    cal = calibrate(lg)
    assert cal.metadata["noise_from"] == "residuals"
    np.testing.assert_allclose(cal.accel_std, lg.truth.accel_std, rtol=0.1)
    np.testing.assert_allclose(cal.gyro_std, lg.truth.gyro_std, rtol=0.1)


def test_progress_bar_goes_to_stderr(capsys):
    lg = sim_positions(9, duration=2.0)
    calibrate(lg, accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std, progress=True)
    out = capsys.readouterr()
    assert out.out == "" and "calibrate (gauss-newton)" in out.err


@pytest.mark.parametrize("kwargs, match", [
    (dict(model="intrinsics"), "model must be one of"),
    (dict(method="newton"), "method must be one of"),
    (dict(reference=8), r"reference=8 is not an accelerometer index in 0\.\.7"),
    (dict(initial=np.zeros((3, 3))), r"initial must be finite positions of shape \(8, 3\)"),
    (dict(accel_std=-1.0), "accel_std must be a positive scalar"),
    (dict(model="full"), "needs static poses"),
    (dict(workers=0), "workers must be a positive integer"),
])
def test_bad_arguments_are_named(kwargs, match):
    lg = sim_positions(0, duration=2.0)
    with pytest.raises(ValueError, match=match):
        calibrate(lg, **kwargs)


def test_full_model_alternating_cost_never_rises():
    lg = simulate(mimu4444(corners=True), duration=36.0, rate=100.0, seed=17, n_poses=20,
                  pose_duration=1.0)
    alt = calibrate(lg, model="full", method="alternating", max_iter=12, tol=1e-15)
    hist = np.array(alt.cost_history)
    assert len(hist) == 13 and not alt.converged
    assert np.all(np.diff(hist) <= 1e-12 * hist[:-1])
    assert hist[-1] < 0.05 * hist[0]  # it does make progress
    # the gauge holds along the way
    assert np.all(alt.accel_gain[0][np.tril_indices(3, -1)] == 0)
    assert np.mean(np.diagonal(alt.gyro_gain, axis1=1, axis2=2)) == pytest.approx(1, abs=1e-12)


def masked_data(lg):
    """The solver's Data of a simulated log with a few accelerometer and
    gyroscope readings masked out."""
    from imuarray.calibration.problem import Data

    av, gv = lg.accel_valid.copy(), lg.gyro_valid.copy()
    av[::5, 3] = av[::7, 1] = False
    gv[::3, 2] = False
    return Data(lg.accel, lg.gyro, av, gv, lg.truth.accel_std, lg.truth.gyro_std)


def test_structured_positions_accumulation_equals_the_generic_schur():
    # The W = ZΠ shortcut of the positions model against the generic
    # per-triad Schur accumulation, with masks and away from the optimum.
    from imuarray.calibration._schur import Accumulator
    from imuarray.calibration._structured_positions import StructuredPositions
    from imuarray.calibration.problem import Layout, Params, dynamic_blocks
    lg = sim_positions(31, duration=2.0)
    t = lg.truth
    data = masked_data(lg)
    layout = Layout(8, 8, full=False, reference=0)
    rng = np.random.default_rng(31)
    prm = Params.identity(true_rel(lg) + 1e-4 * rng.normal(size=(8, 3)), 8)
    x = np.concatenate([t.s, t.w, t.dw], axis=1) + 0.01 * rng.normal(size=(lg.n_samples, 9))
    seg = np.arange(data.n) // 50
    generic = Accumulator(layout, n_score_blocks=seg.max() + 1)
    generic.add(dynamic_blocks(prm, x, data, slice(None), full=False), seg)
    generic.finish()
    ours = StructuredPositions(data, layout).accumulate(prm, x, score_segment=seg,
                                                        n_segments=seg.max() + 1, chunk=37)
    scale = np.abs(generic.S).max()
    np.testing.assert_allclose(ours.S, generic.S, atol=1e-12 * scale)
    np.testing.assert_allclose(ours.rhs, generic.rhs, atol=1e-12 * np.abs(generic.rhs).max())
    np.testing.assert_allclose(ours.scores, generic.scores, atol=1e-12 * np.abs(generic.scores).max())
    assert ours.cost == pytest.approx(generic.cost, rel=1e-12)


def test_threaded_passes_equal_the_serial_ones():
    # Threads take the chunks; the partial sums are added in chunk order,
    # so the accumulation and the motion do not depend on the thread count.
    from imuarray.calibration import solvers
    from imuarray.calibration._structured_positions import StructuredPositions
    from imuarray.calibration.problem import Data, Layout, Params
    lg = sim_positions(33, duration=2.0)
    t = lg.truth
    av = lg.accel_valid.copy()
    av[::5, 3] = av[::7, 1] = False
    data = Data(lg.accel, lg.gyro, av, lg.gyro_valid, t.accel_std, t.gyro_std)
    layout = Layout(8, 8, full=False, reference=0)
    prm = Params.identity(true_rel(lg) + 1e-4 * np.random.default_rng(33).normal(size=(8, 3)), 8)
    x = np.concatenate([t.s, t.w, t.dw], axis=1)
    seg = np.arange(data.n) // 50
    sp = StructuredPositions(data, layout)
    one, three = (sp.accumulate(prm, x, score_segment=seg, n_segments=seg.max() + 1, chunk=29,
                                workers=w) for w in (1, 3))
    for a, b in ((one.S, three.S), (one.rhs, three.rhs), (one.scores, three.scores)):
        np.testing.assert_array_equal(a, b)
    assert one.cost == three.cost
    import imuarray.fusion.motion as motion
    old, motion._CHUNK = motion._CHUNK, 64  # several pieces on 2 and 3 threads
    try:
        m1, x1 = solvers.motion_given_params(data, prm, workers=1)
        for w in (2, 3):
            mw, xw = solvers.motion_given_params(data, prm, workers=w)
            np.testing.assert_array_equal(xw, x1)
            np.testing.assert_array_equal(mw.cov, m1.cov)
    finally:
        motion._CHUNK = old
    cals = [calibrate(lg, accel_std=t.accel_std, gyro_std=t.gyro_std, workers=w) for w in (1, 2)]
    np.testing.assert_array_equal(cals[0].positions, cals[1].positions)
    np.testing.assert_array_equal(cals[0].position_cov, cals[1].position_cov)


def test_gauss_newton_hands_back_the_accumulation_at_its_optimum():
    # The solver's last accumulation (reused for σ and the residual RMS)
    # is the one at the state it returns.
    from imuarray.calibration import solvers
    from imuarray.calibration.problem import Data, Layout, Params
    lg = sim_positions(34, duration=2.0)
    t = lg.truth
    data = Data(lg.accel, lg.gyro, lg.accel_valid, lg.gyro_valid, t.accel_std, t.gyro_std)
    layout = Layout(8, 8, full=False, reference=0)
    prm = Params.identity(true_rel(lg) + 2e-4, 8)
    _, x = solvers.motion_given_params(data, prm)
    seg = np.arange(data.n) // 50
    st, rep = solvers.gauss_newton(data, solvers.State(prm, x, None), layout, full=False,
                                   score_segment=seg, n_segments=seg.max() + 1)
    assert rep.converged and rep.iterations >= 2
    fresh = solvers.accumulate(data, st, layout, full=False, score_segment=seg,
                               n_segments=seg.max() + 1)
    np.testing.assert_allclose(rep.accumulation.S, fresh.S, rtol=0, atol=1e-13 * np.abs(fresh.S).max())
    np.testing.assert_allclose(rep.accumulation.scores, fresh.scores, rtol=0,
                               atol=1e-13 * np.abs(fresh.scores).max())
    assert rep.accumulation.cost == pytest.approx(fresh.cost, rel=1e-14)
    assert st.cost == rep.accumulation.cost == rep.cost_history[-1]
    assert st.cost == pytest.approx(solvers.total_cost(data, st), rel=1e-12)


def test_structured_full_accumulation_equals_the_generic_schur():
    # The full model's W = Z Π accumulation against the generic per-triad
    # Schur accumulation: gains away from identity (the curvature is exact,
    # nothing neglected), masks on both sensor kinds, away from the optimum,
    # reduced scores per time segment (runs) and per unsorted segment.
    from imuarray.calibration._schur import Accumulator
    from imuarray.calibration._structured_full import StructuredFull
    from imuarray.calibration.problem import Data, Layout, Params, dynamic_blocks, dynamic_residuals
    lg = simulate(mimu4444(corners=True), duration=2.0, rate=100.0, seed=32, n_poses=0)
    t = lg.truth
    data = masked_data(lg)
    layout = Layout(8, 8, full=True, reference=0)
    rng = np.random.default_rng(32)
    prm = Params(true_rel(lg) + 1e-3 * rng.normal(size=(8, 3)),
                 t.accel_gain + 0.02 * rng.normal(size=(8, 3, 3)), t.accel_bias,
                 t.gyro_gain + 0.02 * rng.normal(size=(8, 3, 3)), t.gyro_bias)
    x = np.concatenate([t.s, t.w, t.dw], axis=1)
    x = x + 0.01 * rng.normal(size=x.shape)
    unmasked = Data(lg.accel, lg.gyro, lg.accel_valid, lg.gyro_valid, t.accel_std, t.gyro_std)
    cases = [(unmasked, np.arange(data.n) // 50)]  # one mask pattern
    cases += [(data, seg) for seg in (np.arange(data.n) // 50, (np.arange(data.n) * 7) % 13)]
    for dat, seg in cases:
        sf = StructuredFull(dat, layout)
        blk = dynamic_blocks(prm, x, dat, slice(None), full=True)
        generic = Accumulator(layout, n_score_blocks=seg.max() + 1)
        generic.add(blk, seg)
        generic.finish()
        ours = sf.accumulate(prm, x, score_segment=seg, n_segments=seg.max() + 1, chunk=53,
                             workers=2, keep=True)
        np.testing.assert_allclose(ours.S, generic.S, atol=1e-12 * np.abs(generic.S).max())
        np.testing.assert_allclose(ours.rhs, generic.rhs, atol=1e-12 * np.abs(generic.rhs).max())
        np.testing.assert_allclose(ours.scores, generic.scores,
                                   atol=1e-12 * np.abs(generic.scores).max())
        assert ours.cost == pytest.approx(generic.cost, rel=1e-12)
    # back-substitution of the motion: with the kept solves and without
    U, gx = generic._U(blk)
    W, _ = generic._W(blk)
    delta = 1e-4 * rng.normal(size=layout.size)
    prm_new = layout.unpack(layout.pack(prm) + delta, prm)
    x_ref = x + np.linalg.solve(U, (gx - W @ delta)[..., None])[..., 0]
    ea, eg, _ = dynamic_residuals(prm_new, x_ref, data, slice(None))
    for kept in (None, ours.kept):
        x_new, cost = sf.step(prm, x, delta, prm_new, kept=kept, chunk=41)
        np.testing.assert_allclose(x_new, x_ref, rtol=0, atol=1e-12 * np.abs(x).max())
        assert cost == pytest.approx(float((ea ** 2).sum() + (eg ** 2).sum()), rel=1e-12)
