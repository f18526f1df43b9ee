"""ROS 2 interop: recordings where every IMU publishes ``sensor_msgs/msg/Imu``
on its own topic (CDR in MCAP, as ``ros2 bag record -s mcap`` writes them),
decoded and encoded with ``mcap-ros2-support`` — no ROS installation.

Reading maps topics to IMUs, groups the messages of all topics into sample
frames by their header stamps (within a tolerance) and masks every IMU that
has no message in a frame. Writing produces one message per IMU per sample.
Orientation is not provided (``orientation_covariance[0] = -1``, the ROS
convention); an invalid reading is written as NaN with its covariance
``[0] = -1``.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np

from imuarray.datasets._layout import gyro_of_imu
from imuarray.datasets._mcap_records import RecordReader
from imuarray.datasets.board import Board
from imuarray.datasets.log import ArrayLog
from imuarray.datasets.mcap_io import metadata_json
from imuarray.errors import FormatError

__all__ = ["read_ros2_mcap", "write_ros2_mcap", "IMU_MSGDEF", "default_topics",
           "imu_topics"]

IMU_TYPE = "sensor_msgs/msg/Imu"
_METADATA_NAME = "imuarray"
_SEP = "=" * 80

#: Concatenated definition of sensor_msgs/msg/Imu with its dependencies.
IMU_MSGDEF = "\n".join([
    "std_msgs/Header header",
    "geometry_msgs/Quaternion orientation",
    "float64[9] orientation_covariance",
    "geometry_msgs/Vector3 angular_velocity",
    "float64[9] angular_velocity_covariance",
    "geometry_msgs/Vector3 linear_acceleration",
    "float64[9] linear_acceleration_covariance",
    _SEP, "MSG: std_msgs/Header",
    "builtin_interfaces/Time stamp",
    "string frame_id",
    _SEP, "MSG: builtin_interfaces/Time",
    "int32 sec",
    "uint32 nanosec",
    _SEP, "MSG: geometry_msgs/Quaternion",
    "float64 x 0", "float64 y 0", "float64 z 0", "float64 w 1",
    _SEP, "MSG: geometry_msgs/Vector3",
    "float64 x", "float64 y", "float64 z",
])


def default_topics(n_imu):
    """Topic names :func:`write_ros2_mcap` uses: ``/imuarray/imu_00/data``, …

    Examples
    --------
    >>> default_topics(2)
    ['/imuarray/imu_00/data', '/imuarray/imu_01/data']
    """
    return [f"/imuarray/imu_{k:02d}/data" for k in range(n_imu)]


def imu_topics(path):
    """The ``sensor_msgs/msg/Imu`` topics of an MCAP file, in IMU order.

    The order stored by :func:`write_ros2_mcap` if present, else sorted by
    name.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    list of str
    """
    reader = RecordReader(path)
    for _ in reader.records():  # one pass: schemas, channels and metadata
        pass
    stored = reader.metadata.get(_METADATA_NAME, {}).get("topics")
    if stored:
        return json.loads(stored)
    return sorted(c.topic for c in reader.channels.values()
                  if getattr(reader.schemas.get(c.schema_id), "name", "") == IMU_TYPE)


def _gyro_of_imu(board):
    """Index of the gyroscope of each IMU (-1: none); an IMU with two has no
    single ``sensor_msgs/msg/Imu`` form."""
    return gyro_of_imu(board, "sensor_msgs/msg/Imu carries one angular velocity per IMU")


def _vec(v):
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _cov(valid, var):
    c = [0.0] * 9
    if not valid:
        c[0] = -1.0
    elif var is not None:
        c[0] = c[4] = c[8] = float(var)
    return c


def write_ros2_mcap(log, path, *, topics=None, frame="board", frame_ids=None):
    """Export an array log as a ROS 2 recording, one ``sensor_msgs/msg/Imu``
    topic per IMU.

    Parameters
    ----------
    log : ArrayLog
        Every IMU needs at most one gyroscope.
    path : str or os.PathLike
        Overwritten if it exists.
    topics : list of str, optional
        One topic per IMU (default: the board's ``rostopic`` of every IMU
        when its board file gives them, else :func:`default_topics`).
    frame : {"board", "sensor"}, keyword-only
        Frame of the written readings: the board frame, or each sensor's own
        axes (``u_sensor = Cᵀ u_board`` with the board's ``C_board_*``).
    frame_ids : list of str, optional
        ``header.frame_id`` per IMU (default ``"board"`` or ``"imu_KK"``).

    Returns
    -------
    pathlib.Path

    Notes
    -----
    Header stamps and log times are, in ns, each IMU's reading instant
    (``log.reading_time``) when the log carries them, else the sample times;
    they must be >= 0. The board description is stored in an ``imuarray``
    metadata record so that :func:`read_ros2_mcap` can restore it. Encoding
    runs in Python per message (≈ 30 µs each): use it for interop, not for
    bulk storage (:func:`write_mcap` is ~100× faster).

    Examples
    --------
    >>> import os, tempfile
    >>> from imuarray.datasets import mimu4444, simulate
    >>> log = simulate(mimu4444(corners=True), duration=0.2, rate=50.0, seed=0, n_poses=0)
    >>> path = write_ros2_mcap(log, os.path.join(tempfile.mkdtemp(), "ros2.mcap"))
    >>> back = read_ros2_mcap(path, default_topics(8))
    >>> back.n_samples, bool(abs(back.accel - log.accel).max() == 0)
    (10, True)
    """
    from mcap_ros2.writer import Writer

    if not isinstance(log, ArrayLog):
        raise ValueError(f"write_ros2_mcap needs an ArrayLog; got {type(log).__name__}")
    if frame not in ("board", "sensor"):
        raise ValueError(f"frame must be 'board' or 'sensor'; got {frame!r}")
    K = log.n_accel
    if topics is None:  # the board file's topics, else imuarray's
        specs = log.board.imus
        topics = ([s.rostopic for s in specs] if specs and all(s.rostopic for s in specs)
                  else default_topics(K))
    topics = list(topics)
    if len(topics) != K or len(set(topics)) != K:
        raise ValueError(f"topics must name {K} distinct topics, one per IMU; got {topics}")
    if frame_ids is None:
        frame_ids = ["board"] * K if frame == "board" else [f"imu_{k:02d}" for k in range(K)]
    when = log.time[:, None] if log.reading_time is None else log.reading_time
    if log.n_samples and when.min() < 0:
        raise ValueError("ROS 2 stamps cannot be negative; shift the log's time (and "
                         "reading_time) to >= 0")
    g_of = _gyro_of_imu(log.board)
    accel, gyro = log.accel, log.gyro
    if frame == "sensor":
        accel = np.einsum("kji,nkj->nki", log.board.C_board_accel, accel)
        gyro = np.einsum("kji,nkj->nki", log.board.C_board_gyro, gyro)
    truth = log.truth
    a_var = None if truth is None else truth.accel_std**2
    g_var = None if truth is None else truth.gyro_std**2
    stamps = np.round(np.broadcast_to(when, (log.n_samples, K)) * 1e9).astype(np.int64).tolist()
    nan3 = np.full(3, np.nan)
    path = Path(os.fspath(path))
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.add_metadata(_METADATA_NAME, {
            "board": json.dumps(log.board.to_dict()), "topics": json.dumps(topics),
            "frame": frame, "metadata": metadata_json(log.metadata)})
        schema = writer.register_msgdef(IMU_TYPE, IMU_MSGDEF)
        for i, frame_stamps in enumerate(stamps):
            for k in range(K):
                t = frame_stamps[k]
                sec, nsec = divmod(t, 1_000_000_000)
                g = g_of[k]
                av = bool(log.accel_valid[i, k])
                gv = bool(g >= 0 and log.gyro_valid[i, g])
                if not (av or gv):
                    continue
                msg = {
                    "header": {"stamp": {"sec": sec, "nanosec": nsec},
                               "frame_id": frame_ids[k]},
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                    "orientation_covariance": [-1.0] + [0.0] * 8,
                    "angular_velocity": _vec(gyro[i, g] if gv else nan3),
                    "angular_velocity_covariance": _cov(gv, None if g_var is None or g < 0
                                                        else g_var[g]),
                    "linear_acceleration": _vec(accel[i, k] if av else nan3),
                    "linear_acceleration_covariance": _cov(av, None if a_var is None
                                                           else a_var[k]),
                }
                writer.write_message(topics[k], schema, msg, log_time=t, publish_time=t,
                                     sequence=i & 0xFFFFFFFF)
        writer.finish()
    return path


def _read_topics(path, wanted):
    """Per wanted topic, rows (stamp ns, accel xyz, gyro xyz, accel cov[0],
    gyro cov[0]); the file's imuarray metadata (or {}); whether the file
    was truncated. Records are walked by
    :class:`~imuarray.datasets._mcap_records.RecordReader` (no footer
    needed), messages decoded by ``mcap-ros2-support``."""
    from mcap.records import Message
    from mcap_ros2.decoder import DecoderFactory

    reader = RecordReader(path)
    factory = DecoderFactory()
    rows = {t: [] for t in wanted}
    decoders = {}  # channel id -> (topic, decode function) or None (not wanted)
    for record in reader.records():
        if not isinstance(record, Message):
            continue
        cid = record.channel_id
        if cid not in decoders:
            channel = reader.channels.get(cid)
            decoders[cid] = None
            if channel is not None and channel.topic in rows:
                topic, encoding = channel.topic, channel.message_encoding
                schema = reader.schemas.get(channel.schema_id)
                name = "no schema" if schema is None else schema.name
                if name != IMU_TYPE or encoding != "cdr":
                    raise FormatError(
                        f"{path}: topic {topic} carries {name} ({encoding}), not {IMU_TYPE} "
                        f"(cdr); for imuarray's own recordings use read_mcap")
                decoders[cid] = (topic, factory.decoder_for(encoding, schema))
        if decoders[cid] is None:
            continue
        topic, decode = decoders[cid]
        try:
            msg = decode(record.data)
        except Exception as exc:  # noqa: BLE001 - whatever the CDR decoder raises
            raise FormatError(f"{path}: a message on {topic} does not decode as "
                              f"{IMU_TYPE} ({exc})") from None
        st, a, g = msg.header.stamp, msg.linear_acceleration, msg.angular_velocity
        rows[topic].append((st.sec * 1_000_000_000 + st.nanosec, a.x, a.y, a.z, g.x, g.y, g.z,
                            msg.linear_acceleration_covariance[0],
                            msg.angular_velocity_covariance[0]))
    return rows, reader.metadata.get(_METADATA_NAME, {}), reader.truncated


def _frames(stamps, tolerance):
    """Group sorted stamps (ns) into frames: a new frame starts where the gap
    to the previous stamp exceeds the tolerance. Returns the frame id per stamp."""
    return np.concatenate([[0], np.cumsum(np.diff(stamps) > tolerance)]) if stamps.size \
        else np.zeros(0, dtype=np.int64)


def read_ros2_mcap(path, topics, *, board=None, tolerance=None, frame=None):
    """Read a ROS 2 recording of ``sensor_msgs/msg/Imu`` topics into an ArrayLog.

    Parameters
    ----------
    path : str or os.PathLike
    topics : dict {str: int} or list of str
        Which topic is which IMU (a list: IMU ``k`` is ``topics[k]``).
    board : Board, optional
        The array's geometry (one gyroscope per IMU). Default: the board
        stored by :func:`write_ros2_mcap`, else
        ``Board.from_positions(zeros)`` named ``"ros2"`` (positions unknown).
    tolerance : float, optional
        Messages whose header stamps lie within this many seconds of each
        other form one sample frame. Default: a quarter of the median
        stamp interval of the topics.
    frame : {"board", "sensor"}, optional, keyword-only
        Frame of the readings in the messages; ``"sensor"`` rotates them
        into the board frame by the board's ``C_board_*``. Default: what
        :func:`write_ros2_mcap` recorded, else ``"board"``.

    Returns
    -------
    ArrayLog
        One sample per frame at the median stamp of its messages; IMUs
        without a message in a frame (or with NaN / covariance ``-1``) are
        masked. ``reading_time`` (n, K) holds each message's own stamp, s,
        as the instant of its IMU's reading (the frame's time where an IMU
        has no message); None when every stamp equals its frame's time. ``metadata["ros2"]`` counts matched and duplicate messages.

    Raises
    ------
    FormatError
        A mapped topic is absent or not ``sensor_msgs/msg/Imu``, or the
        file is not MCAP.

    Examples
    --------
    IMU 1 of the recording left out: its samples come back masked.

    >>> import os, tempfile
    >>> from imuarray.datasets import mimu4444, simulate
    >>> log = simulate(mimu4444(corners=True), duration=0.2, rate=50.0, seed=0, n_poses=0)
    >>> path = write_ros2_mcap(log, os.path.join(tempfile.mkdtemp(), "bag.mcap"))
    >>> topics = {t: k for k, t in enumerate(default_topics(8)) if k != 1}
    >>> back = read_ros2_mcap(path, topics)
    >>> bool(back.accel_valid[:, 1].any()), bool(back.accel_valid[:, 0].all())
    (False, True)
    """
    path = Path(os.fspath(path))
    if isinstance(topics, dict):
        mapping = {str(t): int(k) for t, k in topics.items()}
    else:
        mapping = {str(t): k for k, t in enumerate(topics)}
    if not mapping:
        raise ValueError("topics must map at least one topic to an IMU")
    if frame not in (None, "board", "sensor"):
        raise ValueError(f"frame must be 'board' or 'sensor'; got {frame!r}")
    rows, meta, truncated = _read_topics(path, mapping)
    missing = sorted(t for t, r in rows.items() if not r)
    if missing:
        raise FormatError(f"{path}: no messages on topic(s) {missing}")
    K = max(mapping.values()) + 1
    if board is None:
        if "board" in meta:
            board = Board.from_dict(json.loads(meta["board"]))
        else:
            board = Board.from_positions(np.zeros((K, 3)), name="ros2")
    if board.n_accel < K:
        raise ValueError(f"topics map IMU {K - 1}, but the board has {board.n_accel} IMUs")
    g_of = _gyro_of_imu(board)
    frame = frame or meta.get("frame", "board")

    data = [np.array(rows[t], dtype=float) for t in mapping]
    imu = np.concatenate([np.full(len(d), k) for d, k in zip(data, mapping.values())])
    stamps = np.concatenate([np.array([r[0] for r in rows[t]], dtype=np.int64)
                             for t in mapping])
    values = np.concatenate(data)
    order = np.argsort(stamps, kind="stable")
    stamps, imu, values = stamps[order], imu[order], values[order]
    if tolerance is None:
        periods = [np.median(np.diff(np.unique(d[:, 0]))) for d in data if len(d) > 1]
        tol_ns = 0.25 * float(np.median(periods)) if periods else 0.0
    else:
        tol_ns = float(tolerance) * 1e9
    fid = _frames(stamps, tol_ns)
    n = int(fid[-1]) + 1
    # first message of each (frame, IMU) pair wins; later ones are duplicates
    key = fid * board.n_accel + imu
    _, first = np.unique(key, return_index=True)
    n_dup = stamps.size - first.size
    fid, imu, values, stamps = fid[first], imu[first], values[first], stamps[first]
    time_ns = np.array([np.median(s) for s in np.split(stamps, np.flatnonzero(np.diff(fid)) + 1)])
    # each message's own stamp as its IMU's reading instant (the frame's
    # time where the IMU has none); a stamp of int64 ns is exact in float64
    # seconds to the nanosecond for 104 days
    reading_time = None
    if np.any(stamps != time_ns[fid]):
        reading_time = np.repeat(time_ns[:, None] * 1e-9, board.n_accel, axis=1)
        reading_time[fid, imu] = stamps * 1e-9

    accel = np.full((n, board.n_accel, 3), np.nan)
    gyro = np.full((n, board.n_gyro, 3), np.nan)
    accel[fid, imu] = values[:, 1:4]
    has_g = g_of[imu] >= 0
    gyro[fid[has_g], g_of[imu[has_g]]] = values[has_g, 4:7]
    if frame == "sensor":
        accel = np.einsum("kij,nkj->nki", board.C_board_accel, accel)
        gyro = np.einsum("kij,nkj->nki", board.C_board_gyro, gyro)
    accel_valid = np.isfinite(accel).all(axis=-1)
    gyro_valid = np.isfinite(gyro).all(axis=-1)
    accel_valid[fid, imu] &= values[:, 7] != -1.0
    gyro_valid[fid[has_g], g_of[imu[has_g]]] &= values[has_g, 8] != -1.0
    if truncated:
        warnings.warn(f"{path}: the ROS 2 recording is truncated; recovered "
                      f"{stamps.size} messages in {n} samples", stacklevel=2)
    if n_dup:
        warnings.warn(f"{path}: {n_dup} message(s) fell into a frame that already had "
                      f"one from the same IMU and were dropped; lower the tolerance",
                      stacklevel=2)
    metadata = json.loads(meta.get("metadata", "{}")) if meta else {}
    metadata["ros2"] = {"source": str(path), "topics": mapping, "tolerance_s": tol_ns * 1e-9,
                        "n_messages": int(stamps.size + n_dup), "n_duplicates": int(n_dup)}
    return ArrayLog(time_ns * 1e-9, accel, gyro, board=board, accel_valid=accel_valid,
                    gyro_valid=gyro_valid, metadata=metadata, reading_time=reading_time)
