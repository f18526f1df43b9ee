"""MCAP recordings of array logs: one protobuf message per sample frame.

File layout (readable by any MCAP tool, e.g. ``mcap cat --json`` or Foxglove):

- profile ``""``, one channel ``/imuarray/frames`` with message encoding
  ``protobuf`` and the schema ``imuarray.ArrayFrame`` embedded as a
  serialised ``FileDescriptorSet``::

      syntax = "proto3";
      package imuarray;
      message ArrayFrame {
        sfixed64 time_ns = 1;            // sample time, ns
        repeated double accel = 2;       // (K, 3) row-major, m/s², board frame
        repeated double gyro = 3;        // (G, 3) row-major, rad/s, board frame
        repeated bool accel_valid = 4;   // (K,)
        repeated bool gyro_valid = 5;    // (G,)
        sfixed32 pose = 6;               // -1 moving, p >= 0 static pose p
        repeated bool accel_axis_valid = 7;  // (K, 3), optional
        repeated bool gyro_axis_valid = 8;   // (G, 3), optional
        repeated sfixed64 reading_offset_ns = 9;  // (K,), optional
      }

  Fields 7 and 8 (per-axis validity, e.g. one saturated axis) are written
  only for logs whose per-axis masks say more than the triad masks (a
  triad with some axes valid and some not; metadata ``has_axis_valid``);
  the triad masks 4 and 5 are then their all-axes reduction. A file
  without them reads as before, and a reader that predates them still
  reads a file with them (protobuf skips the unknown fields; the frames
  then go through its per-frame decoder, slower, same values).
  Field 9 (each IMU's reading instant minus the frame's time, ns:
  ``ArrayLog.reading_time − time`` rounded to the nanosecond) is written
  only for logs that carry reading instants (metadata
  ``has_reading_time``); it reads back as ``time + offset``, so the offsets
  survive a round trip exactly while float64 seconds resolve a nanosecond
  (times within 2**23 s, 97 days, of zero), as in a CSV file.

- a metadata record ``imuarray`` (written before the first message, so a
  truncated file still has it) with the board description (JSON), the
  units, the library version, ``n_accel``, ``n_gyro``, ``has_pose`` and the
  log's own metadata (JSON);
- zstd-compressed chunks of about 1 MiB, with the usual indexes and summary.

Every record other than the frames' is encoded by the ``mcap`` package's
record classes (:mod:`mcap.records`), and every record read is parsed by
them; the files read back with ``mcap``'s own readers. Two things stay here,
because the ``mcap`` package does not do them:

- Writing lays the frames, their message records and message indexes out
  with numpy in one pass (:class:`~imuarray.datasets._mcap_frames.FrameLayout`:
  fixed-size fields make every frame the same length) and compresses the
  chunks at a chosen zstd level; ``mcap.writer.Writer`` takes one message
  per Python call (2.3 times the CPU time for the same frames,
  ``benchmarks/bench_datasets.py``) and compresses at zstd's default level
  only.
- Reading walks the records in order with
  :class:`~imuarray.datasets._mcap_records.RecordReader` (no footer
  needed), so that a truncated file — a recorder that crashed — is recovered
  up to its last whole message, partial last chunk included, with a
  warning; frames are decoded in vectorised batches, and frames that are not
  in the writer's fixed layout fall back to the protobuf decoder. (Inside a
  cut-off zstd chunk only whole zstd blocks decode — 128 KiB of records,
  ≈ 80 frames of a 32-IMU board — so the frames of the block the cut falls
  in are lost with it.)

``truth`` is not stored.
"""

from __future__ import annotations

import json
import os
import struct
import warnings
import zlib
from pathlib import Path

import numpy as np
from mcap.opcode import Opcode
from mcap.records import Message

from imuarray import __version__
from imuarray._plain import plain
from imuarray.datasets._mcap_frames import (SCHEMA_NAME, FrameClass, FrameLayout, check_schema,
                                            frame_descriptor_set)
from imuarray.datasets._mcap_records import (MAGIC, MESSAGE_HEADER_SIZE, MessageBlock,
                                             RecordReader)
from imuarray.datasets.board import Board
from imuarray.datasets.log import ArrayLog, Sample
from imuarray.errors import FormatError

