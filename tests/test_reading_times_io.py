"""Each reading's own instant through the CSV files and the streaming MCAP
reader: to the nanosecond, and unchanged files for logs without them."""

from __future__ import annotations

import numpy as np
import pytest

from imuarray import FormatError
from imuarray.datasets import ArrayLog, iter_mcap, mimu4444, read_mcap, simulate, write_mcap
from imuarray.datasets.csv_io import read_csv, write_csv


def _stamped(t0, seed):
    """A short simulated log starting at ``t0`` s, with masked readings and
    every IMU's reading instant an integer number of ns off its frame's
    time (up to ±2 ms)."""
    log = simulate(mimu4444(corners=True), duration=0.6, rate=62.5, seed=seed, n_poses=0)
    rng = np.random.default_rng(seed)
    av = rng.random(log.accel_valid.shape) > 0.1
    gv = rng.random(log.gyro_valid.shape) > 0.1
    offset_ns = rng.integers(-2_000_000, 2_000_001, (log.n_samples, 8))
    time = t0 + log.time
    return ArrayLog(time, np.where(av[..., None], log.accel, np.nan), log.gyro,
                    board=log.board, accel_valid=av, gyro_valid=gv,
                    reading_time=time[:, None] + offset_ns * 1e-9), offset_ns


def _offsets_ns(log):
    return np.round((log.reading_time - log.time[:, None]) * 1e9).astype(np.int64)


def _dt_columns(path):
    lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")]
    return [",".join(ln.split(",")[-8:]) for ln in lines]


# 8e6 s: close to 2**23 s, the documented limit of the nanosecond
@pytest.mark.parametrize("t0", [0.0, 86400.0, 8e6])
def test_csv_keeps_reading_instants_to_the_ns(tmp_path, t0):
    lg, offset_ns = _stamped(t0, seed=7)
    first = write_csv(lg, tmp_path / "a.csv")
    back = read_csv(first, lg.board)
    assert np.array_equal(_offsets_ns(back), offset_ns)
    assert np.array_equal(back.time, lg.time)
    assert back.metadata["csv"]["reading_offset_unit"] == "ns"
    # CSV -> log -> CSV: the same file, byte for byte
    again = write_csv(back, tmp_path / "b.csv")
    assert again.read_bytes() == first.read_bytes()


@pytest.mark.parametrize("t0", [0.0, 86400.0, 8e6])
def test_csv_mcap_csv_keeps_reading_instants_to_the_ns(tmp_path, t0):
    lg, offset_ns = _stamped(t0, seed=7)
    first = write_csv(lg, tmp_path / "a.csv")
    back = read_csv(first, lg.board)
    # CSV -> MCAP -> CSV: the frame times round to integer ns; the offsets stay
    via = read_mcap(write_mcap(back, tmp_path / "a.mcap"))
    assert np.array_equal(_offsets_ns(via), offset_ns)
    third = write_csv(via, tmp_path / "c.csv")
    assert _dt_columns(third) == _dt_columns(first)
    assert np.array_equal(_offsets_ns(read_csv(third, lg.board)), offset_ns)


def test_csv_without_reading_instants_is_unchanged(tmp_path):
    lg, _ = _stamped(0.0, seed=8)
    with_rt = write_csv(lg, tmp_path / "rt.csv").read_text().splitlines()
    plain = write_csv(lg.with_reading_time(None), tmp_path / "plain.csv")
    # the file of the log without them is that file less its dt columns and note
    expected = [with_rt[0].split("; *_dt")[0]] + [ln.rsplit(",", 8)[0] for ln in with_rt[1:]]
    assert plain.read_text().splitlines() == expected
    assert "_dt" not in plain.read_text()
    back = read_csv(plain, lg.board)
    assert back.reading_time is None and "reading_offset_unit" not in back.metadata["csv"]
    for f in ("accel", "gyro"):
        valid = getattr(lg, f"{f}_valid")[..., None]
        assert np.array_equal(getattr(back, f), np.where(valid, getattr(lg, f), np.nan),
                              equal_nan=True)


