"""Board description files: one YAML file that says where every IMU of an
array sits, how its axes map into the board frame and which gyroscope
belongs to it, in the style of Kalibr's ``imu.yaml``.

Format (``board_format: 1``, or ``2`` when the file gives per-axis sensing
points)::

    board_format: 1                  # refuse to read a newer one
    name: my-array                   # the board's name
    imu0:                            # one block per IMU, imu0, imu1, ... in order
      name: front_left               # optional, unique (default: the key)
      rostopic: /imu0/data           # optional: its sensor_msgs/msg/Imu topic
      T_b_i:                         # pose of the IMU in the board frame, 4 × 4:
        - [1.0, 0.0, 0.0, 0.0315]    #   rotation C (board = C · sensor, the
        - [0.0, 1.0, 0.0, 0.0]       #   accelerometer's axes) and the nominal
        - [0.0, 0.0, 1.0, 0.0]       #   position in m (last column);
        - [0.0, 0.0, 0.0, 1.0]       #   last row [0, 0, 0, 1]
      gyroscope: 0                   # index of its gyroscope triad; null: none;
                                     # a list when it carries several
      C_b_g: [[...], [...], [...]]   # optional: the gyroscope's axes when they
                                     # differ from T_b_i's rotation (a list of
                                     # 3 × 3 with several gyroscopes)
      accelerometer_noise_density: 2.0e-3   # optional, m/s²/√Hz
      accelerometer_random_walk: 3.0e-4     # optional, m/s³/√Hz
      gyroscope_noise_density: 1.7e-4       # optional, rad/s/√Hz
      gyroscope_random_walk: 2.0e-5         # optional, rad/s²/√Hz
      accelerometer_range: 156.9            # optional, full scale ±, m/s²
      gyroscope_range: 34.9                 # optional, full scale ±, rad/s
      update_rate: 200.0                    # optional, Hz
      accelerometer_axis_offsets:           # format 2, optional: where each board
        - [0.0005, 0.0, 0.0]                #   axis x, y, z (a row each) of the
        - [0.0, 0.0005, 0.0]                #   accelerometer senses, m, board
        - [0.0, 0.0, 0.0]                   #   frame, from the position in T_b_i
      accelerometer_axis_offsets_std:       # format 2, optional: their σ, m
        - [2.0e-5, 2.0e-5, 2.0e-5]
        - [2.0e-5, 2.0e-5, 2.0e-5]
        - [2.0e-5, 2.0e-5, 2.0e-5]

The per-axis sensing points (:attr:`Board.axis_offsets
<imuarray.datasets.Board>`, the accelerometer size effect) are given for
every IMU or for none, and so are their σ, which need the offsets. They are
relative to one triad (by convention imu0, whose offsets are zero): a common
offset of one axis over all IMUs is not observable. A board with them is
written as ``board_format: 2``, one without as ``board_format: 1``, so that
readers of format 1 (which refuse unknown fields) still read every file
without offsets; this imuarray reads both, and refuses the offsets in a file
that says ``board_format: 1``.

Kalibr names transforms ``T_x_y`` (maps coordinates in frame ``y`` to frame
``x``), so ``T_b_i`` takes IMU coordinates to board coordinates; Kalibr's own
``T_i_b`` (its inverse) is accepted instead of ``T_b_i`` when reading. Noise
densities and random walks are continuous-time, as Kalibr states them; the
library's per-sample σ is the density times √(sample rate). The gyroscope
indices over all IMUs must be 0 … G−1, each once. Floats are written with
``repr`` precision, so :func:`load_board` returns a saved board bit for bit.
A file that breaks these rules is refused with a
:class:`~imuarray.errors.SchemaError` naming the IMU and the field.

The built-in boards (:data:`BUILTIN_BOARDS`) ship as such files with the
package (``imuarray/datasets/boards/*.yaml``).
"""

from __future__ import annotations

import functools
import math
import os
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from imuarray._atomic import atomic_write
from imuarray.datasets.board import MAX_AXIS_OFFSET, Board
from imuarray.datasets.imu_spec import SPEC_UNITS, ImuSpec
from imuarray.errors import SchemaError

__all__ = ["BOARD_FORMAT", "BOARD_FORMAT_PLAIN", "BUILTIN_BOARDS", "load_board", "save_board",
           "board_to_yaml", "board_from_yaml", "builtin_board", "resolve_board"]

#: Newest version of the board file format this imuarray reads; it writes
#: this one for a board with per-axis sensing points, else
#: :data:`BOARD_FORMAT_PLAIN`.
BOARD_FORMAT = 2