__all__ = ["write_mcap", "read_mcap", "iter_mcap", "SCHEMA_NAME", "TOPIC",
           "frame_descriptor_set", "FrameClass"]

TOPIC = "/imuarray/frames"
METADATA_NAME = "imuarray"
FORMAT_VERSION = "1"
UNITS = {"time": "s (ns in the messages)", "accel": "m/s^2", "gyro": "rad/s",
         "positions": "m", "frame": "board"}
_CHUNK_SIZE = 1 << 20
_BATCH = 2048  # frames decoded at a time by iter_mcap
_CHANNEL_ID = 0

# ---------------------------------------------------------------- writing
def metadata_json(metadata):
    """A log's metadata as JSON (numpy scalars and arrays become plain values).

    Examples
    --------
    >>> import numpy as np
    >>> metadata_json({"seed": np.int64(3), "gain": np.array([1.0, 2.0])})
    '{"seed": 3, "gain": [1.0, 2.0]}'
    """
    try:
        return json.dumps(plain(metadata, "the log's metadata", holder="an MCAP file"))
    except ValueError as exc:
        raise ValueError(f"the log's metadata cannot be stored: {exc}") from None


def _time_to_ns(time):
    return np.round(np.asarray(time, dtype=float) * 1e9).astype(np.int64)


def _record(rec):
    """Bytes of one mcap.records record."""
    from mcap.data_stream import RecordBuilder

    builder = RecordBuilder()
    rec.write(builder)
    return builder.end()


class _Out:
    """A binary file that knows its offset."""

    def __init__(self, f):
        self.f, self.pos = f, 0

    def write(self, data):
        self.f.write(data)
        self.pos += len(data)


def _message_records(layout, log, time_ns, log_times, channel_id):
    """The message records of all frames (opcode, length, channel, sequence,
    log and publish time, payload), laid out by numpy in one array: every
    frame has the same size. Returns a structured array, shape (n,)."""
    n, size = time_ns.shape[0], layout.size
    rec_dtype = np.dtype([("op", "u1"), ("len", "<u8"), ("channel", "<u2"), ("seq", "<u4"),
                          ("log_time", "<u8"), ("publish_time", "<u8"), ("data", "u1", (size,))])
    recs = np.empty(n, dtype=rec_dtype)
    recs["op"], recs["channel"] = Opcode.MESSAGE, channel_id
    recs["len"] = MESSAGE_HEADER_SIZE - 9 + size
    recs["seq"] = np.arange(n) & 0xFFFFFFFF
    recs["log_time"] = recs["publish_time"] = log_times
    layout.encode(time_ns, log.accel, log.gyro, log.accel_valid, log.gyro_valid, log.pose,
                  out=recs["data"], **_axis_masks(log), **_reading_offsets(log, time_ns))
    return recs


def _axis_masks(log):
    """The per-axis masks to write: none when they say no more than the
    triad masks (every triad all valid or all invalid), else both (a missing
    one from its triads)."""
    if all(axis is None or np.array_equal(axis.any(axis=-1), axis.all(axis=-1))
           for axis in (log.accel_axis_valid, log.gyro_axis_valid)):
        return {}
    out = {}
    for name, triad in (("accel_axis_valid", log.accel_valid),
                        ("gyro_axis_valid", log.gyro_valid)):
        axis = getattr(log, name)
        out[name] = (np.broadcast_to(triad[..., None], triad.shape + (3,))
                     if axis is None else axis)
    return out


def _reading_offsets(log, time_ns):
    """Each IMU's reading instant minus its frame's time, integer ns (none
    without reading instants). The difference of the two float times is
    exact (they are close), so only its rounding to the ns is lost, at any
    magnitude of the times; ``time_ns`` (rounded on its own) is not used."""
    if log.reading_time is None:
        return {}
    return {"reading_offset_ns": _time_to_ns(log.reading_time - log.time[:, None])}


