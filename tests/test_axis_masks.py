"""Per-axis validity in the calibrator: a partly valid triad (one axis at
the rail) contributes its valid axes to the cost, the Jacobians and the
per-sample motion solves; the structured accumulations stay exact against
the generic Schur complement; samples with no fully valid gyroscope are
kept when their motion is determined; the calibration with them stays
efficient against a bound computed with the same masks."""

import dataclasses

import numpy as np
import pytest

from imuarray.calibration import calibrate, position_crb
from imuarray.calibration._motion_blocks import motion_from_partial_gyros
from imuarray.calibration._structured_full import StructuredFull
from imuarray.calibration._structured_positions import StructuredPositions
from imuarray.calibration.problem import Data, Layout, Params
from imuarray.datasets import mimu4444, simulate
from schur_checks import assert_same, assert_step_same, generic
from imuarray.datasets.simulator import Regime

PERFECT = dict(accel_gain_std=0, accel_bias_std=0, gyro_gain_std=0, gyro_bias_std=0)


def handheld(seed, *, duration=10.0, n_poses=0, perfect=True):
    """The MIMU4444 hand-held regime (per-axis rails at ±2000 °/s and ±16 g)
    without read-out timing: saturated gyroscope axes on every chip."""
    opts = {f.name: getattr(Regime.preset("mimu4444-handheld"), f.name)
            for f in dataclasses.fields(Regime) if f.name != "name"}
    opts.update(n_poses=n_poses, timing=None, **(PERFECT if perfect else {}))
    return simulate(mimu4444(corners=True), duration=duration, seed=seed, **opts)


def partial_data(lg, rng, *, accel_axes):
    """Data with random partly valid triads: gyroscope axes (and, with
    ``accel_axes``, accelerometer axes) masked one by one."""
    n, K = lg.accel_valid.shape
    G = lg.gyro_valid.shape[1]
    gx = rng.random((n, G, 3)) > 0.15
    gx[::9] = True
    gx[::11, :, 2] = False  # an axis masked on every gyroscope
    ax = np.ones((n, K, 3), bool)
    if accel_axes:
        ax = rng.random((n, K, 3)) > 0.05
        ax[:, 0] = True  # the reference triad stays whole
        ax[::4, 1:] = True  # and enough whole triads per sample
    return Data(lg.accel, lg.gyro, ax.all(axis=-1), gx.all(axis=-1), lg.truth.accel_std,
                lg.truth.gyro_std, accel_axis_valid=ax if accel_axes else None,
                gyro_axis_valid=gx)


def state(lg, rng, *, full):
    t = lg.truth
    r = t.positions - t.positions[0]
    if full:
        prm = Params(r + 1e-3 * rng.normal(size=(8, 3)),
                     t.accel_gain + 0.02 * rng.normal(size=(8, 3, 3)), t.accel_bias,
                     t.gyro_gain + 0.02 * rng.normal(size=(8, 3, 3)), t.gyro_bias)
    else:
        prm = Params.identity(r + 1e-4 * rng.normal(size=(8, 3)), 8)
    x = np.concatenate([t.s, t.w, t.dw], axis=1)
    return prm, x + 0.01 * rng.normal(size=x.shape)


@pytest.mark.parametrize("full", [False, True])
def test_structured_accumulation_with_axis_masks_equals_the_generic_schur(full):
    # Per-axis masks on the gyroscopes (and the accelerometers, full model),
    # gains away from identity, away from the optimum, scores per segment;
    # then the motion's back-substitution.
    lg = simulate(mimu4444(corners=True), duration=1.5, rate=100.0, seed=41, n_poses=0,
                  **({} if full else PERFECT))
    rng = np.random.default_rng(41)
    data = partial_data(lg, rng, accel_axes=full)
    assert (~data.gyro_valid).all(axis=1).any()  # samples with no whole gyroscope
    layout = Layout(8, 8, full=full, reference=0)
    prm, x = state(lg, rng, full=full)
    seg = (np.arange(data.n) * 7) % 13
    ref, blk = generic(prm, x, data, layout, seg)
    sa = (StructuredFull if full else StructuredPositions)(data, layout)
    ours = sa.accumulate(prm, x, score_segment=seg, n_segments=13, chunk=53, workers=2, keep=True)
    assert_same(ours, ref)
    assert_step_same(sa, ours, ref, blk, layout, prm, x, data, rng)


