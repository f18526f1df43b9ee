"""Tests of the calibration result: files (exact round trips, atomic writes,
schema errors), apply(log) and the summary table."""

import doctest
import json
import os

import numpy as np
import pytest
import yaml
from hypothesis import given, settings, strategies as st
from hypothesis.extra import numpy as hnp

import imuarray.calibration.result as result_module
from imuarray.calibration.result import (
    SCHEMA_VERSION, Calibration, CalibrationError, Excitation, SchemaError)
from imuarray.datasets import ArrayLog, Board
from imuarray.errors import ImuArrayError
from imuarray.fusion.model import apply_intrinsics

ARRAY_FIELDS = ("positions", "position_cov", "accel_std", "gyro_std", "residual_rms_accel",
                "residual_rms_gyro", "nominal_positions", "accel_gain", "accel_gain_std",
                "accel_bias", "accel_bias_std", "gyro_gain", "gyro_gain_std", "gyro_bias",
                "gyro_bias_std")


def make_calibration(seed, *, K=5, G=4, full=True, reference=1, **overrides):
    """A calibration with seeded random numbers in every field."""
    rng = np.random.default_rng(seed)
    pos = rng.normal(scale=1e-2, size=(K, 3))
    pos -= pos[reference]
    L = rng.normal(scale=1e-5, size=(K, 3, 3))
    cov = L @ np.swapaxes(L, 1, 2)
    cov[reference] = 0.0
    kw = dict(
        model="full" if full else "positions", method="gauss-newton", reference=reference,
        positions=pos, position_cov=cov, accel_std=rng.uniform(0.01, 0.1, K),
        gyro_std=rng.uniform(1e-3, 1e-2, G), sigma="white-noise CRB",
        iterations=int(rng.integers(1, 50)), converged=True,
        cost_history=tuple(rng.uniform(0, 10, 6)),
        residual_rms_accel=rng.uniform(0.01, 0.1, K), residual_rms_gyro=rng.uniform(1e-3, 1e-2, G),
        excitation=Excitation(rng.uniform(1e-7, 1e-5, (K, 3)), ["IMU 2 z", "IMU 4 x"], 1e-4,
                              False),
        nominal_positions=pos + rng.normal(scale=1e-4, size=(K, 3)),
        board_name="MIMU4444-corners", n_dynamic=1234, n_poses=20,
        metadata={"run": "exp_1", "seed": seed, "rates": [100.0, 0.1 + 0.2], "nested": {"a": None}})
    if full:
        kw.update(
            accel_gain=np.eye(3) + rng.normal(scale=3e-3, size=(K, 3, 3)),
            accel_gain_std=rng.uniform(1e-5, 1e-3, (K, 3, 3)),
            accel_bias=rng.normal(scale=0.1, size=(K, 3)),
            accel_bias_std=rng.uniform(1e-4, 1e-2, (K, 3)),
            gyro_gain=np.eye(3) + rng.normal(scale=3e-3, size=(G, 3, 3)),
            gyro_gain_std=rng.uniform(1e-5, 1e-3, (G, 3, 3)),
            gyro_bias=rng.normal(scale=0.02, size=(G, 3)),
            gyro_bias_std=rng.uniform(1e-5, 1e-3, (G, 3)))
    kw.update(overrides)
    return Calibration(**kw)


def assert_bitwise_equal(a, b):
    """Every field identical, arrays to the bit (so -0.0 and 0.0 differ)."""
    for name in ARRAY_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
            continue
        assert x.dtype == y.dtype == np.float64, name
        assert x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name
    ea, eb = a.excitation, b.excitation
    assert ea.predicted_std.tobytes() == eb.predicted_std.tobytes()
    assert (ea.weak, ea.threshold, ea.ok) == (eb.weak, eb.threshold, eb.ok)
    for name in ("model", "method", "reference", "sigma", "iterations", "converged",
                 "cost_history", "board_name", "n_dynamic", "n_poses", "metadata"):
        assert getattr(a, name) == getattr(b, name), name
        assert type(getattr(a, name)) is type(getattr(b, name)), name
    assert a == b