def _write_chunks(out, recs, channel_id, level):
    """Chunks of ~1 MiB of message records, each followed by its message
    index. Returns the chunk indexes."""
    import zstandard
    from mcap.records import Chunk, ChunkIndex

    n, log_times = recs.shape[0], recs["log_time"]
    per_chunk = max(1, _CHUNK_SIZE // recs.dtype.itemsize)
    compressor = zstandard.ZstdCompressor(level=level)
    index_dtype = np.dtype([("time", "<u8"), ("offset", "<u8")])
    indexes = []
    for lo in range(0, n, per_chunk):
        block = recs[lo:lo + per_chunk]
        data = block.view(np.uint8)  # contiguous: compressed and summed in place
        packed = compressor.compress(data)
        t0, t1 = int(log_times[lo]), int(log_times[lo + len(block) - 1])
        chunk = _record(Chunk(message_start_time=t0, message_end_time=t1,
                              uncompressed_size=len(data), uncompressed_crc=zlib.crc32(data),
                              compression="zstd", data=packed))
        start = out.pos
        out.write(chunk)
        # message index: opcode, length, channel, byte length, (time, offset) pairs
        pairs = np.empty(len(block), dtype=index_dtype)
        pairs["time"] = block["log_time"]
        pairs["offset"] = np.arange(len(block), dtype=np.uint64) * recs.dtype.itemsize
        body = struct.pack("<HI", channel_id, pairs.nbytes) + pairs.tobytes()
        index_start = out.pos
        out.write(struct.pack("<BQ", Opcode.MESSAGE_INDEX, len(body)) + body)
        indexes.append(ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=start,
            chunk_length=len(chunk), message_index_offsets={channel_id: index_start},
            message_index_length=out.pos - index_start, compression="zstd",
            compressed_size=len(packed), uncompressed_size=len(data)))
    return indexes


def _write_file(f, recs, meta, level):
    """A complete MCAP file: header, metadata, schema, channel, chunks with
    message indexes, data end, summary (schema, channel, statistics, chunk
    and metadata indexes), summary offsets and footer."""
    from mcap.records import (Channel, DataEnd, Footer, Header, Metadata, MetadataIndex,
                              Schema, Statistics, SummaryOffset)

    out = _Out(f)
    out.write(MAGIC)
    out.write(_record(Header(profile="", library=f"imuarray {meta['library_version']}")))
    meta_start = out.pos
    out.write(_record(Metadata(name=METADATA_NAME, metadata=meta)))
    meta_index = MetadataIndex(offset=meta_start, length=out.pos - meta_start,
                               name=METADATA_NAME)
    schema = Schema(id=1, name=SCHEMA_NAME, encoding="protobuf", data=frame_descriptor_set())
    channel = Channel(id=_CHANNEL_ID, schema_id=1, topic=TOPIC, message_encoding="protobuf",
                      metadata={})
    out.write(_record(schema) + _record(channel))
    chunk_indexes = _write_chunks(out, recs, channel.id, level)
    log_times = recs["log_time"]
    out.write(_record(DataEnd(data_section_crc=0)))

    n = len(log_times)
    stats = Statistics(
        message_count=n, schema_count=1, channel_count=1, attachment_count=0,
        metadata_count=1, chunk_count=len(chunk_indexes),
        message_start_time=int(log_times[0]) if n else 0,
        message_end_time=int(log_times[-1]) if n else 0,
        channel_message_counts={channel.id: n})
    summary_start = out.pos
    groups = [(Opcode.SCHEMA, [schema]), (Opcode.CHANNEL, [channel]),
              (Opcode.STATISTICS, [stats]), (Opcode.CHUNK_INDEX, chunk_indexes),
              (Opcode.METADATA_INDEX, [meta_index])]
    summary, offsets = bytearray(), []
    for opcode, records in groups:
        start = len(summary)
        summary += b"".join(_record(r) for r in records)
        offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                     group_length=len(summary) - start))
    summary_offset_start = summary_start + len(summary)
    summary += b"".join(_record(o) for o in offsets)
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start),
                     zlib.crc32(bytes(summary)))
    out.write(bytes(summary))
    out.write(_record(Footer(summary_start=summary_start,
                             summary_offset_start=summary_offset_start, summary_crc=crc)))
    out.write(MAGIC)


