"""The robust second pass of ``calibrate`` (``trim=``): gross errors in a
few accelerometer readings pull the positions far beyond the CRB, one trimmed
pass brings them back; on clean data it changes little; bad values are
refused; the CLI option and the saved result."""

import re

import numpy as np
import pytest

from imuarray.calibration import Calibration, calibrate, position_crb
from imuarray.cli import main
from imuarray.calibration.solvers import truth_in_gauge
from imuarray.datasets import ArrayLog, mimu4444, simulate, write_mcap

PERFECT = dict(accel_gain_std=0, accel_bias_std=0, gyro_gain_std=0, gyro_bias_std=0)
SPIKED = (1, 3, 5, 7)  # accelerometer triads that get gross errors


def spiked(log_, seed, *, fraction=0.04, size=50.0, triads=SPIKED):
    """``log_`` with a gross error of ``size`` × the noise σ on one random
    axis (random sign) of ``fraction`` of the moving readings of each
    accelerometer in ``triads``. Returns (log, number of spikes)."""
    rng = np.random.default_rng(seed)
    accel = np.array(log_.accel)
    moving = np.flatnonzero(log_.pose < 0) if log_.pose is not None else np.arange(log_.n_samples)
    std = np.broadcast_to(log_.truth.accel_std, (log_.n_accel,))
    count = 0
    for k in triads:
        i = rng.choice(moving, int(fraction * moving.size), replace=False)
        axis = rng.integers(0, 3, i.size)
        accel[i, k, axis] += rng.choice([-1.0, 1.0], i.size) * size * std[k]
        count += i.size
    return ArrayLog(log_.time, accel, log_.gyro, board=log_.board, accel_valid=log_.accel_valid,
                    gyro_valid=log_.gyro_valid, pose=log_.pose, truth=log_.truth), count


def sim_positions(seed):
    return simulate(mimu4444(corners=True), duration=3.0, rate=100.0, seed=seed, n_poses=0,
                    **PERFECT)


def crb_trace(log_):
    t = log_.truth
    crb = position_crb(t.w, t.dw, t.positions, accel_std=t.accel_std, gyro_std=t.gyro_std,
                       n_gyro=log_.n_gyro)
    return np.trace(crb[1:], axis1=1, axis2=2).sum()


def test_trim_brings_spiked_positions_back_to_the_crb():
    # 4 % of the readings of 4 of the 8 accelerometers off by 50 σ. Measured
    # over these 10 seeds: RMSE/√CRB 6.9 without trim, 0.94 with trim=3.
    err_plain, err_trim, crb, spikes, trimmed = [], [], [], [], []
    for seed in range(10):
        clean = sim_positions(200 + seed)
        lg, n_spikes = spiked(clean, seed)
        kw = dict(accel_std=clean.truth.accel_std, gyro_std=clean.truth.gyro_std)
        plain = calibrate(lg, **kw)
        trim = calibrate(lg, trim=3, **kw)
        assert plain.converged and trim.converged
        truth = clean.truth.positions - clean.truth.positions[0]
        err_plain.append(np.sum((plain.positions - truth)[1:] ** 2))
        err_trim.append(np.sum((trim.positions - truth)[1:] ** 2))
        crb.append(crb_trace(clean))
        spikes.append(n_spikes)
        trimmed.append(trim.metadata["trimmed_accel_readings"])
        assert trim.metadata["trim"] == 3.0
        assert trim.n_dynamic == plain.n_dynamic - trim.metadata["trimmed_samples"]
        assert "trim" not in plain.metadata and "trimmed_accel_readings" not in plain.metadata
    ratio_plain = np.sqrt(np.mean(err_plain) / np.mean(crb))
    ratio_trim = np.sqrt(np.mean(err_trim) / np.mean(crb))
    assert ratio_plain > 4.0
    assert ratio_trim < 1.25
    # every spike is caught (a 50 σ error also shows in the readings it
    # pulls the sample's motion estimate away from)
    assert all(t >= s for t, s in zip(trimmed, spikes))


def test_trim_on_clean_data_moves_positions_by_a_small_fraction_of_sigma():
    # measured: RMS shift 0.20–0.31 σ (mean 0.24) over these 10 seeds; c = 3
    # leaves out the ~1 % of readings in the Gaussian tails
    shifts, fractions = [], []
    for seed in range(10):
        lg = sim_positions(200 + seed)
        kw = dict(accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std)
        plain = calibrate(lg, **kw)
        trim = calibrate(lg, trim=3, **kw)
        z = (trim.positions - plain.positions)[1:] / plain.position_std[1:]
        shifts.append(np.sqrt(np.mean(z ** 2)))
        fractions.append(trim.metadata["trimmed_accel_readings"] / (lg.n_samples * lg.n_accel))
    assert np.mean(shifts) < 0.4 and np.max(shifts) < 0.5
    assert 0 < np.mean(fractions) < 0.02


