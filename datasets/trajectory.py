"""Continuous-time rigid-body motion for the simulator: the board's motion
at any instant, so that every reading can be taken at its own time.

A :class:`Trajectory` holds the motion of the dynamic phase on a fine
uniform grid (at least 2 kHz; node ``j`` at time ``j·h``) as the values and
first two time derivatives of ``w`` (angular velocity, rad/s, board frame)
and of ``s`` (specific force at a fixed board point, m/s², board frame).
Between nodes both are quintic Hermite splines of those values, so ``w`` is
C², ``dw`` is its exact derivative, and at a node the spline returns the
node's values bit for bit. The nodes of ``s`` are the rigid-body values
``s = Cᵀ (a − g)`` with their exact derivatives (``ṡ = Cᵀ ȧ − w × s``,
``s̈ = Cᵀ ä − dw × s − w × ṡ − w × Cᵀ ȧ``), the orientation ``C`` being
integrated with fourth-order Magnus steps of the same ``w`` spline. Before
the first node the motion comes from a closed-form function (the static
phase of the simulator).

:class:`HandheldMotion` describes the abrupt motion of a board moved by
hand and knocked about, as in the MIMU4444 recordings of H. Carlsson,
I. Skog, J. Jaldén, "Self-Calibration of Inertial Sensor Arrays", IEEE
Sensors Journal 21(6), 2021: a fast back-and-forth twist at a few hertz
whose amplitude reaches past a 2000 °/s gyroscope range, a slower random
wander, and shocks (Gabor pulses of 30–100 Hz in ``dw`` and of 20–45 Hz in
the linear acceleration) that ring near and above the 31.25 Hz Nyquist
frequency of 62.5 Hz sampling, so that the sampled specific force carries
shock power up to and beyond it and ``dw`` cannot be predicted from one
sample to the next.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numba import njit
from scipy.fft import next_fast_len

from imuarray.fusion._checks import nonnegative
from imuarray.fusion.model import GRAVITY

__all__ = ["Trajectory", "HandheldMotion", "MIN_GRID_RATE"]

#: Lowest rate of the fine grid of a :class:`Trajectory`, Hz.
MIN_GRID_RATE = 2000.0
_G_WORLD = np.array([0.0, 0.0, -GRAVITY])


# -------------------------------------------------------- quintic Hermite
@njit(cache=True, nogil=True)
def _basis(u, b):
    """Quintic Hermite basis at u ∈ [0, 1) into b (3, 6): values, first and
    second derivatives (in u) of the weights of p0, h·v0, h²·a0, h²·a1, h·v1, p1."""
    u2 = u * u
    u3 = u2 * u
    u4 = u3 * u
    u5 = u4 * u
    b[0, 0] = 1.0 - 10.0 * u3 + 15.0 * u4 - 6.0 * u5
    b[0, 1] = u - 6.0 * u3 + 8.0 * u4 - 3.0 * u5
    b[0, 2] = 0.5 * u2 - 1.5 * u3 + 1.5 * u4 - 0.5 * u5
    b[0, 3] = 0.5 * u3 - u4 + 0.5 * u5
    b[0, 4] = -4.0 * u3 + 7.0 * u4 - 3.0 * u5
    b[0, 5] = 10.0 * u3 - 15.0 * u4 + 6.0 * u5
    b[1, 0] = -30.0 * u2 + 60.0 * u3 - 30.0 * u4
    b[1, 1] = 1.0 - 18.0 * u2 + 32.0 * u3 - 15.0 * u4
    b[1, 2] = u - 4.5 * u2 + 6.0 * u3 - 2.5 * u4
    b[1, 3] = 1.5 * u2 - 4.0 * u3 + 2.5 * u4
    b[1, 4] = -12.0 * u2 + 28.0 * u3 - 15.0 * u4
    b[1, 5] = -b[1, 0]
    b[2, 0] = -60.0 * u + 180.0 * u2 - 120.0 * u3
    b[2, 1] = -36.0 * u + 96.0 * u2 - 60.0 * u3
    b[2, 2] = 1.0 - 9.0 * u + 18.0 * u2 - 10.0 * u3
    b[2, 3] = 3.0 * u - 12.0 * u2 + 10.0 * u3
    b[2, 4] = -24.0 * u + 84.0 * u2 - 60.0 * u3
    b[2, 5] = -b[2, 0]


@njit(cache=True, nogil=True)
def _spline_at(p, v, a, j, u, h, out_p, out_v, i, b):
    """Value and derivative of the spline of (p, v, a) at node j + u into
    row i of out_p, out_v (b: scratch (3, 6)). Written so that u = 0 returns
    p[j], v[j] exactly."""
    _basis(u, b)
    for c in range(3):
        out_p[i, c] = (b[0, 0] * p[j, c] + b[0, 5] * p[j + 1, c]
                       + h * (b[0, 1] * v[j, c] + b[0, 4] * v[j + 1, c])
                       + h * h * (b[0, 2] * a[j, c] + b[0, 3] * a[j + 1, c]))
        out_v[i, c] = ((b[1, 0] * p[j, c] + b[1, 5] * p[j + 1, c]) / h
                       + (b[1, 1] * v[j, c] + b[1, 4] * v[j + 1, c])
                       + h * (b[1, 2] * a[j, c] + b[1, 3] * a[j + 1, c]))


@njit(cache=True, nogil=True)
def _evaluate(j, u, h, w, dw, ddw, s, ds, dds, want_s):
    """s (if want_s), w and dw at nodes j + u: the two quintic splines, the
    basis in scalars (u = 0 returns the node values exactly)."""
    n = j.shape[0]
    out_s = np.empty((n if want_s else 0, 3))
    out_w = np.empty((n, 3))
    out_dw = np.empty((n, 3))
    hh = h * h
    for i in range(n):
        x = u[i]
        x2 = x * x
        x3 = x2 * x
        x4 = x3 * x
        x5 = x4 * x
        b0 = 1.0 - 10.0 * x3 + 15.0 * x4 - 6.0 * x5
        b1 = x - 6.0 * x3 + 8.0 * x4 - 3.0 * x5
        b2 = 0.5 * x2 - 1.5 * x3 + 1.5 * x4 - 0.5 * x5
        b3 = 0.5 * x3 - x4 + 0.5 * x5
        b4 = -4.0 * x3 + 7.0 * x4 - 3.0 * x5
        b5 = 10.0 * x3 - 15.0 * x4 + 6.0 * x5
        d0 = -30.0 * x2 + 60.0 * x3 - 30.0 * x4
        d1 = 1.0 - 18.0 * x2 + 32.0 * x3 - 15.0 * x4
        d2 = x - 4.5 * x2 + 6.0 * x3 - 2.5 * x4
        d3 = 1.5 * x2 - 4.0 * x3 + 2.5 * x4
        d4 = -12.0 * x2 + 28.0 * x3 - 15.0 * x4
        k = j[i]
        for c in range(3):
            out_w[i, c] = (b0 * w[k, c] + b5 * w[k + 1, c]
                           + h * (b1 * dw[k, c] + b4 * dw[k + 1, c])
                           + hh * (b2 * ddw[k, c] + b3 * ddw[k + 1, c]))
            out_dw[i, c] = ((d0 * w[k, c] - d0 * w[k + 1, c]) / h
                            + (d1 * dw[k, c] + d4 * dw[k + 1, c])
                            + h * (d2 * ddw[k, c] + d3 * ddw[k + 1, c]))
            if want_s:
                out_s[i, c] = (b0 * s[k, c] + b5 * s[k + 1, c]
                               + h * (b1 * ds[k, c] + b4 * ds[k + 1, c])
                               + hh * (b2 * dds[k, c] + b3 * dds[k + 1, c]))
    return out_s, out_w, out_dw


@njit(cache=True, nogil=True)
def _resample(src, dsrc, ddsrc, H, x0, dx, m):
    """The quintic spline of coarse nodes (spacing H) at m fine points
    x0 + j·dx (in units of H): values and first two derivatives."""
    p = np.zeros((m, 3))
    v = np.zeros((m, 3))
    acc = np.zeros((m, 3))
    last = src.shape[0] - 2
    b = np.empty((3, 6))
    for i in range(m):
        x = x0 + i * dx
        if x < 0.0:
            continue  # before the coarse grid: the motion has not started
        j = int(np.floor(x))
        if j > last:
            j = last
        u = x - j
        _basis(u, b)
        for c in range(3):
            p[i, c] = (b[0, 0] * src[j, c] + b[0, 5] * src[j + 1, c]
                       + H * (b[0, 1] * dsrc[j, c] + b[0, 4] * dsrc[j + 1, c])
                       + H * H * (b[0, 2] * ddsrc[j, c] + b[0, 3] * ddsrc[j + 1, c]))
            v[i, c] = ((b[1, 0] * src[j, c] + b[1, 5] * src[j + 1, c]) / H
                       + (b[1, 1] * dsrc[j, c] + b[1, 4] * dsrc[j + 1, c])
                       + H * (b[1, 2] * ddsrc[j, c] + b[1, 3] * ddsrc[j + 1, c]))
            acc[i, c] = ((b[2, 0] * src[j, c] + b[2, 5] * src[j + 1, c]) / (H * H)
                         + (b[2, 1] * dsrc[j, c] + b[2, 4] * dsrc[j + 1, c]) / H
                         + (b[2, 2] * ddsrc[j, c] + b[2, 3] * ddsrc[j + 1, c]))
    return p, v, acc


@njit(cache=True, nogil=True)
def _add_pulses(t0, h, m, times, widths, freqs, phases, amps, dirs, p, v, acc):
    """Add Gabor pulses ``amp · d · exp(−t'²/2T²) sin(2πf t' + ψ)`` (t' = t −
    time) and their first two derivatives at the nodes t0 + j·h, |t'| ≤ 4T."""
    for k in range(times.shape[0]):
        T = widths[k]
        lo = max(0, int(np.ceil((times[k] - 4.0 * T - t0) / h)))
        hi = min(m - 1, int(np.floor((times[k] + 4.0 * T - t0) / h)))
        om = 2.0 * np.pi * freqs[k]
        for j in range(lo, hi + 1):
            tp = t0 + j * h - times[k]
            env = amps[k] * np.exp(-0.5 * tp * tp / (T * T))
            c, sn = np.cos(om * tp + phases[k]), np.sin(om * tp + phases[k])
            # G = env·e^{iθ}, G' = zG, G'' = (z² − 1/T²)G with z = −t'/T² + iω
            zr, zi = -tp / (T * T), om
            g0 = env * sn
            g1 = env * (zr * sn + zi * c)
            qr, qi = zr * zr - zi * zi - 1.0 / (T * T), 2.0 * zr * zi
            g2 = env * (qr * sn + qi * c)
            for d in range(3):
                p[j, d] += g0 * dirs[k, d]
                v[j, d] += g1 * dirs[k, d]
                acc[j, d] += g2 * dirs[k, d]


