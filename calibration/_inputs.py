"""The inputs of :func:`imuarray.calibration.calibrate`: a log split into
static poses and motion, the noise levels from the poses, and the problem
data of the usable samples (steps 1 and 2 of a run, and the data the
solvers work on)."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from imuarray.calibration.problem import Data
from imuarray.calibration.result import CalibrationError
from imuarray.fusion._checks import noise_std

log = logging.getLogger("imuarray.calibration.calibrate")

__all__ = ["Split", "split_poses", "noise_levels", "problem_data", "noise_from_poses",
           "pose_means", "pose_rows", "partial_axis_mask"]


def pose_rows(pose, n_poses):
    """The samples of every static pose: for pose p (0..n_poses−1) its row
    indices in increasing order, as a slice where they are one run of the
    log (a pose is an interval of time), else as an index array. The same
    rows in the same order as the mask ``pose == p`` selects, from one
    stable sort instead of a pass over the log per pose."""
    pose = np.asarray(pose)
    order = np.argsort(pose, kind="stable")
    bounds = np.searchsorted(pose[order], np.arange(n_poses + 1))
    rows = []
    for p in range(n_poses):
        r = order[bounds[p]:bounds[p + 1]]
        if r.size and r[-1] - r[0] + 1 == r.size:
            r = slice(int(r[0]), int(r[-1]) + 1)
        rows.append(r)
    return rows


def noise_from_poses(y, valid, pose, n_poses, rows=None):
    """Pooled within-pose standard deviation per triad: (count,) or NaN.
    ``rows``: :func:`pose_rows` of ``pose``, when at hand."""
    n, K, _ = y.shape
    ss = np.zeros(K)
    dof = np.zeros(K)
    for sel in (pose_rows(pose, n_poses) if rows is None else rows):
        v = valid[sel]  # (m, K)
        ys = y[sel]
        yp = np.where(v[..., None], ys, 0.0)
        cnt = v.sum(axis=0)
        mean = yp.sum(axis=0) / np.maximum(cnt, 1)[:, None]
        dev = np.where(v[..., None], ys - mean[None], 0.0)
        ss += (dev ** 2).sum(axis=(0, 2))
        dof += 3 * np.maximum(cnt - 1, 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(ss / dof)


def pose_means(y, valid, pose, n_poses, std, rows=None):
    """Mean reading per pose and triad, counts, and the whitened scatter.
    ``rows``: :func:`pose_rows` of ``pose``, when at hand."""
    K = y.shape[1]
    means = np.zeros((n_poses, K, 3))
    counts = np.zeros((n_poses, K))
    const = 0.0
    for p, sel in enumerate(pose_rows(pose, n_poses) if rows is None else rows):
        v = valid[sel]
        ys = y[sel]
        cnt = v.sum(axis=0)
        yp = np.where(v[..., None], ys, 0.0)
        means[p] = yp.sum(axis=0) / np.maximum(cnt, 1)[:, None]
        counts[p] = cnt
        dev = np.where(v[..., None], ys - means[p][None], 0.0) / std[None, :, None]
        const += float((dev ** 2).sum())
    return means, counts, const


@dataclass(frozen=True)
class Split:
    """A log cut into static poses and motion: ``pose`` (n,) the pose of every
    sample (−1: moving), ``n_poses``, the validity masks ``av`` (n, K) and
    ``gv`` (n, G) as bool, ``usable`` (n,) the moving samples the problem
    fits, and the per-axis masks ``avx`` (n, K, 3), ``gvx`` (n, G, 3) the
    problem fits, or None (triad masks)."""

    pose: np.ndarray
    n_poses: int
    av: np.ndarray
    gv: np.ndarray
    usable: np.ndarray
    avx: np.ndarray | None = None
    gvx: np.ndarray | None = None


def partial_axis_mask(axis_valid, triad_valid):
    """The per-axis mask as bool if some triad is partly valid, else None."""
    if axis_valid is None:
        return None
    axis_valid = np.asarray(axis_valid, bool)
    return axis_valid if np.any(axis_valid.any(axis=-1) & ~triad_valid) else None


def split_poses(log_, reference, *, full, axis_masks=False):
    """Step 1: static poses (``log.pose``, else :func:`imuarray.datasets.segment_static`)
    and the usable moving samples; refuses a log without enough of either.
    ``axis_masks``: fit the valid axes of partly valid triads (gyroscopes;
    accelerometers in the full model), and keep a sample whose only valid
    gyroscope readings are such axes."""
    K, n = log_.n_accel, log_.n_samples
    pose = log_.pose
    if pose is None:
        from imuarray.datasets import segment_static

        seg = segment_static(log_)
        pose = seg.pose
    pose = np.asarray(pose)
    n_poses = int(pose.max()) + 1 if pose.size and pose.max() >= 0 else 0
    moving = pose < 0
    av = np.asarray(log_.accel_valid, bool)
    gv = np.asarray(log_.gyro_valid, bool)
    if n and not gv.any():
        raise CalibrationError(
            "no gyroscope reading is valid (all masked): the gyroscopes fix the sign of the "
            "angular velocity; check the gyroscope data and its validity mask")
    if n and not av[:, reference].any():
        raise CalibrationError(
            f"the reference accelerometer (index {reference}) has no valid reading; choose "
            f"another reference= (one with valid readings)")
    dead = [k for k in range(K) if moving.sum() >= 10 and not av[moving, k].any()]
    if dead:
        raise CalibrationError(
            f"accelerometer(s) {', '.join(f'index {k}' for k in dead)} have no valid reading in "
            "the motion (all masked): their positions cannot be estimated; leave them out with "
            "log.select_imus([...]) or check their data")
    avx = partial_axis_mask(getattr(log_, "accel_axis_valid", None), av) if axis_masks and full else None
    gvx = partial_axis_mask(getattr(log_, "gyro_axis_valid", None), gv) if axis_masks else None
    any_gyro = gv.any(axis=1) if gvx is None else gvx.any(axis=(1, 2))
    usable = moving & any_gyro & (av.sum(axis=1) >= 3) & av[:, reference]
    log.info("calibrate: %d samples, %d static poses, %d moving samples usable", n, n_poses,
             int(usable.sum()))
    if usable.sum() < 10:
        raise CalibrationError(
            f"only {int(usable.sum())} moving samples with valid readings; record the board "
            "in motion (rotations about all three axes) for at least a few seconds")
    if full and n_poses < 4:
        raise CalibrationError(
            f"the full model needs static poses (at least 4 orientations; 20 as in the "
            f"published protocol) before the motion; found {n_poses}")
    return Split(pose, n_poses, av, gv, usable, avx, gvx)


def noise_levels(log_, split, accel_std, gyro_std):
    """Step 2: σ per accelerometer (K,) and gyroscope triad (G,) as given, else
    from the scatter within the static poses, else provisional values to be
    re-estimated from the residuals (the third value then True)."""
    a_est = g_est = None
    if split.n_poses and (accel_std is None or gyro_std is None):
        rows = pose_rows(split.pose, split.n_poses)
        if accel_std is None:
            a_est = noise_from_poses(log_.accel, split.av, split.pose, split.n_poses, rows)
        if gyro_std is None:
            g_est = noise_from_poses(log_.gyro, split.gv, split.pose, split.n_poses, rows)
    from_residuals = False
    if accel_std is None:
        if a_est is not None and np.all(np.isfinite(a_est) & (a_est > 0)):
            accel_std = a_est
        else:
            accel_std, from_residuals = 0.05, True
    if gyro_std is None:
        if g_est is not None and np.all(np.isfinite(g_est) & (g_est > 0)):
            gyro_std = g_est
        else:
            gyro_std, from_residuals = np.deg2rad(0.2), True
    a_std = noise_std(accel_std, log_.n_accel, "accel_std")
    g_std = noise_std(gyro_std, log_.n_gyro, "gyro_std")
    return a_std, g_std, from_residuals


def problem_data(log_, split, a_std, g_std, *, gravity, full):
    """The :class:`.problem.Data` of the usable moving samples (and, for the
    full model, the mean reading of every static pose) and their times (s);
    refuses static poses whose |a| is not gravity (readings not in m/s²)."""
    av, gv, pose, n_poses = split.av, split.gv, split.pose, split.n_poses
    idx = np.flatnonzero(split.usable)
    data = Data(np.asarray(log_.accel)[idx], np.asarray(log_.gyro)[idx], av[idx], gv[idx],
                a_std, g_std, gravity=float(gravity),
                accel_axis_valid=None if split.avx is None else split.avx[idx],
                gyro_axis_valid=None if split.gvx is None else split.gvx[idx])
    t_dyn = np.asarray(log_.time)[idx]
    if full:
        rows = pose_rows(pose, n_poses)
        data.pose_accel, data.pose_accel_n, ca = pose_means(log_.accel, av, pose, n_poses, a_std,
                                                            rows)
        data.pose_gyro, data.pose_gyro_n, cg = pose_means(log_.gyro, gv, pose, n_poses, g_std,
                                                          rows)
        data.pose_const = ca + cg
        norms = np.linalg.norm(data.pose_accel, axis=2)[data.pose_accel_n > 0]
        ratio = float(np.median(norms)) / gravity
        if not 0.8 < ratio < 1.25:
            hint = (" — readings in g? multiply them by 9.80665" if abs(ratio * gravity - 1) < 0.2
                    else "")
            raise CalibrationError(
                f"the static poses read |a| = {ratio * gravity:.4g} m/s² (median) but gravity "
                f"is {gravity:g} m/s²: the accelerometer data are not in m/s²{hint}")
    return data, t_dyn