def saved_dict(cal, tmp_path):
    path = tmp_path / "cal.yaml"
    cal.save(path)
    return yaml.safe_load(path.read_text())


def write_yaml(d, tmp_path, name="edited.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


# --------------------------------------------------------------- round trips

@pytest.mark.parametrize("suffix", [".yaml", ".yml", ".json"])
@pytest.mark.parametrize("full", [True, False])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_round_trip_is_exact(tmp_path, suffix, full, seed):
    cal = make_calibration(seed, full=full)
    path = tmp_path / f"cal{suffix}"
    cal.save(path)
    back = Calibration.load(path)
    assert_bitwise_equal(cal, back)


def test_round_trip_awkward_floats(tmp_path):
    """Subnormals, huge values, -0.0 and values that have no short decimal."""
    awkward = np.array([[5e-324, -0.0, 1e300], [0.1 + 0.2, 1 / 3, -2.2250738585072014e-308],
                        [np.nextafter(1.0, 2.0), 1e-5, 123456789.123456789]])
    cal = make_calibration(3, K=3, G=3, reference=0, full=True,
                           accel_bias=awkward, gyro_bias=awkward[::-1].copy())
    for suffix in (".yaml", ".json"):
        cal.save(tmp_path / f"a{suffix}")
        assert_bitwise_equal(cal, Calibration.load(tmp_path / f"a{suffix}"))


@settings(max_examples=40, deadline=None)
@given(bias=hnp.arrays(np.float64, (2, 3), elements=st.floats(allow_nan=False,
                                                               allow_infinity=False)),
       suffix=st.sampled_from([".yaml", ".json"]))
def test_round_trip_any_finite_float(tmp_path_factory, bias, suffix):
    cal = make_calibration(4, K=2, G=2, reference=0, full=True, accel_bias=bias,
                           gyro_bias=-bias)
    path = tmp_path_factory.mktemp("rt") / f"cal{suffix}"
    cal.save(path)
    assert_bitwise_equal(cal, Calibration.load(path))


def test_file_states_schema_units_frame_reference_and_one_entry_per_imu(tmp_path):
    cal = make_calibration(5, K=5, G=4, reference=1)
    d = saved_dict(cal, tmp_path)
    assert d["schema_version"] == SCHEMA_VERSION == 2
    assert isinstance(d["library_version"], str) and d["library_version"]
    assert d["frame"] == "board" and d["reference"] == 1
    assert d["units"]["imus"]["position"] == "m"
    assert d["units"]["gyros"]["bias"] == "rad/s"
    assert [e["imu"] for e in d["imus"]] == list(range(5))
    assert [e["gyro"] for e in d["gyros"]] == list(range(4))
    e3 = d["imus"][3]
    assert e3["position"] == cal.positions[3].tolist()
    assert e3["gain"] == cal.accel_gain[3].tolist()
    assert e3["bias_std"] == cal.accel_bias_std[3].tolist()
    assert e3["position_std"] == cal.position_std[3].tolist()
    assert d["gyros"][2]["bias"] == cal.gyro_bias[2].tolist()
    # the JSON file holds the same content
    cal.save(tmp_path / "cal.json")
    assert json.loads((tmp_path / "cal.json").read_text()) == d


# ------------------------------------------------------------ atomic writes

def test_save_leaves_no_temporary_file(tmp_path):
    make_calibration(0).save(tmp_path / "cal.yaml")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cal.yaml"]


def test_existing_file_is_refused_then_overwritten(tmp_path):
    path = tmp_path / "cal.yaml"
    first, second = make_calibration(0), make_calibration(1)
    first.save(path)
    with pytest.raises(FileExistsError, match=r"exists; pass overwrite=True") as info:
        second.save(path)
    assert info.value.filename == str(path)
    assert Calibration.load(path) == first  # untouched
    second.save(path, overwrite=True)
    assert Calibration.load(path) == second
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cal.yaml"]


def test_failed_write_keeps_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "cal.json"
    first = make_calibration(0)
    first.save(path)
    before = path.read_bytes()

    def broken_fsync(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="disk full"):
        make_calibration(1).save(path, overwrite=True)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cal.json"]


def test_missing_directory_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nowhere.*does not exist"):
        make_calibration(0).save(tmp_path / "nowhere" / "cal.yaml")


def test_unknown_extension_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"'\.txt'; use \.yaml, \.yml or \.json"):
        make_calibration(0).save(tmp_path / "cal.txt")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------ schema errors

