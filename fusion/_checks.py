"""Validation of the arguments every estimator shares: noise levels,
sensor positions and each accelerometer axis's sensing point. One behaviour
everywhere: a σ must be positive and finite (``inf`` and ``nan`` are
refused, as is 0), positions finite metres of shape (K, 3). Internal API
of :mod:`imuarray.fusion` and :mod:`imuarray.calibration`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["noise_std", "nonnegative", "axis_offsets_array"]


def noise_std(std, count, name, *, per_axis=False):
    """Noise standard deviations as one σ per triad (or per triad and axis).

    Parameters
    ----------
    std : float or array_like, shape (count,) — or (count, 3) with
        ``per_axis`` — in the unit of the readings (m/s², rad/s)
    count : int — number of triads
    name : str — the argument's name, for the error message
    per_axis : bool, keyword-only
        Accept (count, 3) and return shape (count, 3); otherwise return
        shape (count,).

    Returns
    -------
    ndarray of float, shape (count,) or (count, 3)

    Raises
    ------
    ValueError
        If the shape does not fit or any σ is not positive and finite.

    Examples
    --------
    >>> noise_std(0.01, 2, "accel_std")
    array([0.01, 0.01])
    >>> noise_std([0.01, 0.02], 2, "accel_std", per_axis=True).shape
    (2, 3)
    >>> noise_std([0.01, float("inf")], 2, "accel_std")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: accel_std must be a positive scalar or have shape (2,), every σ finite and > 0; ...
    """
    a = np.asarray(std, dtype=float)
    if a.ndim == 0:
        a = np.full(count, float(a))
    shapes = f"({count},) or ({count}, 3)" if per_axis else f"({count},)"
    if per_axis:
        if a.shape == (count,):
            a = np.repeat(a[:, None], 3, axis=1)
        ok_shape = a.shape == (count, 3)
    else:
        ok_shape = a.shape == (count,)
    if not ok_shape:
        raise ValueError(f"{name} must be a positive scalar or have shape {shapes} (one σ "
                         f"per triad); got shape {a.shape}")
    if not np.all(np.isfinite(a) & (a > 0)):
        raise ValueError(f"{name} must be a positive scalar or have shape {shapes}, every σ "
                         f"finite and > 0; got {a}")
    return a


def nonnegative(value, name):
    """``value`` as a float array, refused unless every entry is finite and >= 0.

    Parameters
    ----------
    value : float or array_like
    name : str
        How the error message names ``value``.

    Returns
    -------
    ndarray
        ``value`` as floats (a 0-d array for a scalar).

    Raises
    ------
    ValueError
        Naming the first bad entry (NaN, inf or negative) by its index.

    Examples
    --------
    >>> float(nonnegative(0.5, "position_std"))
    0.5
    >>> nonnegative([[0.1, 0.0], [-2.0, 1.0]], "std")
    Traceback (most recent call last):
    ...
    ValueError: std must be finite and >= 0; std[1, 0] = -2.0
    """
    a = np.asarray(value, dtype=float)
    bad = np.flatnonzero(~(np.isfinite(a) & (a >= 0)))
    if bad.size:
        if a.ndim == 0:
            raise ValueError(f"{name} must be finite and >= 0; got {a.item()!r}")
        idx = np.unravel_index(bad[0], a.shape)
        raise ValueError(f"{name} must be finite and >= 0; {name}[{', '.join(map(str, idx))}] = "
                         f"{a[idx].item()!r}")
    return a


def axis_offsets_array(offsets, count):
    """Per-axis sensing-point offsets checked, or None when there are none.

    Parameters
    ----------
    offsets : array_like, shape (count, 3, 3), or None
        ``δ_ka`` in m, board frame, ``[triad, board axis, xyz]``: axis ``a``
        of triad ``k`` senses at ``r_k + δ_ka``
        (:func:`imuarray.fusion.model.axis_offset_accel`).
    count : int — number of accelerometer triads

    Returns
    -------
    ndarray, shape (count, 3, 3), or None
        None for None or all zeros: the estimators then run their model
        without the term, exactly as without offsets.

    Raises
    ------
    ValueError
        If the shape does not fit or an entry is not finite.

    Examples
    --------
    >>> axis_offsets_array(np.zeros((2, 3, 3)), 2) is None
    True
    >>> axis_offsets_array(np.zeros((2, 3)), 2)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: axis_offsets must be finite offsets in m of shape (2, 3, 3) ... got shape (2, 3)
    """
    if offsets is None:
        return None
    d = np.array(offsets, dtype=float)
    if d.shape != (count, 3, 3) or not np.all(np.isfinite(d)):
        raise ValueError(f"axis_offsets must be finite offsets in m of shape ({count}, 3, 3) "
                         f"([triad, board axis, xyz]); got shape {d.shape}")
    return d if d.any() else None