@pytest.mark.parametrize("full", [False, True])
def test_whole_triad_axis_masks_equal_the_triad_masks(full):
    # Axis masks that only mask whole triads go through the per-axis code
    # and give the triad masks' equations.
    lg = simulate(mimu4444(corners=True), duration=1.5, rate=100.0, seed=42, n_poses=0,
                  **({} if full else PERFECT))
    rng = np.random.default_rng(42)
    av, gv = lg.accel_valid.copy(), lg.gyro_valid.copy()
    av[::5, 3] = av[::7, 1] = False
    gv[::3, 2] = gv[::4, 5] = False
    t = lg.truth
    triad = Data(lg.accel, lg.gyro, av, gv, t.accel_std, t.gyro_std)
    axes = Data(lg.accel, lg.gyro, av, gv, t.accel_std, t.gyro_std,
                accel_axis_valid=np.repeat(av[..., None], 3, axis=2) if full else None,
                gyro_axis_valid=np.repeat(gv[..., None], 3, axis=2))
    layout = Layout(8, 8, full=full, reference=0)
    prm, x = state(lg, rng, full=full)
    seg = np.arange(lg.n_samples) // 20
    cls = StructuredFull if full else StructuredPositions
    a = cls(triad, layout).accumulate(prm, x, score_segment=seg, n_segments=seg.max() + 1)
    b = cls(axes, layout).accumulate(prm, x, score_segment=seg, n_segments=seg.max() + 1)
    assert_same(b, a)


def test_positions_model_refuses_partial_accelerometer_axes():
    lg = simulate(mimu4444(corners=True), duration=1.0, rate=100.0, seed=43, n_poses=0, **PERFECT)
    data = partial_data(lg, np.random.default_rng(43), accel_axes=True)
    with pytest.raises(ValueError, match="positions model takes accelerometer masks per triad"):
        StructuredPositions(data, Layout(8, 8, full=False, reference=0))


def test_motion_without_a_whole_gyroscope_is_recovered_from_the_rail_start():
    # Gyroscope z clipped at the rail on every chip: the valid x, y axes and
    # the accelerometers give ω_z (its sign from the clipped readings).
    lg = handheld(44, duration=20.0)
    t = lg.truth
    rows = np.flatnonzero((~lg.gyro_valid).all(axis=1) & (lg.pose < 0) if lg.pose is not None
                          else (~lg.gyro_valid).all(axis=1))
    assert rows.size > 50
    data = Data(lg.accel, lg.gyro, lg.accel_valid, lg.gyro_valid, t.accel_std, t.gyro_std,
                gyro_axis_valid=lg.gyro_axis_valid)
    prm = Params.identity(t.positions - t.positions[0], 8)
    x, det = motion_from_partial_gyros(data, prm, rows)
    assert det.mean() > 0.9
    err = x[det, 3:6] - t.w[rows[det]]
    # ω_z of such a sample: σ from the accelerometers, about 0.01–0.05 rad/s
    assert np.median(np.abs(err)) < 0.05
    assert np.all(np.abs(err) < 1.0)  # no sample on the mirrored branch (|ω_z| > 30 rad/s)


def test_a_masked_reading_that_is_not_a_rail_value_leaves_the_sample_out():
    # A masked gyroscope axis whose reading claims half as much again as the
    # motion has: the fitted reading falls short of it by more than the
    # margin (a fifth of the reading), so the sample is not determined.
    lg = simulate(mimu4444(corners=True), duration=1.0, rate=100.0, seed=45, n_poses=0, **PERFECT)
    t = lg.truth
    gx = np.ones(lg.gyro.shape, bool)
    gx[:, :, 2] = False
    gyro = lg.gyro.copy()
    gyro[:, :, 2] = np.sign(t.w[:, None, 2]) * (1.5 * np.abs(t.w[:, None, 2]) + 5.0)
    data = Data(lg.accel, gyro, lg.accel_valid, gx.all(axis=-1), t.accel_std, t.gyro_std,
                gyro_axis_valid=gx)
    prm = Params.identity(t.positions - t.positions[0], 8)
    rows = np.flatnonzero(np.linalg.norm(t.w[:, :2], axis=1) > 3.0)
    _, det = motion_from_partial_gyros(data, prm, rows)
    assert rows.size > 20 and not det.any()
    gyro[:, :, 2] = np.sign(t.w[:, None, 2]) * np.maximum(np.abs(t.w[:, None, 2]) - 5.0, 0)
    data.gyro = gyro  # now a reading below the true rate: a consistent rail
    x, det = motion_from_partial_gyros(data, prm, rows)
    keep = det & (np.abs(t.w[rows, 2]) > 6.0)
    assert keep.sum() > 10
    np.testing.assert_allclose(x[keep, 5], t.w[rows[keep], 2], atol=0.2)


