"""Array logs: the readings of every sensor of a board over time, in SI units
and the board frame, with validity masks, optional pose labels and, for
simulated data, the ground truth."""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from imuarray.datasets.board import Board
from imuarray.fusion.model import accel_physical

__all__ = ["ArrayLog", "Truth", "Sample", "READING_TIME_SPAN"]


class Sample(NamedTuple):
    """One sample frame of an array, as a filter consumes it.

    Attributes
    ----------
    time : float — s
    accel : ndarray, shape (K, 3) — m/s², board frame
    gyro : ndarray, shape (G, 3) — rad/s, board frame
    accel_valid : ndarray of bool, shape (K,)
    gyro_valid : ndarray of bool, shape (G,)
    reading_time : ndarray, shape (K,), or None
        The instant each IMU's readings were taken, s, on the clock of
        ``time`` (:attr:`ArrayLog.reading_time`); None when the source does
        not carry reading instants.
    """

    time: float
    accel: np.ndarray
    gyro: np.ndarray
    accel_valid: np.ndarray
    gyro_valid: np.ndarray
    reading_time: np.ndarray | None = None


_PER_SAMPLE = ("s", "w", "dw", "pose", "readout_offset")


@dataclass(frozen=True, eq=False)
class Truth:
    """Ground truth of a simulated log.

    The intrinsics act on board-frame readings: ``y_board = T u_board + b``,
    with ``u`` the physical quantity of Eq. 1 at the true positions.

    Attributes
    ----------
    positions : ndarray, shape (K, 3)
        True sensing points, m, absolute board-frame coordinates.
    accel_gain : ndarray, shape (K, 3, 3) — gain/misalignment ``T``
    accel_bias : ndarray, shape (K, 3) — m/s²
    gyro_gain : ndarray, shape (G, 3, 3)
    gyro_bias : ndarray, shape (G, 3) — rad/s
    s : ndarray, shape (n, 3)
        Specific force at the true position of triad 0, m/s², board frame.
    w : ndarray, shape (n, 3) — angular velocity, rad/s, board frame
    dw : ndarray, shape (n, 3) — angular acceleration, rad/s², board frame
    accel_std : ndarray, shape (K,) — white-noise std per sample, m/s²
    gyro_std : ndarray, shape (G,) — white-noise std per sample, rad/s
    pose : ndarray of int, shape (n,)
        True static pose of each sample, -1 while moving.
    readout_offset : ndarray, shape (n, K), optional
        Read-out timing ``τ_k(i)``, s: the gyroscope of IMU ``k`` reads the
        motion at ``time_i + τ_k(i)`` and its accelerometer at
        ``time_i + τ_k(i) − accel_delay`` (``time_i = i / rate``, the true
        frame time). None: every reading at its frame's time.
    readout_period : float, optional
        Period ``P`` of the read-out sawtooth, s.
    readout_phase : ndarray, shape (K,), optional
        Phase ``φ_k`` of each IMU's sawtooth at time 0, cycles in [0, 1).
    beat_frequency : ndarray, shape (K,), optional
        Beat frequency ``ν_k`` of each IMU's sawtooth at time 0, Hz:
        ``τ_k(i) = P·frac(φ_k + ∫₀^{t_i} ν_k(t) dt) + ε_k(i)``, with ``ν_k(t)``
        drifting slowly from ``ν_k`` and ``ε`` the white remainder.
    accel_delay : float, optional
        Delay ``c`` of every accelerometer behind its chip's gyroscope, s.
    motion : object, optional
        The continuous-time motion (a
        :class:`~imuarray.datasets.trajectory.Trajectory`):
        ``motion.evaluate(t)`` gives ``s`` (at ``motion.origin``, the true
        position of the simulated board's triad 0), ``w`` and ``dw`` at any
        time ``t`` of the log, s. None when the simulator evaluated the
        motion at the frame times only.
    axis_offsets : ndarray, shape (K, 3, 3), optional
        Per-axis sensing points, m, board frame ``[triad, board axis, xyz]``:
        axis ``a`` of triad ``k`` senses at ``positions[k] + axis_offsets[k,
        a]`` (:func:`imuarray.fusion.model.axis_offset_accel`). None: one
        point per triad.
    """

    positions: np.ndarray
    accel_gain: np.ndarray
    accel_bias: np.ndarray
    gyro_gain: np.ndarray
    gyro_bias: np.ndarray
    s: np.ndarray
    w: np.ndarray
    dw: np.ndarray
    accel_std: np.ndarray
    gyro_std: np.ndarray
    pose: np.ndarray
    readout_offset: np.ndarray | None = None
    readout_period: float | None = None
    readout_phase: np.ndarray | None = None
    beat_frequency: np.ndarray | None = None
    accel_delay: float | None = None
    motion: object | None = None
    axis_offsets: np.ndarray | None = None

    @property
    def n_samples(self):
        """Number of samples n."""
        return self.s.shape[0]

    def _take_samples(self, index):
        return dataclasses.replace(self, **{f: getattr(self, f)[index] for f in _PER_SAMPLE
                                            if getattr(self, f) is not None})

    def _select(self, accel_index, gyro_index):
        r = self.positions
        # s is defined at triad 0: move it to the new triad 0 through Eq. 1
        offset = (r[accel_index[0]] - r[0])[None]
        s = accel_physical(self.s, self.w, self.dw, offset)[:, 0]
        timing = {}
        if self.readout_offset is not None:
            timing = dict(readout_offset=self.readout_offset[:, accel_index],
                          readout_phase=self.readout_phase[accel_index],
                          beat_frequency=self.beat_frequency[accel_index])
        if self.axis_offsets is not None:
            timing["axis_offsets"] = self.axis_offsets[accel_index]
        return dataclasses.replace(
            self, positions=r[accel_index], accel_gain=self.accel_gain[accel_index],
            accel_bias=self.accel_bias[accel_index], accel_std=self.accel_std[accel_index],
            gyro_gain=self.gyro_gain[gyro_index], gyro_bias=self.gyro_bias[gyro_index],
            gyro_std=self.gyro_std[gyro_index], s=s, **timing)