@njit(cache=True, nogil=True, inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True, nogil=True, inline="always")
def _rotate_T(R, x0, x1, x2):
    """Cᵀ x for the row-major rotation R (9 entries) of C."""
    return (R[0] * x0 + R[3] * x1 + R[6] * x2, R[1] * x0 + R[4] * x1 + R[7] * x2,
            R[2] * x0 + R[5] * x1 + R[8] * x2)


@njit(cache=True, nogil=True)
def _rigid_body(q0, h, w, dw, ddw, a, da, dda, g):
    """Integrate the orientation through the nodes (fourth-order Magnus steps
    of the w spline at the two Gauss points of each step) and return s, ṡ, s̈
    at every node."""
    m = w.shape[0]
    s = np.empty((m, 3))
    ds = np.empty((m, 3))
    dds = np.empty((m, 3))
    qw, qx, qy, qz = q0[0], q0[1], q0[2], q0[3]
    c = np.sqrt(3.0) / 6.0
    k12 = np.sqrt(3.0) / 12.0 * h * h
    gp = np.empty((2, 3))
    scratch = np.empty((2, 3))
    R = np.empty(9)
    b = np.empty((3, 6))
    for j in range(m):
        if j > 0:
            _spline_at(w, dw, ddw, j - 1, 0.5 - c, h, gp, scratch, 0, b)
            _spline_at(w, dw, ddw, j - 1, 0.5 + c, h, gp, scratch, 1, b)
            cx, cy, cz = _cross(gp[0, 0], gp[0, 1], gp[0, 2], gp[1, 0], gp[1, 1], gp[1, 2])
            px = 0.5 * h * (gp[0, 0] + gp[1, 0]) + k12 * cx
            py = 0.5 * h * (gp[0, 1] + gp[1, 1]) + k12 * cy
            pz = 0.5 * h * (gp[0, 2] + gp[1, 2]) + k12 * cz
            angle = np.sqrt(px * px + py * py + pz * pz)
            k = 0.5 - angle * angle / 48.0 if angle < 1e-4 else np.sin(0.5 * angle) / angle
            ew, ex, ey, ez = np.cos(0.5 * angle), k * px, k * py, k * pz
            qw, qx, qy, qz = (qw * ew - qx * ex - qy * ey - qz * ez,
                              qw * ex + qx * ew + qy * ez - qz * ey,
                              qw * ey - qx * ez + qy * ew + qz * ex,
                              qw * ez + qx * ey - qy * ex + qz * ew)
            norm = np.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            qw, qx, qy, qz = qw / norm, qx / norm, qy / norm, qz / norm
        R[0], R[1], R[2] = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)
        R[3], R[4], R[5] = 2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)
        R[6], R[7], R[8] = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)
        s0, s1, s2 = _rotate_T(R, a[j, 0] - g[0], a[j, 1] - g[1], a[j, 2] - g[2])
        r0, r1, r2 = _rotate_T(R, da[j, 0], da[j, 1], da[j, 2])
        u0, u1, u2 = _rotate_T(R, dda[j, 0], dda[j, 1], dda[j, 2])
        w0, w1, w2 = w[j, 0], w[j, 1], w[j, 2]
        c0, c1, c2 = _cross(w0, w1, w2, s0, s1, s2)
        d0, d1, d2 = r0 - c0, r1 - c1, r2 - c2  # ṡ = Cᵀȧ − w × s
        e0, e1, e2 = _cross(dw[j, 0], dw[j, 1], dw[j, 2], s0, s1, s2)
        f0, f1, f2 = _cross(w0, w1, w2, d0, d1, d2)
        h0, h1, h2 = _cross(w0, w1, w2, r0, r1, r2)
        s[j, 0], s[j, 1], s[j, 2] = s0, s1, s2
        ds[j, 0], ds[j, 1], ds[j, 2] = d0, d1, d2
        dds[j, 0], dds[j, 1], dds[j, 2] = u0 - e0 - f0 - h0, u1 - e1 - f1 - h1, u2 - e2 - f2 - h2
    return s, ds, dds


