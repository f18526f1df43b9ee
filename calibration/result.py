"""What a calibration returns: :class:`Calibration`, its :class:`Excitation`
report, the file format and the errors of the calibration layer.

A :class:`Calibration` holds numbers only (SI units, board frame, positions
relative to the reference triad); it computes nothing but its summary, its
file and the corrected log of :meth:`Calibration.apply`. The file format is
described in :mod:`imuarray.calibration.schema`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from imuarray import __version__
from imuarray._atomic import atomic_write
from imuarray._plain import plain
from imuarray.calibration import schema
from imuarray.calibration._summary import summary_lines
from imuarray.calibration.reading_times import ages_source, known_age_readings, known_ages
from imuarray.calibration.schema import SCHEMA_VERSION
from imuarray.calibration.timing import TimingEstimate, timed_readings
from imuarray.calibration.axis_points import readings_without_offsets
from imuarray.errors import CalibrationError, ImuArrayError, SchemaError  # noqa: F401
from imuarray.fusion._checks import nonnegative
from imuarray.fusion.model import remove_intrinsics

__all__ = ["SCHEMA_VERSION", "SchemaError", "CalibrationError", "Excitation",
           "Calibration"]

log = logging.getLogger(__name__)

#: The models a calibration can be of: positions only, or with intrinsics.
MODELS = ("positions", "full")

def _frozen_array(value, name, shape, *, optional=False):
    """A read-only float64 copy of ``value`` with the given shape."""
    if value is None:
        if optional:
            return None
        raise ValueError(f"{name} is required; got None")
    a = np.array(value, dtype=float)  # a copy: the result never aliases the caller's
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}; got {a.shape}")
    a.setflags(write=False)
    return a


def _values_equal(a, b):
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if a is None or b is None:
            return False
        return np.array_equal(a, b, equal_nan=True)
    return a == b


def _dataclass_equal(a, b):
    return all(_values_equal(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))


# ---------------------------------------------------------------------------
# Excitation
# ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Excitation:
    """How well the motion of a log determines every position coordinate.

    Parameters
    ----------
    predicted_std : array_like, shape (K, 3)
        Cramér–Rao σ of every position coordinate (x, y, z of IMU k), m,
        board frame; zero for the reference triad.
    weak : list of str
        Human-readable weak directions, e.g. ``"IMU 3 z"``; empty when every
        coordinate is determined to within ``threshold``.
    threshold : float
        The σ (m) above which a coordinate counts as weak.
    ok : bool
        True when the motion excites every position coordinate.

    Examples
    --------
    >>> import numpy as np
    >>> e = Excitation(np.array([[0, 0, 0], [2e-6, 3e-6, 4e-4]]), ["IMU 1 z"], 1e-4, False)
    >>> print(e.summary())
    excitation weak: 1 of 6 position coordinates have a predicted σ above 100 µm: IMU 1 z (largest σ 400 µm at index 1 z)
    """

    predicted_std: np.ndarray
    weak: list
    threshold: float
    ok: bool

    def __post_init__(self):
        p = np.asarray(self.predicted_std)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"predicted_std must have shape (K, 3) in metres; got {p.shape}")
        p = _frozen_array(p, "predicted_std", p.shape)
        if isinstance(self.weak, str) or not all(isinstance(w, str) for w in self.weak):
            raise ValueError("weak must be a list of str such as ['IMU 3 z']")
        object.__setattr__(self, "predicted_std", p)
        object.__setattr__(self, "weak", list(self.weak))
        object.__setattr__(self, "threshold", float(self.threshold))
        object.__setattr__(self, "ok", bool(self.ok))

    def summary(self):
        """One line: ok or weak, the weak directions and the largest σ.

        Returns
        -------
        str
        """
        p = self.predicted_std
        if p.size:
            k, axis = np.unravel_index(int(np.nanargmax(p)), p.shape)
            worst = f"largest σ {p[k, axis] * 1e6:.3g} µm at index {k} {'xyz'[axis]}"
        else:
            worst = "no positions"
        if self.ok and not self.weak:
            return (f"excitation ok: every position coordinate has a predicted σ within "
                    f"{self.threshold * 1e6:.3g} µm ({worst})")
        state = "ok" if self.ok else "weak"
        return (f"excitation {state}: {len(self.weak)} of {p.size} position coordinates have "
                f"a predicted σ above {self.threshold * 1e6:.3g} µm: "
                f"{', '.join(self.weak) or '(none listed)'} ({worst})")

    def __eq__(self, other):
        if not isinstance(other, Excitation):
            return NotImplemented
        return _dataclass_equal(self, other)

    __hash__ = None


# ---------------------------------------------------------------------------
# Calibration
# ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Calibration:
    """The result of a batch calibration of an inertial sensor array.

    All arrays are read-only float64 copies; every vector is in the board
    frame; positions are relative to the reference triad.

    Parameters
    ----------
    model : {"positions", "full"}
        The unknowns: positions only, or positions and intrinsics.
    method : str
        The estimator, e.g. ``"gauss-newton"`` or ``"alternating"``.
    reference : int
        Index of the accelerometer triad fixed at the origin (the gauge).
    positions : array_like, shape (K, 3)
        Accelerometer triad positions, m, relative to the reference triad
        (``positions[reference]`` is exactly zero).
    position_cov : array_like, shape (K, 3, 3)
        Marginal covariance of every position, m² (the reference block is
        zero); which σ it is says ``sigma``.
    accel_std : array_like, shape (K,)
        Accelerometer white-noise std per sample used by the fit, m/s².
    gyro_std : array_like, shape (G,)
        Gyroscope white-noise std per sample used by the fit, rad/s.
    sigma : str
        Which σ the covariances report, e.g. ``"white-noise CRB"`` or
        ``"sandwich (misfit-corrected)"``.
    iterations : int
    converged : bool
    cost_history : sequence of float
        Cost after each iteration (stored as a tuple).
    residual_rms_accel : array_like, shape (K,)
        RMS of the accelerometer residuals per triad, m/s².
    residual_rms_gyro : array_like, shape (G,)
        RMS of the gyroscope residuals per triad, rad/s.
    excitation : Excitation
        ``predicted_std`` of shape (K, 3).
    nominal_positions : array_like, shape (K, 3), or None
        Nominal (design) positions, m, relative to the nominal reference.
    accel_gain, accel_gain_std : array_like, shape (K, 3, 3), or None
        Gain/misalignment ``T`` of every accelerometer (``y = T u + b``,
        dimensionless) and its std.
    accel_bias, accel_bias_std : array_like, shape (K, 3), or None
        Accelerometer bias ``b`` and its std, m/s².
    gyro_gain, gyro_gain_std : array_like, shape (G, 3, 3), or None
    gyro_bias, gyro_bias_std : array_like, shape (G, 3), or None
        Gyroscope bias and its std, rad/s.
    board_name : str
    n_dynamic : int
        Number of dynamic samples used.
    n_poses : int
        Number of static poses used.
    metadata : dict
        Free-form: str keys; values str, numbers, bools, None, lists and
        dicts. Numpy arrays and scalars are turned into lists and Python
        numbers here, so that what is held is what a file gives back.
    timing : TimingEstimate, optional
        Per-chip read-out timing (phase and beat frequency of each chip's
        sawtooth, the accelerometer lag ``c``, with σ) when the calibration
        estimated it (:func:`~imuarray.calibration.calibrate`, ``timing=``);
        None otherwise.
    axis_offsets : array_like, shape (K, 3, 3), optional
        The per-axis sensing-point offsets the calibration used (from the
        board, :attr:`imuarray.datasets.Board.axis_offsets`), m, board frame,
        ``[triad, board axis, xyz]``, relative to each triad's position:
        board axis ``a`` of triad ``k`` senses at ``positions[k] +
        axis_offsets[k, a]``, and the positions are then each triad's
        reference point. None: one sensing point per triad.
    axis_offset_std : array_like, shape (K, 3, 3), optional
        Standard deviation of every entry of ``axis_offsets``, m; None when
        not known. Needs ``axis_offsets``.

    Raises
    ------
    ValueError
        Naming the field of a wrong shape, type or value.

    Examples
    --------
    Three IMUs, positions model, by hand:

    >>> import numpy as np
    >>> K = G = 3
    >>> cov = np.zeros((K, 3, 3)); cov[1:] = (2e-6) ** 2 * np.eye(3)
    >>> cal = Calibration(
    ...     model="positions", method="gauss-newton", reference=0,
    ...     positions=[[0, 0, 0], [0.0063, 0, 0], [0, 0.0063, 1e-5]],
    ...     position_cov=cov, accel_std=np.full(K, 0.04), gyro_std=np.full(G, 0.001),
    ...     sigma="white-noise CRB", iterations=4, converged=True,
    ...     cost_history=(10.0, 1.2, 1.0, 1.0),
    ...     residual_rms_accel=np.full(K, 0.04), residual_rms_gyro=np.full(G, 0.001),
    ...     excitation=Excitation(np.sqrt(np.diagonal(cov, axis1=1, axis2=2)), [], 1e-4, True),
    ...     nominal_positions=[[0, 0, 0], [0.0063, 0, 0], [0, 0.0063, 0]])
    >>> cal.n_accel, cal.n_gyro
    (3, 3)
    >>> (cal.deviation[2] * 1e6).round(3).tolist()   # µm
    [0.0, 0.0, 10.0]
    >>> cal.position_std[1].tolist()
    [2e-06, 2e-06, 2e-06]
    >>> print(str(cal).splitlines()[0])
    Calibration: model positions, method gauss-newton, converged after 4 iterations; σ: white-noise CRB

    Save and load give back the same numbers:

    >>> import tempfile, os
    >>> with tempfile.TemporaryDirectory() as d:
    ...     cal.save(os.path.join(d, "cal.yaml"))
    ...     Calibration.load(os.path.join(d, "cal.yaml")) == cal
    True
    """

    model: str
    method: str
    reference: int
    positions: np.ndarray
    position_cov: np.ndarray
    accel_std: np.ndarray
    gyro_std: np.ndarray
    sigma: str
    iterations: int
    converged: bool
    cost_history: tuple
    residual_rms_accel: np.ndarray
    residual_rms_gyro: np.ndarray
    excitation: Excitation
    nominal_positions: np.ndarray | None = None
    accel_gain: np.ndarray | None = None
    accel_gain_std: np.ndarray | None = None
    accel_bias: np.ndarray | None = None
    accel_bias_std: np.ndarray | None = None
    gyro_gain: np.ndarray | None = None
    gyro_gain_std: np.ndarray | None = None
    gyro_bias: np.ndarray | None = None
    gyro_bias_std: np.ndarray | None = None
    board_name: str = "custom"
    n_dynamic: int = 0
    n_poses: int = 0
    metadata: dict = field(default_factory=dict)
    timing: TimingEstimate | None = None
    axis_offsets: np.ndarray | None = None
    axis_offset_std: np.ndarray | None = None

    # ------------------------------------------------------------ validation
    def __post_init__(self):
        set_ = object.__setattr__
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}; got {self.model!r}")
        r = np.asarray(self.positions)
        if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] < 1:
            raise ValueError(f"positions must have shape (K, 3) in metres; got {r.shape}")
        K = r.shape[0]
        g = np.asarray(self.gyro_std)
        if g.ndim != 1:
            raise ValueError(f"gyro_std must have shape (G,) in rad/s; got {g.shape}")
        G = g.shape[0]
        if isinstance(self.reference, bool) or not isinstance(self.reference, (int, np.integer)):
            raise ValueError(f"reference must be an int; got {self.reference!r}")
        if not 0 <= self.reference < K:
            raise ValueError(f"reference={self.reference} is not an IMU index in 0..{K - 1}")
        set_(self, "reference", int(self.reference))
        if self.timing is not None and not isinstance(self.timing, TimingEstimate):
            raise ValueError(f"timing must be a TimingEstimate or None; got "
                             f"{type(self.timing).__name__}")
        for name, shape in (("positions", (K, 3)), ("position_cov", (K, 3, 3)),
                            ("accel_std", (K,)), ("gyro_std", (G,)),
                            ("residual_rms_accel", (K,)), ("residual_rms_gyro", (G,))):
            set_(self, name, _frozen_array(getattr(self, name), name, shape))
        for name, shape in (("nominal_positions", (K, 3)), ("accel_gain", (K, 3, 3)),
                            ("accel_gain_std", (K, 3, 3)), ("accel_bias", (K, 3)),
                            ("accel_bias_std", (K, 3)), ("gyro_gain", (G, 3, 3)),
                            ("gyro_gain_std", (G, 3, 3)), ("gyro_bias", (G, 3)),
                            ("gyro_bias_std", (G, 3)), ("axis_offsets", (K, 3, 3)),
                            ("axis_offset_std", (K, 3, 3))):
            set_(self, name, _frozen_array(getattr(self, name), name, shape, optional=True))
        if self.axis_offsets is None and self.axis_offset_std is not None:
            raise ValueError("axis_offset_std given without axis_offsets; pass the offsets "
                             "too, or neither")
        if self.axis_offsets is not None and not np.all(np.isfinite(self.axis_offsets)):
            raise ValueError("axis_offsets contain NaN or inf; pass finite metres")
        if self.axis_offset_std is not None:
            nonnegative(self.axis_offset_std, "axis_offset_std")
        if not np.all(np.isfinite(self.positions)):
            raise ValueError("positions contain NaN or inf; a calibration holds finite metres")
        if np.any(self.positions[self.reference] != 0):
            raise ValueError(f"positions[reference={self.reference}] must be the origin; got "
                             f"{self.positions[self.reference].tolist()} — pass positions "
                             f"relative to the reference triad")
        if not np.all(np.isfinite(self.position_cov)):
            raise ValueError("position_cov contains NaN or inf")
        nonnegative(np.diagonal(self.position_cov, axis1=1, axis2=2), "position_cov diagonal")
        for name in ("accel_std", "gyro_std", "residual_rms_accel", "residual_rms_gyro"):
            nonnegative(getattr(self, name), name)
        for name in ("method", "sigma", "board_name"):
            if not isinstance(getattr(self, name), str):
                raise ValueError(f"{name} must be a str; got {getattr(self, name)!r}")
        for name in ("iterations", "n_dynamic", "n_poses"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{name} must be an int >= 0; got {v!r}")
            set_(self, name, int(v))
        set_(self, "converged", bool(self.converged))
        set_(self, "cost_history", tuple(float(c) for c in self.cost_history))
        if not isinstance(self.excitation, Excitation):
            raise ValueError(f"excitation must be an Excitation; "
                             f"got {type(self.excitation).__name__}")
        if self.excitation.predicted_std.shape != (K, 3):
            raise ValueError(f"excitation.predicted_std must have shape {(K, 3)}; "
                             f"got {self.excitation.predicted_std.shape}")
        if not isinstance(self.metadata, dict):
            raise ValueError(f"metadata must be a dict; got {type(self.metadata).__name__}")
        set_(self, "metadata", plain(self.metadata, "metadata"))

    # ------------------------------------------------------------ properties
    @property
    def n_accel(self):
        """Number of accelerometer triads K (= number of IMUs)."""
        return self.positions.shape[0]

    @property
    def n_gyro(self):
        """Number of gyroscope triads G."""
        return self.gyro_std.shape[0]

    @property
    def position_std(self):
        """Standard deviation of every position coordinate, shape (K, 3), m:
        the square roots of the diagonals of ``position_cov``."""
        return np.sqrt(np.diagonal(self.position_cov, axis1=1, axis2=2))

    @property
    def deviation(self):
        """``positions − nominal_positions``, shape (K, 3), m; None without a
        nominal layout."""
        if self.nominal_positions is None:
            return None
        return self.positions - self.nominal_positions

    def __eq__(self, other):
        if not isinstance(other, Calibration):
            return NotImplemented
        return _dataclass_equal(self, other)

    __hash__ = None

    def __repr__(self):
        return (f"Calibration(model={self.model!r}, method={self.method!r}, "
                f"board_name={self.board_name!r}, n_accel={self.n_accel}, "
                f"n_gyro={self.n_gyro}, converged={self.converged})")

    # ------------------------------------------------------------- summary
    def __str__(self):
        """The summary table (:func:`imuarray.calibration._summary.summary_lines`);
        its timing block says where the read-out ages came from."""
        return "\n".join(summary_lines(self, ages_source(self)))

    # ------------------------------------------------------------ the file
    def to_dict(self):
        """The file content as plain Python (what :meth:`save` writes).

        Returns
        -------
        dict
            JSON- and YAML-serialisable; floats are Python floats.
        """
        return schema.to_dict(self)

    def save(self, path, *, overwrite=False):
        """Write the calibration to a YAML or JSON file, atomically.

        The content goes to a temporary file in the target directory, is
        flushed to disk (``fsync``) and then renamed onto ``path``: a reader
        never sees a half-written file, and an interrupted save leaves
        whatever was there before.

        Parameters
        ----------
        path : str or os.PathLike
            ``.yaml`` / ``.yml`` for YAML, ``.json`` for JSON.
        overwrite : bool, keyword-only
            Replace an existing file. Default False.

        Raises
        ------
        ValueError
            The extension is none of ``.yaml``, ``.yml``, ``.json``; or the
            metadata is not serialisable.
        FileExistsError
            ``path`` exists and ``overwrite`` is False.
        FileNotFoundError
            The directory of ``path`` does not exist.
        """
        path = Path(path)
        fmt = schema.format_of(path)
        text = schema.dump(self.to_dict(), fmt, self.reference)
        atomic_write(path, text, overwrite=overwrite)
        log.info("wrote calibration to %s", path)

    @classmethod
    def from_dict(cls, d, *, source="calibration"):
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        d : dict
        source : str, keyword-only
            Named in error messages (the file name).

        Raises
        ------
        SchemaError
            Naming the missing or ill-typed field, or the schema version.
        """
        return _from_dict(cls, d, source)

    @classmethod
    def load(cls, path):
        """Read a calibration written by :meth:`save`.

        Parameters
        ----------
        path : str or os.PathLike
            JSON if it ends in ``.json``, otherwise YAML.

        Returns
        -------
        Calibration
            Equal, array for array, to the one saved.

        Raises
        ------
        FileNotFoundError
            No such file.
        SchemaError
            Not YAML/JSON, written by a newer imuarray, or with missing or
            ill-typed fields (the message names them).
        """
        path = Path(path)
        d = schema.parse(path, path.read_bytes())
        return _from_dict(cls, d, str(path))

    # --------------------------------------------------------------- apply
    def apply(self, log_):
        """Correct a log's readings with the estimated intrinsics and attach
        the calibrated positions.

        Accelerometers: ``u = T⁻¹ (y − b)`` with ``accel_gain``/``accel_bias``
        (identity/zero where the calibration has none); gyroscopes the same
        with ``gyro_gain``/``gyro_bias``. Readings marked invalid are left as
        they were (they may hold NaN) and stay marked invalid. With read-out
        timing (``timing`` not None) the raw readings are first brought to
        each sample's instant, first order (the timing terms of the
        per-sample motion subtracted), at the ages ``calibrate`` used: a log
        that carries its readings' own instants (``log_.reading_time``,
        :func:`~imuarray.calibration.reading_times.known_ages`) gives them,
        and the readings are brought to each frame's time
        (:func:`~imuarray.calibration.reading_times.known_age_readings`);
        otherwise the fitted sawtooth gives them
        (:func:`~imuarray.calibration.timing.timed_readings`), whose phases
        belong to the recording the timing was estimated on.
        ``metadata["calibration"]["timing_ages"]`` says which (None without
        timing). The returned log keeps the reading instants only where the
        readings were not brought to the frame's time (no timing).

        The returned log's board keeps the input board's name, axis maps
        and gyroscope-to-IMU map; its ``positions`` are the calibrated ones
        shifted by the input board's position of the reference triad,
        ``positions + log.board.positions[reference]``: the origin of the
        board frame stays where the board's nominal layout puts it, and the
        reference triad stays at its nominal place (the calibration cannot
        tell where it really is). Where the calibration used per-axis
        sensing points (``axis_offsets``), what they add is removed from the
        accelerometer readings at each sample's ML motion (with the timing's
        terms where there is timing), so that every triad reads at its one
        point: the returned board has no per-axis offsets.
        ``metadata["calibration"]`` says what was applied. Time, pose labels and truth are kept; the truth, if any,
        still describes the raw sensors (its intrinsics are those of the
        readings before correction).

        Parameters
        ----------
        log_ : imuarray.datasets.ArrayLog
            ``n_accel`` must equal K, ``n_gyro`` must equal G.

        Returns
        -------
        imuarray.datasets.ArrayLog
            New arrays; the input log is not changed.

        Raises
        ------
        ValueError
            The log has another number of accelerometer or gyroscope triads.
        """
        # imported here so that reading a calibration file does not need the
        # datasets layer (file readers and their dependencies)
        from imuarray.datasets import ArrayLog, Board

        if not isinstance(log_, ArrayLog):
            raise ValueError(f"apply needs an ArrayLog; got {type(log_).__name__}")
        for what, here, there in (("accelerometer", self.n_accel, log_.n_accel),
                                  ("gyroscope", self.n_gyro, log_.n_gyro)):
            if here != there:
                raise ValueError(
                    f"the calibration has {here} {what} triads but the log has {there}; "
                    f"apply it to a log of the board it was estimated on "
                    f"(board {self.board_name!r})")
        if self.board_name not in ("custom", log_.board.name):
            log.warning("applying a calibration of board %r to a log of board %r",
                        self.board_name, log_.board.name)
        raw_a, raw_g = log_.accel, log_.gyro
        timing_ages = None
        if self.timing is not None:  # readings brought to each sample's instant first
            ages = known_ages(log_)
            if ages is None:
                timing_ages = "sawtooth"
                raw_a, raw_g = timed_readings(log_, self)
            else:
                timing_ages = "reading_time"
                raw_a, raw_g = known_age_readings(log_, self, ages)
        elif self.axis_offsets is not None:
            raw_a = readings_without_offsets(log_, self)
        accel = _correct(raw_a, log_.accel_valid, self.accel_gain, self.accel_bias)
        gyro = _correct(raw_g, log_.gyro_valid, self.gyro_gain, self.gyro_bias)
        b = log_.board
        origin = b.positions[self.reference]
        board = Board(b.name, self.positions + origin, b.C_board_accel, b.C_board_gyro,
                      b.gyro_imu)
        meta = dict(log_.metadata)
        meta["calibration"] = {
            "schema_version": SCHEMA_VERSION,
            "library_version": __version__,
            "board_name": self.board_name,
            "model": self.model,
            "method": self.method,
            "sigma": self.sigma,
            "converged": self.converged,
            "reference": self.reference,
            "accel_corrected": self.accel_gain is not None or self.accel_bias is not None,
            "gyro_corrected": self.gyro_gain is not None or self.gyro_bias is not None,
            "timing": None if self.timing is None else self.timing.to_dict(),
            "timing_ages": timing_ages,
            "axis_offsets": None if self.axis_offsets is None else
            "their terms removed from the accelerometer readings at each sample's motion",
            "correction": "u = T^-1 (y - b) per triad; identity/zero where not estimated",
            "positions": "calibrated, board frame, shifted by the board's nominal position "
                         f"of the reference IMU {self.reference}",
            "reference_origin_m": origin.tolist(),
        }
        return ArrayLog(log_.time.copy(), accel, gyro, board=board,
                        accel_valid=log_.accel_valid.copy(),
                        gyro_valid=log_.gyro_valid.copy(),
                        pose=None if log_.pose is None else log_.pose.copy(),
                        truth=log_.truth, metadata=meta,
                        reading_time=None if self.timing is not None or log_.reading_time
                        is None else log_.reading_time.copy())


# ---------------------------------------------------------------------------
# helpers: correction, reading
# ---------------------------------------------------------------------------

def _correct(y, valid, gain, bias):
    """``T⁻¹ (y − b)`` where valid; invalid readings returned unchanged."""
    if gain is None and bias is None:
        return np.array(y, dtype=float)
    filled = np.where(valid[..., None], y, 0.0)  # no NaN into the solve
    u = remove_intrinsics(filled, gain, bias)
    return np.where(valid[..., None], u, y)


def _from_dict(cls, d, source):
    kw = schema.fields_from_dict(d, source)
    kw["excitation"] = Excitation(*kw["excitation"])
    try:
        return cls(**kw)
    except ValueError as exc:
        raise SchemaError(f"{source}: inconsistent content: {exc}") from None