def _first_bad(mask):
    """Index (tuple for n-D) of the first True entry of ``mask``."""
    flat = np.flatnonzero(mask)
    return np.unravel_index(flat[0], mask.shape) if flat.size else None


def _fmt_index(idx):
    return ", ".join(str(int(i)) for i in idx)


def _as_float_array(x, name, shape):
    try:
        a = np.asarray(x)
    except ValueError:  # nested sequences of unequal lengths
        raise ValueError(f"{name} must be a rectangular array of shape {shape}; got nested "
                         f"sequences of unequal lengths") from None
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)) \
            or a.dtype == bool:
        raise ValueError(f"{name} must hold real numbers; got dtype {a.dtype}")
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}; got {a.shape}")
    return a.astype(np.float64, copy=False)


def _as_mask(x, name, shape):
    if x is None:
        return np.ones(shape, dtype=bool)
    m = np.asarray(x)
    if m.dtype != bool:
        raise ValueError(f"{name} must be a bool array; got dtype {m.dtype}")
    if m.shape != shape:
        raise ValueError(f"{name} must have shape {shape}; got {m.shape}")
    return m


def _as_axis_mask(x, what, shape):
    return None if x is None else _as_mask(x, f"{what}_axis_valid", shape)


def _all_axes(axis_valid):
    """``axis_valid.all(axis=-1)`` of an (n, T, 3) mask, as two ``&`` of its
    axes (a reduction over a last axis of 3 costs numpy ten times more)."""
    return axis_valid[..., 0] & axis_valid[..., 1] & axis_valid[..., 2]


def _combined_masks(x, axis_valid, what, shape):
    """Triad and per-axis masks that agree. Without a triad mask, the triads
    follow from their axes. With both, a triad that the triad mask marks
    invalid while all its axes are valid has its axes marked invalid too;
    the triad mask is then the all-axes reduction."""
    if axis_valid is None:
        return _as_mask(x, f"{what}_valid", shape), None
    derived = _all_axes(axis_valid)
    if x is None:
        return derived, axis_valid
    triad = _as_mask(x, f"{what}_valid", shape)
    axis_valid = axis_valid & (triad | ~derived)[..., None]
    return _all_axes(axis_valid), axis_valid


def _as_pose(pose, n):
    if pose is None:
        return None
    p = np.asarray(pose)
    if p.shape != (n,) or not np.issubdtype(p.dtype, np.integer):
        raise ValueError(f"pose must be an integer array of shape ({n},); "
                         f"got {p.dtype} {p.shape}")
    bad = _first_bad(p < -1)
    if bad is not None:
        raise ValueError(f"pose must be -1 (moving) or a pose index >= 0; "
                         f"pose[{bad[0]}] = {p[bad]}")
    return p.astype(np.int64, copy=False)