def test_calibration_uses_the_partial_gyroscopes_and_stays_efficient():
    # Positions model on the hand-held regime: every sample with a valid
    # gyroscope axis and its motion determined is fitted; over seeded runs
    # the RMSE is within the CRB computed with the same per-axis masks,
    # which is below the bound of the whole triads alone.
    err2, crb2, crb2_triad = [], [], []
    for seed in range(24):
        lg = handheld(300 + seed)
        t = lg.truth
        cal = calibrate(lg, accel_std=t.accel_std, gyro_std=t.gyro_std, timing="off",
                        axis_masks=True)
        assert cal.converged
        use = lg.accel_valid[:, 0] & (lg.accel_valid.sum(axis=1) >= 3)
        ax = use & lg.gyro_axis_valid.any(axis=(1, 2))
        tr = use & lg.gyro_valid.any(axis=1)
        # at least 9 in 10 of the samples without a whole gyroscope are kept
        assert cal.n_dynamic >= tr.sum() + 0.9 * (ax.sum() - tr.sum())
        assert cal.metadata["partial_gyro_samples"] == cal.n_dynamic - tr.sum()
        kw = dict(accel_std=t.accel_std, gyro_std=t.gyro_std, n_gyro=8)
        crb = position_crb(t.w[ax], t.dw[ax], t.positions, accel_valid=lg.accel_valid[ax],
                           gyro_axis_valid=lg.gyro_axis_valid[ax], **kw)
        crb_t = position_crb(t.w[tr], t.dw[tr], t.positions, accel_valid=lg.accel_valid[tr],
                             gyro_valid=lg.gyro_valid[tr], **kw)
        r = t.positions - t.positions[0]
        err2.append(np.sum((cal.positions - r)[1:] ** 2))
        crb2.append(np.trace(crb[1:], axis1=1, axis2=2).sum())
        crb2_triad.append(np.trace(crb_t[1:], axis1=1, axis2=2).sum())
    assert np.mean(crb2) < 0.9 * np.mean(crb2_triad)  # the partial readings inform
    ratio = np.sqrt(np.mean(err2) / np.mean(crb2))
    assert 0.85 < ratio < 1.10


def test_full_model_with_axis_masks_recovers_the_truth_and_default_is_by_triad():
    # Full model on the hand-held regime with static poses and sensor
    # errors: partly saturated triads of both kinds fitted; the positions
    # within their σ of the truth (in the calibration's gauge). Default:
    # triads whole, the samples without a whole gyroscope dropped.
    from imuarray.calibration.solvers import truth_in_gauge

    from imuarray.datasets import ArrayLog

    lg = handheld(46, duration=20.0, n_poses=20, perfect=False)
    t = lg.truth
    rng = np.random.default_rng(46)
    ax = lg.accel_axis_valid & ~((rng.random(lg.accel.shape) < 0.03) & (lg.pose < 0)[:, None, None])
    ax[:, 0] = lg.accel_axis_valid[:, 0]  # partly valid accelerometers too, not the reference
    lg = ArrayLog(lg.time, lg.accel, lg.gyro, board=lg.board, accel_axis_valid=ax,
                  gyro_axis_valid=lg.gyro_axis_valid, pose=lg.pose, truth=t)
    kw = dict(model="full", accel_std=t.accel_std, gyro_std=t.gyro_std, timing="off")
    cal = calibrate(lg, axis_masks=True, **kw)
    triad = calibrate(lg, **kw)
    assert cal.converged and triad.converged
    assert triad.metadata["partial_gyro_samples"] == 0
    assert cal.metadata["partial_gyro_samples"] > 50
    assert cal.n_dynamic == triad.n_dynamic + cal.metadata["partial_gyro_samples"]
    ref = truth_in_gauge(t.positions, t.accel_gain, t.accel_bias, t.gyro_gain, t.gyro_bias)
    z = ((cal.positions - ref.r) / np.where(cal.position_std > 0, cal.position_std, 1))[1:]
    assert np.sqrt(np.mean(z ** 2)) < 2.0
    # more readings, more information: the white-noise σ falls everywhere
    ratio = (np.array(cal.metadata["white_position_std_m"])[1:]
             / np.array(triad.metadata["white_position_std_m"])[1:])
    assert np.all(ratio < 1.01) and np.mean(ratio) < 0.97


def test_timing_passes_keep_the_per_axis_masks():
    """calibrate(timing="on", axis_masks=True): the corrected logs of the
    read-out timing passes carry the per-axis masks, so the final pass still
    fits the samples without a whole gyroscope."""
    lg = dataclasses.replace(Regime.preset("mimu4444-handheld"), n_poses=12).simulate(
        mimu4444(corners=True), duration=20.0, seed=3)
    gv = np.asarray(lg.gyro_valid)
    assert (~gv.any(axis=1)).sum() > 20  # the spins clip every gyroscope's triad
    cal = calibrate(lg, model="full", timing="on", axis_masks=True)
    assert cal.timing is not None
    assert cal.metadata["partial_gyro_samples"] > 20
