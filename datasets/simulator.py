"""A physically consistent simulator of inertial sensor arrays.

The board is a rigid body. Its orientation ``C`` (board → world), angular
velocity ``w`` and angular acceleration ``dw`` (both board frame) and the
world-frame acceleration ``a`` of the true position of triad 0 give the
specific force there, ``s = Cᵀ (a − g)`` with ``g = (0, 0, −9.80665)`` m/s²;
the readings then come from the shared measurement model
(:class:`imuarray.fusion.model.ArrayModel`: Eq. 1 and ``y = T u + b``) at the
true positions, plus white noise, saturation, dropped frames and timestamp
jitter.

Motion, in two phases:

1. **Static phase** (``n_poses > 0``): the board is held still in
   ``n_poses`` orientations whose "up" directions are spread over the sphere
   (a Fibonacci lattice, visited in nearest-neighbour order, each with a
   random heading), ``pose_duration`` seconds each, joined by transitions of
   ``transition_duration`` seconds that rotate about a fixed axis with a
   quintic (minimum-jerk) profile, so ``w`` and ``dw`` are exact and vanish
   at both ends. The samples of pose ``p`` carry ``pose = p``, transitions
   ``-1``; the phase lasts ``n_poses · pose_duration + (n_poses − 1) ·
   transition_duration``.
2. **Dynamic phase** (the rest of ``duration``): ``w`` is a sum of
   sinusoids (0.2–2 Hz, random amplitudes and phases) scaled so that the
   largest ``|w|`` over the samples equals ``peak_rate``, multiplied by a
   quintic ramp over the first second; ``dw`` is its exact analytic
   derivative. The orientation is integrated with the fourth-order Magnus
   (exponential-map) scheme on a grid fine enough that ``|w| h ≤ 0.1`` rad
   per step, composed by a blocked prefix product of quaternions; against a
   ten times finer grid, gravity in the board frame differs by about
   3e-6 m/s² (3e-7 rad) after 1000 s at 1000 °/s. The linear acceleration
   is a sum of sinusoids with peak norm ``linear_accel``, ramped like ``w``.
   With ``motion="handheld"`` the dynamic phase is instead the abrupt
   motion of a board moved by hand and knocked about
   (:class:`~imuarray.datasets.trajectory.HandheldMotion`: a fast twist,
   a slow wander and shocks of 20–100 Hz).

Read-out timing (``timing=ReadoutTiming(...)``): chip ``k``'s gyroscope
reads the motion at ``t_i + τ_k(i)`` and its accelerometer at ``t_i +
τ_k(i) − c``, ``τ_k(i)`` a sawtooth of period ``P`` ≈ 1 ms beating at
``ν_k`` (see :class:`ReadoutTiming`). Every reading is then the shared
model evaluated exactly at its own instant, not a first-order correction:
the motion is continuous-time (a
:class:`~imuarray.datasets.trajectory.Trajectory` on a ≥ 2 kHz grid, in
``truth.motion``), and the true ``τ``, ``P``, ``φ_k``, ``ν_k`` and ``c``
are in the truth. The handheld motion always goes through the
trajectory; the smooth motions do so only with a non-zero timing, so
that without one the log is what it has always been, bit for bit.

Saturation: a reading beyond a range is clipped at the rail and flagged
in the per-axis masks ``accel_axis_valid`` / ``gyro_axis_valid`` (False
exactly where ``|y| == range``); the triad masks are their all-axes
reduction.

Regimes: :class:`Regime` bundles the options of one kind of recording;
``Regime.preset("mimu4444-handheld")`` is the MIMU4444 board as recorded
by hand (62.5 Hz, the handheld motion, MPU-9150 rails ±16 g and
±32767/16.4 °/s, noise 0.04 m/s² and 0.2 °/s per sample, gains off by
~0.5 %, gyro biases ~1 °/s, accel biases ~0.25 m/s², read-out timing with
``P`` = 1 ms, ``ν`` in [−2.6, 1.1] Hz, jitter 0.06 ms, ``c`` = 1.5 ms),
compared with the five real runs in ``benchmarks/RESULTS_simulator_regime.md``.

Default sensor errors, MPU-9150-class (document of record for the values):

=====================  ===============================  =========================
quantity               default                          note
=====================  ===============================  =========================
position_std           3e-4 m                           per coordinate
accel_gain_std         3e-3                             per element of ``T − I``
accel_bias_std         0.1 m/s²                         per axis
gyro_gain_std          3e-3                             per element of ``T − I``
gyro_bias_std          1 °/s = 0.01745 rad/s            per axis
accel_noise_density    400 µg/√Hz = 3.923e-3 m/s²/√Hz   std = density · √rate
gyro_noise_density     0.005 °/s/√Hz = 8.727e-5 rad/s   std = density · √rate
accel_range            ±16 g = ±156.9 m/s²              clipped, flagged per axis
gyro_range             ±2000 °/s = ±34.9 rad/s          clipped, flagged per axis
=====================  ===============================  =========================

Every random component draws from its own stream spawned from ``seed``
(:class:`numpy.random.SeedSequence`), so switching one error source off
leaves the others' draws unchanged, and the same arguments give the same log
bit for bit.
"""

