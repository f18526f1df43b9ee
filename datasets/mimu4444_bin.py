"""Reader of the MIMU4444 ``data.bin`` recordings (the 8 corner IMUs of the
board streamed over Bluetooth at 62.5 Hz).

Format (big-endian): a 4-byte acknowledgement ``a0 28 00 c8``, then frames of
106 bytes — ``0xAA`` · packet counter uint16 · payload length uint8 (= 100) ·
timestamp uint32 (64 MHz ticks, wraps at 2³²) · 8 × (ax, ay, az, gx, gy, gz)
int16 · checksum uint16 (sum of the first 104 bytes modulo 65536); a partial
frame may trail. The whole file is decoded with numpy structured dtypes,
without a per-frame Python loop.
"""

from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path

import numpy as np

from imuarray.datasets.board import mimu4444
from imuarray.datasets.log import ArrayLog
from imuarray.errors import FormatError

__all__ = ["load_mimu4444", "decode_mimu4444", "encode_mimu4444", "FRAME_DTYPE",
           "ACK", "TICK_RATE", "ACCEL_SCALE", "GYRO_SCALE"]

log = logging.getLogger(__name__)

#: The acknowledgement the recordings start with.
ACK = bytes.fromhex("a02800c8")
FRAME_SIZE = 106
PAYLOAD_LENGTH = 100
START_BYTE = 0xAA
N_IMU = 8
#: Timestamp clock, ticks per second.
TICK_RATE = 64e6
#: m/s² per accelerometer count (±16 g range).
ACCEL_SCALE = 9.80665 / 2048.0
#: rad/s per gyroscope count (±2000 °/s range: 16.4 counts per °/s).
GYRO_SCALE = np.deg2rad(1.0 / 16.4)
_SATURATED = 32767  # |raw| >= this is a clipped reading

#: One frame, big-endian, 106 bytes.
FRAME_DTYPE = np.dtype([
    ("start", "u1"), ("counter", ">u2"), ("length", "u1"), ("timestamp", ">u4"),
    ("imu", ">i2", (N_IMU, 6)), ("checksum", ">u2")])
assert FRAME_DTYPE.itemsize == FRAME_SIZE


