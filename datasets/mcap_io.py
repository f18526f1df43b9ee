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
      }

- a metadata record ``imuarray`` (written before the first message, so a
  truncated file still has it) with the board description (JSON), the
  units, the library version, ``n_accel``, ``n_gyro``, ``has_pose`` and the
  log's own metadata (JSON);
- zstd-compressed chunks of about 1 MiB, with the usual indexes and summary.

Writing lays the frames, their message records and message indexes out
with numpy in one pass (fixed-size ``sfixed64``/packed fields make every
frame the same length) and takes every other record from the ``mcap``
library's record classes; the files read back with ``mcap``'s own readers.
Reading walks the records with a small sequential reader of
its own (no footer needed), so that a truncated file — a recorder that
crashed — is recovered up to its last whole message, partial last chunk
included, with a warning, and frames are decoded in vectorised batches;
frames that are not in the writer's fixed layout fall back to the protobuf
decoder. ``truth`` is not stored. (Inside a cut-off zstd chunk only whole
zstd blocks decode — 128 KiB of records, ≈ 80 frames of a 32-IMU board — so
the frames of the block the cut falls in are lost with it.)
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import struct
import warnings
import zlib
from pathlib import Path

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError

from imuarray.datasets.board import Board
from imuarray.datasets.log import ArrayLog, Sample
from imuarray.errors import FormatError

__all__ = ["write_mcap", "read_mcap", "iter_mcap", "SCHEMA_NAME", "TOPIC",
           "frame_descriptor_set", "FrameClass"]

SCHEMA_NAME = "imuarray.ArrayFrame"
TOPIC = "/imuarray/frames"
METADATA_NAME = "imuarray"
FORMAT_VERSION = "1"
UNITS = {"time": "s (ns in the messages)", "accel": "m/s^2", "gyro": "rad/s",
         "positions": "m", "frame": "board"}
MAGIC = b"\x89MCAP0\r\n"
_CHUNK_SIZE = 1 << 20
_BATCH = 2048  # frames decoded at a time by iter_mcap
_CHANNEL_ID = 0

# opcodes of the MCAP records read here
_HEADER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _METADATA, _DATA_END = 1, 3, 4, 5, 6, 12, 15
_BULK = -1  # not an MCAP opcode: a chunk's worth of equal-size message records


# ------------------------------------------------------------------ schema
def _field(m, name, number, ftype, repeated=False):
    F = descriptor_pb2.FieldDescriptorProto
    m.field.add(name=name, number=number, type=ftype,
                label=F.LABEL_REPEATED if repeated else F.LABEL_OPTIONAL)


def _file_descriptor():
    F = descriptor_pb2.FieldDescriptorProto
    fd = descriptor_pb2.FileDescriptorProto(
        name="imuarray/array_frame.proto", package="imuarray", syntax="proto3")
    m = fd.message_type.add(name="ArrayFrame")
    _field(m, "time_ns", 1, F.TYPE_SFIXED64)
    _field(m, "accel", 2, F.TYPE_DOUBLE, repeated=True)
    _field(m, "gyro", 3, F.TYPE_DOUBLE, repeated=True)
    _field(m, "accel_valid", 4, F.TYPE_BOOL, repeated=True)
    _field(m, "gyro_valid", 5, F.TYPE_BOOL, repeated=True)
    _field(m, "pose", 6, F.TYPE_SFIXED32)
    return fd


_FILE_DESCRIPTOR = _file_descriptor()
_POOL = descriptor_pool.DescriptorPool()
_POOL.Add(_FILE_DESCRIPTOR)
#: The generated protobuf message class of one frame.
FrameClass = message_factory.GetMessageClass(_POOL.FindMessageTypeByName(SCHEMA_NAME))
_FIELDS = {(f.name, f.number, f.type) for f in _FILE_DESCRIPTOR.message_type[0].field}


def frame_descriptor_set():
    """The serialised ``FileDescriptorSet`` embedded as the schema (bytes)."""
    return descriptor_pb2.FileDescriptorSet(file=[_FILE_DESCRIPTOR]).SerializeToString()


