"""The default calibration's cheaper paths give the numbers of the direct
ones: the static poses' rows from one sort are the rows of the mask per
pose (noise levels and pose means bit for bit), the tone searches over the
samples that carry weight equal those over all samples, and numpy's
huge-page advice is off inside ``calibrate`` and restored after it, also
when it raises and when calls nest."""

import importlib

import numpy as np
import pytest

from imuarray.calibration import _inputs
from imuarray.calibration import timing as tmod
from imuarray.calibration._pages import small_pages
from imuarray.calibration.result import CalibrationError
from imuarray.datasets import ArrayLog, mimu4444, simulate

cm = importlib.import_module("imuarray.calibration.calibrate")


def _masked_noise_from_poses(y, valid, pose, n_poses):
    """The pooled within-pose σ per triad with a mask over the log per pose."""
    K = y.shape[1]
    ss, dof = np.zeros(K), np.zeros(K)
    for p in range(n_poses):
        sel = pose == p
        v = valid[sel]
        yp = np.where(v[..., None], y[sel], 0.0)
        cnt = v.sum(axis=0)
        mean = yp.sum(axis=0) / np.maximum(cnt, 1)[:, None]
        dev = np.where(v[..., None], y[sel] - mean[None], 0.0)
        ss += (dev ** 2).sum(axis=(0, 2))
        dof += 3 * np.maximum(cnt - 1, 0)
    return np.sqrt(ss / dof)


@pytest.mark.parametrize("runs", [True, False])
def test_pose_rows_are_the_rows_of_each_pose(runs):
    rng = np.random.default_rng(11)
    n, K, n_poses = 3000, 4, 6
    if runs:  # poses as intervals of time, motion between them
        pose = np.repeat(np.r_[np.arange(n_poses), -1], n // (n_poses + 1))
        pose = np.r_[pose, np.full(n - pose.size, -1)]
    else:  # scattered labels, one pose without samples
        pose = rng.integers(-1, n_poses - 1, n)
    rows = _inputs.pose_rows(pose, n_poses)
    assert len(rows) == n_poses
    for p, r in enumerate(rows):
        np.testing.assert_array_equal(np.arange(n)[r], np.flatnonzero(pose == p))
    if runs:
        assert all(isinstance(r, slice) for r in rows)
    y = rng.normal(size=(n, K, 3)) * 0.05 + rng.normal(size=(1, K, 3))
    valid = rng.uniform(size=(n, K)) > 0.05
    got = _inputs.noise_from_poses(y, valid, pose, n_poses)
    want = _masked_noise_from_poses(y, valid, pose, n_poses)
    np.testing.assert_array_equal(got, want)
    means, counts, const = _inputs.pose_means(y, valid, pose, n_poses, np.full(K, 0.05))
    for p in range(n_poses):
        sel = (pose == p)[:, None] & valid
        np.testing.assert_array_equal(counts[p], sel.sum(axis=0))
        if sel.any():
            k = int(np.argmax(sel.sum(axis=0)))
            np.testing.assert_allclose(means[p, k], y[sel[:, k], k].mean(axis=0), rtol=1e-12)
    assert const > 0


def test_tone_fit_over_the_weighted_samples_equals_the_fit_over_all():
    rng = np.random.default_rng(12)
    n = 4000
    t = np.sort(rng.uniform(0, 60, n))
    nu, ph = rng.uniform(-2, 2), rng.uniform()
    tau = 1e-3 * ((ph + nu * t) % 1) + rng.normal(0, 5e-5, n)
    w = (rng.uniform(size=n) > 0.3).astype(float)  # 0/1, as the gyroscope delays weigh
    sel = np.flatnonzero(w)
    kw = dict(period=1e-3, lo=-3.0, hi=3.0, step=2e-3)
    m = np.arange(-3.0, 3.0 + 1e-3, 2e-3).size
    lo_a, hi_a = tmod._tone_peak(t, tau, w, tables=tmod._grid_tables(t, -3.0, 2e-3, m), **kw)
    lo_s, hi_s = tmod._tone_peak(t[sel], tau[sel], w[sel],
                                 tables=tmod._grid_tables(t[sel], -3.0, 2e-3, m), **kw)
    assert (lo_a, hi_a) == (lo_s, hi_s)
    b_a, p_a = tmod._fit_tone(t, tau, w, period=1e-3, lo=lo_a, hi=hi_a, step=2e-3, shifted={})
    b_s, p_s = tmod._fit_tone(t[sel], tau[sel], w[sel], period=1e-3, lo=lo_s, hi=hi_s,
                              step=2e-3, shifted={})
    assert b_a == b_s
    assert abs((p_a - p_s + 0.5) % 1 - 0.5) < 1e-12
    assert abs(b_a - nu) < 2e-3  # and the fit finds the tone drawn


def _hugepage_advice():
    getter = getattr(importlib.import_module("numpy._core.multiarray"),
                     "_get_madvise_hugepage", None)
    if getter is None:
        pytest.skip("this numpy has no switch of its huge-page advice")
    return getter


def test_calibrate_runs_without_huge_pages_and_restores_the_advice(monkeypatch):
    get = _hugepage_advice()
    before = get()
    seen = []
    real = cm._calibrate

    def spy(*a, **k):
        seen.append(get())
        return real(*a, **k)

    monkeypatch.setattr(cm, "_calibrate", spy)
    log_ = simulate(mimu4444(corners=True), duration=4.0, rate=100.0, seed=3, n_poses=0)
    cm.calibrate(log_, accel_std=0.04, gyro_std=0.0035)
    assert seen == [False]
    assert get() == before
    # and after a calibration that raises inside
    bad = ArrayLog(log_.time[:5], log_.accel[:5], log_.gyro[:5], board=log_.board)
    with pytest.raises(CalibrationError):
        cm.calibrate(bad, accel_std=0.04, gyro_std=0.0035)
    assert get() == before


def test_small_pages_nest_and_restore_the_first_setting():
    get = _hugepage_advice()
    before = get()
    with small_pages():
        assert get() is False
        with small_pages():
            assert get() is False
        assert get() is False  # the inner exit leaves it off
    assert get() == before
