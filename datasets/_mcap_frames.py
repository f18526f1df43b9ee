"""The protobuf frame of imuarray MCAP recordings and its fixed byte layout.
Internal API of :mod:`imuarray.datasets.mcap_io`.

One frame is one ``imuarray.ArrayFrame`` message (schema in
:mod:`imuarray.datasets.mcap_io`). :func:`~imuarray.datasets.mcap_io.write_mcap`
writes every field of every frame, with fixed-size ``sfixed64``/packed
fields, so all frames of a file have the same length and
:class:`FrameLayout` encodes and decodes them as one numpy array; a frame
of another length or with other field headers (another protobuf encoder,
which may omit default fields) goes to the protobuf decoder.
"""

from __future__ import annotations

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError

from imuarray.errors import FormatError

__all__ = ["SCHEMA_NAME", "FrameClass", "frame_descriptor_set", "check_schema", "FrameLayout"]

SCHEMA_NAME = "imuarray.ArrayFrame"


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
    _field(m, "accel_axis_valid", 7, F.TYPE_BOOL, repeated=True)
    _field(m, "gyro_axis_valid", 8, F.TYPE_BOOL, repeated=True)
    _field(m, "reading_offset_ns", 9, F.TYPE_SFIXED64, repeated=True)
    return fd


_FILE_DESCRIPTOR = _file_descriptor()
_POOL = descriptor_pool.DescriptorPool()
_POOL.Add(_FILE_DESCRIPTOR)
#: The generated protobuf message class of one frame.
FrameClass = message_factory.GetMessageClass(_POOL.FindMessageTypeByName(SCHEMA_NAME))
_FIELDS = {(f.name, f.number, f.type) for f in _FILE_DESCRIPTOR.message_type[0].field}
_OPTIONAL_FIELDS = ("pose", "accel_axis_valid", "gyro_axis_valid", "reading_offset_ns")


def frame_descriptor_set():
    """The serialised ``FileDescriptorSet`` embedded as the schema (bytes)."""
    return descriptor_pb2.FileDescriptorSet(file=[_FILE_DESCRIPTOR]).SerializeToString()


def check_schema(name, encoding, data, source):
    """FormatError unless the schema is (compatible with) ours."""
    if name != SCHEMA_NAME or encoding != "protobuf":
        return False
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(bytes(data))
        msgs = {f"{fd.package}.{m.name}": m for fd in fds.file for m in fd.message_type}
        fields = {(f.name, f.number, f.type) for f in msgs[SCHEMA_NAME].field}
    except (DecodeError, KeyError) as exc:
        raise FormatError(f"{source}: schema {SCHEMA_NAME} is unreadable ({exc!r})") from None
    if not fields >= {f for f in _FIELDS if f[0] not in _OPTIONAL_FIELDS}:
        raise FormatError(f"{source}: schema {SCHEMA_NAME} has other fields than "
                          f"this version of imuarray writes: {sorted(fields, key=repr)}")
    return True


def _varint(v):
    out = bytearray()
    while True:
        byte, v = v & 0x7F, v >> 7
        out.append(byte | (0x80 if v else 0))
        if not v:
            return bytes(out)


class FrameLayout:
    """Byte layout of a frame as :func:`write_mcap` encodes it: every field
    present, so every frame of a file has the same length ``size``."""

    def __init__(self, n_accel, n_gyro, has_pose, has_axis=False, has_reading=False):
        parts = []  # (name, header bytes, payload length)
        parts.append(("time_ns", b"\x09", 8))
        parts.append(("accel", b"\x12" + _varint(24 * n_accel), 24 * n_accel))
        parts.append(("gyro", b"\x1a" + _varint(24 * n_gyro), 24 * n_gyro))
        parts.append(("accel_valid", b"\x22" + _varint(n_accel), n_accel))
        parts.append(("gyro_valid", b"\x2a" + _varint(n_gyro), n_gyro))
        if has_pose:
            parts.append(("pose", b"\x35", 4))
        if has_axis:
            parts.append(("accel_axis_valid", b"\x3a" + _varint(3 * n_accel), 3 * n_accel))
            parts.append(("gyro_axis_valid", b"\x42" + _varint(3 * n_gyro), 3 * n_gyro))
        if has_reading:
            parts.append(("reading_offset_ns", b"\x4a" + _varint(8 * n_accel), 8 * n_accel))
        self.n_accel, self.n_gyro, self.has_pose = n_accel, n_gyro, has_pose
        self.has_axis, self.has_reading = has_axis, has_reading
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

    def encode(self, time_ns, accel, gyro, accel_valid, gyro_valid, pose, out=None,
               accel_axis_valid=None, gyro_axis_valid=None, reading_offset_ns=None):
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
        if self.has_axis:
            cols["accel_axis_valid"] = accel_axis_valid.astype(np.uint8)
            cols["gyro_axis_valid"] = gyro_axis_valid.astype(np.uint8)
        if self.has_reading:
            cols["reading_offset_ns"] = reading_offset_ns.astype("<i8")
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
                "gyro_valid": np.empty((n, G), dtype=bool), "pose": np.zeros(n, dtype=np.int64),
                **({"accel_axis_valid": np.empty((n, K, 3), dtype=bool),
                    "gyro_axis_valid": np.empty((n, G, 3), dtype=bool)} if self.has_axis else {}),
                **({"reading_offset_ns": np.zeros((n, K), dtype=np.int64)}
                   if self.has_reading else {})}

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
        if self.has_axis:
            out["accel_axis_valid"] = (buf[:, s["accel_axis_valid"]] != 0).reshape(n, K, 3)
            out["gyro_axis_valid"] = (buf[:, s["gyro_axis_valid"]] != 0).reshape(n, G, 3)
        if self.has_reading:
            out["reading_offset_ns"] = (buf[:, s["reading_offset_ns"]].copy().view("<i8")
                                        .reshape(n, K).astype(np.int64))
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
        if self.has_axis:
            for name, count in (("accel_axis_valid", K), ("gyro_axis_valid", G)):
                values = np.asarray(getattr(m, name), dtype=bool)
                if values.size not in (0, 3 * count):
                    raise FormatError(f"{source}: frame {i} has {values.size} {name} flags; "
                                      f"the board needs {3 * count}")
                triad = out[name.replace("_axis", "")][i]
                # absent: every axis as valid as its triad
                out[name][i] = values.reshape(-1, 3) if values.size else triad[:, None]
        if self.has_reading:
            values = np.asarray(m.reading_offset_ns, dtype=np.int64)
            if values.size not in (0, K):
                raise FormatError(f"{source}: frame {i} has {values.size} reading offsets; "
                                  f"the board needs {K}")
            out["reading_offset_ns"][i] = values if values.size else 0  # absent: the frame's
        out["time_ns"][i] = m.time_ns
        out["pose"][i] = m.pose


