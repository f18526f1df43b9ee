"""A calibration of a log with each reading's own instant: ``apply`` uses
the log's ages, the summary says where the ages came from, the CLI passes
the instants through."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from imuarray.calibration import Calibration, calibrate
from imuarray.calibration.schema import dump, to_dict
from imuarray.datasets import mimu4444, write_mcap
from imuarray.datasets.simulator import ReadoutTiming, Regime
from imuarray.fusion.model import accel_physical

HEADING_STAMPS = "read-out timing (ages from the log's reading instants"
HEADING_SAW = "read-out timing (sawtooth, period 1 ms)"


@pytest.fixture(scope="module")
def stamped():
    """Separate IMUs (0.3 ms white jitter per reading, c = 1.5 ms) of the
    simulated MIMU4444 handheld regime, each IMU's true gyroscope reading
    instant carried as ``reading_time``, and its calibration."""
    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"),
                                 timing=ReadoutTiming(period=0.0, jitter=0.3e-3,
                                                      accel_delay=1.5e-3))
    log_ = regime.simulate(mimu4444(corners=True), duration=10.0, seed=1)
    log_ = log_.with_reading_time(log_.time[:, None] + log_.truth.readout_offset)
    return log_, calibrate(log_)


def _frame_errors(applied, truth):
    """RMS error of applied readings against Eq. 1 at the true positions and
    the true motion at the frame's time, moving samples: (m/s², rad/s)."""
    r = truth.positions - truth.positions[0]
    ua = accel_physical(truth.s, truth.w, truth.dw, r)
    ok = (truth.pose < 0) & applied.accel_valid.all(1) & applied.gyro_valid.all(1)
    assert ok.sum() > 300
    return (float(np.sqrt(np.mean((applied.accel - ua)[ok] ** 2))),
            float(np.sqrt(np.mean((applied.gyro - truth.w[:, None, :])[ok] ** 2))))


def test_apply_brings_readings_to_the_frame_time_at_the_logs_ages(stamped):
    """Measured on five seeds (benchmarks/RESULTS_apply_reading_times.md):
    against the sawtooth fitted to the ages, the known ages leave 0.77-0.86
    of the accelerometer and 0.41-0.62 of the gyroscope error at the frame's
    time; the intrinsics alone (a no-op on the timing) 0.97-1.0 and 1.1-1.4."""
    log_, cal = stamped
    assert cal.metadata["timing"]["ages"] == "reading_time"
    known = cal.apply(log_)
    saw = cal.apply(log_.with_reading_time(None))
    noop = dataclasses.replace(cal, timing=None).apply(log_)
    assert known.metadata["calibration"]["timing_ages"] == "reading_time"
    assert saw.metadata["calibration"]["timing_ages"] == "sawtooth"
    assert noop.metadata["calibration"]["timing_ages"] is None
    e_known, e_saw, e_noop = (_frame_errors(x, log_.truth) for x in (known, saw, noop))
    margin = (0.92, 0.8)  # accelerometers, gyroscopes
    for i in range(2):
        assert e_known[i] < margin[i] * e_saw[i], (i, e_known, e_saw)
        assert e_known[i] < margin[i] * e_noop[i], (i, e_known, e_noop)
        assert not e_noop[i] < margin[i] * e_saw[i]  # the margin a no-op fails
    # corrected to the frame's time: the instants are gone; kept without timing
    assert known.reading_time is None
    assert np.array_equal(noop.reading_time, log_.reading_time)


def test_summary_says_where_the_ages_came_from(stamped, tmp_path):
    _, cal = stamped
    text = str(cal)
    assert HEADING_STAMPS in text and "(sawtooth, period" not in text
    assert f"c = {cal.timing.lag * 1e3:.3f} ± {cal.timing.lag_std * 1e3:.3f} ms" in text
    # the σ not estimated (no residual was fitted to the ages) show as dashes
    row = next(ln for ln in text.splitlines() if ln.startswith("   0 ") and "." in ln
               and len(ln.split()) == 5)
    assert "nan" not in text and row.split()[2] == "—"
    # the file keeps it
    cal.save(tmp_path / "cal.yaml")
    assert HEADING_STAMPS in str(Calibration.load(tmp_path / "cal.yaml"))
    # timing estimated from the residuals, or a file that does not record
    # where the ages came from (written before it did): the sawtooth
    old = to_dict(cal)
    old["metadata"].pop("timing")
    (tmp_path / "old.json").write_text(dump(old, "json", cal.reference))
    loaded = Calibration.load(tmp_path / "old.json")
    assert loaded.timing == cal.timing
    assert HEADING_SAW in str(loaded) and HEADING_STAMPS not in str(loaded)


def test_cli_calibrate_and_fuse_pass_reading_instants_through(stamped, tmp_path, capsys):
    from imuarray.cli import main

    log_, _ = stamped
    rec = write_mcap(log_, tmp_path / "stamped.mcap")
    out = tmp_path / "cal.yaml"
    assert main(["calibrate", str(rec), "-o", str(out), "--no-progress"]) == 0
    assert HEADING_STAMPS in capsys.readouterr().out
    got = Calibration.load(out)
    assert got.model == "full" and got.metadata["timing"]["ages"] == "reading_time"
    assert main(["fuse", str(rec), "--init", str(out), "-o", str(tmp_path / "f.csv")]) == 0
    assert "fused" in capsys.readouterr().out


def test_cli_calibrate_csv_with_board_keeps_reading_instants(stamped, tmp_path, capsys):
    from imuarray.cli import main
    from imuarray.datasets.csv_io import write_csv

    log_, _ = stamped
    rec = write_csv(log_, tmp_path / "stamped.csv")
    assert main(["calibrate", str(rec), "--board", "mimu4444-corners", "--model", "positions",
                 "--no-progress"]) == 0
    assert HEADING_STAMPS in capsys.readouterr().out
