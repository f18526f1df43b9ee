"""The records of an MCAP file, read in order, from files that may be cut
short. Internal API of :mod:`imuarray.datasets` (the imuarray and ROS 2 MCAP
readers, and :func:`~imuarray.datasets.recording.recording_kind`).

The ``mcap`` package parses every record that is used here (its
:mod:`mcap.records` classes: ``Schema``, ``Channel``, ``Metadata``,
``Chunk``, ``Message``). What this module adds is what the ``mcap`` readers
do not do:

- read a file that has no footer or summary, as a recorder that crashed
  leaves it: ``mcap.stream_reader.StreamReader`` stops with an exception at
  the cut and loses the partial last chunk, while :class:`RecordReader`
  keeps every whole record before the cut, those of the cut-off chunk
  included (a zstd chunk up to its last whole zstd block), and says so
  (``truncated``);
- parse each record inside the length its header declares, so that a
  damaged field is reported as a corrupt file instead of the following
  records being read out of step;
- skip the chunks outside a time window without decompressing them;
- hand over a chunk that holds only message records of one size (what
  :func:`~imuarray.datasets.mcap_io.write_mcap` writes) as one
  :class:`MessageBlock` array, for vectorised decoding.
"""

from __future__ import annotations

import os
import struct
import zlib
from io import BytesIO
from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata, Schema

from imuarray.errors import FormatError

__all__ = ["MAGIC", "MESSAGE_HEADER_SIZE", "MessageBlock", "RecordReader"]

#: The eight bytes an MCAP file starts and ends with.
MAGIC = b"\x89MCAP0\r\n"
#: Bytes of a message record before its payload: opcode, length, channel
#: id, sequence, log time, publish time.
MESSAGE_HEADER_SIZE = 1 + 8 + 2 + 4 + 8 + 8
_HEAD = 9  # opcode (1 byte) and content length (8 bytes) of every record

_PARSERS = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
            Opcode.METADATA: Metadata.read, Opcode.CHUNK: Chunk.read}


class _Bounded(ReadDataStream):
    """A ``ReadDataStream`` that raises at a short read (``mcap``'s returns
    the bytes there are), so a field cannot run past its record."""

    def read(self, length):
        data = super().read(length)
        if len(data) < length:
            raise EndOfFile()
        return data


def _parse(opcode, content, path):
    """The ``mcap.records`` object of one record's content (bytes)."""
    try:
        if opcode == Opcode.MESSAGE:
            if len(content) < MESSAGE_HEADER_SIZE - _HEAD:
                raise EndOfFile(f"{len(content)} bytes, shorter than a message header")
            return Message.read(_Bounded(BytesIO(content)), len(content))
        return _PARSERS[opcode](_Bounded(BytesIO(content)))
    except (EndOfFile, struct.error, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: a malformed {Opcode(opcode).name.lower()} record "
                          f"({exc!r}); the file is corrupt") from None


class MessageBlock(NamedTuple):
    """A chunk's message records, all of one size, as one array.

    Attributes
    ----------
    records : ndarray of uint8, shape (n_messages, record_size)
        Whole message records; the payload is ``records[:, MESSAGE_HEADER_SIZE:]``.
    """

    records: np.ndarray

    @property
    def channel_ids(self):
        """ndarray of uint16, shape (n_messages,)."""
        return self.records[:, 9:11].copy().view("<u2")[:, 0]

    @property
    def payloads(self):
        """ndarray of uint8, shape (n_messages, record_size - MESSAGE_HEADER_SIZE)."""
        return self.records[:, MESSAGE_HEADER_SIZE:]


def _block(data):
    """The records of a whole chunk as a MessageBlock if they are message
    records of one size only, else None."""
    if len(data) < _HEAD or data[0] != Opcode.MESSAGE:
        return None
    size = _HEAD + struct.unpack_from("<Q", data, 1)[0]
    if size < MESSAGE_HEADER_SIZE or len(data) % size:
        return None
    recs = np.frombuffer(data, dtype=np.uint8).reshape(-1, size)
    if (recs[:, 0] == Opcode.MESSAGE).all() and \
            (recs[:, 1:9].copy().view("<u8")[:, 0] == size - _HEAD).all():
        return MessageBlock(recs)
    return None