def test_schema_error_is_ours_and_a_value_error():
    assert issubclass(SchemaError, ImuArrayError) and issubclass(SchemaError, ValueError)
    assert issubclass(CalibrationError, ImuArrayError)
    assert issubclass(CalibrationError, ValueError)


def test_newer_schema_says_upgrade(tmp_path):
    d = saved_dict(make_calibration(0), tmp_path)
    d["schema_version"] = 3
    with pytest.raises(SchemaError, match=r"newer imuarray \(schema 3 > 2.*upgrade imuarray"):
        Calibration.load(write_yaml(d, tmp_path))


@pytest.mark.parametrize("edit, pattern", [
    (lambda d: d.pop("sigma"), r"missing field\(s\) 'sigma'"),
    (lambda d: d.pop("schema_version"), r"missing field 'schema_version'"),
    (lambda d: d["imus"][2].pop("position"), r"missing field\(s\) imus\[2\]\.position"),
    (lambda d: d["gyros"][1].pop("bias"), r"missing field\(s\) gyros\[1\]\.bias\b"),
    (lambda d: d["excitation"].pop("ok"), r"missing field\(s\) excitation\.ok"),
    (lambda d: d["imus"][1].__setitem__("position", [0.0, 0.0]),
     r"field 'imus\[1\]\.position' must be numbers of shape \(3,\)"),
    (lambda d: d.__setitem__("iterations", "seven"), r"field 'iterations' must be an integer"),
    (lambda d: d.__setitem__("converged", "yes"), r"field 'converged' must be true or false"),
    (lambda d: d["units"]["imus"].__setitem__("position", "mm"),
     r"units\.imus\.position' is 'mm', expected 'm'"),
    (lambda d: d["imus"][3].__setitem__("gain", None),
     r"'imus\[3\]\.gain' is null but 'imus\[0\]\.gain' is not"),
    (lambda d: d["imus"][0].__setitem__("imu", 7), r"'imus\[0\]\.imu' = 7"),
    (lambda d: d.__setitem__("schema_version", "1"), r"'schema_version' must be an integer"),
])
def test_bad_fields_are_named(tmp_path, edit, pattern):
    d = saved_dict(make_calibration(0), tmp_path)
    edit(d)
    with pytest.raises(SchemaError, match=pattern):
        Calibration.load(write_yaml(d, tmp_path))