def test_trim_with_the_full_model():
    # poses untouched, intrinsics estimated: measured position z RMS (white σ)
    # 1.28 clean, 5.7 spiked, 1.30 spiked with trim=3
    clean = simulate(mimu4444(corners=True), duration=30.0, rate=100.0, seed=7, n_poses=20,
                     pose_duration=0.6)
    lg, _ = spiked(clean, 7)
    t = clean.truth
    g = truth_in_gauge(t.positions, t.accel_gain, t.accel_bias, t.gyro_gain, t.gyro_bias)
    z = {}
    for name, tr in (("plain", None), ("trim", 3)):
        cal = calibrate(lg, model="full", covariance="white", trim=tr)
        assert cal.converged and cal.n_poses == 20
        z[name] = np.sqrt(np.mean(((cal.positions - g.r)[1:] / cal.position_std[1:]) ** 2))
    assert z["plain"] > 4.0
    assert z["trim"] < 2.0


@pytest.mark.parametrize("bad", [1, 1.0, 0.5, -2, 0, np.nan, np.inf, "3", True, [3.0]])
def test_bad_trim_is_refused(bad):
    lg = sim_positions(1)
    with pytest.raises(ValueError, match=r"trim must be None \(off\) or a finite number > 1"):
        calibrate(lg, trim=bad)


def test_trim_is_off_by_default():
    lg, _ = spiked(sim_positions(3), 3)
    kw = dict(accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std)
    np.testing.assert_array_equal(calibrate(lg, **kw).positions,
                                  calibrate(lg, trim=None, **kw).positions)


def test_trimmed_count_round_trips_through_save_and_load(tmp_path):
    lg, _ = spiked(sim_positions(4), 4)
    cal = calibrate(lg, accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std, trim=2.5)
    assert cal.metadata["trimmed_accel_readings"] > 0
    for name in ("cal.yaml", "cal.json"):
        cal.save(tmp_path / name)
        back = Calibration.load(tmp_path / name)
        for key in ("trim", "trimmed_accel_readings", "trimmed_samples"):
            assert back.metadata[key] == cal.metadata[key]
        assert isinstance(back.metadata["trimmed_accel_readings"], int)
        np.testing.assert_array_equal(back.positions, cal.positions)


@pytest.fixture(scope="module")
def spiked_recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "spiked.mcap"
    lg, _ = spiked(sim_positions(5), 5)
    write_mcap(lg, path)
    return path, lg


def test_cli_trim(spiked_recording, tmp_path, capsys):
    path, lg = spiked_recording
    out = tmp_path / "cal.yaml"
    assert main(["calibrate", str(path), "--model", "positions", "--trim", "3", "-o", str(out),
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    cal = Calibration.load(out)
    n = cal.metadata["trimmed_accel_readings"]
    assert cal.metadata["trim"] == 3.0 and n > 0
    assert f"trim 3: {n} moving accelerometer readings left out" in text
    plain = calibrate(lg, model="positions")
    truth = lg.truth.positions - lg.truth.positions[0]
    assert (np.sqrt(np.mean((cal.positions - truth) ** 2))
            < 0.5 * np.sqrt(np.mean((plain.positions - truth) ** 2)))


@pytest.mark.parametrize("argv, match", [
    (["--trim", "1"], r"trim must be None \(off\) or a finite number > 1"),
    (["--trim", "nan"], r"trim must be None \(off\) or a finite number > 1"),
])
def test_cli_bad_trim_is_one_line(spiked_recording, tmp_path, capsys, argv, match):
    path, _ = spiked_recording
    argv = [a.format(tmp=tmp_path) for a in argv]
    assert main(["calibrate", str(path), *argv, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert re.search(match, err[0])


def test_cli_fleet_run_trims_every_board(spiked_recording, tmp_path, capsys):
    import shutil

    path, _ = spiked_recording
    other = tmp_path / "b.mcap"
    shutil.copy(path, other)
    summary = tmp_path / "fleet.csv"
    assert main(["calibrate", str(path), str(other), "--summary", str(summary),
                 "--model", "positions", "--trim", "3", "--no-progress"]) == 0
    capsys.readouterr()
    results = sorted(tmp_path.glob("*.yaml"))
    assert len(results) == 2
    for r in results:
        meta = Calibration.load(r).metadata
        assert meta["trim"] == 3.0 and meta["trimmed_accel_readings"] > 0