#: The format of a board without per-axis sensing points (what readers of
#: format 1 read).
BOARD_FORMAT_PLAIN = 1

#: Per-IMU fields that need ``board_format: 2``: file field -> Board attribute.
_AXIS_FIELDS = {
    "accelerometer_axis_offsets": "axis_offsets",
    "accelerometer_axis_offsets_std": "axis_offset_std",
}

#: Names of the boards shipped with the package, for ``--board NAME``.
BUILTIN_BOARDS = ("mimu4444", "mimu4444-corners", "mimu4444-corners-measured")

#: File field -> ImuSpec attribute (Kalibr's names in the file).
_SPEC_FIELDS = {
    "accelerometer_noise_density": "accel_noise_density",
    "accelerometer_random_walk": "accel_random_walk",
    "gyroscope_noise_density": "gyro_noise_density",
    "gyroscope_random_walk": "gyro_random_walk",
    "accelerometer_range": "accel_range",
    "gyroscope_range": "gyro_range",
    "update_rate": "update_rate",
}
_IMU_FIELDS = ("name", "rostopic", "T_b_i", "T_i_b", "gyroscope", "C_b_g", *_SPEC_FIELDS,
               *_AXIS_FIELDS)
_TOP_FIELDS = ("board_format", "name")


# ------------------------------------------------------------------ writing
def _num(v):
    """A float as YAML that PyYAML reads back bit for bit (``1e-05`` would
    come back as a string: YAML 1.1 wants ``1.0e-05``)."""
    text = repr(float(v))
    if "e" in text and "." not in text.split("e")[0]:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


def _row(values):
    return "[" + ", ".join(_num(v) for v in values) + "]"


def _str(s):
    return yaml.safe_dump(s, default_style=None, width=1 << 30).strip().removesuffix("...").strip()


def board_to_yaml(board):
    """The text of ``board``'s description file.

    Parameters
    ----------
    board : Board

    Returns
    -------
    str

    Examples
    --------
    >>> from imuarray.datasets import Board
    >>> text = board_to_yaml(Board.from_positions([[0.0, 0, 0], [0.0315, 0, 0]], name="pair"))
    >>> print("\\n".join(text.splitlines()[10:13]))
    imu1:
      T_b_i:
        - [1.0, 0.0, 0.0, 0.0315]
    """
    lines = ["# imuarray board description: one block per IMU, T_b_i maps IMU axes "
             "to the board frame (positions in m)",
             f"board_format: {BOARD_FORMAT if board.has_axis_offsets else BOARD_FORMAT_PLAIN}",
             f"name: {_str(board.name)}"]
    gyros_of = [np.flatnonzero(board.gyro_imu == k) for k in range(board.n_accel)]
    for k in range(board.n_accel):
        spec = None if board.imus is None else board.imus[k]
        lines.append(f"imu{k}:")
        if spec is not None:
            lines.append(f"  name: {_str(spec.name)}")
            if spec.rostopic is not None:
                lines.append(f"  rostopic: {_str(spec.rostopic)}")
        T = np.eye(4)
        T[:3, :3] = board.C_board_accel[k]
        T[:3, 3] = board.positions[k]
        lines.append("  T_b_i:")
        lines += [f"    - {_row(r)}" for r in T]
        g = gyros_of[k]
        if g.size == 0:
            lines.append("  gyroscope: null")
        elif g.size == 1:
            lines.append(f"  gyroscope: {int(g[0])}")
            if not np.array_equal(board.C_board_gyro[g[0]], board.C_board_accel[k]):
                lines.append("  C_b_g:")
                lines += [f"    - {_row(r)}" for r in board.C_board_gyro[g[0]]]
        else:
            lines.append(f"  gyroscope: [{', '.join(str(int(i)) for i in g)}]")
            if not all(np.array_equal(board.C_board_gyro[i], board.C_board_accel[k]) for i in g):
                lines.append("  C_b_g:")
                for i in g:
                    lines.append("    - " + "[" + ", ".join(_row(r) for r in board.C_board_gyro[i])
                                 + "]")
        if spec is not None:
            for key, attr in _SPEC_FIELDS.items():
                v = getattr(spec, attr)
                if v is not None:
                    lines.append(f"  {key}: {_num(v)}  # {SPEC_UNITS[attr]}")
        for key, attr in _AXIS_FIELDS.items():
            a = getattr(board, attr)
            if a is not None:
                lines.append(f"  {key}:  # m, board frame; rows: board axes x, y, z")
                lines += [f"    - {_row(r)}" for r in a[k]]
    return "\n".join(lines) + "\n"