from __future__ import annotations


import numpy as np

from imuarray.datasets.board import Board
from imuarray.datasets.log import ArrayLog, Truth
from imuarray.datasets.readout import ReadoutTiming
from imuarray.datasets.regime import REGIMES, MotionStatistics, Regime, motion_statistics
from imuarray.datasets.trajectory import (MIN_GRID_RATE, HandheldMotion, Trajectory,
                                          handheld_nodes, rigid_body_nodes)
from imuarray.fusion._checks import nonnegative
from imuarray.fusion.model import (GRAVITY, ArrayModel, accel_physical, apply_intrinsics,
                                   axis_offset_accel)

__all__ = ["simulate", "GRAVITY", "quat_multiply", "quat_exp", "quat_to_matrix",
           "fibonacci_sphere", "ReadoutTiming", "Regime", "HandheldMotion", "REGIMES",
           "MotionStatistics", "motion_statistics"]

#: Gravity in the world frame (z up), m/s².
_G_WORLD = np.array([0.0, 0.0, -GRAVITY])

#: Defaults (SI). See the module docstring.
ACCEL_NOISE_DENSITY = 400e-6 * GRAVITY  # m/s²/√Hz
GYRO_NOISE_DENSITY = np.deg2rad(0.005)  # rad/s/√Hz
_N_SINES = 5  # sinusoids per axis
_FREQ_BAND = (0.2, 2.0)  # Hz
_MAX_STEP_ANGLE = 0.1  # rad per integration step (4th order: ~1e-7 rad after 1000 s)
_RAMP = 1.0  # s, ramp-in of the dynamic phase
# new streams go at the end: spawned children do not depend on their count
_STREAMS = ("poses", "motion", "linear", "positions", "accel_intrinsics",
            "gyro_intrinsics", "accel_noise", "gyro_noise", "drops", "jitter", "shocks",
            "timing")


# --------------------------------------------------------------- quaternions
def quat_multiply(p, q):
    """Hamilton product of scalar-first quaternions, batched.

    Parameters
    ----------
    p, q : array_like, shape (..., 4) — (w, x, y, z)

    Returns
    -------
    ndarray, shape (..., 4)

    Examples
    --------
    >>> quat_multiply([0.0, 1, 0, 0], [0.0, 0, 1, 0]).tolist()  # i j = k
    [0.0, 0.0, 0.0, 1.0]
    """
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, pv = p[..., :1], p[..., 1:]
    qw, qv = q[..., :1], q[..., 1:]
    w = pw * qw - np.sum(pv * qv, axis=-1, keepdims=True)
    v = pw * qv + qw * pv + np.cross(pv, qv)
    return np.concatenate([w, v], axis=-1)


def quat_exp(phi):
    """Unit quaternion of the rotation vector ``phi`` (rad), batched.

    Parameters
    ----------
    phi : array_like, shape (..., 3) — rad

    Returns
    -------
    ndarray, shape (..., 4) — scalar first

    Examples
    --------
    >>> import numpy as np
    >>> quat_exp([0.0, 0.0, np.pi]).round(12).tolist()
    [0.0, 0.0, 0.0, 1.0]
    """
    phi = np.asarray(phi, dtype=float)
    angle = np.linalg.norm(phi, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x, with its Taylor series where x is tiny
    small = angle < 1e-4
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half), k * phi], axis=-1)