def _check_schema(name, encoding, data, source):
    """FormatError unless the schema is (compatible with) ours."""
    if name != SCHEMA_NAME or encoding != "protobuf":
        return False
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(bytes(data))
        msgs = {f"{fd.package}.{m.name}": m for fd in fds.file for m in fd.message_type}
        fields = {(f.name, f.number, f.type) for f in msgs[SCHEMA_NAME].field}
    except (DecodeError, KeyError) as exc:
        raise FormatError(f"{source}: schema {SCHEMA_NAME} is unreadable ({exc!r})") from None
    if not fields >= {f for f in _FIELDS if f[0] != "pose"}:
        raise FormatError(f"{source}: schema {SCHEMA_NAME} has other fields than "
                          f"this version of imuarray writes: {sorted(fields, key=repr)}")
    return True


# ----------------------------------------------------- fixed frame layout
def _varint(v):
    out = bytearray()
    while True:
        byte, v = v & 0x7F, v >> 7
        out.append(byte | (0x80 if v else 0))
        if not v:
            return bytes(out)


class _Layout:
    """Byte layout of a frame as :func:`write_mcap` encodes it: every field
    present, so every frame of a file has the same length ``size``."""

    def __init__(self, n_accel, n_gyro, has_pose):
        parts = []  # (name, header bytes, payload length)
        parts.append(("time_ns", b"\x09", 8))
        parts.append(("accel", b"\x12" + _varint(24 * n_accel), 24 * n_accel))
        parts.append(("gyro", b"\x1a" + _varint(24 * n_gyro), 24 * n_gyro))
        parts.append(("accel_valid", b"\x22" + _varint(n_accel), n_accel))
        parts.append(("gyro_valid", b"\x2a" + _varint(n_gyro), n_gyro))
        if has_pose:
            parts.append(("pose", b"\x35", 4))
        self.n_accel, self.n_gyro, self.has_pose = n_accel, n_gyro, has_pose
        self.slices, header_cols, header_vals = {}, [], []
        off = 0
        for name, head, length in parts:
            header_cols.extend(range(off, off + len(head)))
            header_vals.extend(head)
            off += len(head)
            self.slices[name] = slice(off, off + length)
            off += length
        self.size = off
        self.header_cols = np.array(header_cols)
        self.header_vals = np.array(header_vals, dtype=np.uint8)

    def encode(self, time_ns, accel, gyro, accel_valid, gyro_valid, pose, out=None):
        """All frames at once, shape (n, size) uint8 (into ``out`` if given)."""
        n = time_ns.shape[0]
        buf = np.empty((n, self.size), dtype=np.uint8) if out is None else out
        if n == 0:
            return buf
        buf[:, self.header_cols] = self.header_vals
        cols = {"time_ns": time_ns.astype("<i8"), "accel": accel.astype("<f8"),
                "gyro": gyro.astype("<f8"), "accel_valid": accel_valid.astype(np.uint8),
                "gyro_valid": gyro_valid.astype(np.uint8)}
        if self.has_pose:
            cols["pose"] = pose.astype("<i4")
        for name, values in cols.items():
            buf[:, self.slices[name]] = np.ascontiguousarray(values).reshape(n, -1).view(np.uint8)
        return buf

    def decode(self, datas, source):
        """Decode frame payloads into arrays: a list of bytes, or an (n, m)
        uint8 array of n payloads of m bytes each."""
        if isinstance(datas, np.ndarray):
            if datas.shape[1] == self.size:
                return self._decode_fixed(datas, source)
            datas = [row.tobytes() for row in datas]
        n = len(datas)
        fixed = np.fromiter((len(d) == self.size for d in datas), dtype=bool, count=n)
        idx = np.flatnonzero(fixed)
        if idx.size == n:
            return self._decode_fixed(
                np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(n, self.size), source,
                datas)
        out = self._empty(n)
        if idx.size:
            part = self._decode_fixed(np.frombuffer(b"".join(datas[i] for i in idx),
                                                    dtype=np.uint8).reshape(-1, self.size),
                                      source, [datas[i] for i in idx])
            for k, v in part.items():
                out[k][idx] = v
        for i in np.flatnonzero(~fixed):  # frames from another encoder
            self._decode_one(datas[i], i, out, source)
        return out

    def _empty(self, n):
        K, G = self.n_accel, self.n_gyro
        return {"time_ns": np.zeros(n, dtype=np.int64), "accel": np.empty((n, K, 3)),
                "gyro": np.empty((n, G, 3)), "accel_valid": np.empty((n, K), dtype=bool),
                "gyro_valid": np.empty((n, G), dtype=bool), "pose": np.zeros(n, dtype=np.int64)}

    def _decode_fixed(self, buf, source, datas=None):
        """Decode payloads of the writer's length; those whose field headers
        differ (another encoder, same length by chance) go to protobuf."""
        n, K, G = buf.shape[0], self.n_accel, self.n_gyro
        ok = (buf[:, self.header_cols] == self.header_vals).all(axis=1)
        s = self.slices
        out = {"time_ns": buf[:, s["time_ns"]].copy().view("<i8")[:, 0].astype(np.int64),
               "accel": buf[:, s["accel"]].copy().view("<f8").reshape(n, K, 3),
               "gyro": buf[:, s["gyro"]].copy().view("<f8").reshape(n, G, 3),
               "accel_valid": buf[:, s["accel_valid"]] != 0,
               "gyro_valid": buf[:, s["gyro_valid"]] != 0,
               "pose": (buf[:, s["pose"]].copy().view("<i4")[:, 0].astype(np.int64)
                        if self.has_pose else np.zeros(n, dtype=np.int64))}
        for i in np.flatnonzero(~ok):
            self._decode_one(datas[i] if datas is not None else buf[i].tobytes(), i, out,
                             source)
        return out

    def _decode_one(self, data, i, out, source):
        try:
            m = FrameClass.FromString(bytes(data))
        except DecodeError as exc:
            raise FormatError(f"{source}: frame {i} is not an {SCHEMA_NAME} ({exc})") from None
        K, G = self.n_accel, self.n_gyro
        for name, count in (("accel", 3 * K), ("gyro", 3 * G)):
            values = np.asarray(getattr(m, name), dtype=float)
            if values.size != count:
                raise FormatError(f"{source}: frame {i} has {values.size} {name} values; "
                                  f"the board needs {count}")
            out[name][i] = values.reshape(-1, 3)
        for name, count in (("accel_valid", K), ("gyro_valid", G)):
            values = np.asarray(getattr(m, name), dtype=bool)
            if values.size not in (0, count):
                raise FormatError(f"{source}: frame {i} has {values.size} {name} flags; "
                                  f"the board needs {count}")
            out[name][i] = values if values.size else True  # absent: all valid
        out["time_ns"][i] = m.time_ns
        out["pose"][i] = m.pose


