"""Open a recording of any supported kind: MIMU4444 ``data.bin``, imuarray
MCAP, ROS 2 MCAP (one ``sensor_msgs/msg/Imu`` topic per IMU) or CSV.

The kind is recognised from the file's first bytes and, for MCAP, from its
schemas; only CSV (text without a signature) is recognised by its
extension, ``.csv``.
"""

from __future__ import annotations

import logging

from mcap.records import Message

from imuarray.datasets._mcap_records import MAGIC, RecordReader
from imuarray.datasets.csv_io import read_csv
from imuarray.datasets.mcap_io import SCHEMA_NAME, read_mcap
from imuarray.datasets.mimu4444_bin import ACK, load_mimu4444
from imuarray.datasets.ros2_io import imu_topics, read_ros2_mcap
from imuarray.errors import FormatError

log = logging.getLogger(__name__)

__all__ = ["recording_kind", "open_recording"]

#: The kinds :func:`recording_kind` tells apart.
KINDS = ("mimu4444", "mcap", "ros2", "csv")


def recording_kind(path):
    """Which kind of recording a file is.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    str
        ``"mimu4444"`` (a MIMU4444 ``data.bin``), ``"mcap"`` (imuarray MCAP)
        or ``"ros2"`` (any other MCAP file: read as ROS 2 ``sensor_msgs/msg/Imu``),
        ``"csv"`` (a name ending in ``.csv``).

    Raises
    ------
    FormatError
        Neither a ``data.bin`` nor an MCAP file.
    """
    if str(path).lower().endswith(".csv"):
        return "csv"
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


def open_recording(path, *, topics=None, board=None):
    """Read a recording of any supported kind into an :class:`ArrayLog`.

    Parameters
    ----------
    path : str or os.PathLike
    topics : list of str, optional
        For ROS 2 input, the topic of each IMU in order (default: the stored
        order, else every ``sensor_msgs/msg/Imu`` topic by name).
    board : Board, optional
        The array's geometry. Needed for CSV; for ROS 2 input it gives the
        layout, the axes and, when every IMU has a ``rostopic``, the topics
        (a recording without imuarray's metadata is then read in each IMU's
        own axes, ROS's convention). A ``data.bin`` or imuarray MCAP carries
        its own board: there it is not used.

    Returns
    -------
    ArrayLog

    Raises
    ------
    FormatError
        Not a supported recording, or an MCAP file with no IMU messages.
    """
    kind = recording_kind(path)
    if kind == "csv":
        if board is None:
            raise FormatError(f"{path}: a CSV recording does not carry its board; pass "
                              f"board= (e.g. Board.load('board.yaml')) or --board NAME_OR_FILE")
        return read_csv(path, board)
    if kind == "mimu4444":
        return load_mimu4444(path)
    if kind == "mcap":
        return read_mcap(path)
    frame = None
    if board is not None and board.imus is not None and topics is None \
            and all(s.rostopic for s in board.imus):
        topics = [s.rostopic for s in board.imus]
    if board is not None and "imuarray" not in _metadata_names(path):
        frame = "sensor"  # a foreign recording: each message in its IMU's own axes
    topics = topics or imu_topics(path)
    if not topics:
        raise FormatError(f"{path}: MCAP file with neither {SCHEMA_NAME} nor "
                          f"sensor_msgs/msg/Imu messages")
    log.info("ROS 2 input: IMU k is topic k of %s", topics)
    return read_ros2_mcap(path, topics, board=board, frame=frame)


def _metadata_names(path):
    """Names of the metadata records of an MCAP file."""
    reader = RecordReader(path)
    for _ in reader.records():
        pass
    return set(reader.metadata)
