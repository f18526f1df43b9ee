"""Property-based tests of the file readers on arbitrary bytes:
whatever a file holds, ``read_mcap``, ``iter_mcap``, ``read_ros2_mcap`` and
``decode_mimu4444`` either return a log or raise :class:`FormatError` (the
documented exception), warning only with our own ``UserWarning``; and any
finite float array survives an MCAP round trip bit for bit.

The ArrayLog round trip over random K, G, masks, poses and negative times is
``tests/test_datasets_mcap.py::test_roundtrip_property``; this file adds the
awkward floats (subnormals, -0.0, ±1e308) and the damaged files."""

import struct
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from imuarray.datasets import ArrayLog, Board, iter_mcap, read_mcap, read_ros2_mcap, write_mcap
from imuarray.datasets.mcap_io import MAGIC
from imuarray.datasets.mimu4444_bin import ACK, FRAME_SIZE, decode_mimu4444, encode_mimu4444
from imuarray.errors import FormatError

SETTINGS = dict(deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])
N_GOOD = 40


def _small_log():
    rng = np.random.default_rng(8)
    K, G = 3, 2
    board = Board("p", rng.normal(size=(K, 3)) * 1e-2, np.broadcast_to(np.eye(3), (K, 3, 3)),
                  np.broadcast_to(np.eye(3), (G, 3, 3)), np.array([0, 2]))
    t = np.arange(N_GOOD) * 10_000_000 * 1e-9
    return ArrayLog(t, rng.normal(size=(N_GOOD, K, 3)) * 9.8, rng.normal(size=(N_GOOD, G, 3)),
                    board=board, pose=rng.integers(-1, 3, size=N_GOOD))


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    log = _small_log()
    path = write_mcap(log, tmp_path_factory.mktemp("good") / "good.mcap")
    return log, path.read_bytes()


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz") / "f.mcap"


def _read_all(path):
    """Every reader on one file; only FormatError may escape, only our
    UserWarnings may be issued. Returns read_mcap's log or None."""
    out = None
    for read in (read_mcap, lambda p: list(iter_mcap(p)), lambda p: read_ros2_mcap(p, ["/a"])):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                got = read(path)
            except FormatError as exc:
                assert str(path) in str(exc)  # the message names the file
                got = None
        for w in caught:
            assert w.category is UserWarning and str(path) in str(w.message), w
        if read is read_mcap:
            out = got
    return out


def _record(opcode, length, body):
    return struct.pack("<BQ", opcode, length) + body


records = st.builds(_record, st.sampled_from([1, 2, 3, 4, 5, 6, 8, 12, 13, 15, 0, 255]),
                    st.one_of(st.integers(0, 64), st.integers(0, 2**64 - 1)),
                    st.binary(max_size=64))


@settings(max_examples=150, **SETTINGS)
@given(body=st.one_of(st.binary(max_size=200), st.lists(records, max_size=4).map(b"".join)))
def test_mcap_readers_on_arbitrary_bytes_raise_only_format_error(scratch, body):
    for data in (body, MAGIC + body):
        scratch.write_bytes(data)
        _read_all(scratch)


@settings(max_examples=150, **SETTINGS)
@given(edits=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)),
                      min_size=1, max_size=6),
       cut=st.one_of(st.none(), st.floats(0, 1)))
def test_mcap_readers_on_a_damaged_file_raise_only_format_error(good, scratch, edits, cut):
    data = bytearray(good[1])
    for where, value in edits:
        data[len(MAGIC) + int(where * (len(data) - len(MAGIC)))] = value
    if cut is not None:
        data = data[:int(cut * len(data))]
    scratch.write_bytes(bytes(data))
    _read_all(scratch)


@settings(max_examples=60, **SETTINGS)
@given(cut=st.integers(0, 100_000))
def test_a_cut_mcap_file_yields_a_prefix_of_the_log_or_a_format_error(good, scratch, cut):
    log, data = good
    scratch.write_bytes(data[:cut])
    back = _read_all(scratch)
    if back is not None:
        n = back.n_samples
        want = log.slice_samples(0, n)
        assert np.array_equal(back.time, want.time) and np.array_equal(back.pose, want.pose)
        assert np.array_equal(back.accel, want.accel) and np.array_equal(back.gyro, want.gyro)
        assert n == N_GOOD or cut < len(data)


@settings(max_examples=200, **SETTINGS)
@given(body=st.binary(max_size=3 * FRAME_SIZE), with_ack=st.booleans())
def test_data_bin_decoder_on_arbitrary_bytes_raises_only_format_error(body, with_ack):
    _decode_bin((ACK if with_ack else b"") + body)


@settings(max_examples=150, **SETTINGS)
@given(edits=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)),
                      min_size=1, max_size=8),
       cut=st.floats(0, 1))
def test_data_bin_decoder_on_damaged_frames_keeps_only_whole_ones(edits, cut):
    raw = np.random.default_rng(3).integers(-3000, 3000, size=(12, 8, 6)).astype(np.int16)
    data = bytearray(encode_mimu4444(raw, ticks=1_024_000 * np.arange(12)))
    for where, value in edits:
        data[int(where * len(data))] = value
    data = bytes(data[:max(len(ACK), int(cut * len(data)))])
    log = _decode_bin(data)
    if log is not None:
        assert log.n_samples + log.metadata["n_bad_frames"] <= 12 + len(edits)
        assert np.all(np.diff(log.time) > 0)


def _decode_bin(data):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            log = decode_mimu4444(data, source="fuzz.bin")
        except FormatError as exc:
            assert str(exc).startswith("fuzz.bin: ")
            log = None
    for w in caught:
        assert w.category is UserWarning and "skipped" in str(w.message), w
    return log


finite = st.floats(allow_nan=False, allow_infinity=False, allow_subnormal=True)


@settings(max_examples=40, **SETTINGS)
@given(accel=hnp.arrays(np.float64, (4, 2, 3), elements=finite),
       gyro=hnp.arrays(np.float64, (4, 1, 3), elements=finite),
       ns=st.lists(st.integers(-2**48, 2**48), min_size=4, max_size=4, unique=True))
def test_any_finite_reading_round_trips_bit_for_bit(scratch, accel, gyro, ns):
    board = Board("b", np.array([[0.0, 0, 0], [0.01, 0, 0]]), np.stack([np.eye(3)] * 2),
                  np.eye(3)[None], np.array([1]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # random readings may look like units slips
        log = ArrayLog(np.sort(np.array(ns)) * 1e-9, accel, gyro, board=board)
    back = read_mcap(write_mcap(log, scratch))
    assert back.time.tobytes() == log.time.tobytes()
    assert back.accel.tobytes() == log.accel.tobytes()  # -0.0 and subnormals included
    assert back.gyro.tobytes() == log.gyro.tobytes()