# --------------------------------------------------------------- the motion
class Trajectory:
    """Board motion at any instant: the dynamic phase on a fine grid, the
    time before it in closed form (see the module docstring).

    Parameters
    ----------
    step : float
        Node spacing ``h``, s (node ``j`` at ``j·h``).
    first : int
        Index of the first node; times before ``first·h`` go to ``before``.
    w, dw, ddw : ndarray, shape (m, 3)
        Angular velocity (rad/s), its first (rad/s²) and second (rad/s³)
        derivative at the nodes, board frame.
    s, ds, dds : ndarray, shape (m, 3)
        Specific force at ``origin`` (m/s²) and its first two derivatives.
    origin : ndarray, shape (3,)
        Board point (m, absolute board coordinates) where ``s`` is given.
    before : callable or None
        ``before(t) -> (s, w, dw)`` for times ``t < first·h`` (1-D array, s);
        None if the grid starts at 0.
    """

    def __init__(self, *, step, first, w, dw, ddw, s, ds, dds, origin, before=None):
        self.step = float(step)
        self.first = int(first)
        self.w, self.dw, self.ddw = w, dw, ddw
        self.s, self.ds, self.dds = s, ds, dds
        self.origin = np.asarray(origin, dtype=float)
        self.before = before

    @property
    def n_nodes(self):
        """Number of fine-grid nodes m."""
        return self.w.shape[0]

    @property
    def end(self):
        """Time of the last node, s."""
        return (self.first + self.n_nodes - 1) * self.step

    def evaluate(self, t):
        """``s``, ``w`` and ``dw`` at the times ``t``.

        Parameters
        ----------
        t : array_like, shape (...) — s, within the log

        Returns
        -------
        s : ndarray, shape (..., 3) — m/s², at ``origin``, board frame
        w : ndarray, shape (..., 3) — rad/s
        dw : ndarray, shape (..., 3) — rad/s²

        Examples
        --------
        >>> import numpy as np
        >>> from imuarray.datasets import mimu4444, simulate
        >>> from imuarray.datasets.simulator import Regime
        >>> log = Regime.preset("mimu4444-handheld").simulate(
        ...     mimu4444(corners=True), duration=30.0, seed=0)
        >>> s, w, dw = log.truth.motion.evaluate(log.time[-5:])
        >>> bool(np.array_equal(w, log.truth.w[-5:]))  # the frame times are nodes
        True
        """
        t = np.asarray(t, dtype=float)
        flat = t.reshape(-1)
        s = np.empty(flat.shape + (3,))
        w = np.empty_like(s)
        dw = np.empty_like(s)
        x = flat / self.step - self.first
        early = x < 0
        if early.any():
            if self.before is None:
                raise ValueError(f"time {flat[early].min():.6g} s is before the trajectory")
            s[early], w[early], dw[early] = self.before(flat[early])
        late = ~early
        if late.any():
            j = np.floor(x[late]).astype(np.int64)
            u = x[late] - j
            s[late], w[late], dw[late] = self.at_nodes(j, u)
        return s.reshape(t.shape + (3,)), w.reshape(t.shape + (3,)), dw.reshape(t.shape + (3,))

    def _check(self, j, u):
        if j.size and j.min() < 0:
            raise ValueError("a time before the trajectory's first node")
        if j.size and (j.max() > self.n_nodes - 1
                       or (j.max() == self.n_nodes - 1 and u[j == self.n_nodes - 1].max() > 0)):
            raise ValueError(f"a time beyond the trajectory's end ({self.end:.6g} s)")

    def at_nodes(self, j, u, *, want_s=True):
        """``s``, ``w``, ``dw`` at ``(first + j + u)·h`` (``j`` integer node
        offsets, ``u`` fractions): exact node values where ``u == 0``.

        Parameters
        ----------
        j : ndarray of int, shape (n,)
        u : ndarray, shape (n,)

        want_s : bool, keyword-only
            False: skip ``s`` (returned with shape (0, 3)).

        Returns
        -------
        s, w, dw : ndarray, shape (n, 3)
        """
        j = np.asarray(j, dtype=np.int64)
        u = np.asarray(u, dtype=float)
        self._check(j, u)
        last = self.n_nodes - 1
        at_end = j == last  # the last node itself (u == 0): step back one interval
        if at_end.any():
            j = np.where(at_end, last - 1, j)
            u = np.where(at_end, 1.0, u)
        s, w, dw = _evaluate(j, u, self.step, self.w, self.dw, self.ddw, self.s,
                             self.ds, self.dds, want_s)
        if at_end.any():  # a node is exact: take the stored values
            w[at_end], dw[at_end] = self.w[last], self.dw[last]
            if want_s:
                s[at_end] = self.s[last]
        return s, w, dw