def save_board(board, path, *, overwrite=False):
    """Write ``board`` as a description file (YAML).

    Parameters
    ----------
    board : Board
    path : str or os.PathLike
        Ends in ``.yaml`` or ``.yml``.
    overwrite : bool, keyword-only
        Replace an existing file (default: refuse).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    FileExistsError
        ``path`` exists and ``overwrite`` is False.
    ValueError
        ``path`` does not end in ``.yaml``/``.yml``.
    """
    path = Path(os.fspath(path))
    if path.suffix.lower() not in (".yaml", ".yml"):
        raise ValueError(f"{path}: a board file ends in .yaml or .yml")
    atomic_write(path, board_to_yaml(board), overwrite=overwrite)
    return path


# ------------------------------------------------------------------ reading
class _Fields:
    """Reads typed fields of one mapping, failing with the file and field."""

    def __init__(self, source, where):
        self.source, self.where = source, where

    def fail(self, field, msg):
        place = f"{self.where}.{field}" if self.where else field
        raise SchemaError(f"{self.source}: {place}: {msg}")

    def number(self, field, v):
        if isinstance(v, str):  # YAML 1.1 reads 1e-3 (no dot) as a string
            try:
                v = float(v)
            except ValueError:
                self.fail(field, f"must be a number; got {v!r}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(field, f"must be a finite number; got {v!r}")
        return float(v)

    def matrix(self, field, v, rows, cols):
        shape = f"{rows} × {cols}"
        if not isinstance(v, list) or len(v) != rows or not all(
                isinstance(r, list) and len(r) == cols for r in v):
            self.fail(field, f"must be a {shape} matrix (a list of {rows} rows of {cols} "
                             f"numbers); got {v!r}")
        return np.array([[self.number(field, x) for x in r] for r in v])

    def rotation(self, field, C):
        err = np.abs(C @ C.T - np.eye(3)).max()
        if err > 1e-9:
            self.fail(field, f"the rotation is not orthonormal (|C Cᵀ − I| = {err:.3g}); "
                             f"write a rotation matrix (board = C · sensor)")
        return C


def board_from_yaml(text, *, source="board file"):
    """Parse the text of a board description file.

    Parameters
    ----------
    text : str
    source : str, keyword-only
        Names the file in error messages.

    Returns
    -------
    Board

    Raises
    ------
    SchemaError
        Not YAML, a newer ``board_format``, or a missing, unknown or
        ill-typed field: the message names the IMU and the field.

    Examples
    --------
    >>> board_from_yaml("board_format: 1\\nname: x\\nimu0:\\n  gyroscope: 0\\n")
    Traceback (most recent call last):
    ...
    imuarray.errors.SchemaError: board file: imu0.T_b_i: missing (the IMU's pose in the board frame, 4 × 4)
    """
    try:
        d = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SchemaError(f"{source} is not valid YAML ({first}); pass a file written by "
                          f"Board.save") from None
    top = _Fields(source, "")
    if not isinstance(d, dict):
        raise SchemaError(f"{source} is not a board description (a YAML mapping with "
                          f"board_format, name, imu0, imu1, ...)")
    version = d.get("board_format")
    if version is None:
        top.fail("board_format", "missing; a board file starts with board_format: 1")
    if isinstance(version, bool) or not isinstance(version, int):
        top.fail("board_format", f"must be an integer; got {version!r}")
    if version > BOARD_FORMAT:
        top.fail("board_format", f"written by a newer imuarray (format {version} > "
                                 f"{BOARD_FORMAT}); upgrade imuarray")
    name = d.get("name", "custom")
    if not isinstance(name, str):
        top.fail("name", f"must be a string; got {name!r}")
    keys = [k for k in d if k not in _TOP_FIELDS]
    n = 0
    while f"imu{n}" in d:
        n += 1
    extra = [k for k in keys if k not in {f"imu{k}" for k in range(n)}]
    if extra:
        top.fail(str(extra[0]), f"unknown field (IMU blocks are imu0, imu1, ... without gaps; "
                                f"top-level fields are {', '.join(_TOP_FIELDS)})")
    if n == 0:
        top.fail("imu0", "missing; a board has at least one IMU")

    positions, C_accel, specs, gyro_of = [], [], [], {}
    axis = {key: [] for key in _AXIS_FIELDS}  # per IMU: its 3 × 3 block, or None
    for k in range(n):
        key = f"imu{k}"
        f = _Fields(source, key)
        block = d[key]
        if not isinstance(block, dict):
            f.fail("", f"must be a mapping of fields; got {block!r}")
        unknown = [x for x in block if x not in _IMU_FIELDS]
        if unknown:
            f.fail(str(unknown[0]), f"unknown field; an IMU block has {', '.join(_IMU_FIELDS)}")
        if "T_b_i" in block and "T_i_b" in block:
            f.fail("T_i_b", "give T_b_i or Kalibr's T_i_b, not both")
        if "T_b_i" in block:
            T = f.matrix("T_b_i", block["T_b_i"], 4, 4)
            fld = "T_b_i"
        elif "T_i_b" in block:
            T_ib = f.matrix("T_i_b", block["T_i_b"], 4, 4)
            fld = "T_i_b"
            T = np.eye(4)
            T[:3, :3] = T_ib[:3, :3].T
            T[:3, 3] = -T_ib[:3, :3].T @ T_ib[:3, 3]
            T[3] = T_ib[3]
        else:
            f.fail("T_b_i", "missing (the IMU's pose in the board frame, 4 × 4)")
        if not np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0]):
            f.fail(fld, f"the last row must be [0, 0, 0, 1]; got {T[3].tolist()}")
        C = f.rotation(fld, T[:3, :3])
        positions.append(T[:3, 3])
        C_accel.append(C)

        g = block.get("gyroscope", "absent")
        if g == "absent":
            f.fail("gyroscope", "missing: the index of the IMU's gyroscope triad (null if "
                                "it has none)")
        g_list = [] if g is None else (g if isinstance(g, list) else [g])
        for gi in g_list:
            if isinstance(gi, bool) or not isinstance(gi, int) or gi < 0:
                f.fail("gyroscope", f"must be a gyroscope index >= 0, a list of them or "
                                    f"null; got {g!r}")
            if gi in gyro_of:
                f.fail("gyroscope", f"gyroscope {gi} already belongs to imu{gyro_of[gi][0]}")
        if "C_b_g" in block:
            if not g_list:
                f.fail("C_b_g", "given for an IMU without gyroscope")
            raw = block["C_b_g"]
            mats = [raw] if len(g_list) == 1 else raw
            if not isinstance(mats, list) or len(mats) != len(g_list):
                f.fail("C_b_g", f"must hold one 3 × 3 rotation per gyroscope ({len(g_list)})")
            Cg = [f.rotation("C_b_g", f.matrix("C_b_g", m, 3, 3)) for m in mats]
        else:
            Cg = [C] * len(g_list)
        for gi, c in zip(g_list, Cg):
            gyro_of[gi] = (k, c)

        values = {}
        for fkey, attr in _SPEC_FIELDS.items():
            if fkey in block and block[fkey] is not None:
                v = f.number(fkey, block[fkey])
                if v <= 0:
                    f.fail(fkey, f"must be positive ({SPEC_UNITS[attr]}); got {v!r}")
                values[attr] = v
        spec_name = block.get("name", key)
        if not isinstance(spec_name, str) or not spec_name:
            f.fail("name", f"must be a non-empty string; got {spec_name!r}")
        topic = block.get("rostopic")
        if topic is not None and (not isinstance(topic, str) or not topic):
            f.fail("rostopic", f"must be a topic name such as /imu0/data; got {topic!r}")
        specs.append(ImuSpec(spec_name, rostopic=topic, **values))
        for fkey in _AXIS_FIELDS:
            given = fkey in block and block[fkey] is not None
            if given and version < BOARD_FORMAT:
                f.fail(fkey, f"needs board_format: {BOARD_FORMAT} (readers of format "
                             f"{version} do not know the field); write board_format: "
                             f"{BOARD_FORMAT}")
            axis[fkey].append(f.matrix(fkey, block[fkey], 3, 3) if given else None)
        offsets, std = (axis[fkey][-1] for fkey in _AXIS_FIELDS)
        if std is not None and offsets is None:
            f.fail("accelerometer_axis_offsets_std", "given without "
                   "accelerometer_axis_offsets; give the offsets too, or neither")
        if offsets is not None:
            norm = np.linalg.norm(offsets, axis=1)
            if norm.max() > MAX_AXIS_OFFSET:
                f.fail("accelerometer_axis_offsets",
                       f"board axis {'xyz'[int(np.argmax(norm))]} senses {norm.max() * 1e3:.4g} "
                       f"mm from the position, beyond {MAX_AXIS_OFFSET * 1e3:g} mm; write "
                       f"the offsets in metres")
        if std is not None and np.any(std < 0):
            f.fail("accelerometer_axis_offsets_std", f"a σ must be >= 0 (m); got "
                                                     f"{std.tolist()}")

    G = len(gyro_of)
    if sorted(gyro_of) != list(range(G)):
        missing = sorted(set(range(G)) - set(gyro_of))
        top.fail("gyroscope", f"the gyroscope indices must be 0 … {G - 1}, each once; "
                              f"{missing[0]} belongs to no IMU")
    names = [s.name for s in specs]
    dup = sorted({x for x in names if names.count(x) > 1})
    if dup:
        k = names.index(dup[0], names.index(dup[0]) + 1)
        _Fields(source, f"imu{k}").fail("name", f"{dup[0]!r} is already the name of "
                                                f"imu{names.index(dup[0])}")
    axis_arrays = {}
    for fkey, attr in _AXIS_FIELDS.items():
        given = [a is not None for a in axis[fkey]]
        if any(given) and not all(given):
            _Fields(source, f"imu{given.index(False)}").fail(
                fkey, f"missing, but imu{given.index(True)} gives it; give it for every IMU "
                      f"or for none")
        axis_arrays[attr] = np.array(axis[fkey]) if all(given) else None
    gyro_imu = np.array([gyro_of[g][0] for g in range(G)], dtype=np.int64)
    C_gyro = np.array([gyro_of[g][1] for g in range(G)]).reshape(G, 3, 3)
    described = {"name", "rostopic", *_SPEC_FIELDS}
    if not any(described & set(d[f"imu{k}"]) for k in range(n)):
        specs = None  # geometry only: what Board.from_positions and friends hold
    return Board(name, np.array(positions), np.array(C_accel), C_gyro, gyro_imu,
                 None if specs is None else tuple(specs), **axis_arrays)