# ---------------------------------------------------------------- writing
def _library_version():
    try:
        return importlib.metadata.version("imuarray")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover
        return "unknown"


def _plain(value):
    """JSON fallback for numpy scalars and arrays in user metadata."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"metadata value {value!r} of type {type(value).__name__} "
                    f"is not JSON-serialisable")


def metadata_json(metadata):
    """A log's metadata as JSON (numpy scalars and arrays become plain values).

    Examples
    --------
    >>> import numpy as np
    >>> metadata_json({"seed": np.int64(3), "gain": np.array([1.0, 2.0])})
    '{"seed": 3, "gain": [1.0, 2.0]}'
    """
    try:
        return json.dumps(metadata, default=_plain)
    except (TypeError, ValueError) as exc:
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
    recs["op"], recs["len"], recs["channel"] = _MESSAGE, 22 + size, channel_id
    recs["seq"] = np.arange(n) & 0xFFFFFFFF
    recs["log_time"] = recs["publish_time"] = log_times
    layout.encode(time_ns, log.accel, log.gyro, log.accel_valid, log.gyro_valid, log.pose,
                  out=recs["data"])
    return recs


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
        out.write(struct.pack("<BQ", 7, len(body)) + body)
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
    groups = [(_SCHEMA, [schema]), (_CHANNEL, [channel]), (0x0B, [stats]),
              (0x08, chunk_indexes), (0x0D, [meta_index])]
    summary, offsets = bytearray(), []
    for opcode, records in groups:
        start = len(summary)
        summary += b"".join(_record(r) for r in records)
        offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                     group_length=len(summary) - start))
    summary_offset_start = summary_start + len(summary)
    summary += b"".join(_record(o) for o in offsets)
    crc = zlib.crc32(struct.pack("<BQQQ", 0x02, 20, summary_start, summary_offset_start),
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
    layout = _Layout(log.n_accel, log.n_gyro, log.pose is not None)
    recs = _message_records(layout, log, time_ns, time_ns - offset, _CHANNEL_ID)
    meta = {"board": json.dumps(log.board.to_dict()), "units": json.dumps(UNITS),
            "library_version": _library_version(), "format_version": FORMAT_VERSION,
            "n_accel": str(log.n_accel), "n_gyro": str(log.n_gyro),
            "has_pose": "true" if layout.has_pose else "false",
            "log_time_offset_ns": str(offset), "metadata": metadata_json(log.metadata)}
    with open(path, "wb") as f:
        _write_file(f, recs, meta, level)
    return path


# ---------------------------------------------------------------- reading
class _Reader:
    """Sequential reader of the data section of an MCAP file.

    Needs no footer or index: walks the records from the start, expands
    chunks (zstd, lz4 or none, CRC-checked), and on a truncated file
    recovers the whole records of the last, partial chunk. After iterating,
    ``truncated`` tells whether the data section ended early.
    """

    def __init__(self, path):
        self.path = Path(os.fspath(path))
        self.truncated = False
        self.schemas = {}  # id -> (name, encoding, data)
        self.channels = {}  # id -> (schema_id, topic, encoding)
        self.metadata = {}  # name -> dict

    def records(self, bounds=None, *, bulk=False):
        """Yield ``(opcode, buf, begin, end)`` per record; the content is
        ``buf[begin:end]``. ``bounds()``, called at every chunk, gives the
        log-time window ``(lo, hi)`` in ns (None: open); chunks entirely
        outside it are skipped undecompressed. With ``bulk``, a chunk that
        holds only message records of one size comes as a single
        ``(_BULK, records, 0, 0)`` with ``records`` an (m, size) uint8 array."""
        with open(self.path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise FormatError(f"{self.path}: not an MCAP file (bad magic bytes)")
            self._size = os.fstat(f.fileno()).st_size  # a length beyond it: truncated
            while True:
                head = f.read(9)
                if len(head) < 9:
                    self.truncated = True
                    return
                opcode, length = struct.unpack("<BQ", head)
                if opcode == _DATA_END:
                    return
                if opcode == _CHUNK:
                    yield from self._chunk(f, bounds() if bounds else (None, None), bulk)
                    if self.truncated:
                        return
                    continue
                content = self._read_exactly(f, length)
                if self.truncated:
                    return
                self._note(opcode, content, 0, length)
                yield opcode, content, 0, length

    def _read_exactly(self, f, n):
        data = f.read(min(n, self._size - f.tell()))
        if len(data) < n:
            self.truncated = True
        return data

    def _chunk(self, f, window, bulk):
        head = self._read_exactly(f, 32)
        if self.truncated:
            return
        t0, t1, usize, crc, clen = struct.unpack("<QQQII", head)
        compression = self._read_exactly(f, clen).decode("utf-8", "replace")
        size = self._read_exactly(f, 8)
        if self.truncated:
            return
        (dlen,) = struct.unpack("<Q", size)
        lo, hi = window
        if (lo is not None and t1 < lo) or (hi is not None and t0 >= hi):
            f.seek(min(dlen, self._size - f.tell()), os.SEEK_CUR)  # schema, channel first
            return
        data = self._read_exactly(f, dlen)
        if len(data) < dlen:
            self.truncated = True
            data = self._partial(data, compression)
        else:
            data = self._decompress(data, compression, usize)
            if crc and zlib.crc32(data) != crc:
                raise FormatError(f"{self.path}: a chunk fails its CRC check (corrupt file)")
        if bulk and len(data) >= 9 and data[0] == _MESSAGE and not self.truncated:
            # a chunk of equal-size messages only (what write_mcap makes):
            # one (m, record size) array instead of m records
            size = 9 + struct.unpack_from("<Q", data, 1)[0]
            if size >= 31 and len(data) % size == 0:
                recs = np.frombuffer(data, dtype=np.uint8).reshape(-1, size)
                if (recs[:, 0] == _MESSAGE).all() and \
                        (recs[:, 1:9].copy().view("<u8")[:, 0] == size - 9).all():
                    yield _BULK, recs, 0, 0
                    return
        pos, end = 0, len(data)
        unpack = struct.unpack_from
        while pos + 9 <= end:
            opcode, rlen = unpack("<BQ", data, pos)
            begin = pos + 9
            pos = begin + rlen
            if pos > end:
                break  # the cut-off record of a truncated chunk
            self._note(opcode, data, begin, pos)
            yield opcode, data, begin, pos

    def _decompress(self, data, compression, usize):
        try:
            if compression == "zstd":
                import zstandard
                return zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
            if compression == "lz4":
                import lz4.frame
                return lz4.frame.decompress(data)
            if compression == "":
                return data
        except Exception as exc:  # noqa: BLE001 - any decoder failure is a bad file
            raise FormatError(f"{self.path}: a {compression} chunk does not decompress "
                              f"({exc})") from None
        raise FormatError(f"{self.path}: unsupported chunk compression {compression!r}")

    def _partial(self, data, compression):
        """What a cut-off chunk still yields: the whole zstd blocks before
        the cut (uncompressed chunks: every byte; lz4: nothing)."""
        if compression == "":
            return data
        if compression == "zstd":
            import zstandard
            try:
                return zstandard.ZstdDecompressor().decompressobj().decompress(data)
            except zstandard.ZstdError:
                return b""
        return b""

    def _note(self, opcode, buf, begin, end):
        try:
            self._parse_note(opcode, buf, begin, end)
        except (struct.error, UnicodeDecodeError) as exc:
            raise FormatError(f"{self.path}: a malformed record (opcode {opcode}: {exc}); "
                              "the file is corrupt") from None

    def _parse_note(self, opcode, buf, begin, end):
        if opcode == _MESSAGE and end - begin < 22:
            raise struct.error(f"{end - begin} bytes, shorter than a message header")
        if opcode == _SCHEMA:
            sid, = struct.unpack_from("<H", buf, begin)
            name, p = _string(buf, begin + 2)
            encoding, p = _string(buf, p)
            (dlen,) = struct.unpack_from("<I", buf, p)
            self.schemas[sid] = (name, encoding, buf[p + 4:p + 4 + dlen])
        elif opcode == _CHANNEL:
            cid, sid = struct.unpack_from("<HH", buf, begin)
            topic, p = _string(buf, begin + 4)
            encoding, p = _string(buf, p)
            self.channels[cid] = (sid, topic, encoding)
        elif opcode == _METADATA:
            name, p = _string(buf, begin)
            (mlen,) = struct.unpack_from("<I", buf, p)
            p += 4
            stop, entries = p + mlen, {}
            while p < stop:
                key, p = _string(buf, p)
                entries[key], p = _string(buf, p)
            self.metadata[name] = entries


def _string(buf, pos):
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]).decode("utf-8"), pos + 4 + n


class _FrameStream:
    """Frames of our channel, in batches of decoded arrays."""

    def __init__(self, path, start=None, end=None):
        self.reader = _Reader(path)
        self.source = str(self.reader.path)
        self.start, self.end = start, end
        self.layout = self.board = self.meta = None
        self.n_frames = 0

    def _setup(self, cid):
        r = self.reader
        if cid not in r.channels:
            raise FormatError(f"{self.source}: a message on channel {cid}, which no Channel "
                              f"record declares (corrupt file)")
        sid, topic, encoding = r.channels[cid]
        name, s_enc, data = r.schemas.get(sid, ("", "", b""))
        if encoding != "protobuf" or not _check_schema(name, s_enc, data, self.source):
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
        self.layout = _Layout(self.board.n_accel, self.board.n_gyro, has_pose)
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

        for opcode, buf, b, e in self.reader.records(bounds, bulk=True):
            if opcode == _BULK:
                cids = buf[:, 9:11].copy().view("<u2")[:, 0]
                if (cids == cids[0]).all():
                    if accept(int(cids[0])):
                        if datas:
                            yield self._decode(datas, start_ns, end_ns)
                            datas = []
                        for lo in range(0, buf.shape[0], batch):
                            yield self._decode(buf[lo:lo + batch, 31:], start_ns, end_ns)
                    continue
                datas.extend(row[31:].tobytes() for row, c in zip(buf, cids) if accept(int(c)))
            elif opcode == _MESSAGE and accept(struct.unpack_from("<H", buf, b)[0]):
                datas.append(buf[b + 22:e])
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
        found = sorted({f"{topic} ({r.schemas.get(sid, ('no schema',))[0]})"
                        for sid, topic, _ in r.channels.values()})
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
                    pose=cat["pose"] if has_pose else None, metadata=metadata)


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
        masks (K,), (G,).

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
        for i in range(t.shape[0]):
            yield Sample(float(t[i]), a[i], g[i], av[i], gv[i])
    stream.warn_if_truncated()