@dataclass(frozen=True)
class HandheldMotion:
    """Abrupt hand-held motion (dynamic phase of the simulator).

    The angular velocity is a twist ``√2 · twist_rate · m(t) · u(t) ·
    sin ϕ(t)`` (axis ``u`` and amplitude ``m`` wandering slowly, frequency
    ``twist_frequency`` wandering by ``twist_frequency_spread``), plus a
    band-limited random ``wander_rate`` per axis, plus shocks; the world
    acceleration a band-limited random ``hand_accel`` per axis plus the
    shocks' linear part. Shocks arrive as a Poisson process of
    ``shock_rate`` per second; each rings at a log-uniform frequency in
    ``shock_frequency`` under a Gaussian envelope of std ``shock_width``,
    with peak angular acceleration ``shock_angular_accel`` and peak linear
    acceleration ``shock_accel`` (medians; log-normal spread
    ``shock_spread``), in random directions. Both peaks scale with the
    smooth rotation rate at the shock's time, ``(|w|/w_rms)^shock_rate_power``
    (``w_rms`` that power's RMS over the phase, so that the mean shock power
    stays): on the real recordings the misfit a calibration leaves grows
    with ``|ω|`` as the square (``benchmarks/RESULTS_simulator_regime.md``).
    ``shock_rate_power=0``: shocks independent of the motion.

    The defaults are the MIMU4444 hand-held regime, tuned against the real
    recordings (``benchmarks/RESULTS_simulator_regime.md``).

    Parameters
    ----------
    twist_frequency : float — Hz
    twist_frequency_spread : float — relative std of the slow frequency wander
    twist_rate : float — rad/s, RMS of the twist's |w|
    twist_depth : float — std of log m(t) (amplitude modulation)
    wander_rate : float — rad/s, RMS per axis
    wander_band : tuple of float — Hz
    hand_accel : float — m/s², RMS per axis (world frame)
    hand_band : tuple of float — Hz
    shock_rate : float — 1/s
    shock_angular_accel : float — rad/s²
    shock_accel : float — m/s²
    shock_frequency : tuple of float — Hz (at most 200 Hz: the grid resolves it)
    shock_accel_frequency : tuple of float or None — Hz, the band of the
        shocks' linear part when it rings apart from the angular part (None:
        ``shock_frequency`` for both, one frequency per shock)
    shock_width : float — s
    shock_spread : float — std of the log of the shock amplitudes
    shock_rate_power : float — exponent of the shocks' growth with the
        smooth rotation rate (0: independent of it)
    ramp : float — s, quintic ramp-in of the dynamic phase
    """

    twist_frequency: float = 4.2
    twist_frequency_spread: float = 0.08
    twist_rate: float = 30.5
    twist_depth: float = 0.08
    wander_rate: float = 3.0
    wander_band: tuple = (0.3, 8.0)
    hand_accel: float = 11.0
    hand_band: tuple = (0.3, 8.0)
    shock_rate: float = 50.0
    shock_angular_accel: float = 1380.0
    shock_accel: float = 42.0
    shock_frequency: tuple = (30.0, 100.0)
    shock_accel_frequency: tuple | None = (20.0, 45.0)
    shock_width: float = 0.006
    shock_spread: float = 0.3
    shock_rate_power: float = 1.0
    ramp: float = 1.0

    def __post_init__(self):
        for name, value in asdict(self).items():
            if value is not None:
                nonnegative(value, f"HandheldMotion.{name}")
        for name in ("wander_band", "hand_band", "shock_frequency", "shock_accel_frequency"):
            if getattr(self, name) is None:
                continue
            lo, hi = getattr(self, name)
            if not 0 < lo < hi:
                raise ValueError(f"HandheldMotion.{name} must be (low, high) Hz with "
                                 f"0 < low < high; got {(lo, hi)}")
        for name in ("shock_frequency", "shock_accel_frequency"):
            band = getattr(self, name)
            if band is not None and band[1] > 200.0:
                raise ValueError(f"HandheldMotion.{name} must stay <= 200 Hz (the "
                                 "trajectory grid resolves that); lower its upper end")
        if not (self.shock_width > 0 and self.ramp > 0):
            raise ValueError("HandheldMotion.shock_width and ramp must be > 0")

    def as_dict(self):
        """The parameters as plain JSON values."""
        return {k: (list(v) if isinstance(v, tuple) else None if v is None else float(v))
                for k, v in asdict(self).items()}