def write_mcap(log, path, *, level=1):
    """Write an array log to an MCAP file (see the module docstring).

    Times are stored as integer nanoseconds (rounded), so they read back
    within 0.5 ns; readings, masks and pose labels exactly. The records other
    than the frames come from the ``mcap`` library's record classes; the
    frames, their message records and indexes are laid out by numpy.

    Parameters
    ----------
    log : ArrayLog
    path : str or os.PathLike
        Overwritten if it exists.
    level : int, keyword-only
        Zstandard level. 1 (default) compresses 32 IMUs × 100,000 samples in
        ~0.6 s of CPU against ~0.9 s for 3 (the mcap library's default) at
        the same size on simulated noise; 3 makes real MIMU4444 recordings
        ~15 % smaller (5.4 instead of 6.4 MB per run).

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import os, tempfile
    >>> from imuarray.datasets import mimu4444, simulate
    >>> log = simulate(mimu4444(), duration=1.0, rate=100.0, seed=0, n_poses=0)
    >>> path = write_mcap(log, os.path.join(tempfile.mkdtemp(), "log.mcap"))
    >>> back = read_mcap(path)
    >>> bool((back.accel == log.accel).all()), back.board == log.board
    (True, True)
    """
    if not isinstance(log, ArrayLog):
        raise ValueError(f"write_mcap needs an ArrayLog; got {type(log).__name__}")
    path = Path(os.fspath(path))
    time_ns = _time_to_ns(log.time)
    if log.n_samples > 1 and np.any(np.diff(time_ns) <= 0):
        raise ValueError("two samples are closer than 1 ns; MCAP stores integer ns")
    offset = min(0, int(time_ns[0])) if log.n_samples else 0
    has_axis = bool(_axis_masks(log))
    layout = FrameLayout(log.n_accel, log.n_gyro, log.pose is not None, has_axis,
                         log.reading_time is not None)
    recs = _message_records(layout, log, time_ns, time_ns - offset, _CHANNEL_ID)
    meta = {"board": json.dumps(log.board.to_dict()), "units": json.dumps(UNITS),
            "library_version": __version__, "format_version": FORMAT_VERSION,
            "n_accel": str(log.n_accel), "n_gyro": str(log.n_gyro),
            "has_pose": "true" if layout.has_pose else "false",
            "log_time_offset_ns": str(offset), "metadata": metadata_json(log.metadata)}
    if has_axis:
        meta["has_axis_valid"] = "true"
    if layout.has_reading:
        meta["has_reading_time"] = "true"
    with open(path, "wb") as f:
        _write_file(f, recs, meta, level)
    return path


