"""Bad input: every case gets a clear answer through the public API
and the CLI — an error naming the problem and what to do, a warning where
recovering is right, or a correct result with the bad part masked. Cases
that other test files already cover are listed in the README's table "What
happens on bad input" with the test that covers them; this file holds the
rest."""

import json
import re
import warnings

import numpy as np
import pytest
import yaml

from imuarray.calibration import CalibrationError, calibrate
from imuarray.cli import main
from imuarray.datasets import ArrayLog, Board, mimu4444, read_mcap, simulate, write_mcap
from imuarray.datasets.mcap_io import SCHEMA_NAME, TOPIC, FrameClass, frame_descriptor_set
from imuarray.datasets.mimu4444_bin import FRAME_SIZE, encode_mimu4444
from imuarray.fusion.ekf import ArrayEKF
from imuarray.errors import FormatError

PERFECT = dict(accel_gain_std=0.0, accel_bias_std=0.0, gyro_gain_std=0.0, gyro_bias_std=0.0)


@pytest.fixture(scope="module")
def moving():
    """3 s of hand-held motion of the 8 corner IMUs (perfect intrinsics)."""
    return simulate(mimu4444(corners=True), duration=3.0, rate=100.0, seed=81, n_poses=0,
                    **PERFECT)


@pytest.fixture(scope="module")
def moving_file(moving, tmp_path_factory):
    return write_mcap(moving, tmp_path_factory.mktemp("moving") / "moving.mcap")


def _std(log_):
    return dict(accel_std=log_.truth.accel_std, gyro_std=log_.truth.gyro_std)


def _cli(argv, capsys):
    """Run the CLI: (exit code, stdout, stderr lines)."""
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err.strip().splitlines()


def _cli_warns(argv, capsys, pattern):
    """Run the CLI; a warning matching ``pattern`` must reach the user. The
    CLI turns warnings into log lines on stderr (``logging.captureWarnings``),
    which under pytest land in its log capture, or, where an earlier test left
    pytest's warning capture in charge, stay warnings: any of the three counts.
    Returns (exit code, stdout, the matching texts)."""
    import logging

    class Keep(logging.Handler):
        def emit(self, record):
            texts.append(record.getMessage())

    texts, keep = [], Keep()
    logging.getLogger("py.warnings").addHandler(keep)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            code, out, err = _cli(argv, capsys)
    finally:
        logging.getLogger("py.warnings").removeHandler(keep)
    texts += [str(w.message) for w in caught] + err
    seen = [s for s in texts if re.search(pattern, s)]
    assert seen, (pattern, texts)
    return code, out, seen


def _one_line_error(result, pattern):
    code, _, err = result
    assert code == 2
    assert len(err) == 1 and err[0].startswith("imuarray: error: "), err
    assert re.search(pattern, err[0]), err[0]


def _calibrate_cli(path, capsys, *extra):
    return _cli(["calibrate", str(path), "--model", "positions", "--no-progress", *extra], capsys)


# ------------------------------------------------------------------ arrays
def test_ragged_readings_name_the_field():
    board = Board.from_positions(np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"accel must be a rectangular array of shape \(2, 1, 3\)"):
        ArrayLog([0.0, 0.1], [[[1.0, 2.0, 3.0]], [[1.0, 2.0]]], np.zeros((2, 1, 3)), board=board)


def test_huge_finite_readings_pass_without_a_numpy_warning_and_inf_is_named():
    board = Board.from_positions(np.zeros((2, 3)))
    accel = np.full((4, 2, 3), 1.5e308)  # finite, but any sum of them overflows
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        log = ArrayLog(np.arange(4.0), accel, np.zeros((4, 2, 3)), board=board)
    assert log.accel_valid.all()
    accel[1, 0, 2] = -np.inf
    with pytest.raises(ValueError, match=r"non-finite reading marked valid at \[sample, sensor\] "
                                         r"= \[1, 0\]; mark it invalid in accel_valid"):
        ArrayLog(np.arange(4.0), accel, np.zeros((4, 2, 3)), board=board)


def test_empty_log_and_single_sample(moving, tmp_path, capsys):
    empty = moving.slice_samples(0, 0)  # pose labels kept: all moving
    with pytest.raises(ValueError, match="needs at least 2 samples; the log has 0"):
        calibrate(empty.with_pose(None), **_std(moving))
    with pytest.raises(CalibrationError, match="only 0 moving samples"):
        calibrate(empty, **_std(moving))
    with pytest.raises(CalibrationError, match=r"only 1 moving samples .* record the board in "
                                               r"motion \(rotations about all three axes\)"):
        calibrate(moving.slice_samples(0, 1), **_std(moving))
    path = write_mcap(empty, tmp_path / "empty.mcap")
    _one_line_error(_calibrate_cli(path, capsys), "only 0 moving samples")


