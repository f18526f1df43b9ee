"""Writers of the fused stream (the array as one IMU): ROS 2 MCAP, imuarray
MCAP and CSV.

The stream is any object with the attributes of
:class:`imuarray.fusion.fused.FusedImu`: ``time`` (n,) s, ``specific_force``,
``omega``, ``domega`` (n, 3) SI, ``cov`` (n, 9, 9) of ``[f, ω, ω̇]``,
``valid`` (n,) and ``point`` (3,) m.

- :func:`write_fused_ros2`: one ``sensor_msgs/msg/Imu`` per valid sample
  on a topic of your choice (default ``/imu/data``), CDR-encoded as
  ``ros2 bag record -s mcap`` writes it, so that ``ros2 bag play`` and any
  ROS 2 consumer take it. ``angular_velocity`` is ω and
  ``linear_acceleration`` the specific force at the point, both in the
  board frame named by ``header.frame_id``; their covariances are filled in
  row-major (x, y, z); the orientation is not estimated, so
  ``orientation_covariance[0] = -1`` as ROS prescribes for an unknown
  quantity. ROS 2 messages have no field for ω̇: use the imuarray topic.
- :func:`write_fused_mcap`: one JSON message per sample on
  ``/imuarray/fused`` with a JSON Schema embedded, so generic MCAP viewers
  (e.g. Foxglove) can plot every field: ω, ω̇, the specific force, their
  covariances and the validity.
- :func:`write_fused_csv`: one row per sample, the same quantities.
"""

from __future__ import annotations

import io
import json
import os
import re
from pathlib import Path

import numpy as np

from imuarray.datasets.mcap_io import metadata_json

__all__ = ["write_fused_ros2", "write_fused_mcap", "write_fused_csv", "FUSED_TOPIC",
           "FUSED_SCHEMA_NAME", "ROS2_TOPIC", "fused_csv_columns"]

#: Default topic of the ROS 2 output (remap with ``topic=`` / ``--topic``).
ROS2_TOPIC = "/imu/data"
#: Topic and schema name of imuarray's own fused messages.
FUSED_TOPIC = "/imuarray/fused"
FUSED_SCHEMA_NAME = "imuarray.FusedImu"

_QUANTITIES = (("specific_force", "f", "m/s^2", slice(0, 3)),
               ("omega", "w", "rad/s", slice(3, 6)),
               ("domega", "dw", "rad/s^2", slice(6, 9)))


def _checked(fused):
    n = np.shape(fused.omega)[0]
    if fused.time is None or np.shape(fused.time) != (n,):
        raise ValueError("the fused stream needs its sample times (fused.time of shape (n,)); "
                         "imuarray.calibration.fuse sets them")
    return n


def _stamps(time):
    ns = np.round(np.asarray(time, dtype=float) * 1e9).astype(np.int64)
    if ns.size and ns[0] < 0:
        raise ValueError("ROS 2 stamps cannot be negative; shift the log's time to >= 0")
    return ns


def _vec(v):
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _meta(fused, frame_id, source, extra):
    d = {"point_m": json.dumps(np.asarray(fused.point, dtype=float).tolist()),
         "frame_id": frame_id, "source": str(source),
         "quantities": "specific_force at point (m/s^2), omega (rad/s), domega (rad/s^2), "
                       "board frame; covariances row-major"}
    if extra:
        d["metadata"] = metadata_json(extra)
    return d