class _FrameStream:
    """Frames of our channel, in batches of decoded arrays."""

    def __init__(self, path, start=None, end=None):
        self.reader = RecordReader(path)
        self.source = str(self.reader.path)
        self.start, self.end = start, end
        self.layout = self.board = self.meta = None
        self.n_frames = 0

    def _setup(self, cid):
        r = self.reader
        if cid not in r.channels:
            raise FormatError(f"{self.source}: a message on channel {cid}, which no Channel "
                              f"record declares (corrupt file)")
        channel = r.channels[cid]
        schema = r.schemas.get(channel.schema_id)
        if channel.message_encoding != "protobuf" or schema is None or \
                not check_schema(schema.name, schema.encoding, schema.data, self.source):
            return False
        meta = r.metadata.get(METADATA_NAME)
        if meta is None:
            raise FormatError(f"{self.source}: no '{METADATA_NAME}' metadata record before "
                              f"the first frame, so the board is unknown")
        try:
            self.board = Board.from_dict(json.loads(meta["board"]))
            has_pose = meta.get("has_pose") == "true"
            self.offset = int(meta.get("log_time_offset_ns", "0"))
            self.user_metadata = json.loads(meta.get("metadata", "{}"))
        except (KeyError, ValueError) as exc:
            raise FormatError(f"{self.source}: unreadable '{METADATA_NAME}' metadata ({exc})") \
                from None
        self.meta = meta
        self.layout = FrameLayout(self.board.n_accel, self.board.n_gyro, has_pose,
                                  meta.get("has_axis_valid") == "true",
                                  meta.get("has_reading_time") == "true")
        return True

    def batches(self, batch):
        """Yield dicts of decoded arrays, ``batch`` frames at a time (the
        last one of each chunk may be shorter)."""
        start_ns = None if self.start is None else int(np.floor(self.start * 1e9))
        end_ns = None if self.end is None else int(np.ceil(self.end * 1e9))
        ours, others, datas = set(), set(), []

        def bounds():  # in log time, known once the metadata (offset) is
            if self.layout is None:
                return None, None
            return (None if start_ns is None else start_ns - self.offset,
                    None if end_ns is None else end_ns - self.offset)

        def accept(cid):
            if cid in ours:
                return True
            if cid not in others:
                if self.layout is None and self._setup(cid):
                    ours.add(cid)
                    return True
                others.add(cid)
            return False

        for record in self.reader.records(bounds, blocks=True):
            if isinstance(record, MessageBlock):
                cids, payloads = record.channel_ids, record.payloads
                if (cids == cids[0]).all():
                    if accept(int(cids[0])):
                        if datas:
                            yield self._decode(datas, start_ns, end_ns)
                            datas = []
                        for lo in range(0, payloads.shape[0], batch):
                            yield self._decode(payloads[lo:lo + batch], start_ns, end_ns)
                    continue
                datas.extend(row.tobytes() for row, c in zip(payloads, cids) if accept(int(c)))
            elif isinstance(record, Message) and accept(record.channel_id):
                datas.append(record.data)
            if len(datas) >= batch:
                yield self._decode(datas, start_ns, end_ns)
                datas = []
        if datas:
            yield self._decode(datas, start_ns, end_ns)
        if self.layout is None:
            self._no_frames()

    def _decode(self, datas, start_ns, end_ns):
        out = self.layout.decode(datas, self.source)
        keep = np.ones(out["time_ns"].shape[0], dtype=bool)
        if start_ns is not None:
            keep &= out["time_ns"] >= start_ns
        if end_ns is not None:
            keep &= out["time_ns"] < end_ns
        if not keep.all():
            out = {k: v[keep] for k, v in out.items()}
        self.n_frames += int(keep.sum())
        return out

    def _no_frames(self):
        r = self.reader
        if not r.channels and r.truncated:
            raise FormatError(f"{self.source}: truncated before the first frame")
        if any(self._setup(cid) for cid in r.channels):
            return  # our channel, but an empty log
        found = sorted({f"{c.topic} ({getattr(r.schemas.get(c.schema_id), 'name', 'no schema')})"
                        for c in r.channels.values()})
        if found:
            raise FormatError(f"{self.source}: no {SCHEMA_NAME} channel; the file holds "
                              f"{', '.join(found)} — for ROS 2 sensor_msgs/msg/Imu "
                              f"recordings use read_ros2_mcap")
        self.board = Board.from_dict(json.loads(r.metadata[METADATA_NAME]["board"])) \
            if METADATA_NAME in r.metadata else None
        if self.board is None:
            raise FormatError(f"{self.source}: an MCAP file without any imuarray data")

    def warn_if_truncated(self):
        if self.reader.truncated:
            warnings.warn(f"{self.source}: the MCAP file is truncated (a recorder that "
                          f"stopped without finishing it?); recovered {self.n_frames} "
                          f"samples up to the last whole message", stacklevel=3)


