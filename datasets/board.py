"""Boards: where the sensors of an inertial sensor array sit and how their
axes map into the board frame.

A board carries ``K`` IMUs; IMU ``k`` has one accelerometer triad (index
``k``) and the board has ``G`` gyroscope triads, gyroscope ``g`` belonging to
IMU ``gyro_imu[g]``. Readings of an :class:`~imuarray.datasets.ArrayLog` are
always in the board frame; the rotations ``C_board_accel`` and
``C_board_gyro`` (``board = C · sensor``) are what a loader applies to the raw
sensor-frame readings, and what an exporter to per-sensor frames undoes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from imuarray.datasets.imu_spec import ImuSpec

__all__ = ["Board", "mimu4444", "MIMU4444_C_BOTTOM", "MIMU4444_CORNERS", "MAX_AXIS_OFFSET"]

#: Axis map of the bottom-side IMUs of the MIMU4444 (board = C · sensor),
#: the same for accelerometer and gyroscope.
MIMU4444_C_BOTTOM = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

#: The 8 corner IMUs streamed in the real recordings, 0-based in the 32-IMU
#: numbering, in the order of ``IMU_positions.csv``.
MIMU4444_CORNERS = (2, 3, 4, 5, 26, 27, 28, 29)

#: Largest distance of an axis's sensing point from its triad's position, m:
#: beyond it the offset is not a chip's proof-mass geometry.
MAX_AXIS_OFFSET = 0.01


def _rotation_stack(C, count, what):
    C = np.asarray(C, dtype=float)
    if count == 0 and C.size == 0:
        C = C.reshape(0, 3, 3)  # e.g. [] from JSON: a board without gyroscopes
    if C.shape != (count, 3, 3):
        raise ValueError(f"{what} must have shape ({count}, 3, 3); got {C.shape}")
    err = np.abs(C @ np.swapaxes(C, -1, -2) - np.eye(3)).max(axis=(-1, -2))
    bad = np.flatnonzero(err > 1e-9)
    if bad.size:
        raise ValueError(
            f"{what}[{bad[0]}] is not orthonormal (|C Cᵀ − I| = {err[bad[0]]:.3g})")
    return C


def _axis_offset_arrays(offsets, std, K):
    """``(offsets, std)`` as float arrays of shape (K, 3, 3), checked; None
    stays None."""
    if offsets is None:
        if std is not None:
            raise ValueError("axis_offset_std given without axis_offsets; pass the offsets "
                             "too, or neither")
        return None, None
    d = np.array(offsets, dtype=float)
    if d.shape != (K, 3, 3):
        raise ValueError(f"axis_offsets must have shape ({K}, 3, 3) in metres "
                         f"[triad, board axis, xyz]; got {d.shape}")
    if not np.all(np.isfinite(d)):
        k = int(np.flatnonzero(~np.isfinite(d).all(axis=(1, 2)))[0])
        raise ValueError(f"axis_offsets[{k}] contains NaN or inf; pass finite metres")
    norm = np.linalg.norm(d, axis=-1)
    if norm.max() > MAX_AXIS_OFFSET:
        k, a = np.unravel_index(int(np.argmax(norm)), norm.shape)
        raise ValueError(f"axis_offsets[{k}, {a}] is {norm[k, a] * 1e3:.4g} mm from the "
                         f"triad's position, beyond {MAX_AXIS_OFFSET * 1e3:g} mm: not a "
                         f"chip's sensing point; pass offsets in metres")
    if std is None:
        return d, None
    s = np.array(std, dtype=float)
    if s.shape != (K, 3, 3):
        raise ValueError(f"axis_offset_std must have the shape of axis_offsets ({K}, 3, 3), "
                         f"m; got {s.shape}")
    bad = ~(np.isfinite(s) & (s >= 0))
    if bad.any():
        k, a, i = np.argwhere(bad)[0]
        raise ValueError(f"axis_offset_std[{k}, {a}, {i}] = {float(s[k, a, i])!r}; a σ is "
                         f"finite and >= 0 (m)")
    return d, s


@dataclass(frozen=True, eq=False)
class Board:
    """Geometry of an inertial sensor array.

    Parameters
    ----------
    name : str
        Human-readable name, stored in files.
    positions : array_like, shape (K, 3)
        Nominal accelerometer triad positions, m, board frame.
    C_board_accel : array_like, shape (K, 3, 3)
        Rotation of each accelerometer's axes into the board frame
        (``u_board = C · u_sensor``).
    C_board_gyro : array_like, shape (G, 3, 3)
        The same for each gyroscope triad.
    gyro_imu : array_like of int, shape (G,)
        Index of the IMU (= accelerometer triad) each gyroscope belongs to.
    imus : sequence of ImuSpec, length K, optional
        Name, ROS topic, noise densities and ranges of every IMU, as a board
        file (:meth:`load`) gives them; None when unknown.
    axis_offsets : array_like, shape (K, 3, 3), optional
        Per-axis sensing points of the accelerometers, m, board frame,
        ``[triad, board axis, xyz]``: board axis ``a`` of triad ``k`` senses
        the specific force at ``positions[k] + axis_offsets[k, a]`` (the
        accelerometer size effect: P. G. Savage, "Strapdown Analytics",
        Strapdown Associates, 2000; the model is
        :func:`imuarray.fusion.model.axis_offset_accel`). A common offset of
        one axis over all triads is not observable (it is that axis's
        per-sample specific force), so the values are relative to one
        triad: by convention the first, whose offsets are zero (not
        enforced; a :meth:`select` that drops it keeps the others as they
        are). Each offset is at most :data:`MAX_AXIS_OFFSET` long. None: one
        sensing point per triad.
    axis_offset_std : array_like, shape (K, 3, 3), optional
        Standard deviation of every entry of ``axis_offsets``, m (finite,
        >= 0); None when not known. Needs ``axis_offsets``.

    Raises
    ------
    ValueError
        Naming the field of a wrong shape or value.

    Examples
    --------
    >>> b = Board.from_positions([[0.0, 0, 0], [0.01, 0, 0]])
    >>> b.n_accel, b.n_gyro, b.name
    (2, 2, 'custom')
    """

    name: str
    positions: np.ndarray
    C_board_accel: np.ndarray
    C_board_gyro: np.ndarray
    gyro_imu: np.ndarray
    imus: tuple | None = None
    axis_offsets: np.ndarray | None = None
    axis_offset_std: np.ndarray | None = None

    def __post_init__(self):
        r = np.asarray(self.positions, dtype=float)
        if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] < 1:
            raise ValueError(f"positions must have shape (K, 3) in metres; got {r.shape}")
        if not np.all(np.isfinite(r)):
            raise ValueError("positions contain NaN or inf; pass finite metres")
        K = r.shape[0]
        gi = np.asarray(self.gyro_imu)
        if gi.ndim != 1 or not np.issubdtype(gi.dtype, np.integer):
            raise ValueError(f"gyro_imu must be a 1-D integer array; got {gi.dtype} {gi.shape}")
        if gi.size and (gi.min() < 0 or gi.max() >= K):
            raise ValueError(f"gyro_imu holds an IMU index outside 0..{K - 1}")
        object.__setattr__(self, "name", str(self.name))
        object.__setattr__(self, "positions", r)
        object.__setattr__(self, "C_board_accel",
                           _rotation_stack(self.C_board_accel, K, "C_board_accel"))
        object.__setattr__(self, "C_board_gyro",
                           _rotation_stack(self.C_board_gyro, gi.size, "C_board_gyro"))
        object.__setattr__(self, "gyro_imu", gi.astype(np.int64))
        if self.imus is not None:
            imus = tuple(s if isinstance(s, ImuSpec) else ImuSpec.from_dict(s)
                         for s in self.imus)
            if len(imus) != K:
                raise ValueError(f"imus must hold one ImuSpec per IMU ({K}); got {len(imus)}")
            names = [s.name for s in imus]
            if len(set(names)) != K:
                raise ValueError(f"IMU names must be unique; got {names}")
            object.__setattr__(self, "imus", imus)
        d, s = _axis_offset_arrays(self.axis_offsets, self.axis_offset_std, K)
        object.__setattr__(self, "axis_offsets", d)
        object.__setattr__(self, "axis_offset_std", s)

    @classmethod
    def load(cls, path):
        """Read a board description file (YAML, see
        :mod:`imuarray.datasets.board_file`)."""
        from imuarray.datasets.board_file import load_board

        return load_board(path)

    def save(self, path, *, overwrite=False):
        """Write this board as a board description file (YAML, see
        :mod:`imuarray.datasets.board_file`); returns the path."""
        from imuarray.datasets.board_file import save_board

        return save_board(self, path, overwrite=overwrite)

    @classmethod
    def from_positions(cls, positions, *, name="custom"):
        """A board with identity axes and one gyroscope per accelerometer.

        Parameters
        ----------
        positions : array_like, shape (K, 3) — m, board frame
        name : str, keyword-only

        Returns
        -------
        Board
        """
        r = np.asarray(positions, dtype=float)
        K = r.shape[0] if r.ndim == 2 else 0
        eye = np.broadcast_to(np.eye(3), (K, 3, 3)).copy()
        return cls(name, r, eye, eye.copy(), np.arange(K))

    @property
    def n_accel(self):
        """Number of accelerometer triads K (= number of IMUs)."""
        return self.positions.shape[0]

    @property
    def n_gyro(self):
        """Number of gyroscope triads G."""
        return self.gyro_imu.shape[0]

    @property
    def has_axis_offsets(self):
        """True when the board gives per-axis sensing points (``axis_offsets``)."""
        return self.axis_offsets is not None

    def with_axis_offsets(self, offsets, std=None):
        """The same board with other per-axis sensing points.

        Parameters
        ----------
        offsets : array_like, shape (K, 3, 3), or None
            m, board frame, ``[triad, board axis, xyz]`` (see the class);
            None removes the offsets and their σ.
        std : array_like, shape (K, 3, 3), optional
            Their standard deviations, m.

        Returns
        -------
        Board
            A new board; this one is not changed.

        Examples
        --------
        The bottom-side chips of the MIMU4444 sense x and y about 0.5 mm
        further along those axes than the top-side ones:

        >>> import numpy as np
        >>> b = mimu4444(corners=True)
        >>> d = np.zeros((8, 3, 3))
        >>> d[1::2, 0, 0] = d[1::2, 1, 1] = 5e-4
        >>> b2 = b.with_axis_offsets(d)
        >>> b2.has_axis_offsets, b.has_axis_offsets, b2.with_axis_offsets(None) == b
        (True, False, True)
        """
        return dataclasses.replace(self, axis_offsets=offsets, axis_offset_std=std)

    def select(self, indices):
        """The board restricted to some IMUs (accelerometers and their gyros).

        The kept IMUs keep their rows of ``axis_offsets`` and
        ``axis_offset_std`` as they are (relative to the triad they were
        given relative to, which may be one that is dropped).

        Parameters
        ----------
        indices : array_like of int, shape (m,)
            IMU indices to keep, in the order wanted.

        Returns
        -------
        board : Board
        gyro_index : ndarray of int, shape (G',)
            Which of the old gyroscope triads the new board keeps, in order.

        Examples
        --------
        >>> b, g = mimu4444().select([3, 2])
        >>> b.n_accel, g.tolist()
        (2, [3, 2])
        """
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size == 0:
            raise ValueError("select needs at least one IMU index")
        if idx.min() < -self.n_accel or idx.max() >= self.n_accel:
            raise ValueError(f"IMU index out of range 0..{self.n_accel - 1}: {idx.tolist()}")
        idx = idx % self.n_accel
        if np.unique(idx).size != idx.size:
            raise ValueError(f"IMU indices repeat: {idx.tolist()}")
        new_of_old = np.full(self.n_accel, -1)
        new_of_old[idx] = np.arange(idx.size)
        # gyros ordered by their new IMU index, stable within one IMU
        keep = np.flatnonzero(new_of_old[self.gyro_imu] >= 0)
        keep = keep[np.argsort(new_of_old[self.gyro_imu[keep]], kind="stable")]
        board = Board(self.name, self.positions[idx], self.C_board_accel[idx],
                      self.C_board_gyro[keep], new_of_old[self.gyro_imu[keep]],
                      None if self.imus is None else tuple(self.imus[i] for i in idx),
                      None if self.axis_offsets is None else self.axis_offsets[idx],
                      None if self.axis_offset_std is None else self.axis_offset_std[idx])
        return board, keep

    def to_dict(self):
        """A JSON-serialisable description (metres, plain lists)."""
        d = {"name": self.name, "positions_m": self.positions.tolist(),
             "C_board_accel": self.C_board_accel.tolist(),
             "C_board_gyro": self.C_board_gyro.tolist(),
             "gyro_imu": self.gyro_imu.tolist()}
        if self.imus is not None:
            d["imus"] = [s.to_dict() for s in self.imus]
        if self.axis_offsets is not None:
            d["axis_offsets_m"] = self.axis_offsets.tolist()
        if self.axis_offset_std is not None:
            d["axis_offset_std_m"] = self.axis_offset_std.tolist()
        return d

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`.

        Examples
        --------
        >>> import json
        >>> b = mimu4444(corners=True)
        >>> Board.from_dict(json.loads(json.dumps(b.to_dict()))) == b
        True
        """
        try:
            return cls(d["name"], d["positions_m"], d["C_board_accel"],
                       d["C_board_gyro"], np.asarray(d["gyro_imu"], dtype=np.int64),
                       d.get("imus"), d.get("axis_offsets_m"), d.get("axis_offset_std_m"))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a board description: missing or bad {exc}") from None

    def __eq__(self, other):
        if not isinstance(other, Board):
            return NotImplemented
        return (self.name == other.name
                and all(np.array_equal(getattr(self, f), getattr(other, f))
                        for f in ("positions", "C_board_accel", "C_board_gyro", "gyro_imu"))
                and self.imus == other.imus
                and all(_optional_equal(getattr(self, f), getattr(other, f))
                        for f in ("axis_offsets", "axis_offset_std")))

    __hash__ = None

    def __repr__(self):
        return f"Board(name={self.name!r}, n_accel={self.n_accel}, n_gyro={self.n_gyro})"


def _optional_equal(a, b):
    if a is None or b is None:
        return a is None and b is None
    return np.array_equal(a, b)


def mimu4444(corners=False, *, measured=False):
    """The MIMU4444 board: 32 MPU-9150 IMUs, a 4 × 4 grid at 6.3 mm pitch
    with one IMU on each side (z = ±1 mm) at every grid point.

    IMU ``i`` (0-based) sits at ``x = (i // 8 − 1.5)·6.3 mm``,
    ``y = [0.5, 1.5, −1.5, −0.5][(i // 2) % 4]·6.3 mm``, ``z = +1 mm`` for
    even ``i`` (top, identity axes) and ``−1 mm`` for odd ``i`` (bottom, axes
    mapped by :data:`MIMU4444_C_BOTTOM`). Every IMU has one gyroscope. The
    layout is read from the board file shipped with the package
    (``boards/mimu4444.yaml``, ``boards/mimu4444-corners.yaml``), which also
    names the IMUs (``imu00`` … ``imu31``) and gives their ranges.

    Parameters
    ----------
    corners : bool
        If True, only the 8 corner IMUs of the real recordings, in the order
        of ``IMU_positions.csv`` (32-IMU indices 2, 3, 4, 5, 26, 27, 28, 29).
    measured : bool, keyword-only
        With ``corners``: the board of the real recordings, whose
        accelerometer axes sense at their measured points
        (:attr:`Board.axis_offsets` with σ, ``boards/mimu4444-corners-measured.yaml``,
        measured over the five shared recordings by
        ``benchmarks/bench_axis_offsets_real.py``); the layout is the
        nominal one. What :func:`~imuarray.datasets.load_mimu4444` gives.

    Returns
    -------
    Board
        ``positions`` shape (32, 3) or (8, 3), m.

    Examples
    --------
    >>> b = mimu4444(corners=True)
    >>> b.name, b.n_accel, b.n_gyro
    ('MIMU4444-corners', 8, 8)
    >>> (b.positions[0] * 1e3).round(2).tolist()
    [-9.45, 9.45, 1.0]
    """
    from imuarray.datasets.board_file import builtin_board

    if measured and not corners:
        raise ValueError("the axis offsets are measured for the 8 corner IMUs of the real "
                         "recordings only: pass corners=True")
    return builtin_board("mimu4444-corners-measured" if measured else
                         "mimu4444-corners" if corners else "mimu4444")