class RecordReader:
    """The schemas, channels, metadata and messages of an MCAP file, in order.

    Needs no footer, summary or index: walks the data section from the
    start, expands chunks (zstd, lz4 or none; CRC-checked) and, on a file
    that ends early, recovers the whole records before the cut. Records of
    other kinds (indexes, attachments, statistics) are skipped.

    Parameters
    ----------
    path : str or os.PathLike

    Attributes
    ----------
    path : pathlib.Path
    truncated : bool
        After iterating: the data section ended early.
    schemas : dict of int to mcap.records.Schema
        Seen so far, by id.
    channels : dict of int to mcap.records.Channel
        Seen so far, by id.
    metadata : dict of str to dict of str
        The metadata records seen so far, by name.

    Examples
    --------
    >>> import os, tempfile
    >>> from imuarray.datasets import mimu4444, simulate, write_mcap
    >>> log = simulate(mimu4444(), duration=0.5, rate=100.0, seed=0, n_poses=0)
    >>> path = write_mcap(log, os.path.join(tempfile.mkdtemp(), "log.mcap"))
    >>> reader = RecordReader(path)
    >>> kinds = [type(r).__name__ for r in reader.records()]
    >>> kinds[:3], len(kinds), reader.truncated
    (['Metadata', 'Schema', 'Channel'], 53, False)
    """

    def __init__(self, path):
        self.path = Path(os.fspath(path))
        self.truncated = False
        self.schemas = {}
        self.channels = {}
        self.metadata = {}

    def records(self, window=None, *, blocks=False):
        """Yield the file's ``Schema``, ``Channel``, ``Metadata`` and
        ``Message`` records (:mod:`mcap.records`) in file order.

        Parameters
        ----------
        window : callable, optional
            Called at every chunk, returns the log-time window ``(lo, hi)``
            in ns (None: open); chunks entirely outside ``[lo, hi)`` are
            skipped without being decompressed.
        blocks : bool, keyword-only
            A whole chunk of message records of one size comes as one
            :class:`MessageBlock` instead of its messages.

        Raises
        ------
        FormatError
            Not an MCAP file, a malformed record, a chunk that fails its
            CRC check or does not decompress.
        """
        with open(self.path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise FormatError(f"{self.path}: not an MCAP file (bad magic bytes)")
            size = os.fstat(f.fileno()).st_size
            while True:
                head = f.read(_HEAD)
                if len(head) < _HEAD:
                    self.truncated = True
                    return
                opcode, length = struct.unpack("<BQ", head)
                if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                    return
                left = size - f.tell()
                if opcode == Opcode.CHUNK:
                    if length > left:  # the cut falls in this chunk
                        yield from self._cut_chunk(f.read(left), blocks)
                        self.truncated = True
                        return
                    yield from self._chunk(f, length, window, blocks)
                elif length > left:
                    self.truncated = True
                    return
                elif opcode in _PARSERS or opcode == Opcode.MESSAGE:
                    record = _parse(opcode, f.read(length), self.path)
                    self._note(record)
                    yield record
                else:
                    f.seek(length, os.SEEK_CUR)

    def _chunk(self, f, length, window, blocks):
        if window is not None and length >= 16:
            lo, hi = window()
            t0, t1 = struct.unpack("<QQ", f.read(16))  # the chunk's first fields
            if (lo is not None and t1 < lo) or (hi is not None and t0 >= hi):
                f.seek(length - 16, os.SEEK_CUR)
                return
            f.seek(-16, os.SEEK_CUR)
        chunk = _parse(Opcode.CHUNK, f.read(length), self.path)
        data = self._decompress(chunk)
        if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
            raise FormatError(f"{self.path}: a chunk fails its CRC check (corrupt file)")
        block = _block(data) if blocks else None
        if block is not None:
            yield block
        else:
            yield from self._chunk_records(data)

    def _cut_chunk(self, content, blocks):
        """The whole records of a chunk the file ends inside."""
        try:  # mcap's plain stream: the data field comes back short
            chunk = Chunk.read(ReadDataStream(BytesIO(content)))
        except (EndOfFile, struct.error, UnicodeDecodeError):
            return  # cut inside the chunk's header: nothing to recover
        yield from self._chunk_records(self._partial(chunk.data, chunk.compression))

    def _chunk_records(self, data):
        pos, end = 0, len(data)
        while pos + _HEAD <= end:
            opcode, length = struct.unpack_from("<BQ", data, pos)
            begin = pos + _HEAD
            pos = begin + length
            if pos > end:
                break  # the cut-off record of a truncated chunk
            if opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA, Opcode.MESSAGE):
                record = _parse(opcode, data[begin:pos], self.path)
                self._note(record)
                yield record

    def _note(self, record):
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Metadata):
            self.metadata[record.name] = record.metadata

    def _decompress(self, chunk):
        compression, data = chunk.compression, chunk.data
        try:
            if compression == "zstd":
                import zstandard
                return zstandard.ZstdDecompressor().decompress(
                    data, max_output_size=chunk.uncompressed_size)
            if compression == "lz4":
                import lz4.frame
                return lz4.frame.decompress(data)
            if compression == "":
                return data
        except Exception as exc:  # noqa: BLE001 - any decoder failure is a bad file
            raise FormatError(f"{self.path}: a {compression} chunk does not decompress "
                              f"({exc})") from None
        raise FormatError(f"{self.path}: unsupported chunk compression {compression!r}")

    @staticmethod
    def _partial(data, compression):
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