def read_mcap(path):
    """Read an MCAP file written by :func:`write_mcap` into an :class:`ArrayLog`.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    ArrayLog
        ``metadata`` is the written log's metadata plus ``mcap`` (the
        file's ``imuarray`` metadata record: library version, units, …).

    Raises
    ------
    FormatError
        Not an MCAP file, no ``imuarray.ArrayFrame`` channel (a foreign
        schema), or undecodable frames.

    Warns
    -----
    UserWarning
        If the file is truncated, naming how many samples were recovered;
        if frames repeat a time (the first of each kept), naming how many.

    Examples
    --------
    >>> import os, tempfile, warnings
    >>> from imuarray.datasets import mimu4444, simulate
    >>> log = simulate(mimu4444(corners=True), duration=20.0, rate=100.0, seed=0, n_poses=0)
    >>> path = write_mcap(log, os.path.join(tempfile.mkdtemp(), "log.mcap"))
    >>> data = open(path, "rb").read()
    >>> with open(path, "wb") as f:  # a recorder that died mid-file
    ...     _ = f.write(data[:len(data) // 2])
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     part = read_mcap(path)
    >>> 0 < part.n_samples < 2000, "recovered" in str(caught[0].message)
    (True, True)
    """
    stream = _FrameStream(path)
    parts = list(stream.batches(1 << 16))
    stream.warn_if_truncated()
    if parts:
        cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    else:
        K, G = stream.board.n_accel, stream.board.n_gyro
        cat = {"time_ns": np.zeros(0, np.int64), "accel": np.zeros((0, K, 3)),
               "gyro": np.zeros((0, G, 3)), "accel_valid": np.zeros((0, K), bool),
               "gyro_valid": np.zeros((0, G), bool), "pose": np.zeros(0, np.int64)}
        if stream.layout is not None and stream.layout.has_axis:
            cat.update(accel_axis_valid=np.zeros((0, K, 3), bool),
                       gyro_axis_valid=np.zeros((0, G, 3), bool))
        if stream.layout is not None and stream.layout.has_reading:
            cat.update(reading_offset_ns=np.zeros((0, K), np.int64))
    order = np.argsort(cat["time_ns"], kind="stable")
    if np.any(order != np.arange(order.size)):  # a foreign writer may interleave
        cat = {k: v[order] for k, v in cat.items()}
    dup = np.flatnonzero(np.diff(cat["time_ns"]) == 0) + 1
    if dup.size:  # or repeat a frame: keep the first, as the data.bin reader does
        warnings.warn(f"{stream.source}: skipped {dup.size} frame(s) that repeat the time of "
                      f"the frame before; kept the first of each", stacklevel=2)
        cat = {k: np.delete(v, dup, axis=0) for k, v in cat.items()}
    metadata = dict(getattr(stream, "user_metadata", {}) or {})
    metadata["mcap"] = dict(stream.meta or {})
    metadata["mcap"].pop("metadata", None)
    has_pose = stream.layout is not None and stream.layout.has_pose
    return ArrayLog(cat["time_ns"] * 1e-9, cat["accel"], cat["gyro"], board=stream.board,
                    accel_valid=cat["accel_valid"], gyro_valid=cat["gyro_valid"],
                    pose=cat["pose"] if has_pose else None, metadata=metadata,
                    accel_axis_valid=cat.get("accel_axis_valid"),
                    gyro_axis_valid=cat.get("gyro_axis_valid"),
                    reading_time=_reading_time(cat))


def _reading_time(frames):
    """Each IMU's reading instant, s, shape (n, K), from decoded frames: the
    frame time in s plus field 9 (so that the instant minus the frame time
    gives field 9 back to the ns, as in a CSV file); None without field 9."""
    if "reading_offset_ns" not in frames:
        return None
    return (frames["time_ns"] * 1e-9)[:, None] + frames["reading_offset_ns"] * 1e-9


def iter_mcap(path, *, start=None, end=None):
    """Stream the samples of an MCAP file lazily, with bounded memory.

    Reads one chunk (≈ 1 MiB) at a time and decodes its frames in batches;
    chunks outside ``[start, end)`` are skipped without decompression.

    Parameters
    ----------
    path : str or os.PathLike
    start, end : float, optional, keyword-only
        Time window, s (``start <= time < end``).

    Yields
    ------
    Sample
        ``time`` s, ``accel`` (K, 3) m/s², ``gyro`` (G, 3) rad/s,
        masks (K,), (G,), and ``reading_time`` (K,) s where the file
        carries reading instants (None otherwise), the values
        :func:`read_mcap` gives.

    Examples
    --------
    >>> import os, tempfile
    >>> from imuarray.datasets import mimu4444, simulate
    >>> log = simulate(mimu4444(corners=True), duration=1.0, rate=100.0, seed=0, n_poses=0)
    >>> path = write_mcap(log, os.path.join(tempfile.mkdtemp(), "log.mcap"))
    >>> samples = list(iter_mcap(path, start=0.5))
    >>> len(samples), samples[0].accel.shape, round(samples[0].time, 9)
    (50, (8, 3), 0.5)
    """
    stream = _FrameStream(path, start, end)
    for out in stream.batches(_BATCH):
        t = out["time_ns"] * 1e-9
        a, g, av, gv = out["accel"], out["gyro"], out["accel_valid"], out["gyro_valid"]
        rt = _reading_time(out)
        for i in range(t.shape[0]):
            yield Sample(float(t[i]), a[i], g[i], av[i], gv[i], None if rt is None else rt[i])
    stream.warn_if_truncated()