def _smooth(rng, n, dt, band, n_out):
    """Band-limited Gaussian noise, unit RMS per column: white noise with its
    spectrum cut to ``band`` (Hz); shape (n, n_out)."""
    x = rng.standard_normal((n, n_out))
    X = np.fft.rfft(x, axis=0)
    f = np.fft.rfftfreq(n, dt)
    X[(f < band[0]) | (f > band[1])] = 0.0
    y = np.fft.irfft(X, n=n, axis=0)
    rms = np.sqrt(np.mean(y * y, axis=0))
    return y / np.where(rms > 0, rms, 1.0)


def _derivatives(x, dt):
    """First and second time derivatives of periodic samples (spectral)."""
    n = x.shape[0]
    X = np.fft.rfft(x, axis=0)
    iw = (2j * np.pi * np.fft.rfftfreq(n, dt))[:, None]
    if n % 2 == 0:
        iw[-1] = 0.0  # the Nyquist bin has no derivative
    return np.fft.irfft(X * iw, n=n, axis=0), np.fft.irfft(X * iw * iw, n=n, axis=0)


def _envelope(t, ramp, stop, pad):
    """Quintic ramp in over [0, ramp] and out over [stop, stop + pad]."""
    def step(x):
        x = np.clip(x, 0.0, 1.0)
        return x**3 * (10 - 15 * x + 6 * x**2)
    return step(t / ramp) * (1.0 - step((t - stop) / pad))


