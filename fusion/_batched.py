"""Batched linear algebra on stacks of 3 × 3 matrices, and the per-sample
work split shared by the motion estimator and the calibrators.

For tiny matrices numpy's batched ``solve``/``inv`` spend most of their time
in per-call overhead; these closed forms (adjugate, an LDLᵀ written out over
the stack) cost a few dozen flops per matrix. Internal API of
:mod:`imuarray.fusion` and :mod:`imuarray.calibration`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CHUNK", "inv3", "solve3", "quadratic3", "matvec3", "rows_times", "mask_patterns"]

#: Samples per piece of per-sample work (cache-sized): ``estimate_motion``
#: processes longer records in pieces of this many samples, and the
#: calibrators split their per-sample passes on multiples of it.
CHUNK = 8192


def inv3(A):
    """Batched inverse of 3 × 3 matrices by the adjugate.

    Parameters
    ----------
    A : ndarray, shape (n, 3, 3) — non-singular

    Returns
    -------
    ndarray, shape (n, 3, 3)

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[[2.0, 0, 0], [0, 4, 0], [0, 0, 0.5]]])
    >>> inv3(A)[0].diagonal()
    array([0.5 , 0.25, 2.  ])
    """
    a, b, c = A[:, 0, 0], A[:, 0, 1], A[:, 0, 2]
    d, e, f = A[:, 1, 0], A[:, 1, 1], A[:, 1, 2]
    g, h, i = A[:, 2, 0], A[:, 2, 1], A[:, 2, 2]
    adj = np.stack([e * i - f * h, c * h - b * i, b * f - c * e,
                    f * g - d * i, a * i - c * g, c * d - a * f,
                    d * h - e * g, b * g - a * h, a * e - b * d], axis=-1).reshape(-1, 3, 3)
    det = a * adj[:, 0, 0] + b * adj[:, 1, 0] + c * adj[:, 2, 0]
    return adj / det[:, None, None]


def solve3(A, b):
    """Batched solve of symmetric positive definite 3 × 3 systems by the
    adjugate (Cramer's rule): about 4 times faster than LAPACK for tiny
    matrices, and exact enough for a Gauss–Newton step on a well
    conditioned system. Only the upper triangle of ``A`` is read.

    Parameters
    ----------
    A : ndarray, shape (n, 3, 3) — symmetric positive definite
    b : ndarray, shape (n, 3)

    Returns
    -------
    ndarray, shape (n, 3) — ``A⁻¹ b`` per matrix

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[[4.0, 1, 0], [1, 3, 0], [0, 0, 2]]])
    >>> solve3(A, np.array([[5.0, 4, 2]]))
    array([[1., 1., 1.]])
    """
    a00, a01, a02 = A[:, 0, 0], A[:, 0, 1], A[:, 0, 2]
    a11, a12, a22 = A[:, 1, 1], A[:, 1, 2], A[:, 2, 2]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    out = np.empty_like(b)
    out[:, 0] = (c00 * b0 + c01 * b1 + c02 * b2) / det
    out[:, 1] = (c01 * b0 + c11 * b1 + c12 * b2) / det
    out[:, 2] = (c02 * b0 + c12 * b1 + c22 * b2) / det
    return out


def quadratic3(B, v):
    """``v_iᵀ B_i⁻¹ v_i`` for a stack of 3 × 3 SPD matrices, by an LDLᵀ
    factorisation written out over the stack (no inverse). Only the lower
    triangle of ``B`` is read.

    Parameters
    ----------
    B : ndarray, shape (n, 3, 3) — symmetric positive definite
    v : ndarray, shape (n, 3)

    Returns
    -------
    ndarray, shape (n,)

    Examples
    --------
    >>> import numpy as np
    >>> quadratic3(np.diag([1.0, 4.0, 0.25])[None], np.array([[1.0, 2.0, 0.5]]))
    array([3.])
    """
    d0 = B[:, 0, 0]
    l10 = B[:, 1, 0] / d0
    l20 = B[:, 2, 0] / d0
    d1 = B[:, 1, 1] - l10 * B[:, 1, 0]
    l21 = (B[:, 2, 1] - l20 * B[:, 1, 0]) / d1
    d2 = B[:, 2, 2] - l20 * B[:, 2, 0] - l21 * l21 * d1
    y0 = v[:, 0]
    y1 = v[:, 1] - l10 * y0
    y2 = v[:, 2] - l20 * y0 - l21 * y1
    return y0 * y0 / d0 + y1 * y1 / d1 + y2 * y2 / d2


def matvec3(A, v):
    """Batched ``A_i v_i`` for 3 × 3 matrices, written out over the stack
    (three multiply-adds of (n, 3) arrays instead of n tiny products).

    Parameters
    ----------
    A : ndarray, shape (n, 3, 3)
    v : ndarray, shape (n, 3)

    Returns
    -------
    ndarray, shape (n, 3)

    Examples
    --------
    >>> import numpy as np
    >>> matvec3(np.array([[[1.0, 2, 0], [0, 1, 0], [0, 0, 3]]]), np.array([[1.0, 1, 1]]))
    array([[3., 1., 3.]])
    """
    return A[:, :, 0] * v[:, 0:1] + A[:, :, 1] * v[:, 1:2] + A[:, :, 2] * v[:, 2:3]


def rows_times(x, mats, which):
    """Row ``i`` of ``x`` times the matrix ``mats[which[i]]``: one matrix
    product for all rows when there is one matrix (one pattern of valid
    sensors, the usual case), a batched product otherwise.

    Parameters
    ----------
    x : ndarray, shape (n, a)
    mats : ndarray, shape (p, a, b)
    which : ndarray of intp, shape (n,) — indices into ``mats``

    Returns
    -------
    ndarray, shape (n, b)

    Examples
    --------
    >>> import numpy as np
    >>> mats = np.array([np.eye(2), 2 * np.eye(2)])
    >>> rows_times(np.ones((3, 2)), mats, np.array([0, 1, 1]))
    array([[1., 1.],
           [2., 2.],
           [2., 2.]])
    """
    if mats.shape[0] == 1:
        return x @ mats[0]
    return (x[:, None, :] @ mats[which])[:, 0]


def mask_patterns(mask):
    """Unique rows of a boolean mask and each row's pattern index.

    Rows are packed into 64-bit words first: sorting a few integers per row
    is about 100 times faster than ``np.unique(mask, axis=0)``.

    Parameters
    ----------
    mask : ndarray of bool, shape (n, K)

    Returns
    -------
    patterns : ndarray of bool, shape (p, K) — the distinct rows
    inverse : ndarray of intp, shape (n,) — ``mask[i] == patterns[inverse[i]]``

    Examples
    --------
    >>> import numpy as np
    >>> p, i = mask_patterns(np.array([[True, False], [True, True], [True, False]]))
    >>> p.tolist(), i.tolist()
    ([[True, False], [True, True]], [0, 1, 0])
    """
    n, K = mask.shape
    if mask.all():
        return np.ones((1, K), bool), np.zeros(n, np.intp)
    packed = np.packbits(mask, axis=1)
    pad = (-packed.shape[1]) % 8
    words = np.pad(packed, ((0, 0), (0, pad))).view(np.uint64)
    if words.shape[1] == 1:
        keys, first, inverse = np.unique(words[:, 0], return_index=True, return_inverse=True)
    else:
        keys, first, inverse = np.unique(words, axis=0, return_index=True, return_inverse=True)
    return mask[first], inverse.reshape(-1)