def write_fused_ros2(fused, path, *, topic=ROS2_TOPIC, frame_id="board", source="",
                     metadata=None):
    """Write the fused stream as a ROS 2 recording of ``sensor_msgs/msg/Imu``.

    Parameters
    ----------
    fused : FusedImu
    path : str or os.PathLike
        Overwritten if it exists.
    topic : str, keyword-only
        The topic (default ``/imu/data``).
    frame_id : str, keyword-only
        ``header.frame_id`` of every message: the frame of the board, with
        the fused point at ``fused.point`` from the reference IMU.
    source : str, keyword-only
        What was fused (stored in the ``imuarray`` metadata record).
    metadata : dict, optional, keyword-only
        More to store there (JSON-serialisable).

    Returns
    -------
    tuple (pathlib.Path, int)
        The path and the number of messages written (invalid samples are
        left out: a ROS consumer cannot take NaN).

    Examples
    --------
    >>> import os, tempfile
    >>> import numpy as np
    >>> from imuarray.fusion.fused import FusedImu
    >>> cov = np.tile(np.eye(9) * 1e-6, (2, 1, 1))
    >>> f = FusedImu(np.zeros(3), np.zeros((2, 3)), np.ones((2, 3)), np.zeros((2, 3)), cov,
    ...              np.array([True, True]), time=np.array([0.0, 0.01]))
    >>> path, n = write_fused_ros2(f, os.path.join(tempfile.mkdtemp(), "imu.mcap"))
    >>> n
    2
    """
    from mcap_ros2.writer import Writer

    from imuarray.datasets.ros2_io import IMU_MSGDEF, IMU_TYPE

    n = _checked(fused)
    if not isinstance(topic, str) or not topic.startswith("/"):
        raise ValueError(f"topic must be an absolute ROS topic name such as /imu/data; "
                         f"got {topic!r}")
    stamps = _stamps(fused.time).tolist()
    valid = np.asarray(fused.valid, bool)
    cov = np.asarray(fused.cov, dtype=float)
    path = Path(os.fspath(path))
    count = 0
    with open(path, "wb") as fh:
        writer = Writer(fh)
        writer.add_metadata("imuarray", _meta(fused, frame_id, source, metadata))
        schema = writer.register_msgdef(IMU_TYPE, IMU_MSGDEF)
        for i in range(n):
            if not valid[i]:
                continue
            t = stamps[i]
            sec, nsec = divmod(t, 1_000_000_000)
            msg = {
                "header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                "orientation_covariance": [-1.0] + [0.0] * 8,
                "angular_velocity": _vec(fused.omega[i]),
                "angular_velocity_covariance": cov[i, 3:6, 3:6].ravel().tolist(),
                "linear_acceleration": _vec(fused.specific_force[i]),
                "linear_acceleration_covariance": cov[i, 0:3, 0:3].ravel().tolist(),
            }
            writer.write_message(topic, schema, msg, log_time=t, publish_time=t,
                                 sequence=count & 0xFFFFFFFF)
            count += 1
        writer.finish()
    return path, count


def _json_schema():
    vec = {"type": "object", "properties": {a: {"type": "number"} for a in "xyz"}}
    cov = {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9,
           "description": "3 x 3 covariance, row-major (x, y, z)"}
    return {
        "title": FUSED_SCHEMA_NAME, "type": "object",
        "description": "The array as one IMU: per-sample estimates, board frame, SI units",
        "properties": {
            "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                           "nsec": {"type": "integer"}}},
            "frame_id": {"type": "string"},
            "valid": {"type": "boolean",
                      "description": "false: the readings did not determine the motion"},
            "specific_force": {**vec, "description": "at the fused point, m/s^2"},
            "angular_velocity": {**vec, "description": "rad/s"},
            "angular_acceleration": {**vec, "description": "rad/s^2"},
            "specific_force_covariance": {**cov, "description": "(m/s^2)^2, row-major"},
            "angular_velocity_covariance": {**cov, "description": "(rad/s)^2, row-major"},
            "angular_acceleration_covariance": {**cov,
                                                "description": "(rad/s^2)^2, row-major"},
        }}


