"""Static/dynamic segmentation of array logs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imuarray.datasets.log import ArrayLog

__all__ = ["segment_static", "Segmentation", "moving_std"]


@dataclass(frozen=True, eq=False)
class Segmentation:
    """Static poses and the dynamic phase of a log.

    Attributes
    ----------
    pose : ndarray of int, shape (n,)
        -1 for samples outside every static segment, ``p`` inside segment ``p``.
    n_poses : int
        Number of static segments.
    static : list of (int, int)
        ``(start, stop)`` sample indices (stop exclusive) of each pose, in time order.
    dynamic : (int, int)
        ``(start, stop)`` of the dynamic phase: the longest stretch outside
        the static segments (``(n, n)`` if there is none).
    """

    pose: np.ndarray
    n_poses: int
    static: list
    dynamic: tuple


def moving_std(x, window):
    """Centred moving standard deviation over ``window`` samples.

    Parameters
    ----------
    x : array_like, shape (n, d)
        NaN rows make every window containing them NaN.
    window : int
        Odd number of samples (an even one is rounded up).

    Returns
    -------
    ndarray, shape (n,)
        Norm over the ``d`` columns of the per-column standard deviation;
        NaN where the window does not fit inside the log.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.r_[np.zeros(5), np.ones(5)][:, None]
    >>> moving_std(x, 3).round(3).tolist()
    [nan, 0.0, 0.0, 0.0, 0.471, 0.471, 0.0, 0.0, 0.0, nan]
    """
    x = np.asarray(x, dtype=float)
    n = x.shape[0]
    half = int(window) // 2
    w = 2 * half + 1
    out = np.full(n, np.nan)
    if n < w:
        return out
    xc = x - np.nanmean(x, axis=0)  # centred, E[x²] − E[x]² keeps its digits
    c1 = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(xc, axis=0)])
    c2 = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(xc * xc, axis=0)])
    m1 = (c1[w:] - c1[:-w]) / w
    m2 = (c2[w:] - c2[:-w]) / w
    var = np.clip(m2 - m1 * m1, 0.0, None).sum(axis=1)
    out[half:n - half] = np.sqrt(var)
    return out


def _runs(mask):
    """(start, stop) of each run of True in a 1-D bool array."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def _array_mean(y, valid):
    """Mean over the valid triads of each sample, shape (n, 3); NaN if none."""
    count = valid.sum(axis=1)
    total = np.where(valid[..., None], y, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count[:, None] > 0, total / count[:, None], np.nan)


def segment_static(log, *, window=0.5, accel_threshold=0.1,
                   gyro_threshold=np.deg2rad(1.0), min_duration=2.0,
                   merge_gap=1.0, merge_angle=np.deg2rad(3.0)):
    """Find the static poses and the dynamic phase of a log.

    Detector: the array-mean accelerometer and gyroscope readings (mean over
    the valid triads of each sample, which averages the noise of K sensors
    down) are tested over a centred moving window of ``window`` seconds. A
    sample is still when the moving standard deviation (norm over the three
    axes) of the mean specific force is below ``accel_threshold`` and that
    of the mean angular velocity is below ``gyro_threshold`` — standard
    deviations, so constant gyroscope biases do not matter. Runs of still
    samples separated by less than ``merge_gap`` seconds whose mean
    specific-force directions differ by less than ``merge_angle`` are joined
    (a knock against the table does not split a pose); runs shorter than
    ``min_duration`` seconds are discarded. A window straddling motion is not
    still, so each segment ends about ``window / 2`` inside the true pose.

    The thresholds default to values for MPU-9150-class sensors and
    hand-held poses: per-sample noise ≈ 0.04 m/s² and 0.2 °/s per sensor
    (MIMU4444 runs), far below the 0.1 m/s² and 1 °/s limits, while a hand
    that turns the board exceeds them within a few samples.

    Parameters
    ----------
    log : ArrayLog
    window : float, keyword-only — s
    accel_threshold : float — m/s²
    gyro_threshold : float — rad/s
    min_duration : float — s, shortest pose kept
    merge_gap : float — s
    merge_angle : float — rad

    Returns
    -------
    Segmentation

    Examples
    --------
    >>> from imuarray.datasets import mimu4444, simulate
    >>> log = simulate(mimu4444(corners=True), duration=120.0, rate=62.5, seed=3,
    ...                n_poses=6, pose_duration=6.0, transition_duration=2.0)
    >>> seg = segment_static(log)
    >>> seg.n_poses, seg.dynamic[1] == log.n_samples
    (6, True)
    """
    if not isinstance(log, ArrayLog):
        raise ValueError(f"segment_static needs an ArrayLog; got {type(log).__name__}")
    n = log.n_samples
    if n < 2:
        raise ValueError(f"segment_static needs at least 2 samples; the log has {n}")
    rate = log.rate
    w = max(3, int(round(window * rate)))
    a = _array_mean(log.accel, log.accel_valid)
    g = _array_mean(log.gyro, log.gyro_valid)
    still = (moving_std(a, w) < accel_threshold) & (moving_std(g, w) < gyro_threshold)
    runs = _runs(still)

    merged = []
    for start, stop in runs:
        if merged:
            p_start, p_stop = merged[-1]
            gap = log.time[start] - log.time[p_stop - 1]
            d0 = np.nanmean(a[p_start:p_stop], axis=0)
            d1 = np.nanmean(a[start:stop], axis=0)
            cosang = d0 @ d1 / (np.linalg.norm(d0) * np.linalg.norm(d1))
            if gap < merge_gap and np.arccos(np.clip(cosang, -1.0, 1.0)) < merge_angle:
                merged[-1] = (p_start, stop)
                continue
        merged.append((start, stop))
    static = [(s, e) for s, e in merged if log.time[e - 1] - log.time[s] >= min_duration]

    pose = np.full(n, -1, dtype=np.int64)
    for p, (s, e) in enumerate(static):
        pose[s:e] = p
    bounds = [0] + [b for seg in static for b in seg] + [n]
    gaps = list(zip(bounds[::2], bounds[1::2]))  # stretches outside the segments
    dynamic = max(gaps, key=lambda ab: (ab[1] - ab[0], ab[0]))
    if dynamic[1] <= dynamic[0]:
        dynamic = (n, n)
    return Segmentation(pose=pose, n_poses=len(static), static=static,
                        dynamic=(int(dynamic[0]), int(dynamic[1])))
