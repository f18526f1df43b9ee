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
accel_range            ±16 g = ±156.9 m/s²              readings clipped, masked
gyro_range             ±2000 °/s = ±34.9 rad/s          readings clipped, masked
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
from imuarray.fusion.model import GRAVITY, ArrayModel

__all__ = ["simulate", "GRAVITY", "quat_multiply", "quat_exp", "quat_to_matrix",
           "fibonacci_sphere"]

#: Gravity in the world frame (z up), m/s².
_G_WORLD = np.array([0.0, 0.0, -GRAVITY])

#: Defaults (SI). See the module docstring.
ACCEL_NOISE_DENSITY = 400e-6 * GRAVITY  # m/s²/√Hz
GYRO_NOISE_DENSITY = np.deg2rad(0.005)  # rad/s/√Hz
_N_SINES = 5  # sinusoids per axis
_FREQ_BAND = (0.2, 2.0)  # Hz
_MAX_STEP_ANGLE = 0.1  # rad per integration step (4th order: ~1e-7 rad after 1000 s)
_RAMP = 1.0  # s, ramp-in of the dynamic phase
_STREAMS = ("poses", "motion", "linear", "positions", "accel_intrinsics",
            "gyro_intrinsics", "accel_noise", "gyro_noise", "drops", "jitter")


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


# ---------------------------------------------------------------- the log
def _check_nonneg(**values):
    for name, v in values.items():
        if v is not None and not (np.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite number >= 0; got {v}")


def _identity_plus(rng, count, std):
    return np.eye(3)[None] + std * rng.normal(size=(count, 3, 3))


def _saturate(y, limit):
    """Clip readings to ±limit and mark triads with any axis at the limit."""
    valid = np.ones(y.shape[:-1], dtype=bool)
    if limit is None or max(-y.min(), y.max()) < limit:
        return y, valid
    valid = (np.abs(y) < limit).all(axis=-1)
    np.clip(y, -limit, limit, out=y)
    return y, valid


def simulate(board, *, duration, rate, seed, peak_rate=np.deg2rad(1000.0), n_poses=20,
             pose_duration=None, transition_duration=None, position_std=3e-4,
             accel_gain_std=3e-3, accel_bias_std=0.1, gyro_gain_std=3e-3,
             gyro_bias_std=np.deg2rad(1.0), accel_noise_density=ACCEL_NOISE_DENSITY,
             gyro_noise_density=GYRO_NOISE_DENSITY, accel_range=16 * GRAVITY,
             gyro_range=np.deg2rad(2000.0), motion="random", drop_prob=0.0,
             time_jitter=0.0, linear_accel=2.0):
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
    motion : {"random", "single-axis"}
        ``"single-axis"``: the dynamic phase rotates about the board z axis only.
    drop_prob : float
        Probability that a whole sample frame is lost (removed from the log).
    time_jitter : float
        Std of the error of the reported timestamps, s (clipped to
        ±0.45/rate so time stays increasing); readings and truth are at the
        true instants ``i / rate``.
    linear_accel : float
        Peak norm of the world-frame acceleration of the dynamic phase, m/s².

    Returns
    -------
    ArrayLog
        With ``truth`` (see :class:`Truth`) and ``pose`` = ``truth.pose``;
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
    if motion not in ("random", "single-axis"):
        raise ValueError(f"motion must be 'random' or 'single-axis'; got {motion!r}")
    _check_nonneg(position_std=position_std, accel_gain_std=accel_gain_std,
                  accel_bias_std=accel_bias_std, gyro_gain_std=gyro_gain_std,
                  gyro_bias_std=gyro_bias_std, accel_noise_density=accel_noise_density,
                  gyro_noise_density=gyro_noise_density, time_jitter=time_jitter,
                  linear_accel=linear_accel, peak_rate=peak_rate)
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
    q = np.empty((n, 4))
    w = np.empty((n, 3))
    dw = np.empty((n, 3))
    a = np.zeros((n, 3))
    pose = np.full(n, -1, dtype=np.int64)
    q0 = quat_exp(rngs["poses"].normal(size=3))  # start of a log without static phase
    if n_static:
        q_pose = _pose_orientations(rngs["poses"], n_poses)
        q[:n_static], w[:n_static], dw[:n_static], pose[:n_static] = _static_phase(
            t[:n_static], q_pose, pose_duration, transition_duration)
        q0 = q_pose[-1]
    if n_static < n:
        q[n_static:], w[n_static:], dw[n_static:], a[n_static:] = _dynamic_phase(
            rngs["motion"], rngs["linear"], t[n_static:] - static_end, q0, peak_rate,
            linear_accel, motion, rate)
    C = quat_to_matrix(q)  # board → world
    s = np.einsum("nji,nj->ni", C, a - _G_WORLD)  # Cᵀ (a − g)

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
    accel = model.accel(s, w, dw)
    gyro = model.gyro(w, G)
    accel_std = np.full(K, accel_noise_density * np.sqrt(rate))
    gyro_std = np.full(G, gyro_noise_density * np.sqrt(rate))
    for y, std, stream in ((accel, accel_std, "accel_noise"), (gyro, gyro_std, "gyro_noise")):
        if std.size and std[0] > 0:
            noise = rngs[stream].standard_normal(y.shape)
            noise *= std[0]
            y += noise
    accel, accel_valid = _saturate(accel, accel_range)
    gyro, gyro_valid = _saturate(gyro, gyro_range)

    time = t.copy()
    if time_jitter > 0:
        time += np.clip(time_jitter * rngs["jitter"].standard_normal(n),
                        -0.45 / rate, 0.45 / rate)
    keep = slice(None)
    if drop_prob > 0:
        keep = np.flatnonzero(rngs["drops"].random(n) >= drop_prob)
    truth = Truth(positions=positions, accel_gain=accel_gain, accel_bias=accel_bias,
                  gyro_gain=gyro_gain, gyro_bias=gyro_bias, s=s[keep], w=w[keep],
                  dw=dw[keep], accel_std=accel_std, gyro_std=gyro_std, pose=pose[keep])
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
    metadata["simulate"] = {k: (float(v) if isinstance(v, (np.floating, float)) else v)
                            for k, v in metadata["simulate"].items()}
    return ArrayLog(time[keep], accel[keep], gyro[keep], board=board,
                    accel_valid=accel_valid[keep], gyro_valid=gyro_valid[keep],
                    pose=pose[keep], truth=truth, metadata=metadata)