def test_a_time_gap_changes_nothing(moving):
    t = moving.time.copy()
    t[150:] += 5.0  # the recorder stalled for 5 s
    gap = calibrate(moving._replace(time=t), **_std(moving))
    ref = calibrate(moving, **_std(moving))
    assert gap.converged and ref.converged
    np.testing.assert_allclose(gap.positions, ref.positions, rtol=0, atol=1e-9)


def test_one_accelerometer_masked_throughout_is_named(moving):
    accel, valid = moving.accel.copy(), moving.accel_valid.copy()
    accel[:, 3], valid[:, 3] = np.nan, False
    with pytest.raises(CalibrationError,
                       match=r"index 3 have no valid reading.*select_imus") as info:
        calibrate(moving._replace(accel=accel, accel_valid=valid), **_std(moving))
    assert re.findall(r"index (\d)", str(info.value)) == ["3"]


def test_one_gyroscope_masked_throughout_leaves_a_correct_result(moving):
    gyro, valid = moving.gyro.copy(), moving.gyro_valid.copy()
    gyro[:, 3], valid[:, 3] = np.nan, False
    cal = calibrate(moving._replace(gyro=gyro, gyro_valid=valid), **_std(moving))
    assert cal.converged and np.isfinite(cal.positions).all()
    truth = moving.truth.positions - moving.truth.positions[0]
    z = (cal.positions - truth)[1:] / cal.position_std[1:]
    assert np.abs(z).max() < 4


def test_fewer_than_three_accelerometers(moving, tmp_path, capsys):
    two = moving.select_imus([0, 5])
    pattern = r"2 accelerometer triad\(s\); at least 3 non-collinear ones are needed"
    with pytest.raises(CalibrationError, match=pattern):
        calibrate(two, **_std(two))
    _one_line_error(_calibrate_cli(write_mcap(two, tmp_path / "two.mcap"), capsys), pattern)


# ------------------------------------------------------------------- units
@pytest.mark.parametrize("slip, pattern", [
    (lambda a, g: (a / 9.80665, g), r"accel looks like g, not m/s².*multiply the readings by "
                                    r"9\.80665"),
    (lambda a, g: (a, np.rad2deg(g)), r"gyro looks like °/s, not rad/s: \d+% of the readings "
                                      r"exceed 50 rad/s.*np\.deg2rad"),
])
def test_unit_slips_are_warned_with_the_fix(moving, tmp_path, capsys, slip, pattern):
    accel, gyro = slip(moving.accel, moving.gyro)
    with pytest.warns(UserWarning, match=pattern):
        slipped = ArrayLog(moving.time, accel, gyro, board=moving.board)
    path = tmp_path / "slipped.mcap"
    with pytest.warns(UserWarning, match=pattern):
        write_mcap(slipped, path)
        read_mcap(path)  # the file does not hide it either
    assert _cli_warns(["convert", str(path), str(tmp_path / "out.mcap")], capsys, pattern)[0] == 0