@pytest.mark.parametrize("name, content", [
    ("random.yaml", bytes(np.random.default_rng(7).integers(0, 256, 200, dtype=np.uint8))),
    ("broken.yaml", b"imus: [unclosed\n  - : :"),
    ("broken.json", b'{"schema_version": 1, '),
    ("list.json", b"[1, 2, 3]"),
    ("scalar.yaml", b"just some text\n"),
])
def test_not_a_calibration_file(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(SchemaError, match=r"not (valid (YAML|JSON)|a calibration file)"):
        Calibration.load(path)


# ----------------------------------------------------------- construction

def test_construction_checks_shapes_and_gauge():
    with pytest.raises(ValueError, match=r"accel_bias must have shape \(5, 3\)"):
        make_calibration(0, accel_bias=np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"gyro_gain must have shape \(4, 3, 3\)"):
        make_calibration(0, gyro_gain=np.zeros((5, 3, 3)))
    pos = make_calibration(0).positions.copy()
    pos[1] += 1e-3
    with pytest.raises(ValueError, match=r"positions\[reference=1\] must be the origin"):
        make_calibration(0, positions=pos)
    with pytest.raises(ValueError, match=r"model must be one of"):
        make_calibration(0, model="everything")
    with pytest.raises(ValueError, match=r"accel_std must be finite and >= 0"):
        make_calibration(0, accel_std=np.array([0.1, -1, 0.1, 0.1, 0.1]))


def test_arrays_are_read_only_copies():
    rng = np.random.default_rng(0)
    bias = rng.normal(size=(5, 3))
    cal = make_calibration(0, accel_bias=bias)
    bias[0, 0] = 99.0
    assert cal.accel_bias[0, 0] != 99.0
    with pytest.raises(ValueError):
        cal.positions[0, 0] = 1.0


def test_derived_properties():
    cal = make_calibration(0)
    assert (cal.n_accel, cal.n_gyro) == (5, 4)
    np.testing.assert_array_equal(cal.deviation, cal.positions - cal.nominal_positions)
    np.testing.assert_allclose(cal.position_std ** 2,
                               np.diagonal(cal.position_cov, axis1=1, axis2=2), rtol=1e-14)
    assert make_calibration(0, nominal_positions=None).deviation is None


# --------------------------------------------------------------------- apply

def make_log(rng, n=50, K=4, gyro_imu=(0, 1, 2, 3)):
    board = Board("test-board", rng.normal(scale=1e-2, size=(K, 3)),
                  np.broadcast_to(np.eye(3), (K, 3, 3)),
                  np.broadcast_to(np.eye(3), (len(gyro_imu), 3, 3)),
                  np.array(gyro_imu))
    G = board.n_gyro
    u_acc = rng.normal(scale=10.0, size=(n, K, 3))
    u_gyr = rng.normal(scale=3.0, size=(n, G, 3))
    T_acc = np.eye(3) + rng.normal(scale=0.05, size=(K, 3, 3))
    b_acc = rng.normal(scale=0.5, size=(K, 3))
    T_gyr = np.eye(3) + rng.normal(scale=0.05, size=(G, 3, 3))
    b_gyr = rng.normal(scale=0.05, size=(G, 3))
    accel = apply_intrinsics(u_acc, T_acc, b_acc)
    gyro = apply_intrinsics(u_gyr, T_gyr, b_gyr)
    accel_valid = np.ones((n, K), bool)
    accel_valid[5, 2] = False
    accel[5, 2] = np.nan
    gyro_valid = np.ones((n, G), bool)
    gyro_valid[7, 1] = False
    gyro[7, 1] = np.inf
    log = ArrayLog(np.arange(n) / 100.0, accel, gyro, board=board, accel_valid=accel_valid,
                   gyro_valid=gyro_valid, pose=np.full(n, -1), metadata={"source": "test"})
    return log, (u_acc, T_acc, b_acc), (u_gyr, T_gyr, b_gyr)


def test_apply_inverts_known_intrinsics():
    rng = np.random.default_rng(11)
    log, (u_acc, T_acc, b_acc), (u_gyr, T_gyr, b_gyr) = make_log(rng, gyro_imu=(0, 2))
    raw_accel = log.accel.copy()
    cal = make_calibration(1, K=4, G=2, reference=1, accel_gain=T_acc, accel_bias=b_acc,
                           gyro_gain=T_gyr, gyro_bias=b_gyr)
    out = cal.apply(log)
    ok_a, ok_g = log.accel_valid, log.gyro_valid
    np.testing.assert_allclose(out.accel[ok_a], u_acc[ok_a], rtol=0, atol=1e-11)
    np.testing.assert_allclose(out.gyro[ok_g], u_gyr[ok_g], rtol=0, atol=1e-11)
    # invalid readings are left alone and stay invalid
    assert np.isnan(out.accel[5, 2]).all() and np.isinf(out.gyro[7, 1]).all()
    np.testing.assert_array_equal(out.accel_valid, ok_a)
    np.testing.assert_array_equal(out.gyro_valid, ok_g)
    np.testing.assert_array_equal(out.time, log.time)
    np.testing.assert_array_equal(out.pose, log.pose)
    # calibrated positions, origin kept at the board's reference triad
    np.testing.assert_array_equal(out.board.positions,
                                  cal.positions + log.board.positions[1])
    np.testing.assert_array_equal(out.board.gyro_imu, [0, 2])
    assert out.board.name == "test-board"
    meta = out.metadata["calibration"]
    assert meta["model"] == "full" and meta["accel_corrected"] and meta["gyro_corrected"]
    assert meta["reference"] == 1
    assert out.metadata["source"] == "test"
    json.dumps(out.metadata)  # stays serialisable
    # the input log is unchanged
    np.testing.assert_array_equal(log.accel, raw_accel)
    assert "calibration" not in log.metadata


def test_apply_without_intrinsics_keeps_readings():
    rng = np.random.default_rng(12)
    log, _, _ = make_log(rng)
    cal = make_calibration(2, K=4, G=4, reference=0, full=False)
    out = cal.apply(log)
    np.testing.assert_array_equal(out.accel, log.accel)
    np.testing.assert_array_equal(out.gyro, log.gyro)
    assert out.accel is not log.accel
    assert not out.metadata["calibration"]["accel_corrected"]


@pytest.mark.parametrize("K, G, pattern", [
    (5, 4, r"5 accelerometer triads but the log has 4"),
    (4, 3, r"3 gyroscope triads but the log has 4"),
])
def test_apply_shape_mismatch_names_both_numbers(K, G, pattern):
    log, _, _ = make_log(np.random.default_rng(13))
    cal = make_calibration(3, K=K, G=G, reference=0)
    with pytest.raises(ValueError, match=pattern):
        cal.apply(log)


# ------------------------------------------------------------------ summary

def test_summary_rows_in_mm_um_and_deg_per_s():
    K, G = 3, 2
    pos = np.array([[0.0, 0, 0], [6.3e-3, -12.6e-3, 1e-3], [0.0, 6.3e-3, -2e-3]])
    nominal = pos.copy()
    nominal[1] -= [12.5e-6, 0, -3e-6]
    cov = np.zeros((K, 3, 3))
    cov[1] = np.diag([2e-6, 4e-6, 8e-6]) ** 2
    cov[2] = (1.5e-6) ** 2 * np.eye(3)
    cal = make_calibration(0, K=K, G=G, reference=0, positions=pos, position_cov=cov,
                           nominal_positions=nominal,
                           gyro_bias=np.array([[np.deg2rad(0.5), 0, 0], [0, 0, -np.deg2rad(2)]]),
                           excitation=Excitation(np.zeros((K, 3)), [], 1e-4, True),
                           converged=False, iterations=17, sigma="sandwich (misfit-corrected)")
    text = str(cal)
    lines = text.splitlines()
    assert "model full" in lines[0] and "NOT converged after 17 iterations" in lines[0]
    assert "sandwich (misfit-corrected)" in lines[0]
    rows = {int(line.split()[0]): line.split() for line in lines
            if line[:4].strip().isdigit() and "bias" not in line}
    assert sorted(rows) == [0, 1, 2]
    assert rows[1][1:4] == ["6.300", "-12.600", "1.000"]   # mm
    assert rows[1][4:7] == ["12.5", "0.0", "-3.0"]         # µm
    assert rows[1][7:10] == ["2.00", "4.00", "8.00"]        # µm
    assert rows[2][7:10] == ["1.50", "1.50", "1.50"]
    assert rows[0][1:4] == ["0.000", "0.000", "0.000"] and "(reference)" in " ".join(rows[0])
    gyro_rows = [line for line in lines if "°/s" in line and "bias" in line
                 and line.split()[0].isdigit()]
    assert len(gyro_rows) == G
    assert "0.5000" in gyro_rows[0].split() and "-2.0000" in gyro_rows[1].split()
    assert "excitation ok" in text


def test_summary_without_nominal_or_intrinsics():
    cal = make_calibration(0, K=3, G=3, reference=0, full=False, nominal_positions=None)
    text = str(cal)
    assert "accelerometer intrinsics" not in text
    assert text.count("(no intrinsics)") == 3
    assert "—" in text


def test_excitation_summary_names_weak_directions():
    e = Excitation(np.array([[0, 0, 0], [1e-6, 2e-6, 5e-4]]), ["IMU 1 z"], 1e-4, False)
    s = e.summary()
    assert s.startswith("excitation weak") and "IMU 1 z" in s and "500 µm" in s
    with pytest.raises(ValueError, match="weak must be a list of str"):
        Excitation(np.zeros((2, 3)), "IMU 1 z", 1e-4, False)


def test_doctests_pass():
    res = doctest.testmod(result_module)
    assert res.attempted > 0
    assert res.failed == 0