#: Median |accel| (m/s²) inside which the readings look like g: a board at
#: rest or moved by hand reads about 9.81 m/s².
G_UNITS_NORM = (0.7, 1.4)
#: |gyro| (rad/s) beyond any MEMS gyroscope's range (≈ 2900 °/s); when a
#: tenth of the readings exceed it they look like °/s.
IMPLAUSIBLE_RATE = 50.0


def _warn_units(accel, gyro, accel_valid, gyro_valid):
    """Warn about the likely unit slips: accelerometers in g, gyroscopes in
    °/s (judged on at most ~4000 evenly spread samples)."""
    step = max(1, accel.shape[0] // 4000)
    with np.errstate(over="ignore"):  # a huge reading's norm is inf: fine here
        a = np.linalg.norm(accel[::step][accel_valid[::step]], axis=-1)
        w = np.linalg.norm(gyro[::step][gyro_valid[::step]], axis=-1)
    if a.size >= 10 and G_UNITS_NORM[0] < np.median(a) < G_UNITS_NORM[1]:
        warnings.warn(f"accel looks like g, not m/s²: the median |reading| is "
                      f"{np.median(a):.3g} where a board at rest or moved by hand reads about "
                      f"9.81 m/s²; multiply the readings by 9.80665", UserWarning, stacklevel=3)
    if w.size >= 10 and np.mean(w > IMPLAUSIBLE_RATE) > 0.1:
        warnings.warn(f"gyro looks like °/s, not rad/s: {np.mean(w > IMPLAUSIBLE_RATE):.0%} of "
                      f"the readings exceed {IMPLAUSIBLE_RATE:g} rad/s (beyond any MEMS "
                      f"gyroscope's range); multiply the readings by π/180 (np.deg2rad)",
                      UserWarning, stacklevel=3)


def _check_truth(truth, n, K, G):
    if truth is None:
        return None
    if not isinstance(truth, Truth):
        raise ValueError(f"truth must be a Truth or None; got {type(truth).__name__}")
    expected = {"positions": (K, 3), "accel_gain": (K, 3, 3), "accel_bias": (K, 3),
                "gyro_gain": (G, 3, 3), "gyro_bias": (G, 3), "s": (n, 3), "w": (n, 3),
                "dw": (n, 3), "accel_std": (K,), "gyro_std": (G,), "pose": (n,)}
    if truth.readout_offset is not None:
        expected.update(readout_offset=(n, K), readout_phase=(K,), beat_frequency=(K,))
    if truth.axis_offsets is not None:
        expected.update(axis_offsets=(K, 3, 3))
    for field, shape in expected.items():
        got = np.shape(getattr(truth, field))
        if got != shape:
            raise ValueError(f"truth.{field} must have shape {shape}; got {got}")
    return truth


#: A reading's instant must lie within this many seconds of its frame's time
#: (or within ten median sample intervals, whichever is larger): further off,
#: the instants are in another unit (ms or ns passed as s) or on another clock.
READING_TIME_SPAN = 1.0


def _as_reading_time(x, t, shape):
    """``reading_time`` checked: finite, shape (n, K), seconds on the clock of
    ``time`` (near each frame's time)."""
    if x is None:
        return None
    rt = _as_float_array(x, "reading_time", shape)
    bad = _first_bad(~np.isfinite(rt))
    if bad is not None:
        raise ValueError(f"reading_time must be finite; reading_time[{_fmt_index(bad)}] = "
                         f"{rt[bad]}; give a missing reading the frame's time")
    span = READING_TIME_SPAN
    if t.shape[0] > 1:
        span = max(span, 10.0 * float(np.median(np.diff(t))))
    bad = _first_bad(np.abs(rt - t[:, None]) > span)
    if bad is not None:
        raise ValueError(f"reading_time must be in seconds on the clock of time, within "
                         f"{span:.3g} s of each frame's time; reading_time[{_fmt_index(bad)}] = "
                         f"{rt[bad]:.9g} s but time[{bad[0]}] = {t[bad[0]]:.9g} s: convert ns "
                         f"or ms to s, or shift both to one clock")
    return rt


def _take_rows(mask, index):
    return None if mask is None else mask[index]


def _take_cols(mask, index):
    return None if mask is None else mask[:, index]


class ArrayLog:
    """Readings of every sensor of a board over time.

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times, s, strictly increasing.
    accel : array_like, shape (n, K, 3)
        Specific force, m/s², board frame.
    gyro : array_like, shape (n, G, 3)
        Angular velocity, rad/s, board frame.
    board : Board, keyword-only
    accel_valid : array_like of bool, shape (n, K), optional
        False where a reading is missing or saturated (it may then hold NaN).
        Default: all True.
    gyro_valid : array_like of bool, shape (n, G), optional
    accel_axis_valid : array_like of bool, shape (n, K, 3), optional
        Per-axis validity: False where one axis of a reading is missing or
        saturated while the other axes of the triad hold valid readings.
        When given, ``accel_valid`` becomes ``accel_axis_valid.all(axis=-1)``,
        so a consumer of the triad masks sees a triad with any axis at the
        rail as invalid. If ``accel_valid`` is given too, a triad it marks
        invalid whose axes are all valid gets all its axes marked invalid.
        None: not known per axis (the attribute stays None).
    gyro_axis_valid : array_like of bool, shape (n, G, 3), optional
        The same for the gyroscopes.
    reading_time : array_like, shape (n, K), optional
        The instant each IMU's reading of a frame was taken, s, on the clock
        of ``time`` (a ROS 2 header stamp of that IMU's message, say): IMU
        ``k`` is accelerometer triad ``k`` and its gyroscope (the board's
        ``gyro_imu``), both read together, so one instant per IMU serves
        boards with fewer gyroscopes than accelerometers; an IMU with two
        gyroscopes reads both at its instant. Finite everywhere (give a
        missing reading its frame's time) and within
        :data:`READING_TIME_SPAN` s (or ten sample intervals) of its frame.
        None: every reading at its frame's time (the attribute stays None).
    pose : array_like of int, shape (n,), optional
        Static pose labels: -1 while moving, ``p >= 0`` for static pose
        ``p``. None means unknown.
    truth : Truth, optional
        Ground truth (simulated logs).
    metadata : dict, optional
        Free-form, JSON-serialisable.

    Raises
    ------
    ValueError
        Naming the field that is wrong and the first bad index.

    Warns
    -----
    UserWarning
        On a likely unit slip, with the fix: accelerometer readings whose
        median norm is near 1 (g passed as m/s²), or gyroscope readings of
        which more than a tenth exceed 50 rad/s (°/s passed as rad/s).

    Examples
    --------
    >>> import numpy as np
    >>> board = Board.from_positions(np.zeros((2, 3)))
    >>> log = ArrayLog(np.arange(4) / 100.0, np.zeros((4, 2, 3)), np.zeros((4, 2, 3)),
    ...                board=board)
    >>> log.n_samples, log.n_accel, log.n_gyro, round(log.rate, 6)
    (4, 2, 2, 100.0)
    >>> ArrayLog([0.0, 0.02, 0.01, 0.03], np.zeros((4, 2, 3)), np.zeros((4, 2, 3)),
    ...          board=board)
    Traceback (most recent call last):
    ...
    ValueError: time must be strictly increasing; time[2] = 0.01 <= time[1] = 0.02
    """

    def __init__(self, time, accel, gyro, *, board, accel_valid=None, gyro_valid=None,
                 pose=None, truth=None, metadata=None, accel_axis_valid=None,
                 gyro_axis_valid=None, reading_time=None):
        if not isinstance(board, Board):
            raise ValueError(f"board must be a Board; got {type(board).__name__}")
        t = np.asarray(time)
        if t.ndim != 1:
            raise ValueError(f"time must have shape (n,); got {t.shape}")
        n, K, G = t.shape[0], board.n_accel, board.n_gyro
        t = _as_float_array(t, "time", (n,))
        bad = _first_bad(~np.isfinite(t))
        if bad is not None:
            raise ValueError(f"time must be finite; time[{bad[0]}] = {t[bad]}")
        bad = _first_bad(np.diff(t) <= 0)
        if bad is not None:
            i = bad[0] + 1
            raise ValueError(f"time must be strictly increasing; time[{i}] = {t[i]:.6g} "
                             f"<= time[{i - 1}] = {t[i - 1]:.6g}")
        self.time = t
        self.board = board
        self.accel = _as_float_array(accel, "accel", (n, K, 3))
        self.gyro = _as_float_array(gyro, "gyro", (n, G, 3))
        self.accel_valid, self.accel_axis_valid = _combined_masks(
            accel_valid, _as_axis_mask(accel_axis_valid, "accel", (n, K, 3)), "accel", (n, K))
        self.gyro_valid, self.gyro_axis_valid = _combined_masks(
            gyro_valid, _as_axis_mask(gyro_axis_valid, "gyro", (n, G, 3)), "gyro", (n, G))
        for name, y, valid in (("accel", self.accel, self.accel_valid),
                               ("gyro", self.gyro, self.gyro_valid)):
            with np.errstate(over="ignore", invalid="ignore"):  # huge finite values sum to inf
                total = np.add.reduce(y, axis=None)
            if np.isfinite(total):
                continue  # NaN and inf propagate through a sum: all finite
            bad = _first_bad(~np.isfinite(y).all(axis=-1) & valid)
            if bad is not None:
                raise ValueError(f"{name} holds a non-finite reading marked valid at "
                                 f"[sample, sensor] = [{_fmt_index(bad)}]; mark it "
                                 f"invalid in {name}_valid or pass finite values")
        _warn_units(self.accel, self.gyro, self.accel_valid, self.gyro_valid)
        self.reading_time = _as_reading_time(reading_time, t, (n, K))
        self.pose = _as_pose(pose, n)
        self.truth = _check_truth(truth, n, K, G)
        self.metadata = dict(metadata or {})

    # ----------------------------------------------------------------- sizes
    @property
    def n_samples(self):
        """Number of samples n."""
        return self.time.shape[0]

    @property
    def n_accel(self):
        """Number of accelerometer triads K."""
        return self.board.n_accel

    @property
    def n_gyro(self):
        """Number of gyroscope triads G."""
        return self.board.n_gyro

    @property
    def rate(self):
        """Sample rate, Hz: the inverse of the median sample interval."""
        if self.n_samples < 2:
            raise ValueError(f"rate needs at least 2 samples; the log has {self.n_samples}")
        return 1.0 / float(np.median(np.diff(self.time)))

    def reading_ages(self):
        """Age of every IMU's reading at its frame's time, ``time_i −
        reading_time[i, k]``, s, shape (n, K); None without reading times.

        Examples
        --------
        >>> import numpy as np
        >>> board = Board.from_positions(np.zeros((2, 3)))
        >>> log = ArrayLog([0.0, 0.01], np.zeros((2, 2, 3)), np.zeros((2, 2, 3)), board=board,
        ...                reading_time=[[0.0, -0.001], [0.0095, 0.01]])
        >>> (log.reading_ages() * 1e3).round(3).tolist()
        [[0.0, 1.0], [0.5, 0.0]]
        """
        if self.reading_time is None:
            return None
        return self.time[:, None] - self.reading_time

    def __len__(self):
        return self.n_samples

    def __repr__(self):
        span = (f", {self.time[0]:.3f}..{self.time[-1]:.3f} s" if self.n_samples else "")
        return (f"ArrayLog({self.board.name}, n_samples={self.n_samples}, "
                f"n_accel={self.n_accel}, n_gyro={self.n_gyro}{span})")

    # ------------------------------------------------------------- streaming
    def samples(self):
        """Yield the log sample by sample (what a streaming filter consumes).

        Yields
        ------
        Sample
            Views into the log's arrays, not copies.

        Examples
        --------
        >>> import numpy as np
        >>> board = Board.from_positions(np.zeros((1, 3)))
        >>> log = ArrayLog([0.0, 0.01], np.ones((2, 1, 3)), np.zeros((2, 1, 3)), board=board)
        >>> [s.time for s in log]
        [0.0, 0.01]
        """
        rt = self.reading_time
        for i in range(self.n_samples):
            yield Sample(float(self.time[i]), self.accel[i], self.gyro[i],
                         self.accel_valid[i], self.gyro_valid[i],
                         None if rt is None else rt[i])

    def __iter__(self):
        return self.samples()

    # -------------------------------------------------------------- subsets
    def _replace(self, **changes):
        fields = dict(time=self.time, accel=self.accel, gyro=self.gyro, board=self.board,
                      accel_valid=self.accel_valid, gyro_valid=self.gyro_valid,
                      pose=self.pose, truth=self.truth, metadata=self.metadata,
                      accel_axis_valid=self.accel_axis_valid,
                      gyro_axis_valid=self.gyro_axis_valid, reading_time=self.reading_time)
        for what in ("accel", "gyro"):
            # an unchanged triad mask follows from the per-axis one; a changed
            # one is combined with it by the constructor
            if getattr(self, f"{what}_axis_valid") is not None and f"{what}_valid" not in changes:
                changes[f"{what}_valid"] = None
        fields.update(changes)
        t, a, g = fields.pop("time"), fields.pop("accel"), fields.pop("gyro")
        return ArrayLog(t, a, g, **fields)

    def _take(self, index):
        return self._replace(
            time=self.time[index], accel=self.accel[index], gyro=self.gyro[index],
            accel_valid=self.accel_valid[index], gyro_valid=self.gyro_valid[index],
            accel_axis_valid=_take_rows(self.accel_axis_valid, index),
            gyro_axis_valid=_take_rows(self.gyro_axis_valid, index),
            reading_time=_take_rows(self.reading_time, index),
            pose=None if self.pose is None else self.pose[index],
            truth=None if self.truth is None else self.truth._take_samples(index))

    def slice_samples(self, start, stop):
        """Samples ``start <= i < stop`` (Python slice semantics, negatives allowed).

        Returns
        -------
        ArrayLog
            Sharing memory with this log.
        """
        return self._take(slice(start, stop))

    def slice_time(self, t0, t1):
        """Samples with ``t0 <= time < t1`` (s); None means unbounded.

        Examples
        --------
        >>> import numpy as np
        >>> board = Board.from_positions(np.zeros((1, 3)))
        >>> log = ArrayLog(np.arange(10) * 0.1, np.zeros((10, 1, 3)), np.zeros((10, 1, 3)),
        ...                board=board)
        >>> log.slice_time(0.25, 0.55).time.round(2).tolist()
        [0.3, 0.4, 0.5]
        """
        lo = 0 if t0 is None else int(np.searchsorted(self.time, t0, side="left"))
        hi = self.n_samples if t1 is None else int(np.searchsorted(self.time, t1, side="left"))
        return self._take(slice(lo, max(lo, hi)))

    def select_imus(self, indices):
        """Keep some IMUs (their accelerometers and gyroscopes), in the given order.

        Truth stays consistent: positions and intrinsics are subset, and
        ``truth.s`` is moved to the new triad 0 through Eq. 1.

        Parameters
        ----------
        indices : array_like of int, shape (m,)

        Returns
        -------
        ArrayLog

        Examples
        --------
        >>> from imuarray.datasets import mimu4444, simulate
        >>> log = simulate(mimu4444(), duration=0.1, rate=100.0, seed=1, n_poses=0)
        >>> log.select_imus([5, 0]).accel.shape
        (10, 2, 3)
        """
        board, gyro_index = self.board.select(indices)
        accel_index = np.asarray(indices, dtype=np.int64).reshape(-1) % self.n_accel
        truth = None if self.truth is None else self.truth._select(accel_index, gyro_index)
        return self._replace(
            board=board, accel=self.accel[:, accel_index], gyro=self.gyro[:, gyro_index],
            accel_valid=self.accel_valid[:, accel_index],
            gyro_valid=self.gyro_valid[:, gyro_index],
            accel_axis_valid=_take_cols(self.accel_axis_valid, accel_index),
            gyro_axis_valid=_take_cols(self.gyro_axis_valid, gyro_index),
            reading_time=_take_cols(self.reading_time, accel_index), truth=truth)

    def with_reading_time(self, reading_time):
        """The same log with other reading instants (see the class), or
        None to drop them.

        Parameters
        ----------
        reading_time : array_like, shape (n, K), or None — s
        """
        return self._replace(reading_time=reading_time)

    def with_readings(self, accel=None, gyro=None):
        """The same log with other readings (None keeps them), e.g. corrected
        for a term the model holds; masks, times and the rest are kept.

        Parameters
        ----------
        accel : array_like, shape (n, K, 3), optional — m/s²
        gyro : array_like, shape (n, G, 3), optional — rad/s
        """
        return self._replace(accel=self.accel if accel is None else accel,
                             gyro=self.gyro if gyro is None else gyro)

    def with_board(self, board):
        """The same log described by another board of as many IMUs and
        gyroscopes (e.g. with measured per-axis sensing points,
        :meth:`~imuarray.datasets.Board.with_axis_offsets`).

        Parameters
        ----------
        board : imuarray.datasets.Board
        """
        return self._replace(board=board)

    def with_pose(self, pose):
        """The same log with other pose labels (e.g. from :func:`segment_static`).

        Parameters
        ----------
        pose : array_like of int, shape (n,), or None
        """
        return self._replace(pose=pose)