def test_csv_reading_instant_units_and_empty_cells(tmp_path):
    lg, offset_ns = _stamped(0.0, seed=9)
    lines = write_csv(lg, tmp_path / "a.csv").read_text().splitlines()
    # offsets in µs (exact: multiples of 1 ns written with 3 decimals), one left empty
    head = lines[1].replace("_dt[ns]", "_dt[us]")
    rows = []
    for i, ln in enumerate(lines[2:]):
        cells = ln.split(",")
        cells[-8:] = [f"{v / 1e3:.3f}" for v in offset_ns[i]]
        if i == 3:
            cells[-2] = ""
        rows.append(",".join(cells))
    (tmp_path / "us.csv").write_text("\n".join([head] + rows) + "\n")
    back = read_csv(tmp_path / "us.csv", lg.board)
    want = offset_ns.copy()
    want[3, 6] = 0  # an empty cell: the reading at its frame's time
    assert np.array_equal(_offsets_ns(back), want)
    # one unit for all of them; a unit that is not a time is refused
    (tmp_path / "mixed.csv").write_text(
        "\n".join([head.replace("_dt[us]", "_dt[ns]", 1)] + rows) + "\n")
    with pytest.raises(FormatError, match=r"reading-instant columns \(\*_dt\) declare "
                                          r"different units"):
        read_csv(tmp_path / "mixed.csv", lg.board)
    (tmp_path / "bad.csv").write_text("\n".join([head.replace("[us]", "[m]")] + rows) + "\n")
    with pytest.raises(FormatError, match="unknown reading-instant unit 'm'"):
        read_csv(tmp_path / "bad.csv", lg.board)
    # a misnamed dt column is named
    (tmp_path / "name.csv").write_text(
        "\n".join([head.replace("imu27_dt", "imu27_gz")] + rows) + "\n")
    with pytest.raises(FormatError, match=r"where the convention has \*dt \(IMU 5\)"):
        read_csv(tmp_path / "name.csv", lg.board)


@pytest.mark.parametrize("stamped", [True, False])
def test_iter_mcap_equals_read_mcap_with_reading_instants(tmp_path, stamped):
    log = simulate(mimu4444(corners=True), duration=80.0, rate=62.5, seed=2, n_poses=0)
    rng = np.random.default_rng(2)
    if stamped:  # 5000 frames: several decoding batches and chunks
        log = log.with_reading_time(log.time[:, None]
                                    + rng.integers(-10**6, 10**6, (log.n_samples, 8)) * 1e-9)
    path = write_mcap(log, tmp_path / "x.mcap")
    whole = read_mcap(path)
    samples = list(iter_mcap(path))
    assert len(samples) == whole.n_samples == log.n_samples
    if not stamped:
        assert whole.reading_time is None
        assert all(s.reading_time is None for s in samples)
        return
    assert np.array_equal(np.stack([s.reading_time for s in samples]), whole.reading_time)
    assert np.array_equal(_offsets_ns(whole), _offsets_ns(log))
    assert np.array_equal([s.time for s in samples], whole.time)
    window = list(iter_mcap(path, start=30.0, end=41.0))
    part = whole.slice_time(30.0, 41.0)
    assert len(window) == part.n_samples > 600
    assert np.array_equal(np.stack([s.reading_time for s in window]), part.reading_time)
    # an ArrayLog streams alike
    assert all(np.array_equal(a.reading_time, b.reading_time)
               for a, b in zip(part.samples(), window))


def test_cli_convert_csv_to_mcap_keeps_reading_instants(tmp_path, capsys):
    from imuarray.cli import main

    lg, offset_ns = _stamped(0.0, seed=10)
    src = write_csv(lg, tmp_path / "a.csv")
    assert main(["convert", str(src), str(tmp_path / "a.mcap"), "--board",
                 "mimu4444-corners"]) == 0
    assert "wrote" in capsys.readouterr().out
    assert np.array_equal(_offsets_ns(read_mcap(tmp_path / "a.mcap")), offset_ns)