def load_board(path):
    """Read a board description file.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Board
        With ``imus`` (names, topics, noise densities, ranges) filled in,
        unless no IMU block has any of those fields (then ``imus`` is None).

    Raises
    ------
    SchemaError
        See :func:`board_from_yaml`.
    FileNotFoundError

    Examples
    --------
    >>> import os, tempfile
    >>> from imuarray.datasets import Board, mimu4444
    >>> path = mimu4444(corners=True).save(os.path.join(tempfile.mkdtemp(), "b.yaml"))
    >>> Board.load(path) == mimu4444(corners=True)
    True
    """
    path = Path(os.fspath(path))
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise SchemaError(f"{path} is not a board file (not UTF-8 text)") from None
    return board_from_yaml(text, source=str(path))


def builtin_board(name):
    """A board shipped with the package, by name (:data:`BUILTIN_BOARDS`).

    Examples
    --------
    >>> builtin_board("mimu4444").n_accel
    32
    """
    if name not in BUILTIN_BOARDS:
        raise ValueError(f"no built-in board {name!r}; the built-ins are "
                         f"{', '.join(BUILTIN_BOARDS)}, or pass a board file (.yaml)")
    b = _parsed_builtin(name)
    # a new Board of fresh arrays per call: the caller may write to them
    return type(b)(b.name, b.positions.copy(), b.C_board_accel.copy(), b.C_board_gyro.copy(),
                   b.gyro_imu.copy(), b.imus,
                   None if b.axis_offsets is None else b.axis_offsets.copy(),
                   None if b.axis_offset_std is None else b.axis_offset_std.copy())


@functools.lru_cache(maxsize=None)
def _parsed_builtin(name):
    text = (resources.files("imuarray.datasets") / "boards" / f"{name}.yaml").read_text(
        encoding="utf-8")
    return board_from_yaml(text, source=f"built-in board {name}")


def resolve_board(name_or_path):
    """What ``--board NAME_OR_FILE`` means: a built-in board's name, else a
    board file.

    Parameters
    ----------
    name_or_path : str or os.PathLike

    Returns
    -------
    Board

    Raises
    ------
    ValueError
        Neither a built-in name nor an existing file.
    SchemaError
        A file that is not a valid board description.

    Examples
    --------
    >>> resolve_board("mimu4444-corners").name
    'MIMU4444-corners'
    """
    text = os.fspath(name_or_path)
    if text in BUILTIN_BOARDS:
        return builtin_board(text)
    if Path(text).is_file():
        return load_board(text)
    raise ValueError(f"--board {text}: neither a built-in board ({', '.join(BUILTIN_BOARDS)}; "
                     f"see imuarray boards) nor an existing board file")