def _frame_starts(buf):
    """Byte offsets of the frames that pass the header and checksum tests.

    The common case, every frame in place on the 106-byte grid, is one
    vectorised check; otherwise every offset holding a plausible header is
    tested (checksums from one cumulative sum) so that a lost byte costs one
    frame, not the rest of the file. Returns (starts, n_bad) where n_bad
    counts the grid slots or header candidates that failed.
    """
    body = len(buf) - len(ACK)
    n_slots = body // FRAME_SIZE
    if n_slots == 0:
        return np.zeros(0, dtype=np.int64), 0
    b = np.frombuffer(buf, dtype=np.uint8)
    grid = len(ACK) + FRAME_SIZE * np.arange(n_slots)
    frames = b[len(ACK):len(ACK) + n_slots * FRAME_SIZE].reshape(n_slots, FRAME_SIZE)
    if _frames_ok(frames).all():
        return grid, 0
    # resynchronise: candidate offsets with the start byte and the length byte
    last = len(b) - FRAME_SIZE
    cand = np.flatnonzero((b[:last + 1] == START_BYTE)
                          & (b[3:last + 4] == PAYLOAD_LENGTH))
    cand = cand[cand >= len(ACK)]
    csum = np.concatenate([[0], np.cumsum(b, dtype=np.int64)])
    good = cand[((csum[cand + 104] - csum[cand]) % 65536)
                == (b[cand + 104].astype(np.int64) * 256 + b[cand + 105])]
    # drop a (rare, spurious) candidate that overlaps the frame before it
    if good.size:
        keep = np.concatenate([[True], np.diff(good) >= FRAME_SIZE])
        good = good[keep]
    span_end = int(good[-1]) + FRAME_SIZE if good.size else len(ACK)
    gap_bytes = span_end - len(ACK) - good.size * FRAME_SIZE
    tail = len(b) - span_end  # < FRAME_SIZE: the usual trailing partial frame
    n_bad = -(-gap_bytes // FRAME_SIZE) + tail // FRAME_SIZE
    return good, n_bad


def _frames_ok(frames):
    """Header and checksum test of frames stacked as (m, 106) uint8."""
    s = frames[:, :104].sum(axis=1, dtype=np.int64) % 65536
    stored = frames[:, 104].astype(np.int64) * 256 + frames[:, 105]
    return (frames[:, 0] == START_BYTE) & (frames[:, 3] == PAYLOAD_LENGTH) & (s == stored)


def decode_mimu4444(buf, *, source="<bytes>"):
    """Decode the bytes of a ``data.bin`` recording.

    Parameters
    ----------
    buf : bytes
        The whole file.
    source : str, keyword-only
        Name used in messages and metadata.

    Returns
    -------
    ArrayLog
        Board :func:`mimu4444` ``(corners=True, measured=True)``: the
        nominal layout with the accelerometer axes' sensing points measured
        on the board of the shared recordings (``log.board.with_axis_offsets(None)``
        for the nominal board without them); time from 0 s; readings
        in m/s² and rad/s, board frame; saturated readings flagged per
        board axis in ``accel_axis_valid`` / ``gyro_axis_valid`` (a raw
        count at ±32767 or −32768 is at the rail) and their triads masked.
        ``metadata`` holds ``source``, ``n_frames``, ``n_bad_frames``
        (corrupted frames skipped), ``n_lost_frames`` (gaps in the packet
        counter beyond the skipped frames: frames never received), ``trailing_bytes`` and the raw
        timestamp of the first frame ``first_tick``.

    Raises
    ------
    FormatError
        If the bytes do not start with the acknowledgement or hold no valid frame.

    Examples
    --------
    >>> import numpy as np
    >>> raw = np.zeros((3, 8, 6), dtype=np.int16)
    >>> raw[:, :, 2] = 2048  # +1 g along sensor z on every IMU
    >>> log = decode_mimu4444(encode_mimu4444(raw, ticks=1024000 * np.arange(3)))
    >>> log.time.tolist(), log.accel[0, :2, 2].round(5).tolist()  # bottom IMU flipped
    ([0.0, 0.016, 0.032], [9.80665, -9.80665])
    """
    if bytes(buf[:len(ACK)]) != ACK:
        raise FormatError(f"{source}: not a MIMU4444 data.bin (it does not start with "
                          f"the acknowledgement {ACK.hex(' ')})")
    starts, n_bad = _frame_starts(buf)
    if starts.size == 0:
        raise FormatError(f"{source}: no valid MIMU4444 frame found")
    b = np.frombuffer(buf, dtype=np.uint8)
    if n_bad == 0 and starts.size and np.all(np.diff(starts) == FRAME_SIZE):
        rec = b[starts[0]:starts[-1] + FRAME_SIZE].view(FRAME_DTYPE)
    else:
        rec = b[starts[:, None] + np.arange(FRAME_SIZE)].reshape(-1).view(FRAME_DTYPE)
    trailing = len(buf) - int(starts[-1]) - FRAME_SIZE
    # unwrap the 32-bit tick counter; a non-advancing timestamp (the same, or
    # behind: a step of more than half the 67 s wrap) is a duplicate
    dticks = np.diff(rec["timestamp"].astype(np.int64)) % (1 << 32)
    dup = np.concatenate([[False], (dticks == 0) | (dticks >= 1 << 31)])
    if dup.any():
        n_bad += int(dup.sum())
        rec = rec[~dup]
        dticks = np.diff(rec["timestamp"].astype(np.int64)) % (1 << 32)
    ticks = np.concatenate([[0], np.cumsum(dticks)])
    dcount = np.diff(rec["counter"].astype(np.int64)) % (1 << 16)
    # counter gaps not explained by the corrupted frames skipped above
    n_lost = max(0, int(np.sum(dcount[dcount > 1] - 1)) - n_bad)

    raw = rec["imu"].astype(np.int64)  # (n, 8, 6)
    sat = np.abs(raw) >= _SATURATED
    board = mimu4444(corners=True, measured=True)
    accel = np.einsum("kij,nkj->nki", board.C_board_accel, raw[:, :, :3] * ACCEL_SCALE)
    gyro = np.einsum("kij,nkj->nki", board.C_board_gyro, raw[:, :, 3:] * GYRO_SCALE)
    if n_bad:
        warnings.warn(f"{source}: skipped {n_bad} corrupted frame(s) that failed the "
                      f"header or checksum test or whose timestamp does not advance; "
                      f"kept {len(rec)}", stacklevel=3)
    if n_lost:
        log.info("%s: the packet counter skips %d frame(s) never received", source, n_lost)
    metadata = {"source": str(source), "format": "MIMU4444 data.bin",
                "n_frames": int(len(rec)), "n_bad_frames": int(n_bad),
                "n_lost_frames": n_lost, "trailing_bytes": int(trailing),
                "first_tick": int(rec["timestamp"][0])}
    return ArrayLog(ticks / TICK_RATE, accel, gyro, board=board,
                    accel_axis_valid=~_board_axes(board.C_board_accel, sat[:, :, :3]),
                    gyro_axis_valid=~_board_axes(board.C_board_gyro, sat[:, :, 3:]),
                    metadata=metadata)


def _board_axes(C_board_sensor, sensor_flags):
    """Per-axis flags of sensor-frame readings carried to the board axes: a
    board axis is flagged when any sensor axis it mixes in is.

    Parameters
    ----------
    C_board_sensor : ndarray, shape (K, 3, 3)
    sensor_flags : ndarray of bool, shape (n, K, 3)

    Returns
    -------
    ndarray of bool, shape (n, K, 3)
    """
    mixes = np.abs(C_board_sensor) > 1e-12  # (K, board axis, sensor axis)
    return np.einsum("kij,nkj->nki", mixes.astype(np.int64),
                     sensor_flags.astype(np.int64)) > 0


def load_mimu4444(path):
    """Read a MIMU4444 ``data.bin`` recording into an :class:`ArrayLog`.

    Frames are checksum-verified (bad ones skipped, counted in
    ``metadata["n_bad_frames"]`` and warned about), timestamps unwrapped
    (64 MHz ticks, 2³² wrap) into seconds from the first frame, readings
    scaled to SI (accelerometer ``raw/2048·g``, gyroscope ``raw/16.4`` °/s),
    the bottom-side IMUs rotated into the board frame by
    ``C = [[0,-1,0],[-1,0,0],[0,0,-1]]``, and saturated readings (raw
    count at ±32767 / −32768) flagged per board axis, their triads masked.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    ArrayLog
        n ≈ 37,000–39,500 samples of the 8 corner IMUs, see :func:`decode_mimu4444`.

    Raises
    ------
    FormatError
        If the file is not a MIMU4444 recording.

    Examples
    --------
    >>> import os, tempfile
    >>> import numpy as np
    >>> path = os.path.join(tempfile.mkdtemp(), "data.bin")
    >>> raw = np.zeros((5, 8, 6), dtype=np.int16)
    >>> raw[:, :, 3] = 32767  # every gyroscope x axis saturated
    >>> with open(path, "wb") as f:
    ...     _ = f.write(encode_mimu4444(raw, ticks=1024000 * np.arange(5)))
    >>> log = load_mimu4444(path)
    >>> log.n_samples, bool(log.gyro_valid.any()), bool(log.accel_valid.all())
    (5, False, True)
    >>> log.gyro_axis_valid[0].tolist()[:2]  # sensor x is board x (top), −y (bottom)
    [[False, True, True], [True, False, True]]
    """
    path = Path(os.fspath(path))
    return decode_mimu4444(path.read_bytes(), source=str(path))


def encode_mimu4444(raw, *, ticks, counter=None):
    """Bytes of a ``data.bin`` recording from raw counts (for tests and tools).

    Parameters
    ----------
    raw : array_like of int16, shape (n, 8, 6)
        Sensor-frame counts (ax, ay, az, gx, gy, gz) per IMU.
    ticks : array_like of int, shape (n,)
        Timestamps in 64 MHz ticks (taken modulo 2³²).
    counter : array_like of int, shape (n,), optional
        Packet counters (default 0, 1, 2, … modulo 2¹⁶).

    Returns
    -------
    bytes
    """
    raw = np.asarray(raw, dtype=np.int16)
    n = raw.shape[0]
    rec = np.zeros(n, dtype=FRAME_DTYPE)
    rec["start"] = START_BYTE
    rec["length"] = PAYLOAD_LENGTH
    rec["counter"] = (np.arange(n) if counter is None else np.asarray(counter)) % (1 << 16)
    rec["timestamp"] = np.asarray(ticks, dtype=np.int64) % (1 << 32)
    rec["imu"] = raw
    frames = rec.view(np.uint8).reshape(n, FRAME_SIZE)
    rec["checksum"] = frames[:, :104].sum(axis=1, dtype=np.int64) % 65536
    return ACK + rec.tobytes()
