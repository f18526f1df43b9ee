"""Open a recording of any supported kind: MIMU4444 ``data.bin``, imuarray
MCAP or ROS 2 MCAP (one ``sensor_msgs/msg/Imu`` topic per IMU).

The kind is recognised from the file's first bytes and, for MCAP, from its
schemas, never from its name.
"""

from __future__ import annotations

import logging

from mcap.records import Message

from imuarray.datasets._mcap_records import MAGIC, RecordReader
from imuarray.datasets.mcap_io import SCHEMA_NAME, read_mcap
from imuarray.datasets.mimu4444_bin import ACK, load_mimu4444
from imuarray.datasets.ros2_io import imu_topics, read_ros2_mcap
from imuarray.errors import FormatError

log = logging.getLogger(__name__)

__all__ = ["recording_kind", "open_recording"]

#: The kinds :func:`recording_kind` tells apart.
KINDS = ("mimu4444", "mcap", "ros2")


def recording_kind(path):
    """Which kind of recording a file is.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    str
        ``"mimu4444"`` (a MIMU4444 ``data.bin``), ``"mcap"`` (imuarray MCAP)
        or ``"ros2"`` (any other MCAP file: read as ROS 2 ``sensor_msgs/msg/Imu``).

    Raises
    ------
    FormatError
        Neither a ``data.bin`` nor an MCAP file.
    """
    with open(path, "rb") as f:
        head = f.read(8)
    if head[:len(ACK)] == ACK:
        return "mimu4444"
    if head != MAGIC:
        raise FormatError(f"{path}: neither a MIMU4444 data.bin nor an MCAP file")
    reader = RecordReader(path)
    for record in reader.records():
        if any(s.name == SCHEMA_NAME for s in reader.schemas.values()):
            return "mcap"
        if isinstance(record, Message):  # first message: its schema has been seen
            break
    return "ros2"


def open_recording(path, *, topics=None):
    """Read a recording of any supported kind into an :class:`ArrayLog`.

    Parameters
    ----------
    path : str or os.PathLike
    topics : list of str, optional
        For ROS 2 input, the topic of each IMU in order (default: the stored
        order, else every ``sensor_msgs/msg/Imu`` topic by name).

    Returns
    -------
    ArrayLog

    Raises
    ------
    FormatError
        Not a supported recording, or an MCAP file with no IMU messages.
    """
    kind = recording_kind(path)
    if kind == "mimu4444":
        return load_mimu4444(path)
    if kind == "mcap":
        return read_mcap(path)
    topics = topics or imu_topics(path)
    if not topics:
        raise FormatError(f"{path}: MCAP file with neither {SCHEMA_NAME} nor "
                          f"sensor_msgs/msg/Imu messages")
    log.info("ROS 2 input: IMU k is topic k of %s", topics)
    return read_ros2_mcap(path, topics)