def test_no_unit_warning_on_good_recordings(moving):
    still = simulate(mimu4444(corners=True), duration=12.0, rate=50.0, seed=82, n_poses=4,
                     pose_duration=2.0)
    fast = simulate(mimu4444(corners=True), duration=2.0, rate=200.0, seed=83, n_poses=0,
                    peak_rate=np.deg2rad(2000.0), gyro_range=None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for lg in (moving, still, still.slice_samples(0, int(still.n_samples * 0.4)), fast):
            ArrayLog(lg.time, lg.accel, lg.gyro, board=lg.board, accel_valid=lg.accel_valid,
                     gyro_valid=lg.gyro_valid)


# ------------------------------------------------------------------ motion
def test_too_short_a_recording_names_the_unexcited_directions(moving):
    with pytest.raises(CalibrationError, match=r"the motion does not determine (index \d [xyz], )+"
                                               r".*\(predicted σ above 1 mm\).*for longer"):
        calibrate(moving.slice_samples(0, 30), **_std(moving))


def test_single_axis_rotation_through_the_cli(tmp_path, capsys):
    lg = simulate(mimu4444(corners=True), duration=3.0, rate=100.0, seed=84, n_poses=0,
                  motion="single-axis", **PERFECT)
    path = write_mcap(lg, tmp_path / "spin.mcap")
    _one_line_error(_calibrate_cli(path, capsys),
                    r"does not determine index 1 z.*rotate the board about its x and y axes")


# ------------------------------------------------------------------- files
def test_truncated_mcap_through_the_cli(tmp_path, capsys):
    lg = simulate(mimu4444(corners=True), duration=10.0, rate=100.0, seed=87, n_poses=0)
    data = write_mcap(lg, tmp_path / "whole.mcap").read_bytes()
    cut, out = tmp_path / "cut.mcap", tmp_path / "out.mcap"
    cut.write_bytes(data[:len(data) * 2 // 3])
    code, _, seen = _cli_warns(["convert", str(cut), str(out)], capsys,
                               r"truncated .* recovered \d+ samples")
    assert code == 0
    count = re.search(r"recovered (\d+) samples", seen[0]).group(1)
    back = read_mcap(out)
    assert int(count) == back.n_samples and 0 < back.n_samples < lg.n_samples
    assert np.array_equal(back.accel, lg.accel[:back.n_samples])


def _foreign_writer(path, frames):
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        frames(w)
        w.finish()
    return path


def test_foreign_schema_mcap_through_the_cli(tmp_path, capsys):
    def frames(w):
        sid = w.register_schema("acme.Pose", "jsonschema", b"{}")
        cid = w.register_channel("/pose", "json", sid)
        for i in range(3):
            w.add_message(cid, i, json.dumps({"x": i}).encode(), i)

    path = _foreign_writer(tmp_path / "foreign.mcap", frames)
    with pytest.raises(FormatError, match=r"no imuarray.ArrayFrame channel; the file holds "
                                          r"/pose \(acme.Pose\)"):
        read_mcap(path)
    _one_line_error(_calibrate_cli(path, capsys),
                    r"neither imuarray.ArrayFrame nor sensor_msgs/msg/Imu messages")


def test_message_on_an_undeclared_channel_is_a_format_error(tmp_path):
    path = _foreign_writer(tmp_path / "orphan.mcap", lambda w: w.add_message(7, 0, b"x" * 10, 0))
    with pytest.raises(FormatError, match="a message on channel 7, which no Channel record "
                                          "declares"):
        read_mcap(path)


def test_repeated_frames_are_skipped_counted_and_warned(tmp_path):
    board = Board.from_positions(np.zeros((1, 3)))

    def frames(w):
        w.add_metadata("imuarray", {"board": json.dumps(board.to_dict())})
        cid = w.register_channel(TOPIC, "protobuf",
                                 w.register_schema(SCHEMA_NAME, "protobuf", frame_descriptor_set()))
        for i, ns in enumerate([0, 10_000_000, 10_000_000, 20_000_000]):
            m = FrameClass(time_ns=ns, accel=[1.0, 2.0, 3.0 + i], gyro=[0.0, 0.0, 0.1])
            w.add_message(cid, ns, m.SerializeToString(), ns)

    path = _foreign_writer(tmp_path / "repeated.mcap", frames)
    with pytest.warns(UserWarning, match=r"repeated.mcap: skipped 1 frame\(s\) that repeat the "
                                         r"time of the frame before; kept the first"):
        log = read_mcap(path)
    assert log.time.tolist() == [0.0, 0.01, 0.02]
    assert log.accel[:, 0, 2].tolist() == [3.0, 4.0, 6.0]


def test_corrupted_data_bin_frames_through_the_cli(tmp_path, capsys):
    raw = np.random.default_rng(85).integers(-2000, 2000, size=(20, 8, 6)).astype(np.int16)
    data = bytearray(encode_mimu4444(raw, ticks=1_024_000 * np.arange(20)))
    data[4 + 5 * FRAME_SIZE + 40] ^= 0xFF  # one reading of frame 5
    src, out = tmp_path / "data.bin", tmp_path / "out.mcap"
    src.write_bytes(bytes(data))
    assert _cli_warns(["convert", str(src), str(out)], capsys,
                      r"skipped 1 corrupted frame\(s\).*kept 19")[0] == 0
    assert read_mcap(out).n_samples == 19


@pytest.mark.parametrize("command", [
    ["convert", "{src}", "{out}.mcap"],
    ["filter", "{src}", "-o", "{out}.csv", "--accel-std", "0.04", "--gyro-std", "0.003"],
])
def test_missing_output_directory_is_named_before_any_work(moving_file, tmp_path, capsys,
                                                           command):
    argv = [a.format(src=moving_file, out=tmp_path / "absent" / "x") for a in command]
    _one_line_error(_cli(argv, capsys), rf"no such file: {re.escape(str(tmp_path))}/absent$")
    assert not (tmp_path / "absent").exists()


@pytest.fixture(scope="module")
def calibration_yaml(moving, tmp_path_factory):
    path = tmp_path_factory.mktemp("cal") / "cal.yaml"
    calibrate(moving, **_std(moving)).save(path)
    return yaml.safe_load(path.read_text())


@pytest.mark.parametrize("edit, pattern", [
    (lambda d: d.__setitem__("schema_version", 99),
     r"newer imuarray \(schema 99 > 2.*upgrade imuarray"),
    (lambda d: d["imus"][4].pop("position"),
     r"missing field\(s\) imus\[4\]\.position"),
])
def test_bad_calibration_file_through_the_cli(calibration_yaml, moving_file, tmp_path, capsys,
                                              edit, pattern):
    d = json.loads(json.dumps(calibration_yaml))
    edit(d)
    path = tmp_path / "edited.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    _one_line_error(_cli(["filter", str(moving_file), "--init", str(path), "--no-progress"],
                         capsys), pattern)


# --------------------------------------------------------- estimator trust
def test_ekf_gate_fires_on_a_misplaced_sensor_and_stays_quiet_on_good_data(moving):
    t = moving.truth
    good = ArrayEKF(t.positions, position_std=1e-4, **_std(moving)).run(moving)
    assert good.accel_gated.sum() == 0 and good.gyro_gated.sum() == 0
    assert 0.5 < good.nis.sum() / good.dof.sum() < 1.5
    off = t.positions.copy()
    off[3, 0] += 5e-3  # IMU 3 is believed 5 mm from where it is, with a 1 µm prior
    bad = ArrayEKF(off, position_std=1e-6, **_std(moving)).run(moving)
    assert bad.accel_gated[3] > 0.5 * moving.n_samples
    assert bad.accel_gated[np.arange(8) != 3].sum() == 0 and bad.gyro_gated.sum() == 0


def test_calibrator_flags_non_convergence_and_reports_excitation(moving):
    good = calibrate(moving, **_std(moving))
    assert good.converged and good.excitation.ok and good.excitation.weak == []
    assert "NOT converged" not in str(good)
    start = moving.board.positions + np.random.default_rng(86).normal(scale=2e-3, size=(8, 3))
    stopped = calibrate(moving, initial=start, max_iter=1, **_std(moving))
    assert not stopped.converged and stopped.iterations == 1
    assert "NOT converged after 1 iteration" in str(stopped)


@pytest.mark.parametrize("repeat", [6, 5])  # the same timestamp again, an earlier one
def test_data_bin_frame_with_a_non_advancing_timestamp_is_skipped_and_counted(repeat):
    from imuarray.datasets.mimu4444_bin import decode_mimu4444

    raw = np.random.default_rng(88).integers(-2000, 2000, size=(10, 8, 6)).astype(np.int16)
    ticks = 1_024_000 * np.arange(10)
    ticks[7] = ticks[repeat]
    with pytest.warns(UserWarning, match=r"skipped 1 corrupted frame\(s\).*timestamp.*kept 9"):
        log = decode_mimu4444(encode_mimu4444(raw, ticks=ticks))
    np.testing.assert_allclose(log.time, np.delete(np.arange(10), 7) * 0.016)
    assert log.metadata["n_bad_frames"] == 1


def test_schema_with_an_undecodable_field_name_is_a_format_error(tmp_path):
    board = Board.from_positions(np.zeros((1, 3)))
    schema = frame_descriptor_set().replace(b"accel_valid", b"\xffccel_valid")

    def frames(w):
        w.add_metadata("imuarray", {"board": json.dumps(board.to_dict())})
        cid = w.register_channel(TOPIC, "protobuf",
                                 w.register_schema(SCHEMA_NAME, "protobuf", schema))
        w.add_message(cid, 0, FrameClass(accel=[0.0, 0, 9.8]).SerializeToString(), 0)

    path = _foreign_writer(tmp_path / "odd_schema.mcap", frames)
    with pytest.raises(FormatError, match=r"odd_schema.mcap: schema imuarray.ArrayFrame has "
                                          r"other fields than this version of imuarray writes"):
        read_mcap(path)


@pytest.mark.parametrize("threshold", [0.0, -1e-3, float("nan")])
def test_excitation_threshold_must_be_a_positive_distance(moving, threshold):
    with pytest.raises(ValueError, match=r"threshold must be a positive distance in metres"):
        calibrate(moving, excitation_threshold=threshold, **_std(moving))