def write_fused_mcap(fused, path, *, topic=FUSED_TOPIC, frame_id="board", source="",
                     metadata=None):
    """Write the fused stream as imuarray MCAP: JSON messages with an embedded
    JSON Schema (``imuarray.FusedImu``), ω̇ included.

    Parameters
    ----------
    fused : FusedImu
    path : str or os.PathLike
        Overwritten if it exists.
    topic, frame_id, source, metadata : keyword-only
        As for :func:`write_fused_ros2` (default topic ``/imuarray/fused``).

    Returns
    -------
    tuple (pathlib.Path, int)
        The path and the number of messages (every sample; an invalid one
        has ``valid: false`` and null values).
    """
    from mcap.writer import Writer

    n = _checked(fused)
    stamps = _stamps(fused.time).tolist()
    valid = np.asarray(fused.valid, bool)
    cov = np.asarray(fused.cov, dtype=float)
    path = Path(os.fspath(path))
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="imuarray")
        w.add_metadata("imuarray", _meta(fused, frame_id, source, metadata))
        sid = w.register_schema(name=FUSED_SCHEMA_NAME, encoding="jsonschema",
                                data=json.dumps(_json_schema()).encode())
        ch = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        for i in range(n):
            t = stamps[i]
            sec, nsec = divmod(t, 1_000_000_000)
            msg = {"timestamp": {"sec": sec, "nsec": nsec}, "frame_id": frame_id,
                   "valid": bool(valid[i])}
            for (attr, _, _, sl), name in zip(_QUANTITIES, ("specific_force", "angular_velocity",
                                                            "angular_acceleration")):
                ok = valid[i]
                msg[name] = _vec(getattr(fused, attr)[i]) if ok else None
                msg[name + "_covariance"] = cov[i, sl, sl].ravel().tolist() if ok else None
            w.add_message(channel_id=ch, log_time=t, publish_time=t, sequence=i,
                          data=json.dumps(msg).encode())
        w.finish()
    return path, n


def fused_csv_columns():
    """Column names of :func:`write_fused_csv` (units in brackets).

    Examples
    --------
    >>> fused_csv_columns()[:5]
    ['time[s]', 'valid', 'f_x[m/s^2]', 'f_y[m/s^2]', 'f_z[m/s^2]']
    """
    cols = ["time[s]", "valid"]
    for _, short, unit, _ in _QUANTITIES:
        cols += [f"{short}_{c}[{unit}]" for c in "xyz"]
    for _, short, unit, _ in _QUANTITIES:
        cols += [f"{short}_cov_{a}{b}[({unit})^2]" for a in "xyz" for b in "xyz"]
    return cols


def write_fused_csv(fused, path):
    """Write the fused stream as CSV: per sample the time, the validity,
    ``f``, ``w``, ``dw`` and their 3 × 3 covariances row-major (columns:
    :func:`fused_csv_columns`), 17 significant digits, empty where invalid.

    Returns
    -------
    tuple (pathlib.Path, int)
    """
    n = _checked(fused)
    cov = np.asarray(fused.cov, dtype=float)
    blocks = [np.asarray(fused.time, float)[:, None], np.asarray(fused.valid, float)[:, None]]
    blocks += [np.asarray(getattr(fused, attr), float) for attr, _, _, _ in _QUANTITIES]
    blocks += [cov[:, sl, sl].reshape(n, 9) for _, _, _, sl in _QUANTITIES]
    table = np.concatenate(blocks, axis=1)
    path = Path(os.fspath(path))
    buf = io.StringIO()
    np.savetxt(buf, table, delimiter=",", fmt="%.17g")
    body = re.sub(r"(?:(?<=,)|^)nan(?=,|$)", "", buf.getvalue(), flags=re.M)
    p = [float(v) for v in np.asarray(fused.point, dtype=float)]  # plain floats: no numpy repr
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(f"# imuarray fused IMU: board frame, specific force at point "
                f"[{p[0]!r}, {p[1]!r}, {p[2]!r}] m from the reference IMU\n")
        f.write(",".join(fused_csv_columns()) + "\n")
        f.write(body)
    return path, n