def quat_to_matrix(q):
    """Rotation matrices of unit quaternions (scalar first), batched.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 3, 3)

    Examples
    --------
    >>> import numpy as np
    >>> R = quat_to_matrix(quat_exp([0.0, 0.0, np.pi / 2]))
    >>> (R @ [1.0, 0, 0]).round(12).tolist()
    [0.0, 1.0, 0.0]
    """
    q = np.asarray(q, dtype=float)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def _prefix_product(q, block=64):
    """Inclusive prefix product ``q[0] q[1] … q[i]`` for every i (the product
    is associative, not commutative: earlier factors stay on the left).

    Blocked scan: the products inside blocks of ``block`` quaternions are
    formed for all blocks at once (``block`` vectorised passes), the block
    totals are scanned the same way recursively, then each block is
    left-multiplied by the product of the blocks before it — about three
    quaternion products per element instead of a Hillis–Steele scan's
    ``log2(n)``.
    """
    q = np.array(q, dtype=float)
    n = q.shape[0]
    if n <= block:
        for i in range(1, n):
            q[i] = quat_multiply(q[i - 1], q[i])
        return q / np.linalg.norm(q, axis=-1, keepdims=True)
    n_blocks = -(-n // block)
    pad = np.zeros((n_blocks * block - n, 4))
    pad[:, 0] = 1.0  # identity quaternions
    b = np.concatenate([q, pad]).reshape(n_blocks, block, 4)
    for i in range(1, block):
        b[:, i] = quat_multiply(b[:, i - 1], b[:, i])
    before = _prefix_product(b[:, -1])  # totals up to and including each block
    b[1:] = quat_multiply(before[:-1, None, :], b[1:])
    q = b.reshape(-1, 4)[:n]
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def fibonacci_sphere(n):
    """``n`` unit vectors spread evenly over the sphere (Fibonacci lattice).

    Parameters
    ----------
    n : int

    Returns
    -------
    ndarray, shape (n, 3)

    Examples
    --------
    >>> import numpy as np
    >>> v = fibonacci_sphere(20)
    >>> bool(np.allclose(np.linalg.norm(v, axis=1), 1.0)), bool(abs(v.mean(0)).max() < 0.05)
    (True, True)
    """
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    rho = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    theta = np.pi * (1.0 + np.sqrt(5.0)) * i
    return np.column_stack([rho * np.cos(theta), rho * np.sin(theta), z])


# ------------------------------------------------------------------- motion
def _smoothstep(tau):
    """Quintic step 0 → 1 on tau ∈ [0, 1] and its first two derivatives."""
    tau = np.clip(tau, 0.0, 1.0)
    f = tau**3 * (10 - 15 * tau + 6 * tau**2)
    df = 30 * tau**2 * (1 - tau) ** 2
    ddf = 60 * tau * (1 - tau) * (1 - 2 * tau)
    return f, df, ddf


def _sines(rng, n_out):
    """Parameters (frequency Hz, amplitude, phase rad), each (_N_SINES, n_out),
    of random sums of sinusoids whose amplitudes fall as 1/f."""
    f = rng.uniform(*_FREQ_BAND, size=(_N_SINES, n_out))
    amp = rng.normal(size=(_N_SINES, n_out)) / f
    phase = rng.uniform(0, 2 * np.pi, size=(_N_SINES, n_out))
    return f, amp, phase


def _eval_sines(params, t, deriv=False):
    """The sums of sinusoids at times ``t`` (s), shape (n, out), and with
    ``deriv`` also their exact time derivative (same shape)."""
    f, amp, phase = params
    n, (S, n_out) = t.shape[0], f.shape
    arg = np.multiply.outer(t, 2 * np.pi * f.ravel())  # (n, S * out)
    arg += phase.ravel()
    # weighted sums over the S sinusoids of each output; no BLAS (threads
    # make such thin products slower on small machines)
    value = (np.sin(arg).reshape(n, S, n_out) * amp).sum(axis=1)
    if not deriv:
        return value
    rate = (np.cos(arg, out=arg).reshape(n, S, n_out) * (amp * 2 * np.pi * f)).sum(axis=1)
    return value, rate


def _pose_orientations(rng, n_poses):
    """Board → world quaternions whose board-frame 'up' directions cover the
    sphere, in nearest-neighbour order, with random headings."""
    up = fibonacci_sphere(n_poses)
    order = [0]
    left = list(range(1, n_poses))
    while left:  # greedy tour, n_poses is small
        nxt = max(left, key=lambda j: up[order[-1]] @ up[j])
        order.append(nxt)
        left.remove(nxt)
    up = up[order]
    # rotation taking board 'up' d to world z: about d × z by acos(d·z)
    axis = np.cross(up, [0.0, 0.0, 1.0])
    sin_a = np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.arctan2(sin_a[:, 0], up[:, 2])
    unit = np.where(sin_a > 1e-12, axis / np.where(sin_a > 1e-12, sin_a, 1.0),
                    [[1.0, 0.0, 0.0]])
    tilt = quat_exp(unit * angle[:, None])
    heading = quat_exp(np.outer(rng.uniform(-np.pi, np.pi, n_poses), [0.0, 0.0, 1.0]))
    return quat_multiply(heading, tilt)


def _quat_log(q):
    """Rotation vector (rad) of unit quaternions, shortest rotation."""
    q = np.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    sin_half = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2 * np.arctan2(sin_half, q[..., :1])
    return np.where(sin_half > 1e-15, v * angle / np.where(sin_half > 1e-15, sin_half, 1), 0.0)


def _static_phase(t, q_pose, pose_duration, transition_duration):
    """Closed-form orientation, w, dw and labels of the static phase."""
    n_poses = q_pose.shape[0]
    slot = pose_duration + transition_duration
    k = np.minimum((t // slot).astype(np.int64), n_poses - 1)
    tau = (t - k * slot - pose_duration) / transition_duration
    moving = (tau > 0) & (k < n_poses - 1)
    pose = np.where(moving, -1, k)
    # relative rotation of each transition, in the body frame of pose k
    q_conj = q_pose * [1.0, -1.0, -1.0, -1.0]
    rel = _quat_log(quat_multiply(q_conj[:-1], q_pose[1:]))  # (n_poses-1, 3)
    rel = np.vstack([rel, np.zeros((1, 3))])[k]
    f, df, ddf = _smoothstep(np.where(moving, tau, 0.0))
    q = quat_multiply(q_pose[k], quat_exp(rel * f[:, None]))
    w = rel * (df / transition_duration)[:, None]
    dw = rel * (ddf / transition_duration**2)[:, None]
    return q, w, dw, pose


def _dynamic_phase(rng_motion, rng_linear, t, q0, peak_rate, linear_accel, motion, rate):
    """Orientation, w, dw (board frame) and world acceleration of the
    dynamic phase on the sample times ``t`` (from the phase start)."""
    n = t.shape[0]
    ramp = min(_RAMP, 0.25 * t[-1]) if n > 1 else 1.0
    params = _sines(rng_motion, 3 if motion == "random" else 1)
    env, denv, _ = _smoothstep(t / ramp)
    denv = denv / ramp
    base, dbase = _eval_sines(params, t, deriv=True)
    peak_raw = np.linalg.norm(env[:, None] * base, axis=1).max() if n else 0.0
    scale = peak_rate / peak_raw if peak_raw > 0 else 0.0

    def axes(v):
        if motion == "single-axis":  # about board z
            return np.column_stack([np.zeros(v.shape[0]), np.zeros(v.shape[0]), v[:, 0]])
        return v

    w = axes(scale * env[:, None] * base)
    dw = axes(scale * (denv[:, None] * base + env[:, None] * dbase))

    def omega(tt):
        return axes(scale * _smoothstep(tt / ramp)[0][:, None] * _eval_sines(params, tt))

    # fourth-order Magnus steps: phi = h/2 (w1 + w2) + √3/12 h² w1 × w2
    sub = max(1, int(np.ceil(peak_rate / rate / _MAX_STEP_ANGLE))) if n > 1 else 1
    h = 1.0 / (rate * sub)
    starts = t[0] + h * np.arange((n - 1) * sub)
    c = np.sqrt(3.0) / 6.0
    w1 = omega(starts + (0.5 - c) * h)
    w2 = omega(starts + (0.5 + c) * h)
    phi = 0.5 * h * (w1 + w2) + (np.sqrt(3.0) / 12.0) * h * h * np.cross(w1, w2)
    q = _prefix_product(np.vstack([q0[None], quat_exp(phi)]))[::sub]

    lin = _sines(rng_linear, 3)
    a = env[:, None] * _eval_sines(lin, t)
    peak_a = np.linalg.norm(a, axis=1).max() if n else 0.0
    a = a * (linear_accel / peak_a if peak_a > 0 else 0.0)
    return q, w, dw, a


def _dynamic_nodes(rng_motion, rng_linear, t, t_nodes, peak_rate, linear_accel, motion):
    """The sum-of-sinusoids motion of :func:`_dynamic_phase` (the same draws
    and scales, set on the sample times ``t``) at the node times ``t_nodes``
    (from the phase start; negative: not started), with ``w``, ``dw``,
    ``ddw`` and the world acceleration with its first two derivatives."""
    n = t.shape[0]
    if n == 0:  # the static phase fills the log
        return tuple(np.zeros((t_nodes.shape[0], 3)) for _ in range(6))
    ramp = min(_RAMP, 0.25 * t[-1]) if n > 1 else 1.0
    params = _sines(rng_motion, 3 if motion == "random" else 1)
    env = _smoothstep(t / ramp)[0]
    peak_raw = np.linalg.norm(env[:, None] * _eval_sines(params, t), axis=1).max()
    scale = peak_rate / peak_raw if peak_raw > 0 else 0.0
    lin = _sines(rng_linear, 3)
    peak_a = np.linalg.norm(env[:, None] * _eval_sines(lin, t), axis=1).max()
    scale_a = linear_accel / peak_a if peak_a > 0 else 0.0
    e, de, dde = _smoothstep(np.maximum(t_nodes, 0.0) / ramp)
    e, de, dde = e[:, None], de[:, None] / ramp, dde[:, None] / ramp**2

    def product(p, k):  # k · env · sines and its first two derivatives
        v, dv, ddv = _eval_sines_d2(p, t_nodes)
        return k * e * v, k * (de * v + e * dv), k * (dde * v + 2 * de * dv + e * ddv)

    w = product(params, scale)
    if motion == "single-axis":  # about board z
        w = tuple(np.column_stack([np.zeros_like(x), np.zeros_like(x), x]) for x in w)
    return w + product(lin, scale_a)


def _eval_sines_d2(params, t):
    """The sums of sinusoids at ``t`` with their first two derivatives."""
    f, amp, phase = params
    arg = np.multiply.outer(t, 2 * np.pi * f.ravel()) + phase.ravel()
    om = (2 * np.pi * f)
    n, (S, n_out) = t.shape[0], f.shape
    sin = np.sin(arg).reshape(n, S, n_out)
    cos = np.cos(arg).reshape(n, S, n_out)
    return ((sin * amp).sum(axis=1), (cos * (amp * om)).sum(axis=1),
            -(sin * (amp * om * om)).sum(axis=1))


# ---------------------------------------------------------- read-out timing
# ---------------------------------------------------------------- the log
def _identity_plus(rng, count, std):
    return np.eye(3)[None] + std * rng.normal(size=(count, 3, 3))


def _saturate(y, limit):
    """Clip readings to ±limit; per-axis validity, False exactly where a
    reading is at the rail."""
    valid = np.ones(y.shape, dtype=bool)
    if limit is None or max(-y.min(), y.max()) < limit:
        return y, valid
    valid = np.abs(y) < limit
    np.clip(y, -limit, limit, out=y)
    return y, valid


def simulate(board, *, duration, rate, seed, peak_rate=np.deg2rad(1000.0), n_poses=20,
             pose_duration=None, transition_duration=None, position_std=3e-4,
             accel_gain_std=3e-3, accel_bias_std=0.1, gyro_gain_std=3e-3,
             gyro_bias_std=np.deg2rad(1.0), accel_noise_density=ACCEL_NOISE_DENSITY,
             gyro_noise_density=GYRO_NOISE_DENSITY, accel_range=16 * GRAVITY,
             gyro_range=np.deg2rad(2000.0), motion="random", drop_prob=0.0,
             time_jitter=0.0, linear_accel=2.0, handheld=None, timing=None,
             axis_offsets=None):
    """Simulate a recording of an inertial sensor array (see the module docstring).

    Parameters
    ----------
    board : Board
        Nominal geometry; the true positions are drawn around it.
    duration : float, keyword-only
        Length of the whole log (static and dynamic phase), s.
    rate : float, keyword-only
        Sample rate, Hz; ``round(duration * rate)`` samples at ``i / rate``.
    seed : int, keyword-only
        Seed of every random draw; same arguments ⇒ bit-identical log.
    peak_rate : float
        Largest ``|w|`` of the dynamic phase, rad/s (default 1000 °/s).
    n_poses : int
        Static orientations before the dynamic phase (0: no static phase).
    pose_duration : float, optional
        Still time per pose, s. Default: the static phase takes about half
        of ``duration``, 70 % of each pose's slot still and 30 % transition.
    transition_duration : float, optional
        Time of each transition between poses, s. Default with an explicit
        ``pose_duration``: ``min(1 s, pose_duration / 2)``.
    position_std : float
        Std of the true positions about the nominal ones, m, per coordinate.
    accel_gain_std, gyro_gain_std : float
        Std of each element of ``T − I`` (gain and misalignment).
    accel_bias_std : float — m/s²
    gyro_bias_std : float — rad/s
    accel_noise_density : float — m/s²/√Hz; per-sample std = density·√rate
    gyro_noise_density : float — rad/s/√Hz
    accel_range : float or None
        Saturation limit, m/s² (readings clipped there and masked); None: off.
    gyro_range : float or None — rad/s
    motion : {"random", "single-axis", "handheld"}
        ``"single-axis"``: the dynamic phase rotates about the board z axis
        only; ``"handheld"``: abrupt hand-held motion with shocks
        (:class:`HandheldMotion`; ``peak_rate`` and ``linear_accel`` do not
        apply).
    drop_prob : float
        Probability that a whole sample frame is lost (removed from the log).
    time_jitter : float
        Std of the error of the reported timestamps, s (clipped to
        ±0.45/rate so time stays increasing); readings and truth are at the
        true instants ``i / rate``.
    linear_accel : float
        Peak norm of the world-frame acceleration of the dynamic phase, m/s².
    handheld : HandheldMotion, optional
        Parameters of ``motion="handheld"`` (default ``HandheldMotion()``).
    timing : ReadoutTiming, optional
        Per-chip read-out timing: every reading is Eq. 1 (or the gyroscope
        model) evaluated exactly at its own instant, from the continuous-time
        motion (:class:`~imuarray.datasets.trajectory.Trajectory`). None, or
        a timing whose offsets are all zero (``timing.is_zero``): every
        reading at its frame's time, the log bit for bit as without timing.
    axis_offsets : array_like, shape (K, 3, 3), optional
        Per-axis sensing points, m, board frame, ``[triad, board axis,
        xyz]``: axis ``a`` of accelerometer triad ``k`` senses at its true
        position plus ``axis_offsets[k, a]``
        (:func:`imuarray.fusion.model.axis_offset_accel`, at the reading's
        own instant), as the accelerometer axes of a real chip do. None or
        zeros: one point per triad, the log bit for bit as without them.

    Returns
    -------
    ArrayLog
        With ``truth`` (see :class:`Truth`; with ``timing`` also the true
        ``τ_k(i)``, ``P``, ``φ_k``, ``ν_k``, ``c``, and where the motion is
        continuous-time, ``truth.motion``) and ``pose`` = ``truth.pose``;
        per-axis validity ``accel_axis_valid`` / ``gyro_axis_valid``, False
        exactly at the rails, the triad masks their all-axes reduction;
        ``metadata["simulate"]`` records the arguments.

    Examples
    --------
    >>> import numpy as np
    >>> from imuarray.datasets import mimu4444
    >>> log = simulate(mimu4444(), duration=4.0, rate=100.0, seed=0, n_poses=4)
    >>> log.accel.shape, log.gyro.shape, int(log.pose.max())
    ((400, 32, 3), (400, 32, 3), 3)
    >>> still = log.pose == 0
    >>> bool(abs(np.linalg.norm(log.truth.s[still], axis=1) - 9.80665).max() < 1e-9)
    True
    """
    if not isinstance(board, Board):
        raise ValueError(f"board must be a Board; got {type(board).__name__}")
    if motion not in ("random", "single-axis", "handheld"):
        raise ValueError(f"motion must be 'random', 'single-axis' or 'handheld'; got {motion!r}")
    if handheld is not None and not isinstance(handheld, HandheldMotion):
        raise ValueError(f"handheld must be a HandheldMotion or None; got "
                         f"{type(handheld).__name__}")
    if handheld is not None and motion != "handheld":
        raise ValueError(f"handheld parameters given with motion={motion!r}; pass "
                         f"motion='handheld' or drop handheld")
    if timing is not None and not isinstance(timing, ReadoutTiming):
        raise ValueError(f"timing must be a ReadoutTiming or None; got {type(timing).__name__}")
    if motion == "handheld" and handheld is None:
        handheld = HandheldMotion()
    if axis_offsets is not None:
        axis_offsets = np.array(axis_offsets, dtype=float)
        if axis_offsets.shape != (board.n_accel, 3, 3) or not np.all(np.isfinite(axis_offsets)):
            raise ValueError(f"axis_offsets must be finite offsets in m of shape "
                             f"({board.n_accel}, 3, 3) (triad, board axis, xyz); got shape "
                             f"{axis_offsets.shape}")
        if np.abs(axis_offsets).max() > 0.01:
            raise ValueError("axis_offsets beyond 1 cm are not a chip's sensing points; "
                             "give them in metres")
        if not axis_offsets.any():
            axis_offsets = None
    for name, value in dict(position_std=position_std, accel_gain_std=accel_gain_std,
                            accel_bias_std=accel_bias_std, gyro_gain_std=gyro_gain_std,
                            gyro_bias_std=gyro_bias_std, accel_noise_density=accel_noise_density,
                            gyro_noise_density=gyro_noise_density, time_jitter=time_jitter,
                            linear_accel=linear_accel, peak_rate=peak_rate).items():
        if value is not None:
            nonnegative(value, name)
    if not (np.isfinite(rate) and rate > 0 and np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration and rate must be > 0; got duration={duration}, rate={rate}")
    if not 0.0 <= drop_prob < 1.0:
        raise ValueError(f"drop_prob must be in [0, 1); got {drop_prob}")
    if int(n_poses) != n_poses or n_poses < 0:
        raise ValueError(f"n_poses must be an integer >= 0; got {n_poses}")
    n_poses = int(n_poses)
    n = int(round(duration * rate))
    if n < 2:
        raise ValueError(f"duration * rate gives {n} samples; need at least 2")
    if n_poses:
        if pose_duration is None:
            slot = 0.5 * duration / n_poses
            pose_duration, auto_transition = 0.7 * slot, 0.3 * slot
        else:
            auto_transition = min(1.0, 0.5 * pose_duration)
        if transition_duration is None:
            transition_duration = auto_transition
        if not (pose_duration > 0 and transition_duration > 0):
            raise ValueError("pose_duration and transition_duration must be > 0")
        # the dynamic phase starts where the last pose ends
        static_end = n_poses * pose_duration + (n_poses - 1) * transition_duration
        if static_end >= duration:
            raise ValueError(
                f"the static phase ({n_poses} poses × {pose_duration:g} s + "
                f"{n_poses - 1} transitions × {transition_duration:g} s = {static_end:g} s) "
                f"does not fit in duration={duration:g} s; lower n_poses or pose_duration")
    else:
        static_end = 0.0

    rngs = dict(zip(_STREAMS, (np.random.default_rng(s)
                               for s in np.random.SeedSequence(seed).spawn(len(_STREAMS)))))
    t = np.arange(n) / rate
    n_static = int(np.searchsorted(t, static_end, side="left"))
    q0 = quat_exp(rngs["poses"].normal(size=3))  # start of a log without static phase
    q_pose = None
    if n_static:
        q_pose = _pose_orientations(rngs["poses"], n_poses)
        q0 = q_pose[-1]
    timed = timing is not None and not timing.is_zero
    trajectory = None
    if motion == "handheld" or timed:
        trajectory = _trajectory(rngs, t, static_end, q0, q_pose, pose_duration,
                                 transition_duration, motion, handheld, peak_rate,
                                 linear_accel, rate, timing if timed else None)
        s, w, dw = _at_offsets(trajectory, t, rate, np.zeros(n))
        pose = np.full(n, -1, dtype=np.int64)
        if n_static:
            pose[:n_static] = _static_phase(t[:n_static], q_pose, pose_duration,
                                            transition_duration)[3]
    else:
        s, w, dw, pose = _frame_motion(rngs, t, n_static, static_end, q0, q_pose,
                                       pose_duration, transition_duration, peak_rate,
                                       linear_accel, motion, rate)

    K, G = board.n_accel, board.n_gyro
    positions = board.positions + position_std * rngs["positions"].normal(size=(K, 3))
    rng = rngs["accel_intrinsics"]
    accel_gain = _identity_plus(rng, K, accel_gain_std)
    accel_bias = accel_bias_std * rng.normal(size=(K, 3))
    rng = rngs["gyro_intrinsics"]
    gyro_gain = _identity_plus(rng, G, gyro_gain_std)
    gyro_bias = gyro_bias_std * rng.normal(size=(G, 3))
    model = ArrayModel(positions, reference=0, accel_gain=accel_gain, accel_bias=accel_bias,
                       gyro_gain=gyro_gain, gyro_bias=gyro_bias)
    timing_truth = {}
    if timed:
        tau, phase, beat = timing.draw(rngs["timing"], n, K, rate)
        accel, gyro = _timed_readings(model, trajectory, board, t, rate, tau,
                                      timing.accel_delay, axis_offsets)
        timing_truth = dict(readout_offset=tau, readout_period=float(timing.period),
                            readout_phase=phase, beat_frequency=beat,
                            accel_delay=float(timing.accel_delay))
    else:
        accel = model.accel(s, w, dw)
        if axis_offsets is not None:
            accel += np.einsum("kij,nkj->nki", accel_gain, axis_offset_accel(w, dw, axis_offsets))
        gyro = model.gyro(w, G)
    if trajectory is not None:
        trajectory.origin = positions[0].copy()
    accel_std = np.full(K, accel_noise_density * np.sqrt(rate))
    gyro_std = np.full(G, gyro_noise_density * np.sqrt(rate))
    for y, std, stream in ((accel, accel_std, "accel_noise"), (gyro, gyro_std, "gyro_noise")):
        if std.size and std[0] > 0:
            noise = rngs[stream].standard_normal(y.shape)
            noise *= std[0]
            y += noise
    accel, accel_axis_valid = _saturate(accel, accel_range)
    gyro, gyro_axis_valid = _saturate(gyro, gyro_range)

    time = t.copy()
    if time_jitter > 0:
        time += np.clip(time_jitter * rngs["jitter"].standard_normal(n),
                        -0.45 / rate, 0.45 / rate)
    keep = slice(None)
    if drop_prob > 0:
        keep = np.flatnonzero(rngs["drops"].random(n) >= drop_prob)
    truth = Truth(positions=positions, accel_gain=accel_gain, accel_bias=accel_bias,
                  gyro_gain=gyro_gain, gyro_bias=gyro_bias, s=s[keep], w=w[keep],
                  dw=dw[keep], accel_std=accel_std, gyro_std=gyro_std, pose=pose[keep],
                  motion=trajectory, axis_offsets=axis_offsets,
                  **{k: (v[keep] if k == "readout_offset" else v)
                     for k, v in timing_truth.items()})
    metadata = {"simulate": {
        "seed": seed, "duration": duration, "rate": rate, "peak_rate": peak_rate,
        "n_poses": n_poses, "pose_duration": pose_duration,
        "transition_duration": transition_duration, "position_std": position_std,
        "accel_gain_std": accel_gain_std, "accel_bias_std": accel_bias_std,
        "gyro_gain_std": gyro_gain_std, "gyro_bias_std": gyro_bias_std,
        "accel_noise_density": accel_noise_density,
        "gyro_noise_density": gyro_noise_density, "accel_range": accel_range,
        "gyro_range": gyro_range, "motion": motion, "drop_prob": drop_prob,
        "time_jitter": time_jitter, "linear_accel": linear_accel}}
    if handheld is not None:
        metadata["simulate"]["handheld"] = handheld.as_dict()
    if timing is not None:
        metadata["simulate"]["timing"] = timing.as_dict()
    if axis_offsets is not None:
        metadata["simulate"]["axis_offsets"] = axis_offsets.tolist()
    metadata["simulate"] = {k: (float(v) if isinstance(v, (np.floating, float)) else v)
                            for k, v in metadata["simulate"].items()}
    return ArrayLog(time[keep], accel[keep], gyro[keep], board=board,
                    accel_axis_valid=accel_axis_valid[keep],
                    gyro_axis_valid=gyro_axis_valid[keep],
                    pose=pose[keep], truth=truth, metadata=metadata)


def _frame_motion(rngs, t, n_static, static_end, q0, q_pose, pose_duration,
                  transition_duration, peak_rate, linear_accel, motion, rate):
    """s, w, dw and pose labels at the frame times only (smooth motions
    without read-out timing)."""
    n = t.shape[0]
    q = np.empty((n, 4))
    w = np.empty((n, 3))
    dw = np.empty((n, 3))
    a = np.zeros((n, 3))
    pose = np.full(n, -1, dtype=np.int64)
    if n_static:
        q[:n_static], w[:n_static], dw[:n_static], pose[:n_static] = _static_phase(
            t[:n_static], q_pose, pose_duration, transition_duration)
    if n_static < n:
        q[n_static:], w[n_static:], dw[n_static:], a[n_static:] = _dynamic_phase(
            rngs["motion"], rngs["linear"], t[n_static:] - static_end, q0, peak_rate,
            linear_accel, motion, rate)
    C = quat_to_matrix(q)  # board → world
    s = np.einsum("nji,nj->ni", C, a - _G_WORLD)  # Cᵀ (a − g)
    return s, w, dw, pose


def _trajectory(rngs, t, static_end, q0, q_pose, pose_duration, transition_duration,
                motion, handheld, peak_rate, linear_accel, rate, timing):
    """The continuous-time motion of the whole log (see :class:`Trajectory`)."""
    sub = int(np.ceil(MIN_GRID_RATE / rate))
    h = 1.0 / (rate * sub)
    first = int(np.floor(static_end / h))
    reach = 0.0 if timing is None else timing.period + 6 * timing.jitter + abs(timing.accel_delay)
    stop = t[-1] + reach + 4 * h  # the last instant any reading needs, with a margin
    if motion == "handheld":
        nodes = handheld_nodes(handheld, rngs["motion"], rngs["linear"], rngs["shocks"],
                               start=static_end, length=stop - static_end, h=h, first=first)
    else:
        m = int(np.ceil(stop / h)) - first + 2
        t_nodes = (first + np.arange(m)) * h - static_end
        n_static = int(np.searchsorted(t, static_end, side="left"))
        nodes = _dynamic_nodes(rngs["motion"], rngs["linear"], t[n_static:] - static_end,
                               t_nodes, peak_rate, linear_accel, motion)
    s, ds, dds = rigid_body_nodes(q0, h, *nodes)

    before = _StaticMotion(q0, q_pose, pose_duration, transition_duration)
    w, dw, ddw = nodes[:3]
    return Trajectory(step=h, first=first, w=w, dw=dw, ddw=ddw, s=s, ds=ds, dds=dds,
                      origin=np.zeros(3), before=before)


class _StaticMotion:
    """The closed-form motion before the dynamic phase (the static poses and
    their transitions, or still at ``q0``): ``s, w, dw`` at times ``t`` (s).
    A class rather than a closure, so that a log's truth pickles."""

    def __init__(self, q0, q_pose, pose_duration, transition_duration):
        self.q_pose, self.pose_duration = q_pose, pose_duration
        self.transition_duration = transition_duration
        q = q0[None] if q_pose is None else q_pose
        self.s_still = np.einsum("nji,j->ni", quat_to_matrix(q), -_G_WORLD)

    def __call__(self, t):
        t = np.clip(t, 0.0, None)
        w = np.zeros(t.shape + (3,))
        dw = np.zeros(t.shape + (3,))
        if self.q_pose is None:
            return np.repeat(self.s_still, t.shape[0], axis=0), w, dw
        # a still pose reads its own gravity; only the transitions need the
        # closed-form rotation
        n_poses = self.q_pose.shape[0]
        slot = self.pose_duration + self.transition_duration
        k = np.minimum((t // slot).astype(np.int64), n_poses - 1)
        moving = ((t - k * slot - self.pose_duration) > 0) & (k < n_poses - 1)
        s = self.s_still[k]
        if moving.any():
            q, w[moving], dw[moving], _ = _static_phase(t[moving], self.q_pose,
                                                        self.pose_duration,
                                                        self.transition_duration)
            s[moving] = np.einsum("nji,j->ni", quat_to_matrix(q), -_G_WORLD)
        return s, w, dw


def _at_offsets(trajectory, t, rate, offset, want_s=True):
    """s, w, dw at ``t_i + offset_i`` (frame i's node plus the offset, so
    that a zero offset gives the node's values exactly; ``want_s`` False:
    s is not computed)."""
    sub = int(round(1.0 / (rate * trajectory.step)))
    x = offset / trajectory.step
    whole = np.floor(x)
    j = np.arange(t.shape[0]) * sub + whole.astype(np.int64) - trajectory.first
    u = x - whole
    early = j < 0
    if not early.any():
        return trajectory.at_nodes(j, u, want_s=want_s)
    s = np.empty((t.shape[0], 3))
    w = np.empty_like(s)
    dw = np.empty_like(s)
    s[early], w[early], dw[early] = trajectory.before(t[early] + offset[early])
    late = ~early
    ls, w[late], dw[late] = trajectory.at_nodes(j[late], u[late], want_s=want_s)
    if want_s:
        s[late] = ls
    return s, w, dw


def _timed_readings(model, trajectory, board, t, rate, tau, accel_delay, axis_offsets=None):
    """Noiseless readings, each at its own instant: gyroscope of IMU k at
    ``t_i + τ_k(i)``, accelerometer at ``t_i + τ_k(i) − c``, through the
    shared model (Eq. 1, the per-axis sensing points if any, and the
    intrinsics), one triad at a time."""
    n, K, G = t.shape[0], board.n_accel, board.n_gyro
    r = model.positions  # relative to triad 0, where the trajectory's s is

    def triad(gain, bias, i):
        return (None if gain is None else gain[i:i + 1]), (None if bias is None else bias[i:i + 1])

    accel = np.empty((K, n, 3))  # per triad, contiguous; transposed once at the end
    for k in range(K):
        s, w, dw = _at_offsets(trajectory, t, rate, tau[:, k] - accel_delay)
        u = accel_physical(s, w, dw, r[k:k + 1])
        if axis_offsets is not None:
            u = u + axis_offset_accel(w, dw, axis_offsets[k:k + 1])
        accel[k] = apply_intrinsics(u, *triad(model.accel_gain, model.accel_bias, k))[:, 0]
    gyro = np.empty((G, n, 3))
    for g in range(G):
        w = _at_offsets(trajectory, t, rate, tau[:, board.gyro_imu[g]], want_s=False)[1]
        gyro[g] = apply_intrinsics(w[:, None], *triad(model.gyro_gain, model.gyro_bias, g))[:, 0]
    accel = np.ascontiguousarray(accel.transpose(1, 0, 2))
    gyro = np.ascontiguousarray(gyro.transpose(1, 0, 2))
    return accel, gyro


# ------------------------------------------------------------------ regimes