def handheld_nodes(params, rng_motion, rng_linear, rng_shocks, *, start, length, h, first):
    """The dynamic phase's motion at the fine nodes ``(first + j)·h``.

    Parameters
    ----------
    params : HandheldMotion
    rng_motion, rng_linear, rng_shocks : numpy.random.Generator
        Streams of the smooth rotation, the smooth linear acceleration and
        the shocks.
    start : float — s, start of the dynamic phase
    length : float — s, its length (to the log's end)
    h : float — s, node spacing
    first : int — index of the first node (``first·h <= start``)

    Returns
    -------
    w, dw, ddw, a, da, dda : ndarray, shape (m, 3)
        Board-frame angular velocity and world-frame acceleration (m/s²)
        with their first two derivatives.
    """
    m = int(np.ceil((start + length) / h)) - first + 2
    # the smooth parts on a coarse periodic grid (ramped to zero at both
    # ends), differentiated spectrally, then splined onto the nodes
    H = 1.0 / 250.0
    pad = 2.0
    nc = next_fast_len(int(np.ceil((length + pad) / H)) + 8, real=True)
    tc = np.arange(nc) * H
    env = _envelope(tc, params.ramp, length, pad)[:, None]
    slow = _smooth(rng_motion, nc, H, (0.02, 0.3), 5)
    axis = _smooth(rng_motion, nc, H, (0.02, 0.5), 3)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    freq = params.twist_frequency * (1.0 + params.twist_frequency_spread * slow[:, 0])
    phase = 2 * np.pi * np.cumsum(freq) * H + rng_motion.uniform(0, 2 * np.pi)
    depth = np.exp(params.twist_depth * slow[:, 1] - params.twist_depth**2)
    twist = np.sqrt(2.0) * params.twist_rate * (depth * np.sin(phase))[:, None] * axis
    wander = params.wander_rate * _smooth(rng_motion, nc, H, params.wander_band, 3)
    w_c = env * (twist + wander)
    a_c = env * params.hand_accel * _smooth(rng_linear, nc, H, params.hand_band, 3)
    x0 = ((first * h) - start) / H
    out = []
    for x in (w_c, a_c):
        dx, ddx = _derivatives(x, H)
        out.extend(_resample(x, dx, ddx, H, x0, h / H, m))
    w, dw, ddw, a, da, dda = out
    # shocks, after the ramp, up to the end of the phase
    rng = rng_shocks
    count = rng.poisson(params.shock_rate * max(0.0, length - params.ramp))
    times = start + params.ramp + np.sort(rng.uniform(0, max(0.0, length - params.ramp), count))
    lo, hi = np.log(params.shock_frequency[0]), np.log(params.shock_frequency[1])
    freqs = np.exp(rng.uniform(lo, hi, count))
    widths = params.shock_width * np.exp(0.3 * rng.standard_normal(count))
    phases = rng.uniform(0, 2 * np.pi, count)
    spread = np.exp(params.shock_spread * rng.standard_normal((2, count)))
    dirs = rng.standard_normal((2, count, 3))
    dirs /= np.linalg.norm(dirs, axis=2, keepdims=True)
    linear_freqs, linear_phases = freqs, phases
    if params.shock_accel_frequency is not None:
        # the linear part rings in its own band (drawn after the rest, so
        # that the angular part is the same shocks either way)
        lo_a, hi_a = np.log(params.shock_accel_frequency[0]), np.log(params.shock_accel_frequency[1])
        linear_freqs = np.exp(rng.uniform(lo_a, hi_a, count))
        linear_phases = rng.uniform(0, 2 * np.pi, count)
    t0 = first * h
    spread = spread * _rate_gain(params.shock_rate_power, w, t0, h, start + params.ramp, times)
    # angular: peak dw ≈ amplitude · 2πf
    _add_pulses(t0, h, m, times, widths, freqs, phases,
                params.shock_angular_accel * spread[0] / (2 * np.pi * freqs), dirs[0], w, dw, ddw)
    _add_pulses(t0, h, m, times, widths, linear_freqs, linear_phases,
                params.shock_accel * spread[1], dirs[1], a, da, dda)
    return w, dw, ddw, a, da, dda


def _rate_gain(power, w, t0, h, begin, times):
    """``(|w(t)| / w_rms)^power`` at the shock ``times`` (s), ``w`` (m, 3)
    the smooth angular velocity at the nodes ``t0 + j·h``; ``w_rms`` the RMS
    of ``|w|^power`` over the nodes from ``begin`` on (1 where there are none)."""
    if power == 0 or times.size == 0:
        return np.ones(times.size)
    tn = t0 + h * np.arange(w.shape[0])
    rate = np.linalg.norm(w, axis=1)
    ref = np.sqrt(np.mean(rate[tn >= begin] ** (2 * power)))
    if not ref > 0:
        return np.ones(times.size)
    return np.interp(times, tn, rate) ** power / ref


def rigid_body_nodes(q0, h, w, dw, ddw, a, da, dda):
    """Specific force and its first two derivatives at the nodes, from the
    orientation ``q0`` (board → world, scalar-first unit quaternion) at the
    first node and the nodes' motion (see :func:`handheld_nodes`).

    Returns
    -------
    s, ds, dds : ndarray, shape (m, 3) — m/s², m/s³, m/s⁴, board frame
    """
    arrays = [np.ascontiguousarray(x, dtype=float) for x in (w, dw, ddw, a, da, dda)]
    return _rigid_body(np.asarray(q0, dtype=float), float(h), *arrays, _G_WORLD)
